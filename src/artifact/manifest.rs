//! `manifest.json` beside every table (row count, sha256, provenance) and the checks that find a table
//! damaged since it was written.

use std::collections::BTreeMap;
use std::fs::{self};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::*;

/// One entry of `manifest.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Eq)]
pub struct ManifestEntry {
    pub schema: String,
    pub version: String,
    pub config: serde_json::Value,
    pub inputs: BTreeMap<String, String>,
    pub content_hash: String,
    pub rows: u64,
    pub sha256: String,
}

/// `manifest.json` of an output directory: file name → entry.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Manifest {
    pub tables: BTreeMap<String, ManifestEntry>,
}

pub fn manifest_path(table: &Path) -> PathBuf {
    table
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .join("manifest.json")
}

/// Checks a table against the sha256 its directory's `manifest.json` recorded when it was written (a table
/// without a manifest entry, e.g. one written by pyarrow, passes).
pub fn verify_checksum(table: &Path) -> Result<()> {
    let mpath = manifest_path(table);
    let Ok(bytes) = fs::read(&mpath) else {
        return Ok(());
    };
    let manifest: Manifest = serde_json::from_slice(&bytes).map_err(|e| {
        ArtifactError::invalid(
            &mpath,
            format!("not a gas-etl manifest ({e}); fix: rebuild the directory"),
        )
    })?;
    let name = table
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let Some(entry) = manifest.tables.get(&name) else {
        return Ok(());
    };
    let actual = file_sha256(table)?;
    if actual != entry.sha256 {
        return Err(ArtifactError::invalid(
            table,
            format!(
                "its sha256 {actual} differs from the {} recorded in {} when it was written: the file was changed or \
                 damaged since; fix: rebuild it (rerun its command with --force, or `gas-etl run … --force STAGE`)",
                entry.sha256,
                mpath.display()
            ),
        ));
    }
    Ok(())
}

/// Tables already checked against their manifests: a table whose size and mtime are unchanged since it last
/// matched the manifest's sha256 is not hashed again (as make and rsync trust mtimes). Saved as JSON beside
/// an artifact tree (`ARTIFACTS/<file>/verified.json`); a missing or unreadable cache only costs a rehash.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq, Eq)]
pub struct VerifyCache {
    pub(super) entries: BTreeMap<String, Verified>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Eq)]
pub(super) struct Verified {
    pub(super) len: u64,
    pub(super) mtime_ns: u64,
    pub(super) sha256: String,
}

impl VerifyCache {
    pub fn load(path: &Path) -> Self {
        fs::read(path)
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok())
            .unwrap_or_default()
    }

    /// Drop the entries of files that are gone, then write the cache.
    pub fn save(&mut self, path: &Path) -> Result<()> {
        self.entries.retain(|k, _| Path::new(k).is_file());
        let text = serde_json::to_string(self).expect("cache serialises") + "\n";
        write_atomic(path, text.as_bytes())
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    fn stamp(table: &Path, sha256: &str) -> Option<Verified> {
        let m = fs::metadata(table).ok()?;
        let t = m
            .modified()
            .ok()?
            .duration_since(std::time::UNIX_EPOCH)
            .ok()?;
        Some(Verified {
            len: m.len(),
            mtime_ns: t.as_nanos() as u64,
            sha256: sha256.to_string(),
        })
    }
}

/// The first table under `dir` (its manifest and those of its subdirectories) that is missing or fails
/// [`verify_checksum`], with the reason. With a cache, tables unchanged since they last matched are trusted.
pub fn damaged_table(dir: &Path, mut cache: Option<&mut VerifyCache>) -> Option<(PathBuf, String)> {
    let mut dirs = vec![dir.to_path_buf()];
    while let Some(d) = dirs.pop() {
        let Ok(entries) = fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                dirs.push(e.path());
            }
        }
        let Ok(bytes) = fs::read(d.join("manifest.json")) else {
            continue;
        };
        let Ok(manifest) = serde_json::from_slice::<Manifest>(&bytes) else {
            return Some((d.join("manifest.json"), "unreadable manifest".into()));
        };
        for (name, entry) in &manifest.tables {
            let table = d.join(name);
            if !table.is_file() {
                return Some((table, "missing".into()));
            }
            let key = table.to_string_lossy().into_owned();
            let stamp = VerifyCache::stamp(&table, &entry.sha256);
            if let (Some(c), Some(s)) = (cache.as_deref(), &stamp)
                && c.entries.get(&key) == Some(s)
            {
                continue;
            }
            if let Err(e) = verify_checksum(&table) {
                if let Some(c) = cache.as_deref_mut() {
                    c.entries.remove(&key);
                }
                return Some((table, e.to_string()));
            }
            if let (Some(c), Some(s)) = (cache.as_deref_mut(), stamp) {
                c.entries.insert(key, s);
            }
        }
    }
    None
}

pub(crate) fn update_manifest(summary: &TableSummary) -> Result<()> {
    let mpath = manifest_path(&summary.path);
    let mut manifest: Manifest = match fs::read(&mpath) {
        Ok(bytes) => serde_json::from_slice(&bytes).unwrap_or_default(),
        Err(_) => Manifest::default(),
    };
    let name = summary
        .path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let p = &summary.provenance;
    manifest.tables.insert(
        name,
        ManifestEntry {
            schema: p.schema.clone(),
            version: p.version.clone(),
            config: serde_json::from_str(&p.config).unwrap_or(serde_json::Value::Null),
            inputs: p.inputs.clone(),
            content_hash: p.content_hash.clone(),
            rows: summary.rows,
            sha256: file_sha256(&summary.path)?,
        },
    );
    let mut text = serde_json::to_string_pretty(&manifest).expect("manifest serialises");
    text.push('\n');
    write_atomic(&mpath, text.as_bytes())
}

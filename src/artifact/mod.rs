//! The shared artifact layer: Parquet table I/O with `gas.*` provenance metadata, manifests, atomic
//! writes and content hashing.
//!
//! Every table gas-etl writes carries these Parquet key-value entries:
//! - `gas.schema`: the table's schema id, e.g. `transitions.v1` (see `schemas/`);
//! - `gas.version`: the crate version and, when known at build time, the git commit;
//! - `gas.config`: canonical JSON (sorted keys, no whitespace) of the stage's parameters;
//! - `gas.inputs`: canonical JSON object `{name: sha256}` of every input file;
//! - `gas.content_hash`: sha256 of schema, config and inputs. Two runs with the same inputs and config
//!   produce the same hash, and the same bytes;
//! - `gas.chunk_crc32`: the CRC32 of every column chunk, checked by every reader ([`checksum`]).

pub mod checksum;
pub mod schema;
pub mod table;
pub mod validate;

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::{self, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_schema::SchemaRef;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// Version string recorded in every artifact: crate version plus git commit when known.
pub fn tool_version() -> String {
    match option_env!("GAS_GIT_COMMIT") {
        Some(c) if !c.is_empty() => format!("{} ({})", env!("CARGO_PKG_VERSION"), c),
        _ => env!("CARGO_PKG_VERSION").to_string(),
    }
}

/// Errors of the artifact layer.
#[derive(Debug, thiserror::Error)]
pub enum ArtifactError {
    #[error("{path}: {}", io_text(source))]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{path}: writing the Parquet table failed ({source}); fix: check the disk, then rerun")]
    ParquetWrite {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },
    #[error(
        "{path}: not a readable Parquet table ({source}); fix: point at a table written by gas-etl or pyarrow"
    )]
    Parquet {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },
    #[error("{path}: Arrow error ({source})")]
    Arrow {
        path: PathBuf,
        #[source]
        source: arrow_schema::ArrowError,
    },
    #[error("{path}: {msg}")]
    Invalid { path: PathBuf, msg: String },
}

/// An I/O error in words a user can act on: a full disk, something in the way, missing permissions.
pub fn io_text(e: &io::Error) -> String {
    use io::ErrorKind as K;
    match e.kind() {
        K::StorageFull | K::QuotaExceeded => format!(
            "the disk is full ({e}); fix: free space on that disk or write the output elsewhere, then rerun \
             (what was there before is unchanged)"
        ),
        K::AlreadyExists | K::NotADirectory => format!(
            "{e}; fix: a file is in the way of a directory this path needs: remove it or choose another output"
        ),
        K::IsADirectory => format!("{e}; fix: name a file, not a directory"),
        K::PermissionDenied | K::ReadOnlyFilesystem => {
            format!("{e}; fix: check the permissions of the path, or choose another one")
        }
        _ => e.to_string(),
    }
}

impl ArtifactError {
    /// A Parquet writer's error: an I/O failure underneath (a full disk) is reported as such.
    pub fn parquet_write(path: impl Into<PathBuf>, e: parquet::errors::ParquetError) -> Self {
        let path = path.into();
        if let parquet::errors::ParquetError::External(inner) = &e
            && let Some(io) = inner.downcast_ref::<io::Error>()
        {
            return Self::Io {
                path,
                source: io::Error::new(io.kind(), io.to_string()),
            };
        }
        Self::ParquetWrite { path, source: e }
    }

    pub fn io(path: impl Into<PathBuf>, source: io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
    pub fn invalid(path: impl Into<PathBuf>, msg: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.into(),
            msg: msg.into(),
        }
    }
}

pub type Result<T, E = ArtifactError> = std::result::Result<T, E>;

/// Canonical JSON: serde_json's default map is ordered (BTreeMap), so keys come out sorted.
pub fn canonical_json<T: Serialize>(value: &T) -> String {
    let v = serde_json::to_value(value).expect("config serialises to JSON");
    serde_json::to_string(&v).expect("JSON value serialises")
}

/// Open a regular file for reading. A FIFO, a device or a directory is refused without being opened: opening
/// a FIFO waits for a writer, forever if none comes.
pub fn open_regular(path: &Path) -> io::Result<File> {
    let m = fs::metadata(path)?;
    if !m.is_file() {
        use std::os::unix::fs::FileTypeExt;
        let t = m.file_type();
        let what = if t.is_fifo() {
            "a FIFO"
        } else if t.is_dir() {
            "a directory"
        } else if t.is_socket() {
            "a socket"
        } else {
            "a device"
        };
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("not a regular file ({what}); fix: give the path of a file"),
        ));
    }
    File::open(path)
}

/// Streaming sha256 of a file, hex encoded.
pub fn file_sha256(path: &Path) -> Result<String> {
    let f = open_regular(path).map_err(|e| ArtifactError::io(path, e))?;
    let mut r = BufReader::with_capacity(1 << 20, f);
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = r.read(&mut buf).map_err(|e| ArtifactError::io(path, e))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex(&h.finalize()))
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Provenance of one table: what the `gas.*` metadata says.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Provenance {
    pub schema: String,
    pub version: String,
    /// Canonical JSON of the stage config.
    pub config: String,
    /// Input name → sha256 (or the content hash of an upstream artifact).
    pub inputs: BTreeMap<String, String>,
    pub content_hash: String,
}

impl Provenance {
    /// Build the provenance for a table from its schema id, config and input checksums.
    pub fn new<C: Serialize>(schema: &str, config: &C, inputs: BTreeMap<String, String>) -> Self {
        let config = canonical_json(config);
        let inputs_json = canonical_json(&inputs);
        let content_hash = sha256_hex(format!("{schema}\n{config}\n{inputs_json}").as_bytes());
        Self {
            schema: schema.to_string(),
            version: tool_version(),
            config,
            inputs,
            content_hash,
        }
    }

    fn key_values(&self) -> Vec<KeyValue> {
        vec![
            KeyValue::new("gas.schema".into(), self.schema.clone()),
            KeyValue::new("gas.version".into(), self.version.clone()),
            KeyValue::new("gas.config".into(), self.config.clone()),
            KeyValue::new("gas.inputs".into(), canonical_json(&self.inputs)),
            KeyValue::new("gas.content_hash".into(), self.content_hash.clone()),
        ]
    }

    /// Read the provenance back from a table's key-value metadata (None when it has none).
    pub fn from_key_values(kv: &BTreeMap<String, String>) -> Option<Self> {
        Some(Self {
            schema: kv.get("gas.schema")?.clone(),
            version: kv.get("gas.version").cloned().unwrap_or_default(),
            config: kv.get("gas.config").cloned().unwrap_or_default(),
            inputs: kv
                .get("gas.inputs")
                .and_then(|s| serde_json::from_str(s).ok())
                .unwrap_or_default(),
            content_hash: kv.get("gas.content_hash")?.clone(),
        })
    }
}

/// A file written to a temporary path in its final directory and renamed into place on `commit`.
/// Dropped without commit (error, panic), the temporary file is removed; killed, the final path is
/// never created.
pub struct AtomicFile {
    /// None once committed.
    tmp: Option<tempfile::NamedTempFile>,
    dest: PathBuf,
    /// The outermost directory this writer created for `dest`: removed again (with the empty ones below it)
    /// when the file is abandoned, so a failed command leaves no empty output directory behind.
    created: Option<PathBuf>,
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if let Some(tmp) = self.tmp.take() {
            drop(tmp);
            if let (Some(top), Some(mut d)) = (&self.created, self.dest.parent()) {
                while fs::remove_dir(d).is_ok() && d != top.as_path() {
                    match d.parent() {
                        Some(p) => d = p,
                        None => break,
                    }
                }
            }
        }
    }
}

/// Removes `.NAME.PID.*.tmp` files in `dir` left by writers of NAME whose process is gone (killed before they
/// could clean up); temporary files of live writers are left alone.
fn remove_dead_temps(dir: &Path, name: &str) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    let prefix = format!(".{name}.");
    for e in entries.flatten() {
        let file = e.file_name().to_string_lossy().into_owned();
        let Some(rest) = file
            .strip_prefix(&prefix)
            .and_then(|r| r.strip_suffix(".tmp"))
        else {
            continue;
        };
        let Some(pid) = rest.split('.').next().and_then(|p| p.parse::<i32>().ok()) else {
            continue;
        };
        let alive = pid as u32 == std::process::id() || crate::kernels::os::process_exists(pid);
        if !alive {
            let _ = fs::remove_file(e.path());
        }
    }
}

/// Refuses an output path that exists and is not a regular file: a device (`/dev/null`), a pipe, a socket or a
/// directory is never replaced.
pub fn check_replaceable(dest: &Path) -> Result<()> {
    use std::os::unix::fs::FileTypeExt;
    let Ok(meta) = fs::metadata(dest) else {
        return Ok(());
    };
    let t = meta.file_type();
    let kind = if t.is_file() {
        return Ok(());
    } else if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a named pipe"
    } else if t.is_char_device() || t.is_block_device() {
        "a device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    };
    Err(ArtifactError::invalid(
        dest,
        format!(
            "the output path is {kind}, which gas-etl never replaces; fix: write to a new or regular file path"
        ),
    ))
}

/// Refuses outputs that are one of the same command's inputs (the same file, through any path or link): the
/// output would replace the table it is computed from.
pub fn check_not_inputs(outputs: &[&Path], inputs: &[&Path]) -> Result<()> {
    use std::os::unix::fs::MetadataExt;
    let id = |p: &Path| fs::metadata(p).ok().map(|m| (m.dev(), m.ino()));
    for out in outputs {
        let Some(o) = id(out) else { continue };
        if let Some(input) = inputs.iter().find(|i| id(i) == Some(o)) {
            return Err(ArtifactError::invalid(
                out,
                format!(
                    "the output is the input {} of the same command, which it would overwrite; fix: write \
                     the output to another path",
                    input.display()
                ),
            ));
        }
    }
    Ok(())
}

impl AtomicFile {
    /// A temporary file beside `dest`, created with mode 0666 less the process's umask (what a plain
    /// `File::create` gives), so that colleagues on a shared machine can read the tables.
    pub fn create(dest: &Path) -> Result<Self> {
        check_replaceable(dest)?;
        let dir = match dest.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let created = dir
            .ancestors()
            .take_while(|a| !a.as_os_str().is_empty() && !a.exists())
            .last()
            .map(Path::to_path_buf);
        fs::create_dir_all(&dir).map_err(|e| ArtifactError::io(&dir, e))?;
        let name = dest
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        remove_dead_temps(&dir, &name);
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}.{}.", std::process::id()))
            .suffix(".tmp")
            .permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666))
            .tempfile_in(&dir)
            .map_err(|e| ArtifactError::io(&dir, e))?;
        Ok(Self {
            tmp: Some(tmp),
            dest: dest.to_path_buf(),
            created,
        })
    }

    pub fn file(&mut self) -> &mut File {
        self.tmp.as_mut().expect("not yet committed").as_file_mut()
    }

    /// fsync, rename into place, fsync the directory.
    pub fn commit(mut self) -> Result<()> {
        let dest = self.dest.clone();
        let tmp = self.tmp.as_ref().expect("not yet committed");
        tmp.as_file()
            .sync_all()
            .map_err(|e| ArtifactError::io(&dest, e))?;
        let tmp = self.tmp.take().expect("not yet committed");
        if let Err(e) = tmp.persist(&dest) {
            // put it back so that Drop removes it (and any directory this writer created)
            self.tmp = Some(e.file);
            return Err(ArtifactError::io(&dest, e.error));
        }
        if let Some(dir) = dest.parent()
            && let Ok(d) = File::open(if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            })
        {
            let _ = d.sync_all();
        }
        Ok(())
    }
}

/// Write bytes atomically.
pub fn write_atomic(dest: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = AtomicFile::create(dest)?;
    f.file()
        .write_all(bytes)
        .map_err(|e| ArtifactError::io(dest, e))?;
    f.commit()
}

/// The start of the `created_by` of every table gas-etl writes.
pub const CREATED_BY_PREFIX: &str = "gas-etl ";

/// Writer properties shared by every table: deterministic (fixed created_by, no timestamps),
/// snappy-compressed, page statistics on.
fn writer_properties(prov: &Provenance, max_row_group_rows: usize) -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_dictionary_enabled(false)
        .set_created_by(format!("{CREATED_BY_PREFIX}{}", env!("CARGO_PKG_VERSION")))
        .set_max_row_group_row_count(Some(max_row_group_rows.max(1)))
        .set_statistics_enabled(EnabledStatistics::Chunk)
        .set_key_value_metadata(Some(prov.key_values()))
        .build()
}

/// Streaming, atomic Parquet table writer.
pub struct TableWriter {
    writer: ArrowWriter<File>,
    atomic: AtomicFile,
    rows: u64,
    prov: Provenance,
}

impl TableWriter {
    pub fn create(
        dest: &Path,
        schema: SchemaRef,
        prov: Provenance,
        max_row_group_rows: usize,
    ) -> Result<Self> {
        let mut atomic = AtomicFile::create(dest)?;
        let file = atomic
            .file()
            .try_clone()
            .map_err(|e| ArtifactError::io(dest, e))?;
        let props = writer_properties(&prov, max_row_group_rows);
        // The provenance also goes into the Arrow schema's metadata, which pyarrow and polars hand to users
        // (`pq.read_table(p).schema.metadata`); the Parquet footer's key-value pairs alone are not shown.
        let schema = Arc::new(
            schema.as_ref().clone().with_metadata(
                prov.key_values()
                    .into_iter()
                    .map(|kv| (kv.key, kv.value.unwrap_or_default()))
                    .collect::<std::collections::HashMap<String, String>>(),
            ),
        );
        let writer = ArrowWriter::try_new(file, schema, Some(props))
            .map_err(|e| ArtifactError::parquet_write(dest, e))?;
        Ok(Self {
            writer,
            atomic,
            rows: 0,
            prov,
        })
    }

    pub fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        self.rows += batch.num_rows() as u64;
        self.writer
            .write(batch)
            .map_err(|e| ArtifactError::parquet_write(&self.atomic.dest, e))
    }

    /// Finish the Parquet footer (with the chunk checksums), rename into place and record the table in the
    /// directory manifest.
    pub fn finish(mut self) -> Result<TableSummary> {
        let dest = self.atomic.dest.clone();
        self.writer
            .flush()
            .map_err(|e| ArtifactError::parquet_write(&dest, e))?;
        self.writer
            .sync()
            .map_err(|e| ArtifactError::io(&dest, e))?;
        let crcs = checksum::encode(self.atomic.file(), self.writer.flushed_row_groups())
            .map_err(|e| ArtifactError::io(&dest, e))?;
        self.writer
            .append_key_value_metadata(KeyValue::new(checksum::KEY.to_string(), crcs));
        self.writer
            .close()
            .map_err(|e| ArtifactError::parquet_write(&dest, e))?;
        self.atomic.commit()?;
        let summary = TableSummary {
            path: dest.clone(),
            rows: self.rows,
            provenance: self.prov,
        };
        update_manifest(&summary)?;
        Ok(summary)
    }
}

/// What was written.
#[derive(Debug, Clone)]
pub struct TableSummary {
    pub path: PathBuf,
    pub rows: u64,
    pub provenance: Provenance,
}

/// Row-group size of tables written in one call: small enough that readers can decode row groups in parallel.
pub const WHOLE_TABLE_ROW_GROUP: usize = 1 << 17;

/// Write a whole table (one call) atomically.
pub fn write_table(
    dest: &Path,
    schema: SchemaRef,
    batches: &[RecordBatch],
    prov: Provenance,
) -> Result<TableSummary> {
    let mut w = TableWriter::create(dest, schema, prov, WHOLE_TABLE_ROW_GROUP)?;
    for b in batches {
        w.write(b)?;
    }
    w.finish()
}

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
    entries: BTreeMap<String, Verified>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Eq)]
struct Verified {
    len: u64,
    mtime_ns: u64,
    sha256: String,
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

fn update_manifest(summary: &TableSummary) -> Result<()> {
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

/// A table opened for reading: its schema, row count and gas metadata.
pub struct TableInfo {
    pub path: PathBuf,
    pub schema: SchemaRef,
    pub rows: u64,
    pub row_groups: usize,
    pub key_values: BTreeMap<String, String>,
}

impl TableInfo {
    pub fn provenance(&self) -> Option<Provenance> {
        Provenance::from_key_values(&self.key_values)
    }
}

fn builder(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    let f = open_regular(path).map_err(|e| ArtifactError::io(path, e))?;
    ParquetRecordBatchReaderBuilder::try_new(f).map_err(|e| ArtifactError::Parquet {
        path: path.to_path_buf(),
        source: e,
    })
}

pub fn table_info(path: &Path) -> Result<TableInfo> {
    let b = builder(path)?;
    let md = b.metadata().file_metadata();
    let mut key_values = BTreeMap::new();
    if let Some(kvs) = md.key_value_metadata() {
        for kv in kvs {
            key_values.insert(kv.key.clone(), kv.value.clone().unwrap_or_default());
        }
    }
    Ok(TableInfo {
        path: path.to_path_buf(),
        schema: b.schema().clone(),
        rows: md.num_rows() as u64,
        row_groups: b.metadata().num_row_groups(),
        key_values,
    })
}

/// Stream a table's record batches (its chunk checksums checked first).
pub fn open_batches(path: &Path, batch_rows: usize) -> Result<ParquetRecordBatchReader> {
    let b = builder(path)?;
    checksum::verify(path, b.metadata(), None)?;
    b.with_batch_size(batch_rows)
        .build()
        .map_err(|e| ArtifactError::Parquet {
            path: path.to_path_buf(),
            source: e,
        })
}

/// Decode every row group of a table in parallel (rayon) and return the batches in file order.
pub fn read_batches_parallel(path: &Path, batch_rows: usize) -> Result<Vec<RecordBatch>> {
    read_columns_parallel(path, None, batch_rows)
}

/// Like [`read_batches_parallel`], of the named top-level columns only (all when None), in file order; each
/// row group's chunk checksums are checked before it is decoded.
pub fn read_columns_parallel(
    path: &Path,
    columns: Option<&[&str]>,
    batch_rows: usize,
) -> Result<Vec<RecordBatch>> {
    use rayon::prelude::*;
    let first = builder(path)?;
    let groups = first.metadata().num_row_groups();
    let mask = match columns {
        None => parquet::arrow::ProjectionMask::all(),
        Some(names) => {
            let fields = first.schema().fields();
            let mut roots = Vec::with_capacity(names.len());
            for n in names {
                let i = fields.iter().position(|f| f.name() == n).ok_or_else(|| {
                    ArtifactError::invalid(
                        path,
                        format!("has no column `{n}`; fix: name one of its columns"),
                    )
                })?;
                roots.push(i);
            }
            parquet::arrow::ProjectionMask::roots(first.parquet_schema(), roots)
        }
    };
    let per_group: Vec<Result<Vec<RecordBatch>>> = (0..groups)
        .into_par_iter()
        .map(|g| {
            let b = builder(path)?;
            checksum::verify(path, b.metadata(), Some(&[g]))?;
            let reader = b
                .with_row_groups(vec![g])
                .with_projection(mask.clone())
                .with_batch_size(batch_rows)
                .build()
                .map_err(|e| ArtifactError::Parquet {
                    path: path.to_path_buf(),
                    source: e,
                })?;
            reader
                .map(|b| {
                    b.map_err(|e| ArtifactError::Arrow {
                        path: path.to_path_buf(),
                        source: e,
                    })
                })
                .collect()
        })
        .collect();
    let mut out = Vec::new();
    for g in per_group {
        out.extend(g?);
    }
    Ok(out)
}

/// The provenance of an existing table when it is up to date for `content_hash`.
///
/// Up to date means: a regular file whose footer carries `content_hash`, listed in its directory's
/// `manifest.json` with the file's current sha256. A table whose manifest entry is missing (a writer killed
/// between the two renames) or whose bytes changed since is rebuilt.
pub fn up_to_date(path: &Path, content_hash: &str) -> Option<Provenance> {
    // never open a pipe or device to look (that can block forever); the writer then refuses the path
    if !fs::metadata(path).is_ok_and(|m| m.is_file()) {
        return None;
    }
    let info = table_info(path).ok()?;
    let p = info.provenance()?;
    if p.content_hash != content_hash {
        return None;
    }
    let manifest: Manifest = serde_json::from_slice(&fs::read(manifest_path(path)).ok()?).ok()?;
    let name = path.file_name()?.to_string_lossy().into_owned();
    let entry = manifest.tables.get(&name)?;
    (entry.content_hash == content_hash && file_sha256(path).ok()? == entry.sha256).then_some(p)
}

/// Check that every path is an up-to-date artifact for `content_hash`.
pub fn all_up_to_date(paths: &[&Path], content_hash: &str) -> bool {
    paths.iter().all(|p| up_to_date(p, content_hash).is_some())
}

/// A convenience: Arc a schema.
pub fn schema_ref(s: arrow_schema::Schema) -> SchemaRef {
    Arc::new(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn verified_tables_are_not_hashed_again_until_they_change() {
        use std::io::{Seek, SeekFrom, Write as _};
        let dir = tempfile::tempdir().unwrap();
        let t = dir.path().join("t.parquet");
        let schema = schema_ref(arrow_schema::Schema::new(vec![arrow_schema::Field::new(
            "a",
            arrow_schema::DataType::UInt32,
            false,
        )]));
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![Arc::new(arrow_array::UInt32Array::from_iter_values(
                0..1000,
            ))],
        )
        .unwrap();
        write_table(
            &t,
            schema,
            &[batch],
            Provenance::new("t.v1", &1, BTreeMap::new()),
        )
        .unwrap();
        let mut cache = VerifyCache::default();
        assert_eq!(damaged_table(dir.path(), Some(&mut cache)), None);
        assert_eq!(cache.len(), 1);
        // same size, same mtime: trusted without hashing (the damage goes unseen, as with make)
        let mtime = fs::metadata(&t).unwrap().modified().unwrap();
        let mut f = fs::OpenOptions::new().write(true).open(&t).unwrap();
        f.seek(SeekFrom::Start(100)).unwrap();
        f.write_all(&[0xAB; 8]).unwrap();
        f.set_modified(mtime).unwrap();
        drop(f);
        assert_eq!(damaged_table(dir.path(), Some(&mut cache)), None);
        assert!(
            damaged_table(dir.path(), None).is_some(),
            "without the cache the damage is found"
        );
        // a newer mtime makes it hash again, and the damage is found
        let f = fs::OpenOptions::new().write(true).open(&t).unwrap();
        f.set_modified(mtime + std::time::Duration::from_secs(1))
            .unwrap();
        drop(f);
        let (p, why) = damaged_table(dir.path(), Some(&mut cache)).unwrap();
        assert_eq!(p, t);
        assert!(why.contains("differs"), "{why}");
        assert_eq!(cache.len(), 0);
        // the cache round-trips through its file, dropping entries of files that are gone
        let cpath = dir.path().join("verified.json");
        let mut c2 = VerifyCache::default();
        c2.entries.insert(
            "/nonexistent/x.parquet".into(),
            Verified {
                len: 1,
                mtime_ns: 1,
                sha256: "x".into(),
            },
        );
        c2.save(&cpath).unwrap();
        assert!(VerifyCache::load(&cpath).is_empty());
    }

    #[derive(Serialize)]
    struct Cfg {
        b: u32,
        a: &'static str,
    }

    #[test]
    fn canonical_json_sorts_keys() {
        assert_eq!(canonical_json(&Cfg { b: 1, a: "x" }), r#"{"a":"x","b":1}"#);
    }

    #[test]
    fn content_hash_depends_on_config_and_inputs() {
        let mut inputs = BTreeMap::new();
        inputs.insert("input".to_string(), "abc".to_string());
        let p1 = Provenance::new("t.v1", &Cfg { b: 1, a: "x" }, inputs.clone());
        let p2 = Provenance::new("t.v1", &Cfg { b: 2, a: "x" }, inputs.clone());
        let p3 = Provenance::new("t.v1", &Cfg { b: 1, a: "x" }, inputs);
        assert_ne!(p1.content_hash, p2.content_hash);
        assert_eq!(p1.content_hash, p3.content_hash);
    }

    #[test]
    fn outputs_take_the_umask_mode_and_special_files_are_refused() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.json");
        // SAFETY: umask only changes the mode of files created while it is set.
        let old = unsafe { libc::umask(0o022) };
        let r = write_atomic(&path, b"{}");
        // SAFETY: as above, restoring the previous mask.
        unsafe { libc::umask(old) };
        r.unwrap();
        let mode = fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o644, "mode {mode:o}");
        // a named pipe is neither opened (that would block) nor replaced
        let fifo = dir.path().join("pipe");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a plain mkfifo(3) call on a NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
        assert!(up_to_date(&fifo, "x").is_none());
        let e = write_atomic(&fifo, b"{}").unwrap_err().to_string();
        assert!(e.contains("named pipe") && e.contains("fix:"), "{e}");
        assert!(std::os::unix::fs::FileTypeExt::is_fifo(
            &fs::metadata(&fifo).unwrap().file_type()
        ));
        let e = write_atomic(dir.path(), b"{}").unwrap_err().to_string();
        assert!(e.contains("a directory"), "{e}");
    }

    #[test]
    fn dead_writers_temp_files_are_cleaned_and_a_table_needs_its_manifest_entry() {
        let dir = tempfile::tempdir().unwrap();
        // a pid that cannot be running (above the kernel's pid_max limit of 2^22)
        let dead = dir.path().join(".t.json.4194305.abc123.tmp");
        let live = dir
            .path()
            .join(format!(".t.json.{}.def456.tmp", std::process::id()));
        let other = dir.path().join(".u.json.4194305.abc123.tmp");
        for p in [&dead, &live, &other] {
            fs::write(p, b"partial").unwrap();
        }
        write_atomic(&dir.path().join("t.json"), b"{}").unwrap();
        assert!(!dead.exists(), "a dead writer's temp file is left");
        assert!(
            live.exists() && other.exists(),
            "a live writer's or another file's temp was removed"
        );
        // a table is up to date only with its manifest entry and unchanged bytes
        let schema = schema_ref(arrow_schema::Schema::new(vec![arrow_schema::Field::new(
            "x",
            arrow_schema::DataType::UInt32,
            false,
        )]));
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![Arc::new(arrow_array::UInt32Array::from(vec![1, 2, 3]))],
        )
        .unwrap();
        let table = dir.path().join("x.parquet");
        let prov = Provenance::new("x.v1", &Cfg { b: 1, a: "a" }, BTreeMap::new());
        let hash = prov.content_hash.clone();
        write_table(&table, schema, &[batch], prov).unwrap();
        assert!(up_to_date(&table, &hash).is_some());
        fs::remove_file(manifest_path(&table)).unwrap();
        assert!(
            up_to_date(&table, &hash).is_none(),
            "a table without its manifest entry is up to date"
        );
    }

    #[test]
    fn an_output_may_not_be_an_input() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.parquet"), dir.path().join("b.parquet"));
        fs::write(&a, b"x").unwrap();
        let via = dir.path().join("./sub/../a.parquet");
        fs::create_dir(dir.path().join("sub")).unwrap();
        let e = check_not_inputs(&[&via], &[&b, &a])
            .unwrap_err()
            .to_string();
        assert!(e.contains("overwrite") && e.contains("a.parquet"), "{e}");
        assert!(
            check_not_inputs(&[&b], &[&a]).is_ok(),
            "a new output is fine"
        );
    }

    #[test]
    fn atomic_file_leaves_nothing_when_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("x.parquet");
        {
            let mut f = AtomicFile::create(&dest).unwrap();
            f.file().write_all(b"partial").unwrap();
        }
        assert!(!dest.exists());
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
        write_atomic(&dest, b"done").unwrap();
        assert_eq!(fs::read(&dest).unwrap(), b"done");
    }
}

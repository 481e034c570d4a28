//! The shared artifact layer, one job per module: content hashing and provenance ([`provenance`]), atomic
//! files ([`atomic`]), Parquet writing ([`writer`]), manifests and damage checks ([`manifest`]), reading
//! ([`read`]), the stages' shared write skeleton and outcome ([`stage`]); with the column checksums ([`checksum`]), schemas ([`schema`]), column access ([`table`]) and
//! `gas-etl validate` ([`validate`]). Every item is re-exported here (`artifact::TableWriter`, …).
//!
//! Every table gas-etl writes carries these Parquet key-value entries:
//! - `gas.schema`: the table's schema id, e.g. `transitions.v1` (see `schemas/`);
//! - `gas.version`: the crate version and, when known at build time, the git commit;
//! - `gas.config`: canonical JSON (sorted keys, no whitespace) of the stage's parameters;
//! - `gas.inputs`: canonical JSON object `{name: sha256}` of every input file;
//! - `gas.content_hash`: sha256 of schema, config and inputs. Two runs with the same inputs and config
//!   produce the same hash, and the same bytes;
//! - `gas.chunk_crc32`: the CRC32 of every column chunk, checked by every reader ([`checksum`]).

pub mod atomic;
pub mod checksum;
pub mod manifest;
pub mod provenance;
pub mod read;
pub mod schema;
pub mod stage;
pub mod table;
pub mod validate;
pub mod writer;

pub use atomic::*;
pub use manifest::*;
pub use provenance::*;
pub use read::*;
pub use stage::{Outcome, current};
pub use writer::*;

use std::fs::{self, File};
use std::io;
use std::path::{Path, PathBuf};

use serde::Serialize;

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

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::io::Write;
    use std::sync::Arc;

    use arrow_array::RecordBatch;

    use super::manifest::Verified;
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

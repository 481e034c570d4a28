//! Reading tables: schema, row count and gas metadata, record batches (in parallel by row group), and
//! whether a table is up to date for a content hash.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_schema::SchemaRef;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};

use super::*;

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

pub(crate) fn builder(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>> {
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

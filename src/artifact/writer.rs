//! Writing Parquet tables: deterministic writer properties, provenance in the footer, the column-chunk
//! checksums, and the manifest entry of every table written.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_schema::SchemaRef;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};

use super::*;

/// The start of the `created_by` of every table gas-etl writes.
pub const CREATED_BY_PREFIX: &str = "gas-etl ";

/// Writer properties shared by every table: deterministic (fixed created_by, no timestamps),
/// snappy-compressed, page statistics on.
pub(crate) fn writer_properties(prov: &Provenance, max_row_group_rows: usize) -> WriterProperties {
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

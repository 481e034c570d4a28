//! Self-checking tables: the CRC32 of every column chunk, kept in the table's own footer.
//!
//! A Parquet page whose bytes were changed on disk often still decodes, to other values. The manifest beside
//! a table catches that, but a table copied on its own travels without it. So every table gas-etl writes also
//! records, under the footer key [`KEY`], the CRC32 (the checksum the Parquet format uses for its pages) of each
//! column chunk's bytes (its page headers and pages, dictionary included), and every reader of the table's data
//! checks the chunks it reads before decoding them. The value is one group per row group, separated by `;`,
//! each a comma-separated list of 8-digit hexadecimal CRC32s, one per leaf column in schema order.
//!
//! A table without the key (written by another tool, or by gas-etl before the key existed) is read as before.
//! This is a check against damage, not against tampering: anyone who rewrites a table can rewrite its footer.

use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::Path;

use parquet::file::metadata::{ColumnChunkMetaData, ParquetMetaData, RowGroupMetaData};

use super::{ArtifactError, Result};

/// The footer key that holds the chunk checksums.
pub const KEY: &str = "gas.chunk_crc32";

/// The bytes of one column chunk.
fn chunk_bytes(file: &File, chunk: &ColumnChunkMetaData, buf: &mut Vec<u8>) -> std::io::Result<()> {
    let (start, len) = chunk.byte_range();
    buf.resize(len as usize, 0);
    file.read_exact_at(buf, start)
}

/// The footer value for `row_groups`, whose bytes are already in `file`.
pub(crate) fn encode(file: &File, row_groups: &[RowGroupMetaData]) -> std::io::Result<String> {
    let mut buf = Vec::new();
    let mut groups = Vec::with_capacity(row_groups.len());
    for rg in row_groups {
        let mut crcs = Vec::with_capacity(rg.num_columns());
        for chunk in rg.columns() {
            chunk_bytes(file, chunk, &mut buf)?;
            crcs.push(format!("{:08x}", crc32fast::hash(&buf)));
        }
        groups.push(crcs.join(","));
    }
    Ok(groups.join(";"))
}

/// The recorded checksums of a table, by row group and leaf column, or None for a table without them. Only
/// gas-etl's own files are checked: a table another tool rewrote (pyarrow, polars, DuckDB) may carry the key
/// over from the file it read, with the checksums of that file's bytes.
fn recorded(path: &Path, md: &ParquetMetaData) -> Result<Option<Vec<Vec<u32>>>> {
    if !md
        .file_metadata()
        .created_by()
        .is_some_and(|c| c.starts_with(super::CREATED_BY_PREFIX))
    {
        return Ok(None);
    }
    let Some(value) = md
        .file_metadata()
        .key_value_metadata()
        .and_then(|kvs| kvs.iter().find(|kv| kv.key == KEY))
        .map(|kv| kv.value.clone().unwrap_or_default())
    else {
        return Ok(None);
    };
    let damaged = || {
        ArtifactError::invalid(
            path,
            format!(
                "its footer's `{KEY}` entry does not list one checksum per column chunk: the footer was damaged \
                 since it was written; fix: rebuild the table (rerun its command with --force, or `gas-etl run … \
                 --force STAGE`)"
            ),
        )
    };
    let groups: Vec<Vec<u32>> = if value.is_empty() {
        Vec::new()
    } else {
        value
            .split(';')
            .map(|g| {
                g.split(',')
                    .map(|h| u32::from_str_radix(h, 16).map_err(|_| damaged()))
                    .collect::<Result<Vec<u32>>>()
            })
            .collect::<Result<_>>()?
    };
    let shape_ok = groups.len() == md.num_row_groups()
        && groups
            .iter()
            .zip(md.row_groups())
            .all(|(g, rg)| g.len() == rg.num_columns());
    if !shape_ok {
        return Err(damaged());
    }
    Ok(Some(groups))
}

/// Check the chunks of the given row groups (all when None) against the checksums in the footer.
pub fn verify(path: &Path, md: &ParquetMetaData, row_groups: Option<&[usize]>) -> Result<()> {
    let Some(groups) = recorded(path, md)? else {
        return Ok(());
    };
    let file = super::open_regular(path).map_err(|e| ArtifactError::io(path, e))?;
    let all: Vec<usize> = (0..md.num_row_groups()).collect();
    let mut buf = Vec::new();
    for &r in row_groups.unwrap_or(&all) {
        let rg = md.row_group(r);
        for (c, chunk) in rg.columns().iter().enumerate() {
            chunk_bytes(&file, chunk, &mut buf).map_err(|e| ArtifactError::io(path, e))?;
            let actual = crc32fast::hash(&buf);
            let expected = groups[r][c];
            if actual != expected {
                let column = chunk.column_descr().path().parts()[0].clone();
                return Err(ArtifactError::invalid(
                    path,
                    format!(
                        "column `{column}` (row group {r}) fails its checksum: its bytes have CRC32 {actual:08x}, \
                         not the {expected:08x} recorded in the footer when it was written, so the file was \
                         damaged since; fix: rebuild the table (rerun its command with --force, or `gas-etl run … \
                         --force STAGE`) or copy it again from where it came"
                    ),
                ));
            }
        }
    }
    Ok(())
}

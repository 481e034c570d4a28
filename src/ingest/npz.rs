//! Streaming reader of `.npz` archives (numpy `savez` / `savez_compressed`): the zip container is read with
//! the `zip` crate, each member's `.npy` header with `npyz`; the array body is streamed in row chunks.

use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;
use std::sync::mpsc::SyncSender;

use npyz::{DType, NpyHeader, Order};

/// Element type of an `.npy` array, as far as gas-etl needs to know it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NpyDtype {
    F32,
    F64,
    U8,
    Bool,
    I64,
    I32,
    Other,
}

impl NpyDtype {
    fn from_descr(descr: &str) -> Self {
        match descr {
            "<f4" => Self::F32,
            "<f8" => Self::F64,
            "|u1" | "<u1" => Self::U8,
            "|b1" | "<b1" => Self::Bool,
            "<i8" => Self::I64,
            "<i4" => Self::I32,
            _ => Self::Other,
        }
    }
    pub fn size(self) -> usize {
        match self {
            Self::F32 | Self::I32 => 4,
            Self::F64 | Self::I64 => 8,
            Self::U8 | Self::Bool => 1,
            Self::Other => 0,
        }
    }
}

/// Header of one array in the archive.
#[derive(Debug, Clone)]
pub struct ArrayHeader {
    /// Key without `.npy`.
    pub key: String,
    pub dtype: NpyDtype,
    /// numpy descr, e.g. `<f4`.
    pub descr: String,
    pub shape: Vec<u64>,
    pub fortran: bool,
}

impl ArrayHeader {
    /// Number of rows (first dimension; 0-d arrays have none).
    pub fn rows(&self) -> u64 {
        self.shape.first().copied().unwrap_or(0)
    }
    /// Elements per row.
    pub fn row_elems(&self) -> usize {
        self.shape.iter().skip(1).product::<u64>() as usize
    }
    pub fn row_bytes(&self) -> usize {
        self.row_elems() * self.dtype.size()
    }
}

/// Errors reading an archive; the caller adds which file and how to fix it.
#[derive(Debug, thiserror::Error)]
pub enum NpzError {
    #[error("the file is empty (0 bytes)")]
    Empty,
    #[error("not a valid .npz (zip) archive: {0}")]
    Zip(String),
    #[error("key `{key}`: cannot read the .npy data: {msg}")]
    Member { key: String, msg: String },
    #[error("cannot open: {0}")]
    Io(std::io::Error),
}

fn open_archive(path: &Path) -> Result<zip::ZipArchive<BufReader<File>>, NpzError> {
    let f = crate::artifact::open_regular(path).map_err(NpzError::Io)?;
    let len = f.metadata().map_err(NpzError::Io)?.len();
    if len == 0 {
        return Err(NpzError::Empty);
    }
    zip::ZipArchive::new(BufReader::new(f)).map_err(|e| NpzError::Zip(e.to_string()))
}

fn member_err(key: &str, e: impl std::fmt::Display) -> NpzError {
    NpzError::Member {
        key: key.to_string(),
        msg: e.to_string(),
    }
}

fn parse_header(key: &str, r: &mut impl Read) -> Result<ArrayHeader, NpzError> {
    let h = NpyHeader::from_reader(r).map_err(|e| member_err(key, e))?;
    let descr = match h.dtype() {
        DType::Plain(ts) => ts.to_string(),
        other => other.descr().to_string(),
    };
    Ok(ArrayHeader {
        key: key.to_string(),
        dtype: NpyDtype::from_descr(&descr),
        descr,
        shape: h.shape().to_vec(),
        fortran: h.order() == Order::Fortran,
    })
}

/// Read the header of every `.npy` member of the archive.
pub fn list_arrays(path: &Path) -> Result<Vec<ArrayHeader>, NpzError> {
    let mut ar = open_archive(path)?;
    let names: Vec<String> = ar
        .file_names()
        .map(|n| n.map(|n| n.into_owned()))
        .collect::<Result<_, _>>()
        .map_err(|e| NpzError::Zip(e.to_string()))?;
    let mut out = Vec::new();
    for name in names {
        let Some(key) = name.strip_suffix(".npy") else {
            continue;
        };
        let mut member = ar.by_name(&name).map_err(|e| member_err(key, e))?;
        out.push(parse_header(key, &mut member)?);
    }
    out.sort_by(|a, b| a.key.cmp(&b.key));
    Ok(out)
}

/// Stream the rows of one array in chunks of `chunk_rows` rows (raw little-endian bytes), sending each
/// chunk to `tx`. Stops early (Ok) when the receiver hangs up.
pub fn stream_rows(
    path: &Path,
    key: &str,
    chunk_rows: usize,
    tx: SyncSender<Result<Vec<u8>, NpzError>>,
) {
    let run = || -> Result<(), NpzError> {
        let mut ar = open_archive(path)?;
        let mut member = ar
            .by_name(&format!("{key}.npy"))
            .map_err(|e| member_err(key, e))?;
        let h = parse_header(key, &mut member)?;
        let row_bytes = h.row_bytes();
        let mut remaining = h.rows() as usize;
        while remaining > 0 {
            let n = remaining.min(chunk_rows);
            let mut buf = vec![0u8; n * row_bytes];
            member.read_exact(&mut buf).map_err(|e| {
                member_err(
                    key,
                    format!("{e} (the archive member is truncated or corrupt)"),
                )
            })?;
            remaining -= n;
            if tx.send(Ok(buf)).is_err() {
                return Ok(());
            }
        }
        // Read to the end so that the zip reader verifies the member's CRC.
        let mut rest = Vec::new();
        member.read_to_end(&mut rest).map_err(|e| {
            member_err(
                key,
                format!("{e} (the archive member is truncated or corrupt)"),
            )
        })?;
        Ok(())
    };
    if let Err(e) = run() {
        let _ = tx.send(Err(e));
    }
}

//! The embeddings table (`embeddings.v1`) as the graph stages see it: ψ rows in dataset order, held as one
//! contiguous f32 array, plus the exact distance every graph decision uses.

use std::path::{Path, PathBuf};

use std::sync::Arc;

use arrow_array::{ArrayRef, FixedSizeListArray, Float32Array, RecordBatch, UInt32Array};
use arrow_schema::{DataType, Field};

use crate::artifact::schema;
use crate::artifact::table::{self, ColumnError, OrderChecker};
use crate::artifact::{self, ArtifactError, Provenance, TableSummary};

/// Errors reading a ψ table.
#[derive(Debug, thiserror::Error)]
pub enum EmbeddingsError {
    #[error(
        "{path}: {source}; fix: the table needs `episode` UInt32, `t` UInt32 and `psi` FixedSizeList<Float32, D> (schemas/embeddings.v1.json)"
    )]
    Column {
        path: PathBuf,
        #[source]
        source: ColumnError,
    },
    #[error("{path}: row {row}: {msg}; fix: sort the table by trajectory, then t (dataset order)")]
    Order {
        path: PathBuf,
        row: u64,
        msg: String,
    },
    #[error(
        "{path}: row {row}: `psi` holds a non-finite value; fix: re-embed with a TDR checkpoint that trained without NaN"
    )]
    NonFinite { path: PathBuf, row: u64 },
    #[error("{path}: the table is empty; fix: embed a non-empty transitions table")]
    Empty { path: PathBuf },
    #[error(
        "{path}: `psi` has width {found} but {expected} was expected; fix: use tables built from the same embedding"
    )]
    Width {
        path: PathBuf,
        found: usize,
        expected: usize,
    },
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
}

/// ψ of every state, in dataset order.
#[derive(Debug, Clone)]
pub struct Embeddings {
    pub episode: Vec<u32>,
    pub t: Vec<u32>,
    /// Row-major, `len() * dim` values.
    pub psi: Vec<f32>,
    pub dim: usize,
}

impl Embeddings {
    pub fn len(&self) -> usize {
        self.episode.len()
    }
    pub fn is_empty(&self) -> bool {
        self.episode.is_empty()
    }
    pub fn row(&self, i: usize) -> &[f32] {
        &self.psi[i * self.dim..(i + 1) * self.dim]
    }
    /// Trajectory boundaries: trajectory k is rows `starts[k]..starts[k + 1]`.
    pub fn trajectory_starts(&self) -> Vec<usize> {
        table::trajectory_starts(&self.episode)
    }

    /// Build from parts, checking order and finiteness (used by tests and by tools that embed in memory).
    pub fn from_parts(
        path: &Path,
        episode: Vec<u32>,
        t: Vec<u32>,
        psi: Vec<f32>,
        dim: usize,
    ) -> Result<Self, EmbeddingsError> {
        let e = Self {
            episode,
            t,
            psi,
            dim,
        };
        e.check(path)?;
        Ok(e)
    }

    fn check(&self, path: &Path) -> Result<(), EmbeddingsError> {
        if self.is_empty() {
            return Err(EmbeddingsError::Empty {
                path: path.to_path_buf(),
            });
        }
        let mut oc = OrderChecker::default();
        for (&e, &t) in self.episode.iter().zip(&self.t) {
            oc.push(e, t).map_err(|v| EmbeddingsError::Order {
                path: path.to_path_buf(),
                row: v.row,
                msg: v.msg,
            })?;
        }
        // a branch-free pass first; locate the row only when something is wrong
        if !self.psi.iter().fold(true, |ok, x| ok & x.is_finite()) {
            let i = self.psi.iter().position(|x| !x.is_finite()).unwrap_or(0) / self.dim;
            return Err(EmbeddingsError::NonFinite {
                path: path.to_path_buf(),
                row: i as u64,
            });
        }
        Ok(())
    }
}

/// Read an embeddings table (extra columns are ignored).
pub fn read(path: &Path) -> Result<Embeddings, EmbeddingsError> {
    let info = artifact::table_info(path)?;
    let col = |source| EmbeddingsError::Column {
        path: path.to_path_buf(),
        source,
    };
    let dim = match info.schema.field_with_name("psi") {
        Ok(f) => table::f32_list_width(f.data_type(), "psi").map_err(col)?,
        Err(_) => return Err(col(ColumnError::Missing("psi".into()))),
    };
    let n = info.rows as usize;
    let mut e = Embeddings {
        episode: Vec::with_capacity(n),
        t: Vec::with_capacity(n),
        psi: Vec::with_capacity(n * dim),
        dim,
    };
    for batch in artifact::read_batches_parallel(path, 1 << 17)? {
        let batch: RecordBatch = batch;
        table::extend_u32(&batch, "episode", &mut e.episode).map_err(col)?;
        table::extend_u32(&batch, "t", &mut e.t).map_err(col)?;
        table::extend_f32_list(&batch, "psi", &mut e.psi).map_err(col)?;
    }
    e.check(path)?;
    Ok(e)
}

/// Write an embeddings table (`embeddings.v1`).
pub fn write(
    emb: &Embeddings,
    out: &Path,
    prov: Provenance,
) -> Result<TableSummary, ArtifactError> {
    let item = Arc::new(Field::new("item", DataType::Float32, false));
    let cols: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(emb.episode.clone())),
        Arc::new(UInt32Array::from(emb.t.clone())),
        Arc::new(FixedSizeListArray::new(
            item,
            emb.dim as i32,
            Arc::new(Float32Array::from(emb.psi.clone())),
            None,
        )),
    ];
    let batch = RecordBatch::try_new(schema::embeddings(emb.dim), cols).map_err(|source| {
        ArtifactError::Arrow {
            path: out.to_path_buf(),
            source,
        }
    })?;
    artifact::write_table(out, schema::embeddings(emb.dim), &[batch], prov)
}

/// The distance every graph decision is made with: Euclidean, in f64 arithmetic on the f32 inputs. The sum
/// of squares is accumulated in 8 fixed lanes (element k goes to lane k mod 8) and the lanes are added in a
/// fixed order, so the result is the same on every machine and the compiler can vectorise it. Every fast
/// path and every brute-force twin uses this function.
#[inline]
pub fn dist(a: &[f32], b: &[f32]) -> f64 {
    dist2(a, b).sqrt()
}

/// Squared distance in f64 (same summation order as [`dist`]).
#[inline]
pub fn dist2(a: &[f32], b: &[f32]) -> f64 {
    debug_assert_eq!(a.len(), b.len());
    let mut lanes = [0.0f64; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            let d = x[k] as f64 - y[k] as f64;
            lanes[k] += d * d;
        }
    }
    for (k, (x, y)) in ra.iter().zip(rb).enumerate() {
        let d = *x as f64 - *y as f64;
        lanes[k] += d * d;
    }
    ((lanes[0] + lanes[4]) + (lanes[1] + lanes[5]))
        + ((lanes[2] + lanes[6]) + (lanes[3] + lanes[7]))
}

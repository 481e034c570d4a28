//! `gas-etl ingest`: an OGBench `.npz` dataset → `transitions.parquet` (schema `transitions.v1`).
//!
//! Layouts (docs/method.md, Ingest):
//! - **regular** (what GAS uses): each episode's last stored row is dropped, `next_observation[t] =
//!   observation[t+1]`, `terminal` is true on the last remaining transition of each trajectory. A 5000×201-row
//!   stitch file gives 1,000,000 transitions in 5,000 trajectories of 200 — exactly `ogbench.load_dataset`.
//! - **compact**: every stored row is kept; `valid` is false on each episode's last stored row (whose successor
//!   was never recorded; its `next_observation` repeats its own observation) and `terminal` is true there.
//!
//! The archive is streamed: one thread per array decompresses its member in row chunks, so memory stays
//! bounded by a few chunks plus one Parquet row group whatever the file size.

mod identity;
pub mod npz;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, sync_channel};

use arrow_array::{ArrayRef, BooleanArray, FixedSizeListArray, RecordBatch, UInt32Array};
use arrow_array::{Float32Array, Int64Array, UInt8Array};
use arrow_schema::{Field, SchemaRef};
use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::Serialize;

use crate::artifact::schema::{self, Elem, ExtraColumn};
use crate::artifact::{self, ArtifactError, Provenance, TableSummary, TableWriter};
use crate::params::ParamError;
use crate::settings;
pub use identity::{check_env_shapes, check_maze_content};
use npz::{ArrayHeader, NpyDtype, NpzError};

/// Output file name inside the output directory.
pub const TABLE: &str = "transitions.parquet";

/// Errors of `ingest`. Every message names the file, the key and the fix.
#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error(
        "{file}: {source}; fix: the file is truncated or corrupt, regenerate it with scripts/ogbench-generate.sh or copy it again"
    )]
    Archive {
        file: PathBuf,
        #[source]
        source: NpzError,
    },
    #[error(
        "{file}: missing key `{key}`; fix: an OGBench dataset needs `observations`, `actions` and `terminals` (arrays saved with np.savez)"
    )]
    MissingKey { file: PathBuf, key: String },
    #[error(
        "{file}: key `{key}` has dtype {found}, expected {expected}; fix: save it with .astype({fix_dtype})"
    )]
    Dtype {
        file: PathBuf,
        key: String,
        found: String,
        expected: String,
        fix_dtype: String,
    },
    #[error(
        "{file}: {detail}; fix: this file is not a {dataset} dataset: point the pipeline at the right file (data_dir, file) or set `dataset` to the file's own"
    )]
    NotThisDataset {
        file: PathBuf,
        dataset: String,
        /// Which key, its row shape, the environment's, and the families the found width belongs to.
        detail: String,
    },
    #[error("{file}: key `{key}` has shape {shape:?}, {msg}; fix: {fix}")]
    Shape {
        file: PathBuf,
        key: String,
        shape: Vec<u64>,
        msg: String,
        fix: String,
    },
    #[error(
        "{file}: key `{key}` has {found} rows but `observations` has {expected}; fix: every array must have one row per stored step"
    )]
    Length {
        file: PathBuf,
        key: String,
        found: u64,
        expected: u64,
    },
    #[error("{file}: the dataset has no rows; fix: point --input at a non-empty dataset")]
    NoRows { file: PathBuf },
    #[error(
        "{file}: key `{key}` row {row} holds a non-finite value ({value}); fix: clean the dataset, or pass --allow-nonfinite to keep it"
    )]
    NonFinite {
        file: PathBuf,
        key: String,
        row: u64,
        value: f32,
    },
    #[error(
        "{file}: key `terminals`: the last row ({row}) is not terminal, so its episode never ends; fix: the file is cut short, regenerate it or set terminals[-1] = 1"
    )]
    LastNotTerminal { file: PathBuf, row: u64 },
    #[error(
        "{file}: key `terminals`: row {row} holds {value}, but a terminal flag must be exactly 0 or 1; fix: \
         write the flags as 0/1 (e.g. `terminals.astype(np.float32)` of a boolean array)"
    )]
    TerminalValue {
        file: PathBuf,
        row: u64,
        value: String,
    },
    #[error(
        "{file}: key `terminals`: no transitions remain in the regular layout (every episode has one row); fix: use --layout compact"
    )]
    NoTransitions { file: PathBuf },
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
}

/// Which layout to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// Drop each episode's last row (as GAS and `ogbench.load_dataset` do).
    Regular,
    /// Keep every row and add `valid`.
    Compact,
}

impl std::str::FromStr for Layout {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "regular" => Ok(Self::Regular),
            "compact" => Ok(Self::Compact),
            _ => Err(format!(
                "`{s}` is not a layout: use regular (the GAS default) or compact"
            )),
        }
    }
}

/// Unchecked parameters, as typed on the command line or in a pipeline file.
#[derive(
    Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, documented::DocumentedFields,
)]
#[serde(deny_unknown_fields)]
pub struct IngestParams {
    /// `regular`: drop each episode's last row (as `ogbench.load_dataset`, GAS); `compact`: keep every row and add
    /// `valid`.
    pub layout: Layout,
    /// Keep NaN / ±inf values instead of refusing the file.
    pub allow_nonfinite: bool,
}

impl Default for IngestParams {
    fn default() -> Self {
        Self {
            layout: Layout::Regular,
            allow_nonfinite: false,
        }
    }
}

/// Checked configuration; this is what is written into `gas.config`.
#[derive(Debug, Clone, Serialize)]
pub struct IngestConfig {
    pub layout: Layout,
    pub allow_nonfinite: bool,
}

impl IngestParams {
    pub fn check(&self) -> Result<IngestConfig, ParamError> {
        Ok(IngestConfig {
            layout: self.layout,
            allow_nonfinite: self.allow_nonfinite,
        })
    }
}

/// What `ingest` did.
pub type Outcome = artifact::Outcome<TableSummary>;

/// One input array and how it maps to the output.
#[derive(Debug, Clone)]
struct Column {
    header: ArrayHeader,
    elem: Elem,
}

/// Validate the archive's headers (keys, dtypes, shapes, lengths) before reading any data.
/// The dataset keys ingest reads; any other key is ignored with a warning.
const KNOWN_KEYS: [&str; 6] = [
    "observations",
    "actions",
    "terminals",
    "qpos",
    "qvel",
    "button_states",
];

fn dtype_err(file: &Path, h: &ArrayHeader, expected: &str, fix: &str) -> IngestError {
    IngestError::Dtype {
        file: file.to_path_buf(),
        key: h.key.clone(),
        found: h.descr.clone(),
        expected: expected.into(),
        fix_dtype: fix.into(),
    }
}

fn shape_err(file: &Path, h: &ArrayHeader, msg: &str, fix: &str) -> IngestError {
    IngestError::Shape {
        file: file.to_path_buf(),
        key: h.key.clone(),
        shape: h.shape.clone(),
        msg: msg.into(),
        fix: fix.into(),
    }
}

/// The optional per-step arrays that become extra columns (`qpos`, `qvel`, `button_states`), checked.
fn extra_columns(file: &Path, headers: &[ArrayHeader]) -> Result<Vec<Column>, IngestError> {
    let mut extras = Vec::new();
    for (key, want) in [
        ("qpos", Elem::F32),
        ("qvel", Elem::F32),
        ("button_states", Elem::I64),
    ] {
        let Some(h) = headers.iter().find(|h| h.key == key).cloned() else {
            continue;
        };
        let ok = matches!(
            (want, h.dtype),
            (Elem::F32, NpyDtype::F32) | (Elem::I64, NpyDtype::I64)
        );
        if !ok {
            let (exp, fix) = if want == Elem::F32 {
                ("float32 (<f4)", "np.float32")
            } else {
                ("int64 (<i8)", "np.int64")
            };
            return Err(dtype_err(file, &h, exp, fix));
        }
        if h.shape.is_empty() || h.row_elems() == 0 {
            return Err(shape_err(
                file,
                &h,
                "expected (N, K)",
                "store one vector per row",
            ));
        }
        extras.push(Column {
            header: h,
            elem: want,
        });
    }
    Ok(extras)
}

fn plan(
    file: &Path,
    headers: &[ArrayHeader],
) -> Result<(Column, Column, ArrayHeader, Vec<Column>), IngestError> {
    let get = |key: &str| headers.iter().find(|h| h.key == key).cloned();
    let need = |key: &str| {
        get(key).ok_or_else(|| IngestError::MissingKey {
            file: file.to_path_buf(),
            key: key.into(),
        })
    };
    let dtype_err = |h: &ArrayHeader, expected: &str, fix: &str| dtype_err(file, h, expected, fix);
    let shape_err = |h: &ArrayHeader, msg: &str, fix: &str| shape_err(file, h, msg, fix);
    let obs = need("observations")?;
    let act = need("actions")?;
    let term = need("terminals")?;
    for h in headers {
        if h.fortran {
            return Err(shape_err(
                h,
                "stored in Fortran order",
                "save it with np.ascontiguousarray",
            ));
        }
    }
    let obs_elem = match obs.dtype {
        NpyDtype::F32 => Elem::F32,
        NpyDtype::U8 => Elem::U8,
        _ => {
            return Err(dtype_err(
                &obs,
                "float32 (<f4) or uint8 (|u1) for pixels",
                "np.float32",
            ));
        }
    };
    if act.dtype != NpyDtype::F32 {
        return Err(dtype_err(&act, "float32 (<f4)", "np.float32"));
    }
    if !matches!(term.dtype, NpyDtype::Bool | NpyDtype::U8 | NpyDtype::F32) {
        return Err(dtype_err(&term, "bool (|b1)", "bool"));
    }
    if obs.shape.len() < 2 || obs.row_elems() == 0 {
        return Err(shape_err(
            &obs,
            "expected (N, D) or (N, H, W, C)",
            "store one observation per row",
        ));
    }
    if act.shape.len() != 2 || act.row_elems() == 0 {
        return Err(shape_err(
            &act,
            "expected (N, A)",
            "store one action vector per row",
        ));
    }
    if term.shape.len() != 1 {
        return Err(shape_err(&term, "expected (N,)", "store one flag per row"));
    }
    let n = obs.rows();
    let extras = extra_columns(file, headers)?;
    for h in [&act, &term]
        .into_iter()
        .chain(extras.iter().map(|c| &c.header))
    {
        if h.rows() != n {
            return Err(IngestError::Length {
                file: file.to_path_buf(),
                key: h.key.clone(),
                found: h.rows(),
                expected: n,
            });
        }
    }
    if n == 0 {
        return Err(IngestError::NoRows {
            file: file.to_path_buf(),
        });
    }
    for h in headers
        .iter()
        .filter(|h| !KNOWN_KEYS.contains(&h.key.as_str()))
    {
        tracing::warn!(key = %h.key, "ignoring unknown key in {}", file.display());
    }
    Ok((
        Column {
            header: obs,
            elem: obs_elem,
        },
        Column {
            header: act,
            elem: Elem::F32,
        },
        term,
        extras,
    ))
}

/// A sliding window of rows of one array: the carried last row of the previous chunk plus the new chunk.
struct Window {
    bytes: Vec<u8>,
    row_bytes: usize,
}

impl Window {
    fn rows(&self) -> usize {
        self.bytes.len() / self.row_bytes
    }
    fn row(&self, k: usize) -> &[u8] {
        &self.bytes[k * self.row_bytes..(k + 1) * self.row_bytes]
    }
    /// Keep only the last row.
    fn carry(&mut self) {
        let n = self.rows();
        if n > 0 {
            self.bytes.drain(..(n - 1) * self.row_bytes);
        }
    }
}

/// The transitions table's schema for these members and layout.
fn output_schema(obs: &Column, act: &Column, extras: &[Column], compact: bool) -> SchemaRef {
    let extra_cols: Vec<ExtraColumn> = extras
        .iter()
        .map(|c| ExtraColumn {
            name: c.header.key.clone(),
            elem: c.elem,
            width: c.header.row_elems(),
        })
        .collect();
    schema::transitions(
        obs.elem,
        obs.header.row_elems(),
        act.header.row_elems(),
        &extra_cols,
        compact,
    )
}

/// How many rows ingest reads per chunk of a member, and writes per row group.
#[derive(Clone, Copy)]
struct Sizes {
    /// About 8 MiB of the widest member per chunk.
    chunk_rows: usize,
    /// About 128 MiB of output per row group.
    group_rows: usize,
}

/// The members ingest streams (observations, actions, terminals, then the extra columns) and its sizes.
fn streams(
    obs: &Column,
    act: &Column,
    term: &ArrayHeader,
    extras: &[Column],
) -> (Vec<Column>, Sizes) {
    let mut streams: Vec<Column> = vec![
        obs.clone(),
        act.clone(),
        Column {
            header: term.clone(),
            elem: Elem::U8,
        },
    ];
    streams.extend(extras.iter().cloned());
    let max_row_bytes = streams
        .iter()
        .map(|c| c.header.row_bytes())
        .max()
        .unwrap_or(1)
        .max(1);
    let out_row_bytes = 2 * obs.header.row_bytes()
        + act.header.row_bytes()
        + 16
        + extras.iter().map(|c| c.header.row_bytes()).sum::<usize>();
    let sizes = Sizes {
        chunk_rows: ((8usize << 20) / max_row_bytes).clamp(16, 65536),
        group_rows: ((128usize << 20) / out_row_bytes).clamp(1024, 1 << 18),
    };
    (streams, sizes)
}

/// Receive the next chunk of every stream into its window (refusing non-finite floats unless allowed);
/// `base` is the global row of the chunk's first row. Returns the rows received.
fn receive(
    rxs: &[Receiver<Result<Vec<u8>, NpzError>>],
    streams: &[Column],
    windows: &mut [Window],
    base: u64,
    cfg: &IngestConfig,
    input: &Path,
) -> Result<usize, IngestError> {
    let archive_err = |e: NpzError| IngestError::Archive {
        file: input.to_path_buf(),
        source: e,
    };
    let mut got = 0usize;
    for (i, rx) in rxs.iter().enumerate() {
        let c = &streams[i];
        let chunk = rx
            .recv()
            .map_err(|_| {
                archive_err(NpzError::Member {
                    key: c.header.key.clone(),
                    msg: "reader stopped early".into(),
                })
            })?
            .map_err(archive_err)?;
        if !cfg.allow_nonfinite
            && c.elem == Elem::F32
            && c.header.dtype == NpyDtype::F32
            && let Some((pos, value)) = first_nonfinite(&chunk)
        {
            return Err(IngestError::NonFinite {
                file: input.to_path_buf(),
                key: c.header.key.clone(),
                row: base + (pos / c.header.row_elems()) as u64,
                value,
            });
        }
        got = chunk.len() / windows[i].row_bytes;
        windows[i].bytes.extend_from_slice(&chunk);
    }
    Ok(got)
}

/// The episode and step of the next transition written.
#[derive(Default)]
struct Cursor {
    episode: u32,
    t: u32,
}

/// The terminals window and how to read it; `first` is the global row of its row 0 (for messages).
struct Terminals<'a> {
    window: &'a Window,
    dtype: NpyDtype,
    first: u64,
    file: &'a Path,
}

/// The rows of one window that become transitions, and their per-row output columns.
#[derive(Default)]
struct Selection {
    sel: Vec<usize>,
    next_sel: Vec<usize>,
    terminal: Vec<bool>,
    valid: Vec<bool>,
    episode: Vec<u32>,
    t: Vec<u32>,
}

impl Terminals<'_> {
    /// Row `k`'s terminal flag; anything but exactly 0 or 1 is refused.
    fn is_terminal(&self, k: usize) -> Result<bool, IngestError> {
        let r = self.window.row(k);
        let (flag, shown) = match self.dtype {
            NpyDtype::F32 => {
                let v = f32::from_le_bytes([r[0], r[1], r[2], r[3]]);
                ((v == 0.0 || v == 1.0).then_some(v == 1.0), v.to_string())
            }
            _ => ((r[0] <= 1).then_some(r[0] == 1), r[0].to_string()),
        };
        flag.ok_or_else(|| IngestError::TerminalValue {
            file: self.file.to_path_buf(),
            row: self.first + k as u64,
            value: shown,
        })
    }

    /// Which of rows `0..upto` (of `n` in the window) become transitions, and with which successor, in the
    /// regular layout (a terminal row starts no transition) or the compact one (every row does).
    fn select(
        &self,
        n: usize,
        upto: usize,
        compact: bool,
        cursor: &mut Cursor,
    ) -> Result<Selection, IngestError> {
        let mut out = Selection::default();
        for k in 0..upto {
            let term_k = self.is_terminal(k)?;
            let has_next = k + 1 < n;
            if !has_next && !term_k {
                return Err(IngestError::LastNotTerminal {
                    file: self.file.to_path_buf(),
                    row: self.first + k as u64,
                });
            }
            let (emit, next, terminal_out, ends) = if compact {
                (true, if term_k { k } else { k + 1 }, term_k, term_k)
            } else if term_k {
                (false, k, false, false)
            } else {
                let tn = self.is_terminal(k + 1)?;
                (true, k + 1, tn, tn)
            };
            if emit {
                out.sel.push(k);
                out.next_sel.push(next);
                out.terminal.push(terminal_out);
                out.valid.push(!term_k);
                out.episode.push(cursor.episode);
                out.t.push(cursor.t);
                if ends {
                    cursor.episode += 1;
                    cursor.t = 0;
                } else {
                    cursor.t += 1;
                }
            }
        }
        Ok(out)
    }
}

impl Selection {
    /// The output batch: episode, t, then observation, next observation and action (gathered in parallel),
    /// terminal, valid (compact layout) and the extra columns.
    fn batch(
        self,
        windows: &[Window],
        streams: &[Column],
        compact: bool,
        schema: &SchemaRef,
        dest: &Path,
    ) -> Result<RecordBatch, IngestError> {
        let mut cols: Vec<ArrayRef> = Vec::with_capacity(schema.fields().len());
        cols.push(Arc::new(UInt32Array::from(self.episode)));
        cols.push(Arc::new(UInt32Array::from(self.t)));
        let mut jobs: Vec<(usize, &[usize])> = vec![
            (0, &self.sel[..]),
            (0, &self.next_sel[..]),
            (1, &self.sel[..]),
        ];
        for i in 3..streams.len() {
            jobs.push((i, &self.sel[..]));
        }
        let arrays: Vec<ArrayRef> = jobs
            .par_iter()
            .map(|&(s, idx)| {
                gather(
                    &windows[s],
                    idx,
                    streams[s].elem,
                    streams[s].header.row_elems(),
                )
            })
            .collect();
        let mut arrays = arrays.into_iter();
        cols.extend(arrays.by_ref().take(3));
        cols.push(Arc::new(BooleanArray::from(self.terminal)));
        if compact {
            cols.push(Arc::new(BooleanArray::from(self.valid)));
        }
        cols.extend(arrays);
        RecordBatch::try_new(schema.clone(), cols).map_err(|e| {
            ArtifactError::Arrow {
                path: dest.to_path_buf(),
                source: e,
            }
            .into()
        })
    }
}

/// Gather rows `idx` of a window into a FixedSizeList array.
fn gather(w: &Window, idx: &[usize], elem: Elem, width: usize) -> ArrayRef {
    let values: ArrayRef = match elem {
        Elem::F32 => {
            let mut v = Vec::with_capacity(idx.len() * width);
            for &k in idx {
                v.extend(
                    w.row(k)
                        .chunks_exact(4)
                        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                );
            }
            Arc::new(Float32Array::from(v))
        }
        Elem::U8 => {
            let mut v = Vec::with_capacity(idx.len() * width);
            for &k in idx {
                v.extend_from_slice(w.row(k));
            }
            Arc::new(UInt8Array::from(v))
        }
        Elem::I64 => {
            let mut v = Vec::with_capacity(idx.len() * width);
            for &k in idx {
                v.extend(
                    w.row(k)
                        .chunks_exact(8)
                        .map(|b| i64::from_le_bytes(b.try_into().unwrap())),
                );
            }
            Arc::new(Int64Array::from(v))
        }
    };
    let field = Arc::new(Field::new("item", elem.data_type(), false));
    Arc::new(FixedSizeListArray::new(field, width as i32, values, None))
}

fn first_nonfinite(bytes: &[u8]) -> Option<(usize, f32)> {
    bytes
        .par_chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .position_first(|x| !x.is_finite())
        .map(|i| {
            (
                i,
                f32::from_le_bytes(bytes[i * 4..i * 4 + 4].try_into().unwrap()),
            )
        })
}

/// Ingest `input` into `out_dir/transitions.parquet`.
pub fn ingest(
    input: &Path,
    out_dir: &Path,
    cfg: &IngestConfig,
    force: bool,
    progress: &ProgressBar,
) -> Result<Outcome, IngestError> {
    let archive_err = |e: NpzError| IngestError::Archive {
        file: input.to_path_buf(),
        source: e,
    };
    // Refuse bad files before hashing them: headers are cheap.
    let headers = npz::list_arrays(input).map_err(archive_err)?;
    let (obs, act, term, extras) = plan(input, &headers)?;

    let mut inputs = BTreeMap::new();
    inputs.insert("npz".to_string(), artifact::file_sha256(input)?);
    let prov = Provenance::new(schema::TRANSITIONS, cfg, inputs);
    let dest = out_dir.join(TABLE);
    if let Some(done) = artifact::current(&[(&dest, &prov)], &[input], force, &dest)? {
        return Ok(done);
    }

    let compact = cfg.layout == Layout::Compact;
    let out_schema = output_schema(&obs, &act, &extras, compact);
    let n_rows = obs.header.rows();

    let (streams, sizes) = streams(&obs, &act, &term, &extras);
    progress.set_length(n_rows);
    let mut writer = TableWriter::create(&dest, out_schema.clone(), prov, sizes.group_rows)?;

    std::thread::scope(|scope| -> Result<(), IngestError> {
        let mut rxs: Vec<Receiver<Result<Vec<u8>, NpzError>>> = Vec::new();
        for c in &streams {
            let (tx, rx) = sync_channel(2);
            let key = c.header.key.clone();
            scope.spawn(move || npz::stream_rows(input, &key, sizes.chunk_rows, tx));
            rxs.push(rx);
        }
        let mut windows: Vec<Window> = streams
            .iter()
            .map(|c| Window {
                bytes: Vec::new(),
                row_bytes: c.header.row_bytes(),
            })
            .collect();
        let mut read_rows: u64 = 0; // rows received so far
        let mut cursor = Cursor::default();
        let mut written_any = false;
        loop {
            if read_rows < n_rows {
                read_rows += receive(&rxs, &streams, &mut windows, read_rows, cfg, input)? as u64;
            }
            let n = windows[0].rows();
            // Rows 0..n-1 have their successor in the window; at the end the last row is handled too.
            let last_done = read_rows == n_rows;
            let upto = if last_done { n } else { n.saturating_sub(1) };
            let terminals = Terminals {
                window: &windows[2],
                dtype: term.dtype,
                first: read_rows - n as u64,
                file: input,
            };
            let rows = terminals.select(n, upto, compact, &mut cursor)?;
            if !rows.sel.is_empty() {
                let batch = rows.batch(&windows, &streams, compact, &out_schema, &dest)?;
                writer.write(&batch)?;
                written_any = true;
            }
            progress.set_position(read_rows);
            if last_done {
                break;
            }
            for w in &mut windows {
                w.carry();
            }
        }
        // Each reader ends by checking its member's CRC: wait for that verdict before committing anything.
        for rx in &rxs {
            while let Ok(msg) = rx.recv() {
                msg.map_err(archive_err)?;
            }
        }
        if !written_any {
            return Err(IngestError::NoTransitions {
                file: input.to_path_buf(),
            });
        }
        Ok(())
    })?;
    let summary = writer.finish()?;
    Ok(Outcome::Written(summary))
}

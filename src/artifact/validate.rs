//! `gas-etl inspect` and `gas-etl validate`: what a table is, and whether its invariants hold.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type};
use arrow_array::{Array, RecordBatch};
use arrow_schema::DataType;

use crate::artifact::schema;
use crate::artifact::table::{self, OrderChecker};
use crate::artifact::{self, ArtifactError};

#[derive(Debug, thiserror::Error)]
pub enum ValidateError {
    #[error("{path}: row {row}: {msg}")]
    Violation {
        path: PathBuf,
        row: u64,
        msg: String,
    },
    #[error("{path}: {source}; fix: the table does not follow its schema in schemas/")]
    Column {
        path: PathBuf,
        #[source]
        source: table::ColumnError,
    },
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
}

/// Human-readable description of a table: schema, rows, row groups, gas metadata.
pub fn inspect(path: &Path) -> Result<String, ArtifactError> {
    let info = artifact::table_info(path)?;
    let mut s = String::new();
    let _ = writeln!(s, "{}", path.display());
    let _ = writeln!(s, "rows: {}  row groups: {}", info.rows, info.row_groups);
    let _ = writeln!(s, "columns:");
    for f in info.schema.fields() {
        let _ = writeln!(
            s,
            "  {:<18} {}{}",
            f.name(),
            schema::type_name(f.data_type()),
            if f.is_nullable() { " (nullable)" } else { "" }
        );
    }
    let _ = writeln!(s, "metadata:");
    for (k, v) in &info.key_values {
        if k == artifact::checksum::KEY {
            let _ = writeln!(s, "  {k}: {} column chunks", v.split([',', ';']).count());
        } else if k.starts_with("gas.") {
            let _ = writeln!(s, "  {k}: {v}");
        }
    }
    Ok(s)
}

/// Summary of a valid table.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ValidReport {
    pub rows: u64,
    pub trajectories: u64,
}

fn first_nonfinite(col: &dyn Array) -> Option<usize> {
    match col.data_type() {
        DataType::Float32 => col
            .as_primitive::<Float32Type>()
            .iter()
            .position(|v| v.is_some_and(|x| !x.is_finite())),
        DataType::Float64 => col
            .as_primitive::<Float64Type>()
            .iter()
            .position(|v| v.is_some_and(|x| !x.is_finite())),
        DataType::FixedSizeList(f, n) if f.data_type() == &DataType::Float32 => {
            let l = col.as_fixed_size_list();
            let n = *n as usize;
            let vals = l.values().as_primitive::<Float32Type>().values();
            let start = l.offset() * n;
            vals[start..start + l.len() * n]
                .iter()
                .position(|x| !x.is_finite())
                .map(|i| i / n)
        }
        _ => None,
    }
}

/// Check a table's invariants; the first violation is an error naming the row.
///
/// - the file's sha256 is the one its directory's `manifest.json` recorded (when there is one);
/// - rows with `episode`/`t` come trajectory by trajectory (contiguous runs, t = 0, 1, …);
/// - `terminal` (when present) is true exactly on each trajectory's last row;
/// - `next_observation[t] == observation[t + 1]` inside a trajectory (transitions tables, valid rows);
/// - every float is finite, unless the table was written with `allow_nonfinite`;
/// - `src < dst` in edge tables.
pub fn validate(path: &Path) -> Result<ValidReport, ValidateError> {
    artifact::verify_checksum(path)?;
    let info = artifact::table_info(path)?;
    let allow_nonfinite = info
        .provenance()
        .and_then(|p| serde_json::from_str::<serde_json::Value>(&p.config).ok())
        .and_then(|c| c.get("allow_nonfinite").and_then(|v| v.as_bool()))
        .unwrap_or(false);
    let has = |n: &str| info.schema.field_with_name(n).is_ok();
    let is_edges = has("src") && has("dst");
    // The members table holds a subset of the states (the kept ones): t may skip.
    let order = match info.provenance() {
        Some(p) if p.schema == schema::MEMBERS => OrderChecker::sparse(),
        _ => OrderChecker::default(),
    };
    let mut trajectories = (has("episode") && has("t")).then(|| Trajectories {
        order,
        count: 0,
        prev: None,
        has_terminal: has("terminal"),
        has_valid: has("valid"),
        has_next: has("observation") && has("next_observation"),
    });
    let fail = |e: Failure| match e {
        Failure::Row(row, msg) => ValidateError::Violation {
            path: path.to_path_buf(),
            row,
            msg,
        },
        Failure::Column(source) => ValidateError::Column {
            path: path.to_path_buf(),
            source,
        },
    };
    let mut row0 = 0u64;
    for batch in artifact::open_batches(path, 65536)? {
        let batch: RecordBatch = batch.map_err(|e| ArtifactError::Arrow {
            path: path.to_path_buf(),
            source: e,
        })?;
        if !allow_nonfinite {
            check_finite(&batch, row0).map_err(fail)?;
        }
        if is_edges {
            check_edges(&batch, row0).map_err(fail)?;
        }
        if let Some(tr) = &mut trajectories {
            tr.check(&batch, row0).map_err(fail)?;
        }
        row0 += batch.num_rows() as u64;
    }
    if let Some(tr) = &trajectories {
        tr.finish(row0).map_err(fail)?;
    }
    if row0 == 0 {
        return Err(fail(Failure::Row(0, "the table is empty".into())));
    }
    Ok(ValidReport {
        rows: row0,
        trajectories: trajectories.map_or(0, |t| t.count),
    })
}

/// A broken invariant, before the table's path is attached.
enum Failure {
    /// The row and what is wrong with it.
    Row(u64, String),
    Column(table::ColumnError),
}

impl From<table::ColumnError> for Failure {
    fn from(e: table::ColumnError) -> Self {
        Failure::Column(e)
    }
}

/// Every float of the batch (whose first row is `row0`) is finite.
fn check_finite(batch: &RecordBatch, row0: u64) -> Result<(), Failure> {
    for (i, f) in batch.schema().fields().iter().enumerate() {
        if let Some(r) = first_nonfinite(batch.column(i).as_ref()) {
            return Err(Failure::Row(
                row0 + r as u64,
                format!("column `{}` holds a non-finite value", f.name()),
            ));
        }
    }
    Ok(())
}

/// `src < dst` on every edge.
fn check_edges(batch: &RecordBatch, row0: u64) -> Result<(), Failure> {
    let (mut s, mut d) = (Vec::new(), Vec::new());
    table::extend_u32(batch, "src", &mut s)?;
    table::extend_u32(batch, "dst", &mut d)?;
    match s.iter().zip(&d).position(|(a, b)| a >= b) {
        Some(i) => Err(Failure::Row(
            row0 + i as u64,
            format!("edge src {} ≥ dst {}", s[i], d[i]),
        )),
        None => Ok(()),
    }
}

/// The rows of a list column as raw bytes, with the bytes per row.
fn list_rows(batch: &RecordBatch, name: &str) -> Option<(Vec<u8>, usize)> {
    let c = batch.column_by_name(name)?;
    let l = c.as_fixed_size_list_opt()?;
    let w = l.value_length() as usize;
    let data = l.values().to_data();
    let bytes_per = data.data_type().primitive_width()?;
    let buf = &data.buffers()[0];
    let start = (data.offset() + l.offset() * w) * bytes_per;
    Some((
        buf.as_slice()[start..start + l.len() * w * bytes_per].to_vec(),
        w * bytes_per,
    ))
}

/// The trajectory invariants of a table with `episode` and `t`, checked batch by batch.
struct Trajectories {
    order: OrderChecker,
    /// Trajectories seen so far.
    count: u64,
    /// Carried from the previous row: its episode, its terminal flag and its next observation (valid rows).
    prev: Option<(u32, bool, Option<Vec<u8>>)>,
    has_terminal: bool,
    has_valid: bool,
    has_next: bool,
}

impl Trajectories {
    fn check(&mut self, batch: &RecordBatch, row0: u64) -> Result<(), Failure> {
        let n = batch.num_rows();
        let (mut eps, mut ts) = (Vec::with_capacity(n), Vec::with_capacity(n));
        table::extend_u32(batch, "episode", &mut eps)?;
        table::extend_u32(batch, "t", &mut ts)?;
        let (mut term, mut valid) = (Vec::new(), Vec::new());
        if self.has_terminal {
            table::extend_bool(batch, "terminal", &mut term)?;
        }
        if self.has_valid {
            table::extend_bool(batch, "valid", &mut valid)?;
        }
        let (obs, next) = if self.has_next {
            (
                list_rows(batch, "observation"),
                list_rows(batch, "next_observation"),
            )
        } else {
            (None, None)
        };
        for i in 0..n {
            let row = row0 + i as u64;
            self.order
                .push(eps[i], ts[i])
                .map_err(|v| Failure::Row(v.row, v.msg))?;
            if self.prev.as_ref().is_none_or(|(pe, _, _)| *pe != eps[i]) {
                self.count += 1;
            }
            if self.has_terminal
                && let Some((pe, pterm, pobs)) = &self.prev
            {
                if *pe == eps[i] && *pterm {
                    return Err(Failure::Row(
                        row - 1,
                        format!(
                            "`terminal` is true inside episode {pe} (at t = {})",
                            ts[i] - 1
                        ),
                    ));
                }
                if *pe != eps[i] && !*pterm {
                    return Err(Failure::Row(
                        row - 1,
                        format!("episode {pe} ends without `terminal`"),
                    ));
                }
                // previous row's next_observation must equal this row's observation
                if *pe == eps[i]
                    && let (Some(pn), Some((o, w))) = (pobs, &obs)
                    && pn.as_slice() != &o[i * w..(i + 1) * w]
                {
                    return Err(Failure::Row(
                        row - 1,
                        "`next_observation` differs from the next row's `observation`".into(),
                    ));
                }
            }
            let cur_next = match &next {
                Some((nb, w)) if valid.get(i).copied().unwrap_or(true) => {
                    Some(nb[i * w..(i + 1) * w].to_vec())
                }
                _ => None,
            };
            self.prev = Some((eps[i], term.get(i).copied().unwrap_or(false), cur_next));
        }
        Ok(())
    }

    /// The last trajectory ends with `terminal` (tables that have it); `rows` is the table's row count.
    fn finish(&self, rows: u64) -> Result<(), Failure> {
        match &self.prev {
            Some((pe, false, _)) if self.has_terminal => Err(Failure::Row(
                rows - 1,
                format!("episode {pe} ends without `terminal` (last row)"),
            )),
            _ => Ok(()),
        }
    }
}

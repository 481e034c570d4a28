//! The run's tables in SQLite, and answers back as Arrow batches.
//!
//! gas-etl reads its Parquet tables with arrow-rs (their chunk checksums checked on the way in), copies the
//! columns a query names into an in-memory SQLite database, and turns the answer's rows back into Arrow
//! columns. Each copied column is declared with a type name that says its Arrow type ([`Kind`]); SQLite
//! hands that name back for an answer column that is a table's column, so such a column returns with its
//! table's type (a boolean as a boolean, a `u32` as a `u32`). Other answer columns take the type of their
//! values: integers, floats, text, or vectors.
//!
//! SQLite has no vectors: a vector column (`psi`, `observation`, `obs_mean`) is held as a BLOB, one type
//! byte (Python's `struct` codes: `f` f32, `d` f64, `B` u8, `i` i32, `q` i64) then the elements
//! little-endian, and read with `element(v, i)` (1-based). `stddev`, `variance` (sample) and their `_pop`
//! forms are added as aggregates.

use std::path::Path;
use std::sync::Arc;

use arrow_array::cast::AsArray;
use arrow_array::types::*;
use arrow_array::{
    Array, ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array,
    Int32Array, Int64Array, ListArray, PrimitiveArray, RecordBatch, StringArray, UInt32Array,
    UInt64Array,
};
use arrow_buffer::{NullBuffer, OffsetBuffer};
use arrow_schema::{DataType as ArrowType, Field, Schema};
use rusqlite::functions::{Aggregate, Context, FunctionFlags};
use rusqlite::types::{Value, ValueRef};
use rusqlite::{Connection, Statement};

use crate::artifact::{self, ArtifactError};

/// The element type of a vector column.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Elem {
    F32,
    F64,
    U8,
    I32,
    I64,
}

impl Elem {
    fn of(t: &ArrowType) -> Option<Self> {
        Some(match t {
            ArrowType::Float32 => Elem::F32,
            ArrowType::Float64 => Elem::F64,
            ArrowType::UInt8 => Elem::U8,
            ArrowType::Int32 => Elem::I32,
            ArrowType::Int64 => Elem::I64,
            _ => return None,
        })
    }

    /// Its type byte in a vector BLOB.
    fn code(self) -> u8 {
        match self {
            Elem::F32 => b'f',
            Elem::F64 => b'd',
            Elem::U8 => b'B',
            Elem::I32 => b'i',
            Elem::I64 => b'q',
        }
    }

    fn from_code(c: u8) -> Option<Self> {
        Some(match c {
            b'f' => Elem::F32,
            b'd' => Elem::F64,
            b'B' => Elem::U8,
            b'i' => Elem::I32,
            b'q' => Elem::I64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Elem::U8 => 1,
            Elem::F32 | Elem::I32 => 4,
            Elem::F64 | Elem::I64 => 8,
        }
    }

    fn arrow(self) -> ArrowType {
        match self {
            Elem::F32 => ArrowType::Float32,
            Elem::F64 => ArrowType::Float64,
            Elem::U8 => ArrowType::UInt8,
            Elem::I32 => ArrowType::Int32,
            Elem::I64 => ArrowType::Int64,
        }
    }
}

/// A column type of the tables, as SQL declares it (and SQLite reports it back).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Bool,
    I32,
    I64,
    U32,
    U64,
    F32,
    F64,
    Text,
    /// A fixed-width vector.
    Vector(Elem, usize),
}

impl Kind {
    /// The kind of an Arrow column type of the tables; `None` for a type `query` does not read.
    pub fn of(t: &ArrowType) -> Option<Self> {
        Some(match t {
            ArrowType::Boolean => Kind::Bool,
            ArrowType::Int32 => Kind::I32,
            ArrowType::Int64 => Kind::I64,
            ArrowType::UInt32 => Kind::U32,
            ArrowType::UInt64 => Kind::U64,
            ArrowType::Float32 => Kind::F32,
            ArrowType::Float64 => Kind::F64,
            ArrowType::Utf8 => Kind::Text,
            ArrowType::FixedSizeList(inner, w) => {
                Kind::Vector(Elem::of(inner.data_type())?, usize::try_from(*w).ok()?)
            }
            _ => return None,
        })
    }

    /// The declared SQL type. The names give SQLite the affinity that keeps each value as stored
    /// (`INT…` integer, `FLOAT…` real, `TEXT`, `BLOB…` for vectors; `BOOLEAN` numeric).
    pub fn decl(self) -> String {
        match self {
            Kind::Bool => "BOOLEAN".into(),
            Kind::I32 => "INT32".into(),
            Kind::I64 => "INT64".into(),
            Kind::U32 => "UINT32".into(),
            Kind::U64 => "UINT64".into(),
            Kind::F32 => "FLOAT32".into(),
            Kind::F64 => "FLOAT64".into(),
            Kind::Text => "TEXT".into(),
            Kind::Vector(e, w) => format!("BLOB_{}X{w}", e.code() as char),
        }
    }

    /// The kind a declared type names (what [`Kind::decl`] wrote).
    pub fn from_decl(d: &str) -> Option<Self> {
        Some(match d {
            "BOOLEAN" => Kind::Bool,
            "INT32" => Kind::I32,
            "INT64" => Kind::I64,
            "UINT32" => Kind::U32,
            "UINT64" => Kind::U64,
            "FLOAT32" => Kind::F32,
            "FLOAT64" => Kind::F64,
            "TEXT" => Kind::Text,
            _ => {
                let (code, w) = d.strip_prefix("BLOB_")?.split_once('X')?;
                let [c] = code.as_bytes() else { return None };
                Kind::Vector(Elem::from_code(*c)?, w.parse().ok()?)
            }
        })
    }

    /// Whether a SQLite value is one this kind holds (what a table column of this kind reads back as).
    fn holds(self, v: &Value) -> bool {
        match (self, v) {
            (_, Value::Null) => true,
            (Kind::Bool, Value::Integer(i)) => matches!(i, 0 | 1),
            (Kind::I32, Value::Integer(i)) => i32::try_from(*i).is_ok(),
            (Kind::U32, Value::Integer(i)) => u32::try_from(*i).is_ok(),
            (Kind::I64, Value::Integer(_)) => true,
            (Kind::U64, Value::Integer(i)) => *i >= 0,
            (Kind::F32 | Kind::F64, Value::Real(_) | Value::Integer(_)) => true,
            (Kind::Text, Value::Text(_)) => true,
            (Kind::Vector(e, w), Value::Blob(b)) => {
                decode(b).is_some_and(|(e2, n)| e2 == e && n == w)
            }
            _ => false,
        }
    }
}

/// A vector BLOB's element type and length, if `b` is one.
fn decode(b: &[u8]) -> Option<(Elem, usize)> {
    let (&c, rest) = b.split_first()?;
    let e = Elem::from_code(c)?;
    rest.len()
        .is_multiple_of(e.size())
        .then(|| (e, rest.len() / e.size()))
}

/// Element `i` (0-based) of a vector BLOB as a SQLite value.
fn element_of(b: &[u8], i: usize) -> Option<Value> {
    let (e, n) = decode(b)?;
    if i >= n {
        return Some(Value::Null);
    }
    let s = &b[1 + i * e.size()..1 + (i + 1) * e.size()];
    Some(match e {
        Elem::F32 => Value::Real(f32::from_le_bytes(s.try_into().ok()?) as f64),
        Elem::F64 => Value::Real(f64::from_le_bytes(s.try_into().ok()?)),
        Elem::U8 => Value::Integer(s[0] as i64),
        Elem::I32 => Value::Integer(i32::from_le_bytes(s.try_into().ok()?) as i64),
        Elem::I64 => Value::Integer(i64::from_le_bytes(s.try_into().ok()?)),
    })
}

/// Row `row` of a vector column as a BLOB.
fn encode(values: &ArrayRef, e: Elem, row: usize, w: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(1 + w * e.size());
    out.push(e.code());
    let range = row * w..(row + 1) * w;
    macro_rules! put {
        ($t:ty) => {
            for x in &values.as_primitive::<$t>().values()[range] {
                out.extend_from_slice(&x.to_le_bytes());
            }
        };
    }
    match e {
        Elem::F32 => put!(Float32Type),
        Elem::F64 => put!(Float64Type),
        Elem::U8 => put!(UInt8Type),
        Elem::I32 => put!(Int32Type),
        Elem::I64 => put!(Int64Type),
    }
    out
}

/// The errors of copying a table into SQLite.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
    #[error("{0}")]
    Sqlite(#[from] rusqlite::Error),
}

fn unsupported(path: &Path, column: &str, dtype: &ArrowType) -> ArtifactError {
    ArtifactError::invalid(
        path,
        format!(
            "column `{column}` has type {dtype}, which `gas-etl query` does not read; fix: query a table gas-etl \
             wrote (schemas/)"
        ),
    )
}

/// SQL's quoting of a name.
pub fn quoted(name: &str) -> String {
    format!("\"{}\"", name.replace('"', "\"\""))
}

/// Copy the columns of the table at `path` that `wanted` admits into a new table `name` of `conn` (at least
/// one column, so that a query counting rows has them). Returns the number of rows.
pub fn load(
    conn: &Connection,
    name: &str,
    path: &Path,
    wanted: impl Fn(&str) -> bool,
) -> Result<usize, LoadError> {
    let info = artifact::table_info(path)?;
    let fields = info.schema.fields();
    let mut cols: Vec<(&str, Kind)> = Vec::new();
    for f in fields.iter().filter(|f| wanted(f.name())) {
        let kind =
            Kind::of(f.data_type()).ok_or_else(|| unsupported(path, f.name(), f.data_type()))?;
        cols.push((f.name(), kind));
    }
    if cols.is_empty() {
        // the first column SQL can hold, scalars first (the cheapest to copy)
        let pick = fields
            .iter()
            .filter_map(|f| Some((f.name().as_str(), Kind::of(f.data_type())?)))
            .min_by_key(|(_, k)| matches!(k, Kind::Vector(..)));
        cols.extend(pick);
    }
    let columns: Vec<String> = cols
        .iter()
        .map(|(n, k)| format!("{} {}", quoted(n), k.decl()))
        .collect();
    conn.execute_batch(&format!(
        "CREATE TABLE {} ({})",
        quoted(name),
        columns.join(", ")
    ))?;
    if cols.is_empty() {
        return Ok(0);
    }
    let names: Vec<&str> = cols.iter().map(|(n, _)| *n).collect();
    let batches = artifact::read_columns_parallel(path, Some(&names), 1 << 16)?;
    let marks = vec!["?"; cols.len()].join(", ");
    let tx = conn.unchecked_transaction()?;
    let mut rows = 0;
    {
        let mut insert = tx.prepare(&format!("INSERT INTO {} VALUES ({marks})", quoted(name)))?;
        for batch in &batches {
            let arrays: Vec<&ArrayRef> = names
                .iter()
                .map(|n| batch.column_by_name(n).expect("a projected column"))
                .collect();
            for row in 0..batch.num_rows() {
                for (c, (a, (col, kind))) in arrays.iter().zip(&cols).enumerate() {
                    bind(&mut insert, c + 1, a, *kind, row, path, col)?;
                }
                insert.raw_execute()?;
            }
            rows += batch.num_rows();
        }
    }
    tx.commit()?;
    Ok(rows)
}

fn bind(
    stmt: &mut Statement,
    at: usize,
    a: &ArrayRef,
    kind: Kind,
    row: usize,
    path: &Path,
    column: &str,
) -> Result<(), LoadError> {
    if a.is_null(row) {
        stmt.raw_bind_parameter(at, rusqlite::types::Null)?;
        return Ok(());
    }
    match kind {
        Kind::Bool => stmt.raw_bind_parameter(at, a.as_boolean().value(row) as i64)?,
        Kind::I32 => stmt.raw_bind_parameter(at, a.as_primitive::<Int32Type>().value(row))?,
        Kind::I64 => stmt.raw_bind_parameter(at, a.as_primitive::<Int64Type>().value(row))?,
        Kind::U32 => stmt.raw_bind_parameter(at, a.as_primitive::<UInt32Type>().value(row))?,
        Kind::U64 => {
            let v = a.as_primitive::<UInt64Type>().value(row);
            let v = i64::try_from(v).map_err(|_| {
                ArtifactError::invalid(
                    path,
                    format!(
                        "column `{column}` holds {v}, beyond SQL's 64-bit signed integers; fix: read this table \
                         with pyarrow or polars"
                    ),
                )
            })?;
            stmt.raw_bind_parameter(at, v)?
        }
        Kind::F32 => {
            stmt.raw_bind_parameter(at, a.as_primitive::<Float32Type>().value(row) as f64)?
        }
        Kind::F64 => stmt.raw_bind_parameter(at, a.as_primitive::<Float64Type>().value(row))?,
        Kind::Text => stmt.raw_bind_parameter(at, a.as_string::<i32>().value(row))?,
        Kind::Vector(e, w) => {
            let list = a.as_fixed_size_list();
            let blob = encode(list.values(), e, row + list.offset(), w);
            stmt.raw_bind_parameter(at, blob)?
        }
    }
    Ok(())
}

/// Add `element(v, i)` and the spread aggregates to `conn`.
pub fn register_functions(conn: &Connection) -> rusqlite::Result<()> {
    let pure = FunctionFlags::SQLITE_UTF8 | FunctionFlags::SQLITE_DETERMINISTIC;
    conn.create_scalar_function("element", 2, pure, |ctx: &mut Context| {
        let i = match ctx.get_raw(1) {
            ValueRef::Null => return Ok(Value::Null),
            ValueRef::Integer(i) => i,
            _ => {
                return Err(user_error(
                    "element(v, i): i is a whole number (1 for the first)",
                ));
            }
        };
        match ctx.get_raw(0) {
            ValueRef::Null => Ok(Value::Null),
            ValueRef::Blob(b) if i >= 1 => element_of(b, (i - 1) as usize)
                .ok_or_else(|| user_error("element(v, i): v is not a vector column")),
            ValueRef::Blob(_) => Ok(Value::Null),
            _ => Err(user_error(
                "element(v, i) and v[i] index a vector column (psi, observation, obs_mean)",
            )),
        }
    })?;
    for (name, sqrt, population) in [
        ("stddev", true, false),
        ("stddev_samp", true, false),
        ("stddev_pop", true, true),
        ("variance", false, false),
        ("var_samp", false, false),
        ("var_pop", false, true),
    ] {
        conn.create_aggregate_function(name, 1, pure, Spread { sqrt, population })?;
    }
    Ok(())
}

fn user_error(msg: &str) -> rusqlite::Error {
    rusqlite::Error::UserFunctionError(msg.into())
}

/// Variance or standard deviation, by Welford's update (count, mean, sum of squared deviations).
struct Spread {
    sqrt: bool,
    population: bool,
}

impl Aggregate<(u64, f64, f64), Option<f64>> for Spread {
    fn init(&self, _: &mut Context<'_>) -> rusqlite::Result<(u64, f64, f64)> {
        Ok((0, 0.0, 0.0))
    }

    fn step(&self, ctx: &mut Context<'_>, acc: &mut (u64, f64, f64)) -> rusqlite::Result<()> {
        let x = match ctx.get_raw(0) {
            ValueRef::Null => return Ok(()),
            ValueRef::Integer(i) => i as f64,
            ValueRef::Real(x) => x,
            _ => return Err(user_error("stddev and variance take numbers")),
        };
        acc.0 += 1;
        let d = x - acc.1;
        acc.1 += d / acc.0 as f64;
        acc.2 += d * (x - acc.1);
        Ok(())
    }

    fn finalize(
        &self,
        _: &mut Context<'_>,
        acc: Option<(u64, f64, f64)>,
    ) -> rusqlite::Result<Option<f64>> {
        let Some((n, _, m2)) = acc else {
            return Ok(None);
        };
        let dof = if self.population {
            n
        } else {
            n.saturating_sub(1)
        };
        if dof == 0 {
            return Ok(None);
        }
        let var = m2 / dof as f64;
        Ok(Some(if self.sqrt { var.sqrt() } else { var }))
    }
}

/// Run a prepared query and return its answer as one batch.
pub fn answer(stmt: &mut Statement) -> rusqlite::Result<RecordBatch> {
    let names: Vec<String> = stmt.column_names().map(str::to_string).collect();
    let declared: Vec<Option<Kind>> = stmt
        .columns()
        .map(|c| c.decl_type().and_then(Kind::from_decl))
        .collect();
    let n = names.len();
    let mut values: Vec<Vec<Value>> = vec![Vec::new(); n];
    let mut rows = stmt.query([])?;
    let mut height = 0;
    while let Some(row) = rows.next()? {
        for (c, col) in values.iter_mut().enumerate() {
            col.push(row.get::<_, Value>(c)?);
        }
        height += 1;
    }
    let mut fields = Vec::with_capacity(n);
    let mut arrays = Vec::with_capacity(n);
    for ((name, decl), vals) in names.iter().zip(declared).zip(&values) {
        let a = match decl.filter(|k| vals.iter().all(|v| k.holds(v))) {
            Some(kind) => typed(kind, vals),
            None => inferred(vals),
        };
        fields.push(Field::new(name, a.data_type().clone(), true));
        arrays.push(a);
    }
    let options = arrow_array::RecordBatchOptions::new().with_row_count(Some(height));
    Ok(
        RecordBatch::try_new_with_options(Arc::new(Schema::new(fields)), arrays, &options)
            .expect("columns built to their fields"),
    )
}

/// A column of values `kind` holds (checked by the caller) as its Arrow array.
fn typed(kind: Kind, vals: &[Value]) -> ArrayRef {
    fn int(v: &Value) -> Option<i64> {
        match v {
            Value::Integer(i) => Some(*i),
            _ => None,
        }
    }
    fn real(v: &Value) -> Option<f64> {
        match v {
            Value::Integer(i) => Some(*i as f64),
            Value::Real(x) => Some(*x),
            _ => None,
        }
    }
    match kind {
        Kind::Bool => Arc::new(
            vals.iter()
                .map(|v| int(v).map(|i| i != 0))
                .collect::<BooleanArray>(),
        ),
        Kind::I32 => Arc::new(
            vals.iter()
                .map(|v| int(v).map(|i| i as i32))
                .collect::<Int32Array>(),
        ),
        Kind::U32 => Arc::new(
            vals.iter()
                .map(|v| int(v).map(|i| i as u32))
                .collect::<UInt32Array>(),
        ),
        Kind::I64 => Arc::new(vals.iter().map(int).collect::<Int64Array>()),
        Kind::U64 => Arc::new(
            vals.iter()
                .map(|v| int(v).map(|i| i as u64))
                .collect::<UInt64Array>(),
        ),
        // the f64 of an f32 value converts back exactly
        Kind::F32 => Arc::new(
            vals.iter()
                .map(|v| real(v).map(|x| x as f32))
                .collect::<Float32Array>(),
        ),
        Kind::F64 => Arc::new(vals.iter().map(real).collect::<Float64Array>()),
        Kind::Text => Arc::new(
            vals.iter()
                .map(|v| match v {
                    Value::Text(s) => Some(s.as_str()),
                    _ => None,
                })
                .collect::<StringArray>(),
        ),
        Kind::Vector(e, w) => vectors(e, Some(w), vals),
    }
}

/// A column of vector BLOBs (of element type `e`) as a fixed-size list when `width` is known, else a list.
fn vectors(e: Elem, width: Option<usize>, vals: &[Value]) -> ArrayRef {
    let lens: Vec<usize> = vals
        .iter()
        .map(|v| match v {
            Value::Blob(b) => decode(b).map_or(0, |(_, n)| n),
            _ => 0,
        })
        .collect();
    let nulls: NullBuffer = vals.iter().map(|v| !matches!(v, Value::Null)).collect();
    let nulls = (nulls.null_count() > 0).then_some(nulls);
    macro_rules! flat {
        ($t:ty, $conv:expr) => {{
            let mut out: Vec<<$t as ArrowPrimitiveType>::Native> = Vec::new();
            for (v, n) in vals.iter().zip(&lens) {
                match v {
                    Value::Blob(b) => {
                        for i in 0..*n {
                            out.push($conv(element_of(b, i).expect("a vector")));
                        }
                    }
                    _ => out.extend(std::iter::repeat_n(
                        <$t as ArrowPrimitiveType>::Native::default(),
                        width.unwrap_or(0),
                    )),
                }
            }
            Arc::new(PrimitiveArray::<$t>::from(out)) as ArrayRef
        }};
    }
    let real = |v: Value| match v {
        Value::Real(x) => x,
        _ => 0.0,
    };
    let int = |v: Value| match v {
        Value::Integer(i) => i,
        _ => 0,
    };
    let values = match e {
        Elem::F32 => flat!(Float32Type, |v| real(v) as f32),
        Elem::F64 => flat!(Float64Type, real),
        Elem::U8 => flat!(UInt8Type, |v| int(v) as u8),
        Elem::I32 => flat!(Int32Type, |v| int(v) as i32),
        Elem::I64 => flat!(Int64Type, int),
    };
    let field = Arc::new(Field::new("item", e.arrow(), true));
    match width {
        Some(w) => Arc::new(FixedSizeListArray::new(field, w as i32, values, nulls)),
        None => Arc::new(ListArray::new(
            field,
            OffsetBuffer::from_lengths(lens),
            values,
            nulls,
        )),
    }
}

/// A column of values of no declared kind, typed by what they hold: integers, floats (integers among them
/// widened), text, or vectors of one element type; anything mixed as text.
fn inferred(vals: &[Value]) -> ArrayRef {
    let present = || vals.iter().filter(|v| !matches!(v, Value::Null));
    if present().all(|v| matches!(v, Value::Integer(_))) && present().next().is_some() {
        return typed(Kind::I64, vals);
    }
    if present().all(|v| matches!(v, Value::Integer(_) | Value::Real(_)))
        && present().next().is_some()
    {
        return typed(Kind::F64, vals);
    }
    let elems: Option<Vec<(Elem, usize)>> = present()
        .map(|v| match v {
            Value::Blob(b) => decode(b),
            _ => None,
        })
        .collect();
    if let Some(elems) = elems
        && let Some(&(e, w)) = elems.first()
        && elems.iter().all(|(e2, _)| *e2 == e)
    {
        let same = elems.iter().all(|(_, w2)| *w2 == w);
        return vectors(e, same.then_some(w), vals);
    }
    if present().all(|v| matches!(v, Value::Blob(_))) && present().next().is_some() {
        return Arc::new(
            vals.iter()
                .map(|v| match v {
                    Value::Blob(b) => Some(b.as_slice()),
                    _ => None,
                })
                .collect::<BinaryArray>(),
        );
    }
    Arc::new(
        vals.iter()
            .map(|v| match v {
                Value::Null => None,
                Value::Integer(i) => Some(i.to_string()),
                Value::Real(x) => Some(x.to_string()),
                Value::Text(s) => Some(s.clone()),
                Value::Blob(b) => Some(b.iter().map(|x| format!("{x:02x}")).collect()),
            })
            .collect::<StringArray>(),
    )
}

/// One value of an answer column as text, for the printed table: `null`, numbers (floats short, see
/// [`float`]), text as is, vectors as `[a, b, c]` (the first and last few of a long one).
pub fn cell(a: &dyn Array, row: usize) -> String {
    if a.is_null(row) {
        return "null".into();
    }
    match a.data_type() {
        ArrowType::Boolean => a.as_boolean().value(row).to_string(),
        ArrowType::UInt8 => a.as_primitive::<UInt8Type>().value(row).to_string(),
        ArrowType::Int32 => a.as_primitive::<Int32Type>().value(row).to_string(),
        ArrowType::Int64 => a.as_primitive::<Int64Type>().value(row).to_string(),
        ArrowType::UInt32 => a.as_primitive::<UInt32Type>().value(row).to_string(),
        ArrowType::UInt64 => a.as_primitive::<UInt64Type>().value(row).to_string(),
        ArrowType::Float32 => float(a.as_primitive::<Float32Type>().value(row) as f64),
        ArrowType::Float64 => float(a.as_primitive::<Float64Type>().value(row)),
        ArrowType::Utf8 => a.as_string::<i32>().value(row).to_string(),
        ArrowType::Binary => {
            let b = a.as_binary::<i32>().value(row);
            format!(
                "x'{}'",
                b.iter().map(|x| format!("{x:02x}")).collect::<String>()
            )
        }
        ArrowType::FixedSizeList(..) => list(a.as_fixed_size_list().value(row).as_ref()),
        ArrowType::List(_) => list(a.as_list::<i32>().value(row).as_ref()),
        other => format!("<{other}>"),
    }
}

fn list(items: &dyn Array) -> String {
    const SHOWN: usize = 6;
    let n = items.len();
    let parts: Vec<String> = if n <= SHOWN {
        (0..n).map(|i| cell(items, i)).collect()
    } else {
        (0..SHOWN - 1)
            .map(|i| cell(items, i))
            .chain(["…".to_string(), cell(items, n - 1)])
            .collect()
    };
    format!("[{}]", parts.join(", "))
}

/// The shortest text that reads back as the same value, or 6 decimals (6 significant digits in exponent
/// form outside 0.001..10⁶) when that is long.
pub fn float(x: f64) -> String {
    let short = format!("{x}");
    if short.len() <= 10 {
        short
    } else if (1e-3..1e6).contains(&x.abs()) {
        format!("{x:.6}")
            .trim_end_matches('0')
            .trim_end_matches('.')
            .to_string()
    } else {
        format!("{x:.5e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_round_trip_through_their_declared_names() {
        for k in [
            Kind::Bool,
            Kind::I32,
            Kind::I64,
            Kind::U32,
            Kind::U64,
            Kind::F32,
            Kind::F64,
            Kind::Text,
            Kind::Vector(Elem::F32, 29),
            Kind::Vector(Elem::U8, 12288),
            Kind::Vector(Elem::I64, 3),
        ] {
            assert_eq!(Kind::from_decl(&k.decl()), Some(k), "{}", k.decl());
        }
        assert_eq!(Kind::from_decl("INTEGER"), None);
        assert_eq!(Kind::from_decl("BLOB_zX3"), None);
    }

    /// The spread aggregates against a two-pass reference, and element() against the vector it reads.
    #[test]
    fn functions_answer_as_their_references() {
        let conn = Connection::open_in_memory().unwrap();
        register_functions(&conn).unwrap();
        let xs = [1.5f64, 2.0, -3.25, 10.0, 0.125];
        conn.execute_batch("CREATE TABLE t (x FLOAT64)").unwrap();
        for x in xs {
            conn.execute("INSERT INTO t VALUES (?1)", [x]).unwrap();
        }
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let ss: f64 = xs.iter().map(|x| (x - mean) * (x - mean)).sum();
        let got: (f64, f64, f64, f64) = conn
            .query_row(
                "SELECT stddev(x), var_pop(x), variance(x), stddev_pop(x) FROM t",
                [],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
            )
            .unwrap();
        let n = xs.len() as f64;
        assert!((got.0 - (ss / (n - 1.0)).sqrt()).abs() < 1e-12, "{got:?}");
        assert!((got.1 - ss / n).abs() < 1e-12, "{got:?}");
        assert!((got.2 - ss / (n - 1.0)).abs() < 1e-12, "{got:?}");
        assert!((got.3 - (ss / n).sqrt()).abs() < 1e-12, "{got:?}");
        // one value has no sample spread
        let one: Option<f64> = conn
            .query_row("SELECT stddev(x) FROM t WHERE x > 5", [], |r| r.get(0))
            .unwrap();
        assert_eq!(one, None);

        let v = Arc::new(Float32Array::from(vec![0.5f32, -1.25, 3.0, 7.0, 8.0, 9.0])) as ArrayRef;
        let blob = encode(&v, Elem::F32, 1, 3);
        let get = |i: i64| -> Option<f64> {
            conn.query_row("SELECT element(?1, ?2)", (&blob, i), |r| r.get(0))
                .unwrap()
        };
        assert_eq!(get(1), Some(7.0));
        assert_eq!(get(3), Some(9.0));
        assert_eq!(get(4), None);
        assert_eq!(get(0), None);
        assert!(
            conn.query_row("SELECT element('text', 1)", [], |r| r.get::<_, f64>(0))
                .is_err()
        );
    }

    #[test]
    fn floats_are_short() {
        assert_eq!(float(0.5), "0.5");
        assert_eq!(float(1.0 / 3.0), "0.333333");
        assert_eq!(float(1e-9 / 3.0), "3.33333e-10");
    }
}

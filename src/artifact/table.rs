//! Column access helpers shared by the stages: typed views of Arrow columns and the trajectory-order check.

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, UInt32Type};
use arrow_array::{Array, RecordBatch};
use arrow_schema::DataType;

/// A column problem, reported with the column name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ColumnError {
    #[error("missing column `{0}`")]
    Missing(String),
    #[error("column `{name}` has type {found}, expected {expected}")]
    Type {
        name: String,
        found: String,
        expected: String,
    },
    #[error("column `{0}` contains nulls")]
    Nulls(String),
}

fn column<'a>(batch: &'a RecordBatch, name: &str) -> Result<&'a dyn Array, ColumnError> {
    batch
        .column_by_name(name)
        .map(|c| c.as_ref())
        .ok_or_else(|| ColumnError::Missing(name.into()))
}

fn type_err(name: &str, found: &DataType, expected: &str) -> ColumnError {
    ColumnError::Type {
        name: name.into(),
        found: crate::artifact::schema::type_name(found),
        expected: expected.into(),
    }
}

/// Append a UInt32 column's values.
pub fn extend_u32(batch: &RecordBatch, name: &str, out: &mut Vec<u32>) -> Result<(), ColumnError> {
    let c = column(batch, name)?;
    let a = c
        .as_primitive_opt::<UInt32Type>()
        .ok_or_else(|| type_err(name, c.data_type(), "UInt32"))?;
    if a.null_count() > 0 {
        return Err(ColumnError::Nulls(name.into()));
    }
    out.extend_from_slice(a.values());
    Ok(())
}

/// Append a Boolean column's values.
pub fn extend_bool(
    batch: &RecordBatch,
    name: &str,
    out: &mut Vec<bool>,
) -> Result<(), ColumnError> {
    let c = column(batch, name)?;
    let a = c
        .as_boolean_opt()
        .ok_or_else(|| type_err(name, c.data_type(), "Boolean"))?;
    if a.null_count() > 0 {
        return Err(ColumnError::Nulls(name.into()));
    }
    out.extend(a.values().iter());
    Ok(())
}

/// Append a nullable Float64 column's values (NaN for nulls).
pub fn extend_f64_nullable(
    batch: &RecordBatch,
    name: &str,
    out: &mut Vec<f64>,
) -> Result<(), ColumnError> {
    let c = column(batch, name)?;
    let a = c
        .as_primitive_opt::<Float64Type>()
        .ok_or_else(|| type_err(name, c.data_type(), "Float64"))?;
    out.extend(a.iter().map(|v| v.unwrap_or(f64::NAN)));
    Ok(())
}

/// Append a numeric column's values as f64 (Float32, Float64, UInt32, UInt64 or Int64; NaN for nulls).
pub fn extend_number(
    batch: &RecordBatch,
    name: &str,
    out: &mut Vec<f64>,
) -> Result<(), ColumnError> {
    use arrow_array::types::{Int64Type, UInt64Type};
    let c = column(batch, name)?;
    let nan = f64::NAN;
    match c.data_type() {
        DataType::Float32 => out.extend(
            c.as_primitive::<Float32Type>()
                .iter()
                .map(|v| v.map_or(nan, f64::from)),
        ),
        DataType::Float64 => out.extend(
            c.as_primitive::<Float64Type>()
                .iter()
                .map(|v| v.unwrap_or(nan)),
        ),
        DataType::UInt32 => out.extend(
            c.as_primitive::<UInt32Type>()
                .iter()
                .map(|v| v.map_or(nan, f64::from)),
        ),
        DataType::UInt64 => out.extend(
            c.as_primitive::<UInt64Type>()
                .iter()
                .map(|v| v.map_or(nan, |x| x as f64)),
        ),
        DataType::Int64 => out.extend(
            c.as_primitive::<Int64Type>()
                .iter()
                .map(|v| v.map_or(nan, |x| x as f64)),
        ),
        other => return Err(type_err(name, other, "a number")),
    }
    Ok(())
}

/// Append a Utf8 column's values (empty for nulls).
pub fn extend_string(
    batch: &RecordBatch,
    name: &str,
    out: &mut Vec<String>,
) -> Result<(), ColumnError> {
    let c = column(batch, name)?;
    let a = c
        .as_string_opt::<i32>()
        .ok_or_else(|| type_err(name, c.data_type(), "Utf8"))?;
    out.extend(a.iter().map(|v| v.unwrap_or_default().to_string()));
    Ok(())
}

/// Width of a FixedSizeList<Float32, D> column, or a type error.
pub fn f32_list_width(dt: &DataType, name: &str) -> Result<usize, ColumnError> {
    match dt {
        DataType::FixedSizeList(f, n) if f.data_type() == &DataType::Float32 => Ok(*n as usize),
        other => Err(type_err(name, other, "FixedSizeList<Float32, D>")),
    }
}

/// Append a FixedSizeList<Float32, D> column's values, flattened row-major; returns D.
pub fn extend_f32_list(
    batch: &RecordBatch,
    name: &str,
    out: &mut Vec<f32>,
) -> Result<usize, ColumnError> {
    let c = column(batch, name)?;
    let d = f32_list_width(c.data_type(), name)?;
    let l = c.as_fixed_size_list();
    if l.null_count() > 0 || l.values().null_count() > 0 {
        return Err(ColumnError::Nulls(name.into()));
    }
    let vals = l.values().as_primitive::<Float32Type>();
    let start = l.offset() * d;
    out.extend_from_slice(&vals.values()[start..start + l.len() * d]);
    Ok(d)
}

/// Append a FixedSizeList<Int64, D> column's values, flattened row-major; returns D.
pub fn extend_i64_list(
    batch: &RecordBatch,
    name: &str,
    out: &mut Vec<i64>,
) -> Result<usize, ColumnError> {
    use arrow_array::types::Int64Type;
    let c = column(batch, name)?;
    let d = match c.data_type() {
        DataType::FixedSizeList(f, n) if f.data_type() == &DataType::Int64 => *n as usize,
        other => return Err(type_err(name, other, "FixedSizeList<Int64, D>")),
    };
    let l = c.as_fixed_size_list();
    if l.null_count() > 0 || l.values().null_count() > 0 {
        return Err(ColumnError::Nulls(name.into()));
    }
    let vals = l.values().as_primitive::<Int64Type>();
    let start = l.offset() * d;
    out.extend_from_slice(&vals.values()[start..start + l.len() * d]);
    Ok(d)
}

/// A break in the trajectory order of (episode, t) rows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OrderViolation {
    pub row: u64,
    pub msg: String,
}

/// Checks that rows come trajectory by trajectory: each episode value forms one contiguous run, episode
/// values strictly increase from run to run, and t counts 0, 1, 2, … within a run.
/// A sparse checker (for subsets such as the members table) only asks for strictly increasing (episode, t).
#[derive(Debug, Default)]
pub struct OrderChecker {
    row: u64,
    last: Option<(u32, u32)>,
    sparse: bool,
}

impl OrderChecker {
    /// A checker for a subset of states: (episode, t) strictly increasing, gaps allowed.
    pub fn sparse() -> Self {
        Self {
            sparse: true,
            ..Default::default()
        }
    }

    pub fn push(&mut self, episode: u32, t: u32) -> Result<(), OrderViolation> {
        let row = self.row;
        self.row += 1;
        let bad = |msg: String| Err(OrderViolation { row, msg });
        if self.sparse {
            if let Some(prev) = self.last
                && (episode, t) <= prev
            {
                return bad(format!(
                    "(episode {episode}, t {t}) follows (episode {}, t {}): rows are not in dataset order",
                    prev.0, prev.1
                ));
            }
            self.last = Some((episode, t));
            return Ok(());
        }
        match self.last {
            None if t != 0 => {
                return bad(format!(
                    "episode {episode} starts at t = {t}, expected t = 0"
                ));
            }
            Some((pe, pt)) if episode == pe && t != pt + 1 => {
                return bad(format!(
                    "episode {episode}: t = {t} follows t = {pt}, expected t = {}",
                    pt + 1
                ));
            }
            Some((pe, _)) if episode < pe => {
                return bad(format!(
                    "episode {episode} follows episode {pe}: rows are not in dataset order"
                ));
            }
            Some((pe, _)) if episode > pe && t != 0 => {
                return bad(format!(
                    "episode {episode} starts at t = {t}, expected t = 0"
                ));
            }
            _ => {}
        }
        self.last = Some((episode, t));
        Ok(())
    }
}

/// Trajectory boundaries of rows given in dataset order: `starts[k]..starts[k+1]` is trajectory k.
pub fn trajectory_starts(episodes: &[u32]) -> Vec<usize> {
    let mut starts = Vec::new();
    for (i, e) in episodes.iter().enumerate() {
        if i == 0 || episodes[i - 1] != *e {
            starts.push(i);
        }
    }
    starts.push(episodes.len());
    starts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn order_checker_accepts_dataset_order() {
        let mut c = OrderChecker::default();
        for (e, t) in [(0, 0), (0, 1), (0, 2), (3, 0), (3, 1), (7, 0)] {
            c.push(e, t).unwrap();
        }
    }

    #[test]
    fn order_checker_rejects_gaps_and_reordering() {
        let mut c = OrderChecker::default();
        c.push(0, 0).unwrap();
        assert_eq!(c.push(0, 2).unwrap_err().row, 1);
        let mut c = OrderChecker::default();
        c.push(1, 0).unwrap();
        assert!(c.push(0, 0).is_err());
        let mut c = OrderChecker::default();
        assert!(c.push(0, 1).is_err());
        let mut c = OrderChecker::default();
        c.push(0, 0).unwrap();
        assert!(c.push(1, 1).is_err());
    }

    #[test]
    fn trajectory_starts_splits_runs() {
        assert_eq!(trajectory_starts(&[0, 0, 1, 1, 1, 4]), vec![0, 2, 5, 6]);
        assert_eq!(trajectory_starts(&[]), vec![0]);
    }
}

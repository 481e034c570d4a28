//! The run's tables as polars frames, and answers back as Arrow batches: gas-etl reads and writes Parquet with
//! arrow-rs (its checksums checked on the way in) and hands polars only the columns a query names.
//!
//! The types that cross are those of the run's tables (`schemas/`) and of SQL answers over them: booleans,
//! 32- and 64-bit integers, floats, strings, and vectors of numbers (polars lists, which SQL indexes as
//! `psi[1]`; the tables hold them as fixed-size lists).

use std::any::Any;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array,
    Int64Array, RecordBatch, StringArray, UInt32Array, UInt64Array,
};
use arrow_schema::{DataType as ArrowType, Field as ArrowField, Schema as ArrowSchema};
use polars::prelude::*;

use crate::artifact::{self, ArtifactError};

/// A table a query reads: its path and polars schema. Scans read only the columns the query needs.
pub struct TableScan {
    path: PathBuf,
    schema: SchemaRef,
    /// The artifact layer's error of a failed scan (a damaged table), kept to report it as such.
    failure: Arc<Mutex<Option<ArtifactError>>>,
}

impl TableScan {
    /// The table at `path`, its schema read from the footer; scan failures land in `failure`.
    pub fn open(
        path: &Path,
        failure: Arc<Mutex<Option<ArtifactError>>>,
    ) -> Result<Self, ArtifactError> {
        let info = artifact::table_info(path)?;
        let mut schema = Schema::with_capacity(info.schema.fields().len());
        for f in info.schema.fields() {
            let dtype = polars_type(f.data_type())
                .ok_or_else(|| unsupported(path, f.name(), f.data_type()))?;
            schema.insert(f.name().as_str().into(), dtype);
        }
        Ok(Self {
            path: path.to_path_buf(),
            schema: Arc::new(schema),
            failure,
        })
    }

    pub fn lazy(self) -> PolarsResult<LazyFrame> {
        let name = "gas-etl table";
        LazyFrame::anonymous_scan(
            Arc::new(self),
            ScanArgsAnonymous {
                name,
                ..Default::default()
            },
        )
    }

    fn read(&self, columns: &[&str], n_rows: Option<usize>) -> Result<DataFrame, ArtifactError> {
        let batches = artifact::read_columns_parallel(&self.path, Some(columns), 1 << 16)?;
        let mut out = Vec::with_capacity(columns.len());
        for name in columns {
            let parts: Vec<ArrayRef> = batches
                .iter()
                .map(|b| b.column_by_name(name).expect("projected column").clone())
                .collect();
            let dtype = self.schema.get(name).expect("a column of the schema");
            out.push(to_series(&self.path, name, dtype, &parts)?.into_column());
        }
        let height = batches.iter().map(RecordBatch::num_rows).sum();
        let df = DataFrame::new(height, out)
            .map_err(|e| ArtifactError::invalid(&self.path, e.to_string()))?;
        Ok(match n_rows {
            Some(n) if n < height => df.head(Some(n)),
            _ => df,
        })
    }
}

impl AnonymousScan for TableScan {
    fn as_any(&self) -> &dyn Any {
        self
    }

    fn scan(&self, args: AnonymousScanArgs) -> PolarsResult<DataFrame> {
        let names: Vec<&str> = match &args.with_columns {
            Some(cols) => cols.iter().map(|c| c.as_str()).collect(),
            None => self.schema.iter_names().map(|n| n.as_str()).collect(),
        };
        self.read(&names, args.n_rows).map_err(|e| {
            let msg = e.to_string();
            *self.failure.lock().expect("scan failure lock") = Some(e);
            polars_err!(ComputeError: "{}", msg)
        })
    }

    fn schema(&self, _infer_schema_length: Option<usize>) -> PolarsResult<SchemaRef> {
        Ok(self.schema.clone())
    }

    fn allows_projection_pushdown(&self) -> bool {
        true
    }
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

/// The polars type of an Arrow column type, for the types gas-etl's tables use.
fn polars_type(t: &ArrowType) -> Option<DataType> {
    Some(match t {
        ArrowType::Boolean => DataType::Boolean,
        ArrowType::Int32 => DataType::Int32,
        ArrowType::Int64 => DataType::Int64,
        ArrowType::UInt32 => DataType::UInt32,
        ArrowType::UInt64 => DataType::UInt64,
        ArrowType::Float32 => DataType::Float32,
        ArrowType::Float64 => DataType::Float64,
        ArrowType::Utf8 => DataType::String,
        // a list, not a polars array: SQL's `psi[1]` indexes lists only
        ArrowType::FixedSizeList(inner, _) => match polars_type(inner.data_type())? {
            DataType::List(..) | DataType::String | DataType::Boolean => return None,
            dt => DataType::List(Box::new(dt)),
        },
        _ => return None,
    })
}

/// One column's pieces (one per batch) as one polars series of type `dtype`.
fn to_series(
    path: &Path,
    name: &str,
    dtype: &DataType,
    parts: &[ArrayRef],
) -> Result<Series, ArtifactError> {
    let name = PlSmallStr::from(name);
    macro_rules! prim {
        ($arr:ty) => {{
            let v: Vec<_> = parts
                .iter()
                .flat_map(|a| {
                    a.as_any()
                        .downcast_ref::<$arr>()
                        .expect("schema type")
                        .iter()
                })
                .collect();
            Series::new(name, v)
        }};
    }
    let Some(first) = parts.first() else {
        return Ok(Series::new_empty(name, dtype));
    };
    Ok(match first.data_type() {
        ArrowType::Boolean => prim!(BooleanArray),
        ArrowType::Int32 => prim!(Int32Array),
        ArrowType::Int64 => prim!(Int64Array),
        ArrowType::UInt32 => prim!(UInt32Array),
        ArrowType::UInt64 => prim!(UInt64Array),
        ArrowType::Float32 => prim!(Float32Array),
        ArrowType::Float64 => prim!(Float64Array),
        ArrowType::Utf8 => prim!(StringArray),
        ArrowType::FixedSizeList(_, w) => {
            let lists: Vec<&FixedSizeListArray> = parts
                .iter()
                .map(|a| {
                    a.as_any()
                        .downcast_ref::<FixedSizeListArray>()
                        .expect("schema type")
                })
                .collect();
            if lists.iter().any(|l| l.null_count() > 0) {
                return Err(ArtifactError::invalid(
                    path,
                    format!(
                        "vector column `{name}` has null rows, which `gas-etl query` does not read"
                    ),
                ));
            }
            let values: Vec<ArrayRef> = lists.iter().map(|l| l.values().clone()).collect();
            let inner = match dtype {
                DataType::List(inner) => inner.as_ref(),
                other => other,
            };
            let flat = to_series(path, &name, inner, &values)?;
            flat.reshape_array(&[ReshapeDimension::Infer, ReshapeDimension::new(*w as i64)])
                .and_then(|a| a.cast(dtype))
                .map_err(|e| ArtifactError::invalid(path, e.to_string()))?
        }
        other => return Err(unsupported(path, &name, other)),
    })
}

/// A polars answer as one Arrow batch. Types without an Arrow counterpart here (dates, say) are cast to text.
pub fn to_batch(df: &DataFrame) -> PolarsResult<RecordBatch> {
    let mut fields = Vec::with_capacity(df.width());
    let mut arrays = Vec::with_capacity(df.width());
    for c in df.columns() {
        let s = c.as_materialized_series();
        let a = to_arrow(s)?;
        fields.push(ArrowField::new(
            s.name().as_str(),
            a.data_type().clone(),
            true,
        ));
        arrays.push(a);
    }
    let schema = Arc::new(ArrowSchema::new(fields));
    let options = arrow_array::RecordBatchOptions::new().with_row_count(Some(df.height()));
    RecordBatch::try_new_with_options(schema, arrays, &options)
        .map_err(|e| polars_err!(ComputeError: "{}", e))
}

fn to_arrow(s: &Series) -> PolarsResult<ArrayRef> {
    Ok(match s.dtype() {
        DataType::Boolean => Arc::new(s.bool()?.iter().collect::<BooleanArray>()),
        DataType::Int32 => Arc::new(s.i32()?.iter().collect::<Int32Array>()),
        DataType::Int64 => Arc::new(s.i64()?.iter().collect::<Int64Array>()),
        DataType::UInt32 => Arc::new(s.u32()?.iter().collect::<UInt32Array>()),
        DataType::UInt64 => Arc::new(s.u64()?.iter().collect::<UInt64Array>()),
        DataType::Float32 => Arc::new(s.f32()?.iter().collect::<Float32Array>()),
        DataType::Float64 => Arc::new(s.f64()?.iter().collect::<Float64Array>()),
        DataType::String => Arc::new(s.str()?.iter().collect::<StringArray>()),
        DataType::List(_) => {
            let ca = s.list()?;
            let mut offsets = Vec::with_capacity(ca.len() + 1);
            offsets.push(0i32);
            let mut values = Series::new_empty(PlSmallStr::from("item"), ca.inner_dtype());
            for v in ca.amortized_iter() {
                let n = v.as_ref().map_or(0, |v| v.as_ref().len());
                offsets.push(offsets.last().copied().unwrap_or(0) + n as i32);
                if let Some(v) = v {
                    values.append(v.as_ref())?;
                }
            }
            let values = to_arrow(&values)?;
            let nulls = (ca.null_count() > 0).then(|| {
                ca.iter()
                    .map(|v| v.is_some())
                    .collect::<arrow_buffer::NullBuffer>()
            });
            let field = Arc::new(ArrowField::new("item", values.data_type().clone(), true));
            // vectors of one width (a column of the tables, say) go back as the tables hold them
            let width = offsets.get(1).copied().unwrap_or(0);
            if nulls.is_none() && width > 0 && offsets.windows(2).all(|w2| w2[1] - w2[0] == width) {
                return Ok(Arc::new(
                    FixedSizeListArray::try_new(field, width, values, None)
                        .map_err(|e| polars_err!(ComputeError: "{}", e))?,
                ));
            }
            Arc::new(
                arrow_array::ListArray::try_new(
                    field,
                    arrow_buffer::OffsetBuffer::new(offsets.into()),
                    values,
                    nulls,
                )
                .map_err(|e| polars_err!(ComputeError: "{}", e))?,
            )
        }
        DataType::Array(_, w) => {
            let ca = s.array()?;
            let values = to_arrow(&ca.get_inner())?;
            let nulls = (ca.null_count() > 0).then(|| {
                ca.iter()
                    .map(|v| v.is_some())
                    .collect::<arrow_buffer::NullBuffer>()
            });
            let field = Arc::new(ArrowField::new("item", values.data_type().clone(), true));
            Arc::new(
                FixedSizeListArray::try_new(field, *w as i32, values, nulls)
                    .map_err(|e| polars_err!(ComputeError: "{}", e))?,
            )
        }
        _ => to_arrow(&s.cast(&DataType::String)?)?,
    })
}

//! `gas-etl query ARTIFACTS/<file> "SQL"`: SQL over the tables of a pipeline's last run, with polars.
//!
//! Every table of the run is registered under its name ([`TABLES`]) as a scan that reads only the columns a
//! query needs (arrow-rs, the tables' chunk checksums checked; [`super::frame`]). Vector columns (`psi`,
//! `observation`, `obs_mean`) are polars lists; `psi[1]` picks an element (1-based, as in SQL). The answer
//! is printed as an aligned table or written with `--out X.parquet|X.csv` (atomically, like every gas-etl
//! output).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use polars::prelude::*;
use polars::sql::SQLContext;

use super::frame::{self, TableScan};
use crate::artifact::{self, ArtifactError};
use crate::pipeline::{self, PipelineError, Stage};

/// The tables a query can name, the stage that writes each and its file in that stage's directory.
pub const TABLES: &[(&str, Stage, &str)] = &[
    ("transitions", Stage::Ingest, "transitions.parquet"),
    ("val_transitions", Stage::Ingest, "val/transitions.parquet"),
    ("tdr_metrics", Stage::TrainTdr, "metrics.parquet"),
    ("embeddings", Stage::Embed, "embeddings.parquet"),
    ("te", Stage::TeFilter, "te.parquet"),
    ("nodes", Stage::Graph, "nodes.parquet"),
    ("members", Stage::Graph, "members.parquet"),
    ("edges", Stage::Graph, "edges.parquet"),
    ("policy_metrics", Stage::TrainPolicy, "metrics.parquet"),
    ("eval", Stage::Eval, "eval.parquet"),
    ("trajectories", Stage::Eval, "trajectories.parquet"),
];

#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    #[error(transparent)]
    Run(#[from] PipelineError),
    #[error(
        "unknown table `{name}`; fix: the tables of this run are {known} (tables of stages not yet run are absent)"
    )]
    UnknownTable { name: String, known: String },
    #[error("invalid query: {msg}; fix: correct the SQL (the tables of this run are {known})")]
    Invalid { msg: String, known: String },
    #[error(
        "{path}: column `{column}` is a vector ({dtype}), which CSV cannot hold; fix: select its elements \
         (e.g. {column}[1]) or write .parquet"
    )]
    CsvVector {
        path: PathBuf,
        column: String,
        dtype: String,
    },
    #[error(
        "{path}: inside the run's directory {run}, whose tables only its stages write; fix: write the answer \
         outside it"
    )]
    InsideRun { path: PathBuf, run: PathBuf },
    #[error(
        "the query has {n} AND/OR operators, more than the {max} one query may hold (polars plans long chains \
         slowly); fix: write a list of alternatives as `column IN (a, b, ...)`, which has no such limit",
        max = MAX_BOOLEAN_OPERATORS
    )]
    TooManyOperators { n: usize },
    #[error("{path}: unknown output format; fix: name the file X.parquet or X.csv")]
    OutFormat { path: PathBuf },
    #[error("{path}: writing the answer failed: {msg}")]
    Write { path: PathBuf, msg: String },
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
}

/// The tables of the last run under `root` that exist, by name.
pub fn run_tables(root: &Path) -> Result<Vec<(&'static str, PathBuf)>, QueryError> {
    let summary = pipeline::read_summary(root)?;
    Ok(TABLES
        .iter()
        .filter_map(|(name, stage, file)| {
            let p = summary.stage_dir(*stage)?.join(file);
            p.is_file().then_some((*name, p))
        })
        .collect())
}

/// Run `sql` over the tables of the last run under `root`.
pub fn query(root: &Path, sql: &str) -> Result<DataFrame, QueryError> {
    let tables = run_tables(root)?;
    query_tables(&tables, sql)
}

/// The most AND/OR operators one query may hold: polars plans a chain of them in time that grows faster
/// than the chain, and a long one overflows its stack.
pub const MAX_BOOLEAN_OPERATORS: usize = 500;

/// The AND and OR operators of `sql` (keywords, not words inside strings or quoted names).
fn boolean_operators(sql: &str) -> Option<usize> {
    use sqlparser::keywords::Keyword;
    use sqlparser::tokenizer::{Token, Tokenizer};
    let tokens = Tokenizer::new(&sqlparser::dialect::GenericDialect {}, sql)
        .tokenize()
        .ok()?;
    Some(
        tokens
            .iter()
            .filter(|t| matches!(t, Token::Word(w) if w.quote_style.is_none() && matches!(w.keyword, Keyword::AND | Keyword::OR)))
            .count(),
    )
}

/// Run `sql` over the given named Parquet tables.
pub fn query_tables(tables: &[(&str, PathBuf)], sql: &str) -> Result<DataFrame, QueryError> {
    // a query the tokenizer refuses is left to polars, whose message names the fault
    if let Some(n) = boolean_operators(sql).filter(|n| *n > MAX_BOOLEAN_OPERATORS) {
        return Err(QueryError::TooManyOperators { n });
    }
    let known = tables
        .iter()
        .map(|(n, _)| *n)
        .collect::<Vec<_>>()
        .join(", ");
    let invalid = |e: PolarsError| {
        let msg = e.to_string();
        // polars: "relation 'x' was not found"
        match msg
            .split_once("relation '")
            .and_then(|(_, rest)| rest.split_once("' was not found"))
        {
            Some((name, _)) => QueryError::UnknownTable {
                name: name.to_string(),
                known: known.clone(),
            },
            None => QueryError::Invalid {
                msg: msg.trim().replace('\n', " "),
                known: known.clone(),
            },
        }
    };
    let failure = Arc::new(Mutex::new(None));
    let mut ctx = SQLContext::new();
    for (name, path) in tables {
        let lf = TableScan::open(path, failure.clone())?
            .lazy()
            .map_err(invalid)?;
        ctx.register(name, lf);
    }
    ctx.execute(sql).and_then(|lf| lf.collect()).map_err(|e| {
        match failure.lock().expect("scan failure lock").take() {
            // a table that could not be read (damaged, say) is reported as such, not as a bad query
            Some(read) => QueryError::Artifact(read),
            None => invalid(e),
        }
    })
}

/// The answer as an aligned text table: a header, a rule, at most `max_rows` rows (numbers right-aligned),
/// and a last line with the row count.
pub fn render(df: &DataFrame, max_rows: usize) -> String {
    let cols = df.columns();
    let shown = df.height().min(max_rows);
    let mut cells: Vec<Vec<String>> = vec![Vec::with_capacity(shown); cols.len()];
    for (c, col) in cols.iter().enumerate() {
        for i in 0..shown {
            let v = col.get(i).map(|v| cell(&v)).unwrap_or_default();
            cells[c].push(v);
        }
    }
    let numeric: Vec<bool> = cols
        .iter()
        .map(|c| c.dtype().is_primitive_numeric())
        .collect();
    let widths: Vec<usize> = cols
        .iter()
        .zip(&cells)
        .map(|(c, v)| {
            v.iter()
                .map(|s| s.chars().count())
                .chain([c.name().chars().count()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let pad = |s: &str, w: usize, right: bool| {
        let n = w.saturating_sub(s.chars().count());
        if right {
            format!("{}{s}", " ".repeat(n))
        } else {
            format!("{s}{}", " ".repeat(n))
        }
    };
    let mut out = String::new();
    let header: Vec<String> = cols
        .iter()
        .enumerate()
        .map(|(c, col)| pad(col.name(), widths[c], numeric[c]))
        .collect();
    let _ = writeln!(out, "{}", header.join("  ").trim_end());
    let rule: Vec<String> = widths.iter().map(|w| "-".repeat(*w)).collect();
    let _ = writeln!(out, "{}", rule.join("  "));
    for i in 0..shown {
        let row: Vec<String> = cells
            .iter()
            .zip(&widths)
            .zip(&numeric)
            .map(|((col, w), num)| pad(&col[i], *w, *num))
            .collect();
        let _ = writeln!(out, "{}", row.join("  ").trim_end());
    }
    let n = df.height();
    let _ = if shown < n {
        writeln!(
            out,
            "({n} rows, first {shown} shown; --max-rows N shows more)"
        )
    } else {
        writeln!(out, "({n} row{})", if n == 1 { "" } else { "s" })
    };
    out
}

fn cell(v: &AnyValue) -> String {
    match v {
        AnyValue::Null => "null".into(),
        AnyValue::String(s) => (*s).to_string(),
        AnyValue::StringOwned(s) => s.to_string(),
        AnyValue::Float64(x) => float(*x),
        AnyValue::Float32(x) => float(*x as f64),
        other => other.to_string(),
    }
}

/// The shortest text that reads back as the same value, or 6 decimals (6 significant digits in exponent
/// form outside 0.001..10⁶) when that is long.
fn float(x: f64) -> String {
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

/// `p` made absolute with the symbolic links of its existing part resolved (the rest need not exist yet).
fn resolved(p: &Path) -> PathBuf {
    let abs = std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let mut existing = abs.as_path();
    let mut rest = Vec::new();
    while !existing.exists() {
        match (existing.parent(), existing.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name);
                existing = parent;
            }
            _ => break,
        }
    }
    let mut out = existing
        .canonicalize()
        .unwrap_or_else(|_| existing.to_path_buf());
    out.extend(rest.iter().rev());
    out
}

/// Write the answer to `path` (`.parquet` or `.csv`, chosen by the extension), atomically. `path` may not lie
/// inside `run` (the pipeline's artifact directory), whose tables gas-etl alone writes: an answer there could
/// replace a table later queries and stages read.
pub fn write_answer(df: &mut DataFrame, path: &Path, run: &Path) -> Result<(), QueryError> {
    let run_dir = resolved(run);
    if resolved(path).starts_with(&run_dir) {
        return Err(QueryError::InsideRun {
            path: path.to_path_buf(),
            run: run.to_path_buf(),
        });
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let csv = match ext.as_deref() {
        Some("parquet") => false,
        Some("csv") => true,
        _ => {
            return Err(QueryError::OutFormat {
                path: path.to_path_buf(),
            });
        }
    };
    if csv
        && let Some(c) = df
            .columns()
            .iter()
            .find(|c| matches!(c.dtype(), DataType::Array(..) | DataType::List(_)))
    {
        return Err(QueryError::CsvVector {
            path: path.to_path_buf(),
            column: c.name().to_string(),
            dtype: c.dtype().to_string(),
        });
    }
    artifact::check_replaceable(path)?;
    let write_err = |msg: String| QueryError::Write {
        path: path.to_path_buf(),
        msg,
    };
    let batch = frame::to_batch(df).map_err(|e| write_err(e.to_string()))?;
    let mut f = artifact::AtomicFile::create(path)?;
    if csv {
        write_csv(f.file(), &batch).map_err(write_err)?;
    } else {
        let mut w = parquet::arrow::ArrowWriter::try_new(f.file(), batch.schema(), None)
            .map_err(|e| write_err(e.to_string()))?;
        w.write(&batch).map_err(|e| write_err(e.to_string()))?;
        w.close().map_err(|e| write_err(e.to_string()))?;
    }
    f.commit()?;
    Ok(())
}

/// CSV with a header line; floats in their shortest exact form, missing values as empty fields.
fn write_csv(out: &mut std::fs::File, batch: &arrow_array::RecordBatch) -> Result<(), String> {
    use arrow_array::Array;
    let mut w = csv::Writer::from_writer(std::io::BufWriter::new(out));
    let names: Vec<&str> = batch
        .schema_ref()
        .fields()
        .iter()
        .map(|f| f.name().as_str())
        .collect();
    w.write_record(&names).map_err(|e| e.to_string())?;
    let columns = batch.columns();
    let mut row = Vec::with_capacity(columns.len());
    for i in 0..batch.num_rows() {
        row.clear();
        for c in columns {
            row.push(if c.is_null(i) {
                String::new()
            } else {
                csv_cell(c.as_ref(), i)
            });
        }
        w.write_record(&row).map_err(|e| e.to_string())?;
    }
    w.flush().map_err(|e| e.to_string())
}

fn csv_cell(c: &dyn arrow_array::Array, i: usize) -> String {
    use arrow_array::cast::AsArray;
    use arrow_array::types::*;
    use arrow_schema::DataType as T;
    match c.data_type() {
        T::Boolean => c.as_boolean().value(i).to_string(),
        T::Int32 => c.as_primitive::<Int32Type>().value(i).to_string(),
        T::Int64 => c.as_primitive::<Int64Type>().value(i).to_string(),
        T::UInt32 => c.as_primitive::<UInt32Type>().value(i).to_string(),
        T::UInt64 => c.as_primitive::<UInt64Type>().value(i).to_string(),
        T::Float32 => c.as_primitive::<Float32Type>().value(i).to_string(),
        T::Float64 => c.as_primitive::<Float64Type>().value(i).to_string(),
        T::Utf8 => c.as_string::<i32>().value(i).to_string(),
        other => unreachable!("{other} reaches CSV only as text (frame::to_batch)"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_aligns_and_counts() {
        let df = df! {
            "node" => [1u32, 22, 333],
            "name" => ["a", "bb", "c"],
            "w" => [0.5f64, 1.25, 10.0],
        }
        .unwrap();
        let t = render(&df, 2);
        let lines: Vec<&str> = t.lines().collect();
        // widths follow the rows shown
        assert_eq!(lines[0], "node  name     w");
        assert_eq!(lines[1], "----  ----  ----");
        assert_eq!(lines[2], "   1  a      0.5");
        assert_eq!(lines[3], "  22  bb    1.25");
        assert_eq!(lines[4], "(3 rows, first 2 shown; --max-rows N shows more)");
        assert_eq!(lines.len(), 5);
    }

    #[test]
    fn floats_are_short() {
        assert_eq!(float(0.5), "0.5");
        assert_eq!(float(1.0 / 3.0), "0.333333");
        assert_eq!(float(1e-9 / 3.0), "3.33333e-10");
    }

    #[test]
    fn unknown_tables_and_bad_sql_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.parquet");
        let schema =
            artifact::schema_ref(arrow_schema::Schema::new(vec![arrow_schema::Field::new(
                "a",
                arrow_schema::DataType::Int64,
                false,
            )]));
        let batch = arrow_array::RecordBatch::try_new(
            schema.clone(),
            vec![std::sync::Arc::new(arrow_array::Int64Array::from(vec![
                1i64, 2, 3,
            ]))],
        )
        .unwrap();
        let mut w =
            parquet::arrow::ArrowWriter::try_new(std::fs::File::create(&p).unwrap(), schema, None)
                .unwrap();
        w.write(&batch).unwrap();
        w.close().unwrap();
        let tables = [("t", p)];
        let ok = query_tables(&tables, "SELECT sum(a) AS s FROM t").unwrap();
        assert_eq!(ok.column("s").unwrap().get(0).unwrap(), AnyValue::Int64(6));
        match query_tables(&tables, "SELECT * FROM nope") {
            Err(QueryError::UnknownTable { name, known }) => {
                assert_eq!(name, "nope");
                assert_eq!(known, "t");
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            query_tables(&tables, "SELEKT 1"),
            Err(QueryError::Invalid { .. })
        ));
        // a long OR chain is refused before planning, the same alternatives as IN answer, and AND/OR inside
        // strings or quoted names do not count
        let ors = |n: usize| {
            (0..n)
                .map(|i| format!("a = {i}"))
                .collect::<Vec<_>>()
                .join(" OR ")
        };
        let t = std::time::Instant::now();
        match query_tables(
            &tables,
            &format!("SELECT count(*) AS n FROM t WHERE {}", ors(6000)),
        ) {
            Err(QueryError::TooManyOperators { n }) => assert_eq!(n, 5999),
            other => panic!("{other:?}"),
        }
        assert!(t.elapsed().as_secs_f64() < 5.0, "{:?}", t.elapsed());
        let ok = query_tables(
            &tables,
            &format!("SELECT count(*) AS n FROM t WHERE {}", ors(50)),
        )
        .unwrap();
        assert_eq!(ok.column("n").unwrap().get(0).unwrap(), AnyValue::UInt32(3));
        let list = (0..6000)
            .map(|i| i.to_string())
            .collect::<Vec<_>>()
            .join(", ");
        let ok = query_tables(
            &tables,
            &format!("SELECT count(*) AS n FROM t WHERE a IN ({list})"),
        )
        .unwrap();
        assert_eq!(ok.column("n").unwrap().get(0).unwrap(), AnyValue::UInt32(3));
        let words = format!("SELECT '{}' AS s FROM t", " OR".repeat(1000));
        assert_eq!(query_tables(&tables, &words).unwrap().height(), 3);
    }
}

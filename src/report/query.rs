//! `gas-etl query ARTIFACTS/<file> "SQL"`: SQL over the tables of a pipeline's last run, with SQLite.
//!
//! Each table of the run ([`TABLES`]) that a query names is copied into an in-memory SQLite database, with
//! only the columns the query names (all of them for `*`), after its chunk checksums are checked
//! ([`super::sql`]). Vector columns (`psi`, `observation`, `obs_mean`) are vectors SQL indexes as `psi[1]`
//! (1-based, as in SQL; rewritten to `element(psi, 1)`). Only reading statements run: an authorizer refuses
//! anything that would write, attach a file or change a setting. The answer is printed as an aligned table
//! or written with `--out X.parquet|X.csv` (atomically, like every gas-etl output).

use std::collections::HashSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use arrow_array::{Array, ArrayRef, RecordBatch};
use rusqlite::hooks::{AuthAction, AuthContext, Authorization};
use rusqlite::{Connection, limits::Limit};

use super::lex::{self, Kind};
use super::sql::{self, LoadError};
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
    #[error(
        "'{name}' is not a supported table function; fix: name one of this run's tables ({known}), which are all \
         a query reads"
    )]
    TableFunction { name: String, known: String },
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
        "the query has {n} AND/OR operators, more than the {max} one query may hold (SQLite nests a chain of \
         them one level per operator, to a depth of 1000 at most); fix: write a list of alternatives as \
         `column IN (a, b, ...)`, which has no such limit",
        max = MAX_BOOLEAN_OPERATORS
    )]
    TooManyOperators { n: usize },
    #[error("stopped by {signal} before the answer was complete")]
    Interrupted { signal: &'static str },
    #[error("{path}: unknown output format; fix: name the file X.parquet or X.csv")]
    OutFormat { path: PathBuf },
    #[error("{path}: writing the answer failed: {msg}")]
    Write { path: PathBuf, msg: String },
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
}

/// The tables of the last run under `root` that exist, by name; a sweep's directory
/// (`ARTIFACTS/sweeps/<name>`) has one, `results`.
pub fn run_tables(root: &Path) -> Result<Vec<(&'static str, PathBuf)>, QueryError> {
    let results = root.join("results.parquet");
    if results.is_file() && !root.join("summary.json").exists() {
        return Ok(vec![("results", results)]);
    }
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
pub fn query(root: &Path, sql: &str) -> Result<Answer, QueryError> {
    let tables = run_tables(root)?;
    query_tables(&tables, sql)
}

/// The answer to a query: its columns as one Arrow batch, typed as their tables' columns where they are one.
#[derive(Debug)]
pub struct Answer {
    pub batch: RecordBatch,
}

impl Answer {
    pub fn height(&self) -> usize {
        self.batch.num_rows()
    }

    /// The column names, in order.
    pub fn names(&self) -> Vec<&str> {
        self.batch
            .schema_ref()
            .fields()
            .iter()
            .map(|f| f.name().as_str())
            .collect()
    }

    pub fn column(&self, name: &str) -> Option<&ArrayRef> {
        self.batch.column_by_name(name)
    }

    /// Row `row` of column `name` as a float, if it is a number there.
    pub fn f64(&self, name: &str, row: usize) -> Option<f64> {
        use arrow_array::cast::AsArray;
        use arrow_array::types::*;
        use arrow_schema::DataType as T;
        let a = self.column(name)?;
        if row >= a.len() || a.is_null(row) {
            return None;
        }
        Some(match a.data_type() {
            T::Int32 => a.as_primitive::<Int32Type>().value(row) as f64,
            T::Int64 => a.as_primitive::<Int64Type>().value(row) as f64,
            T::UInt32 => a.as_primitive::<UInt32Type>().value(row) as f64,
            T::UInt64 => a.as_primitive::<UInt64Type>().value(row) as f64,
            T::Float32 => a.as_primitive::<Float32Type>().value(row) as f64,
            T::Float64 => a.as_primitive::<Float64Type>().value(row),
            T::Boolean => a.as_boolean().value(row) as u8 as f64,
            _ => return None,
        })
    }

    /// Row `row` of column `name` as a whole number, if it is one there.
    pub fn u64(&self, name: &str, row: usize) -> Option<u64> {
        use arrow_array::cast::AsArray;
        use arrow_array::types::*;
        use arrow_schema::DataType as T;
        let a = self.column(name)?;
        if row >= a.len() || a.is_null(row) {
            return None;
        }
        match a.data_type() {
            T::Int32 => u64::try_from(a.as_primitive::<Int32Type>().value(row)).ok(),
            T::Int64 => u64::try_from(a.as_primitive::<Int64Type>().value(row)).ok(),
            T::UInt32 => Some(a.as_primitive::<UInt32Type>().value(row) as u64),
            T::UInt64 => Some(a.as_primitive::<UInt64Type>().value(row)),
            _ => None,
        }
    }
}

/// The most AND/OR operators one query may hold: SQLite parses a chain of them into a tree one level deeper
/// per operator, and refuses trees deeper than 1000.
pub const MAX_BOOLEAN_OPERATORS: usize = 500;

/// What the tokens of a query tell before it runs.
#[derive(Debug, Default, PartialEq)]
struct Scan {
    /// The query with each `v[i]` rewritten to `element(v, i)`.
    sql: String,
    /// Every name in it (unquoted, lower case): the tables and columns it can touch.
    words: HashSet<String>,
    /// The names followed by `(`: functions, or table functions where a table belongs.
    called: HashSet<String>,
    /// A `*` or `t.*` in a select list: every column of the tables named.
    wildcard: bool,
    /// AND and OR keywords (not words inside strings or quoted names).
    boolean_operators: usize,
}

/// Scan `sql`'s tokens; `None` when it does not tokenize (SQLite's parser then names the fault).
fn scan(sql: &str) -> Option<Scan> {
    let toks = lex::tokens(sql)?;
    let keyword = |k: &Kind, kw: &[&str]| matches!(k, Kind::Word { value, quoted: false } if kw.iter().any(|w| value.eq_ignore_ascii_case(w)));
    let mut out = Scan::default();
    let mut cursor = 0;
    let mut prev: Option<&Kind> = None;
    let mut t = 0;
    while t < toks.len() {
        let tok = &toks[t].kind;
        match tok {
            Kind::Word { value, .. } => {
                out.words.insert(value.to_lowercase());
                if keyword(tok, &["AND", "OR"]) {
                    out.boolean_operators += 1;
                }
            }
            Kind::Punct(b'(') => {
                if let Some(Kind::Word { value, .. }) = prev {
                    out.called.insert(value.to_lowercase());
                }
            }
            Kind::Punct(b'*') => {
                out.wildcard |= match prev {
                    None | Some(Kind::Punct(b',' | b'.')) => true,
                    Some(k) => keyword(k, &["SELECT", "DISTINCT", "ALL"]),
                };
            }
            // `v[i]`: a (dotted) name right before the bracket (the lexer reads `[` as a subscript only there)
            Kind::Punct(b'[') if t > 0 => {
                let mut first = t - 1;
                while first >= 2
                    && matches!(toks[first - 1].kind, Kind::Punct(b'.'))
                    && matches!(toks[first - 2].kind, Kind::Word { .. })
                {
                    first -= 2;
                }
                let mut depth = 0usize;
                let close = (t..toks.len()).find(|&k| {
                    match toks[k].kind {
                        Kind::Punct(b'[') => depth += 1,
                        Kind::Punct(b']') => depth -= 1,
                        _ => {}
                    }
                    depth == 0
                });
                if let Some(close) = close {
                    let inner = scan(&sql[toks[t].end..toks[close].start])?;
                    out.words.extend(inner.words);
                    out.called.extend(inner.called);
                    out.wildcard |= inner.wildcard;
                    out.boolean_operators += inner.boolean_operators;
                    out.sql.push_str(&sql[cursor..toks[first].start]);
                    let _ = write!(
                        out.sql,
                        "element({}, {})",
                        &sql[toks[first].start..toks[t].start],
                        inner.sql
                    );
                    cursor = toks[close].end;
                    prev = Some(&toks[close].kind);
                    t = close + 1;
                    continue;
                }
            }
            _ => {}
        }
        if !matches!(tok, Kind::Space) {
            prev = Some(tok);
        }
        t += 1;
    }
    out.sql.push_str(&sql[cursor..]);
    Some(out)
}

/// Load the tables the query names (all when it could not be scanned), each with only the columns it names.
fn load_tables(
    conn: &Connection,
    tables: &[(&str, PathBuf)],
    scanned: Option<&Scan>,
) -> Result<(), LoadError> {
    for (name, path) in tables {
        let (named, wanted) = match scanned {
            Some(s) => (
                s.words.contains(&name.to_lowercase()),
                Some((&s.words, s.wildcard)),
            ),
            None => (true, None),
        };
        if !named {
            continue;
        }
        let wants = |col: &str| match wanted {
            Some((words, wildcard)) => wildcard || words.contains(&col.to_lowercase()),
            None => true,
        };
        sql::load(conn, name, path, wants)?;
    }
    Ok(())
}

/// Let the connection's statements only read (SELECT, the tables' columns, functions but `load_extension`); a
/// refused action is named in `seen` for the error.
fn read_only(conn: &mut Connection, seen: Arc<Mutex<Option<String>>>) -> rusqlite::Result<()> {
    conn.authorizer(Some(move |ctx: AuthContext<'_>| {
        let what = match ctx.action {
            AuthAction::Select | AuthAction::Read { .. } | AuthAction::Recursive => {
                return Authorization::Allow;
            }
            AuthAction::Function { function_name }
                if !function_name.eq_ignore_ascii_case("load_extension") =>
            {
                return Authorization::Allow;
            }
            AuthAction::Function { function_name } => format!("the function {function_name}"),
            AuthAction::Pragma { pragma_name, .. } => format!("PRAGMA {pragma_name}"),
            AuthAction::Attach { .. } => "ATTACH".to_string(),
            other => format!("{other:?}")
                .split([' ', '{'])
                .next()
                .unwrap_or("it")
                .to_uppercase(),
        };
        *seen.lock().expect("authorizer lock") = Some(what);
        Authorization::Deny
    }))
}

/// Run `sql` over the given named Parquet tables.
pub fn query_tables(tables: &[(&str, PathBuf)], sql: &str) -> Result<Answer, QueryError> {
    let known = tables
        .iter()
        .map(|(n, _)| *n)
        .collect::<Vec<_>>()
        .join(", ");
    let invalid = |msg: String| QueryError::Invalid {
        msg,
        known: known.clone(),
    };
    // a query the tokenizer refuses goes to SQLite whole, whose parser names the fault
    let scanned = scan(sql);
    if let Some(s) = &scanned
        && s.boolean_operators > MAX_BOOLEAN_OPERATORS
    {
        return Err(QueryError::TooManyOperators {
            n: s.boolean_operators,
        });
    }
    let sqlite = |e: rusqlite::Error| invalid(e.to_string());
    let mut conn = Connection::open_in_memory().map_err(sqlite)?;
    // no other database file can be opened from SQL
    conn.set_limit(Limit::SQLITE_LIMIT_ATTACHED, 0)
        .map_err(sqlite)?;
    sql::register_functions(&conn).map_err(sqlite)?;
    load_tables(&conn, tables, scanned.as_ref()).map_err(|e| match e {
        LoadError::Artifact(e) => QueryError::Artifact(e),
        LoadError::Sqlite(e) => sqlite(e),
    })?;
    let refused: Arc<Mutex<Option<String>>> = Arc::default();
    read_only(&mut conn, refused.clone()).map_err(sqlite)?;
    let interrupted = || {
        crate::interrupt::requested().map(|s| QueryError::Interrupted {
            signal: crate::interrupt::name(s),
        })
    };
    conn.progress_handler(100_000, Some(|| crate::interrupt::requested().is_some()))
        .map_err(sqlite)?;
    let text = scanned.as_ref().map_or(sql, |s| s.sql.as_str());
    let failed = |e: rusqlite::Error| -> QueryError {
        if let Some(e) = interrupted() {
            return e;
        }
        if let Some(what) = refused.lock().expect("authorizer lock").take() {
            return invalid(format!(
                "{what} is not allowed: a query only reads this run's tables with SELECT (or WITH ... SELECT)"
            ));
        }
        if matches!(e, rusqlite::Error::MultipleStatement) {
            return invalid("more than one statement".into());
        }
        let msg = match &e {
            rusqlite::Error::SqliteFailure(_, Some(m)) => m.clone(),
            other => other.to_string(),
        };
        if let Some(name) = msg.strip_prefix("no such table: ") {
            let name = name.trim_start_matches("main.");
            if scanned
                .as_ref()
                .is_some_and(|s| s.called.contains(&name.to_lowercase()))
            {
                return QueryError::TableFunction {
                    name: name.to_string(),
                    known: known.clone(),
                };
            }
            return QueryError::UnknownTable {
                name: name.trim_start_matches("main.").to_string(),
                known: known.clone(),
            };
        }
        invalid(msg.trim().replace('\n', " "))
    };
    let mut stmt = conn.prepare(text).map_err(failed)?;
    let batch = sql::answer(&mut stmt).map_err(failed)?;
    Ok(Answer { batch })
}

/// The answer as an aligned text table: a header, a rule, at most `max_rows` rows (numbers right-aligned),
/// and a last line with the row count.
pub fn render(answer: &Answer, max_rows: usize) -> String {
    let batch = &answer.batch;
    let names = answer.names();
    let cols = batch.columns();
    let shown = batch.num_rows().min(max_rows);
    let cells: Vec<Vec<String>> = cols
        .iter()
        .map(|c| (0..shown).map(|i| sql::cell(c.as_ref(), i)).collect())
        .collect();
    let numeric: Vec<bool> = cols.iter().map(|c| c.data_type().is_numeric()).collect();
    let widths: Vec<usize> = names
        .iter()
        .zip(&cells)
        .map(|(name, v)| {
            v.iter()
                .map(|s| s.chars().count())
                .chain([name.chars().count()])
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
    let header: Vec<String> = names
        .iter()
        .enumerate()
        .map(|(c, name)| pad(name, widths[c], numeric[c]))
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
    let n = batch.num_rows();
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
pub fn write_answer(answer: &Answer, path: &Path, run: &Path) -> Result<(), QueryError> {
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
    let batch = &answer.batch;
    if csv
        && let Some(f) = batch
            .schema_ref()
            .fields()
            .iter()
            .find(|f| f.data_type().is_nested())
    {
        return Err(QueryError::CsvVector {
            path: path.to_path_buf(),
            column: f.name().to_string(),
            dtype: f.data_type().to_string(),
        });
    }
    artifact::check_replaceable(path)?;
    let write_err = |msg: String| QueryError::Write {
        path: path.to_path_buf(),
        msg,
    };
    let mut f = artifact::AtomicFile::create(path)?;
    if csv {
        write_csv(f.file(), batch).map_err(write_err)?;
    } else {
        let mut w = parquet::arrow::ArrowWriter::try_new(f.file(), batch.schema(), None)
            .map_err(|e| write_err(e.to_string()))?;
        w.write(batch).map_err(|e| write_err(e.to_string()))?;
        w.close().map_err(|e| write_err(e.to_string()))?;
    }
    f.commit()?;
    Ok(())
}

/// CSV with a header line; floats in their shortest exact form, missing values as empty fields.
fn write_csv(out: &mut std::fs::File, batch: &RecordBatch) -> Result<(), String> {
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

/// A CSV field: floats in their shortest exact form (the printed table rounds them), everything else as the
/// printed table shows it (vectors are refused before).
fn csv_cell(c: &dyn Array, i: usize) -> String {
    use arrow_array::cast::AsArray;
    use arrow_array::types::{Float32Type, Float64Type};
    use arrow_schema::DataType as T;
    match c.data_type() {
        T::Float32 => c.as_primitive::<Float32Type>().value(i).to_string(),
        T::Float64 => c.as_primitive::<Float64Type>().value(i).to_string(),
        _ => sql::cell(c, i),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answer(columns: Vec<(&str, ArrayRef)>) -> Answer {
        Answer {
            batch: RecordBatch::try_from_iter(columns).unwrap(),
        }
    }

    #[test]
    fn render_aligns_and_counts() {
        let a = answer(vec![
            (
                "node",
                Arc::new(arrow_array::UInt32Array::from(vec![1u32, 22, 333])) as ArrayRef,
            ),
            (
                "name",
                Arc::new(arrow_array::StringArray::from(vec!["a", "bb", "c"])),
            ),
            (
                "w",
                Arc::new(arrow_array::Float64Array::from(vec![0.5f64, 1.25, 10.0])),
            ),
        ]);
        let t = render(&a, 2);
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
    fn subscripts_become_element_calls_and_names_are_collected() {
        let s = scan("SELECT n.psi[1], min(observation[i + 1]) AS x FROM nodes n WHERE a = 'v[1]' AND b OR c")
            .unwrap();
        assert_eq!(
            s.sql,
            "SELECT element(n.psi, 1), min(element(observation, i + 1)) AS x FROM nodes n WHERE a = 'v[1]' AND b OR c"
        );
        assert_eq!(s.boolean_operators, 2);
        assert!(!s.wildcard);
        for w in [
            "psi",
            "observation",
            "i",
            "nodes",
            "n",
            "a",
            "b",
            "c",
            "min",
        ] {
            assert!(s.words.contains(w), "{w}: {:?}", s.words);
        }
        assert!(!s.words.contains("v"));
        // lines and wide characters keep their offsets
        let s = scan("SELECT 'é', x\n  , psi[2]\nFROM t").unwrap();
        assert_eq!(s.sql, "SELECT 'é', x\n  , element(psi, 2)\nFROM t");
        for (sql, wildcard) in [
            ("SELECT * FROM t", true),
            ("SELECT DISTINCT * FROM t", true),
            ("SELECT a, t.* FROM t", true),
            ("SELECT count(*) FROM t", false),
            ("SELECT a * b FROM t", false),
            ("SELECT 2 * 3", false),
        ] {
            assert_eq!(scan(sql).unwrap().wildcard, wildcard, "{sql}");
        }
    }

    #[test]
    fn unknown_tables_and_bad_sql_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.parquet");
        let schema = artifact::schema_ref(arrow_schema::Schema::new(vec![
            arrow_schema::Field::new("a", arrow_schema::DataType::Int64, false),
            arrow_schema::Field::new("ok", arrow_schema::DataType::Boolean, false),
        ]));
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![
                Arc::new(arrow_array::Int64Array::from(vec![1i64, 2, 3])),
                Arc::new(arrow_array::BooleanArray::from(vec![true, false, true])),
            ],
        )
        .unwrap();
        let mut w =
            parquet::arrow::ArrowWriter::try_new(std::fs::File::create(&p).unwrap(), schema, None)
                .unwrap();
        w.write(&batch).unwrap();
        w.close().unwrap();
        let tables = [("t", p)];
        let ok = query_tables(&tables, "SELECT sum(a) AS s, ok FROM t WHERE a = 1").unwrap();
        assert_eq!(ok.u64("s", 0), Some(1));
        // a table's column keeps its type; an expression over it takes its values'
        assert_eq!(
            ok.column("ok").unwrap().data_type(),
            &arrow_schema::DataType::Boolean
        );
        let ok = query_tables(
            &tables,
            "SELECT ok, avg(CAST(ok AS DOUBLE)) AS f FROM t GROUP BY ok ORDER BY ok",
        )
        .unwrap();
        assert_eq!(render(&ok, 10).lines().nth(2), Some("false  0"));
        assert_eq!(ok.f64("f", 1), Some(1.0));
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
        match query_tables(&tables, "SELECT * FROM read_csv('/etc/passwd')") {
            Err(QueryError::TableFunction { name, .. }) => assert_eq!(name, "read_csv"),
            other => panic!("{other:?}"),
        }
        // only reading statements run
        for sql in [
            "DELETE FROM t",
            "CREATE TABLE x (a INT)",
            "PRAGMA table_info(t)",
            "ATTACH DATABASE 'x.db' AS x",
            "SELECT load_extension('x')",
            "SELECT 1; DELETE FROM t",
        ] {
            match query_tables(&tables, sql) {
                Err(QueryError::Invalid { msg, .. }) => {
                    assert!(!msg.is_empty(), "{sql}")
                }
                other => panic!("{sql}: {other:?}"),
            }
        }
        assert!(!std::path::Path::new("x.db").exists());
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
            &format!(
                "SELECT count(*) AS n FROM t WHERE {}",
                ors(MAX_BOOLEAN_OPERATORS + 1)
            ),
        )
        .unwrap();
        assert_eq!(ok.u64("n", 0), Some(3));
        let list = (0..6000)
            .map(|i| i.to_string())
            .collect::<Vec<_>>()
            .join(", ");
        let ok = query_tables(
            &tables,
            &format!("SELECT count(*) AS n FROM t WHERE a IN ({list})"),
        )
        .unwrap();
        assert_eq!(ok.u64("n", 0), Some(3));
        let words = format!("SELECT '{}' AS s FROM t", " OR".repeat(1000));
        assert_eq!(query_tables(&tables, &words).unwrap().height(), 3);
    }
}

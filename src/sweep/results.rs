//! A sweep's results: `results.parquet` (one row per run and task, from each evaluation's `stage.json`) and
//! `results.md`, a table per dataset with one row per setting: mean ± std over its seeds, per task and overall.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;

use arrow_array::{
    ArrayRef, BooleanArray, Float64Array, Int64Array, RecordBatch, StringArray, UInt32Array,
    UInt64Array,
};
use arrow_schema::DataType;
use serde_json::{Value, json};

use super::{Plan, SweepError, value_text};
use crate::artifact::{self, Provenance, schema};
use crate::pipeline::{self, Stage};
use crate::report::plot::ErrorLine;

/// One evaluated run, as the tables show it.
#[derive(Debug, Clone, PartialEq)]
pub struct RunResult {
    pub run: usize,
    /// Success per task (task id → percent), and overall.
    pub per_task: BTreeMap<u32, Option<f64>>,
    pub success: Option<f64>,
    pub episodes: u32,
    /// Build wall seconds of train-tdr, train-policy, eval, and all the run's stages.
    pub seconds: [f64; 4],
}

/// The evaluated runs of `plan` (runs whose evaluation is not built yet are left out).
pub fn collect(plan: &Plan) -> Vec<RunResult> {
    let mut out = Vec::new();
    for (r, _) in plan.runs.iter().enumerate() {
        let Some(eval) = pipeline::stage_record(&plan.instance(r, Stage::Eval).dir) else {
            continue;
        };
        let f = &eval.figures;
        let per_task = f
            .get("success_per_task")
            .and_then(Value::as_object)
            .map(|m| {
                m.iter()
                    .filter_map(|(k, v)| Some((k.parse::<u32>().ok()?, v.as_f64())))
                    .collect()
            })
            .unwrap_or_default();
        let built = |s: Stage| {
            pipeline::stage_record(&plan.instance(r, s).dir).map_or(0.0, |rec| rec.wall_s)
        };
        out.push(RunResult {
            run: r,
            per_task,
            success: f.get("success").and_then(Value::as_f64),
            episodes: f
                .get("episodes_per_task")
                .and_then(Value::as_u64)
                .unwrap_or(0) as u32,
            seconds: [
                built(Stage::TrainTdr),
                built(Stage::TrainPolicy),
                built(Stage::Eval),
                Stage::ALL.iter().map(|&s| built(s)).sum(),
            ],
        });
    }
    out
}

/// The Arrow type of an axis's column: integers, floats (integers and floats together as floats), strings or
/// booleans; anything else as its TOML text.
fn axis_type(values: &[toml::Value]) -> DataType {
    if values.iter().all(|v| v.is_integer()) {
        DataType::Int64
    } else if values.iter().all(|v| v.is_integer() || v.is_float()) {
        DataType::Float64
    } else if values.iter().all(|v| v.is_bool()) {
        DataType::Boolean
    } else {
        DataType::Utf8
    }
}

/// The run's axis values as a JSON object (canonical: sorted keys).
fn settings_json(settings: &[(String, toml::Value)]) -> String {
    let m: BTreeMap<&str, Value> = settings
        .iter()
        .map(|(k, v)| (k.as_str(), serde_json::to_value(v).unwrap_or(Value::Null)))
        .collect();
    artifact::canonical_json(&m)
}

/// Write `ARTIFACTS/sweeps/<name>/results.parquet` and `results.md`; returns their paths and the Markdown.
pub fn write(plan: &Plan) -> Result<(PathBuf, PathBuf, String), SweepError> {
    let results = collect(plan);
    let dir = plan.sweep.dir(&plan.artifacts);
    std::fs::create_dir_all(&dir).map_err(|e| artifact::ArtifactError::io(&dir, e))?;
    let axes: Vec<(String, DataType)> = plan
        .sweep
        .axes
        .iter()
        .map(|(k, v)| (k.clone(), axis_type(v)))
        .collect();
    let rows: Vec<(&RunResult, u32, Option<f64>)> = results
        .iter()
        .flat_map(|res| res.per_task.iter().map(move |(t, s)| (res, *t, *s)))
        .collect();
    let run = |res: &RunResult| &plan.runs[res.run];
    let text = |f: &dyn Fn(&RunResult) -> String| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|(r, _, _)| f(r)),
        ))
    };
    let float = |f: &dyn Fn(&RunResult) -> f64| -> ArrayRef {
        Arc::new(Float64Array::from_iter_values(
            rows.iter().map(|(r, _, _)| f(r)),
        ))
    };
    let hash = |s: Stage| move |r: &RunResult| plan.instance(r.run, s).hash.clone();
    let mut columns: Vec<ArrayRef> = vec![
        text(&|r| run(r).id.clone()),
        text(&|r| run(r).pipeline.dataset.clone()),
        text(&|r| run(r).pipeline.file.clone()),
        Arc::new(UInt64Array::from_iter_values(
            rows.iter().map(|(r, _, _)| run(r).seed),
        )),
        text(&|r| settings_json(&run(r).settings)),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|(_, t, _)| *t),
        )),
        Arc::new(Float64Array::from_iter(
            rows.iter().map(|(_, _, s)| s.filter(|x| x.is_finite())),
        )),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|(r, _, _)| r.episodes),
        )),
        text(&hash(Stage::TrainTdr)),
        text(&hash(Stage::Graph)),
        text(&hash(Stage::TrainPolicy)),
        text(&hash(Stage::Eval)),
        float(&|r| r.seconds[0]),
        float(&|r| r.seconds[1]),
        float(&|r| r.seconds[2]),
        float(&|r| r.seconds[3]),
    ];
    columns.extend(axis_columns(plan, &axes, &rows));
    let schema_ref = schema::sweep_results(&axes);
    let batch =
        RecordBatch::try_new(schema_ref.clone(), columns).expect("the columns follow the schema");
    let config = json!({
        "sweep": plan.sweep.path.display().to_string(),
        "seeds": plan.sweep.seeds,
        "axes": plan.sweep.axes.iter().map(|(k, v)| (k.clone(), v.iter().map(value_text).collect::<Vec<_>>())).collect::<BTreeMap<_, _>>(),
    });
    let inputs: BTreeMap<String, String> = results
        .iter()
        .map(|r| {
            let i = plan.instance(r.run, Stage::Eval);
            (i.key(), i.hash.clone())
        })
        .collect();
    let table = dir.join("results.parquet");
    artifact::write_table(
        &table,
        schema_ref,
        &[batch],
        Provenance::new(schema::SWEEP_RESULTS, &config, inputs),
    )?;
    let md = markdown(plan, &results);
    let md_path = dir.join("results.md");
    artifact::write_atomic(&md_path, md.as_bytes())?;
    write_report(plan, &results, &md)?;
    Ok((table, md_path, md))
}

/// One column per axis of the sweep, typed as the axis' values (see [`axis_type`]), over `rows`.
fn axis_columns(
    plan: &Plan,
    axes: &[(String, DataType)],
    rows: &[(&RunResult, u32, Option<f64>)],
) -> Vec<ArrayRef> {
    let run = |res: &RunResult| &plan.runs[res.run];
    let mut columns: Vec<ArrayRef> = Vec::new();
    for (a, (_, ty)) in axes.iter().enumerate() {
        let value = |r: &RunResult| run(r).settings[a].1.clone();
        columns.push(match ty {
            DataType::Int64 => Arc::new(Int64Array::from_iter_values(
                rows.iter()
                    .map(|(r, _, _)| value(r).as_integer().unwrap_or(0)),
            )),
            DataType::Float64 => Arc::new(Float64Array::from_iter_values(rows.iter().map(
                |(r, _, _)| {
                    let v = value(r);
                    v.as_float()
                        .or(v.as_integer().map(|i| i as f64))
                        .unwrap_or(f64::NAN)
                },
            ))),
            DataType::Boolean => Arc::new(BooleanArray::from_iter(
                rows.iter().map(|(r, _, _)| value(r).as_bool()),
            )),
            _ => Arc::new(StringArray::from_iter_values(
                rows.iter().map(|(r, _, _)| value_text(&value(r))),
            )),
        });
    }
    columns
}

/// A figure of the sweep report: the dataset file, the axis, and its lines.
pub type AxisFigure = (String, String, Vec<ErrorLine>);

/// Per dataset file and numeric axis: one line per combination of the other axes' values, each point the
/// axis value with the seeds' mean and standard deviation (0 for one seed) of the overall success.
pub fn axis_lines(plan: &Plan, results: &[RunResult]) -> Vec<AxisFigure> {
    let number = |v: &toml::Value| v.as_float().or(v.as_integer().map(|i| i as f64));
    let mut out = Vec::new();
    let mut files: Vec<&str> = plan.runs.iter().map(|r| r.pipeline.file.as_str()).collect();
    files.dedup();
    for file in files {
        for (a, (key, values)) in plan.sweep.axes.iter().enumerate() {
            if !values.iter().all(|v| number(v).is_some()) {
                continue;
            }
            let mut lines: BTreeMap<String, BTreeMap<String, (f64, Vec<f64>)>> = BTreeMap::new();
            for r in results
                .iter()
                .filter(|r| plan.runs[r.run].pipeline.file == file)
            {
                let settings = &plan.runs[r.run].settings;
                let others: Vec<String> = settings
                    .iter()
                    .enumerate()
                    .filter(|(b, _)| *b != a)
                    .map(|(_, (k, v))| format!("{k} = {}", value_text(v)))
                    .collect();
                let name = if others.is_empty() {
                    "mean ± std over seeds".to_string()
                } else {
                    others.join(", ")
                };
                let x = number(&settings[a].1).expect("a numeric axis");
                let point = lines
                    .entry(name)
                    .or_default()
                    .entry(value_text(&settings[a].1))
                    .or_insert((x, Vec::new()));
                point.1.extend(r.success);
            }
            let lines: Vec<ErrorLine> = lines
                .into_iter()
                .map(|(name, pts)| {
                    let mut v: Vec<(f64, f64, f64)> = pts
                        .into_values()
                        .filter_map(|(x, ys)| {
                            mean_std(&ys).map(|(m, s, _)| (x, m, s.unwrap_or(0.0)))
                        })
                        .collect();
                    v.sort_by(|p, q| p.0.total_cmp(&q.0));
                    (name, v)
                })
                .filter(|(_, v)| !v.is_empty())
                .collect();
            if !lines.is_empty() {
                out.push((file.to_string(), key.clone(), lines));
            }
        }
    }
    out
}

/// `ARTIFACTS/sweeps/<name>/report/index.html`: success against each numeric axis (error bars over seeds) and
/// the tables of `results.md`, written whole into `report.partial/` and renamed into place.
fn write_report(plan: &Plan, results: &[RunResult], md: &str) -> Result<(), SweepError> {
    let dir = plan.sweep.dir(&plan.artifacts);
    let work = dir.join("report.partial");
    let io = |p: &std::path::Path| {
        let p = p.to_path_buf();
        move |e: std::io::Error| SweepError::from(artifact::ArtifactError::io(p, e))
    };
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).map_err(io(&work))?;
    let esc = crate::report::esc;
    let mut html = format!(
        "<!doctype html>\n<html><head><meta charset=\"utf-8\"><title>sweep {0}</title></head><body>\n<h1>Sweep {0}</h1>\n<p>{1}: {2} runs, {3} evaluated.</p>\n",
        esc(&plan.sweep.name),
        esc(&plan.sweep.path.display().to_string()),
        plan.runs.len(),
        results.len()
    );
    for (k, (file, key, lines)) in axis_lines(plan, results).into_iter().enumerate() {
        let name = format!("axis-{k}.png");
        let path = work.join(&name);
        crate::report::plot::errorbars(
            &path,
            &format!("{file}: success against {key}"),
            &key,
            &lines,
        )
        .map_err(|e| SweepError::Executor {
            what: path.display().to_string(),
            msg: format!("drawing failed: {}", e.0),
            fix: "report this as a bug".into(),
        })?;
        html.push_str(&format!("<h2>{} against <code>{}</code></h2>\n<img src=\"{name}\" alt=\"success against {}\">\n", esc(&file), esc(&key), esc(&key)));
    }
    html.push_str(&format!(
        "<h2>Tables</h2>\n<pre>{}</pre>\n</body></html>\n",
        esc(md)
    ));
    artifact::write_atomic(&work.join("index.html"), html.as_bytes())?;
    let out = dir.join("report");
    let _ = std::fs::remove_dir_all(&out);
    std::fs::rename(&work, &out).map_err(io(&out))?;
    Ok(())
}

/// Mean and sample standard deviation (n − 1; `None` for one value) of the finite values.
pub fn mean_std(xs: &[f64]) -> Option<(f64, Option<f64>, usize)> {
    let v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let std = (v.len() > 1)
        .then(|| (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt());
    Some((mean, std, v.len()))
}

/// `m ± s` over `xs` (`m` for one value, `—` for none), one decimal: a table cell of seeds' figures.
pub fn cell(xs: &[f64]) -> String {
    match mean_std(xs) {
        None => "—".into(),
        Some((m, Some(s), _)) => format!("{m:.1} ± {s:.1}"),
        Some((m, None, _)) => format!("{m:.1}"),
    }
}

/// One table per dataset file: a row per setting (the axis values), its seeds' mean ± std per task and
/// overall (sample standard deviation over seeds), with n and the mean build time of a run.
pub fn markdown(plan: &Plan, results: &[RunResult]) -> String {
    let mut out = format!(
        "# Sweep {} ({})\n\nSuccess in percent, mean ± standard deviation over seeds (n − 1); each seed's figure is its \
         evaluation's success over every episode of the task.\n",
        plan.sweep.name,
        plan.sweep.path.display()
    );
    let evaluated = results.len();
    if evaluated < plan.runs.len() {
        let _ = writeln!(
            out,
            "\n{} of {} runs are evaluated; the others are left out.",
            evaluated,
            plan.runs.len()
        );
    }
    let mut files: Vec<&str> = plan.runs.iter().map(|r| r.pipeline.file.as_str()).collect();
    files.dedup();
    for file in files {
        let of: Vec<&RunResult> = results
            .iter()
            .filter(|r| plan.runs[r.run].pipeline.file == file)
            .collect();
        let tasks: Vec<u32> = {
            let mut t: Vec<u32> = of.iter().flat_map(|r| r.per_task.keys().copied()).collect();
            t.sort_unstable();
            t.dedup();
            t
        };
        let dataset = &plan
            .runs
            .iter()
            .find(|r| r.pipeline.file == file)
            .expect("a run")
            .pipeline
            .dataset;
        let _ = writeln!(out, "\n## {file} ({dataset})\n");
        let mut head: Vec<String> = plan
            .sweep
            .axes
            .iter()
            .map(|(k, _)| format!("`{k}`"))
            .collect();
        head.push("n".into());
        head.extend(tasks.iter().map(|t| format!("task {t}")));
        head.push("overall".into());
        head.push("run build s".into());
        let _ = writeln!(out, "| {} |", head.join(" | "));
        let _ = writeln!(out, "|{}", "---|".repeat(head.len()));
        let mut groups: Vec<(String, Vec<&RunResult>)> = Vec::new();
        for r in &of {
            let key = settings_json(&plan.runs[r.run].settings);
            match groups.iter_mut().find(|(k, _)| *k == key) {
                Some((_, g)) => g.push(r),
                None => groups.push((key, vec![r])),
            }
        }
        for (_, g) in groups {
            let first = &plan.runs[g[0].run];
            let mut row: Vec<String> = first.settings.iter().map(|(_, v)| value_text(v)).collect();
            row.push(g.len().to_string());
            for t in &tasks {
                let xs: Vec<f64> = g
                    .iter()
                    .filter_map(|r| r.per_task.get(t).copied().flatten())
                    .collect();
                row.push(cell(&xs));
            }
            let overall: Vec<f64> = g.iter().filter_map(|r| r.success).collect();
            row.push(format!("**{}**", cell(&overall)));
            let secs: Vec<f64> = g.iter().map(|r| r.seconds[3]).collect();
            row.push(format!(
                "{:.0}",
                secs.iter().sum::<f64>() / secs.len() as f64
            ));
            let _ = writeln!(out, "| {} |", row.join(" | "));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_sample_std() {
        let (m, s, n) = mean_std(&[90.0, 94.0, 98.0]).unwrap();
        assert_eq!((m, n), (94.0, 3));
        assert!((s.unwrap() - 4.0).abs() < 1e-12);
        assert_eq!(mean_std(&[50.0]), Some((50.0, None, 1)));
        assert_eq!(mean_std(&[f64::NAN]), None);
        assert_eq!(cell(&[90.0, 94.0, 98.0]), "94.0 ± 4.0");
        assert_eq!(cell(&[]), "—");
    }

    #[test]
    fn axis_columns_take_their_values_type() {
        use toml::Value as V;
        assert_eq!(axis_type(&[V::Integer(1), V::Integer(2)]), DataType::Int64);
        assert_eq!(
            axis_type(&[V::Integer(1), V::Float(0.5)]),
            DataType::Float64
        );
        assert_eq!(axis_type(&[V::Boolean(true)]), DataType::Boolean);
        assert_eq!(axis_type(&[V::String("ward".into())]), DataType::Utf8);
    }
}

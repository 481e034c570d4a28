//! `docs/results.md` as the current state, generated: the measurements (`measurements.toml` in a results
//! directory, one entry per run or per sweep's seeds of a dataset, each made from the run's `summary.json` or
//! the sweep's evaluations by `gas-etl results --record`) and the prose parts beside them (`*.md`) render into
//! one file with `gas-etl results --render DIR`: one table per dataset, its rows the CPU kinds it was measured
//! on, beside the paper's figure.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::pipeline::{self, Stage, Summary};
use crate::sweep::Plan;
use crate::sweep::results::{RunResult, cell, collect, mean_std};

/// The measurements file of a results directory.
pub const MEASUREMENTS: &str = "measurements.toml";
/// The part printed before the tables.
pub const INTRO: &str = "intro.md";

/// A results directory that cannot be read or rendered.
#[derive(Debug, thiserror::Error)]
pub enum ResultsError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {msg}; fix: {fix}")]
    Invalid {
        path: PathBuf,
        msg: String,
        fix: String,
    },
    #[error(transparent)]
    Pipeline(#[from] pipeline::PipelineError),
}

/// One measurement: a dataset on one CPU kind, over one or more training seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Measurement {
    /// OGBench dataset name.
    pub dataset: String,
    /// The CPU kind it ran on (model and the flags that matter).
    pub cpu: String,
    /// The training seeds, one per run.
    pub seeds: Vec<u64>,
    /// Overall success of each seed's run, percent (5 tasks × `episodes`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub success: Vec<f64>,
    /// The mean ± std as the source printed it, where it did not keep each seed's figure (then `success` is
    /// empty).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub reported: String,
    /// Success per task of each seed's run, percent (empty where the source did not keep it).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub per_task: Vec<Vec<f64>>,
    /// Episodes per task.
    pub episodes: u32,
    /// The profile and budget the runs trained with.
    pub budget: String,
    /// The whole job's wall time (a run's, or the mean per run of a sweep) and how it was measured.
    pub wall: String,
    /// The tool version (and commit) that ran it.
    pub commit: String,
    /// The day it was measured, YYYY-MM-DD.
    pub date: String,
    /// Where the figures come from: `summary.json`, a sweep's evaluations, or a run's report (transcribed).
    pub source: String,
    /// Anything else a reader needs to weigh the figure.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub note: String,
}

/// `measurements.toml`: the paper's figures (dataset → "mean ± std") and the measurements.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Measurements {
    /// GAS in the paper's Table 1 (8 seeds), in the table's order.
    #[serde(default)]
    pub paper: Vec<PaperFigure>,
    #[serde(default)]
    pub measurement: Vec<Measurement>,
}

/// One row of the paper's Table 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperFigure {
    pub dataset: String,
    /// GAS, mean ± std over 8 seeds, as printed.
    pub gas: String,
    /// The best baseline the paper lists beside it, with its name, as printed.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub best_baseline: String,
}

fn invalid(path: &Path, msg: String, fix: &str) -> ResultsError {
    ResultsError::Invalid {
        path: path.to_path_buf(),
        msg,
        fix: fix.to_string(),
    }
}

impl Measurements {
    /// Read and check `dir/measurements.toml`.
    pub fn read(dir: &Path) -> Result<Self, ResultsError> {
        let path = dir.join(MEASUREMENTS);
        let text = std::fs::read_to_string(&path).map_err(|source| ResultsError::Io {
            path: path.clone(),
            source,
        })?;
        let m: Self = toml::from_str(&text).map_err(|e| {
            invalid(
                &path,
                format!("not a measurements file ({e})"),
                "write [[measurement]] entries as `gas-etl results --record` prints them",
            )
        })?;
        for (i, x) in m.measurement.iter().enumerate() {
            x.check().map_err(|msg| {
                invalid(
                    &path,
                    format!("measurement {} ({}): {msg}", i + 1, x.dataset),
                    "give one figure per seed",
                )
            })?;
        }
        Ok(m)
    }
}

impl Measurement {
    fn check(&self) -> Result<(), String> {
        let per_seed = !self.success.is_empty();
        if self.seeds.is_empty() || (per_seed && self.success.len() != self.seeds.len()) {
            return Err(format!(
                "{} seeds but {} success figures",
                self.seeds.len(),
                self.success.len()
            ));
        }
        let reported = !self.reported.is_empty();
        if per_seed == reported {
            return Err(
                "give either `success` (one figure per seed) or `reported`, not both or neither"
                    .into(),
            );
        }
        if !self.per_task.is_empty() && self.per_task.len() != self.seeds.len() {
            return Err(format!(
                "per_task has {} rows for {} seeds",
                self.per_task.len(),
                self.seeds.len()
            ));
        }
        let all = self.success.iter().chain(self.per_task.iter().flatten());
        if let Some(x) = all.into_iter().find(|x| !(0.0..=100.0).contains(*x)) {
            return Err(format!("a success of {x} % is outside 0–100"));
        }
        Ok(())
    }

    /// The overall figure as a table cell: mean ± std over the seeds' successes, or the `reported` text.
    fn overall(&self) -> String {
        if self.success.is_empty() {
            self.reported.clone()
        } else {
            cell(&self.success)
        }
    }
}

/// The per-task means over seeds, `a / b / …`.
fn per_task_cell(per_task: &[Vec<f64>]) -> String {
    let tasks = per_task.iter().map(Vec::len).max().unwrap_or(0);
    if tasks == 0 {
        return "—".into();
    }
    (0..tasks)
        .map(|t| {
            let xs: Vec<f64> = per_task.iter().filter_map(|r| r.get(t).copied()).collect();
            mean_std(&xs).map_or("—".into(), |(m, _, _)| format!("{m:.1}"))
        })
        .collect::<Vec<_>>()
        .join(" / ")
}

/// The measurement a dataset's summary line shows: the most seeds, then the latest date, then the last entry
/// (`max_by` keeps the last of equal maxima).
fn headline<'a>(m: &'a Measurements, dataset: &str) -> Option<&'a Measurement> {
    m.measurement
        .iter()
        .filter(|x| x.dataset == dataset)
        .max_by(|a, b| (a.seeds.len(), &a.date).cmp(&(b.seeds.len(), &b.date)))
}

/// One line per dataset of the paper's Table 1: the paper's GAS and best baseline beside gas-etl's
/// [`headline`] figure (its seeds and CPU kind; the per-dataset tables below hold every measurement).
fn at_a_glance(m: &Measurements) -> String {
    let mut out = String::from(
        "\n## Table 1 at a glance\n\nThe paper's GAS (8 seeds) and best baseline beside gas-etl's figure with the most \
         seeds (then the latest) for each dataset of its Table 1; the tables below hold every measurement.\n\n\
         | dataset | paper GAS | paper's best baseline | gas-etl | seeds | CPU |\n|---|---|---|---|---|---|\n",
    );
    for p in &m.paper {
        let base = if p.best_baseline.is_empty() {
            "—"
        } else {
            &p.best_baseline
        };
        let (ours, n, cpu) = match headline(m, &p.dataset) {
            Some(x) => (
                x.overall(),
                x.seeds.len().to_string(),
                x.cpu
                    .split_once(" (")
                    .map_or(&*x.cpu, |(kind, _)| kind)
                    .to_string(),
            ),
            None => ("not measured yet".into(), "—".into(), "—".into()),
        };
        let _ = writeln!(
            out,
            "| {} | {} | {base} | {ours} | {n} | {cpu} |",
            p.dataset, p.gas
        );
    }
    out
}

/// The whole `docs/results.md` from the results directory `dir`: its intro, one table per dataset (the paper's
/// order, then the rest by name) and the other parts (`*.md`, by name).
pub fn render(dir: &Path) -> Result<String, ResultsError> {
    let m = Measurements::read(dir)?;
    let part = |name: &str| {
        let p = dir.join(name);
        std::fs::read_to_string(&p).map_err(|source| ResultsError::Io { path: p, source })
    };
    let mut out = part(INTRO)?;
    out.push_str(&at_a_glance(&m));
    out.push_str("\n## Success per dataset\n");
    let mut datasets: Vec<&str> = m.paper.iter().map(|p| p.dataset.as_str()).collect();
    let mut rest: Vec<&str> = m
        .measurement
        .iter()
        .map(|x| x.dataset.as_str())
        .filter(|d| !datasets.contains(d))
        .collect();
    rest.sort_unstable();
    rest.dedup();
    datasets.extend(rest);
    for d in datasets {
        let rows: Vec<&Measurement> = m.measurement.iter().filter(|x| x.dataset == d).collect();
        let paper = m.paper.iter().find(|p| p.dataset == d);
        let _ = write!(out, "\n### {d}\n\n");
        match paper {
            Some(p) if !p.best_baseline.is_empty() => {
                let _ = writeln!(
                    out,
                    "Paper: GAS {}; best baseline {}.\n",
                    p.gas, p.best_baseline
                );
            }
            Some(p) => {
                let _ = writeln!(out, "Paper: GAS {}.\n", p.gas);
            }
            None => out.push_str("Not in the paper's Table 1.\n\n"),
        }
        if rows.is_empty() {
            out.push_str("Not measured yet.\n");
            continue;
        }
        out.push_str(
            "| CPU | success % (mean ± std) | seeds × episodes × tasks | per seed | per task (mean) | budget | whole-job wall | commit | date | source | note |\n\
             |---|---|---|---|---|---|---|---|---|---|---|\n",
        );
        for x in rows {
            let seeds: Vec<String> = if x.success.is_empty() {
                vec![format!("seeds {:?}, each seed's figure not kept", x.seeds)]
            } else {
                x.seeds
                    .iter()
                    .zip(&x.success)
                    .map(|(s, v)| format!("{v:.1} (seed {s})"))
                    .collect()
            };
            let _ = writeln!(
                out,
                "| {} | **{}** | {} × {} × 5 | {} | {} | {} | {} | {} | {} | {} | {} |",
                x.cpu,
                x.overall(),
                x.seeds.len(),
                x.episodes,
                seeds.join(", "),
                per_task_cell(&x.per_task),
                x.budget,
                x.wall,
                x.commit,
                x.date,
                x.source,
                if x.note.is_empty() { "—" } else { &x.note },
            );
        }
    }
    let mut parts: Vec<String> = std::fs::read_dir(dir)
        .map_err(|source| ResultsError::Io {
            path: dir.to_path_buf(),
            source,
        })?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".md") && n != INTRO)
        .collect();
    parts.sort();
    for p in parts {
        out.push('\n');
        out.push_str(&part(&p)?);
    }
    Ok(out)
}

/// What `--record` fills in that no summary holds.
#[derive(Debug, Clone)]
pub struct RecordContext {
    pub cpu: String,
    pub date: String,
}

/// The CPU this runs on, as a measurement names it: the model, family and model numbers, and the flags that
/// decide the kernels (from /proc/cpuinfo; "unknown CPU" elsewhere).
pub fn this_cpu() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |k: &str| {
        info.lines()
            .find(|l| l.split(':').next().is_some_and(|n| n.trim() == k))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
    };
    let Some(model) = field("model name") else {
        return "unknown CPU".into();
    };
    let flags = field("flags").unwrap_or_default();
    let have: Vec<&str> = ["avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16"]
        .into_iter()
        .filter(|f| flags.split_whitespace().any(|x| x == *f))
        .collect();
    format!(
        "{model} (family {}, model {}; {})",
        field("cpu family").unwrap_or_default(),
        field("model").unwrap_or_default(),
        have.join(" ")
    )
}

/// The measurement of one pipeline run from its `summary.json` (under `root`, `ARTIFACTS/<file>`).
pub fn record_run(root: &Path, ctx: &RecordContext) -> Result<Measurement, ResultsError> {
    let s = pipeline::read_summary(root)?;
    let eval = s.eval.as_ref().ok_or_else(|| {
        invalid(
            &root.join("summary.json"),
            "the run has no evaluation".into(),
            "run the pipeline to its eval stage first",
        )
    })?;
    let seed = s
        .stage_dir(Stage::TrainTdr)
        .and_then(pipeline::stage_record)
        .and_then(|r| r.config.get("seed").and_then(Value::as_u64))
        .unwrap_or(0);
    let per_task = task_figures(eval.get("success_per_task"));
    Ok(Measurement {
        dataset: s.dataset.clone(),
        cpu: ctx.cpu.clone(),
        seeds: vec![seed],
        success: vec![eval.get("success").and_then(Value::as_f64).ok_or_else(|| {
            invalid(
                &root.join("summary.json"),
                "the evaluation gives no overall success".into(),
                "rerun the pipeline's eval stage",
            )
        })?],
        reported: String::new(),
        per_task: vec![per_task],
        episodes: eval
            .get("episodes_per_task")
            .and_then(Value::as_u64)
            .unwrap_or(0) as u32,
        budget: budget(&s),
        wall: format!(
            "{:.0} s (the stages' build times, summary.json)",
            built_s(&s)
        ),
        commit: s.tool.clone(),
        date: ctx.date.clone(),
        source: "summary.json".into(),
        note: String::new(),
    })
}

fn task_figures(v: Option<&Value>) -> Vec<f64> {
    let mut tasks: Vec<(u32, f64)> = v
        .and_then(Value::as_object)
        .into_iter()
        .flatten()
        .filter_map(|(k, v)| Some((k.parse().ok()?, v.as_f64()?)))
        .collect();
    tasks.sort_by_key(|t| t.0);
    tasks.into_iter().map(|t| t.1).collect()
}

fn budget(s: &Summary) -> String {
    format!("`--profile {}`", s.profile.as_deref().unwrap_or("(none)"))
}

fn built_s(s: &Summary) -> f64 {
    s.stages.iter().filter_map(|r| r.built_s).sum()
}

/// The measurements of a sweep: one per dataset file and setting, over its evaluated seeds.
pub fn record_sweep(plan: &Plan, ctx: &RecordContext) -> Vec<Measurement> {
    let results = collect(plan);
    let mut groups: BTreeMap<(String, String), Vec<&RunResult>> = BTreeMap::new();
    for r in &results {
        let run = &plan.runs[r.run];
        let setting = run
            .settings
            .iter()
            .map(|(k, v)| format!("{k} = {}", crate::sweep::value_text(v)))
            .collect::<Vec<_>>()
            .join(", ");
        groups
            .entry((run.pipeline.dataset.clone(), setting))
            .or_default()
            .push(r);
    }
    groups
        .into_iter()
        .map(|((dataset, setting), runs)| {
            let first = &plan.runs[runs[0].run];
            let mean_wall = runs.iter().map(|r| r.seconds[3]).sum::<f64>() / runs.len() as f64;
            let profile = first.pipeline.profile.as_deref().unwrap_or("(none)");
            Measurement {
                dataset,
                cpu: ctx.cpu.clone(),
                seeds: runs.iter().map(|r| plan.runs[r.run].seed).collect(),
                success: runs.iter().map(|r| r.success.unwrap_or(f64::NAN)).collect(),
                reported: String::new(),
                per_task: runs
                    .iter()
                    .map(|r| r.per_task.values().map(|v| v.unwrap_or(f64::NAN)).collect())
                    .collect(),
                episodes: runs[0].episodes,
                budget: if setting.is_empty() {
                    format!("`--profile {profile}`")
                } else {
                    format!("`--profile {profile}`, {setting}")
                },
                wall: format!("{mean_wall:.0} s mean per run (the stages' build times)"),
                // the version that built the evaluation, not this binary's
                commit: pipeline::stage_record(&plan.instance(runs[0].run, Stage::Eval).dir)
                    .map_or_else(crate::artifact::tool_version, |r| r.tool),
                date: ctx.date.clone(),
                source: format!("sweep {}", plan.sweep.path.display()),
                note: String::new(),
            }
        })
        .collect()
}

/// `[[measurement]]` entries as TOML, to append to a measurements file.
pub fn to_toml(ms: &[Measurement]) -> String {
    #[derive(Serialize)]
    struct Out<'a> {
        measurement: &'a [Measurement],
    }
    toml::to_string(&Out { measurement: ms }).expect("measurements serialise")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(seeds: &[u64], success: &[f64], per_task: Vec<Vec<f64>>) -> Measurement {
        Measurement {
            dataset: "antmaze-medium-navigate-v0".into(),
            cpu: "AMD EPYC Zen 3".into(),
            seeds: seeds.to_vec(),
            success: success.to_vec(),
            reported: String::new(),
            per_task,
            episodes: 50,
            budget: "`--profile cpu`".into(),
            wall: "1 h".into(),
            commit: "0.1.0 (abc)".into(),
            date: "2026-12-22".into(),
            source: "summary.json".into(),
            note: String::new(),
        }
    }

    fn dir_with(ms: &Measurements) -> tempfile::TempDir {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join(MEASUREMENTS), toml::to_string(ms).unwrap()).unwrap();
        std::fs::write(d.path().join(INTRO), "# Measured results\n").unwrap();
        std::fs::write(d.path().join("b-build.md"), "## Build\n").unwrap();
        std::fs::write(d.path().join("a-speed.md"), "## Speed\n").unwrap();
        d
    }

    #[test]
    fn a_dataset_table_gives_the_mean_over_seeds_beside_the_paper_and_the_parts_follow_by_name() {
        let ms = Measurements {
            paper: vec![
                PaperFigure {
                    dataset: "antmaze-medium-navigate-v0".into(),
                    gas: "96.3 ± 0.4".into(),
                    best_baseline: String::new(),
                },
                PaperFigure {
                    dataset: "antmaze-giant-navigate-v0".into(),
                    gas: "77.6 ± 2.9".into(),
                    best_baseline: String::new(),
                },
            ],
            measurement: vec![
                m(
                    &[0, 1, 2],
                    &[94.0, 96.0, 98.0],
                    vec![vec![90.0, 100.0], vec![92.0, 100.0], vec![94.0, 100.0]],
                ),
                // a later single seed elsewhere: its own row below, but not the summary line's figure
                Measurement {
                    cpu: "Intel Xeon (AMX)".into(),
                    date: "2026-12-23".into(),
                    ..m(&[0], &[99.0], vec![])
                },
            ],
        };
        let d = dir_with(&ms);
        let md = render(d.path()).unwrap();
        assert!(md.starts_with("# Measured results\n"), "{md}");
        assert!(md.contains("Paper: GAS 96.3 ± 0.4."), "{md}");
        assert!(md.contains("**96.0 ± 2.0** | 3 × 50 × 5"), "{md}");
        assert!(
            md.contains("| Intel Xeon (AMX) | **99.0** | 1 × 50 × 5"),
            "{md}"
        );
        assert!(md.contains("| 92.0 / 100.0 |"), "{md}");
        assert!(
            md.contains(
                "| antmaze-medium-navigate-v0 | 96.3 ± 0.4 | — | 96.0 ± 2.0 | 3 | AMD EPYC Zen 3 |\n\
                 | antmaze-giant-navigate-v0 | 77.6 ± 2.9 | — | not measured yet | — | — |\n"
            ),
            "{md}"
        );
        assert!(
            md.contains(
                "### antmaze-giant-navigate-v0\n\nPaper: GAS 77.6 ± 2.9.\n\nNot measured yet."
            ),
            "{md}"
        );
        let (speed, build) = (md.find("## Speed").unwrap(), md.find("## Build").unwrap());
        assert!(
            md.find("### antmaze-giant").unwrap() < speed && speed < build,
            "{md}"
        );
        // the round trip of --record's output
        let again: Measurements = toml::from_str(&to_toml(&ms.measurement)).unwrap();
        assert_eq!(again.measurement, ms.measurement);
    }

    #[test]
    fn a_measurement_whose_figures_do_not_match_its_seeds_is_refused_naming_the_file() {
        for bad in [
            m(&[0, 1], &[90.0], vec![]),
            m(&[0], &[90.0], vec![vec![1.0], vec![2.0]]),
            m(&[0], &[190.0], vec![]),
            m(&[0], &[], vec![]),
        ] {
            let d = dir_with(&Measurements {
                paper: vec![],
                measurement: vec![bad],
            });
            let e = render(d.path()).unwrap_err().to_string();
            assert!(
                e.contains(MEASUREMENTS) && e.contains("measurement 1"),
                "{e}"
            );
        }
    }

    #[test]
    fn the_committed_docs_results_md_is_what_render_prints_from_docs_results() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let want = render(&root.join("docs/results")).unwrap();
        let have = std::fs::read_to_string(root.join("docs/results.md")).unwrap();
        assert!(
            have == want,
            "docs/results.md is not what docs/results renders; fix: run \
             `gas-etl results --render docs/results > docs/results.md`"
        );
        assert!(
            have.lines().count() <= 300,
            "docs/results.md is over 300 lines"
        );
    }
}

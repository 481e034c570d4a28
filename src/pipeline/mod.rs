//! `gas-etl run pipelines/<dataset>.toml`: every stage of GAS as one reproducible batch job.
//!
//! A pipeline file names the dataset and gives each stage's settings (`[ingest]`, `[tdr]`, `[embed]`, `[te]`,
//! `[cluster]`, `[graph]`, `[policy]`, `[eval]`); `[profile.NAME]` tables override any of them (`--profile
//! NAME`). The file is read and validated into a [`Pipeline`] before any work starts.
//!
//! Stages form a DAG (policy training needs ψ and the transitions, not the graph). Each stage's output lives
//! in `ARTIFACTS/<file>/<stage>/<hash>/`, where the hash covers the stage's config and its inputs' hashes
//! (for ingest: the dataset files' sha256), so a stage whose hash exists is up to date and is skipped, and
//! changing θ_TE reruns only TE, cluster, graph and eval. A stage is built in `<hash>.partial/` and renamed
//! when it is complete; an interrupted training stage resumes from its last checkpoint there, and a training
//! stage that only raises `steps` over a finished run continues that run's checkpoint (the bytes are those of a
//! run trained from scratch: `--force` the stage to retrain it anyway). `<stage>/latest`
//! links the most recent hash, and `ARTIFACTS/<file>/summary.json` records every stage of the last run.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::artifact::{self, canonical_json, sha256_hex};
use crate::ingest;

/// Errors of a pipeline run. Stage failures carry the stage's own typed error.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("{path}: {msg}; fix: {fix}")]
    Config {
        path: PathBuf,
        msg: String,
        fix: String,
    },
    #[error("{path}: {}", artifact::io_text(source))]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Artifact(#[from] artifact::ArtifactError),
    #[error("stage {stage}: {source}")]
    Stage {
        stage: Stage,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

fn stage_err<E: std::error::Error + Send + Sync + 'static>(
    stage: Stage,
) -> impl Fn(E) -> PipelineError {
    move |e| PipelineError::Stage {
        stage,
        source: Box::new(e),
    }
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> PipelineError + '_ {
    move |source| PipelineError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The stages, in an order that respects the DAG.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Stage {
    Ingest,
    TrainTdr,
    Embed,
    TeFilter,
    Cluster,
    Graph,
    TrainPolicy,
    Eval,
}

impl Stage {
    pub const ALL: [Stage; 8] = [
        Stage::Ingest,
        Stage::TrainTdr,
        Stage::Embed,
        Stage::TeFilter,
        Stage::Cluster,
        Stage::Graph,
        Stage::TrainPolicy,
        Stage::Eval,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Ingest => "ingest",
            Stage::TrainTdr => "train-tdr",
            Stage::Embed => "embed",
            Stage::TeFilter => "te-filter",
            Stage::Cluster => "cluster",
            Stage::Graph => "graph",
            Stage::TrainPolicy => "train-policy",
            Stage::Eval => "eval",
        }
    }

    /// The stages whose outputs this one reads.
    pub fn deps(self) -> &'static [Stage] {
        match self {
            Stage::Ingest => &[],
            Stage::TrainTdr => &[Stage::Ingest],
            Stage::Embed => &[Stage::Ingest, Stage::TrainTdr],
            Stage::TeFilter => &[Stage::Embed],
            Stage::Cluster => &[Stage::Ingest, Stage::Embed, Stage::TeFilter],
            Stage::Graph => &[Stage::Cluster],
            Stage::TrainPolicy => &[Stage::Ingest, Stage::TrainTdr],
            Stage::Eval => &[
                Stage::Ingest,
                Stage::TrainTdr,
                Stage::Graph,
                Stage::TrainPolicy,
            ],
        }
    }

    /// Whether this stage reads, directly or through others, the output of `other`.
    pub fn depends_on(self, other: Stage) -> bool {
        self.deps()
            .iter()
            .any(|&d| d == other || d.depends_on(other))
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Stage {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Stage::ALL
            .into_iter()
            .find(|st| st.name() == s || (s == "te" && *st == Stage::TeFilter))
            .ok_or_else(|| {
                format!(
                    "unknown stage `{s}`; the stages are {}",
                    Stage::ALL.map(|s| s.name()).join(", ")
                )
            })
    }
}

mod cache;
mod file;
mod stages;

use cache::{StageLock, input_sha256, read_record, set_latest};
use stages::run_stage;

pub use file::Pipeline;

/// How to run a pipeline (none of this changes the results).
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Root of the artifact tree (default `artifacts`).
    pub artifacts: PathBuf,
    /// Rerun this stage and every stage that depends on it.
    pub from: Option<Stage>,
    /// Stop after this stage (only it and the stages it needs run).
    pub until: Option<Stage>,
    /// Rerun these stages even when up to date.
    pub force: Vec<Stage>,
    /// Python with ogbench==1.2.2 for the evaluation (default: gas-etl's venv, created on first use).
    pub python: Option<PathBuf>,
    /// Threads of the training loops (0: every core; None: [`crate::training::default_train_threads`]); not
    /// part of any hash, since the weights do not depend on it.
    pub train_threads: Option<usize>,
}

/// What a stage did in this run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Status {
    Ran,
    /// A training stage that continued from a checkpoint of an interrupted run.
    Resumed,
    UpToDate,
    /// Not requested (`--until`).
    NotRun,
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Status::Ran => "ran",
            Status::Resumed => "resumed",
            Status::UpToDate => "up to date",
            Status::NotRun => "not run",
        })
    }
}

/// `stage.json`, written last into a finished stage directory.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageRecord {
    pub stage: String,
    pub hash: String,
    pub tool: String,
    pub config: Value,
    pub inputs: BTreeMap<String, String>,
    /// Wall time of the run that built it.
    pub wall_s: f64,
    /// Key figures (rows, kept fraction, nodes, edges, success, …).
    pub figures: BTreeMap<String, Value>,
}

/// One stage in the summary.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageReport {
    pub stage: Stage,
    pub status: Status,
    pub hash: String,
    pub dir: PathBuf,
    /// Seconds spent in this run (0 when up to date).
    pub wall_s: f64,
    /// Seconds the stage took when it was built.
    pub built_s: Option<f64>,
    pub figures: BTreeMap<String, Value>,
}

/// `summary.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Summary {
    pub pipeline: PathBuf,
    pub profile: Option<String>,
    pub dataset: String,
    pub file: String,
    pub tool: String,
    pub wall_s: f64,
    pub stages: Vec<StageReport>,
    /// The graph's figures (nodes, edges, bridges, stitch links), when the graph exists.
    pub graph: Option<BTreeMap<String, Value>>,
    /// The evaluation's per-task and overall success, when it exists.
    pub eval: Option<BTreeMap<String, Value>>,
}

/// The summary of the last run under `root` (`ARTIFACTS/<file>`), with each stage's `dir` resolved under
/// `root` (the recorded paths are relative to wherever that run was started).
pub fn read_summary(root: &Path) -> Result<Summary, PipelineError> {
    let path = root.join("summary.json");
    let text = std::fs::read_to_string(&path).map_err(|e| PipelineError::Config {
        path: path.clone(),
        msg: format!("cannot read the run summary ({e})"),
        fix: "give the artifact directory of a pipeline (ARTIFACTS/<file>) after `gas-etl run` has finished in it".into(),
    })?;
    let mut s: Summary = serde_json::from_str(&text).map_err(|e| PipelineError::Config {
        path: path.clone(),
        msg: format!("not a gas-etl run summary ({e})"),
        fix: "rerun `gas-etl run` to rewrite it".into(),
    })?;
    for r in &mut s.stages {
        r.dir = root.join(r.stage.name()).join(&r.hash);
    }
    Ok(s)
}

/// A Markdown table of runs for `docs/results.md`, one row per summary: the dataset file and profile, the time
/// each training and evaluation stage took to build, the graph, the kept fraction and the success per task.
/// What `gas-etl results` prints.
pub fn results_table(summaries: &[Summary]) -> String {
    let mut out = String::from(
        "| file | profile | tool | built in (s) | train-tdr (s) | train-policy (s) | eval (s) | nodes / edges | TE kept | success per task (%) | success (%) |\n\
         |---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let secs = |x: Option<f64>| x.map_or("—".to_string(), |v| format!("{v:.0}"));
    for s in summaries {
        let built = |st: Stage| {
            s.stages
                .iter()
                .find(|r| r.stage == st)
                .and_then(|r| r.built_s)
        };
        let total: f64 = s.stages.iter().filter_map(|r| r.built_s).sum();
        let fig = |st: Stage, k: &str| {
            s.stages
                .iter()
                .find(|r| r.stage == st)
                .and_then(|r| r.figures.get(k))
                .and_then(Value::as_f64)
        };
        let graph = match (fig(Stage::Graph, "nodes"), fig(Stage::Graph, "edges")) {
            (Some(n), Some(e)) => format!("{n:.0} / {e:.0}"),
            _ => "—".into(),
        };
        let kept = fig(Stage::TeFilter, "kept_fraction")
            .map_or("—".into(), |k| format!("{:.1} %", 100.0 * k));
        let (per_task, overall) = match &s.eval {
            Some(e) => {
                let mut tasks: Vec<(usize, f64)> = e
                    .get("success_per_task")
                    .and_then(Value::as_object)
                    .into_iter()
                    .flatten()
                    .map(|(k, v)| (k.parse().unwrap_or(0), v.as_f64().unwrap_or(f64::NAN)))
                    .collect();
                tasks.sort_by_key(|t| t.0);
                let per: Vec<String> = tasks.iter().map(|t| format!("{:.0}", t.1)).collect();
                let all = e.get("success").and_then(Value::as_f64);
                (
                    per.join(" / "),
                    all.map_or("—".into(), |a| format!("{a:.1}")),
                )
            }
            None => ("—".into(), "—".into()),
        };
        out.push_str(&format!(
            "| {} | {} | {} | {:.0} | {} | {} | {} | {graph} | {kept} | {per_task} | {overall} |\n",
            s.file,
            s.profile.as_deref().unwrap_or("—"),
            s.tool,
            total,
            secs(built(Stage::TrainTdr)),
            secs(built(Stage::TrainPolicy)),
            secs(built(Stage::Eval)),
        ));
    }
    out
}

impl Summary {
    /// The directory of `stage` in this run, when it exists and is finished.
    pub fn stage_dir(&self, stage: Stage) -> Option<&Path> {
        self.stages
            .iter()
            .find(|r| r.stage == stage)
            .map(|r| r.dir.as_path())
            .filter(|d| d.join("stage.json").exists())
    }
}

/// Where a run shows its progress.
pub trait Reporter {
    /// A progress bar for `stage` (the stage sets its length).
    fn bar(&self, stage: Stage) -> ProgressBar;
    /// A one-line message.
    fn say(&self, msg: &str);
    /// A stage finished (or was found up to date).
    fn done(&self, _report: &StageReport) {}
}

/// A reporter that shows nothing (tests, libraries).
pub struct Quiet;

impl Reporter for Quiet {
    fn bar(&self, _stage: Stage) -> ProgressBar {
        ProgressBar::hidden()
    }
    fn say(&self, _msg: &str) {}
}

pub(super) fn finite(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

/// Run the pipeline's stages (see the module docs). Returns the summary, which is also written to
/// `ARTIFACTS/<file>/summary.json`.
pub fn run(p: &Pipeline, opts: &RunOptions, rep: &dyn Reporter) -> Result<Summary, PipelineError> {
    let started = Instant::now();
    let root = opts.artifacts.join(&p.file);
    let (train_npz, val_npz) = check_data_files(p, rep)?;
    // summary.json and stage.json record these paths, and JSON holds text only
    for (path, what) in [
        (&p.path, "the pipeline file's path"),
        (&root, "the artifact directory's path (--artifacts)"),
        (&train_npz, "the data file's path (data_dir, --data-dir)"),
    ] {
        if path.to_str().is_none() {
            return Err(PipelineError::Config {
                path: path.clone(),
                msg: format!("{what} is not valid UTF-8, which the run's JSON records cannot hold"),
                fix: "rename it, or choose a path in UTF-8".into(),
            });
        }
    }
    let instances = instances_of(p, &root, &train_npz, val_npz.as_deref())?;
    let cache_path = root.join("verified.json");
    let mut verified = artifact::VerifyCache::load(&cache_path);
    let wanted = |s: Stage| opts.until.is_none_or(|u| u == s || u.depends_on(s));
    let forced =
        |s: Stage| opts.force.contains(&s) || opts.from.is_some_and(|f| f == s || s.depends_on(f));
    let dirs: BTreeMap<Stage, PathBuf> =
        instances.iter().map(|i| (i.stage, i.dir.clone())).collect();
    let mut reports = Vec::new();
    for inst in instances {
        let StageInstance {
            stage,
            hash,
            dir,
            config,
            inputs,
        } = inst;
        let report = if !wanted(stage) {
            let rec = read_record(&dir);
            StageReport {
                stage,
                status: Status::NotRun,
                hash,
                dir,
                wall_s: 0.0,
                built_s: rec.as_ref().map(|r| r.wall_s),
                figures: rec.map(|r| r.figures).unwrap_or_default(),
            }
        } else if let Some(r) = up_to_date(stage, &hash, &dir, forced(stage), &mut verified)? {
            rep.done(&r);
            r
        } else {
            // one builder per instance: another run or sweep job may be building it, and have built it
            // by the time the lock is ours
            let _lock = StageLock::take(&root, stage.name(), &hash, &|m| rep.say(m))?;
            if let Some(r) = up_to_date(stage, &hash, &dir, forced(stage), &mut verified)? {
                rep.done(&r);
                r
            } else {
                let record = StageRecord {
                    stage: stage.name().into(),
                    hash,
                    tool: artifact::tool_version(),
                    config,
                    inputs,
                    wall_s: 0.0,
                    figures: BTreeMap::new(),
                };
                let r = build(p, opts, stage, record, &dirs, forced(stage), rep)?;
                rep.done(&r);
                r
            }
        };
        reports.push(report);
    }
    verified.save(&cache_path)?;
    write_summary(p, &root, started, reports)
}

/// The record of a finished stage directory (`stage.json`), if it is one.
pub fn stage_record(dir: &Path) -> Option<StageRecord> {
    read_record(dir)
}

/// One stage of a run as the cache knows it: its content hash (of its settings, the tool's version and its
/// inputs: the data files' sha256 or the hashes of the stages it reads) and its directory.
#[derive(Debug, Clone, PartialEq)]
pub struct StageInstance {
    pub stage: Stage,
    pub hash: String,
    /// `ARTIFACTS/<file>/<stage>/<hash>`.
    pub dir: PathBuf,
    pub config: Value,
    pub inputs: BTreeMap<String, String>,
}

/// Every stage's instance for `p` under `artifacts`, in DAG order, without building anything: what `run`
/// would build or find. The data files are checked as `run` checks them (missing, or of another dataset).
pub fn instances(p: &Pipeline, artifacts: &Path) -> Result<Vec<StageInstance>, PipelineError> {
    let root = artifacts.join(&p.file);
    let (train_npz, val_npz) = check_data_files(p, &Quiet)?;
    instances_of(p, &root, &train_npz, val_npz.as_deref())
}

fn instances_of(
    p: &Pipeline,
    root: &Path,
    train_npz: &Path,
    val_npz: Option<&Path>,
) -> Result<Vec<StageInstance>, PipelineError> {
    std::fs::create_dir_all(root).map_err(io_err(root))?;
    let mut hashes: BTreeMap<Stage, String> = BTreeMap::new();
    let mut out = Vec::new();
    for stage in Stage::ALL {
        let mut inputs = BTreeMap::new();
        if stage == Stage::Ingest {
            let cache = root.join("input-hashes.json");
            inputs.insert("npz".to_string(), input_sha256(train_npz, &cache)?);
            if let Some(v) = val_npz {
                inputs.insert("val_npz".to_string(), input_sha256(v, &cache)?);
            }
        }
        for d in stage.deps() {
            inputs.insert(d.name().to_string(), hashes[d].clone());
        }
        let config = p.stage_config(stage);
        let key = canonical_json(&json!({
            "stage": stage.name(),
            "tool": env!("CARGO_PKG_VERSION"),
            "config": config,
            "inputs": inputs,
        }));
        let hash = sha256_hex(key.as_bytes())[..16].to_string();
        hashes.insert(stage, hash.clone());
        out.push(StageInstance {
            stage,
            dir: root.join(stage.name()).join(&hash),
            hash,
            config,
            inputs,
        });
    }
    Ok(out)
}

/// The data files of `p`, refused before any work when missing or of another dataset (an AntMaze file under
/// a PointMaze pipeline: its observation width).
fn check_data_files(
    p: &Pipeline,
    rep: &dyn Reporter,
) -> Result<(PathBuf, Option<PathBuf>), PipelineError> {
    let (train_npz, val_npz) = p.data_files();
    if !train_npz.exists() {
        return Err(PipelineError::Config {
            path: p.path.clone(),
            msg: format!("the dataset file {} does not exist", train_npz.display()),
            fix: format!(
                "pass --data-dir DIR holding {}.npz, set data_dir in the file, or generate it with scripts/ogbench-generate.sh",
                p.file
            ),
        });
    }
    for f in std::iter::once(&train_npz).chain(&val_npz) {
        ingest::check_env_shapes(f, &p.dataset).map_err(stage_err(Stage::Ingest))?;
    }
    if val_npz.is_none() {
        rep.say(&format!(
            "note: no {}-val.npz beside {}: the TDR is trained without a validation loss",
            p.file,
            train_npz.display()
        ));
    }
    Ok((train_npz, val_npz))
}

/// The report of a finished, intact stage directory, or None when the stage must be (re)built. A finished
/// stage whose table was truncated or edited since is removed, to be rebuilt rather than trusted.
fn up_to_date(
    stage: Stage,
    hash: &str,
    dir: &Path,
    forced: bool,
    verified: &mut artifact::VerifyCache,
) -> Result<Option<StageReport>, PipelineError> {
    if forced {
        return Ok(None);
    }
    if dir.join("stage.json").exists()
        && let Some((table, why)) = artifact::damaged_table(dir, Some(verified))
    {
        tracing::warn!(
            "{} is damaged ({why}); rebuilding {}",
            table.display(),
            stage.name()
        );
        std::fs::remove_dir_all(dir).map_err(io_err(dir))?;
    }
    let Some(rec) = read_record(dir) else {
        return Ok(None);
    };
    set_latest(dir.parent().expect("a stage directory"), hash)?;
    Ok(Some(StageReport {
        stage,
        status: Status::UpToDate,
        hash: hash.to_string(),
        dir: dir.to_path_buf(),
        wall_s: 0.0,
        built_s: Some(rec.wall_s),
        figures: rec.figures,
    }))
}

/// Build `stage` in `<hash>.partial/` (a training stage resumes there unless forced), write its `stage.json`,
/// and rename it into place.
fn build(
    p: &Pipeline,
    opts: &RunOptions,
    stage: Stage,
    mut record: StageRecord,
    dirs: &BTreeMap<Stage, PathBuf>,
    forced: bool,
    rep: &dyn Reporter,
) -> Result<StageReport, PipelineError> {
    let dir = dirs[&stage].clone();
    let stage_dir = dir.parent().expect("a stage directory");
    let hash = record.hash.clone();
    let partial = stage_dir.join(format!("{hash}.partial"));
    let training = matches!(stage, Stage::TrainTdr | Stage::TrainPolicy);
    if partial.exists() && (!training || forced) {
        std::fs::remove_dir_all(&partial).map_err(io_err(&partial))?;
    }
    std::fs::create_dir_all(&partial).map_err(io_err(&partial))?;
    let continued = if training && !forced {
        cache::continue_shorter_run(stage_dir, &record, &partial)?
    } else {
        None
    };
    if let Some(c) = &continued {
        rep.say(&format!(
            "{stage}: continuing from {} at step {} (a finished run with the same settings and fewer steps)",
            c.hash, c.step
        ));
    }
    let t0 = Instant::now();
    let built = run_stage(p, opts, stage, dirs, &partial, rep);
    if built.is_err() && !training {
        // nothing half-built stays behind (nor a stage directory left empty); a training stage keeps its
        // checkpoints to resume from
        let _ = std::fs::remove_dir_all(&partial);
        let _ = std::fs::remove_dir(stage_dir);
    }
    let stages::Built {
        mut figures,
        resumed,
    } = built?;
    if let Some(c) = continued {
        figures.insert("continued_from".into(), json!(c.hash));
    }
    let wall_s = t0.elapsed().as_secs_f64();
    record.wall_s = wall_s;
    record.figures = figures.clone();
    let text = serde_json::to_string_pretty(&record).expect("record serialises") + "\n";
    artifact::write_atomic(&partial.join("stage.json"), text.as_bytes())
        .map_err(stage_err(stage))?;
    let old = stage_dir.join(format!("{hash}.old"));
    if dir.exists() {
        let _ = std::fs::remove_dir_all(&old);
        std::fs::rename(&dir, &old).map_err(io_err(&dir))?;
    }
    std::fs::rename(&partial, &dir).map_err(io_err(&dir))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(io_err(&old))?;
    }
    set_latest(stage_dir, &hash)?;
    Ok(StageReport {
        stage,
        status: if resumed {
            Status::Resumed
        } else {
            Status::Ran
        },
        hash,
        dir,
        wall_s,
        built_s: Some(wall_s),
        figures,
    })
}

/// `ARTIFACTS/<file>/summary.json`: every stage's report, with the graph's and the evaluation's figures.
fn write_summary(
    p: &Pipeline,
    root: &Path,
    started: Instant,
    reports: Vec<StageReport>,
) -> Result<Summary, PipelineError> {
    let pick = |s: Stage| {
        reports
            .iter()
            .find(|r| r.stage == s && !r.figures.is_empty())
            .map(|r| r.figures.clone())
    };
    let summary = Summary {
        pipeline: p.path.clone(),
        profile: p.profile.clone(),
        dataset: p.dataset.clone(),
        file: p.file.clone(),
        tool: artifact::tool_version(),
        wall_s: started.elapsed().as_secs_f64(),
        graph: pick(Stage::Graph),
        eval: pick(Stage::Eval),
        stages: reports,
    };
    let text = serde_json::to_string_pretty(&summary).expect("summary serialises") + "\n";
    artifact::write_atomic(&root.join("summary.json"), text.as_bytes())?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::file::merge;
    use super::*;

    #[test]
    fn results_table_rows_come_from_the_summary() {
        let s: Summary = serde_json::from_value(json!({
            "pipeline": "pipelines/x.toml", "profile": "cpu", "dataset": "antmaze-large-navigate-v0",
            "file": "antmaze-large-navigate-v0", "tool": "0.3.0", "wall_s": 5.0,
            "stages": [
                {"stage": "train-tdr", "status": "ran", "hash": "h", "dir": "d", "wall_s": 1.0, "built_s": 1200.4, "figures": {}},
                {"stage": "te-filter", "status": "ran", "hash": "h", "dir": "d", "wall_s": 1.0, "built_s": 2.0, "figures": {"kept_fraction": 0.4257}},
                {"stage": "graph", "status": "up-to-date", "hash": "h", "dir": "d", "wall_s": 0.0, "built_s": 0.5, "figures": {"nodes": 255, "edges": 790}}
            ],
            "graph": null,
            "eval": {"success": 93.2, "success_per_task": {"2": 90.0, "1": 100.0}}
        }))
        .unwrap();
        let t = results_table(&[s]);
        let row = t.lines().nth(2).unwrap();
        assert_eq!(
            row,
            "| antmaze-large-navigate-v0 | cpu | 0.3.0 | 1203 | 1200 | — | — | 255 / 790 | 42.6 % | 100 / 90 | 93.2 |"
        );
    }

    #[test]
    fn stage_dag() {
        assert!(Stage::Eval.depends_on(Stage::TeFilter));
        assert!(Stage::Graph.depends_on(Stage::TrainTdr));
        assert!(!Stage::TrainPolicy.depends_on(Stage::TeFilter));
        assert!(!Stage::TrainPolicy.depends_on(Stage::Graph));
        assert!(!Stage::Ingest.depends_on(Stage::Ingest));
        for s in Stage::ALL {
            for d in s.deps() {
                assert!(d < &s, "{s} must come after {d}");
            }
            assert_eq!(s.name().parse::<Stage>().unwrap(), s);
        }
        assert!("tee".parse::<Stage>().is_err());
    }

    #[test]
    fn profiles_merge_per_key() {
        let mut base: toml::Table = toml::from_str("a = 1\n[tdr]\nsteps = 5\nbatch = 2\n").unwrap();
        let over: toml::Table = toml::from_str("a = 2\n[tdr]\nsteps = 7\n").unwrap();
        merge(&mut base, &over);
        assert_eq!(base["a"].as_integer(), Some(2));
        assert_eq!(base["tdr"]["steps"].as_integer(), Some(7));
        assert_eq!(base["tdr"]["batch"].as_integer(), Some(2));
    }
}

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
//! when it is complete; an interrupted training stage resumes from its last checkpoint there. `<stage>/latest`
//! links the most recent hash, and `ARTIFACTS/<file>/summary.json` records every stage of the last run.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::agent::{self, PolicyConfig, Subgoal};
use crate::artifact::{self, canonical_json, sha256_hex};
use crate::cluster::{self, ClusterParams};
use crate::eval::{self, EvalConfig, EvalRun};
use crate::graph::{self, GraphParams};
use crate::ingest::{self, IngestParams};
use crate::settings;
use crate::tdr::{self, TdrConfig};
use crate::te::{self, TeParams};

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

/// How the evaluation is run (paper §5); `[eval]` in the pipeline file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalSettings {
    /// OGBench task ids (1-based).
    pub tasks: Vec<usize>,
    /// Episodes per task; episode e uses seed `seed_offset + e`.
    pub episodes: usize,
    pub seed_offset: u64,
    /// H_TD of the planner (default: the graph's).
    pub way_steps: Option<f64>,
    /// Final-goal switch: path length (nodes) at or below which the true goal is used.
    pub final_goal_nodes: usize,
    /// Step limit per episode (0: the environment's own).
    pub max_steps: usize,
    /// Also write trajectories.parquet (per-step positions and subgoals).
    pub save_trajectories: bool,
    /// Environment processes in parallel (0: one per core). Does not change the results.
    pub workers: usize,
    /// Seconds to wait for any reply of the environment bridge.
    pub timeout_s: u64,
}

/// A pipeline file, read and validated: every stage's checked settings.
#[derive(Debug, Clone)]
pub struct Pipeline {
    /// The file it was read from.
    pub path: PathBuf,
    pub profile: Option<String>,
    /// OGBench name: the evaluation environment and the per-dataset defaults (docs/method.md, Per-dataset settings).
    pub dataset: String,
    /// Stem of the data files: `data_dir/<file>.npz` and `data_dir/<file>-val.npz` (optional).
    pub file: String,
    pub data_dir: PathBuf,
    pub ingest: IngestParams,
    pub tdr: TdrConfig,
    pub te: TeParams,
    pub cluster: ClusterParams,
    pub graph: GraphParams,
    pub policy: PolicyConfig,
    pub eval: EvalSettings,
    /// The validated forms the stages run with (computed once, by `load`).
    pub checked: Checked,
}

/// The stages' checked settings (the linfa pattern: validated once, at load).
#[derive(Debug, Clone)]
pub struct Checked {
    pub ingest: crate::ingest::IngestConfig,
    pub te: crate::te::TeConfig,
    pub cluster: crate::cluster::ClusterConfig,
    pub graph: crate::graph::GraphConfig,
}

const SECTIONS: [&str; 8] = [
    "ingest", "tdr", "embed", "te", "cluster", "graph", "policy", "eval",
];
const TOP_KEYS: [&str; 3] = ["dataset", "file", "data_dir"];

/// Merge `over` into `base`: tables key by key (recursively), anything else replaced.
fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

impl Pipeline {
    /// The profiles `path` can be run with (`--profile NAME`), sorted.
    pub fn profile_names(path: &Path) -> Result<Vec<String>, PipelineError> {
        let text = std::fs::read_to_string(path).map_err(io_err(path))?;
        let doc: toml::Table = toml::from_str(&text).map_err(|e| PipelineError::Config {
            path: path.to_path_buf(),
            msg: format!("not valid TOML ({})", e.to_string().replace('\n', " ")),
            fix: "correct the syntax at the position shown".into(),
        })?;
        let mut names: Vec<String> = match doc.get("profile") {
            Some(toml::Value::Table(t)) => t.keys().cloned().collect(),
            _ => Vec::new(),
        };
        names.sort();
        Ok(names)
    }

    /// Read `path`, apply `[profile.<profile>]` and validate every stage's settings. `data_dir` and `file`
    /// override the file's own settings.
    pub fn load(
        path: &Path,
        profile: Option<&str>,
        data_dir: Option<&Path>,
        file: Option<&str>,
    ) -> Result<Self, PipelineError> {
        let cfg_err = |msg: String, fix: &str| PipelineError::Config {
            path: path.to_path_buf(),
            msg,
            fix: fix.to_string(),
        };
        let text = std::fs::read_to_string(path).map_err(io_err(path))?;
        let mut doc: toml::Table = toml::from_str(&text).map_err(|e| {
            cfg_err(
                format!("not valid TOML ({})", e.to_string().replace('\n', " ")),
                "correct the syntax at the position shown",
            )
        })?;
        let profiles = match doc.remove("profile") {
            None => toml::Table::new(),
            Some(toml::Value::Table(t)) => t,
            Some(_) => {
                return Err(cfg_err(
                    "`profile` is not a table".into(),
                    "write profiles as [profile.NAME] tables",
                ));
            }
        };
        if let Some(name) = profile {
            match profiles.get(name) {
                Some(toml::Value::Table(p)) => merge(&mut doc, p),
                _ => {
                    let known: Vec<&str> = profiles.keys().map(String::as_str).collect();
                    return Err(cfg_err(
                        format!("no [profile.{name}]"),
                        &format!("use one of: {}", known.join(", ")),
                    ));
                }
            }
        }
        for k in doc.keys() {
            if !TOP_KEYS.contains(&k.as_str()) && !SECTIONS.contains(&k.as_str()) {
                return Err(cfg_err(
                    format!("unknown key `{k}`"),
                    &format!(
                        "the top-level keys are {} and the sections [{}]",
                        TOP_KEYS.join(", "),
                        SECTIONS.join("], [")
                    ),
                ));
            }
        }
        let string = |key: &str| -> Result<Option<String>, PipelineError> {
            match doc.get(key) {
                None => Ok(None),
                Some(toml::Value::String(s)) => Ok(Some(s.clone())),
                Some(_) => Err(cfg_err(
                    format!("`{key}` must be a string"),
                    "quote the value",
                )),
            }
        };
        let dataset = string("dataset")?.ok_or_else(|| {
            cfg_err(
                "`dataset` is missing".into(),
                "add dataset = \"pointmaze-medium-stitch-v0\" (the OGBench name)",
            )
        })?;
        let d = settings::for_dataset(&dataset).ok_or_else(|| {
            cfg_err(
                format!(
                    "unknown dataset `{dataset}` (did you mean {}?)",
                    settings::closest_dataset(&dataset)
                ),
                "use an exact OGBench name",
            )
        })?;
        let file = match file {
            Some(f) => f.to_string(),
            None => string("file")?.unwrap_or_else(|| dataset.clone()),
        };
        let data_dir = match data_dir {
            Some(p) => p.to_path_buf(),
            None => PathBuf::from(string("data_dir")?.unwrap_or_else(|| ".".into())),
        };
        let section = |name: &str| -> Result<toml::Table, PipelineError> {
            match doc.get(name) {
                None => Ok(toml::Table::new()),
                Some(toml::Value::Table(t)) => Ok(t.clone()),
                Some(_) => Err(cfg_err(
                    format!("`{name}` is not a table"),
                    &format!("write it as a [{name}] section"),
                )),
            }
        };
        // Each section: the defaults (for the dataset) as JSON, overlaid with the file's keys, then
        // deserialised into the stage's own settings type (unknown keys are refused there).
        fn overlay<T: Serialize + for<'de> Deserialize<'de>>(
            defaults: &T,
            keys: &toml::Table,
            section: &str,
            fixed: &[&str],
            path: &Path,
        ) -> Result<T, PipelineError> {
            let mut v = serde_json::to_value(defaults).expect("settings serialise");
            let obj = v.as_object_mut().expect("settings are a struct");
            for (k, val) in keys {
                if fixed.contains(&k.as_str()) {
                    return Err(PipelineError::Config {
                        path: path.to_path_buf(),
                        msg: format!("[{section}] {k} is taken from the data"),
                        fix: format!("remove `{k}`"),
                    });
                }
                obj.insert(
                    k.clone(),
                    serde_json::to_value(val).expect("TOML values map to JSON"),
                );
            }
            serde_json::from_value::<T>(v).map_err(|e| {
                // serde does not name the field of a type error: find the key that breaks it alone.
                let culprit = keys.iter().find(|(k, val)| {
                    let mut one = serde_json::to_value(defaults).expect("settings serialise");
                    one.as_object_mut().expect("struct").insert(
                        (*k).clone(),
                        serde_json::to_value(val).expect("TOML values map to JSON"),
                    );
                    serde_json::from_value::<T>(one).is_err()
                });
                let msg = match culprit {
                    Some((k, val)) => format!("[{section}] {k} = {val}: {e}"),
                    None => format!("[{section}]: {e}"),
                };
                PipelineError::Config {
                    path: path.to_path_buf(),
                    msg,
                    fix: format!(
                        "use the keys and value types of [{section}] documented in pipelines/*.toml"
                    ),
                }
            })
        }
        let ingest = overlay(
            &IngestParams {
                layout: "regular".into(),
                allow_nonfinite: false,
            },
            &section("ingest")?,
            "ingest",
            &[],
            path,
        )?;
        if !section("embed")?.is_empty() {
            return Err(cfg_err(
                "[embed] takes no keys (ψ₀ of every state)".into(),
                "remove them",
            ));
        }
        let mut tdr_defaults = TdrConfig::default();
        tdr_defaults.apply_dataset(&d);
        let tdr = overlay(&tdr_defaults, &section("tdr")?, "tdr", &["obs_dim"], path)?;
        let h = d.way_steps as f64;
        let te = overlay(
            &TeParams {
                way_steps: h,
                thresh: d.te_thresh,
            },
            &section("te")?,
            "te",
            &[],
            path,
        )?;
        let cluster = overlay(
            &ClusterParams {
                way_steps: h,
                xy: settings::xy_column(&dataset).map(String::from),
                ..ClusterParams::default()
            },
            &section("cluster")?,
            "cluster",
            &[],
            path,
        )?;
        let graph = overlay(
            &GraphParams { way_steps: h },
            &section("graph")?,
            "graph",
            &[],
            path,
        )?;
        let mut policy_keys = section("policy")?;
        if let Some(toml::Value::String(sg)) = policy_keys.get("subgoal").cloned() {
            let parsed: Subgoal = sg.parse().map_err(|e: String| {
                cfg_err(
                    format!("[policy] subgoal: {e}"),
                    "use ref, paper, step:C or random",
                )
            })?;
            let as_toml: toml::Value = toml::Value::try_from(parsed).expect("subgoal serialises");
            policy_keys.insert("subgoal".into(), as_toml);
        }
        let mut policy_defaults = PolicyConfig::default();
        policy_defaults.apply_dataset(&d);
        let policy = overlay(
            &policy_defaults,
            &policy_keys,
            "policy",
            &["obs_dim", "action_dim", "psi_dim"],
            path,
        )?;
        let eval = overlay(
            &EvalSettings {
                tasks: vec![1, 2, 3, 4, 5],
                episodes: 50,
                seed_offset: 0,
                way_steps: None,
                final_goal_nodes: d.final_goal_nodes,
                max_steps: 0,
                save_trajectories: false,
                workers: 0,
                timeout_s: 120,
            },
            &section("eval")?,
            "eval",
            &[],
            path,
        )?;
        let p = Pipeline {
            path: path.to_path_buf(),
            profile: profile.map(String::from),
            dataset,
            file,
            data_dir,
            checked: Checked {
                ingest: ingest
                    .check()
                    .map_err(|e| check_err(path, "ingest", e.to_string()))?,
                te: te
                    .check()
                    .map_err(|e| check_err(path, "te", e.to_string()))?,
                cluster: cluster
                    .check()
                    .map_err(|e| check_err(path, "cluster", e.to_string()))?,
                graph: graph
                    .check()
                    .map_err(|e| check_err(path, "graph", e.to_string()))?,
            },
            ingest,
            tdr,
            te,
            cluster,
            graph,
            policy,
            eval,
        };
        p.check()?;
        Ok(p)
    }

    /// The validation of the settings that have no checked type of their own, before any work.
    fn check(&self) -> Result<(), PipelineError> {
        let bad = |section: &str, e: String| check_err(&self.path, section, e);
        let mut t = self.tdr.clone();
        t.obs_dim = 1;
        t.check().map_err(|e| bad("tdr", e.to_string()))?;
        self.policy
            .check()
            .map_err(|e| bad("policy", e.to_string()))?;
        let e = &self.eval;
        if e.tasks.is_empty() || e.tasks.contains(&0) || e.episodes == 0 {
            return Err(bad(
                "eval",
                "tasks must be a non-empty list of 1-based task ids and episodes ≥ 1".into(),
            ));
        }
        if e.timeout_s == 0 || e.way_steps.is_some_and(|h| !(h.is_finite() && h > 0.0)) {
            return Err(bad(
                "eval",
                "timeout_s ≥ 1 and way_steps > 0 are required".into(),
            ));
        }
        if self.file.is_empty() || self.file.contains('/') {
            return Err(PipelineError::Config {
                path: self.path.clone(),
                msg: format!("file = {:?} is not a file stem", self.file),
                fix: "give the name without directory or .npz (set data_dir for the directory)"
                    .into(),
            });
        }
        Ok(())
    }

    /// `data_dir/<file>.npz` and, when it exists, `data_dir/<file>-val.npz`.
    pub fn data_files(&self) -> (PathBuf, Option<PathBuf>) {
        let train = self.data_dir.join(format!("{}.npz", self.file));
        let val = self.data_dir.join(format!("{}-val.npz", self.file));
        (train, val.exists().then_some(val))
    }

    fn eval_config(&self) -> EvalConfig {
        EvalConfig {
            env: self.dataset.clone(),
            tasks: self.eval.tasks.clone(),
            episodes: self.eval.episodes,
            seed_offset: self.eval.seed_offset,
            way_steps: self.eval.way_steps.unwrap_or(self.graph.way_steps),
            final_goal_nodes: self.eval.final_goal_nodes,
            max_steps: self.eval.max_steps,
        }
    }

    /// The part of a stage's settings that determines its output (hashed into its directory name).
    pub fn stage_config(&self, stage: Stage) -> Value {
        let v = |r: Result<Value, serde_json::Error>| r.expect("settings serialise");
        match stage {
            Stage::Ingest => v(serde_json::to_value(&self.ingest)),
            Stage::TrainTdr => v(serde_json::to_value(&self.tdr)),
            Stage::Embed => json!({"member": 0}),
            Stage::TeFilter => v(serde_json::to_value(&self.te)),
            Stage::Cluster => v(serde_json::to_value(&self.cluster)),
            Stage::Graph => v(serde_json::to_value(&self.graph)),
            Stage::TrainPolicy => v(serde_json::to_value(&self.policy)),
            Stage::Eval => json!({
                "eval": self.eval_config(),
                "save_trajectories": self.eval.save_trajectories,
            }),
        }
    }
}

/// A stage's validation error as a pipeline error naming the section; the stages' own messages may carry their
/// fix already.
fn check_err(path: &Path, section: &str, e: String) -> PipelineError {
    let (msg, fix) = match e.split_once("; fix: ") {
        Some((m, f)) => (m.to_string(), f.to_string()),
        None => (
            e,
            format!("correct the value in [{section}] (or in the profile that sets it)"),
        ),
    };
    PipelineError::Config {
        path: path.to_path_buf(),
        msg: format!("[{section}] {}", msg.trim_start_matches("--")),
        fix,
    }
}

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

/// sha256 of a data file, cached by (path, size, mtime) in `cache` so that a rerun does not reread it.
fn input_sha256(file: &Path, cache: &Path) -> Result<String, PipelineError> {
    let md = std::fs::metadata(file).map_err(io_err(file))?;
    let mtime = md
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    let key = std::fs::canonicalize(file)
        .unwrap_or_else(|_| file.to_path_buf())
        .display()
        .to_string();
    let mut entries: BTreeMap<String, (u64, u64, String)> = std::fs::read(cache)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();
    if let Some((len, mt, sha)) = entries.get(&key)
        && *len == md.len()
        && *mt == mtime
    {
        return Ok(sha.clone());
    }
    let sha = artifact::file_sha256(file)?;
    entries.insert(key, (md.len(), mtime, sha.clone()));
    if let Some(dir) = cache.parent() {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    let text = serde_json::to_string_pretty(&entries).expect("cache serialises");
    artifact::write_atomic(cache, text.as_bytes())?;
    Ok(sha)
}

/// `ARTIFACTS/<file>/run.lock`: one run at a time per tree. It holds the owner's pid; a lock whose process is
/// gone (a killed run) is taken over.
struct RunLock(PathBuf);

impl RunLock {
    fn take(root: &Path) -> Result<Self, PipelineError> {
        let path = root.join("run.lock");
        for _ in 0..2 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    use std::io::Write;
                    writeln!(f, "{}", std::process::id()).map_err(io_err(&path))?;
                    return Ok(Self(path));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let pid: Option<i32> = std::fs::read_to_string(&path)
                        .ok()
                        .and_then(|t| t.trim().parse().ok());
                    // SAFETY: kill with signal 0 only checks whether the process exists.
                    let alive = pid.is_some_and(|p| p > 0 && unsafe { libc::kill(p, 0) } == 0);
                    if alive && pid.is_some_and(is_gas_etl) {
                        return Err(PipelineError::Config {
                            path: path.clone(),
                            msg: format!(
                                "another `gas-etl run` (pid {}) is working on this artifact tree",
                                pid.unwrap_or(0)
                            ),
                            fix: "wait for it to finish, or use another --artifacts directory"
                                .into(),
                        });
                    }
                    let _ = std::fs::remove_file(&path);
                }
                Err(e) => return Err(io_err(&path)(e)),
            }
        }
        Err(PipelineError::Config {
            path: path.clone(),
            msg: "cannot take the run lock".into(),
            fix: "remove the file if no run is active".into(),
        })
    }
}

/// Whether process `pid` is a gas-etl run: the same executable as this one, or `gas-etl` on its command line.
/// A lock whose pid was reused by an unrelated process is stale. Without `/proc`, any live process counts.
fn is_gas_etl(pid: i32) -> bool {
    let proc = Path::new("/proc").join(pid.to_string());
    if !Path::new("/proc/self").exists() {
        return true;
    }
    let same_exe = match (
        std::fs::read_link(proc.join("exe")),
        std::env::current_exe(),
    ) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    same_exe
        || std::fs::read(proc.join("cmdline"))
            .is_ok_and(|c| String::from_utf8_lossy(&c).contains("gas-etl"))
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Point `<stage>/latest` at `hash` (a relative symlink, replaced atomically).
fn set_latest(stage_dir: &Path, hash: &str) -> Result<(), PipelineError> {
    let link = stage_dir.join("latest");
    if std::fs::read_link(&link).is_ok_and(|t| t == Path::new(hash)) {
        return Ok(());
    }
    let tmp = stage_dir.join(format!(".latest.{}", std::process::id()));
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(hash, &tmp).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, &link).map_err(io_err(&link))
}

fn read_record(dir: &Path) -> Option<StageRecord> {
    serde_json::from_slice(&std::fs::read(dir.join("stage.json")).ok()?).ok()
}

/// Link (or copy) `src` to `dst`.
fn link_or_copy(src: &Path, dst: &Path) -> Result<(), PipelineError> {
    let _ = std::fs::remove_file(dst);
    if std::fs::hard_link(src, dst).is_err() {
        std::fs::copy(src, dst).map_err(io_err(dst))?;
    }
    Ok(())
}

fn finite(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

/// Run the pipeline's stages (see the module docs). Returns the summary, which is also written to
/// `ARTIFACTS/<file>/summary.json`.
pub fn run(p: &Pipeline, opts: &RunOptions, rep: &dyn Reporter) -> Result<Summary, PipelineError> {
    let started = Instant::now();
    let root = opts.artifacts.join(&p.file);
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
    // A file of another dataset (an AntMaze file under a PointMaze pipeline) is refused before any work.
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
    std::fs::create_dir_all(&root).map_err(io_err(&root))?;
    let _lock = RunLock::take(&root)?;
    let cache_path = root.join("verified.json");
    let mut verified = artifact::VerifyCache::load(&cache_path);
    let wanted = |s: Stage| opts.until.is_none_or(|u| u == s || u.depends_on(s));
    let forced =
        |s: Stage| opts.force.contains(&s) || opts.from.is_some_and(|f| f == s || s.depends_on(f));
    let mut hashes: BTreeMap<Stage, String> = BTreeMap::new();
    let mut dirs: BTreeMap<Stage, PathBuf> = BTreeMap::new();
    let mut reports = Vec::new();
    for stage in Stage::ALL {
        let mut inputs = BTreeMap::new();
        if stage == Stage::Ingest {
            let cache = root.join("input-hashes.json");
            inputs.insert("npz".to_string(), input_sha256(&train_npz, &cache)?);
            if let Some(v) = &val_npz {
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
        let stage_dir = root.join(stage.name());
        let dir = stage_dir.join(&hash);
        hashes.insert(stage, hash.clone());
        dirs.insert(stage, dir.clone());
        if !wanted(stage) {
            let rec = read_record(&dir);
            reports.push(StageReport {
                stage,
                status: Status::NotRun,
                hash,
                dir,
                wall_s: 0.0,
                built_s: rec.as_ref().map(|r| r.wall_s),
                figures: rec.map(|r| r.figures).unwrap_or_default(),
            });
            continue;
        }
        if !forced(stage)
            && dir.join("stage.json").exists()
            && let Some((table, why)) = artifact::damaged_table(&dir, Some(&mut verified))
        {
            // a finished stage whose table was truncated or edited since: rebuild it rather than trust it
            tracing::warn!(
                "{} is damaged ({why}); rebuilding {}",
                table.display(),
                stage.name()
            );
            std::fs::remove_dir_all(&dir).map_err(io_err(&dir))?;
        }
        if !forced(stage)
            && let Some(rec) = read_record(&dir)
        {
            set_latest(&stage_dir, &hash)?;
            let r = StageReport {
                stage,
                status: Status::UpToDate,
                hash,
                dir,
                wall_s: 0.0,
                built_s: Some(rec.wall_s),
                figures: rec.figures,
            };
            rep.done(&r);
            reports.push(r);
            continue;
        }
        let partial = stage_dir.join(format!("{hash}.partial"));
        let training = matches!(stage, Stage::TrainTdr | Stage::TrainPolicy);
        if partial.exists() && (!training || forced(stage)) {
            std::fs::remove_dir_all(&partial).map_err(io_err(&partial))?;
        }
        std::fs::create_dir_all(&partial).map_err(io_err(&partial))?;
        let t0 = Instant::now();
        let (figures, resumed) = run_stage(p, opts, stage, &dirs, &partial, rep)?;
        let wall_s = t0.elapsed().as_secs_f64();
        let rec = StageRecord {
            stage: stage.name().into(),
            hash: hash.clone(),
            tool: artifact::tool_version(),
            config,
            inputs,
            wall_s,
            figures: figures.clone(),
        };
        let text = serde_json::to_string_pretty(&rec).expect("record serialises") + "\n";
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
        set_latest(&stage_dir, &hash)?;
        let r = StageReport {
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
        };
        rep.done(&r);
        reports.push(r);
    }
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
    verified.save(&cache_path)?;
    let text = serde_json::to_string_pretty(&summary).expect("summary serialises") + "\n";
    let spath = root.join("summary.json");
    artifact::write_atomic(&spath, text.as_bytes())?;
    Ok(summary)
}

/// Build one stage into `out` (its `.partial` directory). Returns its figures and whether it resumed.
fn run_stage(
    p: &Pipeline,
    opts: &RunOptions,
    stage: Stage,
    dirs: &BTreeMap<Stage, PathBuf>,
    out: &Path,
    rep: &dyn Reporter,
) -> Result<(BTreeMap<String, Value>, bool), PipelineError> {
    let mut fig = BTreeMap::new();
    let transitions = dirs[&Stage::Ingest].join("transitions.parquet");
    let val_transitions = dirs[&Stage::Ingest].join("val/transitions.parquet");
    let bar = rep.bar(stage);
    let mut resumed = false;
    match stage {
        Stage::Ingest => {
            let cfg = &p.checked.ingest;
            let (train, val) = p.data_files();
            let rows =
                match ingest::ingest(&train, out, cfg, true, &bar).map_err(stage_err(stage))? {
                    ingest::Outcome::Written(s) => s.rows,
                    ingest::Outcome::UpToDate(path, _) => {
                        artifact::table_info(&path).map_err(stage_err(stage))?.rows
                    }
                };
            fig.insert("rows".into(), json!(rows));
            if let Some(v) = val {
                bar.reset();
                let vdir = out.join("val");
                if let ingest::Outcome::Written(s) =
                    ingest::ingest(&v, &vdir, cfg, true, &bar).map_err(stage_err(stage))?
                {
                    fig.insert("val_rows".into(), json!(s.rows));
                }
            }
        }
        Stage::TrainTdr => {
            let val = val_transitions
                .exists()
                .then_some(val_transitions.as_path());
            let r =
                tdr::train(&transitions, val, out, &p.tdr, true, &bar).map_err(stage_err(stage))?;
            resumed = r.resumed_from.is_some();
            fig.insert("steps".into(), json!(r.steps));
            fig.insert("backend".into(), json!(tdr::backend_name()));
            if let Some(s) = r.resumed_from {
                fig.insert("resumed_from".into(), json!(s));
            }
            if let Some(m) = r.last {
                fig.insert("loss".into(), finite(m.loss));
                fig.insert("mean_distance".into(), finite(m.mean_distance));
                fig.insert("steps_per_s".into(), finite(m.steps_per_s));
                if let Some(v) = m.val_loss {
                    fig.insert("val_loss".into(), finite(v));
                }
            }
        }
        Stage::Embed => {
            let s = tdr::embed(
                &dirs[&Stage::TrainTdr],
                &transitions,
                &out.join("embeddings.parquet"),
                true,
                &bar,
            )
            .map_err(stage_err(stage))?;
            if let Some(s) = s {
                fig.insert("rows".into(), json!(s.rows));
            }
        }
        Stage::TeFilter => {
            let cfg = &p.checked.te;
            let emb = dirs[&Stage::Embed].join("embeddings.parquet");
            if let te::Outcome::Written(s, kept) =
                te::run(&emb, &out.join("te.parquet"), cfg, true).map_err(stage_err(stage))?
            {
                fig.insert("rows".into(), json!(s.rows));
                fig.insert("kept".into(), json!(kept));
                fig.insert(
                    "kept_fraction".into(),
                    finite(kept as f64 / s.rows.max(1) as f64),
                );
            }
        }
        Stage::Cluster => {
            let cfg = &p.checked.cluster;
            let emb = dirs[&Stage::Embed].join("embeddings.parquet");
            let te_path = dirs[&Stage::TeFilter].join("te.parquet");
            let te_arg = (!p.cluster.all_states).then_some(te_path.as_path());
            if let cluster::Outcome::Written { nodes, members } =
                cluster::run(&emb, te_arg, Some(&transitions), out, cfg, true)
                    .map_err(stage_err(stage))?
            {
                fig.insert("nodes".into(), json!(nodes.rows));
                fig.insert("members".into(), json!(members.rows));
            }
        }
        Stage::Graph => {
            // The graph directory holds the whole graph (nodes, members and edges) for eval, plan and analysts.
            let cdir = &dirs[&Stage::Cluster];
            for f in [cluster::NODES, cluster::MEMBERS] {
                link_or_copy(&cdir.join(f), &out.join(f))?;
            }
            // a copy, not a link: the graph stage adds its edges to this manifest
            let manifest = cdir.join("manifest.json");
            std::fs::copy(&manifest, out.join("manifest.json")).map_err(io_err(&manifest))?;
            let cfg = &p.checked.graph;
            if let graph::Outcome::Written {
                summary,
                bridges,
                stitches,
                nodes,
            } =
                graph::run(&out.join(cluster::NODES), out, cfg, true).map_err(stage_err(stage))?
            {
                fig.insert("nodes".into(), json!(nodes));
                fig.insert("edges".into(), json!(summary.rows));
                fig.insert("bridges".into(), json!(bridges));
                fig.insert("stitch_links".into(), json!(stitches));
            }
        }
        Stage::TrainPolicy => {
            let r = agent::train(
                &transitions,
                &dirs[&Stage::TrainTdr],
                out,
                &p.policy,
                true,
                &bar,
            )
            .map_err(stage_err(stage))?;
            resumed = r.resumed_from.is_some();
            fig.insert("steps".into(), json!(r.steps));
            if let Some(s) = r.resumed_from {
                fig.insert("resumed_from".into(), json!(s));
            }
            if let Some(m) = r.last {
                fig.insert("loss".into(), finite(m.1));
                fig.insert("value_loss".into(), finite(m.2));
                fig.insert("critic_loss".into(), finite(m.3));
                fig.insert("actor_loss".into(), finite(m.4));
            }
        }
        Stage::Eval => {
            let run = EvalRun {
                python: crate::env::resolve_python(opts.python.as_deref(), &|m| rep.say(m))
                    .map_err(stage_err(stage))?,
                script: crate::env::bridge_script(),
                timeout: Duration::from_secs(p.eval.timeout_s),
                workers: p.eval.workers,
                trajectories: p.eval.save_trajectories,
            };
            let cfg = p.eval_config();
            let o = eval::evaluate_to_dir(
                &dirs[&Stage::TrainPolicy],
                &dirs[&Stage::TrainTdr],
                &dirs[&Stage::Graph],
                Some(&transitions),
                &cfg,
                &run,
                out,
                &bar,
            )
            .map_err(stage_err(stage))?;
            let (rows, mean) = eval::success_table(&o.results);
            let per_task: BTreeMap<String, Value> = rows
                .iter()
                .map(|(t, pct, _)| (t.to_string(), finite(*pct)))
                .collect();
            fig.insert("env".into(), json!(cfg.env));
            fig.insert("episodes_per_task".into(), json!(cfg.episodes));
            fig.insert("success_per_task".into(), json!(per_task));
            fig.insert("success".into(), finite(mean));
        }
    }
    bar.finish_and_clear();
    Ok((fig, resumed))
}

#[cfg(test)]
mod tests {
    use super::*;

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

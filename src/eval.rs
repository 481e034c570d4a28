//! `gas-etl eval`: GAS in the real OGBench environment (SPEC §11). ψ, the planner and the actor run here; the
//! environment runs in the bridge process. Tasks × episodes with seeds; an episode ends on success or at the
//! time limit. The results table is written only when every episode finished.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use arrow_array::{ArrayRef, BooleanArray, Float64Array, RecordBatch, UInt32Array, UInt64Array};
use arrow_schema::{DataType, Field, Schema};
use indicatif::ProgressBar;
use serde::Serialize;

use crate::agent::Policy;
use crate::artifact::{self, ArtifactError, Provenance, TableSummary};
use crate::env::{Bridge, EnvError};
use crate::graph::{Graph, GraphError};
use crate::plan::{Planner, PlannerConfig};
use crate::tdr::{TdrError, TdrModel};

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{0}")]
    Refused(String),
    #[error("task {task}, episode {episode}: {source}")]
    Env {
        task: usize,
        episode: usize,
        #[source]
        source: EnvError,
    },
    #[error(transparent)]
    StartEnv(EnvError),
    #[error(transparent)]
    Model(#[from] TdrError),
    #[error(transparent)]
    Graph(#[from] GraphError),
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
}

/// Evaluation settings.
#[derive(Debug, Clone, Serialize)]
pub struct EvalConfig {
    /// OGBench environment name, e.g. pointmaze-medium-navigate-v0.
    pub env: String,
    /// Task ids (1-based).
    pub tasks: Vec<usize>,
    /// Episodes per task; episode e uses seed `seed_offset + e`.
    pub episodes: usize,
    pub seed_offset: u64,
    /// H_TD of the planner.
    pub way_steps: f64,
    /// Final-goal switch (path length in nodes).
    pub final_goal_nodes: usize,
    /// Step limit (0: the environment's own).
    pub max_steps: usize,
}

/// One finished episode.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeResult {
    pub task: usize,
    pub episode: usize,
    pub seed: u64,
    pub success: bool,
    pub steps: u64,
    pub ret: f64,
}

/// Run every episode. `python` and `script` start the bridge.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    policy_dir: &Path,
    tdr_dir: &Path,
    graph_dir: &Path,
    python: &Path,
    script: &Path,
    cfg: &EvalConfig,
    timeout: Duration,
    progress: &ProgressBar,
) -> Result<Vec<EpisodeResult>, EvalError> {
    let model = TdrModel::load(tdr_dir)?;
    let policy = Policy::load(policy_dir)?;
    if policy.tdr_sha256 != model.weights_sha256 {
        return Err(EvalError::Refused(format!(
            "{}: the policy was trained with another ψ than {}; fix: pass the --tdr it was trained with",
            policy_dir.display(),
            tdr_dir.display()
        )));
    }
    let nodes_info = artifact::table_info(&graph_dir.join(crate::cluster::NODES))?;
    if let Some(built) = nodes_info
        .provenance()
        .and_then(|p| p.inputs.get("tdr").cloned())
        && built != model.weights_sha256
    {
        return Err(EvalError::Refused(format!(
            "{}: the graph was built with another ψ; fix: rebuild it from `gas-etl embed --tdr {}`",
            graph_dir.display(),
            tdr_dir.display()
        )));
    }
    let graph = Graph::load(graph_dir)?;
    let planner = Planner::new(
        &graph,
        PlannerConfig {
            way_steps: cfg.way_steps,
            final_goal_nodes: cfg.final_goal_nodes,
        },
    );
    let mut bridge =
        Bridge::start(python, script, &cfg.env, timeout).map_err(EvalError::StartEnv)?;
    if bridge.info.obs_dim != policy.config.obs_dim
        || bridge.info.action_dim != policy.config.action_dim
    {
        return Err(EvalError::Refused(format!(
            "{}: the policy takes observations of width {} and actions of width {}, {} has {} and {}; fix: evaluate on the environment of the training dataset",
            policy_dir.display(),
            policy.config.obs_dim,
            policy.config.action_dim,
            cfg.env,
            bridge.info.obs_dim,
            bridge.info.action_dim
        )));
    }
    let limit = if cfg.max_steps > 0 {
        cfg.max_steps
    } else {
        bridge.info.max_episode_steps.max(1)
    };
    progress.set_length((cfg.tasks.len() * cfg.episodes) as u64);
    let embed = |obs: &[f32]| model.embed_rows(obs, &ProgressBar::hidden());
    let mut out = Vec::new();
    for &task in &cfg.tasks {
        for e in 0..cfg.episodes {
            let seed = cfg.seed_offset + e as u64;
            let env_err = |source| EvalError::Env {
                task,
                episode: e,
                source,
            };
            let r = bridge.reset(task, seed).map_err(env_err)?;
            let goal = embed(&r.goal);
            let mut plan = planner.episode(&goal)?;
            let mut obs = r.obs;
            let (mut success, mut steps, mut ret) = (false, 0u64, 0.0);
            while (steps as usize) < limit {
                let h = embed(&obs);
                let target = plan.step(&h);
                let action = policy.action(&obs, &h, plan.target_psi(&target));
                let s = bridge.step(&action).map_err(env_err)?;
                steps += 1;
                ret += s.reward;
                obs = s.obs;
                if s.success {
                    success = true;
                    break;
                }
                if s.terminated || s.truncated {
                    break;
                }
            }
            out.push(EpisodeResult {
                task,
                episode: e,
                seed,
                success,
                steps,
                ret,
            });
            progress.inc(1);
        }
    }
    Ok(out)
}

/// Write `eval.parquet`.
pub fn write_results(
    results: &[EpisodeResult],
    out: &Path,
    cfg: &EvalConfig,
    inputs: BTreeMap<String, String>,
) -> Result<TableSummary, ArtifactError> {
    let schema = Arc::new(Schema::new(vec![
        Field::new("task", DataType::UInt32, false),
        Field::new("episode", DataType::UInt32, false),
        Field::new("seed", DataType::UInt64, false),
        Field::new("success", DataType::Boolean, false),
        Field::new("steps", DataType::UInt64, false),
        Field::new("return", DataType::Float64, false),
    ]));
    let cols: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(
            results.iter().map(|r| r.task as u32).collect::<Vec<_>>(),
        )),
        Arc::new(UInt32Array::from(
            results.iter().map(|r| r.episode as u32).collect::<Vec<_>>(),
        )),
        Arc::new(UInt64Array::from(
            results.iter().map(|r| r.seed).collect::<Vec<_>>(),
        )),
        Arc::new(BooleanArray::from(
            results.iter().map(|r| r.success).collect::<Vec<_>>(),
        )),
        Arc::new(UInt64Array::from(
            results.iter().map(|r| r.steps).collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from(
            results.iter().map(|r| r.ret).collect::<Vec<_>>(),
        )),
    ];
    let batch =
        RecordBatch::try_new(schema.clone(), cols).map_err(|source| ArtifactError::Arrow {
            path: out.to_path_buf(),
            source,
        })?;
    artifact::write_table(
        out,
        schema,
        &[batch],
        Provenance::new("eval.v1", cfg, inputs),
    )
}

/// Per-task success rates (%), in task order, and their mean.
pub fn success_table(results: &[EpisodeResult]) -> (Vec<(usize, f64, usize)>, f64) {
    let mut by: BTreeMap<usize, (usize, usize)> = BTreeMap::new();
    for r in results {
        let e = by.entry(r.task).or_default();
        e.0 += r.success as usize;
        e.1 += 1;
    }
    let rows: Vec<(usize, f64, usize)> = by
        .into_iter()
        .map(|(t, (s, n))| (t, 100.0 * s as f64 / n.max(1) as f64, n))
        .collect();
    let mean = rows.iter().map(|r| r.1).sum::<f64>() / rows.len().max(1) as f64;
    (rows, mean)
}

/// The default python for the bridge: the project's venv when present.
pub fn default_python() -> PathBuf {
    let venv = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv-ogbench/bin/python");
    if venv.exists() {
        venv
    } else {
        PathBuf::from("python3")
    }
}

//! `gas-etl eval`: GAS in the real OGBench environment (paper §5). ψ, the planner and the actor run here; the
//! environment runs in the bridge process. Tasks × episodes with seeds; an episode ends on success or at the
//! time limit. The results table is written only when every episode finished.

pub mod diagnose;
pub mod env;
pub mod plan;
pub mod reach;
pub mod subgoal;
mod tables;
pub use tables::*;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

use arrow_array::{
    ArrayRef, BooleanArray, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array,
};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use crate::params::{self, ParamError};

use crate::artifact::{self, ArtifactError, Provenance, TableSummary};
use crate::eval::env::{Bridge, EnvError};
use crate::eval::plan::{Decision, Planner, PlannerConfig, StallCount, Target};
use crate::graph::edges::{Graph, GraphError};
use crate::graph::embeddings::dist;
use crate::policy::Policy;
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
    Policy(#[from] crate::policy::PolicyError),
    #[error(transparent)]
    Transitions(#[from] crate::training::transitions::TransitionsError),
    #[error(transparent)]
    Graph(#[from] GraphError),
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
    #[error(
        "stopped by {} after {done} of {total} episodes (the bridges closed); fix: rerun the same command to \
         evaluate again",
        crate::interrupt::name(*signal)
    )]
    Interrupted {
        signal: i32,
        done: usize,
        total: usize,
    },
}

/// The evaluation tasks of every OGBench environment: five goals, numbered from 1 (the paper's protocol, §5).
pub const OGBENCH_TASKS: usize = 5;

/// How the evaluation is run (paper §5), unchecked; `[eval]` in a pipeline file. [`EvalParams::check`] gives
/// the [`EvalConfig`] the episodes run with, [`EvalParams::knobs`] how they are run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, documented::DocumentedFields)]
#[serde(deny_unknown_fields)]
pub struct EvalParams {
    /// OGBench task ids (1-based).
    pub tasks: Vec<usize>,
    /// Episodes per task; episode e has seed `seed_offset + e`.
    pub episodes: usize,
    /// Seed of episode 0.
    pub seed_offset: u64,
    /// H_TD of the planner (default: [graph] way_steps).
    pub way_steps: Option<u32>,
    /// Switch to the true goal when the path has at most this many nodes.
    pub final_goal_nodes: usize,
    /// Take a node out of the graph for the episode once it has been the subgoal for more than this many decisions
    /// (in a row, or over the episode: `stall_count`; 0: off, the paper's planner).
    #[serde(default)]
    pub stall_decisions: usize,
    /// When the stalled node is the path's last, aim at the true goal for this many decisions before it is taken
    /// out (0: off; needs `stall_decisions`).
    #[serde(default)]
    pub goal_attempt_decisions: usize,
    /// How `stall_decisions` counts a node's decisions as the subgoal: `consecutive` (in a row) or `total` (over
    /// the episode, so that a node the agent keeps coming back to without reaching it stalls too).
    #[serde(default)]
    pub stall_count: StallCount,
    /// Step limit per episode (0: the environment's own).
    pub max_steps: usize,
    /// Also write trajectories.parquet (per-step xy and subgoals, for plots).
    pub save_trajectories: bool,
    /// Environment processes in parallel (0: one per core); does not change the results.
    pub workers: usize,
    /// Seconds to wait for any reply of the environment bridge.
    pub timeout_s: u64,
}

impl EvalParams {
    /// The evaluation protocol of the paper (§5): five tasks, 50 episodes each, seeds from 0.
    pub fn for_dataset(d: &crate::settings::DatasetSettings) -> Self {
        EvalParams {
            tasks: vec![1, 2, 3, 4, 5],
            episodes: 50,
            seed_offset: 0,
            way_steps: None,
            final_goal_nodes: d.final_goal_nodes,
            stall_decisions: 0,
            goal_attempt_decisions: 0,
            stall_count: StallCount::Consecutive,
            max_steps: 0,
            save_trajectories: false,
            workers: 0,
            timeout_s: 120,
        }
    }

    /// Validate for environment `env`; the planner's H is `way_steps`, else `graph_way_steps` (the graph's).
    pub fn check(&self, env: &str, graph_way_steps: u32) -> Result<EvalConfig, ParamError> {
        if self.tasks.is_empty() || self.tasks.contains(&0) {
            return Err(ParamError::new(
                "tasks",
                format!("must list 1-based task ids (got {:?})", self.tasks),
                "give e.g. [1, 2, 3, 4, 5]",
            ));
        }
        if let Some(t) = self.tasks.iter().find(|t| **t > OGBENCH_TASKS) {
            return Err(ParamError::new(
                "tasks",
                format!(
                    "task {t} does not exist: OGBench's evaluation environments have tasks 1 to {OGBENCH_TASKS} \
                     (got {:?})",
                    self.tasks
                ),
                "list tasks from 1 to 5, e.g. [1, 2, 3, 4, 5]",
            ));
        }
        params::at_least_one("episodes", self.episodes as u64, "50")?;
        params::at_least_one("timeout_s", self.timeout_s, "120")?;
        let h = self.way_steps.unwrap_or(graph_way_steps);
        params::way_steps(h)?;
        if self.goal_attempt_decisions > 0 && self.stall_decisions == 0 {
            return Err(ParamError::new(
                "goal_attempt_decisions",
                format!(
                    "goal attempts start when a node stalls, and the stall handling is off (goal_attempt_decisions {}, stall_decisions 0)",
                    self.goal_attempt_decisions
                ),
                "set stall_decisions (e.g. 8) as well, or goal_attempt_decisions = 0",
            ));
        }
        if !self.stall_count.is_consecutive() && self.stall_decisions == 0 {
            return Err(ParamError::new(
                "stall_count",
                "counts the decisions of the stall handling, which is off (stall_decisions 0)",
                "set stall_decisions (e.g. 8) as well, or leave stall_count at \"consecutive\"",
            ));
        }
        Ok(EvalConfig {
            env: env.to_string(),
            tasks: self.tasks.clone(),
            episodes: self.episodes,
            seed_offset: self.seed_offset,
            way_steps: h as f64,
            final_goal_nodes: self.final_goal_nodes,
            stall_decisions: self.stall_decisions,
            goal_attempt_decisions: self.goal_attempt_decisions,
            stall_count: self.stall_count,
            max_steps: self.max_steps,
        })
    }

    /// How the episodes are run (none of it changes the success figures).
    pub fn knobs(&self) -> EvalKnobs {
        EvalKnobs {
            save_trajectories: self.save_trajectories,
            workers: self.workers,
            timeout: Duration::from_secs(self.timeout_s),
        }
    }
}

/// How the episodes are run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalKnobs {
    /// Also write trajectories.parquet.
    pub save_trajectories: bool,
    /// Environment processes in parallel (0: one per core).
    pub workers: usize,
    /// Time to wait for any reply of the bridge.
    pub timeout: Duration,
}

/// Checked evaluation settings (written into `gas.config`).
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
    /// Stall handling (0: off); left out of the written config when off, so runs from before it keep their
    /// content hashes.
    #[serde(skip_serializing_if = "is_zero")]
    pub stall_decisions: usize,
    /// Goal attempts (0: off); left out of the written config when off, as `stall_decisions`.
    #[serde(skip_serializing_if = "is_zero")]
    pub goal_attempt_decisions: usize,
    /// How the stall handling counts; left out of the written config when `consecutive`, as `stall_decisions`.
    #[serde(skip_serializing_if = "StallCount::is_consecutive")]
    pub stall_count: StallCount,
    /// Step limit (0: the environment's own).
    pub max_steps: usize,
}

impl EvalConfig {
    /// The planner these episodes run with.
    pub fn planner(&self) -> PlannerConfig {
        PlannerConfig {
            way_steps: self.way_steps,
            final_goal_nodes: self.final_goal_nodes,
            stall_decisions: self.stall_decisions,
            goal_attempt_decisions: self.goal_attempt_decisions,
            stall_count: self.stall_count,
        }
    }
}

fn is_zero(n: &usize) -> bool {
    *n == 0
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
    /// Nodes the stall handling took out of the graph in this episode (0 when it is off).
    pub blocked: usize,
    /// Goal attempts the planner started in this episode (0 when they are off).
    pub goal_attempts: usize,
    /// The goal's objects the final state did not match by the environment's success check (None where
    /// gas-etl knows no object layout for the environment).
    pub missed: Option<Vec<&'static str>>,
    /// Per-step rows, when trajectories are recorded.
    #[serde(skip)]
    pub trajectory: Option<Trajectory>,
}

/// What the actor aimed at in one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Aim {
    Node(u32),
    Goal,
    /// The final position (no action taken).
    End,
}

/// One decision of an episode (or its final position).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectoryRow {
    /// The first two observation values before the action.
    pub xy: [f32; 2],
    pub aim: Aim,
    /// How the planner decided (default for goal and end rows).
    pub decision: Decision,
    /// d(ψ(obs), ψ(goal)) before the action.
    pub goal_distance: f64,
    /// The z component of the torso's up axis (1 upright, −1 upside down) in the ant environments; `None`
    /// in the others.
    pub upright: Option<f32>,
}

/// The positions and subgoals of one episode (x, y = the first two observation values).
#[derive(Debug, Clone, Default)]
pub struct Trajectory {
    pub goal_xy: [f32; 2],
    pub rows: Vec<TrajectoryRow>,
}

/// How to run the episodes (none of this changes the results).
#[derive(Debug, Clone)]
pub struct EvalRun {
    /// Python with ogbench==1.2.2, and the bridge script.
    pub python: PathBuf,
    pub script: PathBuf,
    pub knobs: EvalKnobs,
}

/// The ant environments' torso orientation as the z component of its up axis, 1 − 2 (q_x² + q_y²) for the
/// unit quaternion (w, x, y, z) at observation[3..7] (after x, y, z: MuJoCo's free joint, the start of the
/// ant's qpos); `None` for the environments of other agents.
pub fn upright(env: &str, obs: &[f32]) -> Option<f32> {
    let ant = env.starts_with("antmaze-") || env.starts_with("antsoccer-");
    match obs.get(3..7) {
        Some(&[_, qx, qy, _]) if ant => Some(1.0 - 2.0 * (qx * qx + qy * qy)),
        _ => None,
    }
}

fn xy(obs: &[f32]) -> [f32; 2] {
    [
        obs.first().copied().unwrap_or(f32::NAN),
        obs.get(1).copied().unwrap_or(f32::NAN),
    ]
}

/// Check that policy, ψ and graph belong together; returns the loaded pieces.
/// ψ and the policy, refused unless the policy was trained on this ψ.
pub fn load_policy(policy_dir: &Path, tdr_dir: &Path) -> Result<(TdrModel, Policy), EvalError> {
    let model = TdrModel::load(tdr_dir)?;
    let policy = Policy::load(policy_dir)?;
    if policy.tdr_sha256 != model.weights_sha256 {
        return Err(EvalError::Refused(format!(
            "{}: the policy was trained with another ψ than {}; fix: pass the --tdr it was trained with",
            policy_dir.display(),
            tdr_dir.display()
        )));
    }
    Ok((model, policy))
}

fn load_checked(
    policy_dir: &Path,
    tdr_dir: &Path,
    graph_dir: &Path,
) -> Result<(TdrModel, Policy, Graph), EvalError> {
    let (model, policy) = load_policy(policy_dir, tdr_dir)?;
    crate::graph::edges::check_built_with(graph_dir, &model.weights_sha256, tdr_dir)?;
    let graph = Graph::load(graph_dir)?;
    Ok((model, policy, graph))
}

/// Refuse an environment whose observation or action width is not the policy's.
fn check_env_widths(
    bridge: &Bridge,
    policy: &Policy,
    policy_dir: &Path,
    env: &str,
) -> Result<(), EvalError> {
    if bridge.info.obs_dim != policy.config.obs_dim
        || bridge.info.action_dim != policy.config.action_dim
    {
        return Err(EvalError::Refused(format!(
            "{}: the policy takes observations of width {} and actions of width {}, {} has {} and {}; fix: evaluate on the environment of the training dataset",
            policy_dir.display(),
            policy.config.obs_dim,
            policy.config.action_dim,
            env,
            bridge.info.obs_dim,
            bridge.info.action_dim
        )));
    }
    Ok(())
}

/// Run every episode, spread over `run.knobs.workers` bridge processes; results come back ordered by task (in
/// `cfg.tasks` order) then episode, whatever the number of workers.
pub fn evaluate(
    policy_dir: &Path,
    tdr_dir: &Path,
    graph_dir: &Path,
    cfg: &EvalConfig,
    run: &EvalRun,
    progress: &ProgressBar,
) -> Result<Vec<EpisodeResult>, EvalError> {
    let (model, policy, graph) = load_checked(policy_dir, tdr_dir, graph_dir)?;
    let planner = Planner::new(&graph, cfg.planner());
    let first = Bridge::start(&run.python, &run.script, &cfg.env, run.knobs.timeout)
        .map_err(EvalError::StartEnv)?;
    check_env_widths(&first, &policy, policy_dir, &cfg.env)?;
    let limit = if cfg.max_steps > 0 {
        cfg.max_steps
    } else {
        first.info.max_episode_steps.max(1)
    };
    let jobs: Vec<(usize, usize)> = cfg
        .tasks
        .iter()
        .flat_map(|&t| (0..cfg.episodes).map(move |e| (t, e)))
        .collect();
    progress.set_length(jobs.len() as u64);
    let workers = match run.knobs.workers {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
    .clamp(1, jobs.len().max(1));
    let next = AtomicUsize::new(0);
    let abort = AtomicBool::new(false);
    let ctx = Worker {
        model: &model,
        policy: &policy,
        planner: &planner,
        cfg,
        limit,
        objects: crate::eval::subgoal::Match::for_dataset(&cfg.env),
        record: run.knobs.save_trajectories,
        jobs: &jobs,
        next: &next,
        abort: &abort,
        progress,
    };
    let outcomes: Vec<WorkerOutcome> = std::thread::scope(|scope| {
        let ctx = &ctx;
        let mut handles = Vec::new();
        let mut first = Some(first);
        for _ in 0..workers {
            let bridge = first.take();
            handles.push(scope.spawn(move || {
                let bridge = match bridge {
                    Some(b) => b,
                    None => Bridge::start(&run.python, &run.script, &cfg.env, run.knobs.timeout)
                        .map_err(|e| (0, EvalError::StartEnv(e)))?,
                };
                ctx.run(bridge)
            }));
        }
        handles
            .into_iter()
            .map(|h| h.join().expect("evaluation worker panicked"))
            .collect()
    });
    let (mut done, failure) = gather(outcomes, jobs.len());
    // first: a terminal's Ctrl-C also reaches the bridges, whose episodes then fail
    if let Some(signal) = crate::interrupt::requested() {
        return Err(EvalError::Interrupted {
            signal,
            done: done.len(),
            total: jobs.len(),
        });
    }
    if let Some((_, e)) = failure {
        return Err(e);
    }
    done.sort_by_key(|(j, _)| *j);
    Ok(done.into_iter().map(|(_, r)| r).collect())
}

/// A failed job's index and its error.
type JobFailure = (usize, EvalError);

/// The workers' finished episodes, and the failure of the earliest job that failed (if any).
fn gather(
    outcomes: Vec<WorkerOutcome>,
    n_jobs: usize,
) -> (Vec<(usize, EpisodeResult)>, Option<JobFailure>) {
    let mut done = Vec::with_capacity(n_jobs);
    let mut failure: Option<JobFailure> = None;
    for o in outcomes {
        match o {
            Ok(v) => done.extend(v),
            Err((j, e)) => {
                if failure.as_ref().is_none_or(|(k, _)| j < *k) {
                    failure = Some((j, e));
                }
            }
        }
    }
    (done, failure)
}

/// A worker's finished episodes (with their job index), or its failure and the job that failed.
type WorkerOutcome = Result<Vec<(usize, EpisodeResult)>, (usize, EvalError)>;

/// What every worker shares: the models, the planner and the job queue.
struct Worker<'a, 'g> {
    model: &'a TdrModel,
    policy: &'a Policy,
    planner: &'a Planner<'g>,
    cfg: &'a EvalConfig,
    limit: usize,
    /// How the final state is compared with the goal, object by object.
    objects: Option<crate::eval::subgoal::Match>,
    record: bool,
    jobs: &'a [(usize, usize)],
    next: &'a AtomicUsize,
    abort: &'a AtomicBool,
    progress: &'a ProgressBar,
}

impl Worker<'_, '_> {
    /// Take jobs until none is left (or another worker failed); a failure carries its job index.
    fn run(&self, mut bridge: Bridge) -> WorkerOutcome {
        let mut out = Vec::new();
        loop {
            // a stop asked for by a signal: no new episode; the bridge closes as this returns
            if self.abort.load(Ordering::Relaxed) || crate::interrupt::requested().is_some() {
                return Ok(out);
            }
            let j = self.next.fetch_add(1, Ordering::Relaxed);
            let Some(&(task, e)) = self.jobs.get(j) else {
                return Ok(out);
            };
            match self.episode(&mut bridge, task, e) {
                Ok(r) => {
                    out.push((j, r));
                    self.progress.inc(1);
                }
                Err(err) => {
                    self.abort.store(true, Ordering::Relaxed);
                    return Err((j, err));
                }
            }
        }
    }

    fn episode(
        &self,
        bridge: &mut Bridge,
        task: usize,
        e: usize,
    ) -> Result<EpisodeResult, EvalError> {
        let seed = self.cfg.seed_offset + e as u64;
        let env_err = |source| EvalError::Env {
            task,
            episode: e,
            source,
        };
        let embed = |obs: &[f32]| self.model.embed_rows(obs, &ProgressBar::hidden());
        let r = bridge.reset(task, seed).map_err(env_err)?;
        let goal = embed(&r.goal);
        let goal_obs = r.goal;
        let mut plan = self.planner.episode(&goal)?;
        let mut traj = self.record.then(|| Trajectory {
            goal_xy: xy(&goal_obs),
            rows: Vec::new(),
        });
        let mut obs = r.obs;
        let (mut success, mut steps, mut ret) = (false, 0u64, 0.0);
        while (steps as usize) < self.limit {
            let h = embed(&obs);
            let target = plan.step(&h);
            if let Some(t) = traj.as_mut() {
                let aim = match target {
                    Target::Node(v) => Aim::Node(v),
                    Target::Goal => Aim::Goal,
                };
                t.rows.push(TrajectoryRow {
                    xy: xy(&obs),
                    aim,
                    decision: plan.last_decision(),
                    goal_distance: dist(&h, &goal),
                    upright: upright(&self.cfg.env, &obs),
                });
            }
            let action = self.policy.action(&obs, &h, plan.target_psi(&target));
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
        if let Some(t) = traj.as_mut() {
            t.rows.push(TrajectoryRow {
                xy: xy(&obs),
                aim: Aim::End,
                decision: Decision::default(),
                goal_distance: dist(&embed(&obs), &goal),
                upright: upright(&self.cfg.env, &obs),
            });
        }
        Ok(EpisodeResult {
            task,
            episode: e,
            seed,
            success,
            steps,
            ret,
            blocked: plan.blocked().len(),
            goal_attempts: plan.attempts(),
            missed: self.objects.and_then(|m| m.missed(&obs, &goal_obs)),
            trajectory: traj,
        })
    }
}

/// What `evaluate_to_dir` wrote.
pub struct EvalOutcome {
    pub results: Vec<EpisodeResult>,
    pub table: TableSummary,
    pub trajectories: Option<TableSummary>,
}

/// Evaluate and write `out/eval.parquet` (and `out/trajectories.parquet` when `run.knobs.save_trajectories`; the
/// subgoal positions need the `transitions` the graph was built from). Nothing is written unless every
/// episode finished.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_to_dir(
    policy_dir: &Path,
    tdr_dir: &Path,
    graph_dir: &Path,
    transitions: Option<&Path>,
    cfg: &EvalConfig,
    run: &EvalRun,
    out: &Path,
    progress: &ProgressBar,
) -> Result<EvalOutcome, EvalError> {
    let node_xy = match (run.knobs.save_trajectories, transitions) {
        (true, Some(t)) => Some(node_seed_xy(graph_dir, t)?),
        _ => None,
    };
    let results = evaluate(policy_dir, tdr_dir, graph_dir, cfg, run, progress)?;
    let mut inputs = BTreeMap::new();
    inputs.insert(
        "policy".into(),
        artifact::file_sha256(&policy_dir.join("model.bpk"))?,
    );
    inputs.insert(
        "tdr".into(),
        artifact::file_sha256(&tdr_dir.join("model.bpk"))?,
    );
    inputs.insert(
        "edges".into(),
        artifact::file_sha256(&graph_dir.join(crate::graph::edges::EDGES))?,
    );
    std::fs::create_dir_all(out).map_err(|e| ArtifactError::io(out, e))?;
    let trajectories = if run.knobs.save_trajectories {
        Some(write_trajectories(
            &results,
            node_xy.as_deref(),
            &out.join(TRAJECTORIES),
            cfg,
            inputs.clone(),
        )?)
    } else {
        None
    };
    let table = write_results(&results, &out.join(EVAL), cfg, inputs)?;
    Ok(EvalOutcome {
        results,
        table,
        trajectories,
    })
}

/// File names of the evaluation tables.
pub const EVAL: &str = "eval.parquet";
pub const TRAJECTORIES: &str = "trajectories.parquet";

#[cfg(test)]
mod tests {
    use super::*;

    fn result(task: usize, success: bool, missed: Option<Vec<&'static str>>) -> EpisodeResult {
        EpisodeResult {
            task,
            episode: 0,
            seed: 0,
            success,
            steps: 1,
            ret: 0.0,
            blocked: 0,
            goal_attempts: 0,
            missed,
            trajectory: None,
        }
    }

    #[test]
    fn goal_attempts_need_the_stall_handling() {
        let d = crate::settings::for_dataset("scene-play-v0").unwrap();
        let mut p = EvalParams::for_dataset(&d);
        p.goal_attempt_decisions = 24;
        let err = p.check("scene-play-v0", 48).unwrap_err();
        assert!(err.to_string().contains("goal_attempt_decisions"), "{err}");
        assert!(err.to_string().contains("stall_decisions"), "{err}");
        p.stall_decisions = 8;
        let cfg = p.check("scene-play-v0", 48).unwrap();
        assert_eq!(cfg.goal_attempt_decisions, 24);
        // off, the written config is the one from before goal attempts (the same content hash)
        p.goal_attempt_decisions = 0;
        let json = serde_json::to_string(&p.check("scene-play-v0", 48).unwrap()).unwrap();
        assert!(!json.contains("goal_attempt"), "{json}");
    }

    #[test]
    fn a_total_stall_count_needs_the_stall_handling_and_is_written_only_when_set() {
        let d = crate::settings::for_dataset("antmaze-medium-navigate-v0").unwrap();
        let mut p = EvalParams::for_dataset(&d);
        p.stall_count = StallCount::Total;
        let err = p.check("antmaze-medium-navigate-v0", 8).unwrap_err();
        assert!(err.to_string().contains("stall_count"), "{err}");
        assert!(err.to_string().contains("stall_decisions"), "{err}");
        p.stall_decisions = 8;
        let cfg = p.check("antmaze-medium-navigate-v0", 8).unwrap();
        assert_eq!(cfg.planner().stall_count, StallCount::Total);
        let json = serde_json::to_string(&cfg).unwrap();
        assert!(json.contains(r#""stall_count":"total""#), "{json}");
        // consecutive, the written config is the one from before the setting (the same content hash)
        p.stall_count = StallCount::Consecutive;
        let json =
            serde_json::to_string(&p.check("antmaze-medium-navigate-v0", 8).unwrap()).unwrap();
        assert!(!json.contains("stall_count"), "{json}");
    }

    #[test]
    fn missed_objects_are_counted_over_the_failed_episodes_only() {
        let results = [
            result(4, false, Some(vec!["cube", "drawer"])),
            result(4, false, Some(vec!["cube"])),
            result(4, true, Some(vec![])),
            // a success is not counted even where an object reads as missed
            result(4, true, Some(vec!["window"])),
            result(5, false, Some(vec![])),
            // no object layout (a maze)
            result(1, false, None),
        ];
        let t = missed_table(&results);
        assert_eq!(t.keys().copied().collect::<Vec<_>>(), vec![4, 5]);
        assert_eq!(
            t[&4].iter().map(|(k, v)| (*k, *v)).collect::<Vec<_>>(),
            vec![("cube", 2), ("drawer", 1)]
        );
        assert!(t[&5].is_empty());
    }
}

//! `gas-etl subgoal-eval`: the low-level policy alone, apart from the graph and the planner. Each trial puts
//! the real environment in a dataset state s_i (its `qpos`, `qvel` and, for scene, `button_states`), gives the
//! policy the state H steps later in the same trajectory, s_{i+H}, as its goal, and lets it act for a budget of
//! steps. A trial succeeds when the state matches the subgoal by the environment's own tolerances: in a maze
//! the agent's xy within the goal radius (0.5 for the ant, 1 for the point mass); in scene the arm's effector
//! within 0.04 m and every object as the environment's success check compares it (cube within 0.04 m, the
//! same button states, drawer and window within 0.04 m). The ψ-distance left at the end, over the one at the
//! start, is reported too.

use std::path::Path;

use indicatif::ProgressBar;
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;
use serde::Serialize;

use crate::artifact::{self, table};
use crate::eval::env::{Bridge, EnvError};
use crate::eval::{EvalError, EvalRun};
use crate::graph::embeddings::dist;
use crate::ogbench::{DatasetId, Family, SCENE_EFFECTOR, SCENE_OBJECTS, SCENE_OBS_WIDTH, within};
use crate::policy::Policy;
use crate::tdr::TdrModel;
use crate::training::transitions::{TransitionData, read_transitions};
use crate::training::uniform;

/// When a state matches a subgoal, by observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Match {
    /// The first two observation values within `radius`.
    Xy { radius: f32 },
    /// scene's 40-value observation: effector and objects within the environment's tolerances.
    Scene,
}

impl Match {
    /// The criterion for a dataset (None when gas-etl knows no tolerance for it).
    pub fn for_dataset(name: &str) -> Option<Self> {
        let id = DatasetId::parse(name);
        match id.family {
            _ if id.visual => None,
            Family::PointMaze => Some(Match::Xy { radius: 1.0 }),
            Family::AntMaze | Family::HumanoidMaze => Some(Match::Xy { radius: 0.5 }),
            Family::Scene => Some(Match::Scene),
            _ => None,
        }
    }

    /// Observation values that depend on the controller's last command rather than on the state (scene's
    /// gripper-contact force reading), left out of the restore check.
    pub fn command_dims(&self) -> &'static [usize] {
        match self {
            Match::Xy { .. } => &[],
            Match::Scene => &[18],
        }
    }

    /// Does `obs` match `goal`?
    pub fn matches(&self, obs: &[f32], goal: &[f32]) -> bool {
        match *self {
            Match::Xy { radius } => {
                ((obs[0] - goal[0]).powi(2) + (obs[1] - goal[1]).powi(2)).sqrt() <= radius
            }
            Match::Scene => {
                within(obs, goal, SCENE_EFFECTOR, 10.0)
                    && self.objects_match(obs, goal) == Some(true)
            }
        }
    }

    /// Do the objects of `obs` match those of `goal` by the environment's success check (None where the
    /// observation has no objects)?
    pub fn objects_match(&self, obs: &[f32], goal: &[f32]) -> Option<bool> {
        self.missed(obs, goal).map(|m| m.is_empty())
    }

    /// The objects of `goal` that `obs` does not match by the environment's success check, in the
    /// observation's order (None where the observation has no objects; empty when every one matches).
    pub fn missed(&self, obs: &[f32], goal: &[f32]) -> Option<Vec<&'static str>> {
        match *self {
            Match::Xy { .. } => None,
            Match::Scene if obs.len() < SCENE_OBS_WIDTH || goal.len() < SCENE_OBS_WIDTH => None,
            Match::Scene => Some(
                SCENE_OBJECTS
                    .iter()
                    .filter(|o| !o.matches(obs, goal))
                    .map(|o| o.name)
                    .collect(),
            ),
        }
    }
}

/// The figures of `subgoal-eval`.
#[derive(Debug, Clone, Serialize)]
pub struct SubgoalReport {
    pub trials: usize,
    /// Steps ahead of the start state the subgoal lies.
    pub ahead: u32,
    /// Steps the policy may take.
    pub budget: u32,
    /// Trials whose state matched the subgoal within the budget.
    pub success: f64,
    /// Trials already matching at the start (the subgoal differs from the start by less than the tolerance).
    pub trivial: f64,
    /// Success over the trials that were not trivial (NaN when none).
    pub success_nontrivial: f64,
    /// Trials whose subgoal has another object state than the start (scene: a button pressed, the cube,
    /// drawer or window moved; 0 without objects).
    pub object_trials: usize,
    /// Of those, the ones whose objects came to match the subgoal's within the budget (NaN when none).
    pub object_success: f64,
    /// Median of (least ψ-distance to the subgoal reached) / (ψ-distance at the start).
    pub median_psi_left: f64,
    /// Largest difference between a dataset observation and the environment's observation of its state (a
    /// check that the state was restored; values that depend on the controller's command are left out).
    pub restore_error: f64,
}

/// The dataset states a trial needs, read from a transitions table with `qpos`, `qvel` (and `button_states`).
struct States {
    qpos: Vec<f32>,
    qvel: Vec<f32>,
    buttons: Vec<i64>,
    widths: (usize, usize, usize),
}

fn read_states(path: &Path) -> Result<States, EvalError> {
    let info = artifact::table_info(path)?;
    for name in ["qpos", "qvel"] {
        if info.schema.field_with_name(name).is_err() {
            return Err(EvalError::Refused(format!(
                "{}: no `{name}` column; fix: ingest a dataset file that has qpos and qvel (every OGBench state-based file does)",
                path.display()
            )));
        }
    }
    let has_buttons = info.schema.field_with_name("button_states").is_ok();
    let (mut qpos, mut qvel, mut buttons) = (Vec::new(), Vec::new(), Vec::new());
    let (mut wp, mut wv, mut wb) = (0, 0, 0);
    for b in artifact::read_batches_parallel(path, 1 << 16)? {
        let col = |e: table::ColumnError| EvalError::Refused(format!("{}: {e}", path.display()));
        wp = table::extend_f32_list(&b, "qpos", &mut qpos).map_err(col)?;
        wv = table::extend_f32_list(&b, "qvel", &mut qvel).map_err(col)?;
        if has_buttons {
            wb = table::extend_i64_list(&b, "button_states", &mut buttons).map_err(col)?;
        }
    }
    Ok(States {
        qpos,
        qvel,
        buttons,
        widths: (wp, wv, wb),
    })
}

/// Settings of one `subgoal-eval` run.
#[derive(Debug, Clone)]
pub struct SubgoalConfig {
    pub env: String,
    pub criterion: Match,
    pub trials: usize,
    pub ahead: u32,
    pub budget: u32,
    pub seed: u64,
}

/// One trial of [`subgoal_eval`]: whether the goal was reached (and already at the start), whether it was an
/// object trial (the objects differ at the start) and the objects came to match, and the ψ-distance to the goal
/// at the start and the least on the way.
struct Trial {
    ok: bool,
    at_start: bool,
    object_trial: bool,
    objects_done: bool,
    start: f64,
    least: f64,
}

/// Walk the policy from `obs` (a restored state) towards `goal_obs` for at most `cfg.budget` steps.
fn walk(
    bridge: &mut Bridge,
    policy: &Policy,
    model: &TdrModel,
    cfg: &SubgoalConfig,
    mut obs: Vec<f32>,
    goal_obs: &[f32],
) -> Result<Trial, EnvError> {
    let embed = |obs: &[f32]| model.embed_rows(obs, &ProgressBar::hidden());
    let goal = embed(goal_obs);
    let mut h = embed(&obs);
    let start = dist(&h, &goal);
    let at_start = cfg.criterion.matches(&obs, goal_obs);
    let object_trial = cfg.criterion.objects_match(&obs, goal_obs) == Some(false);
    let mut objects_done = false;
    let (mut ok, mut least) = (at_start, start);
    for _ in 0..cfg.budget {
        if ok {
            break;
        }
        let s = bridge.step(&policy.action(&obs, &h, &goal))?;
        obs = s.obs;
        h = embed(&obs); // ψ of the new state: the distance now, and the next action's input
        least = least.min(dist(&h, &goal));
        ok = cfg.criterion.matches(&obs, goal_obs);
        objects_done |= cfg.criterion.objects_match(&obs, goal_obs) == Some(true);
        if s.terminated || s.truncated {
            break;
        }
    }
    Ok(Trial {
        ok,
        at_start,
        object_trial,
        objects_done,
        start,
        least,
    })
}

/// The trials' start rows, drawn from `cfg.seed` among the rows whose subgoal `cfg.ahead` steps on lies in the
/// same trajectory.
fn pick_starts(
    data: &TransitionData,
    cfg: &SubgoalConfig,
    transitions: &Path,
) -> Result<Vec<usize>, EvalError> {
    // start rows whose subgoal lies in the same trajectory
    let starts: Vec<usize> = (0..data.len())
        .filter(|&i| i + cfg.ahead as usize <= data.traj_end[i] as usize)
        .collect();
    if starts.is_empty() {
        return Err(EvalError::Refused(format!(
            "{}: no trajectory is longer than {} steps; fix: a smaller --ahead",
            transitions.display(),
            cfg.ahead
        )));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    Ok((0..cfg.trials)
        .map(|_| starts[(uniform(&mut rng) * starts.len() as f64) as usize % starts.len()])
        .collect())
}

/// Run the trials on the states of `transitions` (best the held-back `-val` table).
pub fn subgoal_eval(
    policy_dir: &Path,
    tdr_dir: &Path,
    transitions: &Path,
    cfg: &SubgoalConfig,
    run: &EvalRun,
    progress: &ProgressBar,
) -> Result<SubgoalReport, EvalError> {
    let (model, policy) = crate::eval::load_policy(policy_dir, tdr_dir)?;
    let data = read_transitions(transitions)?;
    model.check_observation(
        &format!("{} (observation)", transitions.display()),
        data.row(0),
    )?;
    let states = read_states(transitions)?;
    let picks = pick_starts(&data, cfg, transitions)?;
    let mut bridge = Bridge::start(&run.python, &run.script, &cfg.env, run.knobs.timeout)
        .map_err(EvalError::StartEnv)?;
    if bridge.info.obs_dim != data.dim {
        return Err(EvalError::Refused(format!(
            "{}: observations of width {}, {} has {}; fix: use the environment of the dataset",
            transitions.display(),
            data.dim,
            cfg.env,
            bridge.info.obs_dim
        )));
    }
    progress.set_length(picks.len() as u64);
    let (wp, wv, wb) = states.widths;
    let (mut won, mut trivial, mut won_nontrivial) = (0usize, 0usize, 0usize);
    let (mut left, mut restore) = (Vec::new(), 0f64);
    let mut objects = (0usize, 0usize);
    for (k, &i) in picks.iter().enumerate() {
        let env_err = |source| EvalError::Env {
            task: 1,
            episode: k,
            source,
        };
        bridge.reset(1, cfg.seed + k as u64).map_err(env_err)?;
        let buttons = (wb > 0).then(|| &states.buttons[i * wb..(i + 1) * wb]);
        let obs = bridge
            .set_state(
                &states.qpos[i * wp..(i + 1) * wp],
                &states.qvel[i * wv..(i + 1) * wv],
                buttons,
            )
            .map_err(env_err)?;
        for (j, (a, b)) in obs.iter().zip(data.row(i)).enumerate() {
            if !cfg.criterion.command_dims().contains(&j) {
                restore = restore.max((a - b).abs() as f64);
            }
        }
        let goal_obs = data.row(i + cfg.ahead as usize);
        let t = walk(&mut bridge, &policy, &model, cfg, obs, goal_obs).map_err(env_err)?;
        objects.0 += t.object_trial as usize;
        objects.1 += (t.object_trial && t.objects_done) as usize;
        won += t.ok as usize;
        trivial += t.at_start as usize;
        won_nontrivial += (t.ok && !t.at_start) as usize;
        if t.start > 0.0 {
            left.push(t.least / t.start);
        }
        progress.inc(1);
    }
    let n = picks.len().max(1) as f64;
    left.sort_by(f64::total_cmp);
    Ok(SubgoalReport {
        trials: picks.len(),
        ahead: cfg.ahead,
        budget: cfg.budget,
        success: won as f64 / n,
        trivial: trivial as f64 / n,
        success_nontrivial: if picks.len() == trivial {
            f64::NAN
        } else {
            won_nontrivial as f64 / (picks.len() - trivial) as f64
        },
        object_trials: objects.0,
        object_success: if objects.0 == 0 {
            f64::NAN
        } else {
            objects.1 as f64 / objects.0 as f64
        },
        median_psi_left: left.get(left.len() / 2).copied().unwrap_or(f64::NAN),
        restore_error: restore,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_matching_uses_the_environment_tolerances() {
        let m = Match::for_dataset("scene-play-v0").unwrap();
        let goal: Vec<f32> = (0..40).map(|i| (i % 7) as f32 * 0.1).collect();
        let mut obs = goal.clone();
        assert!(m.matches(&obs, &goal));
        obs[19] += 0.3; // cube 3 cm off: within 0.04 m
        assert!(m.matches(&obs, &goal));
        obs[19] += 0.2; // 5 cm
        assert!(!m.matches(&obs, &goal));
        let mut obs = goal.clone();
        obs.swap(28, 29); // the first button in the other state
        assert!(!m.matches(&obs, &goal));
        assert_eq!(m.objects_match(&obs, &goal), Some(false));
        assert_eq!(m.missed(&obs, &goal), Some(vec!["button_0"]));
        obs[19] += 0.5; // and the cube 5 cm off, the window 4.7 cm (×15)
        obs[38] += 0.7;
        assert_eq!(
            m.missed(&obs, &goal),
            Some(vec!["cube", "button_0", "window"])
        );
        assert_eq!(m.missed(&goal, &goal), Some(vec![]));
        let mut obs = goal.clone();
        obs[12] += 0.5; // the arm elsewhere, every object in place
        assert_eq!(m.objects_match(&obs, &goal), Some(true));
        let mut obs = goal.clone();
        obs[12] += 0.5; // effector 5 cm off
        assert!(!m.matches(&obs, &goal));
        let mut obs = goal.clone();
        obs[36] += 0.5; // drawer 2.8 cm (×18)
        assert!(m.matches(&obs, &goal));
        obs[36] += 0.5; // 5.6 cm
        assert!(!m.matches(&obs, &goal));
        let ant = Match::for_dataset("antmaze-large-navigate-v0").unwrap();
        assert!(ant.matches(&[0.3, 0.3], &[0.0, 0.0]));
        assert_eq!(ant.objects_match(&[0.3, 0.3], &[0.0, 0.0]), None);
        assert_eq!(ant.missed(&[0.3, 0.3], &[0.0, 0.0]), None);
        assert!(!ant.matches(&[0.4, 0.4], &[0.0, 0.0]));
        assert_eq!(
            Match::for_dataset("pointmaze-medium-stitch-v0"),
            Some(Match::Xy { radius: 1.0 })
        );
        assert!(Match::for_dataset("cube-single-play-v0").is_none());
    }
}

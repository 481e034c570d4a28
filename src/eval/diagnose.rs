//! `gas-etl plan-stats`: how the planner fared in each episode, from `trajectories.parquet` (v2) and
//! `eval.parquet`: whether it reached the final-goal switch (and succeeded from there: then the planner did
//! its part and the policy the rest), how often it was lost (no node within H), whether a subgoal stalled (the
//! same node for 2H decisions or more: the policy could not reach it) and how much of the planned distance a
//! failed episode covered (1 once it switched), how much of the ψ-distance to the goal a failed episode
//! still had left at its end (trajectories.v4), how many subgoal nodes the stall handling took out, and which
//! failed episodes ended with the agent immobile and, in the ant environments, upside down (trajectories.v5).

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use crate::artifact::{self, table};
use crate::eval::{EVAL, EvalError, TRAJECTORIES};
use crate::tdr::quality::median;

/// One decision row of `trajectories.parquet`, as the diagnosis reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecisionRow {
    /// `Some(node)` when aiming at a graph node, None at the goal or the end row.
    pub node: Option<u32>,
    pub goal: bool,
    pub lost: bool,
    /// Planned distance to the goal (NaN when none).
    pub remaining: f64,
    /// The stall handling took a node out at this decision (false in trajectories.v2, which predate it).
    pub blocked: bool,
    /// d(ψ(s), ψ(goal)) (NaN in trajectories before v4).
    pub goal_distance: f64,
    /// The agent's position (observation[0..2]).
    pub xy: [f64; 2],
}

/// An episode's final position (its `end` row).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndRow {
    /// d(ψ(s), ψ(goal)) (NaN before trajectories.v4).
    pub goal_distance: f64,
    pub xy: [f64; 2],
    /// The ant's torso up axis, z component (NaN for other agents and before trajectories.v5).
    pub upright: f64,
}

/// An episode is immobile when its last [`IMMOBILE_STEPS`] positions (the end row's included) spread less
/// than [`IMMOBILE_SPREAD`] along x and along y: the agent stopped for good (in AntMaze a flipped ant, or one
/// stuck, for the last 30 % of a 1,000-step episode).
pub const IMMOBILE_STEPS: usize = 300;
/// See [`IMMOBILE_STEPS`] (maze units; an ant walks about 0.1 per step).
pub const IMMOBILE_SPREAD: f64 = 0.5;

/// What happened in one episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EpisodeDiagnosis {
    pub success: bool,
    /// The planner switched to the true goal.
    pub switched: bool,
    /// Decisions with no node within H, over all decisions aimed at nodes or lost.
    pub lost_fraction: f64,
    /// The same subgoal node for at least 2H consecutive decisions.
    pub stalled: bool,
    /// 1 − (least planned distance) / (first planned distance); 1 after the switch.
    pub progress: f64,
    /// Nodes the stall handling took out of the graph.
    pub taken_out: usize,
    /// The ψ-distance to the goal at the end, over the one at the start (NaN before trajectories.v4).
    pub goal_left: f64,
    /// The ψ-distance to the goal at the end (NaN before trajectories.v4).
    pub end_distance: f64,
    /// The agent did not move over the episode's last [`IMMOBILE_STEPS`] steps.
    pub immobile: bool,
    /// The ant's torso up axis at the end, z component (below 0: upside down; NaN when not recorded).
    pub end_upright: f64,
}

/// Whether the last [`IMMOBILE_STEPS`] positions of `xy` spread less than [`IMMOBILE_SPREAD`] along each
/// axis (false for a shorter episode).
fn immobile(xy: &[[f64; 2]]) -> bool {
    if xy.len() < IMMOBILE_STEPS {
        return false;
    }
    let tail = &xy[xy.len() - IMMOBILE_STEPS..];
    (0..2).all(|k| {
        let (lo, hi) = tail
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p[k]), hi.max(p[k]))
            });
        hi - lo < IMMOBILE_SPREAD
    })
}

/// Diagnose one episode's decisions (its end row excluded) and its `end` row at horizon `h`.
pub fn diagnose_episode(
    rows: &[DecisionRow],
    end: EndRow,
    success: bool,
    h: f64,
) -> EpisodeDiagnosis {
    let end_distance = end.goal_distance;
    let positions: Vec<[f64; 2]> = rows.iter().map(|r| r.xy).chain([end.xy]).collect();
    let switched = rows.iter().any(|r| r.goal);
    let planned = rows.iter().filter(|r| !r.goal).count();
    let lost = rows.iter().filter(|r| r.lost).count();
    let (mut run, mut longest, mut prev) = (0usize, 0usize, None);
    for r in rows {
        if r.node.is_some() && r.node == prev {
            run += 1;
        } else {
            run = usize::from(r.node.is_some());
        }
        longest = longest.max(run);
        prev = r.node;
    }
    let first = rows.iter().map(|r| r.remaining).find(|d| d.is_finite());
    let least = rows
        .iter()
        .map(|r| r.remaining)
        .filter(|d| d.is_finite())
        .fold(f64::INFINITY, f64::min);
    let progress = match first {
        _ if switched => 1.0,
        Some(f) if f > 0.0 => (1.0 - least / f).max(0.0),
        _ => 0.0,
    };
    EpisodeDiagnosis {
        success,
        switched,
        lost_fraction: if planned == 0 {
            0.0
        } else {
            lost as f64 / planned as f64
        },
        stalled: longest as f64 >= 2.0 * h,
        progress,
        taken_out: rows.iter().filter(|r| r.blocked).count(),
        goal_left: match rows.first().map(|r| r.goal_distance) {
            Some(d0) if d0 > 0.0 => end_distance / d0,
            _ => f64::NAN,
        },
        end_distance,
        immobile: immobile(&positions),
        end_upright: end.upright,
    }
}

/// One task's figures.
#[derive(Debug, Clone, Serialize)]
pub struct TaskPlanStats {
    pub task: u32,
    pub episodes: usize,
    pub success: f64,
    /// Episodes that reached the final-goal switch.
    pub switched: f64,
    /// Of those, the ones that succeeded (NaN when none switched).
    pub success_after_switch: f64,
    /// Mean fraction of lost decisions.
    pub lost: f64,
    /// Episodes with a stalled subgoal.
    pub stalled: f64,
    /// Median progress of the failed episodes (NaN when none failed).
    pub failed_progress: f64,
    /// Mean number of nodes the stall handling took out per episode.
    pub taken_out: f64,
    /// Median share of the start's ψ-distance to the goal that the failed episodes had left at their end
    /// (NaN when none failed or before trajectories.v4).
    pub failed_goal_left: f64,
    /// Median ψ-distance to the goal at the end of the failed episodes (NaN likewise).
    pub failed_end_distance: f64,
    /// Share of the failed episodes that ended immobile (NaN when none failed).
    pub failed_immobile: f64,
    /// Share of the failed episodes that ended with the ant upside down (NaN when none failed, or for agents
    /// and trajectories without the torso's orientation).
    pub failed_flipped: f64,
}

/// Per-task figures from per-episode diagnoses.
pub fn task_stats(task: u32, eps: &[EpisodeDiagnosis]) -> TaskPlanStats {
    let n = eps.len().max(1) as f64;
    let frac =
        |f: &dyn Fn(&EpisodeDiagnosis) -> bool| eps.iter().filter(|e| f(e)).count() as f64 / n;
    let switched = eps.iter().filter(|e| e.switched).count();
    TaskPlanStats {
        task,
        episodes: eps.len(),
        success: frac(&|e| e.success),
        switched: frac(&|e| e.switched),
        success_after_switch: if switched == 0 {
            f64::NAN
        } else {
            eps.iter().filter(|e| e.switched && e.success).count() as f64 / switched as f64
        },
        lost: eps.iter().map(|e| e.lost_fraction).sum::<f64>() / n,
        stalled: frac(&|e| e.stalled),
        failed_progress: failed_median(eps, |e| e.progress),
        taken_out: eps.iter().map(|e| e.taken_out as f64).sum::<f64>() / n,
        failed_goal_left: failed_median(eps, |e| e.goal_left),
        failed_end_distance: failed_median(eps, |e| e.end_distance),
        failed_immobile: failed_share(eps, |e| Some(e.immobile)),
        failed_flipped: failed_share(eps, |e| {
            (!e.end_upright.is_nan()).then_some(e.end_upright < 0.0)
        }),
    }
}

/// The share of the failed episodes where `f` holds, over those where it is known (NaN when there is none).
fn failed_share(eps: &[EpisodeDiagnosis], f: impl Fn(&EpisodeDiagnosis) -> Option<bool>) -> f64 {
    let known: Vec<bool> = eps.iter().filter(|e| !e.success).filter_map(f).collect();
    if known.is_empty() {
        f64::NAN
    } else {
        known.iter().filter(|&&b| b).count() as f64 / known.len() as f64
    }
}

/// The median of `f` over the failed episodes where it is known (NaN when there is none).
fn failed_median(eps: &[EpisodeDiagnosis], f: impl Fn(&EpisodeDiagnosis) -> f64) -> f64 {
    median(
        eps.iter()
            .filter(|e| !e.success)
            .map(f)
            .filter(|x| !x.is_nan())
            .collect(),
    )
}

/// The error of a missing or mistyped column of `path`.
fn column_error(path: &Path) -> impl Fn(table::ColumnError) -> EvalError + use<> {
    let p = path.to_path_buf();
    move |e: table::ColumnError| {
        EvalError::Refused(format!(
            "{}: {e}; fix: rerun `gas-etl eval --save-trajectories` (trajectories.v2 and later record the planner's decisions)",
            p.display()
        ))
    }
}

/// Per (task, episode) of `trajectories.parquet` (v2 to v5): its decision rows and its end row.
type Episodes = (
    BTreeMap<(u32, u32), Vec<DecisionRow>>,
    BTreeMap<(u32, u32), EndRow>,
);

fn read_trajectories(traj: &Path) -> Result<Episodes, EvalError> {
    let col = || column_error(traj);
    let (mut tt, mut te, mut aim, mut node, mut lost, mut remaining, mut blocked) = (
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
    );
    let (mut goal_distance, mut x, mut y, mut upright) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for b in artifact::read_batches_parallel(traj, 1 << 16)? {
        table::extend_number(&b, "x", &mut x).map_err(col())?;
        table::extend_number(&b, "y", &mut y).map_err(col())?;
        table::extend_u32(&b, "task", &mut tt).map_err(col())?;
        table::extend_u32(&b, "episode", &mut te).map_err(col())?;
        table::extend_string(&b, "aim", &mut aim).map_err(col())?;
        table::extend_number(&b, "subgoal_node", &mut node).map_err(col())?;
        table::extend_bool(&b, "lost", &mut lost).map_err(col())?;
        table::extend_number(&b, "remaining", &mut remaining).map_err(col())?;
        // columns of later versions, unknown in older files: no stall handling before v3, no distances
        // before v4, no orientation before v5
        let has = |c: &str| b.schema().column_with_name(c).is_some();
        if has("blocked") {
            table::extend_bool(&b, "blocked", &mut blocked).map_err(col())?;
        } else {
            blocked.resize(tt.len(), false);
        }
        if has("goal_distance") {
            table::extend_number(&b, "goal_distance", &mut goal_distance).map_err(col())?;
        } else {
            goal_distance.resize(tt.len(), f64::NAN);
        }
        if has("upright") {
            table::extend_number(&b, "upright", &mut upright).map_err(col())?;
        } else {
            upright.resize(tt.len(), f64::NAN);
        }
    }
    let mut ends: BTreeMap<(u32, u32), EndRow> = BTreeMap::new();
    let mut episodes: BTreeMap<(u32, u32), Vec<DecisionRow>> = BTreeMap::new();
    for i in 0..tt.len() {
        let key = (tt[i], te[i]);
        let (xy, goal_distance) = ([x[i], y[i]], goal_distance[i]);
        if aim[i] == "end" {
            let upright = upright[i];
            ends.insert(
                key,
                EndRow {
                    goal_distance,
                    xy,
                    upright,
                },
            );
            continue;
        }
        episodes.entry(key).or_default().push(DecisionRow {
            node: node[i].is_finite().then_some(node[i] as u32),
            goal: aim[i] == "goal",
            lost: lost[i],
            remaining: remaining[i],
            blocked: blocked[i],
            goal_distance,
            xy,
        });
    }
    Ok((episodes, ends))
}

/// Read an evaluation directory (`eval.parquet` and `trajectories.parquet` v2 to v5) and diagnose every task.
pub fn plan_stats(eval_dir: &Path, h: f64) -> Result<Vec<TaskPlanStats>, EvalError> {
    let results = eval_dir.join(EVAL);
    let traj = eval_dir.join(TRAJECTORIES);
    let refused =
        |path: &Path, msg: String| EvalError::Refused(format!("{}: {msg}", path.display()));
    let col = || column_error(&results);
    let (mut task, mut episode, mut success) = (Vec::new(), Vec::new(), Vec::new());
    for b in artifact::read_batches_parallel(&results, 1 << 16)? {
        table::extend_u32(&b, "task", &mut task).map_err(col())?;
        table::extend_u32(&b, "episode", &mut episode).map_err(col())?;
        table::extend_bool(&b, "success", &mut success).map_err(col())?;
    }
    let won: BTreeMap<(u32, u32), bool> = (0..task.len())
        .map(|i| ((task[i], episode[i]), success[i]))
        .collect();
    let (episodes, ends) = read_trajectories(&traj)?;
    let mut per_task: BTreeMap<u32, Vec<EpisodeDiagnosis>> = BTreeMap::new();
    for (key, rows) in &episodes {
        let s = *won.get(key).ok_or_else(|| {
            refused(
                &traj,
                format!(
                    "task {} episode {} is not in {}; fix: keep the trajectories with the eval.parquet of the same run",
                    key.0,
                    key.1,
                    results.display()
                ),
            )
        })?;
        let end = ends.get(key).copied().unwrap_or(EndRow {
            goal_distance: f64::NAN,
            xy: rows.last().map_or([f64::NAN; 2], |r| r.xy),
            upright: f64::NAN,
        });
        per_task
            .entry(key.0)
            .or_default()
            .push(diagnose_episode(rows, end, s, h));
    }
    Ok(per_task
        .iter()
        .map(|(&t, eps)| task_stats(t, eps))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node(v: u32, remaining: f64) -> DecisionRow {
        DecisionRow {
            node: Some(v),
            goal: false,
            lost: false,
            remaining,
            blocked: false,
            goal_distance: 2.0 * remaining,
            xy: [v as f64, 0.0],
        }
    }

    /// An end row at `goal_distance`, where the last decision row was, orientation unknown.
    fn end(goal_distance: f64) -> EndRow {
        EndRow {
            goal_distance,
            xy: [f64::NAN; 2],
            upright: f64::NAN,
        }
    }

    #[test]
    fn an_episode_that_stalls_short_of_the_goal() {
        // three nodes, then the same node for 16 decisions (2H at H = 8), a lost step, never the switch
        let mut rows = vec![node(1, 40.0), node(2, 35.0), node(3, 30.0)];
        rows.extend((0..16).map(|_| node(4, 30.0)));
        rows.push(DecisionRow {
            node: Some(4),
            goal: false,
            lost: true,
            remaining: f64::NAN,
            blocked: false,
            goal_distance: 60.0,
            xy: [4.0, 0.0],
        });
        let d = diagnose_episode(&rows, end(60.0), false, 8.0);
        assert!(d.stalled && !d.switched && !d.success);
        assert!((d.progress - 0.25).abs() < 1e-12, "{d:?}");
        assert!((d.lost_fraction - 1.0 / 20.0).abs() < 1e-12, "{d:?}");
        assert_eq!(d.taken_out, 0);
        // ψ-distance to the goal 80 at the start, 60 at the end
        assert!((d.goal_left - 0.75).abs() < 1e-12, "{d:?}");
        assert_eq!(d.end_distance, 60.0);
        // the stall handling took node 3 out at the fourth decision
        rows[3].blocked = true;
        assert_eq!(diagnose_episode(&rows, end(60.0), false, 8.0).taken_out, 1);
        // 15 decisions on one node is no stall
        let short: Vec<DecisionRow> = (0..15).map(|_| node(4, 30.0)).collect();
        assert!(!diagnose_episode(&short, end(60.0), false, 8.0).stalled);
        // without recorded distances (trajectories before v4) the figures are unknown, not 0
        let mut old = short.clone();
        old.iter_mut().for_each(|r| r.goal_distance = f64::NAN);
        assert!(
            diagnose_episode(&old, end(f64::NAN), false, 8.0)
                .goal_left
                .is_nan()
        );
    }

    #[test]
    fn task_figures_separate_the_switch_from_the_policy() {
        let goal = DecisionRow {
            node: None,
            goal: true,
            lost: false,
            remaining: f64::NAN,
            blocked: false,
            goal_distance: 5.0,
            xy: [9.0, 9.0],
        };
        let a = diagnose_episode(&[node(1, 10.0), goal], end(0.0), true, 8.0);
        let b = diagnose_episode(&[node(1, 10.0), goal, goal], end(15.0), false, 8.0);
        let mut taken = node(2, 5.0);
        taken.blocked = true;
        let c = diagnose_episode(&[node(1, 10.0), taken], end(5.0), false, 8.0);
        assert_eq!((a.progress, b.progress, c.progress), (1.0, 1.0, 0.5));
        let t = task_stats(3, &[a, b, c]);
        assert_eq!(t.episodes, 3);
        assert!((t.switched - 2.0 / 3.0).abs() < 1e-12);
        assert!((t.success_after_switch - 0.5).abs() < 1e-12);
        assert!((t.failed_progress - 0.75).abs() < 1e-12, "{t:?}");
        assert!((t.taken_out - 1.0 / 3.0).abs() < 1e-12, "{t:?}");
        // failed b and c: 15 / 20 and 5 / 20 of the start's distance left; the success a is left out
        assert!((t.failed_goal_left - 0.5).abs() < 1e-12, "{t:?}");
        assert!((t.failed_end_distance - 10.0).abs() < 1e-12, "{t:?}");
    }

    #[test]
    fn an_agent_that_stops_for_good_is_immobile_and_an_ant_on_its_back_flipped() {
        // 400 decisions walking along x, then 300 standing at x = 400 (a jitter of 0.1)
        let mut rows: Vec<DecisionRow> = (0..400).map(|i| node(i, 30.0)).collect();
        rows.extend((0..300).map(|i| DecisionRow {
            xy: [400.0 + 0.1 * (i % 2) as f64, 0.0],
            ..node(7, 30.0)
        }));
        let on_back = EndRow {
            goal_distance: 60.0,
            xy: [400.0, 0.0],
            upright: -0.9,
        };
        let stopped = diagnose_episode(&rows, on_back, false, 8.0);
        assert!(stopped.immobile && stopped.end_upright < 0.0, "{stopped:?}");
        // still walking over the last 300 steps: not immobile; upright at the end
        let walking: Vec<DecisionRow> = (0..700).map(|i| node(i, 30.0)).collect();
        let upright = EndRow {
            upright: 0.95,
            xy: [700.0, 0.0],
            ..on_back
        };
        let moving = diagnose_episode(&walking, upright, false, 8.0);
        assert!(!moving.immobile && moving.end_upright > 0.0, "{moving:?}");
        // a short episode is never immobile
        assert!(!diagnose_episode(&rows[..200], on_back, false, 8.0).immobile);
        // of the failed episodes half are immobile and half flipped; the success does not count
        let won = diagnose_episode(&walking, upright, true, 8.0);
        let t = task_stats(1, &[stopped, moving, won]);
        assert!((t.failed_immobile - 0.5).abs() < 1e-12, "{t:?}");
        assert!((t.failed_flipped - 0.5).abs() < 1e-12, "{t:?}");
        // without the orientation (PointMaze, trajectories before v5) the flipped share is unknown, not 0
        let unknown = diagnose_episode(&rows, end(60.0), false, 8.0);
        assert!(task_stats(1, &[unknown]).failed_flipped.is_nan());
        assert!(unknown.immobile);
    }

    #[test]
    fn the_ant_s_upright_axis_comes_from_its_quaternion() {
        let mut obs = vec![0.0f32; 29];
        obs[3] = 1.0; // identity: upright
        assert_eq!(
            crate::eval::upright("antmaze-large-navigate-v0", &obs),
            Some(1.0)
        );
        // half a turn about x: upside down
        obs[3] = 0.0;
        obs[4] = 1.0;
        assert_eq!(
            crate::eval::upright("antmaze-large-navigate-v0", &obs),
            Some(-1.0)
        );
        // a quarter turn about y: on its side
        let h = std::f32::consts::FRAC_1_SQRT_2;
        obs[3..7].copy_from_slice(&[h, 0.0, h, 0.0]);
        let side = crate::eval::upright("antmaze-giant-stitch-v0", &obs).unwrap();
        assert!(side.abs() < 1e-6, "{side}");
        // other agents have no torso quaternion there
        assert_eq!(
            crate::eval::upright("pointmaze-medium-navigate-v0", &obs),
            None
        );
        assert_eq!(
            crate::eval::upright("antmaze-medium-navigate-v0", &obs[..5]),
            None
        );
    }
}

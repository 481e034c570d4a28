//! `gas-etl plan-stats`: how the planner fared in each episode, from `trajectories.parquet` (v2) and
//! `eval.parquet`: whether it reached the final-goal switch (and succeeded from there: then the planner did
//! its part and the policy the rest), how often it was lost (no node within H), whether a subgoal stalled (the
//! same node for 2H decisions or more: the policy could not reach it) and how much of the planned distance a
//! failed episode covered, and how many subgoal nodes the stall handling took out.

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
}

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
}

/// Diagnose one episode's decisions (its end row excluded) at horizon `h`.
pub fn diagnose_episode(rows: &[DecisionRow], success: bool, h: f64) -> EpisodeDiagnosis {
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
        failed_progress: median(
            eps.iter()
                .filter(|e| !e.success)
                .map(|e| e.progress)
                .collect(),
        ),
        taken_out: eps.iter().map(|e| e.taken_out as f64).sum::<f64>() / n,
    }
}

/// Read an evaluation directory (`eval.parquet` and `trajectories.parquet` v2 or v3) and diagnose every task.
pub fn plan_stats(eval_dir: &Path, h: f64) -> Result<Vec<TaskPlanStats>, EvalError> {
    let results = eval_dir.join(EVAL);
    let traj = eval_dir.join(TRAJECTORIES);
    let refused =
        |path: &Path, msg: String| EvalError::Refused(format!("{}: {msg}", path.display()));
    let col = |path: &Path| {
        let p = path.to_path_buf();
        move |e: table::ColumnError| {
            EvalError::Refused(format!(
                "{}: {e}; fix: rerun `gas-etl eval --save-trajectories` (trajectories.v2 and later record the planner's decisions)",
                p.display()
            ))
        }
    };
    let (mut task, mut episode, mut success) = (Vec::new(), Vec::new(), Vec::new());
    for b in artifact::read_batches_parallel(&results, 1 << 16)? {
        table::extend_u32(&b, "task", &mut task).map_err(col(&results))?;
        table::extend_u32(&b, "episode", &mut episode).map_err(col(&results))?;
        table::extend_bool(&b, "success", &mut success).map_err(col(&results))?;
    }
    let won: BTreeMap<(u32, u32), bool> = (0..task.len())
        .map(|i| ((task[i], episode[i]), success[i]))
        .collect();
    let (mut tt, mut te, mut aim, mut node, mut lost, mut remaining, mut blocked) = (
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
    );
    for b in artifact::read_batches_parallel(&traj, 1 << 16)? {
        table::extend_u32(&b, "task", &mut tt).map_err(col(&traj))?;
        table::extend_u32(&b, "episode", &mut te).map_err(col(&traj))?;
        table::extend_string(&b, "aim", &mut aim).map_err(col(&traj))?;
        table::extend_number(&b, "subgoal_node", &mut node).map_err(col(&traj))?;
        table::extend_bool(&b, "lost", &mut lost).map_err(col(&traj))?;
        table::extend_number(&b, "remaining", &mut remaining).map_err(col(&traj))?;
        if b.schema().column_with_name("blocked").is_some() {
            table::extend_bool(&b, "blocked", &mut blocked).map_err(col(&traj))?;
        } else {
            // trajectories.v2: written before the stall handling existed
            blocked.resize(tt.len(), false);
        }
    }
    let mut episodes: BTreeMap<(u32, u32), Vec<DecisionRow>> = BTreeMap::new();
    for i in 0..tt.len() {
        if aim[i] == "end" {
            continue;
        }
        episodes
            .entry((tt[i], te[i]))
            .or_default()
            .push(DecisionRow {
                node: node[i].is_finite().then_some(node[i] as u32),
                goal: aim[i] == "goal",
                lost: lost[i],
                remaining: remaining[i],
                blocked: blocked[i],
            });
    }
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
        per_task
            .entry(key.0)
            .or_default()
            .push(diagnose_episode(rows, s, h));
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
        });
        let d = diagnose_episode(&rows, false, 8.0);
        assert!(d.stalled && !d.switched && !d.success);
        assert!((d.progress - 0.25).abs() < 1e-12, "{d:?}");
        assert!((d.lost_fraction - 1.0 / 20.0).abs() < 1e-12, "{d:?}");
        assert_eq!(d.taken_out, 0);
        // the stall handling took node 3 out at the fourth decision
        rows[3].blocked = true;
        assert_eq!(diagnose_episode(&rows, false, 8.0).taken_out, 1);
        // 15 decisions on one node is no stall
        let short: Vec<DecisionRow> = (0..15).map(|_| node(4, 30.0)).collect();
        assert!(!diagnose_episode(&short, false, 8.0).stalled);
    }

    #[test]
    fn task_figures_separate_the_switch_from_the_policy() {
        let goal = DecisionRow {
            node: None,
            goal: true,
            lost: false,
            remaining: f64::NAN,
            blocked: false,
        };
        let a = diagnose_episode(&[node(1, 10.0), goal], true, 8.0);
        let b = diagnose_episode(&[node(1, 10.0), goal, goal], false, 8.0);
        let mut taken = node(2, 5.0);
        taken.blocked = true;
        let c = diagnose_episode(&[node(1, 10.0), taken], false, 8.0);
        assert_eq!((a.progress, b.progress, c.progress), (1.0, 1.0, 0.5));
        let t = task_stats(3, &[a, b, c]);
        assert_eq!(t.episodes, 3);
        assert!((t.switched - 2.0 / 3.0).abs() < 1e-12);
        assert!((t.success_after_switch - 0.5).abs() < 1e-12);
        assert!((t.failed_progress - 0.75).abs() < 1e-12, "{t:?}");
        assert!((t.taken_out - 1.0 / 3.0).abs() < 1e-12, "{t:?}");
    }
}

//! Per-step subgoal selection over a loaded graph (docs/method.md, Planner).
//!
//! Every environment step, with h = ψ(obs): candidates are the nodes with a path to the goal and d(h, v) ≤ H;
//! pick v* = argmin d(h, v) + dist(v → g) and take its path. With no candidate the previous path is kept (the
//! first step of an episode takes the nearest node). The subgoal is the furthest node on the path within H of
//! h (else the path's first node). When the chosen path has at most `final_goal_nodes` nodes the planner
//! switches, for the rest of the episode, to the true goal ψ(g).
//!
//! Stall handling (off by default, not in the paper): when one node has been the subgoal for more than
//! `stall_decisions` decisions in a row, the policy cannot reach it from here (typically an edge that ψ drew
//! through a wall), so the node is taken out of the graph for the rest of the episode and the paths are
//! recomputed around it. If that would cut the goal off, the node stays and its count starts again. With
//! [`StallCount::Total`] a node's decisions are counted over the whole episode instead, so an agent that swings
//! between a few subgoals it cannot reach, none of them held for long, is caught as well.
//!
//! Goal attempts (off by default, not in the paper; they need the stall handling): when the node that stalls is
//! the last one of the path, the one the goal hangs on, the planner first aims at the true goal ψ(g) for
//! `goal_attempt_decisions` decisions, then takes the node out as above. Unlike the final-goal switch the attempt
//! ends, so a policy that stalls at the goal is moved on, while a goal that no graph node matches closely (an
//! object's exact place) is still aimed at.

use std::collections::HashMap;

use crate::graph::edges::{GoalPaths, Graph, GraphError};
use crate::graph::embeddings::dist;
use crate::graph::index::{Grid, Projection};

/// What the actor should aim at this step.
#[derive(Debug, Clone, PartialEq)]
pub enum Target {
    /// A graph node's ψ.
    Node(u32),
    /// The episode's goal ψ.
    Goal,
}

/// How the stall handling counts the decisions a node has been the subgoal for (`stall_count` of [eval]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StallCount {
    /// In a row: the count starts again whenever another target is chosen.
    #[default]
    Consecutive,
    /// In all, over the episode: a node that keeps coming back as the subgoal stalls too.
    Total,
}

impl StallCount {
    pub fn is_consecutive(&self) -> bool {
        *self == Self::Consecutive
    }
}

impl std::str::FromStr for StallCount {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "consecutive" => Ok(Self::Consecutive),
            "total" => Ok(Self::Total),
            other => Err(format!(
                "`{other}` is not a stall count: use consecutive or total"
            )),
        }
    }
}

/// Planner settings.
#[derive(Debug, Clone, Copy)]
pub struct PlannerConfig {
    /// H_TD.
    pub way_steps: f64,
    /// Switch to the true goal when the chosen path has at most this many nodes (2; kitchen 1).
    pub final_goal_nodes: usize,
    /// Take a node out of the graph, for the rest of the episode, once it has been the subgoal for more than
    /// this many decisions in a row (0: never, as in the paper).
    pub stall_decisions: usize,
    /// Aim at the true goal for this many decisions before a stalled last node of the path is taken out
    /// (0: never; needs `stall_decisions`).
    pub goal_attempt_decisions: usize,
    /// Whether `stall_decisions` counts a node's decisions in a row or over the episode.
    pub stall_count: StallCount,
}

/// A graph prepared for planning: the graph plus a radius-H index over its nodes.
pub struct Planner<'g> {
    pub graph: &'g Graph,
    pub cfg: PlannerConfig,
    grid: Grid,
}

impl<'g> Planner<'g> {
    pub fn new(graph: &'g Graph, cfg: PlannerConfig) -> Self {
        let nodes = &graph.nodes;
        let mut grid = Grid::new(Projection::principal(&nodes.psi, nodes.dim), cfg.way_steps);
        for v in 0..nodes.len() {
            grid.insert(nodes.row(v));
        }
        Self { graph, cfg, grid }
    }

    /// Start an episode towards `goal` (its ψ): goal insertion + Dijkstra once.
    pub fn episode(&self, goal: &[f32]) -> Result<EpisodePlan<'_, 'g>, GraphError> {
        let paths = self.graph.goal_paths(goal, self.cfg.way_steps)?;
        Ok(EpisodePlan {
            planner: self,
            paths,
            goal: goal.to_vec(),
            path: Vec::new(),
            switched: false,
            last: Decision::default(),
            held: None,
            totals: HashMap::new(),
            blocked: Vec::new(),
            attempt: None,
            attempts: 0,
        })
    }
}

/// The planning state of one episode.
pub struct EpisodePlan<'p, 'g> {
    planner: &'p Planner<'g>,
    pub paths: GoalPaths,
    goal: Vec<f32>,
    path: Vec<u32>,
    switched: bool,
    last: Decision,
    /// The current subgoal node and for how many decisions in a row it has been the subgoal.
    held: Option<(u32, usize)>,
    /// Per node, the decisions it has been the subgoal for in this episode ([`StallCount::Total`] only).
    totals: HashMap<u32, usize>,
    /// Nodes taken out of the graph for this episode (stall handling).
    blocked: Vec<u32>,
    /// A goal attempt under way: the stalled last node and the attempt's decisions still to come.
    attempt: Option<(u32, usize)>,
    /// Goal attempts started in this episode.
    attempts: usize,
}

/// How the last decision was made, for the planner's diagnosis.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Decision {
    /// No node with a path to the goal lay within H: the previous path was kept (or, at the first step, the
    /// nearest node taken).
    pub lost: bool,
    /// The planned distance to the goal, d(h, v*) + dist(v* → g), when a node within H was chosen.
    pub remaining: Option<f64>,
    /// A stalled subgoal was taken out of the graph at this decision (and the paths recomputed).
    pub blocked: bool,
    /// This decision aims at the goal as part of a goal attempt.
    pub attempt: bool,
}

impl EpisodePlan<'_, '_> {
    /// The current path (node ids, the goal excluded).
    pub fn path(&self) -> &[u32] {
        &self.path
    }

    /// Whether the planner has switched to the true goal.
    pub fn switched(&self) -> bool {
        self.switched
    }

    /// How the last [`EpisodePlan::step`] decided.
    pub fn last_decision(&self) -> Decision {
        self.last
    }

    /// The nodes taken out of the graph so far in this episode (stall handling), in the order they stalled.
    pub fn blocked(&self) -> &[u32] {
        &self.blocked
    }

    /// Goal attempts started so far in this episode.
    pub fn attempts(&self) -> usize {
        self.attempts
    }

    /// One decision for the state embedding `h`.
    pub fn step(&mut self, h: &[f32]) -> Target {
        if let Some((v, left)) = self.attempt {
            if left > 0 {
                self.attempt = Some((v, left - 1));
                return self.attempt_decision();
            }
            // the attempt is over: the node goes, as a stalled node does
            self.attempt = None;
            self.last = Decision::default();
            return self.take_out(v, h);
        }
        let t = self.choose(h);
        let limit = self.planner.cfg.stall_decisions;
        let Target::Node(v) = t else {
            self.held = None;
            return t;
        };
        let in_a_row = match self.held {
            Some((u, n)) if u == v => n + 1,
            _ => 1,
        };
        self.held = Some((v, in_a_row));
        let count = match self.planner.cfg.stall_count {
            StallCount::Consecutive => in_a_row,
            StallCount::Total if limit == 0 => in_a_row,
            StallCount::Total => {
                let n = self.totals.entry(v).or_insert(0);
                *n += 1;
                *n
            }
        };
        if limit == 0 || count <= limit {
            return t;
        }
        let tries = self.planner.cfg.goal_attempt_decisions;
        if tries > 0 && self.path.last() == Some(&v) {
            self.attempt = Some((v, tries - 1));
            self.attempts += 1;
            self.held = None;
            return self.attempt_decision();
        }
        self.take_out(v, h)
    }

    /// One decision of a goal attempt: aim at the goal itself.
    fn attempt_decision(&mut self) -> Target {
        self.last = Decision {
            attempt: true,
            ..Decision::default()
        };
        Target::Goal
    }

    /// Take the stalled node `v` out and plan again from `h`; if the goal needs `v`, keep it and count again.
    fn take_out(&mut self, v: u32, h: &[f32]) -> Target {
        self.blocked.push(v);
        match self.planner.graph.goal_paths_without(
            &self.paths,
            &self.goal,
            self.planner.cfg.way_steps,
            &self.blocked,
        ) {
            Ok(paths) => {
                self.paths = paths;
                self.path.clear();
                self.held = None;
                let t = self.step(h);
                self.last.blocked = true;
                t
            }
            Err(_) => {
                // the goal needs v: keep it and count again
                self.blocked.pop();
                self.held = Some((v, 1));
                if let Some(n) = self.totals.get_mut(&v) {
                    *n = 1;
                }
                Target::Node(v)
            }
        }
    }

    fn choose(&mut self, h: &[f32]) -> Target {
        if self.switched {
            self.last = Decision::default();
            return Target::Goal;
        }
        let p = self.planner;
        let nodes = &p.graph.nodes;
        let hd = p.cfg.way_steps;
        let mut best: Option<(f64, u32)> = None;
        p.grid.candidates(h, |v| {
            let dv = self.paths.dist[v as usize];
            if !dv.is_finite() {
                return;
            }
            let d = dist(h, nodes.row(v as usize));
            if d <= hd {
                let score = d + dv;
                if best.is_none_or(|(s, b)| score < s || (score == s && v < b)) {
                    best = Some((score, v));
                }
            }
        });
        self.last = Decision {
            lost: best.is_none(),
            remaining: best.map(|b| b.0),
            blocked: false,
            attempt: false,
        };
        match best {
            Some((_, v)) => self.path = self.paths.path(v).unwrap_or_default(),
            None if self.path.is_empty() => {
                // first step with nothing within H: the nearest reachable node
                let nearest = (0..nodes.len())
                    .filter(|&v| self.paths.dist[v].is_finite())
                    .map(|v| (dist(h, nodes.row(v)), v as u32))
                    .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                if let Some((_, v)) = nearest {
                    self.path = self.paths.path(v).unwrap_or_default();
                }
            }
            None => {}
        }
        if self.path.len() <= p.cfg.final_goal_nodes {
            self.switched = true;
            return Target::Goal;
        }
        // furthest node on the path within H of h, else the path's first node
        let sub = self
            .path
            .iter()
            .rev()
            .find(|&&v| dist(h, nodes.row(v as usize)) <= hd)
            .copied()
            .unwrap_or(self.path[0]);
        Target::Node(sub)
    }

    /// ψ of a target.
    pub fn target_psi<'a>(&'a self, t: &Target) -> &'a [f32] {
        match t {
            Target::Node(v) => self.planner.graph.nodes.row(*v as usize),
            Target::Goal => &self.goal,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::edges::{Nodes, build_edges};

    fn line_graph(n: usize) -> Graph {
        let psi: Vec<f32> = (0..n).flat_map(|i| [i as f32 * 2.0, 0.0]).collect();
        let nodes = Nodes { psi, dim: 2 };
        let edges = build_edges(&nodes, 2.5);
        Graph::from_edges(nodes, &edges)
    }

    #[test]
    fn walks_the_path_then_switches_to_the_goal() {
        let g = line_graph(10); // nodes at x = 0, 2, …, 18
        let planner = Planner::new(
            &g,
            PlannerConfig {
                way_steps: 2.5,
                final_goal_nodes: 2,
                stall_decisions: 0,
                goal_attempt_decisions: 0,
                stall_count: Default::default(),
            },
        );
        let mut ep = planner.episode(&[18.5, 0.0]).unwrap();
        // at x = 0.1: candidates 0 (d 0.1) and 1 (d 1.9); both lead along the line; subgoal = furthest within H
        let t = ep.step(&[0.1, 0.0]);
        assert_eq!(t, Target::Node(1));
        // node 1 (1.9 away, 16.5 to go) beats node 0 (0.1 + 18.5)
        let d = ep.last_decision();
        assert!(!d.lost);
        assert!((d.remaining.unwrap() - 18.4).abs() < 1e-5, "{d:?}");
        assert_eq!(ep.path().last(), Some(&9));
        // near the end the path is short: sticky switch to the goal
        assert_eq!(ep.step(&[17.0, 0.0]), Target::Goal);
        assert!(ep.switched());
        assert_eq!(ep.step(&[0.0, 0.0]), Target::Goal);
    }

    #[test]
    fn far_from_every_node_takes_the_nearest_then_keeps_the_path() {
        let g = line_graph(10);
        let planner = Planner::new(
            &g,
            PlannerConfig {
                way_steps: 2.5,
                final_goal_nodes: 2,
                stall_decisions: 0,
                goal_attempt_decisions: 0,
                stall_count: Default::default(),
            },
        );
        let mut ep = planner.episode(&[18.0, 0.0]).unwrap();
        let t = ep.step(&[4.0, 10.0]); // nothing within H: nearest node is 2
        assert_eq!(ep.path()[0], 2);
        assert_eq!(
            ep.last_decision(),
            Decision {
                lost: true,
                remaining: None,
                blocked: false,
                attempt: false,
            }
        );
        assert_eq!(t, Target::Node(2));
        let kept = ep.path().to_vec();
        ep.step(&[4.0, 20.0]); // still nothing within H: keep the previous path
        assert_eq!(ep.path(), &kept[..]);
    }

    fn detour_graph() -> Graph {
        // two routes from node 0 to node 2: the short one through 1, a longer one through 3 and 4
        let psi = vec![0.0, 0.0, 2.0, 0.0, 4.0, 0.0, 1.0, 2.0, 3.0, 2.0];
        let e = |src, dst, weight| crate::graph::edges::Edge {
            src,
            dst,
            weight,
            bridge: false,
        };
        Graph::from_edges(
            Nodes { psi, dim: 2 },
            &[
                e(0, 1, 2.0),
                e(1, 2, 2.0),
                e(0, 3, 2.3),
                e(3, 4, 2.0),
                e(4, 2, 2.3),
            ],
        )
    }

    /// The detour tests' planner: a stall after 3 decisions, counted as `count` says.
    fn detour_cfg(count: StallCount) -> PlannerConfig {
        PlannerConfig {
            way_steps: 2.5,
            final_goal_nodes: 1,
            stall_decisions: 3,
            goal_attempt_decisions: 0,
            stall_count: count,
        }
    }

    #[test]
    fn a_stalled_subgoal_is_taken_out_and_the_path_goes_around() {
        let g = detour_graph();
        let cfg = detour_cfg(StallCount::Consecutive);
        let planner = Planner::new(&g, cfg);
        let mut ep = planner.episode(&[5.0, 0.0]).unwrap();
        let h = [0.1, 0.0]; // the agent never moves
        for _ in 0..3 {
            assert_eq!(ep.step(&h), Target::Node(1));
            assert!(!ep.last_decision().blocked);
        }
        // the fourth decision on node 1 takes it out: the detour through 3 and 4
        assert_eq!(ep.step(&h), Target::Node(3));
        assert!(ep.last_decision().blocked);
        assert_eq!(ep.blocked(), &[1]);
        assert_eq!(ep.path(), &[3, 4, 2]);
        // a subgoal that keeps changing never stalls
        let planner = Planner::new(&g, cfg);
        let mut ep = planner.episode(&[5.0, 0.0]).unwrap();
        for i in 0..20 {
            let h = if i % 2 == 0 { [0.1, 0.0] } else { [0.1, 2.0] };
            ep.step(&h);
        }
        assert!(ep.blocked().is_empty());
        // off (0): the planner of the paper holds node 1 for ever
        let planner = Planner::new(
            &g,
            PlannerConfig {
                stall_decisions: 0,
                goal_attempt_decisions: 0,
                stall_count: Default::default(),
                ..cfg
            },
        );
        let mut ep = planner.episode(&[5.0, 0.0]).unwrap();
        for _ in 0..50 {
            assert_eq!(ep.step(&h), Target::Node(1));
        }
        assert!(ep.blocked().is_empty());
    }

    #[test]
    fn counted_over_the_episode_a_subgoal_that_keeps_coming_back_stalls() {
        let g = detour_graph();
        let cfg = detour_cfg(StallCount::Total);
        let planner = Planner::new(&g, cfg);
        let mut ep = planner.episode(&[5.0, 0.0]).unwrap();
        let mut on_node_1 = 0;
        for i in 0..20 {
            // the agent swings between two places and the subgoal with it, as in the test above
            let h = if i % 2 == 0 { [0.1, 0.0] } else { [0.1, 2.0] };
            let t = ep.step(&h);
            if ep.blocked().is_empty() && t == Target::Node(1) {
                on_node_1 += 1;
            }
        }
        // node 1 came back every other decision, never held for long; its fourth decision took it out
        assert_eq!(on_node_1, 3);
        assert_eq!(ep.blocked().first(), Some(&1));
    }

    #[test]
    fn a_stalled_last_node_gets_a_goal_attempt_before_it_goes() {
        let g = line_graph(10); // nodes at x = 0, 2, …, 18; the goal at 18.4 hangs on nodes 8 and 9
        let cfg = PlannerConfig {
            way_steps: 2.5,
            final_goal_nodes: 0,
            stall_decisions: 2,
            goal_attempt_decisions: 3,
            stall_count: Default::default(),
        };
        let planner = Planner::new(&g, cfg);
        let mut ep = planner.episode(&[18.4, 0.0]).unwrap();
        let h = [17.0, 0.0]; // the agent never moves
        for _ in 0..2 {
            assert_eq!(ep.step(&h), Target::Node(9));
        }
        // the third decision on node 9 stalls it; it is the path's last node, so the goal is tried first
        for _ in 0..3 {
            assert_eq!(ep.step(&h), Target::Goal);
            assert!(ep.last_decision().attempt);
        }
        assert_eq!(ep.attempts(), 1);
        assert!(ep.blocked().is_empty());
        // then node 9 goes and the path ends on node 8 instead
        assert_eq!(ep.step(&h), Target::Node(8));
        assert!(ep.last_decision().blocked);
        assert!(!ep.last_decision().attempt);
        assert_eq!(ep.blocked(), &[9]);
        // that was node 8's first decision; at its third it stalls and gets its own attempt, then goes too (the
        // goal is linked again, to node 7: within 1.2 times its nearest node's distance)
        assert_eq!(ep.step(&h), Target::Node(8));
        for _ in 0..3 {
            assert_eq!(ep.step(&h), Target::Goal);
        }
        assert_eq!(ep.attempts(), 2);
        assert_eq!(ep.step(&h), Target::Node(7));
        assert!(!ep.last_decision().attempt);
        assert_eq!(ep.blocked(), &[9, 8]);
        // a stalled node that is not the path's last is taken out at once, as without attempts
        let planner = Planner::new(&g, cfg);
        let mut ep = planner.episode(&[18.4, 0.0]).unwrap();
        let far = [1.0, 0.0]; // subgoal node 1, far from the goal
        for _ in 0..2 {
            assert_eq!(ep.step(&far), Target::Node(1));
        }
        assert_ne!(ep.step(&far), Target::Goal);
        assert_eq!(ep.blocked(), &[1]);
        assert_eq!(ep.attempts(), 0);
        // a node the goal needs stays after its attempt and counts again
        let one = Graph::from_edges(
            Nodes {
                psi: vec![0.0, 0.0],
                dim: 2,
            },
            &[],
        );
        let planner = Planner::new(&one, cfg);
        let mut ep = planner.episode(&[0.5, 0.0]).unwrap();
        let h = [3.0, 0.0];
        for round in 1..=2 {
            for _ in 0..2 {
                assert_eq!(ep.step(&h), Target::Node(0));
            }
            for _ in 0..3 {
                assert_eq!(ep.step(&h), Target::Goal);
            }
            assert_eq!(ep.attempts(), round);
        }
        assert!(ep.blocked().is_empty());
    }

    #[test]
    fn a_node_the_goal_needs_is_kept() {
        let g = Graph::from_edges(
            Nodes {
                psi: vec![0.0, 0.0],
                dim: 2,
            },
            &[],
        );
        let planner = Planner::new(
            &g,
            PlannerConfig {
                way_steps: 1.0,
                final_goal_nodes: 0,
                stall_decisions: 2,
                goal_attempt_decisions: 0,
                stall_count: Default::default(),
            },
        );
        let mut ep = planner.episode(&[0.5, 0.0]).unwrap();
        for _ in 0..7 {
            assert_eq!(ep.step(&[3.0, 0.0]), Target::Node(0));
            assert!(!ep.last_decision().blocked);
        }
        assert!(ep.blocked().is_empty());
    }
}

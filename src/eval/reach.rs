//! `gas-etl reach`: can the graph take each evaluation task's start to its goal? For every task the
//! environment's own start and goal observations (one reset, one seed) are embedded and placed on the graph:
//! how far each lies from its nearest node, whether the two nodes share a component of the near edges alone
//! (without the bridges the connectivity repair added), and the path the planner would take at the start,
//! with its length, its longest hop, the bridges it crosses, and whether it is already so short that the
//! planner aims at the goal itself from the first step. A hop much longer than H, or a bridge, is a
//! stretch the low-level policy never saw in one piece in the data.

use std::collections::HashSet;
use std::path::Path;

use indicatif::ProgressBar;
use petgraph::unionfind::UnionFind;
use serde::Serialize;

use crate::eval::env::Bridge;
use crate::eval::plan::{Planner, PlannerConfig, Target};
use crate::eval::{EvalError, EvalRun};
use crate::graph::edges::{self, Graph};
use crate::graph::embeddings::dist;
use crate::tdr::TdrModel;

/// The graph's shape: the near edges' components and the bridges that join them.
#[derive(Debug, Clone, Serialize)]
pub struct GraphShape {
    pub nodes: usize,
    pub edges: usize,
    /// Edges added by the connectivity repair.
    pub bridges: usize,
    /// Components of the near edges alone.
    pub near_components: usize,
    /// Nodes in the largest of them.
    pub largest_component: usize,
}

/// One task's start and goal on the graph.
#[derive(Debug, Clone, Serialize)]
pub struct TaskReach {
    pub task: usize,
    /// ψ-distance from the start to the goal.
    pub start_to_goal: f64,
    pub start_node: u32,
    /// ψ-distance from the start to its nearest node.
    pub start_gap: f64,
    pub goal_node: u32,
    /// ψ-distance from the goal to its nearest node.
    pub goal_gap: f64,
    /// The two nodes are joined by near edges alone (no bridge needed).
    pub near_reachable: bool,
    /// Nodes on the planner's first path.
    pub path_nodes: usize,
    /// That path is already short enough (`final_goal_nodes`) for the planner to aim at the goal itself from
    /// the first step: no graph subgoal is used.
    pub switched_at_start: bool,
    /// Its length in ψ: from the start to the path's first node, then along the path to the goal.
    pub path_length: f64,
    /// The longest hop along the path (ψ-distance between consecutive nodes, and last node to the goal).
    pub longest_hop: f64,
    /// Bridges on the path.
    pub path_bridges: usize,
}

/// The shape of `graph` given its bridge edges.
pub fn graph_shape(graph: &Graph, bridges: &[(u32, u32)]) -> (GraphShape, Vec<u32>) {
    let k = graph.nodes.len();
    let is_bridge: HashSet<(u32, u32)> = bridges.iter().copied().collect();
    let mut uf = UnionFind::<u32>::new(k);
    let mut edges = 0;
    for (a, b, _) in graph.edges() {
        edges += 1;
        if !is_bridge.contains(&(a.min(b), a.max(b))) {
            uf.union(a, b);
        }
    }
    let labels = uf.into_labeling();
    let mut sizes = std::collections::HashMap::<u32, usize>::new();
    for &l in &labels {
        *sizes.entry(l).or_default() += 1;
    }
    (
        GraphShape {
            nodes: k,
            edges,
            bridges: bridges.len(),
            near_components: sizes.len(),
            largest_component: sizes.values().copied().max().unwrap_or(0),
        },
        labels,
    )
}

/// Place one start and goal (their ψ) on the graph, as the planner sees them at an episode's first step.
pub fn place(
    planner: &Planner<'_>,
    labels: &[u32],
    bridges: &HashSet<(u32, u32)>,
    task: usize,
    h: &[f32],
    goal: &[f32],
) -> Result<TaskReach, EvalError> {
    let nodes = &planner.graph.nodes;
    let nearest = |x: &[f32]| {
        (0..nodes.len())
            .map(|v| (dist(x, nodes.row(v)), v as u32))
            .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)))
            .unwrap_or((f64::NAN, 0))
    };
    let (start_gap, start_node) = nearest(h);
    let (goal_gap, goal_node) = nearest(goal);
    let mut ep = planner.episode(goal)?;
    let switched = ep.step(h) == Target::Goal;
    let path: Vec<u32> = ep.path().to_vec();
    let (mut length, mut longest, mut crossed) = (dist(h, goal), 0.0f64, 0usize);
    if let Some(&first) = path.first() {
        length = dist(h, nodes.row(first as usize)) + ep.paths.dist[first as usize];
        for w in path.windows(2) {
            longest = longest.max(dist(nodes.row(w[0] as usize), nodes.row(w[1] as usize)));
            crossed += bridges.contains(&(w[0].min(w[1]), w[0].max(w[1]))) as usize;
        }
        let last = *path.last().expect("a non-empty path");
        longest = longest.max(dist(nodes.row(last as usize), goal));
    }
    Ok(TaskReach {
        task,
        start_to_goal: dist(h, goal),
        start_node,
        start_gap,
        goal_node,
        goal_gap,
        near_reachable: labels.get(start_node as usize) == labels.get(goal_node as usize),
        path_nodes: path.len(),
        switched_at_start: switched,
        path_length: length,
        longest_hop: longest,
        path_bridges: crossed,
    })
}

/// Reset the environment once per task (episode seed `seed`) and place each start and goal on the graph.
pub fn reach(
    tdr_dir: &Path,
    graph_dir: &Path,
    env: &str,
    tasks: &[usize],
    seed: u64,
    planner_cfg: PlannerConfig,
    run: &EvalRun,
) -> Result<(GraphShape, Vec<TaskReach>), EvalError> {
    let model = TdrModel::load(tdr_dir)?;
    edges::check_built_with(graph_dir, &model.weights_sha256, tdr_dir)?;
    let graph = Graph::load(graph_dir)?;
    let bridges = edges::read_bridges(graph_dir)?;
    let (shape, labels) = graph_shape(&graph, &bridges);
    let bridge_set: HashSet<(u32, u32)> = bridges.into_iter().collect();
    let planner = Planner::new(&graph, planner_cfg);
    let mut bridge = Bridge::start(&run.python, &run.script, env, run.knobs.timeout)
        .map_err(EvalError::StartEnv)?;
    if bridge.info.obs_dim != model.config.obs_dim {
        return Err(EvalError::Refused(format!(
            "{}: ψ takes observations of width {}, {env} has {}; fix: use the environment of the training dataset",
            tdr_dir.display(),
            model.config.obs_dim,
            bridge.info.obs_dim
        )));
    }
    let mut out = Vec::with_capacity(tasks.len());
    for &task in tasks {
        let r = bridge.reset(task, seed).map_err(|source| EvalError::Env {
            task,
            episode: 0,
            source,
        })?;
        let psi = model.embed_rows(&[r.obs, r.goal].concat(), &ProgressBar::hidden());
        let k = model.config.params.out_dim;
        out.push(place(
            &planner,
            &labels,
            &bridge_set,
            task,
            &psi[..k],
            &psi[k..],
        )?);
    }
    Ok((shape, out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::edges::{Edge, Nodes, build_edges};

    /// Two lines of nodes (x = 0, 2, …, 8 at y = 0 and y = 20) joined by one bridge between their ends.
    fn two_lines() -> (Graph, Vec<(u32, u32)>) {
        let psi: Vec<f32> = (0..10)
            .flat_map(|i| [(i % 5) as f32 * 2.0, if i < 5 { 0.0 } else { 20.0 }])
            .collect();
        let nodes = Nodes { psi, dim: 2 };
        let mut edges: Vec<Edge> = build_edges(&nodes, 2.5)
            .into_iter()
            .filter(|e| !e.bridge)
            .collect();
        edges.push(Edge {
            src: 4,
            dst: 9,
            weight: 20.0,
            bridge: true,
        });
        (Graph::from_edges(nodes, &edges), vec![(4, 9)])
    }

    #[test]
    fn shape_counts_near_components_and_bridges() {
        let (g, bridges) = two_lines();
        let (shape, labels) = graph_shape(&g, &bridges);
        assert_eq!((shape.nodes, shape.edges, shape.bridges), (10, 9, 1));
        assert_eq!((shape.near_components, shape.largest_component), (2, 5));
        assert_eq!(labels[0], labels[4]);
        assert_ne!(labels[0], labels[5]);
    }

    #[test]
    fn a_goal_across_the_bridge_is_reachable_only_through_it() {
        let (g, bridges) = two_lines();
        let (_, labels) = graph_shape(&g, &bridges);
        let set: HashSet<(u32, u32)> = bridges.into_iter().collect();
        let planner = Planner::new(
            &g,
            PlannerConfig {
                way_steps: 2.5,
                final_goal_nodes: 1,
                stall_decisions: 0,
                goal_attempt_decisions: 0,
                stall_count: Default::default(),
            },
        );
        // start near node 0, goal near node 5 (x 0, y 20): the best path starts at node 1 (1.9 away), runs to
        // node 4, over the bridge to 9, back to node 6 and into the goal (√4.25 from node 6)
        let r = place(&planner, &labels, &set, 1, &[0.1, 0.0], &[0.0, 20.5]).unwrap();
        assert_eq!((r.start_node, r.goal_node), (0, 5));
        assert!(!r.near_reachable);
        assert_eq!(r.path_bridges, 1);
        assert_eq!(r.path_nodes, 8, "{r:?}");
        assert!(!r.switched_at_start);
        assert!((r.longest_hop - 20.0).abs() < 1e-6, "{r:?}");
        let expect = 1.9 + 6.0 + 20.0 + 6.0 + 4.25f64.sqrt();
        assert!((r.path_length - expect).abs() < 1e-5, "{r:?}");
        // a goal on the start's own line needs no bridge
        let r = place(&planner, &labels, &set, 2, &[0.1, 0.0], &[8.0, 0.5]).unwrap();
        assert!(r.near_reachable);
        assert_eq!(r.path_bridges, 0);
        assert!(r.longest_hop <= 2.5 + 1e-9, "{r:?}");
        // a goal one node away: the path is short enough to aim at the goal from the first step
        let r = place(&planner, &labels, &set, 3, &[0.1, 0.0], &[2.0, 0.5]).unwrap();
        assert!(r.switched_at_start, "{r:?}");
        assert!(r.path_nodes <= 1, "{r:?}");
    }
}

//! Planner decision latency (the execution rules of docs/method.md, Planner) at ≈5k graph nodes: the graph of 1M real
//! pointmaze-giant-stitch states under the synthetic 32-d ψ with H = 3, queried along real trajectories.
//! `cargo bench --bench plan_latency` (reads the whole dataset from `GAS_DATASETS` or `datasets/`).

mod support;

use std::path::Path;
use std::time::Instant;

use gas_etl::eval::plan::{Planner, PlannerConfig, Target};
use gas_etl::graph::{cluster, edges, synth};
use gas_etl::ingest;

fn main() {
    let Some(data) = support::dataset(
        "pointmaze-giant-stitch-v0.npz",
        "pointmaze-medium-stitch-100ep.npz",
    ) else {
        return;
    };
    let work = tempfile::tempdir().unwrap();
    let dir = work.path();
    let cfg = ingest::IngestParams::default().check().unwrap();
    ingest::ingest(&data, dir, &cfg, false, &indicatif::ProgressBar::hidden()).unwrap();
    let e = synth::embed(&dir.join(ingest::TABLE), &synth::SynthConfig::default()).unwrap();
    for h in [8.0, 3.0, 1.5] {
        let rows: Vec<usize> = (0..e.len()).collect();
        let a = cluster::leader(&e, &rows, h / 2.0);
        let (nodes, _) = cluster::tables(&e, &rows, &a, None, Path::new("bench")).unwrap();
        let mut psi = Vec::new();
        gas_etl::artifact::table::extend_f32_list(&nodes, "psi", &mut psi).unwrap();
        let nodes = edges::Nodes { psi, dim: e.dim };
        let edges = edges::build_edges(&nodes, h);
        let g = edges::Graph::from_edges(nodes, &edges);
        let planner = Planner::new(
            &g,
            PlannerConfig {
                way_steps: h,
                final_goal_nodes: 2,
                stall_decisions: 0,
                goal_attempt_decisions: 0,
                stall_count: Default::default(),
            },
        );
        // 20 episodes: goal = last state of trajectory k, queries = the 200 states of trajectory k + 2500 (k + half
        // the trajectories of a smaller file)
        let trajectories = e.len() / 200;
        let later = 2500.min(trajectories / 2);
        let episodes = 20.min(trajectories - later);
        let mut decisions = 0usize;
        let mut secs = 0.0;
        let mut goal_setup = 0.0;
        for k in 0..episodes {
            let goal = e.row(k * 200 + 199).to_vec();
            let t0 = Instant::now();
            let mut ep = planner.episode(&goal).unwrap();
            goal_setup += t0.elapsed().as_secs_f64();
            let t1 = Instant::now();
            for i in 0..200 {
                let t = ep.step(e.row((k + later) * 200 + i));
                std::hint::black_box(ep.target_psi(&t));
                if t == Target::Goal {
                    break;
                }
                decisions += 1;
            }
            secs += t1.elapsed().as_secs_f64();
        }
        println!(
            "H = {h:<4} {:>6} nodes {:>7} edges: {:>7.2} µs per decision ({decisions} decisions), goal insertion + Dijkstra {:>7.2} ms per episode",
            g.nodes.len(),
            edges.len(),
            secs / decisions.max(1) as f64 * 1e6,
            goal_setup / episodes as f64 * 1e3
        );
    }
}

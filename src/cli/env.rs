//! The environment side: `eval` in the real OGBench environment and `plan` (the subgoals for one start/goal).

use std::path::{Path, PathBuf};

use anyhow::Result;
use gas_etl::eval::plan::{Planner, PlannerConfig, StallCount, Target};
use gas_etl::eval::{self, EvalParams, env};
use gas_etl::graph::{edges, embeddings};
use gas_etl::params::doc;
use gas_etl::{settings, tdr};
use indicatif::ProgressBar;

use super::{DatasetArg, HorizonArgs, resolve_dataset, show};

/// How the environment bridge runs: `--python` (else gas-etl's own venv), the bundled script, the knobs.
fn eval_run(python: Option<&Path>, params: &eval::EvalParams) -> Result<eval::EvalRun> {
    Ok(eval::EvalRun {
        python: env::resolve_python(python, &|m| eprintln!("{m}"))?,
        script: env::bridge_script(),
        knobs: params.knobs(),
    })
}

/// Evaluate GAS in the real OGBench environment (paper §5) and write eval.parquet.
#[derive(clap::Args)]
pub struct Eval {
    /// Directory written by train-policy.
    #[arg(long)]
    policy: PathBuf,
    /// TDR directory (the ψ the graph was built with).
    #[arg(long)]
    tdr: PathBuf,
    /// Directory holding nodes.parquet and edges.parquet.
    #[arg(long)]
    graph: PathBuf,
    /// OGBench environment, e.g. pointmaze-medium-navigate-v0 (also the dataset for defaults).
    #[arg(long)]
    env: String,
    #[arg(long, value_delimiter = ',', help = doc::<EvalParams>("tasks"))]
    tasks: Option<Vec<usize>>,
    #[arg(long, help = doc::<EvalParams>("episodes"))]
    episodes: Option<usize>,
    #[arg(long, help = doc::<EvalParams>("seed_offset"))]
    seed_offset: Option<u64>,
    #[arg(long, help = doc::<EvalParams>("way_steps"))]
    way_steps: Option<u32>,
    #[command(flatten)]
    dataset: DatasetArg,
    #[arg(long, help = doc::<EvalParams>("max_steps"))]
    max_steps: Option<usize>,
    #[arg(long, help = doc::<EvalParams>("final_goal_nodes"))]
    final_goal_nodes: Option<usize>,
    #[arg(long, help = doc::<EvalParams>("stall_decisions"))]
    stall_decisions: Option<usize>,
    #[arg(long, help = doc::<EvalParams>("goal_attempt_decisions"))]
    goal_attempt_decisions: Option<usize>,
    #[arg(long, help = doc::<EvalParams>("stall_count"))]
    stall_count: Option<StallCount>,
    /// Python with ogbench==1.2.2 (default: gas-etl's own venv, created on first use).
    #[arg(long)]
    python: Option<PathBuf>,
    #[arg(long, help = doc::<EvalParams>("timeout_s"))]
    timeout_s: Option<u64>,
    #[arg(long, help = doc::<EvalParams>("workers"))]
    workers: Option<usize>,
    #[arg(long, help = doc::<EvalParams>("save_trajectories"))]
    save_trajectories: bool,
    /// The transitions the graph was built from (gives subgoal positions in the trajectories).
    #[arg(long)]
    transitions: Option<PathBuf>,
    /// Output directory (eval.parquet).
    #[arg(long)]
    out: PathBuf,
}

impl Eval {
    pub fn exec(self) -> Result<()> {
        // The environment names the dataset for defaults unless --dataset says otherwise.
        let name = self
            .dataset
            .dataset
            .clone()
            .unwrap_or_else(|| self.env.clone());
        let d = resolve_dataset(Some(&name))?.expect("a name was given");
        let base = eval::EvalParams::for_dataset(&d);
        let params = eval::EvalParams {
            tasks: self.tasks.unwrap_or(base.tasks),
            episodes: self.episodes.unwrap_or(base.episodes),
            seed_offset: self.seed_offset.unwrap_or(base.seed_offset),
            way_steps: self.way_steps,
            max_steps: self.max_steps.unwrap_or(base.max_steps),
            final_goal_nodes: self.final_goal_nodes.unwrap_or(base.final_goal_nodes),
            stall_decisions: self.stall_decisions.unwrap_or(base.stall_decisions),
            goal_attempt_decisions: self
                .goal_attempt_decisions
                .unwrap_or(base.goal_attempt_decisions),
            stall_count: self.stall_count.unwrap_or(base.stall_count),
            save_trajectories: self.save_trajectories,
            workers: self.workers.unwrap_or(base.workers),
            timeout_s: self.timeout_s.unwrap_or(base.timeout_s),
        };
        let cfg = params
            .check(&self.env, d.way_steps)
            .map_err(super::flag_error)?;
        let run = eval_run(self.python.as_deref(), &params)?;
        let pb = show::episodes_bar();
        let o = eval::evaluate_to_dir(
            &self.policy,
            &self.tdr,
            &self.graph,
            self.transitions.as_deref(),
            &cfg,
            &run,
            &self.out,
            &pb,
        )?;
        pb.finish_and_clear();
        let (rows, mean) = eval::success_table(&o.results);
        let tasks: Vec<(usize, f64)> = rows.iter().map(|r| (r.0, r.1)).collect();
        show::success(&cfg.env, cfg.episodes as u64, &tasks, mean);
        show::missed(&eval::missed_table(&o.results));
        if cfg.stall_decisions > 0 {
            let (nodes, episodes) = eval::blocked_totals(&o.results);
            let counted = match cfg.stall_count {
                StallCount::Consecutive => "in a row",
                StallCount::Total => "in all",
            };
            println!(
                "stall handling ({} decisions {counted}): {nodes} nodes taken out, in {episodes} of {} episodes",
                cfg.stall_decisions,
                o.results.len()
            );
        }
        if cfg.goal_attempt_decisions > 0 {
            let (attempts, won) = eval::attempt_totals(&o.results);
            println!(
                "goal attempts ({} decisions): {attempts} started; {won} successful episodes had one",
                cfg.goal_attempt_decisions
            );
        }
        println!("wrote {}", o.table.path.display());
        if let Some(t) = o.trajectories {
            println!("wrote {} ({} rows)", t.path.display(), t.rows);
        }
        Ok(())
    }
}

/// Print the subgoal sequence the planner follows from a start to a goal observation (docs/method.md, Planner).
#[derive(clap::Args)]
pub struct Plan {
    /// Directory holding nodes.parquet and edges.parquet.
    #[arg(long)]
    graph: PathBuf,
    /// TDR directory (the ψ the graph was built with).
    #[arg(long)]
    tdr: PathBuf,
    /// Start observation, comma separated.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    start: Vec<f32>,
    /// Goal observation, comma separated.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    goal: Vec<f32>,
    #[command(flatten)]
    horizon: HorizonArgs,
}

impl Plan {
    pub fn exec(self) -> Result<()> {
        let d = self.horizon.dataset.settings()?;
        let cfg = PlannerConfig {
            way_steps: self.horizon.way_steps()? as f64,
            final_goal_nodes: d.map_or(settings::FINAL_GOAL_NODES, |d| d.final_goal_nodes),
            stall_decisions: 0,
            goal_attempt_decisions: 0,
            stall_count: Default::default(),
        };
        let model = tdr::TdrModel::load(&self.tdr)?;
        edges::check_built_with(&self.graph, &model.weights_sha256, &self.tdr)?;
        model.check_observation("--start", &self.start)?;
        model.check_observation("--goal", &self.goal)?;
        let psi = model.embed_rows(
            &[self.start.clone(), self.goal.clone()].concat(),
            &ProgressBar::hidden(),
        );
        let k = model.config.params.out_dim;
        let (h, goal) = (&psi[..k], &psi[k..]);
        let g = edges::Graph::load(&self.graph)?;
        let planner = Planner::new(&g, cfg);
        let mut ep = planner.episode(goal)?;
        let target = ep.step(h);
        println!(
            "start → goal: ψ-distance {:.2}, graph of {} nodes, goal linked to {} nodes",
            embeddings::dist(h, goal),
            g.nodes.len(),
            ep.paths.goal_edges.len()
        );
        match target {
            Target::Goal => println!("the goal is within reach: aim at the goal directly"),
            Target::Node(v) => {
                println!("subgoal now: node {v}; path ({} nodes):", ep.path().len());
                println!("{:>8} {:>14} {:>12}", "node", "dist to goal", "d(start, ·)");
                for &n in ep.path() {
                    println!(
                        "{n:>8} {:>14.2} {:>12.2}",
                        ep.paths.dist[n as usize],
                        embeddings::dist(h, g.nodes.row(n as usize))
                    );
                }
            }
        }
        Ok(())
    }
}

/// Place each evaluation task's start and goal on the graph: nearest nodes, whether near edges alone join
/// them, and the planner's first path (its length, longest hop and bridges), with the graph's components.
#[derive(clap::Args)]
pub struct Reach {
    /// Directory holding nodes.parquet and edges.parquet.
    #[arg(long)]
    graph: PathBuf,
    /// TDR directory (the ψ the graph was built with).
    #[arg(long)]
    tdr: PathBuf,
    /// OGBench environment, e.g. scene-play-v0 (also the dataset for defaults).
    #[arg(long)]
    env: String,
    #[arg(long, value_delimiter = ',', help = doc::<EvalParams>("tasks"))]
    tasks: Option<Vec<usize>>,
    /// Episode seed of the resets (default 0, the first evaluation episode).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// H_TD of the planner, a whole number of steps; default from the dataset.
    #[arg(long)]
    way_steps: Option<u32>,
    /// Python with ogbench==1.2.2 (default: gas-etl's own venv, created on first use).
    #[arg(long)]
    python: Option<PathBuf>,
}

impl Reach {
    pub fn exec(self) -> Result<()> {
        let d = resolve_dataset(Some(&self.env))?.expect("a name was given");
        let base = eval::EvalParams::for_dataset(&d);
        let params = eval::EvalParams {
            tasks: self.tasks.unwrap_or(base.tasks),
            way_steps: self.way_steps,
            ..base
        };
        let cfg = params
            .check(&self.env, d.way_steps)
            .map_err(super::flag_error)?;
        let run = eval_run(self.python.as_deref(), &params)?;
        let (shape, tasks) = eval::reach::reach(
            &self.tdr,
            &self.graph,
            &cfg.env,
            &cfg.tasks,
            self.seed,
            cfg.planner(),
            &run,
        )?;
        println!(
            "graph: {} nodes, {} edges ({} bridges); near edges alone: {} components, the largest {} nodes",
            shape.nodes, shape.edges, shape.bridges, shape.near_components, shape.largest_component
        );
        println!(
            "{:>4} {:>10} {:>10} {:>10} {:>6} {:>6} {:>10} {:>9} {:>8} {:>9}",
            "task",
            "start→goal",
            "start gap",
            "goal gap",
            "near",
            "nodes",
            "length",
            "longest",
            "bridges",
            "at goal"
        );
        for t in &tasks {
            println!(
                "{:>4} {:>10.1} {:>10.1} {:>10.1} {:>6} {:>6} {:>10.1} {:>9.1} {:>8} {:>9}",
                t.task,
                t.start_to_goal,
                t.start_gap,
                t.goal_gap,
                if t.near_reachable { "yes" } else { "no" },
                t.path_nodes,
                t.path_length,
                t.longest_hop,
                t.path_bridges,
                if t.switched_at_start { "yes" } else { "no" }
            );
        }
        println!(
            "H = {}: a hop or gap much longer than H is a stretch the data never showed in one piece; at goal: the path has at most {} nodes, so the planner aims at the goal itself from the first step",
            cfg.way_steps, cfg.final_goal_nodes
        );
        println!(
            "{}",
            serde_json::json!({ "graph": shape, "tasks": tasks, "way_steps": cfg.way_steps })
        );
        Ok(())
    }
}

/// How the planner fared, per task, from an evaluation directory run with --save-trajectories: the
/// final-goal switch, lost decisions, stalled subgoals, the progress of the failed episodes, the nodes the
/// stall handling took out and the ψ-distance to the goal the failed episodes had left.
#[derive(clap::Args)]
pub struct PlanStats {
    /// Evaluation directory holding eval.parquet and trajectories.parquet.
    #[arg(long)]
    eval: PathBuf,
    #[command(flatten)]
    horizon: HorizonArgs,
}

impl PlanStats {
    pub fn exec(self) -> Result<()> {
        let h = self.horizon.way_steps()?;
        let stats = eval::diagnose::plan_stats(&self.eval, h as f64)?;
        println!(
            "{:>4} {:>8} {:>8} {:>9} {:>14} {:>8} {:>8} {:>16} {:>10} {:>10} {:>9} {:>9} {:>8}",
            "task",
            "episodes",
            "success",
            "switched",
            "success after",
            "lost",
            "stalled",
            "failed progress",
            "taken out",
            "goal left",
            "end dist",
            "immobile",
            "flipped"
        );
        // unknown figures (NaN) print as —
        let shown = |x: f64, f: &dyn Fn(f64) -> String| {
            if x.is_nan() { "—".to_string() } else { f(x) }
        };
        let pct = |x: f64| shown(x, &|x| format!("{:.1} %", 100.0 * x));
        for t in &stats {
            println!(
                "{:>4} {:>8} {:>8} {:>9} {:>14} {:>8} {:>8} {:>16} {:>10.2} {:>10} {:>9} {:>9} {:>8}",
                t.task,
                t.episodes,
                pct(t.success),
                pct(t.switched),
                pct(t.success_after_switch),
                pct(t.lost),
                pct(t.stalled),
                pct(t.failed_progress),
                t.taken_out,
                pct(t.failed_goal_left),
                shown(t.failed_end_distance, &|x| format!("{x:.1}")),
                pct(t.failed_immobile),
                pct(t.failed_flipped)
            );
        }
        println!(
            "switched: reached the final-goal switch (or a goal attempt); lost: decisions with no node within H = {h}; stalled: one subgoal for ≥ 2H decisions; failed progress: median share of the planned distance a failed episode covered (100 % once it switched to the goal); taken out: nodes per episode that the stall handling took out of the graph; goal left, end dist: median share of the start's ψ-distance to the goal, and that distance, left at the end of a failed episode (trajectories.v4); immobile, flipped: share of the failed episodes whose agent did not move over its last {} steps (spread < {} along x and y), and whose ant ended upside down (trajectories.v5, ant environments)",
            eval::diagnose::IMMOBILE_STEPS,
            eval::diagnose::IMMOBILE_SPREAD
        );
        println!("{}", serde_json::to_string(&stats)?);
        Ok(())
    }
}

/// The low-level policy alone: from dataset states put back into the real environment, reach the state H
/// steps later in the same trajectory (the environment's tolerances decide), apart from graph and planner.
#[derive(clap::Args)]
pub struct SubgoalEval {
    /// Directory written by train-policy.
    #[arg(long)]
    policy: PathBuf,
    /// TDR directory (the policy's ψ).
    #[arg(long)]
    tdr: PathBuf,
    /// Transitions with qpos and qvel to draw start states from (best the held-back -val table).
    #[arg(long)]
    transitions: PathBuf,
    /// OGBench environment, e.g. scene-play-v0 (also the dataset for defaults).
    #[arg(long)]
    env: String,
    /// Trials (default 100).
    #[arg(long, default_value_t = 100)]
    trials: usize,
    /// Steps ahead of the start the subgoal lies (default: the dataset's H).
    #[arg(long)]
    ahead: Option<u32>,
    /// Steps the policy may take (default: twice --ahead).
    #[arg(long)]
    budget: Option<u32>,
    /// Seed of the start states and the resets.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Python with ogbench==1.2.2 (default: gas-etl's own venv, created on first use).
    #[arg(long)]
    python: Option<PathBuf>,
}

impl SubgoalEval {
    pub fn exec(self) -> Result<()> {
        let d = resolve_dataset(Some(&self.env))?.expect("a name was given");
        let criterion = eval::subgoal::Match::for_dataset(&self.env).ok_or_else(|| {
            anyhow::anyhow!(
                "--env {}: gas-etl knows no subgoal tolerance for it; fix: use a maze or scene environment",
                self.env
            )
        })?;
        let ahead = self.ahead.unwrap_or(d.way_steps);
        let budget = self.budget.unwrap_or(2 * ahead);
        if ahead == 0 || budget == 0 || self.trials == 0 {
            anyhow::bail!(
                "--ahead, --budget and --trials must be at least 1; fix: e.g. --ahead {} --trials 100",
                d.way_steps
            );
        }
        let base = eval::EvalParams::for_dataset(&d);
        let run = eval_run(self.python.as_deref(), &base)?;
        let cfg = eval::subgoal::SubgoalConfig {
            env: self.env.clone(),
            criterion,
            trials: self.trials,
            ahead,
            budget,
            seed: self.seed,
        };
        let pb = show::episodes_bar();
        let r = eval::subgoal::subgoal_eval(
            &self.policy,
            &self.tdr,
            &self.transitions,
            &cfg,
            &run,
            &pb,
        )?;
        pb.finish_and_clear();
        println!(
            "{}: {} trials, subgoal {} steps ahead, {} steps allowed",
            self.env, r.trials, r.ahead, r.budget
        );
        println!(
            "reached {:.1} % ({:.1} % of the non-trivial ones; {:.1} % matched at the start); median ψ-distance left {:.2} of the start's; state restored within {:.2e}",
            100.0 * r.success,
            100.0 * r.success_nontrivial,
            100.0 * r.trivial,
            r.median_psi_left,
            r.restore_error
        );
        if r.object_trials > 0 {
            println!(
                "{} trials need an object changed (a button, the cube, drawer or window): {:.1} % got the objects right",
                r.object_trials,
                100.0 * r.object_success
            );
        }
        println!("{}", serde_json::to_string(&r)?);
        Ok(())
    }
}

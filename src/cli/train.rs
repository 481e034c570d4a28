//! The training verbs: `train-tdr`, `embed`, `train-policy`, `tdr-eval`.

use std::path::{Path, PathBuf};

use anyhow::Result;
use gas_etl::nn::linear::Precision;
use gas_etl::params::doc;
use gas_etl::policy::PolicyParams;
use gas_etl::tdr::TdrParams;
use gas_etl::training::Trainer;
use gas_etl::{artifact, policy, tdr};
use serde::de::DeserializeOwned;

use super::{DatasetArg, HorizonArgs, OutArgs, need, show};

/// `cfg.field = value` for every optional flag that was given.
macro_rules! set_given {
    ($cfg:ident, $args:expr; $($field:ident),+) => {
        $(if let Some(v) = $args.$field.take() {
            $cfg.$field = v;
        })+
    };
}

/// The flags both trainers take: dataset defaults, a config file, the budget, the seed and the products.
#[derive(clap::Args)]
struct TrainingFlags {
    #[command(flatten)]
    dataset: DatasetArg,
    /// JSON file with any fields of the trainer's config (see a run's config.json; the flags override it).
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, help = doc::<TdrParams>("steps"))]
    steps: Option<u64>,
    #[arg(long, help = doc::<TdrParams>("batch"))]
    batch: Option<usize>,
    /// Hidden widths, e.g. 512,512,512 (for ψ, `hidden` of [tdr]; for the policy, of [policy]).
    #[arg(long, value_delimiter = ',')]
    hidden: Option<Vec<usize>>,
    #[arg(long, help = doc::<TdrParams>("seed"))]
    seed: Option<u64>,
    #[arg(long, help = doc::<TdrParams>("lr"))]
    lr: Option<f64>,
    #[arg(long, help = doc::<TdrParams>("checkpoint_every"))]
    checkpoint_every: Option<u64>,
    #[arg(long, help = doc::<TdrParams>("precision"))]
    precision: Option<Precision>,
    /// The update: autodiff (burn's, every backend) or fast (written out by hand for these networks, the same
    /// loss to float rounding; CPU only): `trainer` of [tdr] and of [policy].
    #[arg(long)]
    trainer: Option<Trainer>,
    /// Continue from the latest checkpoint in --out.
    #[arg(long)]
    resume: bool,
    /// Threads of the training loop, 0 = every core (default: the fast trainer every core; the autodiff one
    /// one for updates up to batch × width² = 256³, every core above; the weights are the same at any count).
    #[arg(long)]
    train_threads: Option<usize>,
}

/// `base` overlaid with `--config FILE` (any fields of the trainer's settings, e.g. a run's config.json,
/// whose widths from the data are ignored); unknown fields are refused.
fn read_config<T: DeserializeOwned + serde::Serialize>(base: T, path: Option<&Path>) -> Result<T> {
    let Some(p) = path else {
        return Ok(base);
    };
    let text = std::fs::read_to_string(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    let file: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&text).map_err(|e| {
            anyhow::anyhow!(
                "{}: not a JSON object ({e}); fix: write the settings as {{\"field\": value, …}}",
                p.display()
            )
        })?;
    let mut v = serde_json::to_value(base)?;
    let obj = v.as_object_mut().expect("settings are a struct");
    for (k, val) in file {
        if !["obs_dim", "action_dim", "psi_dim"].contains(&k.as_str()) {
            obj.insert(k, val);
        }
    }
    serde_json::from_value(v).map_err(|e| {
        anyhow::anyhow!(
            "{}: {e}; fix: use the fields `gas-etl defaults DATASET` lists for this trainer",
            p.display()
        )
    })
}

fn resumed_note(from: Option<u64>) -> String {
    from.map(|s| format!(" (resumed at step {s})"))
        .unwrap_or_default()
}

/// Train the temporal distance representation ψ (paper §3.3) into DIR (checkpoints, metrics, model).
#[derive(clap::Args)]
pub struct TrainTdr {
    /// transitions.parquet of the training set.
    #[arg(long)]
    transitions: PathBuf,
    /// transitions.parquet of the -val set (validation loss).
    #[arg(long)]
    val: Option<PathBuf>,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    common: TrainingFlags,
    #[arg(long, help = doc::<TdrParams>("gamma"))]
    gamma: Option<f64>,
    #[arg(long, help = doc::<TdrParams>("expectile"))]
    expectile: Option<f64>,
}

impl TrainTdr {
    pub fn exec(self) -> Result<()> {
        let mut a = self;
        let base = match a.common.dataset.settings()? {
            Some(d) => tdr::TdrParams::for_dataset(&d),
            None => tdr::TdrParams::default(),
        };
        let mut cfg = read_config(base, a.common.config.as_deref())?;
        set_given!(cfg, a.common; steps, batch, hidden, seed, lr, checkpoint_every, precision, trainer);
        set_given!(cfg, a; gamma, expectile);
        let cfg = cfg
            .check()
            .map_err(super::flag_error)?
            .with_threads(a.common.train_threads);
        let pb = show::steps_bar(cfg.steps, "train-tdr");
        let r = tdr::train(
            &a.transitions,
            a.val.as_deref(),
            &a.out,
            &cfg,
            a.common.resume,
            &pb,
        )?;
        pb.finish_and_clear();
        let last = r
            .last
            .map(|m| {
                format!(
                    "loss {:.4}, mean distance {:.2}, {:.1} steps/s",
                    m.loss, m.mean_distance, m.steps_per_s
                )
            })
            .unwrap_or_default();
        println!(
            "trained ψ for {} steps{} in {:.1} s into {} [{} backend]: {last}",
            r.steps,
            resumed_note(r.resumed_from),
            r.wall_s,
            r.dir.display(),
            gas_etl::training::backend_name()
        );
        Ok(())
    }
}

/// ψ₀ of every observation of a transitions table → embeddings table (docs/method.md, Embed).
#[derive(clap::Args)]
pub struct Embed {
    /// Directory written by train-tdr.
    #[arg(long)]
    tdr: PathBuf,
    /// transitions.parquet whose observations to embed.
    #[arg(long)]
    transitions: PathBuf,
    #[command(flatten)]
    out: OutArgs,
}

impl Embed {
    pub fn exec(self) -> Result<()> {
        let pb = show::rows_bar("embed");
        let r = tdr::embed(
            &self.tdr,
            &self.transitions,
            &self.out.out,
            self.out.force,
            &pb,
        )?;
        pb.finish_and_clear();
        match r {
            artifact::Outcome::Written(s) => {
                println!("wrote {} ({} states)", s.path.display(), s.rows)
            }
            artifact::Outcome::UpToDate { path, .. } => show::up_to_date(&path),
        }
        Ok(())
    }
}

/// Train the low-level policy (value, critics, DDPG+BC actor) on a frozen ψ (paper §4.3).
#[derive(clap::Args)]
pub struct TrainPolicy {
    /// transitions.parquet of the training set.
    #[arg(long)]
    transitions: PathBuf,
    /// TDR directory (frozen ψ).
    #[arg(long)]
    tdr: PathBuf,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    common: TrainingFlags,
    #[arg(long, help = doc::<PolicyParams>("subgoal"))]
    subgoal: Option<String>,
    #[arg(long, help = doc::<PolicyParams>("alpha"))]
    alpha: Option<f64>,
    #[arg(long, help = doc::<PolicyParams>("way_steps"))]
    way_steps: Option<u32>,
    #[arg(long, value_delimiter = ',', help = doc::<PolicyParams>("actor_hidden"))]
    actor_hidden: Option<Vec<usize>>,
}

impl TrainPolicy {
    pub fn exec(self) -> Result<()> {
        let mut a = self;
        let base = match a.common.dataset.settings()? {
            Some(d) => policy::PolicyParams::for_dataset(&d),
            None => policy::PolicyParams::default(),
        };
        let mut cfg = read_config(base, a.common.config.as_deref())?;
        if let Some(v) = &a.subgoal {
            cfg.subgoal = v.parse().map_err(anyhow::Error::msg)?;
        }
        set_given!(cfg, a.common; steps, batch, hidden, seed, lr, checkpoint_every, precision, trainer);
        set_given!(cfg, a; alpha, way_steps);
        cfg.actor_hidden = a.actor_hidden.take().or(cfg.actor_hidden);
        let cfg = cfg
            .check()
            .map_err(super::flag_error)?
            .with_threads(a.common.train_threads);
        let pb = show::steps_bar(cfg.steps, "train-policy");
        let r = policy::train(&a.transitions, &a.tdr, &a.out, &cfg, a.common.resume, &pb)?;
        pb.finish_and_clear();
        let last = r
            .last
            .map(|m| {
                format!(
                    "loss {:.4} (V {:.4}, Q {:.4}, π {:.4})",
                    m.loss, m.value_loss, m.critic_loss, m.actor_loss
                )
            })
            .unwrap_or_default();
        println!(
            "trained the policy for {} steps{} in {:.1} s into {}: {last}",
            r.steps,
            resumed_note(r.resumed_from),
            r.wall_s,
            r.dir.display()
        );
        Ok(())
    }
}

/// How well ψ measures temporal distance: against the true maze distance (and the straight line) on random
/// state pairs of a maze dataset, and, given H, against time within the trajectories of any dataset (with the
/// object twins of a manipulation dataset whose layout is known).
#[derive(clap::Args)]
pub struct TdrEval {
    /// Directory written by train-tdr.
    #[arg(long)]
    tdr: PathBuf,
    /// Transitions to sample: the held-back validation table is best for the trajectory figures.
    #[arg(long)]
    transitions: PathBuf,
    /// medium, large or giant (default: from --dataset; without a maze only the trajectory figures are printed).
    #[arg(long)]
    maze: Option<String>,
    #[command(flatten)]
    horizon: HorizonArgs,
    /// Random source states; each is paired with --goals goal states.
    #[arg(long, default_value_t = 200)]
    sources: usize,
    /// Goal states paired with each source state.
    #[arg(long, default_value_t = 20)]
    goals: usize,
    /// Seed of the state sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Print one figure line: name, Spearman and (when there is one) an ordering percentage.
fn figure_line(name: &str, spearman: f64, order: Option<f64>) {
    let order = match order {
        Some(o) if !o.is_nan() => format!("{:>15.1} %", 100.0 * o),
        _ => format!("{:>17}", "—"),
    };
    println!("{name:<16} {spearman:>10.4} {order}");
}

impl TdrEval {
    pub fn exec(self) -> Result<()> {
        let dataset = self.horizon.dataset.dataset.clone();
        self.horizon.dataset.settings()?;
        let maze = self
            .maze
            .clone()
            .or_else(|| gas_etl::ogbench::maze_of_dataset(dataset.as_deref()?).map(String::from));
        let h = self.horizon.way_steps().ok();
        if maze.is_none() && h.is_none() {
            return Err(need("--maze or --way-steps"));
        }
        let maze_report = match &maze {
            Some(m) => Some(self.maze_figures(m)?),
            None => None,
        };
        let traj_report = match h {
            Some(h) => Some(self.trajectory_figures(dataset.as_deref(), h)?),
            None => None,
        };
        println!(
            "{}",
            serde_json::json!({ "maze": maze_report, "trajectories": traj_report })
        );
        Ok(())
    }

    fn maze_figures(&self, maze: &str) -> Result<tdr::quality::Report> {
        let r = tdr::evaluate_quality(
            &self.tdr,
            &self.transitions,
            maze,
            self.sources,
            self.goals,
            self.seed,
        )?;
        println!(
            "maze {maze}: {} pairs, {} wall comparisons",
            r.pairs, r.comparisons
        );
        println!("{:<16} {:>10} {:>16}", "", "Spearman", "wall ordering");
        // no wall comparison among the pairs: no ordering figure (NaN in the JSON line)
        let line = |name: &str, f: &tdr::quality::Figures| {
            figure_line(name, f.spearman, Some(f.wall_order))
        };
        line("ψ", &r.psi);
        line("straight line", &r.straight_line);
        println!(
            "local (maze distance ≤ {}): {} pairs, {} wall comparisons",
            tdr::quality::LOCAL_RADIUS,
            r.local_pairs,
            r.local_comparisons
        );
        line("ψ", &r.local_psi);
        line("straight line", &r.local_straight_line);
        Ok(r)
    }

    fn trajectory_figures(
        &self,
        dataset: Option<&str>,
        h: u32,
    ) -> Result<tdr::quality::TrajectoryReport> {
        let r = tdr::evaluate_trajectories(
            &self.tdr,
            &self.transitions,
            dataset,
            h,
            self.sources,
            self.goals,
            self.seed,
        )?;
        println!("within trajectories (H = {h}): ‖ψ(s_i) − ψ(s_j)‖ against |i − j|");
        println!(
            "{:<16} {:>8} {:>10} {:>14} {:>12}",
            "gaps", "pairs", "ψ Spearman", "obs Spearman", "ψ per step"
        );
        for (name, f) in [("1 ..= H", &r.short), ("> H", &r.long)] {
            println!(
                "{name:<16} {:>8} {:>10.4} {:>14.4} {:>12.3}",
                f.pairs, f.psi_spearman, f.observation_spearman, f.psi_per_step
            );
        }
        if !r.factors.is_empty() {
            println!(
                "twins that differ in one object only (separated: ψ-distance > H/2, another node)"
            );
            println!(
                "{:<16} {:>8} {:>12} {:>12}",
                "object", "states", "median ψ", "separated"
            );
            for f in &r.factors {
                println!(
                    "{:<16} {:>8} {:>12.2} {:>10.1} %",
                    f.factor,
                    f.states,
                    f.median_psi,
                    100.0 * f.separated
                );
            }
        }
        Ok(r)
    }
}

//! The `gas-etl` binary: argument parsing, progress bars, logging and exit codes. All logic lives in the
//! library crate.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use gas_etl::{
    agent, cluster, eval, graph, ingest, pipeline, query, report, settings, synth, tdr, te,
    validate,
};

#[derive(Parser)]
#[command(
    name = "gas-etl",
    version,
    about = "Graph-Assisted Stitching (GAS) as columnar pipelines"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a whole pipeline file (pipelines/<dataset>.toml): every stage, skipping those up to date.
    Run {
        /// The pipeline file.
        file: PathBuf,
        /// Apply [profile.NAME] of the file (e.g. demo, cpu, paper).
        #[arg(long)]
        profile: Option<String>,
        /// Rerun this stage and every stage that depends on it.
        #[arg(long)]
        from: Option<String>,
        /// Stop after this stage (only it and the stages it needs run).
        #[arg(long)]
        until: Option<String>,
        /// Rerun this stage even when it is up to date (repeatable).
        #[arg(long)]
        force: Vec<String>,
        /// Where NAME.npz and NAME-val.npz are read from (default: the file's data_dir).
        #[arg(long)]
        data_dir: Option<PathBuf>,
        /// Stem of the data files, e.g. scene-play-300ep-v0 (default: the file's `file`, else its dataset).
        #[arg(long)]
        file_stem: Option<String>,
        /// Root of the artifact tree.
        #[arg(long, default_value = "artifacts")]
        artifacts: PathBuf,
        /// Python with ogbench==1.2.2 for the evaluation (default: gas-etl's venv, created on first use).
        #[arg(long)]
        python: Option<PathBuf>,
    },
    /// Print every key of a pipeline file for DATASET with its default and what it means (a valid pipeline file).
    Defaults {
        /// OGBench name, e.g. antmaze-large-navigate-v0.
        dataset: String,
        /// Show the values under this profile (cpu, paper: pipelines/profiles.toml).
        #[arg(long)]
        profile: Option<String>,
    },
    /// Read an OGBench dataset (.npz) into DIR/transitions.parquet.
    Ingest {
        /// The dataset file, e.g. pointmaze-medium-stitch-v0.npz (or its -val file).
        #[arg(long)]
        input: PathBuf,
        /// `regular` (drop each episode's last row, as GAS and ogbench.load_dataset do) or `compact`.
        #[arg(long, default_value = "regular")]
        layout: String,
        /// Keep NaN / inf values instead of refusing the file.
        #[arg(long)]
        allow_nonfinite: bool,
        /// OGBench name of the file's dataset: its observation and action shapes are checked against the
        /// environment's before anything is written.
        #[arg(long)]
        dataset: Option<String>,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Rewrite the output even when it is up to date.
        #[arg(long)]
        force: bool,
    },
    /// Temporal Efficiency scores and keep mask of an embeddings table (paper §4.2).
    TeFilter {
        #[arg(long)]
        embeddings: PathBuf,
        /// H_TD; default from --dataset.
        #[arg(long)]
        way_steps: Option<f64>,
        /// θ_TE: states with TE < θ are dropped; default from --dataset.
        #[arg(long)]
        thresh: Option<f64>,
        /// Dataset name for defaults (docs/method.md, Per-dataset settings), e.g. pointmaze-giant-stitch-v0.
        #[arg(long)]
        dataset: Option<String>,
        /// Output table, e.g. te.parquet.
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        force: bool,
    },
    /// TD-aware clustering of the kept states into graph nodes (paper §4.1).
    Cluster {
        #[arg(long)]
        embeddings: PathBuf,
        /// TE table from te-filter (not needed with --all-states).
        #[arg(long)]
        te: Option<PathBuf>,
        #[arg(long)]
        way_steps: Option<f64>,
        #[arg(long)]
        dataset: Option<String>,
        /// Cluster every state (ablation: no TE filter).
        #[arg(long)]
        all_states: bool,
        /// leader (GAS), fps or kmeans++ (ablations).
        #[arg(long, default_value = "leader")]
        selector: String,
        /// Node count for fps / kmeans++.
        #[arg(long)]
        nodes: Option<usize>,
        /// RNG seed (kmeans++).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Lloyd iterations after k-means++ seeding.
        #[arg(long, default_value_t = 10)]
        kmeans_iters: usize,
        /// The transitions table the embeddings came from: nodes gain their members' mean observation.
        #[arg(long)]
        transitions: Option<PathBuf>,
        /// Column whose first two values are the agent's xy (`observation`, `qpos` or `none`); nodes gain
        /// their members' mean x and y. Default from --dataset (mazes), else none. Needs --transitions.
        #[arg(long)]
        xy: Option<String>,
        /// Output directory (nodes.parquet, members.parquet).
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        force: bool,
    },
    /// Graph edges between nodes within H, with connectivity repair (docs/method.md, Graph edges).
    Graph {
        /// DIR/nodes.parquet (members.parquet must lie beside it).
        #[arg(long)]
        nodes: PathBuf,
        #[arg(long)]
        way_steps: Option<f64>,
        #[arg(long)]
        dataset: Option<String>,
        /// Output directory (edges.parquet).
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        force: bool,
    },
    /// Shortest paths from every node to a goal ψ (paper §4.4), for inspection.
    Paths {
        /// Directory holding nodes.parquet and edges.parquet.
        #[arg(long)]
        graph: PathBuf,
        /// JSON array (or whitespace/comma separated list) of the goal's ψ.
        #[arg(long)]
        goal_psi: PathBuf,
        #[arg(long)]
        way_steps: Option<f64>,
        #[arg(long)]
        dataset: Option<String>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Train the temporal distance representation ψ (paper §3.3) into DIR (checkpoints, metrics, model).
    TrainTdr {
        /// transitions.parquet of the training set.
        #[arg(long)]
        transitions: PathBuf,
        /// transitions.parquet of the -val set (validation loss).
        #[arg(long)]
        val: Option<PathBuf>,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Dataset name for γ and τ (docs/method.md, Per-dataset settings).
        #[arg(long)]
        dataset: Option<String>,
        /// JSON file with any TdrConfig fields (overridden by the flags below).
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        steps: Option<u64>,
        #[arg(long)]
        batch: Option<usize>,
        /// Hidden widths, e.g. 512,512,512.
        #[arg(long, value_delimiter = ',')]
        hidden: Option<Vec<usize>>,
        #[arg(long)]
        seed: Option<u64>,
        #[arg(long)]
        lr: Option<f64>,
        #[arg(long)]
        gamma: Option<f64>,
        #[arg(long)]
        expectile: Option<f64>,
        #[arg(long)]
        checkpoint_every: Option<u64>,
        /// Matrix products: auto (bf16 where the CPU has AMX or AVX-512 BF16), bf16 or f32.
        #[arg(long)]
        precision: Option<gas_etl::tdr::linear::Precision>,
        /// Continue from the latest checkpoint in --out.
        #[arg(long)]
        resume: bool,
    },
    /// ψ₀ of every observation of a transitions table → embeddings table (docs/method.md, Embed).
    Embed {
        /// Directory written by train-tdr.
        #[arg(long)]
        tdr: PathBuf,
        #[arg(long)]
        transitions: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        force: bool,
    },
    /// Train the low-level policy (value, critics, DDPG+BC actor) on a frozen ψ (paper §4.3).
    TrainPolicy {
        #[arg(long)]
        transitions: PathBuf,
        /// TDR directory (frozen ψ).
        #[arg(long)]
        tdr: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Dataset name for γ, α, H, batch and steps (docs/method.md, Per-dataset settings).
        #[arg(long)]
        dataset: Option<String>,
        /// JSON file with any PolicyConfig fields.
        #[arg(long)]
        config: Option<PathBuf>,
        /// ref (default), paper, step:C or random.
        #[arg(long)]
        subgoal: Option<String>,
        #[arg(long)]
        steps: Option<u64>,
        #[arg(long)]
        batch: Option<usize>,
        #[arg(long, value_delimiter = ',')]
        hidden: Option<Vec<usize>>,
        #[arg(long)]
        alpha: Option<f64>,
        #[arg(long)]
        way_steps: Option<f64>,
        #[arg(long)]
        lr: Option<f64>,
        #[arg(long)]
        seed: Option<u64>,
        #[arg(long)]
        checkpoint_every: Option<u64>,
        /// Matrix products: auto, bf16 or f32 (as for train-tdr).
        #[arg(long)]
        precision: Option<gas_etl::tdr::linear::Precision>,
        #[arg(long)]
        resume: bool,
    },
    /// Evaluate GAS in the real OGBench environment (paper §5) and write eval.parquet.
    Eval {
        #[arg(long)]
        policy: PathBuf,
        #[arg(long)]
        tdr: PathBuf,
        /// Directory holding nodes.parquet and edges.parquet.
        #[arg(long)]
        graph: PathBuf,
        /// OGBench environment, e.g. pointmaze-medium-navigate-v0.
        #[arg(long)]
        env: String,
        #[arg(long, value_delimiter = ',', default_value = "1,2,3,4,5")]
        tasks: Vec<usize>,
        #[arg(long, default_value_t = 50)]
        episodes: usize,
        #[arg(long, default_value_t = 0)]
        seed_offset: u64,
        #[arg(long)]
        way_steps: Option<f64>,
        #[arg(long)]
        dataset: Option<String>,
        /// Step limit per episode (default: the environment's).
        #[arg(long, default_value_t = 0)]
        max_steps: usize,
        /// Python with ogbench==1.2.2 (default: gas-etl's own venv, created on first use).
        #[arg(long)]
        python: Option<PathBuf>,
        /// Seconds to wait for any reply of the environment bridge.
        #[arg(long, default_value_t = 120)]
        timeout_s: u64,
        /// Environment processes to run in parallel (default: one per core).
        #[arg(long)]
        workers: Option<usize>,
        /// Also write trajectories.parquet: per-step positions and subgoals.
        #[arg(long)]
        save_trajectories: bool,
        /// The transitions the graph was built from (gives subgoal positions in the trajectories).
        #[arg(long)]
        transitions: Option<PathBuf>,
        /// Output directory (eval.parquet).
        #[arg(long)]
        out: PathBuf,
    },
    /// Print the subgoal sequence the planner follows from a start to a goal observation (docs/method.md, Planner).
    Plan {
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
        #[arg(long)]
        way_steps: Option<f64>,
        #[arg(long)]
        dataset: Option<String>,
    },
    /// Compare ‖ψ(s) − ψ(g)‖ with the true maze distance (and the straight-line baseline) on random state pairs.
    TdrEval {
        #[arg(long)]
        tdr: PathBuf,
        #[arg(long)]
        transitions: PathBuf,
        /// medium, large or giant (default: from --dataset).
        #[arg(long)]
        maze: Option<String>,
        #[arg(long)]
        dataset: Option<String>,
        /// Random source states; each is paired with --goals random goal states.
        #[arg(long, default_value_t = 200)]
        sources: usize,
        #[arg(long, default_value_t = 20)]
        goals: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// A fixed smooth random map of xy positions to ψ (a stand-in embedding for benchmarks and tests).
    SynthEmbed {
        #[arg(long)]
        transitions: PathBuf,
        #[arg(long, default_value_t = 32)]
        dim: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
    /// Print a table's schema, row count and gas metadata.
    Inspect { path: PathBuf },
    /// Check a table's invariants; exits non-zero naming the first violation.
    Validate { path: PathBuf },
    /// Write ARTIFACTS/<file>/report/index.html: the graph, TE, tasks, training curves and stages of the
    /// last run, as PNG figures and tables (also written at the end of every `gas-etl run`).
    Report {
        /// The artifact directory of a pipeline, e.g. artifacts/pointmaze-medium-stitch-v0.
        dir: PathBuf,
    },
    /// SQL over the tables of a pipeline's last run (polars): transitions, embeddings, te, nodes, members,
    /// edges, eval, trajectories, tdr_metrics, policy_metrics, val_transitions.
    Query {
        /// The artifact directory of a pipeline, e.g. artifacts/pointmaze-medium-stitch-v0.
        dir: PathBuf,
        /// One SQL statement, e.g. "SELECT count(*) FROM nodes".
        sql: String,
        /// Write the answer to X.parquet or X.csv instead of printing it.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Rows printed at most.
        #[arg(long, default_value_t = 50)]
        max_rows: usize,
    },
}

/// `cfg.field = value` for every optional flag that was given.
macro_rules! set_given {
    ($cfg:ident; $($field:ident),+) => {
        $(if let Some(v) = $field {
            $cfg.$field = v;
        })+
    };
}

fn write_report(dir: &std::path::Path) -> Result<()> {
    let pb = bar(0, "report");
    let r = report::build(dir, &pb)?;
    pb.finish_and_clear();
    for n in &r.notes {
        eprintln!("report: left out {n}");
    }
    println!("wrote {} ({} figures)", r.index.display(), r.figures.len());
    Ok(())
}

fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    pb.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} rows ({per_sec}, eta {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

fn need(flag: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "{flag} is required; fix: pass {flag}, or --dataset NAME to use the paper's setting"
    )
}

fn dataset_defaults(name: Option<&str>) -> Result<Option<settings::DatasetSettings>> {
    match name {
        None => Ok(None),
        Some(n) => settings::for_dataset(n).map(Some).ok_or_else(|| {
            anyhow::anyhow!("unknown dataset `{n}` (did you mean {}?); fix: use an exact OGBench name, or pass the values explicitly", settings::closest_dataset(n))
        }),
    }
}

fn up_to_date(p: &std::path::Path) {
    println!("{} is up to date; use --force to rewrite it", p.display());
}

/// A vector from a JSON array or a whitespace/comma separated list.
fn read_vector(path: &std::path::Path) -> Result<Vec<f32>> {
    let text =
        std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    if let Ok(v) = serde_json::from_str::<Vec<f32>>(&text) {
        return Ok(v);
    }
    text.split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<f32>().map_err(|_| {
                anyhow::anyhow!(
                    "{}: `{s}` is not a number; fix: write the goal ψ as a JSON array",
                    path.display()
                )
            })
        })
        .collect()
}

/// A progress bar over training steps, showing the loss message.
fn steps_bar(steps: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(Some(steps), ProgressDrawTarget::stderr());
    pb.set_style(
        ProgressStyle::with_template(&format!(
            "{what} [{{bar:30}}] {{pos}}/{{len}} steps, {{msg}} (eta {{eta}})"
        ))
        .expect("valid template")
        .progress_chars("=> "),
    );
    pb
}

/// A progress bar over evaluation episodes.
fn episodes_bar() -> ProgressBar {
    let pb = ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr());
    pb.set_style(
        ProgressStyle::with_template("eval [{bar:30}] {pos}/{len} episodes (eta {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb
}

/// The success table: one line per task, then the mean over tasks.
fn print_success(env: &str, episodes: u64, tasks: &[(usize, f64)], mean: f64) {
    println!("{env}: success per task ({episodes} episodes each)");
    for (t, pct) in tasks {
        println!("  task {t}: {pct:6.1} %");
    }
    println!("  overall: {mean:6.1} %");
}

/// Progress of `gas-etl run`: one bar per stage, in the style of the stage's own verb.
struct CliReporter;

impl pipeline::Reporter for CliReporter {
    fn bar(&self, stage: pipeline::Stage) -> ProgressBar {
        use pipeline::Stage::*;
        match stage {
            TrainTdr | TrainPolicy => steps_bar(0, stage.name()),
            Eval => episodes_bar(),
            _ => bar(0, stage.name()),
        }
    }
    fn say(&self, msg: &str) {
        eprintln!("{msg}");
    }
    fn done(&self, r: &pipeline::StageReport) {
        eprintln!(
            "{:<13} {:<11} {:>8}  {}",
            r.stage.name(),
            r.status.to_string(),
            if r.wall_s > 0.0 {
                format!("{:.1} s", r.wall_s)
            } else {
                String::new()
            },
            figures_line(&r.figures)
        );
    }
}

/// Key figures on one line, the per-task success left to the table.
fn figures_line(f: &std::collections::BTreeMap<String, serde_json::Value>) -> String {
    f.iter()
        .filter(|(k, _)| k.as_str() != "success_per_task")
        .map(|(k, v)| match v {
            serde_json::Value::Number(n) if n.is_f64() => {
                let x = n.as_f64().unwrap_or(f64::NAN);
                if k == "success" {
                    format!("{k} {x:.1} %")
                } else if x.abs() < 1.0 {
                    format!("{k} {x:.4}")
                } else {
                    format!("{k} {x:.2}")
                }
            }
            serde_json::Value::String(s) => format!("{k} {s}"),
            other => format!("{k} {other}"),
        })
        .collect::<Vec<_>>()
        .join(", ")
}

fn print_summary(s: &pipeline::Summary) {
    println!(
        "\n{} ({}{}): {:.1} s",
        s.dataset,
        s.pipeline.display(),
        s.profile
            .as_deref()
            .map(|p| format!(", profile {p}"))
            .unwrap_or_default(),
        s.wall_s
    );
    println!(
        "{:<13} {:<11} {:>9} {:>9}  figures",
        "stage", "status", "this run", "built in"
    );
    for r in &s.stages {
        println!(
            "{:<13} {:<11} {:>9} {:>9}  {}",
            r.stage.name(),
            r.status.to_string(),
            format!("{:.1} s", r.wall_s),
            r.built_s.map(|b| format!("{b:.1} s")).unwrap_or_default(),
            figures_line(&r.figures)
        );
    }
    if let Some(e) = &s.eval {
        let mut tasks: Vec<(usize, f64)> = e
            .get("success_per_task")
            .and_then(|v| v.as_object())
            .into_iter()
            .flatten()
            .map(|(k, v)| (k.parse().unwrap_or(0), v.as_f64().unwrap_or(f64::NAN)))
            .collect();
        tasks.sort_by_key(|x| x.0);
        print_success(
            e.get("env").and_then(|v| v.as_str()).unwrap_or(""),
            e.get("episodes_per_task")
                .and_then(|v| v.as_u64())
                .unwrap_or(0),
            &tasks,
            e.get("success")
                .and_then(|v| v.as_f64())
                .unwrap_or(f64::NAN),
        );
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Run {
            file,
            profile,
            from,
            until,
            force,
            data_dir,
            file_stem,
            artifacts,
            python,
        } => {
            let stage = |s: &str| s.parse::<pipeline::Stage>().map_err(anyhow::Error::msg);
            let opts = pipeline::RunOptions {
                artifacts,
                from: from.as_deref().map(stage).transpose()?,
                until: until.as_deref().map(stage).transpose()?,
                force: force.iter().map(|s| stage(s)).collect::<Result<_>>()?,
                python,
            };
            let p = pipeline::Pipeline::load(
                &file,
                profile.as_deref(),
                data_dir.as_deref(),
                file_stem.as_deref(),
            )?;
            let summary = pipeline::run(&p, &opts, &CliReporter)?;
            print_summary(&summary);
            let root = opts.artifacts.join(&p.file);
            println!("wrote {}", root.join("summary.json").display());
            write_report(&root)?;
        }
        Cmd::Report { dir } => write_report(&dir)?,
        Cmd::Query {
            dir,
            sql,
            out,
            max_rows,
        } => {
            let mut df = query::query(&dir, &sql)?;
            match out {
                Some(path) => {
                    query::write_answer(&mut df, &path)?;
                    println!("wrote {} ({} rows)", path.display(), df.height());
                }
                None => print!("{}", query::render(&df, max_rows)),
            }
        }
        Cmd::Defaults { dataset, profile } => {
            print!(
                "{}",
                pipeline::Pipeline::defaults(&dataset, profile.as_deref())?.reference()
            );
        }
        Cmd::Ingest {
            input,
            layout,
            allow_nonfinite,
            dataset,
            out,
            force,
        } => {
            let cfg = ingest::IngestParams {
                layout,
                allow_nonfinite,
            }
            .check()?;
            if let Some(d) = dataset_defaults(dataset.as_deref())?.and(dataset.as_deref()) {
                ingest::check_env_shapes(&input, d)?;
            }
            let pb = bar(0, "ingest");
            let outcome = ingest::ingest(&input, &out, &cfg, force, &pb)?;
            pb.finish_and_clear();
            match outcome {
                ingest::Outcome::Written(s) => println!(
                    "wrote {} ({} transitions, content hash {})",
                    s.path.display(),
                    s.rows,
                    &s.provenance.content_hash[..16]
                ),
                ingest::Outcome::UpToDate(p, prov) => println!(
                    "{} is up to date (content hash {}); use --force to rewrite it",
                    p.display(),
                    &prov.content_hash[..16]
                ),
            }
        }
        Cmd::TeFilter {
            embeddings,
            way_steps,
            thresh,
            dataset,
            out,
            force,
        } => {
            let d = dataset_defaults(dataset.as_deref())?;
            let cfg = te::TeParams {
                way_steps: way_steps
                    .or(d.map(|d| d.way_steps as f64))
                    .ok_or_else(|| need("--way-steps"))?,
                thresh: thresh
                    .or(d.map(|d| d.te_thresh))
                    .ok_or_else(|| need("--thresh"))?,
            }
            .check()?;
            match te::run(&embeddings, &out, &cfg, force)? {
                te::Outcome::Written(s, kept) => println!(
                    "wrote {} ({} states, {} kept = {:.1} %)",
                    s.path.display(),
                    s.rows,
                    kept,
                    100.0 * kept as f64 / s.rows as f64
                ),
                te::Outcome::UpToDate(p) => up_to_date(&p),
            }
        }
        Cmd::Cluster {
            embeddings,
            te,
            way_steps,
            dataset,
            all_states,
            selector,
            nodes,
            seed,
            kmeans_iters,
            transitions,
            xy,
            out,
            force,
        } => {
            let d = dataset_defaults(dataset.as_deref())?;
            let xy = xy.or_else(|| {
                transitions.as_ref()?;
                settings::xy_column(dataset.as_deref()?).map(String::from)
            });
            let cfg = cluster::ClusterParams {
                way_steps: way_steps
                    .or(d.map(|d| d.way_steps as f64))
                    .ok_or_else(|| need("--way-steps"))?,
                all_states,
                selector,
                nodes,
                seed,
                kmeans_iters,
                xy,
            }
            .check()?;
            if cfg.xy.is_some() && transitions.is_none() {
                anyhow::bail!("--xy needs --transitions (the table the embeddings came from)");
            }
            match cluster::run(
                &embeddings,
                te.as_deref(),
                transitions.as_deref(),
                &out,
                &cfg,
                force,
            )? {
                cluster::Outcome::Written { nodes, members } => println!(
                    "wrote {} ({} nodes) and {} ({} states)",
                    nodes.path.display(),
                    nodes.rows,
                    members.path.display(),
                    members.rows
                ),
                cluster::Outcome::UpToDate(p) => up_to_date(&p),
            }
        }
        Cmd::Graph {
            nodes,
            way_steps,
            dataset,
            out,
            force,
        } => {
            let d = dataset_defaults(dataset.as_deref())?;
            let cfg = graph::GraphParams {
                way_steps: way_steps
                    .or(d.map(|d| d.way_steps as f64))
                    .ok_or_else(|| need("--way-steps"))?,
            }
            .check()?;
            match graph::run(&nodes, &out, &cfg, force)? {
                graph::Outcome::Written {
                    summary,
                    bridges,
                    stitches,
                    nodes,
                } => println!(
                    "wrote {} ({} nodes, {} edges: {} bridges, {} stitch links)",
                    summary.path.display(),
                    nodes,
                    summary.rows,
                    bridges,
                    stitches
                ),
                graph::Outcome::UpToDate(p) => up_to_date(&p),
            }
        }
        Cmd::Paths {
            graph: dir,
            goal_psi,
            way_steps,
            dataset,
            out,
        } => {
            let d = dataset_defaults(dataset.as_deref())?;
            let h = graph::GraphParams {
                way_steps: way_steps
                    .or(d.map(|d| d.way_steps as f64))
                    .ok_or_else(|| need("--way-steps"))?,
            }
            .check()?
            .way_steps;
            let goal = read_vector(&goal_psi)?;
            let g = graph::Graph::load(&dir)?;
            let mut inputs = std::collections::BTreeMap::new();
            for t in [cluster::NODES, graph::EDGES] {
                inputs.insert(t.to_string(), gas_etl::artifact::file_sha256(&dir.join(t))?);
            }
            let (s, gp) = graph::write_paths(&g, &goal, h, &out, inputs)?;
            let reach = gp.dist.iter().filter(|d| d.is_finite()).count();
            println!(
                "wrote {} ({} nodes, {} reach the goal, goal linked to {} nodes)",
                s.path.display(),
                s.rows,
                reach,
                gp.goal_edges.len()
            );
        }
        Cmd::TrainTdr {
            transitions,
            val,
            out,
            dataset,
            config,
            steps,
            batch,
            hidden,
            seed,
            lr,
            gamma,
            expectile,
            checkpoint_every,
            precision,
            resume,
        } => {
            let mut cfg = match &config {
                Some(p) => serde_json::from_str::<tdr::TdrConfig>(&std::fs::read_to_string(p)?).map_err(|e| anyhow::anyhow!("{}: {e}; fix: use the field names of TdrConfig (see a checkpoint's config.json)", p.display()))?,
                None => tdr::TdrConfig::default(),
            };
            if let Some(d) = dataset_defaults(dataset.as_deref())? {
                cfg.apply_dataset(&d);
            }
            set_given!(cfg; steps, batch, hidden, seed, lr, gamma, expectile, checkpoint_every, precision);
            let pb = steps_bar(cfg.steps, "train-tdr");
            let r = tdr::train(&transitions, val.as_deref(), &out, &cfg, resume, &pb)?;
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
            let resumed = r
                .resumed_from
                .map(|s| format!(" (resumed at step {s})"))
                .unwrap_or_default();
            println!(
                "trained ψ for {} steps{resumed} in {:.1} s into {} [{} backend]: {last}",
                r.steps,
                r.wall_s,
                r.dir.display(),
                tdr::backend_name()
            );
        }
        Cmd::Embed {
            tdr: dir,
            transitions,
            out,
            force,
        } => {
            let pb = bar(0, "embed");
            let r = tdr::embed(&dir, &transitions, &out, force, &pb)?;
            pb.finish_and_clear();
            match r {
                Some(s) => println!("wrote {} ({} states)", s.path.display(), s.rows),
                None => up_to_date(&out),
            }
        }
        Cmd::TrainPolicy {
            transitions,
            tdr: tdr_dir,
            out,
            dataset,
            config,
            subgoal,
            steps,
            batch,
            hidden,
            alpha,
            way_steps,
            lr,
            seed,
            checkpoint_every,
            precision,
            resume,
        } => {
            let mut cfg = match &config {
                Some(p) => {
                    serde_json::from_str::<agent::PolicyConfig>(&std::fs::read_to_string(p)?)
                        .map_err(|e| {
                            anyhow::anyhow!(
                                "{}: {e}; fix: use the field names of PolicyConfig",
                                p.display()
                            )
                        })?
                }
                None => agent::PolicyConfig::default(),
            };
            if let Some(d) = dataset_defaults(dataset.as_deref())? {
                cfg.apply_dataset(&d);
            }
            if let Some(v) = subgoal {
                cfg.subgoal = v.parse().map_err(anyhow::Error::msg)?;
            }
            set_given!(cfg; steps, batch, hidden, alpha, way_steps, lr, seed, checkpoint_every, precision);
            let pb = steps_bar(cfg.steps, "train-policy");
            let r = agent::train(&transitions, &tdr_dir, &out, &cfg, resume, &pb)?;
            pb.finish_and_clear();
            let last = r
                .last
                .map(|m| format!("loss {:.4} (V {:.4}, Q {:.4}, π {:.4})", m.1, m.2, m.3, m.4))
                .unwrap_or_default();
            let resumed = r
                .resumed_from
                .map(|s| format!(" (resumed at step {s})"))
                .unwrap_or_default();
            println!(
                "trained the policy for {} steps{resumed} in {:.1} s into {}: {last}",
                r.steps,
                r.wall_s,
                r.dir.display()
            );
        }
        Cmd::Eval {
            policy,
            tdr: tdr_dir,
            graph: gdir,
            env,
            tasks,
            episodes,
            seed_offset,
            way_steps,
            dataset,
            max_steps,
            python,
            timeout_s,
            workers,
            save_trajectories,
            transitions,
            out,
        } => {
            let d = dataset_defaults(dataset.as_deref().or(Some(env.as_str())))?;
            let way_steps = way_steps
                .or(d.map(|d| d.way_steps as f64))
                .ok_or_else(|| need("--way-steps"))?;
            let cfg = eval::EvalConfig {
                env,
                tasks,
                episodes,
                seed_offset,
                way_steps,
                final_goal_nodes: d.map(|d| d.final_goal_nodes).unwrap_or(2),
                max_steps,
            };
            let run = eval::EvalRun {
                python: gas_etl::env::resolve_python(python.as_deref(), &|m| eprintln!("{m}"))?,
                script: gas_etl::env::bridge_script(),
                timeout: std::time::Duration::from_secs(timeout_s),
                workers: workers.unwrap_or(0),
                trajectories: save_trajectories,
            };
            let pb = episodes_bar();
            let o = eval::evaluate_to_dir(
                &policy,
                &tdr_dir,
                &gdir,
                transitions.as_deref(),
                &cfg,
                &run,
                &out,
                &pb,
            )?;
            pb.finish_and_clear();
            let (rows, mean) = eval::success_table(&o.results);
            let tasks: Vec<(usize, f64)> = rows.iter().map(|r| (r.0, r.1)).collect();
            print_success(&cfg.env, cfg.episodes as u64, &tasks, mean);
            println!("wrote {}", o.table.path.display());
            if let Some(t) = o.trajectories {
                println!("wrote {} ({} rows)", t.path.display(), t.rows);
            }
        }
        Cmd::Plan {
            graph: dir,
            tdr: tdr_dir,
            start,
            goal,
            way_steps,
            dataset,
        } => {
            let d = dataset_defaults(dataset.as_deref())?;
            let h = way_steps
                .or(d.map(|d| d.way_steps as f64))
                .ok_or_else(|| need("--way-steps"))?;
            let final_goal_nodes = d.map(|d| d.final_goal_nodes).unwrap_or(2);
            let model = tdr::TdrModel::load(&tdr_dir)?;
            let nodes_info = gas_etl::artifact::table_info(&dir.join(cluster::NODES))?;
            if let Some(built) = nodes_info
                .provenance()
                .and_then(|p| p.inputs.get("tdr").cloned())
                && built != model.weights_sha256
            {
                anyhow::bail!(
                    "{}: the graph was built with another ψ (TDR sha256 {}…, --tdr is {}…); fix: rebuild the graph from `gas-etl embed --tdr {}`",
                    dir.display(),
                    &built[..12],
                    &model.weights_sha256[..12],
                    tdr_dir.display()
                );
            }
            let dim = model.config.obs_dim;
            for (name, v) in [("--start", &start), ("--goal", &goal)] {
                if v.len() != dim {
                    anyhow::bail!(
                        "{name} has {} values but the TDR takes observations of width {dim}; fix: pass {dim} comma-separated numbers",
                        v.len()
                    );
                }
            }
            let psi = model.embed_rows(
                &[start.clone(), goal.clone()].concat(),
                &ProgressBar::hidden(),
            );
            let k = model.config.out_dim;
            let g = graph::Graph::load(&dir)?;
            let planner = gas_etl::plan::Planner::new(
                &g,
                gas_etl::plan::PlannerConfig {
                    way_steps: h,
                    final_goal_nodes,
                },
            );
            let mut ep = planner.episode(&psi[k..])?;
            let target = ep.step(&psi[..k]);
            let dist_goal = gas_etl::embeddings::dist(&psi[..k], &psi[k..]);
            println!(
                "start → goal: ψ-distance {dist_goal:.2}, graph of {} nodes, goal linked to {} nodes",
                g.nodes.len(),
                ep.paths.goal_edges.len()
            );
            match target {
                gas_etl::plan::Target::Goal => {
                    println!("the goal is within reach: aim at the goal directly")
                }
                gas_etl::plan::Target::Node(v) => {
                    println!("subgoal now: node {v}; path ({} nodes):", ep.path().len());
                    println!("{:>8} {:>14} {:>12}", "node", "dist to goal", "d(start, ·)");
                    for &n in ep.path() {
                        println!(
                            "{n:>8} {:>14.2} {:>12.2}",
                            ep.paths.dist[n as usize],
                            gas_etl::embeddings::dist(&psi[..k], g.nodes.row(n as usize))
                        );
                    }
                }
            }
        }
        Cmd::TdrEval {
            tdr: dir,
            transitions,
            maze,
            dataset,
            sources,
            goals,
            seed,
        } => {
            let maze = maze
                .or_else(|| {
                    dataset
                        .as_deref()
                        .and_then(tdr::quality::maze_of_dataset)
                        .map(String::from)
                })
                .ok_or_else(|| need("--maze"))?;
            let r = tdr::evaluate_quality(&dir, &transitions, &maze, sources, goals, seed)?;
            println!(
                "maze {maze}: {} pairs, {} wall comparisons",
                r.pairs, r.comparisons
            );
            println!("{:<16} {:>10} {:>16}", "", "Spearman", "wall ordering");
            println!(
                "{:<16} {:>10.4} {:>15.1} %",
                "ψ",
                r.psi.spearman,
                100.0 * r.psi.wall_order
            );
            println!(
                "{:<16} {:>10.4} {:>15.1} %",
                "straight line",
                r.straight_line.spearman,
                100.0 * r.straight_line.wall_order
            );
            println!(
                "local (maze distance ≤ {}): {} pairs, {} wall comparisons",
                tdr::quality::LOCAL_RADIUS,
                r.local_pairs,
                r.local_comparisons
            );
            for (name, f) in [("ψ", r.local_psi), ("straight line", r.local_straight_line)] {
                println!(
                    "{name:<16} {:>10.4} {:>15.1} %",
                    f.spearman,
                    100.0 * f.wall_order
                );
            }
            println!("{}", serde_json::to_string(&r)?);
        }
        Cmd::SynthEmbed {
            transitions,
            dim,
            seed,
            out,
        } => {
            let cfg = synth::SynthConfig {
                dim,
                seed,
                ..Default::default()
            };
            let s = synth::run(&transitions, &out, &cfg)?;
            println!(
                "wrote {} ({} states, synthetic ψ of width {dim})",
                s.path.display(),
                s.rows
            );
        }
        Cmd::Inspect { path } => print!("{}", validate::inspect(&path)?),
        Cmd::Validate { path } => {
            let r = validate::validate(&path)?;
            println!(
                "{}: valid ({} rows, {} trajectories)",
                path.display(),
                r.rows,
                r.trajectories
            );
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    // Die quietly on a closed pipe (`gas-etl inspect T | head`), as command-line tools do, instead of panicking.
    // SAFETY: called first thing, before any thread exists; SIG_DFL is a valid disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let chain: Vec<String> = e.chain().map(|c| c.to_string()).collect();
            // thiserror messages already embed their sources; print the outermost one on one line.
            eprintln!("error: {}", chain[0].replace('\n', " "));
            ExitCode::from(2)
        }
    }
}

//! Whole runs and what is read from them: `run` (a pipeline file), `report`, `query`.

use std::path::PathBuf;

use anyhow::Result;
use gas_etl::report::query;
use gas_etl::{pipeline, results};

use super::show;

/// Run a whole pipeline file (pipelines/<dataset>.toml): every stage, skipping those up to date.
#[derive(clap::Args)]
pub struct Run {
    /// The pipeline file.
    file: PathBuf,
    /// Apply profile NAME: pipelines/profiles.toml's (cpu, paper) with its family layers, then the file's own [profile.NAME] (e.g. demo).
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
    /// Threads of the two training loops, 0 = every core (default: the fast trainer every core; the autodiff
    /// one one for updates up to batch × width² = 256³, every core above; the weights are the same at any
    /// count; other stages use every core).
    #[arg(long)]
    train_threads: Option<usize>,
}

impl Run {
    pub fn exec(self) -> Result<()> {
        let stage = |s: &str| s.parse::<pipeline::Stage>().map_err(anyhow::Error::msg);
        let opts = pipeline::RunOptions {
            artifacts: self.artifacts,
            from: self.from.as_deref().map(stage).transpose()?,
            until: self.until.as_deref().map(stage).transpose()?,
            force: self.force.iter().map(|s| stage(s)).collect::<Result<_>>()?,
            python: self.python,
            train_threads: self.train_threads,
        };
        let p = pipeline::Pipeline::load(
            &self.file,
            self.profile.as_deref(),
            self.data_dir.as_deref(),
            self.file_stem.as_deref(),
        )?;
        let summary = pipeline::run(&p, &opts, &show::CliReporter)?;
        show::summary(&summary);
        let root = opts.artifacts.join(&p.file);
        println!("wrote {}", root.join("summary.json").display());
        show::write_report(&root)
    }
}

/// Write ARTIFACTS/<file>/report/index.html: the graph, TE, tasks, training curves and stages of the
/// last run, as PNG figures and tables (also written at the end of every `gas-etl run`).
#[derive(clap::Args)]
pub struct Report {
    /// The artifact directory of a pipeline, e.g. artifacts/pointmaze-medium-stitch-v0.
    dir: PathBuf,
}

impl Report {
    pub fn exec(self) -> Result<()> {
        show::write_report(&self.dir)
    }
}

/// SQL (SQLite) over the tables of a pipeline's last run: transitions, embeddings, te, nodes, members,
/// edges, eval, trajectories, tdr_metrics, policy_metrics, val_transitions.
#[derive(clap::Args)]
pub struct Query {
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
}

impl Query {
    pub fn exec(self) -> Result<()> {
        let answer = query::query(&self.dir, &self.sql)?;
        match &self.out {
            Some(path) => {
                query::write_answer(&answer, path, &self.dir)?;
                println!("wrote {} ({} rows)", path.display(), answer.height());
            }
            None => print!("{}", query::render(&answer, self.max_rows)),
        }
        Ok(())
    }
}

/// Results as tables: the runs of artifact directories (from their summary.json); with --record, the same runs
/// (or a sweep's seeds) as measurements to append to docs/results/measurements.toml; with --render, the whole
/// docs/results.md from such a directory.
#[derive(clap::Args)]
pub struct Results {
    /// Artifact directories of pipelines, e.g. artifacts/antmaze-large-navigate-v0.
    #[arg(required_unless_present_any = ["render", "sweep"])]
    dirs: Vec<PathBuf>,
    /// Print the runs (and --sweep's seeds) as [[measurement]] entries of a measurements file.
    #[arg(long)]
    record: bool,
    /// With --record: a sweep file whose evaluated seeds make one measurement per dataset and setting.
    #[arg(long, requires = "record")]
    sweep: Option<PathBuf>,
    /// With --sweep: the root of its artifact tree.
    #[arg(long, default_value = "artifacts")]
    artifacts: PathBuf,
    /// With --record: the CPU kind to name (default: this machine's model, family, model and SIMD flags).
    #[arg(long)]
    cpu: Option<String>,
    /// With --record: the day of the measurement, YYYY-MM-DD (default: today, UTC).
    #[arg(long)]
    date: Option<String>,
    /// Print docs/results.md as rendered from this results directory (measurements.toml and its *.md parts).
    #[arg(long, conflicts_with_all = ["record", "dirs"])]
    render: Option<PathBuf>,
}

impl Results {
    pub fn exec(self) -> Result<()> {
        if let Some(dir) = &self.render {
            print!("{}", results::render(dir)?);
            return Ok(());
        }
        if self.record {
            let ctx = results::RecordContext {
                cpu: self.cpu.clone().unwrap_or_else(results::this_cpu),
                date: self.date.clone().unwrap_or_else(today),
            };
            let mut ms = self
                .dirs
                .iter()
                .map(|d| results::record_run(d, &ctx))
                .collect::<Result<Vec<_>, _>>()?;
            if let Some(f) = &self.sweep {
                let sweep = gas_etl::sweep::Sweep::load(f)?;
                let plan = gas_etl::sweep::plan(&sweep, &self.artifacts)?;
                ms.extend(results::record_sweep(&plan, &ctx));
            }
            print!("{}", results::to_toml(&ms));
            return Ok(());
        }
        let summaries = self
            .dirs
            .iter()
            .map(|d| pipeline::read_summary(d))
            .collect::<Result<Vec<_>, _>>()?;
        print!("{}", pipeline::results_table(&summaries));
        Ok(())
    }
}

/// Today's date in UTC, YYYY-MM-DD.
fn today() -> String {
    chrono::Utc::now().format("%Y-%m-%d").to_string()
}

//! Whole runs and what is read from them: `run` (a pipeline file), `report`, `query`.

use std::path::PathBuf;

use anyhow::Result;
use gas_etl::pipeline;
use gas_etl::report::query;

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
    /// Threads of the two training loops, 0 = every core (default: one for updates up to batch × width² = 256³,
    /// every core above; the weights are the same at any count; other stages use every core).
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

/// A Markdown table of the last run of each artifact directory (from its summary.json), for docs/results.md.
#[derive(clap::Args)]
pub struct Results {
    /// Artifact directories of pipelines, e.g. artifacts/antmaze-large-navigate-v0.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
}

impl Results {
    pub fn exec(self) -> Result<()> {
        let summaries = self
            .dirs
            .iter()
            .map(|d| pipeline::read_summary(d))
            .collect::<Result<Vec<_>, _>>()?;
        print!("{}", pipeline::results_table(&summaries));
        Ok(())
    }
}

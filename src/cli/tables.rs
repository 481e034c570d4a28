//! The table verbs, ingest to graph: `defaults`, `ingest`, `te-filter`, `cluster`, `graph`, `paths`,
//! `synth-embed`, `inspect`, `validate`.

use std::path::PathBuf;

use anyhow::Result;
use gas_etl::artifact::validate;
use gas_etl::graph::cluster::ClusterParams;
use gas_etl::graph::te::TeParams;
use gas_etl::graph::{cluster, edges, synth, te};
use gas_etl::ingest::IngestParams;
use gas_etl::params::doc;
use gas_etl::{ingest, pipeline};

use super::{HorizonArgs, OutArgs, need, resolve_dataset, show};

/// Print every key of a pipeline file for DATASET with its default and what it means (a valid pipeline file).
#[derive(clap::Args)]
pub struct Defaults {
    /// OGBench name, e.g. antmaze-large-navigate-v0.
    dataset: String,
    /// Show the values under this profile (cpu, paper: pipelines/profiles.toml).
    #[arg(long)]
    profile: Option<String>,
}

impl Defaults {
    pub fn exec(self) -> Result<()> {
        let p = pipeline::Pipeline::defaults(&self.dataset, self.profile.as_deref())?;
        print!("{}", p.reference());
        Ok(())
    }
}

/// Read an OGBench dataset (.npz) into DIR/transitions.parquet.
#[derive(clap::Args)]
pub struct Ingest {
    /// The dataset file, e.g. pointmaze-medium-stitch-v0.npz (or its -val file).
    #[arg(long)]
    input: PathBuf,
    #[arg(long, help = doc::<IngestParams>("layout"))]
    layout: Option<ingest::Layout>,
    #[arg(long, help = doc::<IngestParams>("allow_nonfinite"))]
    allow_nonfinite: bool,
    /// OGBench name of the file's dataset: its observation and action shapes are checked against the
    /// environment's before anything is written.
    #[arg(long)]
    dataset: Option<String>,
    #[command(flatten)]
    out: OutArgs,
}

impl Ingest {
    pub fn exec(self) -> Result<()> {
        let defaults = ingest::IngestParams::default();
        let cfg = ingest::IngestParams {
            layout: self.layout.unwrap_or(defaults.layout),
            allow_nonfinite: self.allow_nonfinite,
        }
        .check()
        .map_err(super::flag_error)?;
        if let Some(d) = &self.dataset {
            resolve_dataset(Some(d))?; // an unknown name is refused with a suggestion
            ingest::check_env_shapes(&self.input, d)?;
            ingest::check_maze_content(&self.input, d)?;
        }
        let pb = show::rows_bar("ingest");
        let outcome = ingest::ingest(&self.input, &self.out.out, &cfg, self.out.force, &pb)?;
        pb.finish_and_clear();
        match outcome {
            ingest::Outcome::Written(s) => println!(
                "wrote {} ({} transitions, content hash {})",
                s.path.display(),
                s.rows,
                &s.provenance.content_hash[..16]
            ),
            ingest::Outcome::UpToDate { path, provenance } => println!(
                "{} is up to date (content hash {}); use --force to rewrite it",
                path.display(),
                &provenance.content_hash[..16]
            ),
        }
        Ok(())
    }
}

/// Temporal Efficiency scores and keep mask of an embeddings table (paper §4.2).
#[derive(clap::Args)]
pub struct TeFilter {
    /// embeddings.parquet from embed.
    #[arg(long)]
    embeddings: PathBuf,
    #[command(flatten)]
    horizon: HorizonArgs,
    #[arg(long, help = format!("{} Default from --dataset.", doc::<TeParams>("thresh")))]
    thresh: Option<f64>,
    #[command(flatten)]
    out: OutArgs,
}

impl TeFilter {
    pub fn exec(self) -> Result<()> {
        let d = self.horizon.dataset.settings()?;
        let cfg = te::TeParams {
            way_steps: self.horizon.way_steps()?,
            thresh: self
                .thresh
                .or(d.map(|d| d.te_thresh))
                .ok_or_else(|| need("--thresh"))?,
        }
        .check()
        .map_err(super::flag_error)?;
        match te::run(&self.embeddings, &self.out.out, &cfg, self.out.force)? {
            te::Outcome::Written((s, kept)) => println!(
                "wrote {} ({} states, {} kept = {:.1} %)",
                s.path.display(),
                s.rows,
                kept,
                100.0 * kept as f64 / s.rows as f64
            ),
            te::Outcome::UpToDate { path, .. } => show::up_to_date(&path),
        }
        Ok(())
    }
}

/// TD-aware clustering of the kept states into graph nodes (paper §4.1).
#[derive(clap::Args)]
pub struct Cluster {
    /// embeddings.parquet from embed.
    #[arg(long)]
    embeddings: PathBuf,
    /// TE table from te-filter (not needed with --all-states).
    #[arg(long)]
    te: Option<PathBuf>,
    #[command(flatten)]
    horizon: HorizonArgs,
    #[arg(long, help = doc::<ClusterParams>("all_states"))]
    all_states: bool,
    #[arg(long, help = doc::<ClusterParams>("selector"))]
    selector: Option<cluster::Selector>,
    #[arg(long, help = doc::<ClusterParams>("nodes"))]
    nodes: Option<usize>,
    #[arg(long, help = doc::<ClusterParams>("seed"))]
    seed: Option<u64>,
    #[arg(long, help = doc::<ClusterParams>("kmeans_iters"))]
    kmeans_iters: Option<usize>,
    /// The transitions table the embeddings came from: nodes gain their members' mean observation.
    #[arg(long)]
    transitions: Option<PathBuf>,
    #[arg(long, help = format!("{} Default from --dataset (mazes), else none; needs --transitions.", doc::<ClusterParams>("xy")))]
    xy: Option<String>,
    /// Output directory (nodes.parquet, members.parquet).
    #[command(flatten)]
    out: OutArgs,
}

impl Cluster {
    pub fn exec(self) -> Result<()> {
        let defaults = cluster::ClusterParams::default();
        let dataset = self.horizon.dataset.dataset.as_deref();
        let xy = match &self.xy {
            Some(name) => cluster::XyColumn::parse(name).map_err(anyhow::Error::msg)?,
            None => self
                .transitions
                .as_ref()
                .and(dataset)
                .and_then(cluster::XyColumn::for_dataset),
        };
        let cfg = cluster::ClusterParams {
            way_steps: self.horizon.way_steps()?,
            all_states: self.all_states,
            selector: self.selector.unwrap_or(defaults.selector),
            nodes: self.nodes,
            seed: self.seed.unwrap_or(defaults.seed),
            kmeans_iters: self.kmeans_iters.unwrap_or(defaults.kmeans_iters),
            xy,
        }
        .check()
        .map_err(super::flag_error)?;
        if cfg.xy.is_some() && self.transitions.is_none() {
            anyhow::bail!("--xy needs --transitions (the table the embeddings came from)");
        }
        let o = &self.out;
        match cluster::run(
            &self.embeddings,
            self.te.as_deref(),
            self.transitions.as_deref(),
            &o.out,
            &cfg,
            o.force,
        )? {
            cluster::Outcome::Written(w) => println!(
                "wrote {} ({} nodes) and {} ({} states)",
                w.nodes.path.display(),
                w.nodes.rows,
                w.members.path.display(),
                w.members.rows
            ),
            cluster::Outcome::UpToDate { path, .. } => show::up_to_date(&path),
        }
        Ok(())
    }
}

/// Graph edges between nodes within H, with connectivity repair (docs/method.md, Graph edges).
#[derive(clap::Args)]
pub struct Graph {
    /// DIR/nodes.parquet (members.parquet must lie beside it).
    #[arg(long)]
    nodes: PathBuf,
    #[command(flatten)]
    horizon: HorizonArgs,
    /// Output directory (edges.parquet).
    #[command(flatten)]
    out: OutArgs,
}

impl Graph {
    pub fn exec(self) -> Result<()> {
        let cfg = edges::GraphParams {
            way_steps: self.horizon.way_steps()?,
        }
        .check()
        .map_err(super::flag_error)?;
        match edges::run(&self.nodes, &self.out.out, &cfg, self.out.force)? {
            edges::Outcome::Written(edges::Written {
                summary,
                bridges,
                stitches,
                nodes,
            }) => println!(
                "wrote {} ({} nodes, {} edges: {} bridges, {} stitch links)",
                summary.path.display(),
                nodes,
                summary.rows,
                bridges,
                stitches
            ),
            edges::Outcome::UpToDate { path, .. } => show::up_to_date(&path),
        }
        Ok(())
    }
}

/// Shortest paths from every node to a goal ψ (paper §4.4), for inspection.
#[derive(clap::Args)]
pub struct Paths {
    /// Directory holding nodes.parquet and edges.parquet.
    #[arg(long)]
    graph: PathBuf,
    /// JSON array (or whitespace/comma separated list) of the goal's ψ.
    #[arg(long)]
    goal_psi: PathBuf,
    #[command(flatten)]
    horizon: HorizonArgs,
    /// Output table of the shortest paths.
    #[arg(long)]
    out: PathBuf,
}

impl Paths {
    pub fn exec(self) -> Result<()> {
        let h = edges::GraphParams {
            way_steps: self.horizon.way_steps()?,
        }
        .check()
        .map_err(super::flag_error)?
        .way_steps;
        let goal = read_vector(&self.goal_psi)?;
        let g = edges::Graph::load(&self.graph)?;
        let inputs = edges::table_hashes(&self.graph)?;
        let (s, gp) = edges::write_paths(&g, &goal, h, &self.out, inputs)?;
        let reach = gp.dist.iter().filter(|d| d.is_finite()).count();
        println!(
            "wrote {} ({} nodes, {} reach the goal, goal linked to {} nodes)",
            s.path.display(),
            s.rows,
            reach,
            gp.goal_edges.len()
        );
        Ok(())
    }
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

/// A fixed smooth random map of xy positions to ψ (a stand-in embedding for benchmarks and tests).
#[derive(clap::Args)]
pub struct SynthEmbed {
    /// transitions.parquet whose xy to map.
    #[arg(long)]
    transitions: PathBuf,
    /// Width of the stand-in ψ.
    #[arg(long, default_value_t = synth::SynthConfig::default().dim)]
    dim: usize,
    /// Seed of the random map.
    #[arg(long, default_value_t = synth::SynthConfig::default().seed)]
    seed: u64,
    /// Output embeddings table.
    #[arg(long)]
    out: PathBuf,
}

impl SynthEmbed {
    pub fn exec(self) -> Result<()> {
        let cfg = synth::SynthConfig {
            dim: self.dim,
            seed: self.seed,
            ..Default::default()
        };
        let s = synth::run(&self.transitions, &self.out, &cfg)?;
        println!(
            "wrote {} ({} states, synthetic ψ of width {})",
            s.path.display(),
            s.rows,
            self.dim
        );
        Ok(())
    }
}

/// Print a table's schema, row count and gas metadata.
#[derive(clap::Args)]
pub struct Inspect {
    /// A Parquet table gas-etl wrote.
    path: PathBuf,
}

impl Inspect {
    pub fn exec(self) -> Result<()> {
        print!("{}", validate::inspect(&self.path)?);
        Ok(())
    }
}

/// Check a table's invariants; exits non-zero naming the first violation.
#[derive(clap::Args)]
pub struct Validate {
    /// A Parquet table gas-etl wrote (its manifest is used when it lies beside it).
    path: PathBuf,
}

impl Validate {
    pub fn exec(self) -> Result<()> {
        let r = validate::validate(&self.path)?;
        println!(
            "{}: valid ({} rows, {} trajectories)",
            self.path.display(),
            r.rows,
            r.trajectories
        );
        Ok(())
    }
}

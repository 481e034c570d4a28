//! The command line (binary only, not the library): flag groups shared by the verbs, the one step that resolves
//! a dataset's defaults, and one handler per verb, grouped by the side of the DAG it drives: `tables` (ingest to
//! graph), `train` (ψ and the policy), `env` (planning and evaluation), `runs` (pipelines, reports, SQL).
//! Printing lives in `show`.

pub mod env;
pub mod runs;
pub mod show;
pub mod sweep;
pub mod tables;
pub mod train;

use std::path::PathBuf;

use anyhow::Result;
use gas_etl::params::ParamError;
use gas_etl::settings::{self, DatasetSettings};

/// `--dataset NAME`: the per-dataset defaults (docs/method.md, Per-dataset settings) for flags not given.
#[derive(clap::Args, Debug, Clone)]
pub struct DatasetArg {
    /// Dataset name for defaults (docs/method.md, Per-dataset settings), e.g. pointmaze-giant-stitch-v0.
    #[arg(long)]
    pub dataset: Option<String>,
}

impl DatasetArg {
    /// The dataset's settings, or None without `--dataset`; an unknown name is refused with a suggestion.
    pub fn settings(&self) -> Result<Option<DatasetSettings>> {
        resolve_dataset(self.dataset.as_deref())
    }
}

/// The one place a dataset name becomes its default settings.
pub fn resolve_dataset(name: Option<&str>) -> Result<Option<DatasetSettings>> {
    match name {
        None => Ok(None),
        Some(n) => settings::for_dataset(n).map(Some).ok_or_else(|| {
            anyhow::anyhow!(
                "unknown dataset `{n}` (did you mean {}?); fix: use an exact OGBench name, or pass the values explicitly",
                settings::closest_dataset(n)
            )
        }),
    }
}

/// `--way-steps H` with `--dataset` as its fallback: H_TD for the verbs that need only it.
#[derive(clap::Args, Debug, Clone)]
pub struct HorizonArgs {
    /// H_TD, a whole number of steps; default from --dataset.
    #[arg(long)]
    pub way_steps: Option<u32>,
    #[command(flatten)]
    pub dataset: DatasetArg,
}

impl HorizonArgs {
    pub fn way_steps(&self) -> Result<u32> {
        let d = self.dataset.settings()?;
        self.way_steps
            .or(d.map(|d| d.way_steps))
            .ok_or_else(|| need("--way-steps"))
    }
}

/// `--out PATH --force`: where a verb writes, and whether to rewrite an up-to-date output.
#[derive(clap::Args, Debug, Clone)]
pub struct OutArgs {
    /// Output path.
    #[arg(long)]
    pub out: PathBuf,
    /// Rewrite the output even when it is up to date.
    #[arg(long)]
    pub force: bool,
}

/// A flag with neither a value nor a `--dataset` default.
pub fn need(flag: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "{flag} is required; fix: pass {flag}, or --dataset NAME to use the paper's setting"
    )
}

/// A library parameter error in the command line's words: the field becomes its flag (`way_steps` →
/// `--way-steps`; nested fields such as `adam.beta_1` have no flag and are set in `--config`).
pub fn flag_error(e: ParamError) -> anyhow::Error {
    let name = if e.field.contains('.') {
        format!("{} (in --config)", e.field)
    } else {
        format!("--{}", e.field.replace('_', "-"))
    };
    anyhow::anyhow!("{name} {}; fix: {}", e.problem, e.fix)
}

/// Parse the command line. A flag value that does not parse (`--way-steps -1`) is one line with its fix and exit
/// code 2, as every other bad input; help, version and usage errors print as clap does.
pub fn parse<T: clap::Parser>() -> T {
    T::try_parse().unwrap_or_else(|e| {
        use clap::error::ErrorKind;
        match e.kind() {
            ErrorKind::InvalidValue | ErrorKind::ValueValidation => {
                let text = e.to_string();
                let first = text.lines().next().unwrap_or_default();
                eprintln!(
                    "error: {}; fix: give a value the flag accepts (see --help)",
                    first.trim_start_matches("error: ")
                );
                std::process::exit(2)
            }
            _ => e.exit(),
        }
    })
}

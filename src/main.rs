//! The `gas-etl` binary: argument parsing, progress bars, logging and exit codes. All logic lives in the
//! library crate.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use gas_etl::{ingest, validate};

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
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Rewrite the output even when it is up to date.
        #[arg(long)]
        force: bool,
    },
    /// Print a table's schema, row count and gas metadata.
    Inspect { path: PathBuf },
    /// Check a table's invariants; exits non-zero naming the first violation.
    Validate { path: PathBuf },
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

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Ingest {
            input,
            layout,
            allow_nonfinite,
            out,
            force,
        } => {
            let cfg = ingest::IngestParams {
                layout,
                allow_nonfinite,
            }
            .check()?;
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

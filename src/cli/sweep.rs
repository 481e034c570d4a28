//! `gas-etl sweep`: seeds × datasets × settings as one DAG of stage instances, run here or on Slurm.

use std::path::PathBuf;

use anyhow::{Result, bail};
use gas_etl::pipeline::{self, Stage};
use gas_etl::sweep::{self, Plan, exec};

use super::show;

/// Sweeps over seeds, datasets and settings (sweeps/<name>.toml), on this machine or on Slurm.
#[derive(clap::Args)]
pub struct Sweep {
    #[command(subcommand)]
    cmd: SweepCmd,
}

#[derive(clap::Subcommand)]
enum SweepCmd {
    /// Print the sweep's runs and its distinct stage instances (built or to build).
    Plan(PlanArgs),
    /// Build every stage instance of the sweep not yet built, then write its results.
    Run(RunArgs),
    /// Each stage instance's state: done, queued or running (its Slurm job), failed (its log's last line), or not
    /// submitted.
    Status(PlanArgs),
    /// Cancel the sweep's jobs Slurm still holds and wait until they have ended.
    Cancel(PlanArgs),
    /// Write the sweep's results table and results.md (mean ± std over seeds) from the runs built so far.
    Results(PlanArgs),
    #[command(hide = true)]
    Exec(ExecArgs),
}

/// The sweep file and its artifact tree.
#[derive(clap::Args)]
struct SweepFile {
    /// The sweep file, e.g. sweeps/demo.toml.
    file: PathBuf,
    /// Root of the artifact tree (as for `gas-etl run`).
    #[arg(long, default_value = "artifacts")]
    artifacts: PathBuf,
}

impl SweepFile {
    fn plan(&self) -> Result<Plan> {
        let s = sweep::Sweep::load(&self.file)?;
        Ok(sweep::plan(&s, &self.artifacts)?)
    }
}

/// The sweep file of `plan`, `status`, `cancel` and `results`.
#[derive(clap::Args)]
struct PlanArgs {
    #[command(flatten)]
    sweep: SweepFile,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Executor {
    Local,
    Slurm,
}

/// `sweep run`'s executor and its options.
#[derive(clap::Args)]
struct RunArgs {
    #[command(flatten)]
    sweep: SweepFile,
    /// Where the stage jobs run: `local` (this machine, --jobs at once) or `slurm` (one sbatch job per instance,
    /// with afterok dependencies, and a last job that writes the results).
    #[arg(long, value_enum, default_value = "local")]
    executor: Executor,
    /// Local executor: stage jobs at once (default: the cores; with several, each job's training uses cores / jobs
    /// threads).
    #[arg(long)]
    jobs: Option<usize>,
    /// Slurm: submit only what is missing, keeping the sweep's jobs Slurm still holds.
    #[arg(long)]
    resume: bool,
    /// Slurm: the partition (sbatch --partition).
    #[arg(long)]
    partition: Option<String>,
    /// Slurm: the account (sbatch --account).
    #[arg(long)]
    account: Option<String>,
    /// Slurm: the quality of service (sbatch --qos).
    #[arg(long)]
    qos: Option<String>,
    /// Slurm: one more sbatch option, verbatim, e.g. --sbatch=--exclusive (repeatable).
    #[arg(long = "sbatch", allow_hyphen_values = true)]
    sbatch: Vec<String>,
    /// Python with ogbench==1.2.2 for the evaluations (default: gas-etl's venv, created on first use).
    #[arg(long)]
    python: Option<PathBuf>,
}

/// Build one stage instance of a sweep (what each executor's job runs).
#[derive(clap::Args)]
struct ExecArgs {
    #[command(flatten)]
    sweep: SweepFile,
    /// The run of the sweep (its name in the sweep's plan).
    #[arg(long)]
    run: String,
    /// The stage to build.
    #[arg(long)]
    stage: String,
    /// The stage instance's content hash, as the plan gave it (refused if the files now give another).
    #[arg(long)]
    hash: String,
    /// Python with ogbench==1.2.2 for an evaluation (default: gas-etl's venv).
    #[arg(long)]
    python: Option<PathBuf>,
    /// Threads of a training stage (default: as `gas-etl run`).
    #[arg(long)]
    train_threads: Option<usize>,
}

impl Sweep {
    pub fn exec(self) -> Result<()> {
        match self.cmd {
            SweepCmd::Plan(a) => {
                print!("{}", a.sweep.plan()?.describe());
                Ok(())
            }
            SweepCmd::Run(a) => a.exec(),
            SweepCmd::Status(a) => status(&a.sweep.plan()?),
            SweepCmd::Cancel(a) => {
                let n = exec::cancel(&a.sweep.plan()?)?;
                println!("cancelled {n} jobs");
                Ok(())
            }
            SweepCmd::Results(a) => results(&a.sweep.plan()?),
            SweepCmd::Exec(a) => {
                let s = sweep::Sweep::load(&a.sweep.file)?;
                let plan = sweep::plan_runs(&s, &a.sweep.artifacts, Some(&a.run))?;
                let stage = a.stage.parse::<Stage>().map_err(anyhow::Error::msg)?;
                let opts = pipeline::RunOptions {
                    python: a.python,
                    train_threads: a.train_threads,
                    ..Default::default()
                };
                let summary =
                    exec::exec_instance(&plan, &a.run, stage, &a.hash, &opts, &show::CliReporter)?;
                show::summary(&summary);
                // the last line, which the local executor reads: whether this job built the instance
                let built = summary.stages.iter().any(|r| {
                    r.stage == stage
                        && matches!(r.status, pipeline::Status::Ran | pipeline::Status::Resumed)
                });
                println!(
                    "{} {stage} {}",
                    if built {
                        exec::BUILT_LINE
                    } else {
                        exec::FOUND_LINE
                    },
                    a.hash
                );
                Ok(())
            }
        }
    }
}

impl RunArgs {
    fn exec(self) -> Result<()> {
        let plan = self.sweep.plan()?;
        let exe = std::env::current_exe()?;
        let mut pass = Vec::new();
        if let Some(p) = &self.python {
            pass.extend(["--python".to_string(), p.display().to_string()]);
        }
        match self.executor {
            Executor::Local => {
                let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
                let jobs = self.jobs.unwrap_or(cores).max(1);
                if jobs > 1 {
                    // the jobs share the cores (one job alone keeps the trainers' own default)
                    pass.extend([
                        "--train-threads".to_string(),
                        (cores / jobs).max(1).to_string(),
                    ]);
                }
                let todo = plan.instances.iter().filter(|i| !i.done()).count();
                println!(
                    "sweep {}: {} runs, {} stage instances, {} to build, {jobs} at once",
                    plan.sweep.name,
                    plan.runs.len(),
                    plan.instances.len(),
                    todo
                );
                let (mut k, t0) = (0usize, std::time::Instant::now());
                let out = exec::run_local(&plan, &exe, jobs, &pass, &mut |e| match e {
                    exec::Event::Started(i) => {
                        println!("[{:>6.0} s] start  {}", t0.elapsed().as_secs_f64(), i.key())
                    }
                    exec::Event::Built(i, s, by_this) => {
                        k += 1;
                        println!(
                            "[{:>6.0} s] {} {} in {s:.0} s ({k}/{todo})",
                            t0.elapsed().as_secs_f64(),
                            if by_this { "built " } else { "found " },
                            i.key()
                        )
                    }
                    exec::Event::Failed(i, log, line) => println!(
                        "[{:>6.0} s] FAILED {}: {line} (log: {})",
                        t0.elapsed().as_secs_f64(),
                        i.key(),
                        log.display()
                    ),
                })?;
                println!(
                    "built {}, found built {}, failed {}, not started after a failure {}",
                    out.built, out.found, out.failed, out.blocked
                );
                results(&plan)?;
                if out.failed + out.blocked > 0 {
                    bail!(
                        "{} stage instances failed and {} were not started; fix: read the logs named above, then run the sweep again",
                        out.failed,
                        out.blocked
                    );
                }
                Ok(())
            }
            Executor::Slurm => {
                let o = exec::SlurmOptions {
                    partition: self.partition,
                    account: self.account,
                    qos: self.qos,
                    extra: self.sbatch,
                    resume: self.resume,
                };
                let list = exec::submit_slurm(&plan, &exe, &pass, &o)?;
                println!(
                    "sweep {}: {} stage jobs on Slurm (jobs: {}); results job {}",
                    plan.sweep.name,
                    list.jobs.len(),
                    plan.sweep.dir(&plan.artifacts).join("jobs.json").display(),
                    list.results
                        .as_deref()
                        .unwrap_or("(none: every evaluation is built)")
                );
                Ok(())
            }
        }
    }
}

fn status(plan: &Plan) -> Result<()> {
    let states = exec::status(plan)?;
    let mut counts = [0usize; 4];
    for (inst, st) in plan.instances.iter().zip(&states) {
        let (k, text) = match st {
            exec::State::Built => (0, "done".to_string()),
            exec::State::Queued { job, state } => {
                (1, format!("{} (job {job})", state.to_lowercase()))
            }
            exec::State::Failed { job, log, line } => (
                2,
                format!("failed (job {job}): {line} (log: {})", log.display()),
            ),
            exec::State::Missing => (3, "not submitted".to_string()),
        };
        counts[k] += 1;
        println!("{:<60} {text}", inst.key());
    }
    println!(
        "{} done, {} queued or running, {} failed, {} not submitted",
        counts[0], counts[1], counts[2], counts[3]
    );
    Ok(())
}

fn results(plan: &Plan) -> Result<()> {
    let (table, md_path, md) = sweep::results::write(plan)?;
    print!("{md}");
    println!("wrote {} and {}", table.display(), md_path.display());
    Ok(())
}

//! The executors of a sweep's stage instances: this machine (`--executor local`, N jobs at once) or Slurm
//! (`--executor slurm`, one job per instance with `afterok` dependencies), the sweep's status and cancelling
//! it. Both run each instance as the same command, `gas-etl sweep exec FILE --run ID --stage S --hash H`, which
//! is `gas-etl run` of the instance's first run until its stage: the bytes do not depend on the executor.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::{Instance, Plan, SweepError};
use crate::artifact;
use crate::pipeline::{self, Reporter, RunOptions, Stage, Summary};

/// The keys of `[slurm]` and `[slurm.<stage>]` in a sweep file: sbatch's `--cpus-per-task`, `--mem`, `--time`
/// and `--gpus`.
pub const SLURM_KEYS: [&str; 4] = ["cpus_per_task", "mem", "time", "gpus"];

fn executor_err(what: &str, msg: impl Into<String>, fix: impl Into<String>) -> SweepError {
    SweepError::Executor {
        what: what.to_string(),
        msg: msg.into(),
        fix: fix.into(),
    }
}

/// Build one instance: `gas-etl run` of run `run_id` until `stage`, after checking that the sweep file still
/// resolves it to `hash` (a job submitted before the file was edited would otherwise build something else).
pub fn exec_instance(
    plan: &Plan,
    run_id: &str,
    stage: Stage,
    hash: &str,
    opts: &RunOptions,
    rep: &dyn Reporter,
) -> Result<Summary, SweepError> {
    let r = plan
        .runs
        .iter()
        .position(|r| r.id == run_id)
        .ok_or_else(|| {
            executor_err(
                &plan.sweep.path.display().to_string(),
                format!("the sweep has no run {run_id}"),
                "resubmit the sweep (its file changed since this job was submitted)",
            )
        })?;
    let inst = plan.instance(r, stage);
    if inst.hash != hash {
        return Err(executor_err(
            &plan.sweep.path.display().to_string(),
            format!(
                "run {run_id}'s {stage} is now {} where the job was submitted for {hash}",
                inst.hash
            ),
            "the sweep's file or its pipelines changed since submission: cancel and resubmit the sweep",
        ));
    }
    let opts = RunOptions {
        artifacts: plan.artifacts.clone(),
        until: Some(stage),
        ..opts.clone()
    };
    Ok(pipeline::run(&plan.runs[r].pipeline, &opts, rep)?)
}

/// The log of an instance's job: `ARTIFACTS/sweeps/<name>/logs/<file>/<stage>-<hash>.log`.
pub fn log_path(plan: &Plan, inst: &Instance) -> PathBuf {
    plan.sweep
        .dir(&plan.artifacts)
        .join("logs")
        .join(&inst.file)
        .join(format!("{}-{}.log", inst.stage, inst.hash))
}

/// The command line that builds instance `i` (its first run), as the executors run it.
fn exec_args(plan: &Plan, i: usize, passthrough: &[String]) -> Vec<String> {
    let inst = &plan.instances[i];
    let run = &plan.runs[inst.runs[0]];
    let mut a = vec![
        "sweep".to_string(),
        "exec".to_string(),
        plan.sweep.path.display().to_string(),
        "--artifacts".to_string(),
        plan.artifacts.display().to_string(),
        "--run".to_string(),
        run.id.clone(),
        "--stage".to_string(),
        inst.stage.name().to_string(),
        "--hash".to_string(),
        inst.hash.clone(),
    ];
    a.extend(passthrough.iter().cloned());
    a
}

/// The start of the last line `gas-etl sweep exec` prints when it built its instance, and when it found the
/// instance built (by another sweep or run on the tree, which held the instance's lock).
pub const BUILT_LINE: &str = "sweep exec: built";
pub const FOUND_LINE: &str = "sweep exec: found built";

/// What the local executor reports as it goes.
pub enum Event<'a> {
    Started(&'a Instance),
    /// Built by its job (`true`) or found built by another builder while it waited (`false`), in seconds.
    Built(&'a Instance, f64, bool),
    Failed(&'a Instance, PathBuf, String),
}

/// What a local sweep did.
#[derive(Debug, Default, PartialEq)]
pub struct LocalOutcome {
    /// Instances built by this call's jobs.
    pub built: usize,
    /// Instances found built (before the start, or by another builder while a job waited for its lock).
    pub found: usize,
    pub failed: usize,
    /// Instances not started because an instance they read failed.
    pub blocked: usize,
}

/// The last line of `log` that names an error, or its last non-empty line.
pub fn last_error_line(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    lines
        .iter()
        .rev()
        .find(|l| l.to_lowercase().contains("error"))
        .or(lines.last())
        .map_or_else(|| "(empty log)".to_string(), |l| l.to_string())
}

/// Run the sweep's missing instances on this machine, `jobs` at once, each as `exe sweep exec ...` (with
/// `passthrough` arguments such as `--train-threads`) logging to [`log_path`]. An instance starts once every
/// instance it reads is built; a failed one blocks its dependants and the rest go on. SIGINT / SIGTERM stop the
/// jobs (training jobs write a checkpoint first) and return the signal's error.
pub fn run_local(
    plan: &Plan,
    exe: &Path,
    jobs: usize,
    passthrough: &[String],
    on: &mut dyn FnMut(Event<'_>),
) -> Result<LocalOutcome, SweepError> {
    #[derive(PartialEq)]
    enum St {
        Waiting,
        Running,
        Built,
        Failed,
    }
    let n = plan.instances.len();
    let mut state: Vec<St> = plan
        .instances
        .iter()
        .map(|i| if i.done() { St::Built } else { St::Waiting })
        .collect();
    let mut out = LocalOutcome {
        found: state.iter().filter(|s| **s == St::Built).count(),
        ..Default::default()
    };
    let mut running: Vec<(usize, Child, Instant)> = Vec::new();
    loop {
        if let Some(sig) = crate::interrupt::requested() {
            return Err(stop_all(&mut running, sig));
        }
        // start what can start
        for i in 0..n {
            if running.len() >= jobs.max(1) {
                break;
            }
            if state[i] != St::Waiting {
                continue;
            }
            let deps = &plan.instances[i].deps;
            if deps.iter().any(|&d| state[d] == St::Failed) {
                state[i] = St::Failed;
                out.blocked += 1;
                continue;
            }
            if !deps.iter().all(|&d| state[d] == St::Built) {
                continue;
            }
            let child = spawn_job(plan, i, exe, passthrough)?;
            on(Event::Started(&plan.instances[i]));
            state[i] = St::Running;
            running.push((i, child, Instant::now()));
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
        let mut k = 0;
        while k < running.len() {
            let finished = running[k].1.try_wait().map_err(|e| {
                executor_err(
                    "sweep",
                    format!("waiting for a job: {e}"),
                    "rerun the sweep",
                )
            })?;
            match finished {
                None => k += 1,
                Some(status) => {
                    let (i, _, t0) = running.swap_remove(k);
                    let inst = &plan.instances[i];
                    if status.success() && inst.done() {
                        state[i] = St::Built;
                        let by_this = built_by_this_job(plan, inst);
                        if by_this {
                            out.built += 1;
                        } else {
                            out.found += 1;
                        }
                        on(Event::Built(inst, t0.elapsed().as_secs_f64(), by_this));
                    } else {
                        state[i] = St::Failed;
                        out.failed += 1;
                        let log = log_path(plan, inst);
                        let line = last_error_line(&log);
                        on(Event::Failed(inst, log, line));
                    }
                }
            }
        }
    }
    Ok(out)
}

/// SIGTERM to every running job, wait for them, and the error the sweep stops with.
fn stop_all(running: &mut [(usize, Child, Instant)], sig: i32) -> SweepError {
    for (_, c, _) in running.iter_mut() {
        terminate(c);
    }
    for (_, c, _) in running.iter_mut() {
        let _ = c.wait();
    }
    executor_err(
        "sweep",
        format!(
            "stopped by {}; the interrupted instances keep their checkpoints",
            crate::interrupt::name(sig)
        ),
        "run the sweep again to continue",
    )
}

/// Start instance `i` as `exe sweep exec ...`, its output appended to its log.
fn spawn_job(
    plan: &Plan,
    i: usize,
    exe: &Path,
    passthrough: &[String],
) -> Result<Child, SweepError> {
    let log = log_path(plan, &plan.instances[i]);
    let dir = log.parent().expect("a log directory");
    std::fs::create_dir_all(dir).map_err(|e| artifact::ArtifactError::io(dir, e))?;
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log)
        .map_err(|e| artifact::ArtifactError::io(&log, e))?;
    let err = file
        .try_clone()
        .map_err(|e| artifact::ArtifactError::io(&log, e))?;
    Command::new(exe)
        .args(exec_args(plan, i, passthrough))
        .stdin(Stdio::null())
        .stdout(file)
        .stderr(err)
        .spawn()
        .map_err(|e| {
            executor_err(
                &exe.display().to_string(),
                format!("cannot start: {e}"),
                "check the gas-etl binary",
            )
        })
}

/// Whether the job's last word in its log is that it built the instance (not that it found it built).
fn built_by_this_job(plan: &Plan, inst: &Instance) -> bool {
    let log = std::fs::read_to_string(log_path(plan, inst)).unwrap_or_default();
    !log.lines()
        .rev()
        .find(|l| l.starts_with(BUILT_LINE) || l.starts_with(FOUND_LINE))
        .is_some_and(|l| l.starts_with(FOUND_LINE))
}

/// Ask a child to stop with SIGTERM (through kill(1): sending a signal from Rust needs `unsafe`), as Ctrl-C
/// would: training jobs write a checkpoint first.
fn terminate(c: &mut Child) {
    let _ = Command::new("kill")
        .arg("-TERM")
        .arg(c.id().to_string())
        .status();
}

/// `ARTIFACTS/sweeps/<name>/jobs.json`: the Slurm job of each submitted instance.
#[derive(Debug, Default, Serialize, Deserialize)]
pub struct JobList {
    /// Instance key (`<file>/<stage>/<hash>`) → job.
    pub jobs: BTreeMap<String, Job>,
    /// The job that writes the results once the evaluations are done.
    pub results: Option<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Job {
    pub id: String,
    pub log: PathBuf,
}

fn jobs_path(plan: &Plan) -> PathBuf {
    plan.sweep.dir(&plan.artifacts).join("jobs.json")
}

pub fn read_jobs(plan: &Plan) -> JobList {
    std::fs::read(jobs_path(plan))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default()
}

fn write_jobs(plan: &Plan, jobs: &JobList) -> Result<(), SweepError> {
    let p = jobs_path(plan);
    let dir = p.parent().expect("the sweep directory");
    std::fs::create_dir_all(dir).map_err(|e| artifact::ArtifactError::io(dir, e))?;
    let text = serde_json::to_string_pretty(jobs).expect("jobs serialise") + "\n";
    artifact::write_atomic(&p, text.as_bytes())?;
    Ok(())
}

/// Run a Slurm client command; a missing command or a failed one is an executor error naming it.
fn slurm(cmd: &str, args: &[String]) -> Result<String, SweepError> {
    let out = Command::new(cmd).args(args).output().map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            executor_err(
                cmd,
                "not installed (not on PATH)",
                "install Slurm's client commands (Debian: apt install slurm-client), or run with --executor local",
            )
        } else {
            executor_err(cmd, format!("cannot run: {e}"), "check the Slurm installation")
        }
    })?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        return Err(executor_err(
            cmd,
            format!("failed ({}): {}", out.status, err.trim().replace('\n', " ")),
            "check the options passed to Slurm and that the controller runs (scontrol ping)",
        ));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Refuse early, naming what is missing, when no Slurm controller answers.
pub fn check_slurm() -> Result<(), SweepError> {
    let ping = slurm("scontrol", &["ping".to_string()])?;
    if !ping.contains("UP") {
        return Err(executor_err(
            "scontrol ping",
            format!(
                "no Slurm controller answers ({})",
                ping.trim().replace('\n', " ")
            ),
            "start slurmctld (on one machine: scripts/slurm-local.sh start), or set SLURM_CONF to the cluster's slurm.conf",
        ));
    }
    Ok(())
}

/// The jobs of `ids` that Slurm still holds (pending, running, completing), with their state.
pub fn live_jobs(ids: &[&str]) -> Result<BTreeMap<String, String>, SweepError> {
    if ids.is_empty() {
        return Ok(BTreeMap::new());
    }
    let text = slurm(
        "squeue",
        &[
            "--noheader".into(),
            "--format=%i %T".into(),
            "--states=all".into(),
            format!("--jobs={}", ids.join(",")),
        ],
    )
    .or_else(|e| match e {
        // squeue refuses a list in which every job has left the controller's memory
        SweepError::Executor { ref msg, .. } if msg.contains("Invalid job id") => Ok(String::new()),
        other => Err(other),
    })?;
    Ok(text
        .lines()
        .filter_map(|l| l.split_once(' '))
        .filter(|(_, s)| {
            matches!(
                s.trim(),
                "PENDING"
                    | "RUNNING"
                    | "CONFIGURING"
                    | "COMPLETING"
                    | "REQUEUED"
                    | "RESIZING"
                    | "SUSPENDED"
            )
        })
        .map(|(i, s)| (i.to_string(), s.trim().to_string()))
        .collect())
}

/// sbatch options beyond the resources: pass-through from the command line.
#[derive(Debug, Clone, Default)]
pub struct SlurmOptions {
    pub partition: Option<String>,
    pub account: Option<String>,
    pub qos: Option<String>,
    /// More sbatch options, verbatim (`--exclusive`, `--constraint=avx512`).
    pub extra: Vec<String>,
    /// Submit only what is missing, keeping the jobs Slurm still holds (else a sweep with live jobs is refused).
    pub resume: bool,
}

/// A shell word (single-quoted unless it is plainly safe).
fn shell_word(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// Submit every instance not yet built as one Slurm job, with `--dependency=afterok:` on the jobs of the
/// instances it reads, and a last job that writes the results after the evaluations. Returns the job list.
pub fn submit_slurm(
    plan: &Plan,
    exe: &Path,
    passthrough: &[String],
    o: &SlurmOptions,
) -> Result<JobList, SweepError> {
    check_slurm()?;
    let cwd = std::env::current_dir().map_err(|e| {
        executor_err(
            "sweep",
            format!("no working directory: {e}"),
            "run from a directory that exists",
        )
    })?;
    let mut list = read_jobs(plan);
    let recorded: Vec<&str> = list.jobs.values().map(|j| j.id.as_str()).collect();
    let live = live_jobs(&recorded)?;
    if !live.is_empty() && !o.resume {
        return Err(executor_err(
            &plan.sweep.path.display().to_string(),
            format!("{} of its jobs are still queued or running", live.len()),
            "pass --resume to submit only what is missing, or `gas-etl sweep cancel` first",
        ));
    }
    let mut job_of: Vec<Option<String>> = vec![None; plan.instances.len()];
    let mut eval_jobs = Vec::new();
    for (i, inst) in plan.instances.iter().enumerate() {
        if inst.done() {
            continue;
        }
        // a job still completing (cancelled, or ending) is submitted again: if it does build its instance, the
        // new job finds it built under the instance's lock
        if let Some(j) = list.jobs.get(&inst.key())
            && live.get(&j.id).is_some_and(|s| s != "COMPLETING")
        {
            job_of[i] = Some(j.id.clone());
            if inst.stage == Stage::Eval {
                eval_jobs.push(j.id.clone());
            }
            continue;
        }
        let log = log_path(plan, inst);
        let deps: Vec<&str> = inst
            .deps
            .iter()
            .filter_map(|&d| job_of[d].as_deref())
            .collect();
        let id = submit_instance(plan, i, &deps, &log, (exe, passthrough, &cwd), o)?;
        if inst.stage == Stage::Eval {
            eval_jobs.push(id.clone());
        }
        list.jobs.insert(
            inst.key(),
            Job {
                id: id.clone(),
                log,
            },
        );
        job_of[i] = Some(id);
        // written after each submission, so that an error part-way leaves a list `cancel` and `--resume` can use
        write_jobs(plan, &list)?;
    }
    if !eval_jobs.is_empty() {
        list.results = Some(submit_results(plan, &eval_jobs, exe, &cwd, o)?);
        write_jobs(plan, &list)?;
    }
    Ok(list)
}

/// sbatch one instance's job (after the jobs `deps`, with the stage's resources; training jobs requeue and
/// resume from their checkpoints) and return its id.
fn submit_instance(
    plan: &Plan,
    i: usize,
    deps: &[&str],
    log: &Path,
    (exe, passthrough, cwd): (&Path, &[String], &Path),
    o: &SlurmOptions,
) -> Result<String, SweepError> {
    let inst = &plan.instances[i];
    let dir = log.parent().expect("a log directory");
    std::fs::create_dir_all(dir).map_err(|e| artifact::ArtifactError::io(dir, e))?;
    let name = format!("{}:{}", inst.stage, &inst.hash[..8]);
    let mut args = sbatch_args(plan, &name, log, cwd, o);
    args.extend(resources(plan, inst.stage));
    if matches!(inst.stage, Stage::TrainTdr | Stage::TrainPolicy) {
        // preempted or requeued: the job starts again and the trainer continues from its checkpoint
        args.push("--requeue".to_string());
    }
    if !deps.is_empty() {
        args.push(format!("--dependency=afterok:{}", deps.join(":")));
        args.push("--kill-on-invalid-dep=yes".to_string());
    }
    args.extend(o.extra.iter().cloned());
    let mut cmd = vec![shell_word(&exe.display().to_string())];
    cmd.extend(
        exec_args(plan, i, passthrough)
            .iter()
            .map(|a| shell_word(a)),
    );
    args.push(format!("--wrap=exec {}", cmd.join(" ")));
    let out = slurm("sbatch", &args)?;
    let id = out.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit() || c == '_') {
        return Err(executor_err(
            "sbatch",
            format!("answered {out:?}, not a job id"),
            "check the Slurm installation",
        ));
    }
    Ok(id)
}

/// sbatch the job that writes the sweep's results once every evaluation job has succeeded; its id.
fn submit_results(
    plan: &Plan,
    eval_jobs: &[String],
    exe: &Path,
    cwd: &Path,
    o: &SlurmOptions,
) -> Result<String, SweepError> {
    let log = plan
        .sweep
        .dir(&plan.artifacts)
        .join("logs")
        .join("results.log");
    let cmd = [
        shell_word(&exe.display().to_string()),
        "sweep".into(),
        "results".into(),
        shell_word(&plan.sweep.path.display().to_string()),
        "--artifacts".into(),
        shell_word(&plan.artifacts.display().to_string()),
    ];
    let mut args = sbatch_args(plan, "results", &log, cwd, o);
    args.push(format!("--dependency=afterok:{}", eval_jobs.join(":")));
    args.push("--kill-on-invalid-dep=yes".to_string());
    args.push(format!("--wrap=exec {}", cmd.join(" ")));
    let out = slurm("sbatch", &args)?;
    Ok(out.trim().split(';').next().unwrap_or("").to_string())
}

/// The sbatch options of every job of the sweep: its name (`gas:<sweep>:<what>`), working directory, log
/// (appended to, so that a requeued job's runs stay in one file) and the pass-through options.
fn sbatch_args(plan: &Plan, what: &str, log: &Path, cwd: &Path, o: &SlurmOptions) -> Vec<String> {
    let mut args = vec![
        "--parsable".to_string(),
        format!("--job-name=gas:{}:{what}", plan.sweep.name),
        format!("--chdir={}", cwd.display()),
        format!("--output={}", log.display()),
        "--open-mode=append".to_string(),
    ];
    for (flag, v) in [
        ("partition", &o.partition),
        ("account", &o.account),
        ("qos", &o.qos),
    ] {
        if let Some(v) = v {
            args.push(format!("--{flag}={v}"));
        }
    }
    args
}

/// sbatch's resource options for `stage`: the sweep file's `[slurm]`, then `[slurm.<stage>]`.
fn resources(plan: &Plan, stage: Stage) -> Vec<String> {
    let mut t = plan.sweep.slurm.get("default").cloned().unwrap_or_default();
    if let Some(s) = plan.sweep.slurm.get(stage.name()) {
        t.extend(s.clone());
    }
    SLURM_KEYS
        .iter()
        .filter_map(|k| {
            t.get(*k)
                .map(|v| format!("--{}={}", k.replace('_', "-"), super::value_text(v)))
        })
        .collect()
}

/// Where one instance stands.
#[derive(Debug, Clone, PartialEq)]
pub enum State {
    Built,
    /// Held by Slurm: its job id and state (PENDING, RUNNING, ...).
    Queued {
        job: String,
        state: String,
    },
    /// Submitted, gone from Slurm's queue, and not built: its job, log and the log's last error line.
    Failed {
        job: String,
        log: PathBuf,
        line: String,
    },
    /// Neither built nor submitted.
    Missing,
}

/// Every instance's state, from the tree and (when the sweep was submitted to Slurm) `squeue`.
pub fn status(plan: &Plan) -> Result<Vec<State>, SweepError> {
    let list = read_jobs(plan);
    let ids: Vec<&str> = list.jobs.values().map(|j| j.id.as_str()).collect();
    let live = if ids.is_empty() {
        BTreeMap::new()
    } else {
        live_jobs(&ids)?
    };
    Ok(plan
        .instances
        .iter()
        .map(|inst| {
            if inst.done() {
                return State::Built;
            }
            match list.jobs.get(&inst.key()) {
                None => State::Missing,
                Some(j) => match live.get(&j.id) {
                    Some(s) => State::Queued {
                        job: j.id.clone(),
                        state: s.clone(),
                    },
                    None => State::Failed {
                        job: j.id.clone(),
                        log: j.log.clone(),
                        line: last_error_line(&j.log),
                    },
                },
            }
        })
        .collect())
}

/// Cancel the sweep's jobs Slurm still holds, and wait (up to 2 minutes) until they have ended; returns how
/// many.
pub fn cancel(plan: &Plan) -> Result<usize, SweepError> {
    let list = read_jobs(plan);
    let mut ids: Vec<&str> = list.jobs.values().map(|j| j.id.as_str()).collect();
    ids.extend(list.results.as_deref());
    let live = live_jobs(&ids)?;
    if !live.is_empty() {
        slurm("scancel", &live.keys().cloned().collect::<Vec<_>>())?;
        // wait (a while) until they have left the queue: cancelled training jobs write their checkpoint first,
        // and a `--resume` right after should find them gone
        let ids: Vec<&str> = live.keys().map(String::as_str).collect();
        let t0 = Instant::now();
        while !live_jobs(&ids)?.is_empty() && t0.elapsed() < Duration::from_secs(120) {
            std::thread::sleep(Duration::from_millis(500));
        }
    }
    Ok(live.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shell_words_survive_the_shell() {
        assert_eq!(shell_word("a/b-c.toml"), "a/b-c.toml");
        assert_eq!(shell_word("seed=0,te.thresh=0.9"), "seed=0,te.thresh=0.9");
        assert_eq!(shell_word("it's here"), "'it'\\''s here'");
        assert_eq!(shell_word(""), "''");
    }

    #[test]
    fn the_last_error_line_is_found() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.log");
        std::fs::write(&p, "start\nError: train-tdr: bad thing\nbye\n\n").unwrap();
        assert_eq!(last_error_line(&p), "Error: train-tdr: bad thing");
        std::fs::write(&p, "a\nb\n").unwrap();
        assert_eq!(last_error_line(&p), "b");
        assert_eq!(last_error_line(&dir.path().join("none")), "(empty log)");
    }
}

//! `gas-etl run`: content-hashed stage directories, skipping what is up to date, the stage DAG (editing θ
//! reruns TE, cluster, graph and eval only), byte-identical tables from scratch, resuming an interrupted
//! training stage, and refusing bad pipeline files before any work.

mod common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::{python_with_ogbench, repo, run};
use gas_etl::pipeline::{self, Pipeline, RunOptions, Stage, Status};

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// A pipeline over the bundled 100-episode sample with a tiny budget.
fn tiny_pipeline(dir: &Path, thresh: f64, tdr_steps: u64) -> PathBuf {
    let text = format!(
        r#"
dataset = "pointmaze-medium-stitch-v0"
file = "pointmaze-medium-stitch-100ep"
data_dir = "{data}"

[tdr]
hidden = [32, 32]
batch = 64
steps = {tdr_steps}
expectile = 0.95
checkpoint_every = 50
val_every = 50

[te]
thresh = {thresh}

[policy]
hidden = [32, 32]
batch = 64
steps = 30
checkpoint_every = 10

[eval]
tasks = [1, 2]
episodes = 1
max_steps = 20
workers = 2

[profile.other.tdr]
seed = 3
"#,
        data = s(&repo().join("data"))
    );
    let p = dir.join("tiny.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// No stage lock file under the artifact directory `root`.
fn no_locks(root: &Path) -> bool {
    std::fs::read_dir(root.join(".locks")).map_or(true, |mut d| d.next().is_none())
}

fn statuses(sum: &pipeline::Summary) -> Vec<(Stage, Status)> {
    sum.stages
        .iter()
        .map(|r| (r.stage, r.status.clone()))
        .collect()
}

fn status_of(sum: &pipeline::Summary, st: Stage) -> Status {
    sum.stages
        .iter()
        .find(|r| r.stage == st)
        .unwrap()
        .status
        .clone()
}

#[test]
fn cached_reproducible_and_dag_aware() {
    let tmp = tempfile::tempdir().unwrap();
    let python = python_with_ogbench();
    // Without the OGBench python the evaluation cannot run; everything else is still checked.
    let until = if python.is_some() {
        None
    } else {
        Some(Stage::Graph)
    };
    let file = tiny_pipeline(tmp.path(), 0.99, 60);
    let p = Pipeline::load(&file, None, None, None).unwrap();
    let opts = |root: &str| RunOptions {
        artifacts: tmp.path().join(root),
        until,
        python: python.clone(),
        ..Default::default()
    };
    let a = pipeline::run(&p, &opts("a"), &pipeline::Quiet).unwrap();
    for (st, status) in statuses(&a) {
        let expect = if until.is_some_and(|u| st != u && !u.depends_on(st)) {
            Status::NotRun
        } else {
            Status::Ran
        };
        assert_eq!(status, expect, "{st}");
    }
    let g = a.graph.as_ref().expect("graph figures");
    assert!(g["nodes"].as_u64().unwrap() > 5 && g["edges"].as_u64().unwrap() > 0);
    if python.is_some() {
        let e = a.eval.as_ref().expect("eval figures");
        assert!(e["success"].is_number());
        assert_eq!(e["success_per_task"].as_object().unwrap().len(), 2);
    }
    // summary.json on disk, latest links
    let root = tmp.path().join("a/pointmaze-medium-stitch-100ep");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["stages"].as_array().unwrap().len(), 8);
    assert_eq!(summary["stages"][0]["status"], "ran");
    let graph_dir = root.join("graph/latest");
    assert_eq!(
        std::fs::canonicalize(&graph_dir).unwrap(),
        std::fs::canonicalize(&a.stages[5].dir).unwrap()
    );
    for f in [
        "nodes.parquet",
        "members.parquet",
        "edges.parquet",
        "stage.json",
    ] {
        assert!(graph_dir.join(f).exists(), "{f}");
    }

    // From scratch again, elsewhere: every table of every stage byte-identical (and ψ).
    let b = pipeline::run(&p, &opts("b"), &pipeline::Quiet).unwrap();
    let mut tables = 0;
    for (ra, rb) in a.stages.iter().zip(&b.stages) {
        if ra.status != Status::Ran {
            continue;
        }
        for e in std::fs::read_dir(&ra.dir).unwrap().flatten() {
            let name = e.file_name();
            if !name.to_string_lossy().ends_with(".parquet") {
                continue;
            }
            assert_eq!(
                std::fs::read(e.path()).unwrap(),
                std::fs::read(rb.dir.join(&name)).unwrap(),
                "{}: {name:?} differs between two runs from scratch",
                ra.stage
            );
            tables += 1;
        }
    }
    // transitions, embeddings, te, nodes, members, edges and the TDR's metrics at least
    assert!(tables >= 7, "{tables} tables compared");
    assert_eq!(a.stages[1].hash, b.stages[1].hash);
    assert_eq!(
        std::fs::read(a.stages[1].dir.join("model.bpk")).unwrap(),
        std::fs::read(b.stages[1].dir.join("model.bpk")).unwrap()
    );

    // Again on the same tree: everything up to date, within seconds.
    let t0 = Instant::now();
    let again = pipeline::run(&p, &opts("a"), &pipeline::Quiet).unwrap();
    assert!(t0.elapsed() < Duration::from_secs(5));
    for (st, status) in statuses(&again) {
        if status != Status::NotRun {
            assert_eq!(status, Status::UpToDate, "{st}");
        }
    }
    assert_eq!(
        again.graph, a.graph,
        "up-to-date stages report their figures"
    );

    // Editing θ_TE reruns TE, cluster, graph (and eval) only: the policy depends on ψ, not on the graph.
    let edited = tiny_pipeline(tmp.path(), 0.9, 60);
    let p2 = Pipeline::load(&edited, None, None, None).unwrap();
    let after = pipeline::run(&p2, &opts("a"), &pipeline::Quiet).unwrap();
    use Stage::*;
    for st in [Ingest, TrainTdr, Embed] {
        assert_eq!(status_of(&after, st), Status::UpToDate, "{st}");
    }
    for st in [TeFilter, Cluster, Graph] {
        assert_eq!(status_of(&after, st), Status::Ran, "{st}");
    }
    if python.is_some() {
        assert_eq!(status_of(&after, TrainPolicy), Status::UpToDate);
        assert_eq!(status_of(&after, Eval), Status::Ran);
    }
    // Both graphs stay, each under its own hash; latest names the new one.
    assert_ne!(after.stages[5].hash, a.stages[5].hash);
    assert!(a.stages[5].dir.join("edges.parquet").exists());
    assert_eq!(
        std::fs::read_link(root.join("graph/latest")).unwrap(),
        PathBuf::from(&after.stages[5].hash)
    );

    // --from embed reruns embed and what depends on it, --force one stage reruns just that one.
    let from = pipeline::run(
        &p2,
        &RunOptions {
            from: Some(Embed),
            until: Some(Graph),
            ..opts("a")
        },
        &pipeline::Quiet,
    )
    .unwrap();
    assert_eq!(status_of(&from, TrainTdr), Status::UpToDate);
    for st in [Embed, TeFilter, Cluster, Graph] {
        assert_eq!(status_of(&from, st), Status::Ran, "{st}");
    }
    assert_eq!(status_of(&from, TrainPolicy), Status::NotRun);
    let forced = pipeline::run(
        &p2,
        &RunOptions {
            force: vec![TeFilter],
            until: Some(Graph),
            ..opts("a")
        },
        &pipeline::Quiet,
    )
    .unwrap();
    assert_eq!(status_of(&forced, TeFilter), Status::Ran);
    assert_eq!(status_of(&forced, Cluster), Status::UpToDate);
    // One builder per stage instance: while a live process holds an instance's lock (this test, through its
    // own open file), a run that must build it waits; a lock file no live process holds (a killed run's,
    // whatever it names) is taken over at once; the lock file goes when the build is done.
    let ingest_only = || {
        pipeline::run(
            &p2,
            &RunOptions {
                until: Some(Ingest),
                force: vec![Ingest],
                ..opts("a")
            },
            &pipeline::Quiet,
        )
    };
    let ingest = &pipeline::instances(&p2, &tmp.path().join("a")).unwrap()[0];
    assert_eq!(ingest.stage, Ingest);
    let lock = root
        .join(".locks")
        .join(format!("ingest-{}.lock", ingest.hash));
    std::fs::create_dir_all(lock.parent().unwrap()).unwrap();
    std::fs::write(&lock, "pid 4242 on elsewhere\n").unwrap();
    let held = std::fs::File::open(&lock).unwrap();
    held.lock().unwrap();
    let released = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(1500));
        drop(held);
    });
    let t0 = Instant::now();
    ingest_only().unwrap();
    assert!(
        t0.elapsed() >= Duration::from_millis(1400),
        "the run waited for the holder"
    );
    released.join().unwrap();
    assert!(!lock.exists(), "the lock is released");
    for stale in [
        format!("pid {} on here\n", std::process::id()),
        "pid 999999999 on elsewhere\n".into(),
        String::new(),
    ] {
        std::fs::write(&lock, &stale).unwrap();
        let t0 = Instant::now();
        ingest_only().unwrap();
        assert!(t0.elapsed() < Duration::from_secs(60));
        assert!(!lock.exists(), "the lock is released");
    }
    // a profile changes the hashes of the stages it touches and of everything downstream
    let other = Pipeline::load(&file, Some("other"), None, None).unwrap();
    assert_eq!(other.tdr.seed, 3);
    assert_eq!(p.stage_config(Ingest), other.stage_config(Ingest));
    assert_ne!(p.stage_config(TrainTdr), other.stage_config(TrainTdr));
}

/// `gas-etl run FILE --until train-tdr --artifacts ROOT`.
fn until_tdr(file: &Path, root: &Path) -> Vec<String> {
    [
        "run",
        &s(file),
        "--until",
        "train-tdr",
        "--artifacts",
        &s(root),
    ]
    .map(String::from)
    .to_vec()
}

fn run_owned(args: &[String]) -> (i32, String, String) {
    run(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

/// A training stage stopped part-way resumes exactly. Killed outright (SIGKILL) it resumes from its last
/// periodic checkpoint (between two logged steps); stopped by SIGTERM (what `scancel` and Slurm's preemption
/// send) it writes a checkpoint at the step it is on, says so, exits with 143 and leaves no stage lock. Either
/// way the rerun ends with the weights and the metrics of an uninterrupted run.
/// Wait (at most 5 minutes) until `ready`, while `child` still runs.
fn wait_for(child: &mut std::process::Child, what: &str, ready: impl Fn() -> bool) {
    let t0 = Instant::now();
    while !ready() {
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "no {what} after 5 minutes"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before {what}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Send `child` SIG`signal` (`TERM`, `KILL`); its exit status and stderr (piped).
fn stop(mut child: std::process::Child, signal: &str) -> (std::process::ExitStatus, String) {
    let sent = std::process::Command::new("kill")
        .args([format!("-{signal}"), child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let status = child.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    (status, err)
}

#[test]
fn an_interrupted_training_stage_resumes_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tiny_pipeline(tmp.path(), 0.99, 2400);
    let args = |root: &Path| until_tdr(&file, root);
    let full = tmp.path().join("full");
    let (code, _, err) = run_owned(&args(&full));
    assert_eq!(code, 0, "{err}");
    let latest = |root: &Path, f: &str| {
        root.join("pointmaze-medium-stitch-100ep/train-tdr/latest")
            .join(f)
    };
    // the metrics rows (their speed column aside, a timing)
    let curve = |root: &Path| {
        let df = gas_etl::report::query::query_tables(
            &[("m", latest(root, "metrics.parquet"))],
            "SELECT step, loss, val_loss, mean_distance FROM m ORDER BY step",
        )
        .unwrap();
        gas_etl::report::query::render(&df, 100_000)
    };
    for signal in ["KILL", "TERM"] {
        let cut = tmp.path().join(signal);
        let root = cut.join("pointmaze-medium-stitch-100ep");
        let stage_dir = root.join("train-tdr");
        let mut child = common::bin()
            .args(args(&cut))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // once training runs (a periodic checkpoint exists in the unfinished stage directory), stop it
        let checkpointed = || {
            std::fs::read_dir(&stage_dir).ok().is_some_and(|rd| {
                rd.flatten().any(|e| {
                    e.file_name().to_string_lossy().ends_with(".partial")
                        && e.path().join("checkpoints/latest").exists()
                })
            })
        };
        wait_for(&mut child, "a checkpoint", checkpointed);
        let (status, err) = stop(child, signal);
        if signal == "TERM" {
            assert_eq!(status.code(), Some(143), "{err}");
            let last = err.trim().lines().last().unwrap_or_default().to_string();
            assert!(
                last.contains("stopped by SIGTERM") && last.contains("resume"),
                "{err}"
            );
            assert!(no_locks(&root), "a lock file left behind");
        }
        let (code, out, err) = run_owned(&args(&cut));
        assert_eq!(code, 0, "{signal}: {err}");
        assert!(
            out.lines()
                .any(|l| l.starts_with("train-tdr") && l.contains("resumed")),
            "{signal}: {out}"
        );
        assert_eq!(
            std::fs::read(latest(&full, "model.bpk")).unwrap(),
            std::fs::read(latest(&cut, "model.bpk")).unwrap(),
            "{signal}: resumed ψ differs from the uninterrupted one"
        );
        assert_eq!(
            curve(&full),
            curve(&cut),
            "{signal}: the resumed run's metrics differ"
        );
    }
}

/// The live processes (zombies aside) whose environment holds `mark` (`NAME=value`).
fn marked(mark: &str) -> Vec<String> {
    std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().parse::<u32>().is_ok())
        .filter(|e| {
            std::fs::read(e.path().join("environ"))
                .is_ok_and(|env| env.split(|b| *b == 0).any(|v| v == mark.as_bytes()))
        })
        .filter(|e| {
            std::fs::read_to_string(e.path().join("stat")).is_ok_and(|st| {
                st.rsplit(')')
                    .next()
                    .is_some_and(|r| !r.trim_start().starts_with('Z'))
            })
        })
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect()
}

/// SIGTERM during the evaluation: no new episode starts, the bridges close, and gas-etl says so and exits with
/// 143, leaving no stage lock, no `.partial` evaluation and no bridge process behind.
#[test]
fn sigterm_during_evaluation_stops_it_cleanly() {
    let Some(python) = python_with_ogbench() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let base = std::fs::read_to_string(tiny_pipeline(tmp.path(), 0.99, 20)).unwrap();
    let file = tmp.path().join("long-eval.toml");
    std::fs::write(
        &file,
        base.replace("episodes = 1", "episodes = 200")
            .replace("max_steps = 20", "max_steps = 200"),
    )
    .unwrap();
    let arts = tmp.path().join("arts");
    let root = arts.join("pointmaze-medium-stitch-100ep");
    // a mark in the environment, which the bridges inherit: how their processes are found afterwards
    let mark = format!("GAS_TEST_MARK={}", s(tmp.path()));
    let mut child = common::bin()
        .args([
            "run",
            &s(&file),
            "--artifacts",
            &s(&arts),
            "--python",
            &s(&python),
        ])
        .env("GAS_TEST_MARK", s(tmp.path()))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let evaluating = || {
        std::fs::read_dir(root.join("eval"))
            .into_iter()
            .flatten()
            .flatten()
            .any(|e| e.file_name().to_string_lossy().ends_with(".partial"))
    };
    wait_for(&mut child, "the evaluation", evaluating);
    assert!(
        !marked(&mark).is_empty(),
        "the run's processes are not found by their mark"
    );
    std::thread::sleep(Duration::from_secs(3)); // episodes under way
    let (status, err) = stop(child, "TERM");
    assert_eq!(status.code(), Some(143), "{err}");
    let last = err.trim().lines().last().unwrap_or_default().to_string();
    assert!(
        last.contains("stopped by SIGTERM after") && last.contains("episodes"),
        "{err}"
    );
    assert!(no_locks(&root), "a lock file left behind");
    assert!(!evaluating(), "an evaluation .partial left behind");
    let left = marked(&mark);
    assert!(
        left.is_empty(),
        "processes of the run left running: {left:?}"
    );
}

/// A data file that is a zip archive without the dataset's arrays fails the ingest stage with one line naming
/// the missing key, and leaves no `.partial` (nor an empty stage directory) behind.
#[test]
fn a_zip_without_the_arrays_leaves_nothing_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    std::fs::create_dir_all(&data).unwrap();
    common::write_npz(
        &data.join("pointmaze-medium-stitch-100ep.npz"),
        &[("readme", common::npy(&[1], &[0u8]))],
    );
    let file = tmp.path().join("z.toml");
    let text = std::fs::read_to_string(tiny_pipeline(tmp.path(), 0.99, 10)).unwrap();
    let text = text.replace(&s(&repo().join("data")), &s(&data));
    std::fs::write(&file, text).unwrap();
    let arts = tmp.path().join("arts");
    let (code, _, err) = run(&["run", &s(&file), "--artifacts", &s(&arts)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("missing key `observations`"), "{err}");
    let root = arts.join("pointmaze-medium-stitch-100ep");
    assert!(
        !root.join("ingest").exists(),
        "the ingest stage left {:?}",
        common::files_in(&root)
    );
    assert!(no_locks(&root));
}

/// Paths that are not UTF-8 are refused before any work: the run's JSON records (summary.json, stage.json)
/// cannot hold them, and the run used to panic after its stages had run.
#[test]
fn non_utf8_paths_are_refused_before_any_work() {
    use std::os::unix::ffi::OsStrExt;
    let tmp = tempfile::tempdir().unwrap();
    let file = tiny_pipeline(tmp.path(), 0.99, 10);
    let p = Pipeline::load(&file, None, None, None).unwrap();
    let arts = tmp.path().join(std::ffi::OsStr::from_bytes(b"art-\xff"));
    let opts = RunOptions {
        artifacts: arts.clone(),
        until: Some(Stage::Ingest),
        ..Default::default()
    };
    let err = pipeline::run(&p, &opts, &pipeline::Quiet)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("not valid UTF-8") && err.contains("--artifacts") && err.contains("fix:"),
        "{err}"
    );
    assert!(!arts.exists(), "the run created its artifact directory");
}

/// A bridge that dies (here one that exits at once) ends the run with one clear error and exit 2, not a silent
/// SIGPIPE death: no `.partial` evaluation directory and no stage lock are left behind. A closed standard
/// output still ends a command quietly.
#[test]
fn a_dead_bridge_is_reported_and_leaves_nothing_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tiny_pipeline(tmp.path(), 0.99, 10);
    let arts = tmp.path().join("arts");
    let (code, out, err) = run(&[
        "run",
        &s(&file),
        "--artifacts",
        &s(&arts),
        "--python",
        "/bin/true",
    ]);
    assert_eq!(code, 2, "{out}{err}");
    let last = err.trim().lines().last().unwrap_or_default();
    assert!(
        last.starts_with("error:") && last.contains("/bin/true"),
        "{err}"
    );
    let root = arts.join("pointmaze-medium-stitch-100ep");
    assert!(no_locks(&root), "a lock file left behind");
    if let Ok(entries) = std::fs::read_dir(root.join("eval")) {
        for e in entries.flatten() {
            assert!(
                !e.file_name().to_string_lossy().ends_with(".partial"),
                "{:?} left behind",
                e.path()
            );
        }
    }
    // a long answer into `head -c 10`: the reader goes away early and gas-etl stops without a panic message,
    // with the status of a SIGPIPE death
    let (code, _, err) = run(&[
        "run",
        &s(&file),
        "--artifacts",
        &s(&arts),
        "--until",
        "graph",
    ]);
    assert_eq!(code, 0, "{err}");
    let sh = format!(
        "{} query {} 'SELECT * FROM transitions' --max-rows 1000000 | head -c 10 >/dev/null; echo \"status ${{PIPESTATUS[0]}}\"",
        env!("CARGO_BIN_EXE_gas-etl"),
        root.display()
    );
    let o = std::process::Command::new("bash")
        .args(["-c", &sh])
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(stdout.trim(), "status 141", "{stderr}");
}

#[test]
fn bad_pipeline_files_are_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let base = std::fs::read_to_string(tiny_pipeline(tmp.path(), 0.99, 10)).unwrap();
    let cases: [(&str, String, &[&str]); 12] = [
        (
            "unknown key",
            base.replace("expectile = 0.95", "expectyle = 0.95"),
            &["[tdr]", "expectyle"],
        ),
        (
            "bad value",
            base.replace("thresh = 0.99", "thresh = 5"),
            &["[te]", "fix"],
        ),
        (
            "wrong type",
            base.replace("steps = 10\n", "steps = \"many\"\n"),
            &["[tdr]", "steps"],
        ),
        (
            "missing data",
            base.replace(
                "file = \"pointmaze-medium-stitch-100ep\"",
                "file = \"nope\"",
            ),
            &["nope.npz", "--data-dir"],
        ),
        (
            "unknown dataset",
            base.replace("pointmaze-medium-stitch-v0", "minigrid-v0"),
            &["unknown dataset", "minigrid-v0"],
        ),
        (
            "inexact dataset",
            base.replace("pointmaze-medium-stitch-v0", "pointmaze-nosuch-v0"),
            &[
                "unknown dataset",
                "pointmaze-nosuch-v0",
                "did you mean pointmaze-",
            ],
        ),
        (
            "stray section",
            format!("{base}\n[planner]\nx = 1\n"),
            &["unknown key `planner`"],
        ),
        (
            "task out of range",
            base.replace("tasks = [1, 2]", "tasks = [1, 99]"),
            &["tasks", "task 99", "1 to 5"],
        ),
        (
            "nan",
            base.replace("expectile = 0.95", "expectile = nan"),
            &["[tdr]", "expectile", "not a finite number"],
        ),
        (
            "inf",
            base.replace("expectile = 0.95", "expectile = 0.95\nlr = inf"),
            &["[tdr]", "lr", "not a finite number"],
        ),
        (
            "layers too wide for the machine",
            base.replacen("hidden = [32, 32]", "hidden = [60000, 60000]", 1),
            &["[tdr]", "hidden", "GB to train"],
        ),
        (
            "batch too large for the machine",
            base.replacen("batch = 64", "batch = 100000000", 1),
            &["[tdr]", "batch", "GB to train"],
        ),
    ];
    for (what, text, needles) in cases {
        let f = tmp.path().join("bad.toml");
        std::fs::write(&f, text).unwrap();
        let arts = tmp.path().join("arts");
        let (code, _, err) = run(&["run", &s(&f), "--artifacts", &s(&arts)]);
        assert_eq!(code, 2, "{what}: {err}");
        assert_eq!(err.lines().count(), 1, "{what}: one line: {err}");
        assert!(err.contains("bad.toml"), "{what}: names the file: {err}");
        for n in needles {
            assert!(err.contains(n), "{what}: {err}");
        }
        assert!(
            !arts.join("pointmaze-medium-stitch-100ep/ingest").exists(),
            "{what}: nothing written"
        );
    }
    let good = tmp.path().join("tiny.toml");
    let (code, _, err) = run(&["run", &s(&good), "--profile", "fast"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("[profile.fast]") && err.contains("other"),
        "{err}"
    );
    let (code, _, err) = run(&["run", &s(&good), "--until", "clustering"]);
    assert_eq!(code, 2);
    assert!(err.contains("unknown stage"), "{err}");
}

#[test]
fn every_pipeline_file_loads_with_each_profile() {
    let dir = repo().join("pipelines");
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        if path.ends_with("profiles.toml") {
            continue;
        }
        let profiles = Pipeline::profile_names(&path).unwrap();
        assert!(
            profiles.iter().any(|p| p == "cpu") && profiles.iter().any(|p| p == "paper"),
            "{}",
            path.display()
        );
        let base = Pipeline::load(&path, None, None, None).unwrap();
        for name in &profiles {
            let p = Pipeline::load(&path, Some(name), None, None)
                .unwrap_or_else(|e| panic!("{} --profile {name}: {e}", path.display()));
            if name == "paper" {
                assert_eq!(p.tdr, base.tdr, "{}: paper = base", path.display());
                assert_eq!(p.policy, base.policy, "{}: paper = base", path.display());
            }
            if name == "cpu" {
                // a 2-core budget: at most 200k steps' worth of samples at batch 256 (a fifth of the paper's
                // 1M steps at a quarter of its batch), so a smaller batch may take more steps
                let samples = |steps: u64, batch: usize| steps * batch as u64;
                assert!(
                    samples(p.tdr.steps, p.tdr.batch) <= 200_000 * 256
                        && samples(p.policy.steps, p.policy.batch) <= 200_000 * 256,
                    "{}: --profile cpu trains {} / {} steps at batch {} / {}",
                    path.display(),
                    p.tdr.steps,
                    p.policy.steps,
                    p.tdr.batch,
                    p.policy.batch
                );
                assert!(p.tdr.hidden.iter().all(|&w| w <= 256));
            }
        }
    }
    // The README's demo reads the bundled sample.
    let demo = Pipeline::load(
        &dir.join("pointmaze-medium-stitch.toml"),
        Some("demo"),
        None,
        None,
    )
    .unwrap();
    assert!(demo.data_files().0.starts_with("data") && repo().join(demo.data_files().0).exists());
}

/// A finished stage whose table was damaged since (truncated here) is rebuilt, not reported up to date, and
/// `validate` refuses a table whose bytes no longer match its manifest.
#[test]
fn damaged_tables_are_rebuilt_and_fail_validation() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tiny_pipeline(tmp.path(), 0.99, 20);
    let p = Pipeline::load(&file, None, None, None).unwrap();
    let opts = RunOptions {
        artifacts: tmp.path().join("arts"),
        until: Some(Stage::Embed),
        ..Default::default()
    };
    pipeline::run(&p, &opts, &pipeline::Quiet).unwrap();
    let table = tmp
        .path()
        .join("arts/pointmaze-medium-stitch-100ep/embed/latest/embeddings.parquet");
    let good = std::fs::read(&table).unwrap();
    // a bit flipped in the middle: still a readable Parquet file for many readers, but not the bytes written
    let mut bad = good.clone();
    let mid = bad.len() / 2;
    for b in &mut bad[mid..mid + 64] {
        *b = 0;
    }
    std::fs::write(&table, &bad).unwrap();
    let (code, _, err) = run(&["validate", &s(&table)]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("sha256") && err.contains("fix:"), "{err}");
    // truncated: the next run rebuilds embed (and only embed) to the same bytes
    std::fs::write(&table, &good[..good.len() / 3]).unwrap();
    let again = pipeline::run(&p, &opts, &pipeline::Quiet).unwrap();
    assert_eq!(status_of(&again, Stage::Embed), Status::Ran);
    assert_eq!(status_of(&again, Stage::TrainTdr), Status::UpToDate);
    assert_eq!(std::fs::read(&table).unwrap(), good, "rebuilt bytes differ");
    let (code, _, err) = run(&["validate", &s(&table)]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn raising_the_steps_continues_the_shorter_run_with_the_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let opts = |root: &str| RunOptions {
        artifacts: tmp.path().join(root),
        until: Some(Stage::TrainTdr),
        ..Default::default()
    };
    let tdr = |sum: &pipeline::Summary| {
        sum.stages
            .iter()
            .find(|r| r.stage == Stage::TrainTdr)
            .unwrap()
            .clone()
    };
    let short = Pipeline::load(&tiny_pipeline(tmp.path(), 0.99, 100), None, None, None).unwrap();
    let long_file = tiny_pipeline(tmp.path(), 0.99, 200);
    let long = Pipeline::load(&long_file, None, None, None).unwrap();
    let first = pipeline::run(&short, &opts("a"), &pipeline::Quiet).unwrap();
    let a = pipeline::run(&long, &opts("a"), &pipeline::Quiet).unwrap();
    let r = tdr(&a);
    assert_eq!(r.status, Status::Resumed);
    assert_eq!(r.figures["resumed_from"], 100);
    assert_eq!(r.figures["continued_from"], tdr(&first).hash.as_str());
    assert_eq!(r.figures["steps"], 200);
    // the same bytes as a 200-step run from scratch, whose metrics rows it also has
    let b = pipeline::run(&long, &opts("b"), &pipeline::Quiet).unwrap();
    assert_eq!(tdr(&b).status, Status::Ran);
    assert_eq!(tdr(&b).hash, r.hash);
    let read = |dir: &Path, f: &str| std::fs::read(dir.join(f)).unwrap();
    let (continued, fresh) = (r.dir.clone(), tdr(&b).dir);
    for f in [
        "model.bpk",
        "checkpoints/step-0000000200/target.bpk",
        "checkpoints/step-0000000200/optim.bpk",
    ] {
        assert!(read(&continued, f) == read(&fresh, f), "{f} differs");
    }
    let rows = |dir: &Path| {
        let st: serde_json::Value = serde_json::from_slice(&read(dir, "state.json")).unwrap();
        st["metrics"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| (m["step"].clone(), m["val_loss"].clone()))
            .collect::<Vec<_>>()
    };
    assert_eq!(rows(&continued), rows(&fresh));
    // other settings (another seed) or --force start from scratch
    let other = Pipeline::load(&long_file, Some("other"), None, None).unwrap();
    let c = pipeline::run(&other, &opts("a"), &pipeline::Quiet).unwrap();
    assert_eq!(tdr(&c).status, Status::Ran);
    assert!(!tdr(&c).figures.contains_key("continued_from"));
    let forced = RunOptions {
        force: vec![Stage::TrainTdr],
        ..opts("b")
    };
    let short_forced = pipeline::run(&short, &opts("b"), &pipeline::Quiet).unwrap();
    assert_eq!(tdr(&short_forced).status, Status::Ran);
    let d = pipeline::run(&long, &forced, &pipeline::Quiet).unwrap();
    assert_eq!(tdr(&d).status, Status::Ran);
    assert!(read(&tdr(&d).dir, "model.bpk") == read(&continued, "model.bpk"));
}

//! `gas-etl sweep`: a sweep's runs share their stage instances (each built once, by one job, whatever else
//! works on the tree), its tables equal plain `gas-etl run`s of the same settings byte for byte, its results
//! table and mean ± std are right, and the same sweep on Slurm (a real single-node cluster, started by
//! `scripts/slurm-local.sh`) gives the same bytes, with a cancelled training job resuming to the same weights.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::{bin, python_with_ogbench, repo, run};
use gas_etl::pipeline::Stage;
use gas_etl::sweep;

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// A pipeline over the bundled 100-episode sample with a tiny budget (as in tests/pipeline.rs).
fn tiny_pipeline(dir: &Path, name: &str, tdr_steps: u64, extra: &str) -> PathBuf {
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

[policy]
hidden = [32, 32]
batch = 64
steps = 30
checkpoint_every = 10

[eval]
tasks = [1, 2]
episodes = 1
max_steps = 20
workers = 1
{extra}
"#,
        data = s(&repo().join("data"))
    );
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn sweep_file(dir: &Path, name: &str, pipeline: &Path, seeds: &str, axes: &str) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(
        &p,
        format!(
            "pipelines = [\"{}\"]\nseeds = {seeds}\n{axes}\n[slurm]\ncpus_per_task = 1\ntime = \"00:20:00\"\n",
            s(pipeline)
        ),
    )
    .unwrap();
    p
}

/// The tiny pipeline and a sweep over it of 2 seeds × 2 θ_TE values (`grid.toml`).
fn grid(dir: &Path) -> (PathBuf, PathBuf) {
    let pipe = tiny_pipeline(dir, "tiny.toml", 100, "");
    let file = sweep_file(
        dir,
        "grid",
        &pipe,
        "[1, 2]",
        "[axes]\n\"te.thresh\" = [0.9, 0.99]",
    );
    (pipe, file)
}

/// Every finished instance directory of `stage` under `root`.
fn built(root: &Path, stage: Stage) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(root.join(stage.name()))
        .map(|d| {
            d.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| !p.is_symlink() && p.join("stage.json").is_file())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// The bytes of every table (and the weights) of an instance directory, by file name.
fn contents(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        if name.ends_with(".parquet") || name.ends_with(".bpk") {
            out.insert(name, std::fs::read(&p).unwrap());
        }
    }
    out
}

/// `key: value` pairs of the local executor's last line, e.g. `built 23, found built 0, ...`.
fn counts(stdout: &str) -> (usize, usize, usize) {
    let line = stdout
        .lines()
        .find(|l| l.starts_with("built "))
        .unwrap_or_else(|| panic!("no count line in {stdout}"));
    let nums: Vec<usize> = line
        .split(|c: char| !c.is_ascii_digit())
        .filter(|t| !t.is_empty())
        .map(|t| t.parse().unwrap())
        .collect();
    (nums[0], nums[1], nums[2])
}

#[test]
fn a_sweep_builds_each_instance_once_and_matches_plain_runs() {
    let Some(python) = python_with_ogbench() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let (_, file) = grid(tmp.path());
    let arts = tmp.path().join("a");
    // the plan: 2 seeds × 2 θ_TE share one ingest, and ψ and the policy per seed
    let plan = sweep::plan(&sweep::Sweep::load(&file).unwrap(), &arts).unwrap();
    assert_eq!(plan.runs.len(), 4);
    let per_stage = |st: Stage| plan.instances.iter().filter(|i| i.stage == st).count();
    let expect = [
        (Stage::Ingest, 1),
        (Stage::TrainTdr, 2),
        (Stage::Embed, 2),
        (Stage::TeFilter, 4),
        (Stage::Cluster, 4),
        (Stage::Graph, 4),
        (Stage::TrainPolicy, 2),
        (Stage::Eval, 4),
    ];
    for (st, n) in expect {
        assert_eq!(per_stage(st), n, "{st}");
    }
    let (code, out, err) = run(&[
        "sweep",
        "run",
        &s(&file),
        "--artifacts",
        &s(&arts),
        "--jobs",
        "2",
        "--python",
        &s(&python),
    ]);
    assert_eq!(code, 0, "{out}\n{err}");
    assert_eq!(counts(&out), (23, 0, 0), "{out}");
    let root = arts.join("pointmaze-medium-stitch-100ep");
    for (st, n) in expect {
        assert_eq!(built(&root, st).len(), n, "{st} directories");
    }
    // a run of the sweep equals a plain `gas-etl run` with the same settings, byte for byte
    let plain_pipe = tiny_pipeline(tmp.path(), "plain.toml", 100, "");
    let mut text = std::fs::read_to_string(&plain_pipe).unwrap();
    text = text
        .replace("[tdr]\n", "[tdr]\nseed = 2\n")
        .replace("[policy]\n", "[policy]\nseed = 2\n")
        + "\n[te]\nthresh = 0.99\n\n[cluster]\nseed = 2\n";
    std::fs::write(&plain_pipe, text).unwrap();
    let plain = tmp.path().join("plain");
    let (code, out2, err2) = run(&[
        "run",
        &s(&plain_pipe),
        "--artifacts",
        &s(&plain),
        "--python",
        &s(&python),
    ]);
    assert_eq!(code, 0, "{out2}\n{err2}");
    let r = plan
        .runs
        .iter()
        .position(|r| r.id == "pointmaze-medium-stitch-100ep/seed=2,te.thresh=0.99")
        .expect("the run");
    for st in Stage::ALL {
        let inst = plan.instance(r, st);
        let twin = plain
            .join("pointmaze-medium-stitch-100ep")
            .join(st.name())
            .join(&inst.hash);
        assert!(
            twin.join("stage.json").is_file(),
            "{st}: the plain run has the same instance hash"
        );
        assert_eq!(contents(&inst.dir), contents(&twin), "{st}: same bytes");
    }
    // results.parquet: 4 runs × 2 tasks, and the Markdown's means are the table's
    let dir = arts.join("sweeps").join("grid");
    let (code, q, qe) = run(&[
        "query",
        &s(&dir),
        "SELECT \"te.thresh\" AS th, task, count(*) AS n, avg(success) AS m FROM results GROUP BY th, task ORDER BY th, task",
    ]);
    assert_eq!(code, 0, "{q}\n{qe}");
    let rows: Vec<&str> = q.lines().skip(2).filter(|l| !l.contains("rows")).collect();
    assert_eq!(rows.len(), 4, "{q}");
    let md = std::fs::read_to_string(dir.join("results.md")).unwrap();
    let results = gas_etl::sweep::results::collect(&plan);
    assert_eq!(results.len(), 4);
    for th in ["0.9", "0.99"] {
        let overall: Vec<f64> = results
            .iter()
            .filter(|x| plan.runs[x.run].id.ends_with(&format!("te.thresh={th}")))
            .map(|x| x.success.unwrap())
            .collect();
        let (m, sd, n) = gas_etl::sweep::results::mean_std(&overall).unwrap();
        assert_eq!(n, 2);
        let cell = format!("**{m:.1} ± {:.1}**", sd.unwrap());
        let row = md
            .lines()
            .find(|l| l.starts_with(&format!("| {th} | 2 |")))
            .unwrap_or_else(|| panic!("no row for {th} in\n{md}"));
        assert!(row.contains(&cell), "{row} lacks {cell}");
    }
    // the report page: success against θ_TE with error bars over the seeds, and the tables
    let page = std::fs::read_to_string(dir.join("report/index.html")).unwrap();
    assert!(
        page.contains("<img src=\"axis-0.png\"") && page.contains("te.thresh"),
        "{page}"
    );
    let png = std::fs::read(dir.join("report/axis-0.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let lines = gas_etl::sweep::results::axis_lines(&plan, &results);
    assert_eq!(lines.len(), 1);
    assert_eq!(lines[0].2.len(), 1, "one line (no other axis)");
    assert_eq!(
        lines[0].2[0].1.iter().map(|p| p.0).collect::<Vec<_>>(),
        [0.9, 0.99]
    );
    // a second run finds every instance built, in seconds
    let t0 = Instant::now();
    let (code, out, err) = run(&[
        "sweep",
        "run",
        &s(&file),
        "--artifacts",
        &s(&arts),
        "--python",
        &s(&python),
    ]);
    assert_eq!(code, 0, "{out}\n{err}");
    assert_eq!(counts(&out), (0, 23, 0), "{out}");
    println!(
        "sweep overhead with every instance built: {:.2} s",
        t0.elapsed().as_secs_f64()
    );
}

#[test]
fn bad_sweeps_are_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let pipe = tiny_pipeline(tmp.path(), "tiny.toml", 100, "");
    let arts = tmp.path().join("a");
    for (axes, expect) in [
        ("[axes]\n\"te.thres\" = [0.9]", "unknown field `thres`"),
        (
            "[axes]\n\"tee.thresh\" = [0.9]",
            "`tee.thresh` is no setting",
        ),
        (
            "[axes]\n\"te.thresh\" = [\"high\"]",
            "[te] thresh = \"high\": invalid type",
        ),
    ] {
        let file = sweep_file(tmp.path(), "bad", &pipe, "[0]", axes);
        let (code, out, err) = run(&["sweep", "plan", &s(&file), "--artifacts", &s(&arts)]);
        assert_eq!(code, 2, "{out}{err}");
        assert!(
            err.contains(&s(&file)) && err.contains(expect) && err.contains("fix:"),
            "{err}"
        );
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
    // a missing data file: refused, nothing written under the tree
    let missing = tmp.path().join("missing.toml");
    std::fs::write(
        &missing,
        std::fs::read_to_string(&pipe).unwrap().replace(
            "pointmaze-medium-stitch-100ep",
            "pointmaze-medium-stitch-7ep",
        ),
    )
    .unwrap();
    let file = sweep_file(tmp.path(), "nodata", &missing, "[0]", "");
    let (code, _, err) = run(&["sweep", "run", &s(&file), "--artifacts", &s(&arts)]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("does not exist") && err.contains("fix:"),
        "{err}"
    );
    assert!(
        !arts.join("sweeps").exists(),
        "nothing written for a refused sweep"
    );
    // Slurm's commands not installed (a PATH without them): one line naming what is missing, nothing submitted
    let ok = sweep_file(tmp.path(), "ok", &pipe, "[0]", "");
    let empty = tmp.path().join("empty-path");
    std::fs::create_dir_all(&empty).unwrap();
    let out = bin()
        .args([
            "sweep",
            "run",
            &s(&ok),
            "--artifacts",
            &s(&arts),
            "--executor",
            "slurm",
        ])
        .env("PATH", &empty)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("scontrol: not installed") && err.contains("fix:"),
        "{err}"
    );
    assert!(
        !arts.join("sweeps/ok/jobs.json").exists(),
        "nothing submitted"
    );
}

#[test]
fn two_sweeps_on_one_tree_build_each_instance_once() {
    let Some(python) = python_with_ogbench() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let pipe = tiny_pipeline(tmp.path(), "tiny.toml", 300, "");
    let arts = tmp.path().join("a");
    let files = [
        sweep_file(tmp.path(), "one", &pipe, "[5]", ""),
        sweep_file(tmp.path(), "two", &pipe, "[5]", ""),
    ];
    let children: Vec<_> = files
        .iter()
        .map(|f| {
            bin()
                .args([
                    "sweep",
                    "run",
                    &s(f),
                    "--artifacts",
                    &s(&arts),
                    "--jobs",
                    "1",
                    "--python",
                    &s(&python),
                ])
                .env("RUST_LOG", "error")
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let outs: Vec<_> = children
        .into_iter()
        .map(|c| c.wait_with_output().unwrap())
        .collect();
    let mut total_built = 0;
    for o in &outs {
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{text}\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        let (b, f, failed) = counts(&text);
        assert_eq!(failed, 0);
        assert_eq!(b + f, 8, "{text}");
        total_built += b;
    }
    assert_eq!(
        total_built, 8,
        "each of the 8 instances built by exactly one of the two sweeps"
    );
    let root = arts.join("pointmaze-medium-stitch-100ep");
    for st in Stage::ALL {
        assert_eq!(built(&root, st).len(), 1, "{st}");
    }
    assert!(
        std::fs::read_dir(root.join(".locks"))
            .unwrap()
            .next()
            .is_none(),
        "no lock file left behind"
    );
}

/// Poll `gas-etl sweep status` until every instance is done (or `limit` passes).
fn wait_done(file: &Path, arts: &Path, limit: Duration) -> String {
    let t0 = Instant::now();
    loop {
        let (code, out, err) = run(&["sweep", "status", &s(file), "--artifacts", &s(arts)]);
        assert_eq!(code, 0, "{out}{err}");
        let last = out.lines().last().unwrap_or("").to_string();
        assert!(!out.contains("failed (job"), "a job failed:\n{out}");
        if last.contains(" 0 queued") && last.contains(" 0 not submitted") {
            return out;
        }
        assert!(t0.elapsed() < limit, "not done after {limit:?}:\n{out}");
        std::thread::sleep(Duration::from_secs(2));
    }
}

/// The same sweep on a real Slurm cluster: one job per instance with afterok dependencies, the same bytes as the
/// local executor, and a training job cancelled mid-way that resumes, with `--resume`, to the weights of an
/// uninterrupted run. Required when GAS_TEST_SLURM is set (`.ci/run` starts the cluster and sets it).
#[test]
fn slurm_sweep_matches_local_and_resumes_a_cancelled_job() {
    let required = std::env::var_os("GAS_TEST_SLURM").is_some();
    let up = std::process::Command::new("scontrol")
        .arg("ping")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).contains("UP"));
    if !up {
        assert!(
            !required,
            "GAS_TEST_SLURM is set but no Slurm controller answers `scontrol ping`"
        );
        eprintln!(
            "SKIP slurm_sweep: no Slurm controller (scripts/slurm-local.sh start; .ci/run starts one)"
        );
        return;
    }
    let Some(python) = python_with_ogbench() else {
        assert!(
            !required,
            "GAS_TEST_SLURM is set but no python with ogbench"
        );
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let (_, file) = grid(tmp.path());
    let (slurm_arts, local_arts) = (tmp.path().join("slurm"), tmp.path().join("local"));
    let (code, out, err) = run(&[
        "sweep",
        "run",
        &s(&file),
        "--artifacts",
        &s(&slurm_arts),
        "--executor",
        "slurm",
        "--python",
        &s(&python),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let status = wait_done(&file, &slurm_arts, Duration::from_secs(900));
    assert!(status.contains("23 done"), "{status}");
    // the results job ran after the evaluations
    let results = slurm_arts.join("sweeps/grid/results.parquet");
    let t0 = Instant::now();
    while !results.exists() && t0.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_secs(1));
    }
    assert!(results.exists(), "the results job wrote results.parquet");
    let (code, out, err) = run(&[
        "sweep",
        "run",
        &s(&file),
        "--artifacts",
        &s(&local_arts),
        "--python",
        &s(&python),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let plan = sweep::plan(&sweep::Sweep::load(&file).unwrap(), &slurm_arts).unwrap();
    let local = sweep::plan(&sweep::Sweep::load(&file).unwrap(), &local_arts).unwrap();
    for (a, b) in plan.instances.iter().zip(&local.instances) {
        assert_eq!(a.hash, b.hash);
        assert_eq!(
            contents(&a.dir),
            contents(&b.dir),
            "{}: same bytes on Slurm and locally",
            a.key()
        );
    }
    // cancel a training job mid-way, resume, and get the uninterrupted weights
    let long = tiny_pipeline(tmp.path(), "long.toml", 20000, "");
    let file = sweep_file(tmp.path(), "resume", &long, "[0]", "");
    let arts = tmp.path().join("cancel");
    let (code, out, err) = run(&[
        "sweep",
        "run",
        &s(&file),
        "--artifacts",
        &s(&arts),
        "--executor",
        "slurm",
        "--python",
        &s(&python),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let plan = sweep::plan(&sweep::Sweep::load(&file).unwrap(), &arts).unwrap();
    let tdr = plan.instance(0, Stage::TrainTdr);
    let partial = tdr.dir.with_file_name(format!("{}.partial", tdr.hash));
    let t0 = Instant::now();
    while !partial
        .join("checkpoints")
        .read_dir()
        .is_ok_and(|mut d| d.next().is_some())
    {
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "train-tdr wrote no checkpoint"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let (code, out, err) = run(&["sweep", "cancel", &s(&file), "--artifacts", &s(&arts)]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(!tdr.done(), "cancelled before it finished");
    let (code, out, err) = run(&[
        "sweep",
        "run",
        &s(&file),
        "--artifacts",
        &s(&arts),
        "--executor",
        "slurm",
        "--resume",
        "--python",
        &s(&python),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    wait_done(&file, &arts, Duration::from_secs(900));
    let plain = tmp.path().join("plain");
    let (code, out, err) = run(&[
        "run",
        &s(&long),
        "--artifacts",
        &s(&plain),
        "--until",
        "train-tdr",
        "--python",
        &s(&python),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let twin = plain
        .join("pointmaze-medium-stitch-100ep/train-tdr")
        .join(&tdr.hash);
    let weights = |d: &Path| {
        std::fs::read(d.join("model.bpk")).unwrap_or_else(|e| {
            let (_, st, _) = run(&["sweep", "status", &s(&file), "--artifacts", &s(&arts)]);
            panic!(
                "{}: {e}; the tree has {:?}; status:\n{st}",
                d.display(),
                std::fs::read_dir(d.parent().unwrap())
                    .map(|r| r.map(|e| e.unwrap().file_name()).collect::<Vec<_>>())
            )
        })
    };
    assert_eq!(
        weights(&tdr.dir),
        weights(&twin),
        "resumed weights equal the uninterrupted run's"
    );
}

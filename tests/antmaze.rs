//! AntMaze over the bundled samples (real output of OGBench's generator with the Ant expert in `experts/`):
//! the 29-d ant observations and the explore layout through ingest, an AntMaze file refused by a PointMaze
//! pipeline before any work, and a tiny-budget run evaluated in the real `antmaze-large-navigate-v0`.

mod common;

use std::path::Path;

use common::*;

fn query(root: &Path, sql: &str) -> String {
    let (code, out, err) = run(&["query", root.to_str().unwrap(), sql]);
    assert_eq!(code, 0, "query {sql}: {err}");
    out
}

/// The one value of a one-row, one-column answer (the printed table's last data line).
/// The one stage directory of `stage` under a pipeline's root that holds `file`.
fn stage_dir(root: &Path, stage: &str, file: &str) -> std::path::PathBuf {
    std::fs::read_dir(root.join(stage))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.join(file).exists())
        .unwrap_or_else(|| panic!("a {stage} stage directory with {file}"))
}

fn scalar(root: &Path, sql: &str) -> f64 {
    let out = query(root, sql);
    let line = out
        .lines()
        .rev()
        .find(|l| l.trim().parse::<f64>().is_ok())
        .unwrap_or_else(|| panic!("no number in the answer to {sql}:\n{out}"));
    line.trim().parse().unwrap()
}

#[test]
fn ant_samples_ingest_with_the_ant_widths_and_their_layouts() {
    // navigate: 4 episodes of 1001 steps; explore: 4 of 501 (the regular layout drops each last row)
    for (file, dataset, rows, episodes) in [
        (
            "antmaze-large-navigate-4ep.npz",
            "antmaze-large-navigate-v0",
            4000,
            4,
        ),
        (
            "antmaze-large-explore-4ep.npz",
            "antmaze-large-explore-v0",
            2000,
            4,
        ),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let (code, out, err) = run(&[
            "ingest",
            "--input",
            sample(file).to_str().unwrap(),
            "--dataset",
            dataset,
            "--out",
            dir.path().to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{file}: {err}");
        assert!(out.contains(&format!("{rows} transitions")), "{out}");
        let table = dir.path().join("transitions.parquet");
        let (code, out, err) = run(&["validate", table.to_str().unwrap()]);
        assert_eq!(code, 0, "{err}");
        assert!(
            out.contains(&format!("{rows} rows, {episodes} trajectories")),
            "{out}"
        );
        let (code, out, _) = run(&["inspect", table.to_str().unwrap()]);
        assert_eq!(code, 0);
        for needle in [
            "observation",
            "29",
            "action",
            "8",
            "qpos",
            "15",
            "qvel",
            "14",
        ] {
            assert!(out.contains(needle), "{file}: no `{needle}` in\n{out}");
        }
    }
}

/// `gas-etl run pipelines/PIPELINE.toml` over the antmaze-large-navigate sample in `data/`: exit code, stderr.
fn run_on_navigate_sample(pipeline: &str, artifacts: &Path) -> (i32, String) {
    let file = repo().join(format!("pipelines/{pipeline}.toml"));
    let data = repo().join("data");
    let (code, _, err) = run(&[
        "run",
        file.to_str().unwrap(),
        "--data-dir",
        data.to_str().unwrap(),
        "--file-stem",
        "antmaze-large-navigate-4ep",
        "--artifacts",
        artifacts.to_str().unwrap(),
    ]);
    (code, err)
}

#[test]
fn an_antmaze_file_under_a_pointmaze_pipeline_is_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let artifacts = dir.path().join("artifacts");
    let (code, err) = run_on_navigate_sample("pointmaze-medium-stitch", &artifacts);
    assert_ne!(code, 0);
    for needle in [
        "antmaze-large-navigate-4ep.npz",
        "`observations`",
        "[29]",
        "[2]",
        "antmaze-*",
        "fix:",
    ] {
        assert!(err.contains(needle), "no `{needle}` in: {err}");
    }
    assert_eq!(err.trim().lines().count(), 1, "one error line: {err}");
    let written: Vec<String> = std::fs::read_dir(&artifacts)
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    assert!(written.is_empty(), "nothing may be written: {written:?}");

    // the CLI ingest checks the same when told the dataset
    let (code, _, err) = run(&[
        "ingest",
        "--input",
        sample("pointmaze-medium-stitch-100ep.npz")
            .to_str()
            .unwrap(),
        "--dataset",
        "antmaze-large-navigate-v0",
        "--out",
        dir.path().join("t").to_str().unwrap(),
    ]);
    assert_ne!(code, 0);
    assert!(err.contains("[2]") && err.contains("[29]"), "{err}");
    assert!(!dir.path().join("t/transitions.parquet").exists());
}

#[test]
fn an_antmaze_file_of_another_maze_or_kind_of_data_is_refused_at_ingest() {
    // the large maze's navigate data under the medium maze's pipeline: same widths, other positions
    let dir = tempfile::tempdir().unwrap();
    let artifacts = dir.path().join("artifacts");
    let (code, err) = run_on_navigate_sample("antmaze-medium-navigate", &artifacts);
    assert_ne!(code, 0);
    for needle in [
        "antmaze-large-navigate-4ep.npz",
        "outside the medium maze",
        "data of the large maze",
        "not a antmaze-medium-navigate-v0 dataset",
        "fix:",
    ] {
        assert!(err.contains(needle), "no `{needle}` in: {err}");
    }
    let ingest = artifacts.join("antmaze-large-navigate-4ep/ingest");
    assert!(
        files_in(&ingest).is_empty(),
        "no ingest output may stay: {:?}",
        files_in(&ingest)
    );

    // explore data (episodes of 501 steps) named as navigate data of its own maze (1001)
    let (code, _, err) = run(&[
        "ingest",
        "--input",
        sample("antmaze-large-explore-4ep.npz").to_str().unwrap(),
        "--dataset",
        "antmaze-large-navigate-v0",
        "--out",
        dir.path().join("t").to_str().unwrap(),
    ]);
    assert_ne!(code, 0);
    for needle in [
        "antmaze-large-explore-4ep.npz",
        "100% of its 4 episodes are 501 steps long, as OGBench's explore data of the large maze",
        "navigate episodes are 1001",
    ] {
        assert!(err.contains(needle), "no `{needle}` in: {err}");
    }
    assert!(!dir.path().join("t/transitions.parquet").exists());
}

/// A tiny budget cannot walk the ant to a goal; what is checked is that every stage takes the 29-d states and
/// the real ant environment answers through the bridge: one row per episode, the environment's own success
/// flag, per-step trajectories in the maze's xy range.
#[test]
fn a_tiny_antmaze_run_is_evaluated_in_the_real_ant_environment() {
    let Some(py) = python_with_ogbench() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let file = tiny_pipeline(
        dir.path(),
        "antmaze-large-navigate-v0",
        "antmaze-large-navigate-4ep",
        r#"
[policy]
hidden = [32, 32]
batch = 64
steps = 100
checkpoint_every = 100

[eval]
tasks = [1, 4]
episodes = 1
max_steps = 60
save_trajectories = true
"#,
    );
    let artifacts = dir.path().join("artifacts");
    let (code, out, err) = run(&[
        "run",
        file.to_str().unwrap(),
        "--artifacts",
        artifacts.to_str().unwrap(),
        "--python",
        py.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}\n{err}");
    let root = artifacts.join("antmaze-large-navigate-4ep");
    assert_eq!(scalar(&root, "select count(*) as n from eval"), 2.0);
    let ok = scalar(
        &root,
        "select sum(case when success = true or success = false then 1 else 0 end) as n from eval",
    );
    assert_eq!(ok, 2.0, "success is the environment's boolean flag");
    assert_eq!(
        scalar(&root, "select max(steps) as n from eval"),
        60.0,
        "an unsuccessful episode runs to max_steps"
    );
    // trajectories: one row per step of each episode, xy inside the large maze (cells of 4 m, 12 × 9)
    let rows = scalar(&root, "select count(*) as n from trajectories");
    assert!((120.0..=122.0).contains(&rows), "{rows} trajectory rows");
    let inside = scalar(
        &root,
        "select sum(case when x > -6 and x < 42 and y > -6 and y < 30 then 1 else 0 end) as n from trajectories",
    );
    assert_eq!(inside, rows, "the ant stays in the maze");
    // ψ quality with the ant's xy through the maze
    let tdr = stage_dir(&root, "train-tdr", "stage.json");
    let ingest = stage_dir(&root, "ingest", "transitions.parquet");
    let (code, out, err) = run(&[
        "tdr-eval",
        "--tdr",
        tdr.to_str().unwrap(),
        "--transitions",
        ingest.join("transitions.parquet").to_str().unwrap(),
        "--dataset",
        "antmaze-large-navigate-v0",
        "--sources",
        "20",
        "--goals",
        "5",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.to_lowercase().contains("spearman"), "{out}");
    // the policy alone, from validation states put back into the real ant environment
    let policy = stage_dir(&root, "train-policy", "stage.json");
    let (code, out, err) = run(&[
        "subgoal-eval",
        "--policy",
        policy.to_str().unwrap(),
        "--tdr",
        tdr.to_str().unwrap(),
        "--transitions",
        ingest.join("val/transitions.parquet").to_str().unwrap(),
        "--env",
        "antmaze-large-navigate-v0",
        "--trials",
        "3",
        "--ahead",
        "5",
        "--python",
        py.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let r: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(
        (r["trials"].as_u64(), r["budget"].as_u64()),
        (Some(3), Some(10)),
        "{r}"
    );
    assert!(
        r["restore_error"].as_f64().unwrap() < 1e-4,
        "the environment shows the dataset's observation of the restored state: {r}"
    );
    let success = r["success"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&success), "{r}");
}

//! `scripts/ogbench-generate.sh` and `python/merge_shards.py` on bad input: a missing or incomplete Ant expert
//! folder, shards that do not merge, and a generator stopped half-way. None may leave a file that looks complete.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::*;

fn script() -> std::path::PathBuf {
    repo().join("scripts/ogbench-generate.sh")
}

fn generate(args: &[&str], envs: &[(&str, &Path)]) -> (i32, String) {
    let mut c = Command::new("bash");
    c.arg(script()).args(args);
    for (k, v) in envs {
        c.env(k, v);
    }
    let out = c.output().expect("bash runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_missing_or_incomplete_expert_folder_names_the_files_it_needs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let o = out.to_str().unwrap();
    // no folder at all
    let none = dir.path().join("no-experts");
    let (code, err) = generate(
        &["antmaze-large-navigate-v0", "--out", o],
        &[("GAS_OGBENCH_EXPERTS", &none)],
    );
    assert_ne!(code, 0);
    for needle in [
        "no folder",
        "ant/flags.json",
        "params_400000.pkl",
        "GAS_OGBENCH_EXPERTS",
    ] {
        assert!(err.contains(needle), "no `{needle}` in: {err}");
    }
    // a folder without flags.json
    let partial = dir.path().join("partial");
    std::fs::create_dir_all(partial.join("ant")).unwrap();
    std::fs::write(partial.join("ant/params_400000.pkl"), b"x").unwrap();
    let (code, err) = generate(
        &["antmaze-medium-stitch-v0", "--out", o],
        &[("GAS_OGBENCH_EXPERTS", &partial)],
    );
    assert_ne!(code, 0);
    assert!(err.contains("has no flags.json"), "{err}");
    // flags.json but no checkpoint
    std::fs::remove_file(partial.join("ant/params_400000.pkl")).unwrap();
    std::fs::write(partial.join("ant/flags.json"), b"{}").unwrap();
    let (code, err) = generate(
        &["antmaze-large-explore-v0", "--out", o],
        &[("GAS_OGBENCH_EXPERTS", &partial)],
    );
    assert_ne!(code, 0);
    assert!(
        err.contains("no params_<step>.pkl") && err.contains("params_400000.pkl"),
        "{err}"
    );
    assert!(!out.exists(), "nothing may be written");
    // a shard count that does not divide the episodes
    let (code, err) = generate(
        &[
            "antmaze-large-navigate-v0",
            "--episodes",
            "30",
            "--shards",
            "2",
            "--out",
            o,
        ],
        &[],
    );
    assert_ne!(code, 0);
    assert!(err.contains("multiple of 20"), "{err}");
}

/// Two shard pairs; `width` is the second shard's observation width, `cut` drops its last terminal.
fn shards(dir: &Path, width: usize, cut: bool) -> Vec<String> {
    let mut paths = Vec::new();
    for (i, w) in [(0, 3), (1, width)] {
        for suffix in ["", "-val"] {
            let rows = 6u64; // two episodes of three steps
            let obs: Vec<f32> = (0..rows as usize * w).map(|v| v as f32).collect();
            let mut term = vec![false, false, true, false, false, true];
            if cut && i == 1 {
                term[5] = false;
            }
            let term: Vec<u8> = term.into_iter().map(u8::from).collect();
            let p = dir.join(format!("shard{i}{suffix}.npz"));
            write_npz(
                &p,
                &[
                    ("observations", npy(&[rows, w as u64], &obs)),
                    ("terminals", npy(&[rows], &term)),
                ],
            );
            if suffix.is_empty() {
                paths.push(p.to_str().unwrap().to_string());
            }
        }
    }
    paths
}

fn merge(py: &Path, out: &Path, shard_paths: &[String]) -> (i32, String) {
    let o = Command::new(py)
        .arg(repo().join("python/merge_shards.py"))
        .args(["--out", out.to_str().unwrap(), "--max-episode-steps", "3"])
        .args(shard_paths)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn shards_that_do_not_merge_are_refused_and_nothing_is_written() {
    let Some(py) = python_with_pyarrow() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("merged.npz");
    let good = shards(dir.path(), 3, false);
    let (code, err) = merge(&py, &out, &good);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("4 episodes from 2 shards"), "{err}");
    assert!(out.exists() && dir.path().join("merged-val.npz").exists());
    std::fs::remove_file(&out).unwrap();
    std::fs::remove_file(dir.path().join("merged-val.npz")).unwrap();

    let wide = shards(dir.path(), 4, false);
    let (code, err) = merge(&py, &out, &wide);
    assert_ne!(code, 0);
    assert!(
        err.contains("shard1.npz") && err.contains("observations") && err.contains("[4]"),
        "{err}"
    );
    let cut = shards(dir.path(), 3, true);
    let (code, err) = merge(&py, &out, &cut);
    assert_ne!(code, 0);
    assert!(err.contains("not a terminal"), "{err}");
    assert!(!out.exists() && !dir.path().join("merged-val.npz").exists());
    // a shard with a key the other lacks (a scene shard with its button states beside one without)
    let mut keyed = shards(dir.path(), 3, false);
    let odd = dir.path().join("shard-buttons.npz");
    let term: Vec<u8> = vec![0, 0, 1, 0, 0, 1];
    write_npz(
        &odd,
        &[
            ("observations", npy(&[6, 3], &[0f32; 18])),
            ("terminals", npy(&[6], &term)),
            ("button_states", npy(&[6, 2], &[0i64; 12])),
        ],
    );
    std::fs::copy(&odd, dir.path().join("shard-buttons-val.npz")).unwrap();
    keyed[1] = odd.to_str().unwrap().to_string();
    let (code, err) = merge(&py, &out, &keyed);
    assert_ne!(code, 0);
    assert!(
        err.contains("shard-buttons.npz") && err.contains("button_states"),
        "{err}"
    );
    assert!(!out.exists() && !dir.path().join("merged-val.npz").exists());
}

/// PointMaze needs no expert, so this runs wherever the ogbench venv is: a generator stopped half-way (SIGTERM
/// to the script, or SIGKILL) leaves no NAME.npz in the output folder.
#[test]
fn a_generator_stopped_half_way_leaves_no_complete_looking_file() {
    let Some(py) = python_with_ogbench() else {
        return;
    };
    let venv = py.parent().and_then(Path::parent).unwrap().to_path_buf();
    for signal in ["TERM", "KILL"] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out");
        let log = dir.path().join("log");
        let mut child = Command::new("bash")
            .arg(script())
            .args(["pointmaze-medium-navigate-v0", "--episodes", "200", "--out"])
            .arg(&out)
            .env("GAS_VENV", &venv)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let start = Instant::now();
        loop {
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            if text.contains("running (in") {
                break;
            }
            assert!(
                child.try_wait().unwrap().is_none(),
                "the script ended early: {text}"
            );
            assert!(
                start.elapsed() < Duration::from_secs(300),
                "no start: {text}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
        std::thread::sleep(Duration::from_secs(2));
        let status = Command::new("kill")
            .args([format!("-{signal}"), child.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
        let _ = child.wait();
        std::thread::sleep(Duration::from_millis(500));
        let left: Vec<String> = std::fs::read_dir(&out)
            .map(|d| {
                d.flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        assert!(
            left.iter().all(|f| f.starts_with(".ogbench-gen.")),
            "SIG{signal}: only a hidden temp folder may remain, found {left:?}"
        );
        if signal == "TERM" {
            assert!(
                left.is_empty(),
                "SIGTERM cleans up its temp folder: {left:?}"
            );
        }
        // a SIGKILLed script cannot stop its generator: end it so the test leaves nothing running
        let _ = Command::new("pkill")
            .args([
                "-KILL",
                "-f",
                "--",
                &format!("--save_path={}", out.display()),
            ])
            .status();
    }
}

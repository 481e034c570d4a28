//! The OGBench bridge: the real environment through `python/ogbench_bridge.py`, and the client's handling of a
//! bridge that hangs, dies or speaks another protocol.

mod common;

use std::path::{Path, PathBuf};
use std::time::Duration;

use common::python_with_ogbench;
use gas_etl::eval::env::{Bridge, EnvError, bridge_script};

#[test]
fn real_pointmaze_episode_through_the_bridge() {
    let Some(py) = python_with_ogbench() else {
        return;
    };
    let mut b = Bridge::start(
        &py,
        &bridge_script(),
        "pointmaze-medium-navigate-v0",
        Duration::from_secs(120),
    )
    .unwrap();
    assert_eq!(
        (b.info.obs_dim, b.info.action_dim, b.info.num_tasks),
        (2, 2, 5)
    );
    assert_eq!(b.info.max_episode_steps, 1000);
    assert_eq!(b.info.ogbench, "1.2.2");
    let r = b.reset(1, 0).unwrap();
    assert_eq!((r.obs.len(), r.goal.len()), (2, 2));
    // same seed, same start
    let again = b.reset(1, 0).unwrap();
    assert_eq!(r.obs, again.obs);
    // walk straight at the goal for a few steps: the distance must shrink
    let d0 = ((r.goal[0] - r.obs[0]).powi(2) + (r.goal[1] - r.obs[1]).powi(2)).sqrt();
    let mut obs = r.obs.clone();
    for _ in 0..20 {
        let dir = [r.goal[0] - obs[0], r.goal[1] - obs[1]];
        let n = (dir[0].powi(2) + dir[1].powi(2)).sqrt().max(1e-6);
        let s = b.step(&[dir[0] / n, dir[1] / n]).unwrap();
        assert!(!s.success);
        obs = s.obs;
    }
    let d1 = ((r.goal[0] - obs[0]).powi(2) + (r.goal[1] - obs[1]).powi(2)).sqrt();
    assert!(
        d1 < d0,
        "moving towards the goal did not bring it closer: {d0} → {d1}"
    );
    // a wrong action size is reported by the bridge, which keeps serving
    let e = b.step(&[0.0; 5]).unwrap_err();
    assert!(matches!(e, EnvError::Remote { .. }), "{e}");
    assert!(b.step(&[0.0, 0.0]).is_ok());
}

#[test]
fn a_scene_dataset_state_is_restored_with_its_buttons() {
    let Some(py) = python_with_ogbench() else {
        return;
    };
    use gas_etl::artifact::{self, table};
    let dir = tempfile::tempdir().unwrap();
    let npz = common::sample("scene-play-2ep.npz");
    let (code, _, err) = common::run(&[
        "ingest",
        "--input",
        npz.to_str().unwrap(),
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let t = dir.path().join("transitions.parquet");
    let (mut obs, mut qpos, mut qvel, mut buttons) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut d, mut wp, mut wv, mut wb) = (0, 0, 0, 0);
    for b in artifact::read_batches_parallel(&t, 1 << 16).unwrap() {
        d = table::extend_f32_list(&b, "observation", &mut obs).unwrap();
        wp = table::extend_f32_list(&b, "qpos", &mut qpos).unwrap();
        wv = table::extend_f32_list(&b, "qvel", &mut qvel).unwrap();
        wb = table::extend_i64_list(&b, "button_states", &mut buttons).unwrap();
    }
    assert_eq!((d, wb), (40, 2));
    let mut b = Bridge::start(
        &py,
        &bridge_script(),
        "scene-play-v0",
        Duration::from_secs(120),
    )
    .unwrap();
    // one seed, one episode: the goal too (OGBench builds it with two random settling steps of the arm)
    let first = b.reset(1, 3).unwrap();
    let again = b.reset(1, 3).unwrap();
    assert_eq!((&first.obs, &first.goal), (&again.obs, &again.goal));
    let mut other = Bridge::start(
        &py,
        &bridge_script(),
        "scene-play-v0",
        Duration::from_secs(120),
    )
    .unwrap();
    assert_eq!(
        other.reset(1, 3).unwrap().goal,
        first.goal,
        "another bridge process, the same goal"
    );
    // rows whose buttons differ from the task's start: the restored observation must show the dataset's buttons
    let rows: Vec<usize> = (0..obs.len() / d).step_by(97).take(6).collect();
    for &i in &rows {
        b.reset(1, 0).unwrap();
        let got = b
            .set_state(
                &qpos[i * wp..(i + 1) * wp],
                &qvel[i * wv..(i + 1) * wv],
                Some(&buttons[i * wb..(i + 1) * wb]),
            )
            .unwrap();
        let want = &obs[i * d..(i + 1) * d];
        // every value but the gripper's contact force (index 18), which depends on the controller's last
        // command, not on the state
        let err = got
            .iter()
            .zip(want)
            .enumerate()
            .filter(|(j, _)| *j != 18)
            .map(|(_, (a, b))| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(err < 1e-4, "row {i}: restored observation off by {err}");
        assert!((0.0..=1.0).contains(&got[18]));
    }
    assert!(
        rows.iter()
            .any(|&i| buttons[i * wb..(i + 1) * wb] != [0, 0]),
        "some sampled row has a pressed button"
    );
}

fn fake(dir: &Path, name: &str, body: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, body).unwrap();
    p
}

const HELLO: &str = r#"import sys, json, time
print(json.dumps({"protocol": "gas-bridge/1", "env": sys.argv[1], "obs_dim": 2, "action_dim": 2, "num_tasks": 5, "max_episode_steps": 10, "ogbench": "fake"}), flush=True)
"#;

#[test]
fn a_hung_bridge_times_out_and_a_dead_one_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let py = PathBuf::from("python3");
    // a hung bridge that started a process of its own: both are gone once the timeout ends it
    let child_pid = dir.path().join("child.pid");
    let hang = fake(
        dir.path(),
        "hang.py",
        &format!(
            "{HELLO}\nimport subprocess\np = subprocess.Popen(['sleep', '300'])\nopen({:?}, 'w').write(str(p.pid))\n\
             sys.stdin.readline()\ntime.sleep(60)\n",
            child_pid.display().to_string()
        ),
    );
    // long enough for python to start on a loaded machine (the same limit covers the handshake)
    let mut b = Bridge::start(&py, &hang, "fake-v0", Duration::from_secs(3)).unwrap();
    let e = b.reset(1, 0).unwrap_err();
    assert!(matches!(e, EnvError::Timeout { .. }), "{e}");
    assert!(e.to_string().contains("did not answer"), "{e}");
    let pid = std::fs::read_to_string(&child_pid).unwrap();
    let t0 = std::time::Instant::now();
    // killed: its /proc entry goes, or shows a zombie until whoever inherits it reaps it
    let alive = || {
        std::fs::read_to_string(Path::new("/proc").join(pid.trim()).join("stat")).is_ok_and(|st| {
            st.rsplit(')')
                .next()
                .is_some_and(|rest| !rest.trim_start().starts_with('Z'))
        })
    };
    while alive() {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the bridge's child {pid} still runs"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let die = fake(
        dir.path(),
        "die.py",
        &format!("{HELLO}\nsys.stdin.readline()\nsys.exit(3)\n"),
    );
    let mut b = Bridge::start(&py, &die, "fake-v0", Duration::from_secs(10)).unwrap();
    let e = b.reset(1, 0).unwrap_err();
    assert!(matches!(e, EnvError::Died { .. }), "{e}");
    let other = fake(
        dir.path(),
        "other.py",
        "import json\nprint(json.dumps({'protocol': 'other/9'}), flush=True)\n",
    );
    let e = Bridge::start(&py, &other, "fake-v0", Duration::from_secs(10))
        .err()
        .unwrap();
    assert!(matches!(e, EnvError::Protocol { .. }), "{e}");
    let e = Bridge::start(
        Path::new("/nonexistent/python"),
        &die,
        "fake-v0",
        Duration::from_secs(1),
    )
    .err()
    .unwrap();
    assert!(e.to_string().contains("--python"), "{e}");
}

#[test]
fn the_venv_is_used_when_ready_and_a_foreign_directory_is_never_touched() {
    // A directory gas-etl did not create, without ogbench: refused with a fix, left as it was.
    let tmp = tempfile::tempdir().unwrap();
    let foreign = tmp.path().join("venv");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("keep.txt"), "mine").unwrap();
    let said = std::cell::RefCell::new(Vec::<String>::new());
    let e = gas_etl::eval::env::ensure_venv(&foreign, &|m| said.borrow_mut().push(m.to_string()))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("did not create it") && e.contains("--python"),
        "{e}"
    );
    assert_eq!(
        std::fs::read_to_string(foreign.join("keep.txt")).unwrap(),
        "mine"
    );
    assert!(said.borrow().is_empty(), "nothing was attempted");
    // A ready venv (the one .ci/run installs) is taken as it is, without reinstalling.
    if let Some(py) = python_with_ogbench() {
        let venv = py.parent().and_then(Path::parent).unwrap();
        if venv.join("bin/python") == py {
            let got =
                gas_etl::eval::env::ensure_venv(venv, &|m| said.borrow_mut().push(m.to_string()))
                    .unwrap();
            assert_eq!(got, py);
            assert!(said.borrow().is_empty(), "{:?}", said.borrow());
        }
    }
}

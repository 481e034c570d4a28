//! `gas-etl ingest`, `inspect` and `validate` over real samples and crafted bad inputs.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use common::*;

fn ingest(input: &Path, out: &Path, extra: &[&str]) -> (i32, String, String) {
    let mut args = vec![
        "ingest",
        "--input",
        input.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    run(&args)
}

#[test]
fn sample_ingests_to_the_regular_layout_and_validates() {
    let dir = tempfile::tempdir().unwrap();
    let (code, out, err) = ingest(
        &sample("pointmaze-medium-stitch-100ep.npz"),
        dir.path(),
        &[],
    );
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("20000 transitions"), "{out}");
    let table = dir.path().join("transitions.parquet");
    let (code, out, _) = run(&["validate", table.to_str().unwrap()]);
    assert_eq!(code, 0);
    assert!(out.contains("20000 rows, 100 trajectories"), "{out}");
    let (code, out, _) = run(&["inspect", table.to_str().unwrap()]);
    assert_eq!(code, 0);
    for needle in [
        "rows: 20000",
        "observation        FixedSizeList<Float32, 2>",
        "qvel",
        "gas.schema: transitions.v1",
        "gas.content_hash:",
        "gas.inputs: {\"npz\":",
        "\"layout\":\"regular\"",
    ] {
        assert!(out.contains(needle), "missing {needle:?} in\n{out}");
    }
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("manifest.json")).unwrap()).unwrap();
    let entry = &manifest["tables"]["transitions.parquet"];
    assert_eq!(entry["schema"], "transitions.v1");
    assert_eq!(entry["rows"], 20000);
    assert_eq!(
        entry["sha256"].as_str().unwrap(),
        gas_etl::artifact::file_sha256(&table).unwrap()
    );
}

#[test]
fn scene_sample_keeps_button_states_and_compact_adds_valid() {
    let dir = tempfile::tempdir().unwrap();
    let (code, _, err) = ingest(
        &sample("scene-play-2ep.npz"),
        dir.path(),
        &["--layout", "compact"],
    );
    assert_eq!(code, 0, "{err}");
    let table = dir.path().join("transitions.parquet");
    let info = gas_etl::artifact::table_info(&table).unwrap();
    assert_eq!(info.rows, 2002);
    let names: Vec<&str> = info
        .schema
        .fields()
        .iter()
        .map(|f| f.name().as_str())
        .collect();
    assert_eq!(
        names,
        [
            "episode",
            "t",
            "observation",
            "next_observation",
            "action",
            "terminal",
            "valid",
            "qpos",
            "qvel",
            "button_states"
        ]
    );
    let (code, out, err) = run(&["validate", table.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("2 trajectories"));
    // the same file without its button states is no scene-play file: refused, nothing written
    let members: Vec<(String, Vec<u8>)> = {
        let f = std::fs::File::open(sample("scene-play-2ep.npz")).unwrap();
        let mut z = zip::ZipArchive::new(f).unwrap();
        (0..z.len())
            .filter_map(|i| {
                let mut m = z.by_index(i).unwrap();
                let name = m.name().unwrap().to_string();
                let mut bytes = Vec::new();
                std::io::Read::read_to_end(&mut m, &mut bytes).unwrap();
                (name != "button_states.npy")
                    .then(|| (name.trim_end_matches(".npy").to_string(), bytes))
            })
            .collect()
    };
    assert_eq!(members.len(), 5);
    let bare = dir.path().join("bare.npz");
    let refs: Vec<(&str, Vec<u8>)> = members
        .iter()
        .map(|(n, b)| (n.as_str(), b.clone()))
        .collect();
    write_npz(&bare, &refs);
    let out_dir = dir.path().join("bare-out");
    let (code, _, err) = ingest(&bare, &out_dir, &["--dataset", "scene-play-v0"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("bare.npz") && err.contains("button_states") && err.contains("fix:"),
        "{err}"
    );
    assert!(!out_dir.join("transitions.parquet").exists());
}

#[test]
fn two_runs_are_byte_identical_and_the_second_is_up_to_date() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let input = sample("scene-play-2ep.npz");
    assert_eq!(ingest(&input, a.path(), &[]).0, 0);
    assert_eq!(ingest(&input, b.path(), &[]).0, 0);
    let ta = std::fs::read(a.path().join("transitions.parquet")).unwrap();
    let tb = std::fs::read(b.path().join("transitions.parquet")).unwrap();
    assert!(ta == tb, "two ingests differ");
    let (code, out, _) = ingest(&input, a.path(), &[]);
    assert_eq!(code, 0);
    assert!(out.contains("up to date"), "{out}");
    let (code, out, _) = ingest(&input, a.path(), &["--force"]);
    assert_eq!(code, 0);
    assert!(out.starts_with("wrote"), "{out}");
    assert!(std::fs::read(a.path().join("transitions.parquet")).unwrap() == ta);
    // another config is another content hash: not up to date
    let (_, out, _) = ingest(&input, a.path(), &["--layout", "compact"]);
    assert!(out.starts_with("wrote"), "{out}");
}

#[test]
fn equals_ogbench_load_dataset() {
    let Some(py) = python_with_pyarrow() else {
        return;
    };
    let script = repo().join("tests/py/check_ingest.py");
    let mut inputs = vec![
        sample("scene-play-2ep.npz"),
        sample("pointmaze-medium-stitch-100ep.npz"),
    ];
    inputs.extend(dataset("pointmaze-giant-stitch-v0.npz"));
    for input in inputs {
        let dir = tempfile::tempdir().unwrap();
        let (code, _, err) = ingest(&input, dir.path(), &[]);
        assert_eq!(code, 0, "{err}");
        let out = Command::new(&py)
            .arg(&script)
            .arg(&input)
            .arg(dir.path().join("transitions.parquet"))
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        println!("{}: {text}", input.display());
        assert!(
            out.status.success(),
            "{text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(text.contains("equal:"));
    }
}

#[test]
fn giant_stitch_gives_a_million_transitions_in_5000_trajectories() {
    let Some(input) = dataset("pointmaze-giant-stitch-v0.npz") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let (code, out, err) = ingest(&input, dir.path(), &[]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("1000000 transitions"), "{out}");
    let (code, out, _) = run(&[
        "validate",
        dir.path().join("transitions.parquet").to_str().unwrap(),
    ]);
    assert_eq!(code, 0);
    assert!(out.contains("1000000 rows, 5000 trajectories"), "{out}");
}

#[test]
fn kill_9_mid_ingest_leaves_no_table() {
    let work = tempfile::tempdir().unwrap();
    let input = work.path().join("big.npz");
    Synthetic::new(4000, 501).write(&input); // 2M rows
    let out = work.path().join("out");
    let mut child = bin()
        .args([
            "ingest",
            "--input",
            input.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .spawn()
        .unwrap();
    // Wait until the temporary table exists, then kill.
    let start = Instant::now();
    loop {
        if files_in(&out).iter().any(|f| f.ends_with(".tmp")) {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no temporary file appeared"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "ingest finished before it could be killed"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(!out.join("transitions.parquet").exists());
    assert!(!out.join("manifest.json").exists());
}

/// A bad input: exit code 2, one line on stderr naming the problem, no table written.
fn assert_refused(input: &Path, extra: &[&str], needles: &[&str]) {
    let out = tempfile::tempdir().unwrap();
    // an output directory that does not exist yet must not be left behind, empty, by a refusal
    let fresh = out.path().join("new/out");
    let (code, _, err) = ingest(input, &fresh, extra);
    assert_eq!(code, 2, "{err}");
    assert!(
        !out.path().join("new").exists(),
        "a refused ingest left {:?}",
        files_in(&out.path().join("new"))
    );
    let (code, stdout, err) = ingest(input, out.path(), extra);
    assert_eq!(code, 2, "stdout: {stdout}\nstderr: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "expected one error line, got {lines:?}");
    for n in needles {
        assert!(lines[0].contains(n), "{n:?} not in {:?}", lines[0]);
    }
    assert!(lines[0].contains("fix:"), "no fix in {:?}", lines[0]);
    assert!(
        files_in(out.path()).is_empty(),
        "left {:?}",
        files_in(out.path())
    );
}

#[test]
fn truncated_zip_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(sample("pointmaze-medium-stitch-100ep.npz")).unwrap();
    let p = dir.path().join("cut.npz");
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    assert_refused(&p, &[], &["cut.npz", "zip", "truncated or corrupt"]);
}

#[test]
fn corrupt_member_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.npz");
    let s = Synthetic::new(20, 50);
    s.write(&p);
    let mut bytes = std::fs::read(&p).unwrap();
    // flip bytes inside the observations payload (after its local header and npy header)
    for b in &mut bytes[400..440] {
        *b ^= 0x5a;
    }
    std::fs::write(&p, &bytes).unwrap();
    assert_refused(&p, &[], &["bad.npz", "observations"]);
}

#[test]
fn missing_key_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("noact.npz");
    let s = Synthetic::new(3, 10);
    let m: Vec<_> = s
        .members()
        .into_iter()
        .filter(|(k, _)| *k != "actions")
        .collect();
    write_npz(&p, &m);
    assert_refused(&p, &[], &["noact.npz", "missing key `actions`"]);
}

#[test]
fn wrong_dtype_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f64.npz");
    let s = Synthetic::new(3, 10);
    let mut m = s.members();
    let obs64: Vec<f64> = s.obs.iter().map(|v| *v as f64).collect();
    m[0] = ("observations", npy(&[30, 2], &obs64));
    write_npz(&p, &m);
    assert_refused(&p, &[], &["f64.npz", "`observations`", "<f8", "float32"]);
}

#[test]
fn keys_of_different_lengths_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("len.npz");
    let s = Synthetic::new(3, 10);
    let mut m = s.members();
    m[1] = ("actions", npy(&[29, 2], &s.act[..58]));
    write_npz(&p, &m);
    assert_refused(&p, &[], &["len.npz", "`actions` has 29 rows", "30"]);
}

#[test]
fn nonfinite_values_are_refused_unless_allowed() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("nan.npz");
    let mut s = Synthetic::new(3, 10);
    s.obs[2 * 17 + 1] = f32::NAN;
    s.write(&p);
    assert_refused(
        &p,
        &[],
        &["nan.npz", "`observations` row 17", "--allow-nonfinite"],
    );
    let out = tempfile::tempdir().unwrap();
    let (code, _, err) = ingest(&p, out.path(), &["--allow-nonfinite"]);
    assert_eq!(code, 0, "{err}");
    let (code, _, _) = run(&[
        "validate",
        out.path().join("transitions.parquet").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "a table written with --allow-nonfinite validates");
}

#[test]
fn empty_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("empty.npz");
    std::fs::write(&p, b"").unwrap();
    assert_refused(&p, &[], &["empty.npz", "empty"]);
}

#[test]
fn zero_rows_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("zero.npz");
    write_npz(
        &p,
        &[
            ("observations", npy::<f32>(&[0, 2], &[])),
            ("actions", npy::<f32>(&[0, 2], &[])),
            ("terminals", npy::<bool>(&[0], &[])),
        ],
    );
    assert_refused(&p, &[], &["zero.npz", "no rows"]);
}

#[test]
fn last_row_not_terminal_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("open.npz");
    let mut s = Synthetic::new(3, 10);
    *s.term.last_mut().unwrap() = false;
    s.write(&p);
    assert_refused(
        &p,
        &[],
        &["open.npz", "`terminals`", "last row (29) is not terminal"],
    );
}

#[test]
fn unknown_layout_is_refused() {
    assert_refused(
        &sample("scene-play-2ep.npz"),
        &["--layout", "sideways"],
        &["--layout", "`sideways` is not a layout", "regular"],
    );
}

#[test]
fn validate_names_the_first_violation() {
    use arrow_array::{ArrayRef, BooleanArray, RecordBatch, UInt32Array};
    use std::sync::Arc;
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("t.parquet");
    let schema = Arc::new(arrow_schema::Schema::new(vec![
        arrow_schema::Field::new("episode", arrow_schema::DataType::UInt32, false),
        arrow_schema::Field::new("t", arrow_schema::DataType::UInt32, false),
        arrow_schema::Field::new("terminal", arrow_schema::DataType::Boolean, false),
    ]));
    let cols: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(vec![0, 0, 0, 1, 1])),
        Arc::new(UInt32Array::from(vec![0, 1, 2, 0, 1])),
        Arc::new(BooleanArray::from(vec![false, true, true, false, true])),
    ];
    let batch = RecordBatch::try_new(schema.clone(), cols).unwrap();
    let prov = gas_etl::artifact::Provenance::new("transitions.v1", &(), Default::default());
    gas_etl::artifact::write_table(&p, schema, &[batch], prov).unwrap();
    let (code, _, err) = run(&["validate", p.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(
        err.contains("row 1") && err.contains("`terminal` is true inside episode 0"),
        "{err}"
    );
}

/// float32 terminals must be exactly 0 or 1: 0.5 or NaN would otherwise split episodes silently.
#[test]
fn terminals_other_than_0_or_1_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let s = Synthetic::new(4, 10);
    for (name, bad) in [("half.npz", 0.5f32), ("nan.npz", f32::NAN)] {
        let mut term: Vec<f32> = s.term.iter().map(|&b| b as u8 as f32).collect();
        term[13] = bad;
        let n = s.rows as u64;
        let p = dir.path().join(name);
        write_npz(
            &p,
            &[
                ("observations", npy(&[n, 2], &s.obs)),
                ("actions", npy(&[n, 2], &s.act)),
                ("terminals", npy(&[n], &term)),
            ],
        );
        assert_refused(&p, &[], &[name, "terminals", "row 13", "exactly 0 or 1"]);
        // the same flags as exact 0.0 / 1.0 floats ingest
        term[13] = 0.0;
        write_npz(
            &p,
            &[
                ("observations", npy(&[n, 2], &s.obs)),
                ("actions", npy(&[n, 2], &s.act)),
                ("terminals", npy(&[n], &term)),
            ],
        );
        let out = dir.path().join(format!("{name}.out"));
        let (code, _, err) = ingest(&p, &out, &[]);
        assert_eq!(code, 0, "{err}");
    }
}

/// Whole datasets (where present) pass the maze-content check under their own names and are refused under
/// another maze's or another kind of data's: the thresholds hold on a million real positions.
#[test]
fn whole_maze_datasets_fit_their_own_maze_and_kind_only() {
    use gas_etl::ingest::check_maze_content;
    for (file, own, others) in [
        (
            "pointmaze-giant-stitch-v0.npz",
            "pointmaze-giant-stitch-v0",
            &["pointmaze-medium-stitch-v0", "pointmaze-giant-navigate-v0"][..],
        ),
        (
            "pointmaze-medium-navigate-v0.npz",
            "pointmaze-medium-navigate-v0",
            &["pointmaze-medium-stitch-v0", "pointmaze-large-navigate-v0"][..],
        ),
        (
            "pointmaze-medium-stitch-v0.npz",
            "pointmaze-medium-stitch-v0",
            &["pointmaze-medium-navigate-v0", "pointmaze-giant-stitch-v0"][..],
        ),
        (
            "antmaze-large-navigate-v0.npz",
            "antmaze-large-navigate-v0",
            &["antmaze-medium-navigate-v0", "antmaze-large-stitch-v0"][..],
        ),
        (
            "antmaze-medium-navigate-v0.npz",
            "antmaze-medium-navigate-v0",
            &["antmaze-large-navigate-v0", "antmaze-medium-explore-v0"][..],
        ),
    ] {
        let Some(path) = dataset(file) else {
            continue;
        };
        if let Err(e) = check_maze_content(&path, own) {
            panic!("{file} under its own name: {e}");
        }
        for other in others {
            let err = check_maze_content(&path, other)
                .expect_err(&format!("{file} passed as {other}"))
                .to_string();
            assert!(err.contains(file) && err.contains("fix:"), "{err}");
        }
    }
}

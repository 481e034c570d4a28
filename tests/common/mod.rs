//! Helpers shared by the integration tests: running the binary, locating data, writing small npz files.
#![allow(dead_code)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use npyz::WriterBuilder;

/// Says on the test log that a test did not run its main part, and why. Written straight to stderr, which the
/// test harness does not capture, so the skip shows in `cargo test`'s output even when the test passes.
pub fn skip(why: &str) {
    let _ = writeln!(std::io::stderr(), "SKIP {why}");
}

pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_gas-etl"))
}

/// Run the binary; returns (exit code, stdout, stderr).
pub fn run(args: &[&str]) -> (i32, String, String) {
    let out: Output = bin()
        .args(args)
        .env("RUST_LOG", "error")
        .output()
        .expect("binary runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn sample(name: &str) -> PathBuf {
    repo().join("data").join(name)
}

/// The folder of whole OGBench datasets the extra tests read: `GAS_DATASETS`, else the repository's
/// `datasets/` (where `scripts/ogbench-generate.sh` writes them).
pub fn datasets_dir() -> PathBuf {
    std::env::var_os("GAS_DATASETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo().join("datasets"))
}

/// A whole dataset file of [`datasets_dir`], or None (with the reason printed) when it is absent.
pub fn dataset(name: &str) -> Option<PathBuf> {
    let p = datasets_dir().join(name);
    if p.exists() {
        Some(p)
    } else {
        println!(
            "SKIP: {} is not present (generate it with scripts/ogbench-generate.sh, or set GAS_DATASETS to a \
             folder holding it)",
            p.display()
        );
        None
    }
}

/// One `.npy` member.
pub fn npy<T: npyz::AutoSerialize + Clone>(shape: &[u64], data: &[T]) -> Vec<u8> {
    let mut buf = Vec::new();
    {
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(shape)
            .writer(&mut buf)
            .begin_nd()
            .unwrap();
        w.extend(data.iter().cloned()).unwrap();
        w.finish().unwrap();
    }
    buf
}

/// Write an `.npz` (stored, not deflated) from (key, npy bytes) pairs.
pub fn write_npz(path: &Path, members: &[(&str, Vec<u8>)]) {
    let f = std::fs::File::create(path).unwrap();
    let mut z = zip::ZipWriter::new(f);
    let opts =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for (k, bytes) in members {
        z.start_file(format!("{k}.npy"), opts).unwrap();
        z.write_all(bytes).unwrap();
    }
    z.finish().unwrap();
}

/// A well-formed dataset: `episodes` episodes of `len` rows, 2-d observations on a line, 2-d actions.
pub struct Synthetic {
    pub obs: Vec<f32>,
    pub act: Vec<f32>,
    pub term: Vec<bool>,
    pub rows: usize,
}

impl Synthetic {
    pub fn new(episodes: usize, len: usize) -> Self {
        let rows = episodes * len;
        let obs = (0..rows)
            .flat_map(|i| [(i % len) as f32, (i / len) as f32])
            .collect();
        let act = (0..rows)
            .flat_map(|i| [0.5f32, -(i as f32) / rows as f32])
            .collect();
        let term = (0..rows).map(|i| i % len == len - 1).collect();
        Self {
            obs,
            act,
            term,
            rows,
        }
    }

    pub fn members(&self) -> Vec<(&'static str, Vec<u8>)> {
        let n = self.rows as u64;
        vec![
            ("observations", npy(&[n, 2], &self.obs)),
            ("actions", npy(&[n, 2], &self.act)),
            ("terminals", npy(&[n], &self.term)),
        ]
    }

    pub fn write(&self, path: &Path) {
        write_npz(path, &self.members());
    }
}

/// Files left in a directory (empty when it does not exist).
pub fn files_in(dir: &Path) -> Vec<String> {
    match std::fs::read_dir(dir) {
        Ok(rd) => rd
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect(),
        Err(_) => Vec::new(),
    }
}

/// A Python with numpy and pyarrow (GAS_TEST_PYTHON, the project's venv, or python3), or None with a reason.
pub fn python_with_pyarrow() -> Option<PathBuf> {
    let mut cands: Vec<PathBuf> = Vec::new();
    if let Ok(p) = std::env::var("GAS_TEST_PYTHON") {
        cands.push(p.into());
    }
    cands.push(repo().join(".venv-ogbench/bin/python"));
    cands.push("python3".into());
    for c in cands {
        let ok = Command::new(&c)
            .args(["-c", "import numpy, pyarrow"])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false);
        if ok {
            return Some(c);
        }
    }
    println!(
        "SKIP: no python3 with numpy and pyarrow (set GAS_TEST_PYTHON or run .ci/run, which installs them)"
    );
    None
}

/// A Python with the pinned ogbench (GAS_TEST_PYTHON or the project's venv), or None with a reason.
pub fn python_with_ogbench() -> Option<PathBuf> {
    let mut cands: Vec<PathBuf> = Vec::new();
    if let Ok(p) = std::env::var("GAS_TEST_PYTHON") {
        cands.push(p.into());
    }
    cands.push(repo().join(".venv-ogbench/bin/python"));
    let found = cands.into_iter().find(|p| {
        Command::new(p)
            .args(["-c", "import ogbench"])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
    });
    if found.is_none() {
        println!(
            "SKIP: no python with ogbench (run .ci/run, which installs python/requirements-ogbench.txt)"
        );
    }
    found
}

/// `gas-etl train-tdr --transitions T --out OUT` with `extra` flags; returns (exit code, stdout, stderr).
pub fn train_tdr(transitions: &Path, out: &Path, extra: &[&str]) -> (i32, String, String) {
    let (t, o) = (transitions.to_string_lossy(), out.to_string_lossy());
    let mut args = vec!["train-tdr", "--transitions", &t, "--out", &o];
    args.extend_from_slice(extra);
    run(&args)
}

/// `gas-etl train-policy --transitions T --tdr TDR --out OUT` with `extra` flags.
pub fn train_policy(
    transitions: &Path,
    tdr: &Path,
    out: &Path,
    extra: &[&str],
) -> (i32, String, String) {
    let (t, d, o) = (
        transitions.to_string_lossy(),
        tdr.to_string_lossy(),
        out.to_string_lossy(),
    );
    let mut args = vec![
        "train-policy",
        "--transitions",
        &t,
        "--tdr",
        &d,
        "--out",
        &o,
    ];
    args.extend_from_slice(extra);
    run(&args)
}

/// Writes `dir/tiny.toml`: a pipeline over the bundled sample `data/<file>.npz` with a tiny ψ (32 × 2, 200 steps)
/// and `rest` appended (more sections); returns its path.
pub fn tiny_pipeline(dir: &Path, dataset: &str, file: &str, rest: &str) -> PathBuf {
    let text = format!(
        r#"
dataset = "{dataset}"
file = "{file}"
data_dir = "{data}"

[tdr]
hidden = [32, 32]
batch = 64
steps = 200
checkpoint_every = 200
val_every = 100
{rest}"#,
        data = repo().join("data").display()
    );
    let path = dir.join("tiny.toml");
    std::fs::write(&path, text).unwrap();
    path
}

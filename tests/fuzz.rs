//! A mutation fuzzer for the two parsers that take untrusted bytes: the npz/npy reader (through the whole
//! `ingest` stage) and the pipeline TOML loader. Inputs are seeds from `data/` and `pipelines/` mutated by
//! proptest-generated edits (overwrite, insert, delete, splice, truncate); a parser may refuse an input but
//! must never panic. Stored (uncompressed) copies of the npz seeds are fuzzed too, so that edits reach the
//! npy headers and not only the deflate streams.
//!
//! `cargo test --test fuzz` runs a short smoke pass; the timed run is
//! `GAS_FUZZ_SECONDS=300 cargo test --test fuzz -- --ignored --nocapture`, which prints executions
//! and crashes per parser.

mod common;

use std::io::{Read, Write};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::strategy::ValueTree;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};

use common::repo;

/// One edit of a byte string.
#[derive(Debug, Clone)]
enum Edit {
    Set(u32, u8),
    Insert(u32, u8),
    Delete(u32, u16),
    /// Copy `len` bytes from one offset over another.
    Splice(u32, u32, u16),
    /// Write an interesting integer (0, −1, 2³¹, …) little-endian at an offset.
    Magic(u32, u8),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<u32>(), any::<u8>()).prop_map(|(o, b)| Edit::Set(o, b)),
        (any::<u32>(), any::<u8>()).prop_map(|(o, b)| Edit::Insert(o, b)),
        (any::<u32>(), 1u16..64).prop_map(|(o, n)| Edit::Delete(o, n)),
        (any::<u32>(), any::<u32>(), 1u16..256).prop_map(|(a, b, n)| Edit::Splice(a, b, n)),
        (any::<u32>(), 0u8..8).prop_map(|(o, k)| Edit::Magic(o, k)),
    ]
}

const MAGIC: [u64; 8] = [
    0,
    1,
    u64::MAX,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    1 << 40,
    u64::MAX >> 1,
];

fn apply(seed: &[u8], edits: &[Edit], cut: Option<u32>) -> Vec<u8> {
    let mut v = seed.to_vec();
    for e in edits {
        if v.is_empty() {
            break;
        }
        let at = |o: u32, len: usize| o as usize % len;
        match *e {
            Edit::Set(o, b) => {
                let i = at(o, v.len());
                v[i] = b;
            }
            Edit::Insert(o, b) => {
                let i = at(o, v.len() + 1);
                v.insert(i, b);
            }
            Edit::Delete(o, n) => {
                let i = at(o, v.len());
                let j = (i + n as usize).min(v.len());
                v.drain(i..j);
            }
            Edit::Splice(a, b, n) => {
                let (i, j) = (at(a, v.len()), at(b, v.len()));
                let n = (n as usize).min(v.len() - i).min(v.len() - j);
                let chunk = v[i..i + n].to_vec();
                v[j..j + n].copy_from_slice(&chunk);
            }
            Edit::Magic(o, k) => {
                let i = at(o, v.len());
                let bytes = MAGIC[k as usize].to_le_bytes();
                let n = bytes.len().min(v.len() - i);
                v[i..i + n].copy_from_slice(&bytes[..n]);
            }
        }
    }
    if let Some(c) = cut {
        v.truncate(c as usize % (v.len() + 1));
    }
    v
}

/// The same npz with every member stored uncompressed.
fn stored(npz: &Path) -> Vec<u8> {
    let mut z = zip::ZipArchive::new(std::fs::File::open(npz).unwrap()).unwrap();
    let mut out = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for i in 0..z.len() {
        let mut f = z.by_index(i).unwrap();
        let mut buf = Vec::new();
        f.read_to_end(&mut buf).unwrap();
        out.start_file(f.name().unwrap().to_string(), opts).unwrap();
        out.write_all(&buf).unwrap();
    }
    out.finish().unwrap().into_inner()
}

/// A parser under test: runs on a file holding the input; Err(text) on a panic.
type Parser = Box<dyn Fn(&Path) -> Result<(), String>>;

struct Target {
    name: &'static str,
    seeds: Vec<Vec<u8>>,
    run: Parser,
    ext: &'static str,
}

fn targets(scratch: &Path) -> Vec<Target> {
    let data = repo().join("data");
    let npz_seeds: Vec<Vec<u8>> = [
        "pointmaze-medium-stitch-100ep-val.npz",
        "scene-play-2ep-val.npz",
    ]
    .iter()
    .flat_map(|f| {
        let p = data.join(f);
        [std::fs::read(&p).unwrap(), stored(&p)]
    })
    .collect();
    let toml_seeds: Vec<Vec<u8>> = std::fs::read_dir(repo().join("pipelines"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .map(|p| std::fs::read(p).unwrap())
        .collect();
    let out: PathBuf = scratch.join("out");
    let cfg = gas_etl::ingest::IngestParams::default().check().unwrap();
    let data_dir = data.clone();
    vec![
        Target {
            name: "npz (ingest)",
            seeds: npz_seeds,
            ext: "npz",
            run: Box::new(move |p| {
                let bar = indicatif::ProgressBar::hidden();
                catch_unwind(AssertUnwindSafe(|| {
                    let _ = gas_etl::ingest::npz::list_arrays(p);
                    let _ = gas_etl::ingest::ingest(p, &out, &cfg, true, &bar);
                }))
                .map_err(panic_text)
            }),
        },
        Target {
            name: "pipeline TOML",
            seeds: toml_seeds,
            ext: "toml",
            run: Box::new(move |p| {
                catch_unwind(AssertUnwindSafe(|| {
                    for profile in [None, Some("cpu"), Some("demo")] {
                        let _ =
                            gas_etl::pipeline::Pipeline::load(p, profile, Some(&data_dir), None);
                    }
                }))
                .map_err(panic_text)
            }),
        },
    ]
}

fn panic_text(e: Box<dyn std::any::Any + Send>) -> String {
    e.downcast_ref::<String>()
        .cloned()
        .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "panic".into())
}

/// Fuzz every target for `budget` (split evenly) or `max_execs` inputs each; returns (name, executions,
/// crashes with their input files).
fn fuzz(budget: Duration, max_execs: u64, seed: u64) -> Vec<(&'static str, u64, Vec<String>)> {
    let scratch = tempfile::tempdir().unwrap();
    let ts = targets(scratch.path());
    let per = budget / ts.len() as u32;
    let mut report = Vec::new();
    // panics are expected to be caught; keep the default hook from printing each
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    for (k, t) in ts.iter().enumerate() {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&seed.to_le_bytes());
        key[8] = k as u8;
        let mut runner = TestRunner::new_with_rng(
            Config {
                failure_persistence: None,
                ..Config::default()
            },
            TestRng::from_seed(RngAlgorithm::ChaCha, &key),
        );
        let strategy = (
            0..t.seeds.len(),
            proptest::collection::vec(edit(), 1..12),
            proptest::option::weighted(0.15, any::<u32>()),
        );
        let start = Instant::now();
        let (mut execs, mut crashes) = (0u64, Vec::new());
        while execs < max_execs && start.elapsed() < per {
            let (s, edits, cut) = strategy.new_tree(&mut runner).unwrap().current();
            let input = apply(&t.seeds[s], &edits, cut);
            let path = scratch.path().join(format!("input.{}", t.ext));
            std::fs::write(&path, &input).unwrap();
            if let Err(msg) = (t.run)(&path) {
                let keep = scratch.path().join(format!("crash-{k}-{execs}.{}", t.ext));
                std::fs::write(&keep, &input).unwrap();
                crashes.push(format!("{msg} (input kept as {})", keep.display()));
            }
            execs += 1;
        }
        report.push((t.name, execs, crashes));
    }
    std::panic::set_hook(hook);
    if report.iter().any(|r| !r.2.is_empty()) {
        // keep the scratch directory so the crashing inputs can be replayed
        let kept = scratch.keep();
        eprintln!("crashing inputs kept under {}", kept.display());
    }
    report
}

fn check(report: &[(&str, u64, Vec<String>)]) {
    for (name, execs, crashes) in report {
        println!("fuzz {name}: {execs} executions, {} crashes", crashes.len());
        for c in crashes {
            println!("  {c}");
        }
    }
    let n: usize = report.iter().map(|r| r.2.len()).sum();
    assert_eq!(n, 0, "the parsers panicked on {n} inputs");
}

#[test]
fn parsers_survive_a_short_fuzz() {
    check(&fuzz(Duration::from_secs(20), 150, 1));
}

#[test]
#[ignore = "timed fuzz run: GAS_FUZZ_SECONDS=300 cargo test --test fuzz -- --ignored --nocapture"]
fn parsers_survive_a_timed_fuzz() {
    let secs: u64 = std::env::var("GAS_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(120);
    let seed: u64 = std::env::var("GAS_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(7);
    check(&fuzz(Duration::from_secs(secs), u64::MAX, seed));
}

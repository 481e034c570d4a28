//! Ingest benchmark: throughput (MB/s of the .npz file and of decompressed array data) and peak memory for the
//! 1M-row pointmaze-giant-stitch file and the 300-episode scene-play file. `cargo bench --bench ingest`.
//! Each case runs in a fresh child process so that its peak RSS (VmHWM) is its own.

mod support;
use support::peak_rss_mib;

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use gas_etl::ingest::{self, npz};

fn case(path: &Path, layout: &str) {
    let raw: u64 = npz::list_arrays(path)
        .unwrap()
        .iter()
        .map(|h| h.rows() * h.row_bytes() as u64)
        .sum();
    let file = std::fs::metadata(path).unwrap().len();
    let out = tempfile::tempdir().unwrap();
    let cfg = ingest::IngestParams {
        layout: layout.parse().unwrap(),
        allow_nonfinite: false,
    }
    .check()
    .unwrap();
    let t0 = Instant::now();
    let r = ingest::ingest(
        path,
        out.path(),
        &cfg,
        true,
        &indicatif::ProgressBar::hidden(),
    )
    .unwrap();
    let secs = t0.elapsed().as_secs_f64();
    let rows = match r {
        ingest::Outcome::Written(s) => s.rows,
        ingest::Outcome::UpToDate { .. } => 0,
    };
    println!(
        "{:<40} {layout:<8} {rows:>8} rows  {secs:>6.3} s  {:>7.1} MB/s file  {:>7.1} MB/s array data  peak RSS {:.0} MiB",
        path.file_name().unwrap().to_string_lossy(),
        file as f64 / 1e6 / secs,
        raw as f64 / 1e6 / secs,
        peak_rss_mib()
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--case") {
        case(Path::new(&args[i + 1]), &args[i + 2]);
        return;
    }
    let me = std::env::current_exe().unwrap();
    for (name, sample, layout) in [
        (
            "pointmaze-giant-stitch-v0.npz",
            "pointmaze-medium-stitch-500ep.npz",
            "regular",
        ),
        (
            "pointmaze-giant-stitch-v0.npz",
            "pointmaze-medium-stitch-500ep.npz",
            "compact",
        ),
        ("scene-play-300ep-v0.npz", "scene-play-2ep.npz", "regular"),
    ] {
        let Some(p) = support::dataset(name, sample) else {
            continue;
        };
        let st = Command::new(&me)
            .args(["--case", p.to_str().unwrap(), layout])
            .status()
            .unwrap();
        assert!(st.success());
    }
}

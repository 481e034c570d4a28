//! Graph ETL benchmark: TE + cluster + graph on 1M real pointmaze-giant-stitch states (32-d synthetic ψ of the
//! xy positions, median one-step distance 1, H = 8, θ = 0.99), with and without the TE filter, the scaling in
//! rows (100k / 1M / 5M) and in graph size (≈500 / 5k / 20k nodes), and peak memory.
//!
//! `cargo bench --bench graph_etl` (reads the whole dataset from `GAS_DATASETS` or `datasets/`). Each case runs in a fresh child process so that its
//! peak RSS (VmHWM) is its own. Prints one line per case.

mod support;
use support::peak_rss_mib;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use gas_etl::graph::embeddings::Embeddings;
use gas_etl::graph::{cluster, edges, synth, te};
use gas_etl::ingest;

fn work_dir() -> PathBuf {
    let d = std::env::temp_dir().join("gas-etl-bench");
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Transitions of the giant dataset (ingested once, cached under the temp dir).
fn transitions(data: &Path) -> PathBuf {
    let dir = work_dir();
    let cfg = ingest::IngestParams::default().check().unwrap();
    ingest::ingest(data, &dir, &cfg, false, &indicatif::ProgressBar::hidden()).unwrap();
    dir.join(ingest::TABLE)
}

/// 1M-row synthetic ψ, optionally cut or tiled (`copies` shifted replicas) to `rows`.
fn embedding(data: &Path, rows: usize) -> Embeddings {
    let base = synth::embed(&transitions(data), &synth::SynthConfig::default()).unwrap();
    let n = base.len();
    if rows <= n {
        let cut = rows;
        return Embeddings {
            episode: base.episode[..cut].to_vec(),
            t: base.t[..cut].to_vec(),
            psi: base.psi[..cut * base.dim].to_vec(),
            dim: base.dim,
        };
    }
    let copies = rows.div_ceil(n);
    let last_ep = *base.episode.last().unwrap() + 1;
    let mut e = Embeddings {
        episode: Vec::with_capacity(rows),
        t: Vec::with_capacity(rows),
        psi: Vec::with_capacity(rows * base.dim),
        dim: base.dim,
    };
    for c in 0..copies {
        // a deterministic small shift per copy: new states near the old ones, as more data of the same maze
        let shift: Vec<f32> = (0..base.dim)
            .map(|k| 0.3 * (((c * 7 + k * 3) % 11) as f32 / 11.0 - 0.5))
            .collect();
        for i in 0..n {
            if e.episode.len() == rows {
                break;
            }
            e.episode.push(base.episode[i] + c as u32 * last_ep);
            e.t.push(base.t[i]);
            e.psi
                .extend(base.row(i).iter().zip(&shift).map(|(v, s)| v + s));
        }
    }
    e
}

struct Timing {
    te: f64,
    cluster: f64,
    graph: f64,
    kept: usize,
    nodes: usize,
    edges: usize,
}

fn pipeline(e: &Embeddings, h: f64, theta: f64, all_states: bool) -> Timing {
    let t0 = Instant::now();
    let cfg = te::TeParams {
        way_steps: h.round().max(1.0) as u32,
        thresh: theta,
    }
    .check()
    .unwrap();
    let rows: Vec<usize> = if all_states {
        (0..e.len()).collect()
    } else {
        let s = te::scores(e, &cfg);
        (0..e.len()).filter(|&i| s.kept[i]).collect()
    };
    let t1 = Instant::now();
    let a = cluster::leader(e, &rows, h / 2.0);
    let (nodes, _members) = cluster::tables(e, &rows, &a, None, Path::new("bench")).unwrap();
    let t2 = Instant::now();
    let mut psi = Vec::new();
    gas_etl::artifact::table::extend_f32_list(&nodes, "psi", &mut psi).unwrap();
    let edges = edges::build_edges(&edges::Nodes { psi, dim: e.dim }, h);
    let t3 = Instant::now();
    Timing {
        te: (t1 - t0).as_secs_f64(),
        cluster: (t2 - t1).as_secs_f64(),
        graph: (t3 - t2).as_secs_f64(),
        kept: rows.len(),
        nodes: a.seed.len(),
        edges: edges.len(),
    }
}

fn case(name: &str, data: &Path) {
    let (rows, h, all, label): (usize, f64, bool, String) = match name {
        "te-1m" => (1_000_000, 8.0, false, "1M rows, TE-filtered, H=8".into()),
        "all-1m" => (1_000_000, 8.0, true, "1M rows, --all-states, H=8".into()),
        "te-100k" => (100_000, 8.0, false, "100k rows, TE-filtered, H=8".into()),
        "smoke" => (
            20_000,
            8.0,
            false,
            "20k rows, TE-filtered, H=8 (smoke)".into(),
        ),
        "te-5m" => (5_000_000, 8.0, false, "5M rows, TE-filtered, H=8".into()),
        "nodes-h12" => (
            1_000_000,
            12.0,
            true,
            "1M rows, --all-states, H=12 (graph-size scaling)".into(),
        ),
        "nodes-h3" => (
            1_000_000,
            3.0,
            true,
            "1M rows, --all-states, H=3 (graph-size scaling)".into(),
        ),
        "nodes-h1.5" => (
            1_000_000,
            1.5,
            true,
            "1M rows, --all-states, H=1.5 (graph-size scaling)".into(),
        ),
        other => panic!("unknown case {other}"),
    };
    let e = embedding(data, rows);
    // also time reading the real table once (end-to-end I/O for the 1M case)
    let t = pipeline(&e, h, 0.99, all);
    println!(
        "{label:<48} TE {:>6.3} s  cluster {:>6.3} s  graph {:>6.3} s  total {:>6.3} s | kept {:>8} nodes {:>6} edges {:>7} | peak RSS {:.0} MiB",
        t.te,
        t.cluster,
        t.graph,
        t.te + t.cluster + t.graph,
        t.kept,
        t.nodes,
        t.edges,
        peak_rss_mib()
    );
}

/// End to end through the CLI stages (Parquet in and out), for the headline case.
fn cli_case(data: &Path) {
    let dir = work_dir();
    let emb_path = dir.join("emb.parquet");
    let rows = support::size(1_000_000, 20_000);
    let e = embedding(data, rows);
    gas_etl::graph::embeddings::write(
        &e,
        &emb_path,
        gas_etl::artifact::Provenance::new("embeddings.v1", &(), Default::default()),
    )
    .unwrap();
    // the binary cargo builds with this bench, in its profile
    let bin = env!("CARGO_BIN_EXE_gas-etl");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let g = dir.join("g");
    let t0 = Instant::now();
    for args in [
        vec![
            "te-filter".to_string(),
            "--embeddings".into(),
            s(&emb_path),
            "--way-steps".into(),
            "8".into(),
            "--thresh".into(),
            "0.99".into(),
            "--out".into(),
            s(&dir.join("te.parquet")),
            "--force".into(),
        ],
        vec![
            "cluster".into(),
            "--embeddings".into(),
            s(&emb_path),
            "--te".into(),
            s(&dir.join("te.parquet")),
            "--way-steps".into(),
            "8".into(),
            "--out".into(),
            s(&g),
            "--force".into(),
        ],
        vec![
            "graph".into(),
            "--nodes".into(),
            s(&g.join("nodes.parquet")),
            "--way-steps".into(),
            "8".into(),
            "--out".into(),
            s(&g),
            "--force".into(),
        ],
    ] {
        let st = Command::new(bin).args(&args).output().unwrap();
        assert!(
            st.status.success(),
            "{}",
            String::from_utf8_lossy(&st.stderr)
        );
    }
    println!(
        "{:<48} {:.3} s wall for the three CLI stages (Parquet read + hash + compute + write)",
        format!("{}k rows, TE-filtered, H=8, CLI end to end", rows / 1000),
        t0.elapsed().as_secs_f64()
    );
}

fn main() {
    let Some(data) = support::dataset(
        "pointmaze-giant-stitch-v0.npz",
        "pointmaze-medium-stitch-500ep.npz",
    ) else {
        return;
    };
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--case") {
        let name = &args[i + 1];
        if name == "cli" {
            cli_case(&data);
        } else {
            case(name, &data);
        }
        return;
    }
    println!(
        "graph ETL on {} (real trajectories), 32-d synthetic ψ, θ = 0.99, {} threads",
        data.file_name().unwrap().to_string_lossy(),
        rayon::current_num_threads()
    );
    let me = std::env::current_exe().unwrap();
    let filter: Option<&String> = args.iter().skip(1).find(|a| !a.starts_with('-'));
    let cases: &[&str] = if support::smoke() {
        &["smoke", "cli"]
    } else {
        &[
            "te-1m",
            "all-1m",
            "te-100k",
            "te-5m",
            "nodes-h12",
            "nodes-h3",
            "nodes-h1.5",
            "cli",
        ]
    };
    for &c in cases {
        if filter.is_some_and(|f| !c.contains(f.as_str())) {
            continue;
        }
        let st = Command::new(&me).args(["--case", c]).status().unwrap();
        assert!(st.success(), "case {c} failed");
    }
}

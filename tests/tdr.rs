//! The TDR: it learns temporal order on a chain, resumes exactly, embeds into the graph stages, and refuses
//! bad input.

mod common;

use std::path::{Path, PathBuf};

use common::*;
use gas_etl::tdr::{self, TdrParams};
use indicatif::ProgressBar;

/// A chain dataset: `episodes` trajectories walking from x = 0 to x = len − 1 in unit steps.
fn chain(dir: &Path, episodes: usize, len: usize) -> std::path::PathBuf {
    let n = episodes * len;
    let obs: Vec<f32> = (0..n)
        .flat_map(|i| [(i % len) as f32 / len as f32, 0.5])
        .collect();
    let act = vec![0.0f32; n * 2];
    let term: Vec<bool> = (0..n).map(|i| i % len == len - 1).collect();
    let npz = dir.join("chain.npz");
    write_npz(
        &npz,
        &[
            ("observations", npy(&[n as u64, 2], &obs)),
            ("actions", npy(&[n as u64, 2], &act)),
            ("terminals", npy(&[n as u64], &term)),
        ],
    );
    let (code, _, err) = run(&[
        "ingest",
        "--input",
        npz.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    dir.join("transitions.parquet")
}

/// `tdr::train` over unchecked settings (checked here, as every caller of the library does first).
fn train(
    t: &Path,
    val: Option<&Path>,
    out: &Path,
    p: &TdrParams,
    resume: bool,
    pb: &ProgressBar,
) -> Result<tdr::TrainOutcome, tdr::TdrError> {
    tdr::train(t, val, out, &p.check()?, resume, pb)
}

fn small(steps: u64) -> TdrParams {
    TdrParams {
        hidden: vec![64, 64],
        out_dim: 8,
        batch: 128,
        steps,
        lr: 1e-3,
        checkpoint_every: 1000,
        val_every: 0,
        log_every: 10,
        gamma: 0.97,
        expectile: 0.9,
        ..TdrParams::default()
    }
}

#[test]
fn learns_the_order_of_a_chain() {
    let dir = tempfile::tempdir().unwrap();
    let t = chain(dir.path(), 20, 21);
    let out = dir.path().join("tdr");
    let r = train(
        &t,
        None,
        &out,
        &small(800),
        false,
        &indicatif::ProgressBar::hidden(),
    )
    .unwrap();
    assert_eq!(r.steps, 800);
    let m = tdr::TdrModel::load(&out).unwrap();
    // states 0, 2, 4, …, 20 of one trajectory: ψ-distance from state 0 must grow along the chain
    let obs: Vec<f32> = (0..=20)
        .step_by(2)
        .flat_map(|k| [k as f32 / 21.0, 0.5])
        .collect();
    let psi = m.embed_rows(&obs, &indicatif::ProgressBar::hidden());
    let d = |i: usize| gas_etl::graph::embeddings::dist(&psi[0..8], &psi[i * 8..(i + 1) * 8]);
    let ds: Vec<f64> = (1..11).map(d).collect();
    println!("distances from state 0: {ds:?}");
    let ordered = ds.windows(2).filter(|w| w[1] > w[0]).count();
    assert!(
        ordered >= 8,
        "distances not increasing along the chain: {ds:?}"
    );
    assert!(ds[9] > 2.0 * ds[0], "far states not farther: {ds:?}");
    // the metrics table is written with the run
    let info = gas_etl::artifact::table_info(&out.join("metrics.parquet")).unwrap();
    assert_eq!(info.rows, 80);
    // within trajectories ψ grows with the gap, for short and for long gaps
    let r = tdr::evaluate_trajectories(&out, &t, None, 4, 100, 10, 0).unwrap();
    println!("{r:?}");
    assert!(r.factors.is_empty());
    assert!(r.short.pairs > 300 && r.long.pairs > 300, "{r:?}");
    assert!(r.short.psi_spearman > 0.6, "{r:?}");
    assert!(r.long.psi_spearman > 0.6, "{r:?}");
}

#[test]
fn tdr_eval_without_a_maze_measures_time_and_object_twins() {
    let dir = tempfile::tempdir().unwrap();
    let (train_npz, val_npz) = (
        sample("scene-play-2ep.npz"),
        sample("scene-play-2ep-val.npz"),
    );
    for (npz, sub) in [(&train_npz, "train"), (&val_npz, "val")] {
        let (code, _, err) = run(&[
            "ingest",
            "--input",
            npz.to_str().unwrap(),
            "--out",
            dir.path().join(sub).to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{err}");
    }
    let tdr_dir = dir.path().join("tdr");
    let t = dir.path().join("train/transitions.parquet");
    let (code, _, err) = train_tdr(
        &t,
        &tdr_dir,
        &["--steps", "100", "--hidden", "32,32", "--batch", "64"],
    );
    assert_eq!(code, 0, "{err}");
    let val = dir.path().join("val/transitions.parquet");
    let args = |dataset: &str| {
        vec![
            "tdr-eval".to_string(),
            "--tdr".into(),
            tdr_dir.to_string_lossy().into_owned(),
            "--transitions".into(),
            val.to_string_lossy().into_owned(),
            "--dataset".into(),
            dataset.into(),
            "--sources".into(),
            "30".into(),
            "--goals".into(),
            "6".into(),
        ]
    };
    let a = args("scene-play-v0");
    let (code, out, err) = run(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("within trajectories (H = 48)"), "{out}");
    let json: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert!(json["maze"].is_null(), "{json}");
    let tr = &json["trajectories"];
    assert_eq!(tr["way_steps"], 48.0);
    assert!(tr["short"]["pairs"].as_u64().unwrap() > 0, "{tr}");
    assert!(tr["long"]["pairs"].as_u64().unwrap() > 0, "{tr}");
    let names: Vec<&str> = tr["factors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["factor"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["cube", "button_0", "button_1", "drawer", "window"]);
    // a button can always be toggled: every source has its twin
    assert_eq!(tr["factors"][1]["states"], 30, "{tr}");
    assert!(
        tr["factors"][1]["median_psi"].as_f64().unwrap() >= 0.0,
        "{tr}"
    );
    // neither a maze nor H: refused with the flags that would do
    let mut bare = a.clone();
    bare.truncate(5);
    let (code, _, err) = run(&bare.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(code, 2);
    assert!(err.contains("--way-steps"), "{err}");
}

/// On a chain: a 12-step run in `DIR/a` and the same settings stopped after `cut` steps in `DIR/b`, with
/// checkpoints every `every` steps. Returns the transitions, both directories and the 12-step settings.
fn full_and_cut(
    dir: &Path,
    every: u64,
    cut: u64,
    pb: &ProgressBar,
) -> (PathBuf, PathBuf, PathBuf, TdrParams) {
    let t = chain(dir, 5, 11);
    let cfg = TdrParams {
        checkpoint_every: every,
        ..small(12)
    };
    let (a, b) = (dir.join("a"), dir.join("b"));
    train(&t, None, &a, &cfg, false, pb).unwrap();
    let short = TdrParams {
        steps: cut,
        ..cfg.clone()
    };
    train(&t, None, &b, &short, false, pb).unwrap();
    (t, a, b, cfg)
}

#[test]
fn resume_gives_the_weights_of_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let pb = indicatif::ProgressBar::hidden();
    let (t, a, b, cfg) = full_and_cut(dir.path(), 6, 6, &pb);
    let r = train(&t, None, &b, &cfg, true, &pb).unwrap();
    assert_eq!(r.resumed_from, Some(6));
    assert!(
        std::fs::read(a.join("model.bpk")).unwrap() == std::fs::read(b.join("model.bpk")).unwrap(),
        "resumed weights differ"
    );
    // another config cannot resume this run
    let other = TdrParams {
        hidden: vec![32, 32],
        steps: 20,
        ..cfg
    };
    let e = train(&t, None, &b, &other, true, &pb)
        .unwrap_err()
        .to_string();
    assert!(e.contains("another config"), "{e}");
}

/// A latest checkpoint damaged on disk (its files cut to half) is passed over for the intact one before it,
/// and the resumed run still ends with the weights of an uninterrupted one.
#[test]
fn a_damaged_latest_checkpoint_resumes_from_the_one_before() {
    let dir = tempfile::tempdir().unwrap();
    let pb = indicatif::ProgressBar::hidden();
    let (t, a, b, cfg) = full_and_cut(dir.path(), 4, 8, &pb);
    let latest = b.join("checkpoints/step-0000000008");
    assert!(latest.join("sha256.json").exists());
    for f in ["model.bpk", "optim.bpk"] {
        let bytes = std::fs::read(latest.join(f)).unwrap();
        std::fs::write(latest.join(f), &bytes[..bytes.len() / 2]).unwrap();
    }
    let r = train(&t, None, &b, &cfg, true, &pb).unwrap();
    assert_eq!(r.resumed_from, Some(4));
    assert!(
        std::fs::read(a.join("model.bpk")).unwrap() == std::fs::read(b.join("model.bpk")).unwrap(),
        "resumed weights differ"
    );
}

#[test]
fn nan_loss_stops_and_keeps_the_last_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let t = chain(dir.path(), 5, 11);
    let out = dir.path().join("tdr");
    let pb = indicatif::ProgressBar::hidden();
    train(
        &t,
        None,
        &out,
        &TdrParams {
            checkpoint_every: 5,
            ..small(5)
        },
        false,
        &pb,
    )
    .unwrap();
    let before = std::fs::read(out.join("checkpoints/latest")).unwrap();
    let cfg = TdrParams {
        lr: 1e30,
        steps: 50,
        checkpoint_every: 5,
        ..small(50)
    };
    let e = train(&t, None, &out, &cfg, false, &pb);
    // a fresh run into the same directory with an absurd learning rate must diverge
    let msg = e.unwrap_err().to_string();
    assert!(
        msg.contains("non-finite") && msg.contains("checkpoint"),
        "{msg}"
    );
    assert!(
        out.join("checkpoints")
            .join(String::from_utf8(before).unwrap())
            .join("model.bpk")
            .exists()
    );
}

#[test]
fn embed_feeds_the_graph_stages() {
    let dir = tempfile::tempdir().unwrap();
    let t = chain(dir.path(), 10, 21);
    let out = dir.path().join("tdr");
    let (code, o, err) = train_tdr(
        &t,
        &out,
        &[
            "--steps",
            "30",
            "--batch",
            "64",
            "--hidden",
            "32,32",
            "--checkpoint-every",
            "30",
        ],
    );
    assert_eq!(code, 0, "{err}");
    assert!(o.contains("flex backend"), "{o}");
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["hidden"], serde_json::json!([32, 32]));
    let e = dir.path().join("embeddings.parquet");
    let (code, _, err) = run(&[
        "embed",
        "--tdr",
        out.to_str().unwrap(),
        "--transitions",
        t.to_str().unwrap(),
        "--out",
        e.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let info = gas_etl::artifact::table_info(&e).unwrap();
    assert_eq!(info.rows, 200);
    assert_eq!(info.provenance().unwrap().schema, "embeddings.v1");
    let (_, o, _) = run(&[
        "embed",
        "--tdr",
        out.to_str().unwrap(),
        "--transitions",
        t.to_str().unwrap(),
        "--out",
        e.to_str().unwrap(),
    ]);
    assert!(o.contains("up to date"), "{o}");
    let (code, _, err) = run(&[
        "te-filter",
        "--embeddings",
        e.to_str().unwrap(),
        "--way-steps",
        "4",
        "--thresh",
        "0.5",
        "--out",
        dir.path().join("te.parquet").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    // a TDR for another observation width is refused before any work
    let other = tempfile::tempdir().unwrap();
    let s = sample("scene-play-2ep.npz");
    run(&[
        "ingest",
        "--input",
        s.to_str().unwrap(),
        "--out",
        other.path().to_str().unwrap(),
    ]);
    let bad = other.path().join("e.parquet");
    let (code, _, err) = run(&[
        "embed",
        "--tdr",
        out.to_str().unwrap(),
        "--transitions",
        other.path().join("transitions.parquet").to_str().unwrap(),
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(
        err.contains("observation width 40") && err.contains("width 2"),
        "{err}"
    );
    assert!(!bad.exists());
    // a directory that is not a TDR
    let (code, _, err) = run(&[
        "embed",
        "--tdr",
        other.path().to_str().unwrap(),
        "--transitions",
        t.to_str().unwrap(),
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("config.json"), "{err}");
    // a missing transitions table
    let (code, _, err) = train_tdr(
        Path::new("/nonexistent/t.parquet"),
        &dir.path().join("x"),
        &["--steps", "1"],
    );
    assert_eq!(code, 2);
    assert!(err.contains("/nonexistent/t.parquet"), "{err}");
}

#[test]
fn plan_follows_the_graph_and_refuses_another_psi() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let t = chain(d, 10, 41);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let train = |out: &Path, seed: &str| {
        let (code, _, err) = train_tdr(
            &t,
            out,
            &[
                "--steps",
                "200",
                "--batch",
                "64",
                "--hidden",
                "32,32",
                "--lr",
                "0.001",
                "--gamma",
                "0.97",
                "--expectile",
                "0.9",
                "--seed",
                seed,
                "--checkpoint-every",
                "200",
            ],
        );
        assert_eq!(code, 0, "{err}");
    };
    let tdr_a = d.join("tdr-a");
    train(&tdr_a, "0");
    let e = d.join("e.parquet");
    assert_eq!(
        run(&[
            "embed",
            "--tdr",
            &s(&tdr_a),
            "--transitions",
            &s(&t),
            "--out",
            &s(&e)
        ])
        .0,
        0
    );
    let g = d.join("g");
    let (code, _, err) = run(&[
        "cluster",
        "--embeddings",
        &s(&e),
        "--all-states",
        "--way-steps",
        "1",
        "--out",
        &s(&g),
    ]);
    assert_eq!(code, 0, "{err}");
    let nodes = gas_etl::artifact::table_info(&g.join("nodes.parquet")).unwrap();
    assert!(
        nodes.provenance().unwrap().inputs.contains_key("tdr"),
        "the nodes table records its ψ"
    );
    assert_eq!(
        run(&[
            "graph",
            "--nodes",
            &s(&g.join("nodes.parquet")),
            "--way-steps",
            "1",
            "--out",
            &s(&g)
        ])
        .0,
        0
    );
    let (code, out, err) = run(&[
        "plan",
        "--graph",
        &s(&g),
        "--tdr",
        &s(&tdr_a),
        "--start",
        "0.0,0.5",
        "--goal",
        "0.97,0.5",
        "--way-steps",
        "1",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("subgoal now: node") || out.contains("within reach"),
        "{out}"
    );
    // another ψ: refused
    let tdr_b = d.join("tdr-b");
    train(&tdr_b, "1");
    let (code, _, err) = run(&[
        "plan",
        "--graph",
        &s(&g),
        "--tdr",
        &s(&tdr_b),
        "--start",
        "0.0,0.5",
        "--goal",
        "0.97,0.5",
        "--way-steps",
        "1",
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("built with another ψ"), "{err}");
    // wrong observation width
    let (code, _, err) = run(&[
        "plan",
        "--graph",
        &s(&g),
        "--tdr",
        &s(&tdr_a),
        "--start",
        "0.0",
        "--goal",
        "0.97,0.5",
        "--way-steps",
        "1",
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("--start has 1 values"), "{err}");
}

/// bf16 products (where the CPU has them): the net still learns the chain, resumes bit-exactly, records its
/// products in the checkpoint, and refuses to be resumed with f32 products.
#[test]
fn bf16_training_learns_resumes_and_refuses_another_precision() {
    use gas_etl::kernels::bf16;
    use gas_etl::nn::linear::Precision;
    let Some(isa) = bf16::best() else {
        assert!(
            !gas_etl::kernels::isa_required("avx512-bf16"),
            "GAS_REQUIRE_ISA names avx512-bf16, but this CPU has no bf16 kernel"
        );
        // no bf16 here: asking for it is refused before any work, naming the missing CPU features, and
        // `auto` falls back to f32
        let err = TdrParams {
            precision: Precision::Bf16,
            ..small(800)
        }
        .check()
        .unwrap_err()
        .to_string();
        assert!(
            err.starts_with("precision ")
                && err.contains("amx_bf16")
                && err.contains("avx512_bf16"),
            "{err}"
        );
        assert_eq!(
            gas_etl::nn::linear::Matmul::resolve(Precision::Auto, "flex").unwrap(),
            gas_etl::nn::linear::Matmul::F32
        );
        skip(
            "bf16 training: this CPU has neither amx_bf16 nor avx512_bf16 (checked that bf16 is refused)",
        );
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let t = chain(dir.path(), 20, 21);
    let pb = indicatif::ProgressBar::hidden();
    let cfg = TdrParams {
        precision: Precision::Bf16,
        checkpoint_every: 400,
        ..small(800)
    };
    let out = dir.path().join("bf16");
    train(&t, None, &out, &cfg, false, &pb).unwrap();
    let state = std::fs::read_to_string(out.join("state.json")).unwrap();
    assert!(
        state.contains(&format!("\"matmul\":\"{}\"", isa.name())),
        "{state}"
    );
    let m = tdr::TdrModel::load(&out).unwrap();
    let obs: Vec<f32> = (0..=20)
        .step_by(2)
        .flat_map(|k| [k as f32 / 21.0, 0.5])
        .collect();
    let psi = m.embed_rows(&obs, &pb);
    let ds: Vec<f64> = (1..11)
        .map(|i| gas_etl::graph::embeddings::dist(&psi[0..8], &psi[i * 8..(i + 1) * 8]))
        .collect();
    let ordered = ds.windows(2).filter(|w| w[1] > w[0]).count();
    assert!(
        ordered >= 8 && ds[9] > 2.0 * ds[0],
        "bf16 ψ lost the chain's order: {ds:?}"
    );
    // resume: 400 + 400 steps give the 800-step weights
    let half = dir.path().join("half");
    train(
        &t,
        None,
        &half,
        &TdrParams {
            steps: 400,
            ..cfg.clone()
        },
        false,
        &pb,
    )
    .unwrap();
    train(&t, None, &half, &cfg, true, &pb).unwrap();
    assert!(
        std::fs::read(out.join("model.bpk")).unwrap()
            == std::fs::read(half.join("model.bpk")).unwrap(),
        "resumed bf16 weights differ"
    );
    // the same run with f32 products cannot continue it
    let f32_cfg = TdrParams {
        precision: Precision::F32,
        steps: 1200,
        ..cfg
    };
    let e = train(&t, None, &out, &f32_cfg, true, &pb)
        .unwrap_err()
        .to_string();
    assert!(e.contains(isa.name()) && e.contains("precision"), "{e}");
}

/// The training loop's thread count (`--train-threads`) is a matter of speed only: one thread and three give
/// the same weights, at a size where the products and the fused kernels split their work.
#[test]
fn the_thread_count_does_not_change_the_weights() {
    let dir = tempfile::tempdir().unwrap();
    let t = chain(dir.path(), 5, 60);
    let pb = indicatif::ProgressBar::hidden();
    let cfg = TdrParams {
        hidden: vec![256, 256],
        batch: 256,
        ..small(4)
    };
    let weights = |threads: usize| {
        let out = dir.path().join(format!("t{threads}"));
        let checked = cfg.check().unwrap().with_threads(Some(threads));
        assert_eq!(checked.threads(), threads);
        tdr::train(&t, None, &out, &checked, false, &pb).unwrap();
        std::fs::read(out.join("model.bpk")).unwrap()
    };
    assert!(
        weights(1) == weights(3),
        "weights differ between 1 and 3 threads"
    );
}

fn fast(p: TdrParams) -> TdrParams {
    TdrParams {
        trainer: gas_etl::training::Trainer::Fast,
        ..p
    }
}

/// ψ of a few chain states under the model exported in `dir`.
fn psi_of(dir: &Path) -> Vec<f32> {
    let obs: Vec<f32> = (0..11).flat_map(|k| [k as f32 / 11.0, 0.5]).collect();
    tdr::TdrModel::load(dir)
        .unwrap()
        .embed_rows(&obs, &ProgressBar::hidden())
}

fn assert_close(what: &str, a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * (1.0 + y.abs()),
            "{what}: ψ value {i} is {x} against {y}"
        );
    }
}

/// The fast trainer learns the chain's order as the autodiff one does, ends with its weights to float
/// rounding, and resumes its own checkpoints bit for bit.
#[test]
fn the_fast_trainer_learns_the_chain_and_resumes_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let pb = ProgressBar::hidden();
    let t = chain(dir.path(), 20, 21);
    let (f, a) = (dir.path().join("fast"), dir.path().join("autodiff"));
    train(&t, None, &f, &fast(small(800)), false, &pb).unwrap();
    train(&t, None, &a, &small(800), false, &pb).unwrap();
    let (pf, pa) = (psi_of(&f), psi_of(&a));
    assert_close("fast against autodiff after 800 steps", &pf, &pa, 2e-2);
    let d =
        |p: &[f32], i: usize| gas_etl::graph::embeddings::dist(&p[0..8], &p[i * 8..(i + 1) * 8]);
    let ds: Vec<f64> = (1..11).map(|i| d(&pf, i)).collect();
    assert!(
        ds.windows(2).filter(|w| w[1] > w[0]).count() >= 8,
        "fast: distances not increasing along the chain: {ds:?}"
    );
    // an interrupted fast run resumed by the fast trainer: the uninterrupted run's bytes
    let cfg = TdrParams {
        checkpoint_every: 200,
        ..fast(small(800))
    };
    let b = dir.path().join("fast-cut");
    train(
        &t,
        None,
        &b,
        &TdrParams {
            steps: 200,
            ..cfg.clone()
        },
        false,
        &pb,
    )
    .unwrap();
    let r = train(&t, None, &b, &cfg, true, &pb).unwrap();
    assert_eq!(r.resumed_from, Some(200));
    assert!(
        std::fs::read(f.join("model.bpk")).unwrap() == std::fs::read(b.join("model.bpk")).unwrap(),
        "the fast trainer's resumed weights differ from its uninterrupted run's"
    );
}

/// A checkpoint written by either trainer resumes in the other (weights, target and Adam's state), and the
/// run ends where an uninterrupted run ends, to float rounding (which Adam's normalised steps magnify over
/// the six steps after the switch: hence 2e-3).
#[test]
fn checkpoints_pass_between_the_trainers() {
    let dir = tempfile::tempdir().unwrap();
    let pb = ProgressBar::hidden();
    let t = chain(dir.path(), 5, 11);
    let cfg = TdrParams {
        checkpoint_every: 6,
        ..small(12)
    };
    let whole = dir.path().join("whole");
    train(&t, None, &whole, &cfg, false, &pb).unwrap();
    for (first, then, name) in [
        (cfg.clone(), fast(cfg.clone()), "autodiff then fast"),
        (fast(cfg.clone()), cfg.clone(), "fast then autodiff"),
    ] {
        let out = dir.path().join(name.replace(' ', "-"));
        train(&t, None, &out, &TdrParams { steps: 6, ..first }, false, &pb).unwrap();
        let r = train(&t, None, &out, &then, true, &pb).unwrap();
        assert_eq!(r.resumed_from, Some(6), "{name}");
        assert_close(name, &psi_of(&out), &psi_of(&whole), 2e-3);
    }
}

//! TDR and policy training speed on this machine: steps/s of the full TDR update (2-member ensemble, target
//! network, expectile loss, Adam, Polyak) and of the policy update (value, 2 critics, actor) at the paper's
//! size (512×3, batch 1024) and at the CPU profile, for f32 and bf16 matrix products; the cost of the pieces of
//! one MLP layer; and the bf16 kernels' GFLOP/s at the update's shapes. `cargo bench --bench tdr_speed
//! [-- quick | no-threads | threads | profile | profile-policy]` (`no-threads` skips the thread-count comparison
//! and `embed`; the last two time one configuration, for `perf record`). Compare with `benches/jax_tdr.py` (JAX, f32) and `benches/torch_tdr.py` (PyTorch, f32 and bf16
//! autocast), the same network and loss.

mod support;

use std::time::Instant;

use support::size;

use burn::tensor::{Device, Tensor, TensorData};
use gas_etl::kernels::bf16::{self, MatRef};
use gas_etl::nn::linear::{Matmul, Precision};
use gas_etl::policy::{self, PolicyConfig, PolicyParams};
use gas_etl::tdr::{self, TdrParams};
use gas_etl::training::transitions::TransitionData;
use gas_etl::training::{Trainer, default_train_threads, on_threads};
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;

/// The observation width of the synthetic data (maze xy).
const OBS_DIM: usize = 2;

fn synthetic_data(n: usize, dim: usize) -> TransitionData {
    let len = 200;
    let obs: Vec<f32> = (0..n * dim)
        .map(|i| ((i * 7919) % 1000) as f32 / 100.0)
        .collect();
    let mut next = obs.clone();
    next.rotate_left(dim);
    let episode: Vec<u32> = (0..n).map(|i| (i / len) as u32).collect();
    let t: Vec<u32> = (0..n).map(|i| (i % len) as u32).collect();
    let traj_end: Vec<u32> = (0..n)
        .map(|i| ((i / len) * len + len - 1).min(n - 1) as u32)
        .collect();
    TransitionData {
        obs,
        next_obs: next,
        episode,
        t,
        traj_end,
        dim,
    }
}

/// Steps/s of `tdr::train` with its loop on `threads` threads: the harmonic mean over metrics windows of
/// [`WINDOW`] steps after a first (warm-up) window. A window per step would time the fast trainer's rebuild of
/// burn's modules for every row, which a real run does once per `log_every` (100) steps.
fn time_steps(cfg: &TdrParams, steps: usize, threads: usize) -> f64 {
    let data = synthetic_data(size(100_000, 2_000), OBS_DIM);
    let dir = tempfile::tempdir().unwrap();
    let mut c = cfg.clone();
    c.steps = (WINDOW + steps.div_ceil(WINDOW) * WINDOW) as u64;
    c.checkpoint_every = 1_000_000;
    c.val_every = 0;
    c.log_every = WINDOW as u64;
    // Train through the public entry point on a table written to disk.
    let path = dir.path().join("t.parquet");
    write_transitions(&data, 2, &path);
    let pb = indicatif::ProgressBar::hidden();
    let c = c.check().unwrap().with_threads(Some(threads));
    tdr::train(&path, None, dir.path(), &c, false, &pb).unwrap();
    let rows = metrics(dir.path());
    let tail = &rows[1..];
    tail.len() as f64 / tail.iter().map(|s| 1.0 / s).sum::<f64>()
}

/// Steps per metrics window in [`time_steps`].
const WINDOW: usize = 10;

/// `gas-etl embed` throughput (states/s): a paper-size ψ (briefly trained) over a 100k-row table on disk,
/// through the public entry point (read, ψ₀ of every row in batches, Parquet write).
fn embed_throughput(hidden: Vec<usize>) -> f64 {
    let data = synthetic_data(size(100_000, 2_000), 2);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.parquet");
    write_transitions(&data, 2, &path);
    let cfg = TdrParams {
        hidden,
        batch: 64,
        steps: 2,
        checkpoint_every: 1_000_000,
        val_every: 0,
        ..TdrParams::default()
    };
    let pb = indicatif::ProgressBar::hidden();
    let tdr_dir = dir.path().join("tdr");
    tdr::train(&path, None, &tdr_dir, &cfg.check().unwrap(), false, &pb).unwrap();
    let out = dir.path().join("e.parquet");
    let t = Instant::now();
    tdr::embed(&tdr_dir, &path, &out, true, &pb).unwrap();
    data.len() as f64 / t.elapsed().as_secs_f64()
}

fn write_transitions(d: &TransitionData, action_dim: usize, path: &std::path::Path) {
    use arrow_array::{
        ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, RecordBatch, UInt32Array,
    };
    use std::sync::Arc;
    let item = Arc::new(arrow_schema::Field::new(
        "item",
        arrow_schema::DataType::Float32,
        false,
    ));
    let n = d.len();
    let schema = gas_etl::artifact::schema::transitions(
        gas_etl::artifact::schema::Elem::F32,
        d.dim,
        action_dim,
        &[],
        false,
    );
    let cols: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(d.episode.clone())),
        Arc::new(UInt32Array::from(d.t.clone())),
        Arc::new(FixedSizeListArray::new(
            item.clone(),
            d.dim as i32,
            Arc::new(Float32Array::from(d.obs.clone())),
            None,
        )),
        Arc::new(FixedSizeListArray::new(
            item.clone(),
            d.dim as i32,
            Arc::new(Float32Array::from(d.next_obs.clone())),
            None,
        )),
        Arc::new(FixedSizeListArray::new(
            item,
            action_dim as i32,
            Arc::new(Float32Array::from(
                (0..n * action_dim)
                    .map(|i| ((i * 104_729) % 2000) as f32 / 1000.0 - 1.0)
                    .collect::<Vec<_>>(),
            )),
            None,
        )),
        Arc::new(BooleanArray::from(
            (0..n)
                .map(|i| d.traj_end[i] as usize == i)
                .collect::<Vec<_>>(),
        )),
    ];
    let b = RecordBatch::try_new(schema.clone(), cols).unwrap();
    gas_etl::artifact::write_table(
        path,
        schema,
        &[b],
        gas_etl::artifact::Provenance::new("transitions.v1", &(), Default::default()),
    )
    .unwrap();
}

/// Each logged window's steps/s, from the exported `state.json` (the metrics table leaves out wall-clock figures).
fn metrics(dir: &std::path::Path) -> Vec<f64> {
    let text = std::fs::read_to_string(dir.join("state.json")).unwrap();
    let state: tdr::TrainState = serde_json::from_str(&text).unwrap();
    state.metrics.iter().map(|r| r.steps_per_s).collect()
}

/// The pieces of one hidden layer at [batch × width]; returns the matmul's rate in GFLOP/s.
fn pieces(batch: usize, width: usize) -> f64 {
    let device = Device::default();
    let x = pattern_input(batch, width, &device);
    let w: Tensor<2> = Tensor::from_data(
        TensorData::new(vec![0.01f32; width * width], [width, width]),
        &device,
    );
    let ln = burn::nn::LayerNormConfig::new(width)
        .with_epsilon(1e-6)
        .init(&device);
    let (gamma, beta) = (ln.gamma.val(), ln.beta.as_ref().unwrap().val());
    let reps = 20;
    let time = |f: &dyn Fn() -> Tensor<2>| {
        let _ = f().into_data();
        let t = Instant::now();
        for _ in 0..reps {
            let _ = f().into_data();
        }
        t.elapsed().as_secs_f64() / reps as f64 * 1e3
    };
    let mm = time(&|| x.clone().matmul(w.clone()));
    let ge = time(&|| gas_etl::nn::mlp::gelu_tanh(x.clone()));
    let composed =
        time(&|| gas_etl::nn::fused::composed(x.clone(), gamma.clone(), beta.clone(), 1e-6));
    let fused =
        time(&|| gas_etl::nn::fused::gelu_layer_norm(x.clone(), gamma.clone(), beta.clone(), 1e-6));
    let add = time(&|| x.clone() + x.clone());
    println!(
        "  pieces at [{batch}×{width}]: matmul {mm:.2} ms, gelu (composed) {ge:.2} ms, gelu→layernorm composed {composed:.2} ms / fused {fused:.2} ms, add {add:.3} ms"
    );
    let [burn, ours] = layer_times(batch, width);
    println!(
        "  dense layer [{batch}×{width}]·[{width}×{width}] + b, forward and backward (dx, dW, db), f32: burn's Linear {burn:.2} ms, gas-etl's {ours:.2} ms"
    );
    2.0 * (batch * width * width) as f64 / (mm * 1e-3) / 1e9
}

/// A fixed `batch × width` input with values spread over [−2, 2).
fn pattern_input(batch: usize, width: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(
        TensorData::new(
            (0..batch * width)
                .map(|i| ((i * 7919) % 1000) as f32 / 250.0 - 2.0)
                .collect(),
            [batch, width],
        ),
        device,
    )
}

/// Milliseconds for one dense layer's forward and backward under autodiff, through burn's `Linear` and through
/// gas-etl's f32 layer (`nn::linear`), in alternating rounds.
fn layer_times(batch: usize, width: usize) -> [f64; 2] {
    let device = Device::default().autodiff();
    let lin = burn::nn::LinearConfig::new(width, width).init(&device);
    let x = pattern_input(batch, width, &device).require_grad();
    let step = |ours: bool| {
        let y = if ours {
            gas_etl::nn::linear::forward(&lin, x.clone(), Matmul::F32)
        } else {
            lin.forward(x.clone())
        };
        let grads = y.sum().backward();
        let _ = lin.weight.grad(&grads).unwrap().into_data();
    };
    let mut ms = [0f64; 2];
    for round in 0..6 {
        for (k, ours) in [false, true].into_iter().enumerate() {
            let t = Instant::now();
            for _ in 0..10 {
                step(ours);
            }
            if round > 0 {
                ms[k] += t.elapsed().as_secs_f64() * 1e3 / 50.0;
            }
        }
    }
    ms
}

/// Matmul FLOPs of one TDR update: the target net over [s'; s; g] and the online net over [s; g], forward, and
/// the online net's backward (weight gradients everywhere, input gradients below the first layer).
fn update_flops(cfg: &TdrParams) -> f64 {
    let mut dims = vec![OBS_DIM];
    dims.extend(&cfg.hidden);
    dims.push(cfg.out_dim);
    let per_row: f64 = dims.windows(2).map(|p| 2.0 * (p[0] * p[1]) as f64).sum();
    let first = 2.0 * (dims[0] * dims[1]) as f64;
    let (k, b) = (cfg.ensemble as f64, cfg.batch as f64);
    k * b * (3.0 * per_row + 2.0 * per_row + 2.0 * (2.0 * per_row - first))
}

/// Matmul FLOPs of one pass over `n` rows of the net of widths `dims`: forward, backward with weight gradients
/// (input gradients below the first layer), and backward for the input gradient alone.
fn pass_flops(dims: &[usize], n: usize) -> [f64; 3] {
    let sum: f64 = dims.windows(2).map(|p| 2.0 * (p[0] * p[1]) as f64).sum();
    let first = 2.0 * (dims[0] * dims[1]) as f64;
    let n = n as f64;
    [n * sum, n * (2.0 * sum - first), n * sum]
}

/// Matmul FLOPs of one policy update (`policy::fast`'s passes): per critic its target's and its own forward
/// over [s | a | z] and its backward; the value's forwards over [s | z] and [s′ | z] and its backward; the
/// actor's forward and backward; per critic the frozen forward over [s | clip(μ) | z_a] and its input gradient.
fn policy_update_flops(obs: usize, act: usize, psi: usize, hidden: &[usize], n: usize) -> f64 {
    let dims = |input: usize, output: usize| {
        let mut d = vec![input];
        d.extend(hidden);
        d.push(output);
        d
    };
    let [cf, cb, cx] = pass_flops(&dims(obs + act + psi, 1), n);
    let [vf, vb, _] = pass_flops(&dims(obs + psi, 1), n);
    let [af, ab, _] = pass_flops(&dims(obs + psi, act), n);
    2.0 * (2.0 * cf + cb) + 2.0 * vf + vb + af + ab + 2.0 * (cf + cx)
}

/// "matmuls alone at R GFLOP/s: N steps/s; F GFLOP per update": the steps/s that `flops` per update would reach
/// if the update were nothing but its products at the rate `rate` measured by [`pieces`].
fn ceiling(rate: f64, flops: f64) -> String {
    format!(
        "matmuls alone at {rate:.0} GFLOP/s: {:.1} steps/s; {:.2} GFLOP per update",
        rate * 1e9 / flops,
        flops / 1e9
    )
}

/// Adds one update's five parts (the gaps between six instants), in ms averaged over `steps`, to `total`.
fn add_parts(total: &mut [f64; 5], t: [Instant; 6], steps: usize) {
    for (k, w) in t.windows(2).enumerate() {
        total[k] += (w[1] - w[0]).as_secs_f64() * 1e3 / steps as f64;
    }
}

/// Milliseconds per TDR update in each part: batch sampling, forward + loss, backward, Adam, Polyak.
fn breakdown(cfg: &TdrParams, steps: usize) -> [f64; 5] {
    use burn::optim::GradientsParams;
    let cfg = &cfg.check().unwrap();
    let data = synthetic_data(size(100_000, 2_000), OBS_DIM);
    let device = Device::default().autodiff();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let (mut online, mut target, mut optim) = tdr::init_nets(cfg, OBS_DIM, &device);
    let mut total = [0f64; 5];
    for step in 0..steps + 3 {
        let t0 = Instant::now();
        let batch = tdr::sample_batch(&data, cfg, &mut rng);
        let t1 = Instant::now();
        let (l, _) = tdr::loss(&online, &target, &batch, cfg, &device);
        let _ = l.clone().into_data();
        let t2 = Instant::now();
        let grads = GradientsParams::from_grads(l.backward(), &online);
        let t3 = Instant::now();
        online = optim.step(cfg.lr, online, grads);
        let t4 = Instant::now();
        target = gas_etl::training::polyak(&online, target, cfg.polyak);
        let t5 = Instant::now();
        if step >= 3 {
            add_parts(&mut total, [t0, t1, t2, t3, t4, t5], steps);
        }
    }
    total
}

/// GFLOP/s of the bf16 kernel for out[m×n] = a[m×k] · b[k×n], with `b` read transposed when `bt`.
fn bf16_rate(isa: bf16::Isa, m: usize, k: usize, n: usize, at: bool, bt: bool) -> f64 {
    let a: Vec<f32> = (0..m * k)
        .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
        .collect();
    let b: Vec<f32> = (0..k * n)
        .map(|i| ((i * 104_729) % 1000) as f32 / 500.0 - 1.0)
        .collect();
    let (am, bm) = (MatRef::stored(&a, m, k, at), MatRef::stored(&b, k, n, bt));
    let mut out = vec![0f32; m * n];
    bf16::matmul(isa, am, bm, &mut out);
    let reps = 20;
    let t = Instant::now();
    for _ in 0..reps {
        bf16::matmul(isa, am, bm, &mut out);
    }
    2.0 * (m * n * k) as f64 * reps as f64 / t.elapsed().as_secs_f64() / 1e9
}

/// Policy-update steps/s: the time of `steps` more updates than a 3-step run, through the public entry point.
/// A transitions table of `obs_dim`-wide observations and `action_dim`-wide actions with a small ψ trained on
/// it, in a temporary directory: what the policy benches train on.
struct PolicyFixture {
    _dir: tempfile::TempDir,
    transitions: std::path::PathBuf,
    tdr: std::path::PathBuf,
    root: std::path::PathBuf,
}

fn policy_fixture(obs_dim: usize, action_dim: usize) -> PolicyFixture {
    let data = synthetic_data(20_000, obs_dim);
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().to_path_buf();
    let transitions = root.join("t.parquet");
    write_transitions(&data, action_dim, &transitions);
    let tdr_cfg = TdrParams {
        hidden: vec![64],
        batch: 64,
        steps: 2,
        checkpoint_every: 1_000_000,
        val_every: 0,
        ..TdrParams::default()
    };
    let pb = indicatif::ProgressBar::hidden();
    let tdr = root.join("tdr");
    tdr::train(
        &transitions,
        None,
        &tdr,
        &tdr_cfg.check().unwrap(),
        false,
        &pb,
    )
    .unwrap();
    PolicyFixture {
        _dir: dir,
        transitions,
        tdr,
        root,
    }
}

fn policy_cfg(
    hidden: &[usize],
    batch: usize,
    precision: Precision,
    steps: u64,
    threads: usize,
) -> PolicyConfig {
    policy_cfg_with(hidden, batch, precision, steps, threads, Trainer::Autodiff)
}

fn policy_cfg_with(
    hidden: &[usize],
    batch: usize,
    precision: Precision,
    steps: u64,
    threads: usize,
    trainer: Trainer,
) -> PolicyConfig {
    PolicyParams {
        hidden: hidden.to_vec(),
        batch,
        steps,
        checkpoint_every: 1_000_000,
        precision,
        trainer,
        ..PolicyParams::default()
    }
    .check()
    .unwrap()
    .with_threads(Some(threads))
}

/// Steps/s of `policy::train` (the pipeline's entry point) with its loop on `threads` threads: the difference
/// of a short and a long run, so that loading and embedding the table cancel out.
fn policy_steps(
    fx: &PolicyFixture,
    hidden: &[usize],
    batch: usize,
    precision: Precision,
    steps: u64,
    threads: usize,
) -> f64 {
    policy_steps_with(
        fx,
        hidden,
        batch,
        precision,
        steps,
        threads,
        Trainer::Autodiff,
    )
}

/// [`policy_steps`] with the given trainer.
fn policy_steps_with(
    fx: &PolicyFixture,
    hidden: &[usize],
    batch: usize,
    precision: Precision,
    steps: u64,
    threads: usize,
    trainer: Trainer,
) -> f64 {
    let pb = indicatif::ProgressBar::hidden();
    let run = |n: u64, out: &str| {
        let t = Instant::now();
        let cfg = policy_cfg_with(hidden, batch, precision, n, threads, trainer);
        policy::train(
            &fx.transitions,
            &fx.tdr,
            &fx.root.join(out),
            &cfg,
            false,
            &pb,
        )
        .unwrap();
        t.elapsed().as_secs_f64()
    };
    let base = run(3, "p0");
    let full = run(3 + steps, "p1");
    // a longer run that took no longer (noise over a few steps) measures nothing
    if full > base {
        steps as f64 / (full - base)
    } else {
        f64::NAN
    }
}

/// The policy's fast-trainer line beside an autodiff figure `sps`: steps/s on one thread and on every core.
fn fast_policy_line(
    fx: &PolicyFixture,
    hidden: &[usize],
    batch: usize,
    precision: Precision,
    steps: u64,
    sps: f64,
) {
    let one = policy_steps_with(fx, hidden, batch, precision, steps, 1, Trainer::Fast);
    let all = policy_steps_with(fx, hidden, batch, precision, steps, 0, Trainer::Fast);
    println!(
        "      fast trainer: {one:>7.2} steps/s on 1 thread, {all:.2} on {} ({:.2}× the autodiff line at its best)",
        rayon::current_num_threads(),
        one.max(all) / sps
    );
}

/// Milliseconds per policy update in each part: batch sampling, forward + the three losses, backward, Adam,
/// Polyak.
fn policy_breakdown(
    fx: &PolicyFixture,
    hidden: &[usize],
    batch: usize,
    precision: Precision,
    steps: usize,
) -> [f64; 5] {
    use burn::optim::GradientsParams;
    let cfg = policy_cfg(
        hidden,
        batch,
        precision,
        steps as u64,
        default_train_threads(batch, hidden),
    );
    let pb = indicatif::ProgressBar::hidden();
    let model = tdr::TdrModel::load(&fx.tdr).unwrap();
    let data = policy::load_data(&fx.transitions, &model, cfg.way_steps as f64, &pb).unwrap();
    let net = policy::RunConfig {
        obs_dim: data.obs_dim,
        action_dim: data.action_dim,
        psi_dim: data.psi_dim,
        params: cfg.params().clone(),
    }
    .net();
    let device = Device::default().autodiff();
    let (mut agent, mut target, mut optim) = policy::init_nets(&cfg, &net, &device);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut total = [0f64; 5];
    for step in 0..steps + 3 {
        let t0 = Instant::now();
        let b = policy::sample_batch(&data, &cfg, &mut rng);
        let t1 = Instant::now();
        let (l, _) = policy::losses(&agent, &target, &b, &cfg, &net, &device);
        let _ = l.clone().into_data();
        let t2 = Instant::now();
        let grads = GradientsParams::from_grads(l.backward(), &agent);
        let t3 = Instant::now();
        agent = optim.step(cfg.lr, agent, grads);
        let t4 = Instant::now();
        target = gas_etl::training::polyak(&agent, target, cfg.polyak);
        let t5 = Instant::now();
        if step >= 3 {
            add_parts(&mut total, [t0, t1, t2, t3, t4, t5], steps);
        }
    }
    total
}

/// Steps/s of the TDR and the policy update (ant shapes for the policy) on one thread and on all of rayon's,
/// in alternating rounds, for each of `precisions`: small ops may not pay for a second thread. (Results are
/// bit-identical at any thread count, so this is only a matter of speed.)
fn threads(profiles: &[(&str, Vec<usize>, usize)], precisions: &[Precision], ant: &PolicyFixture) {
    let all = rayon::current_num_threads();
    for (name, hidden, batch) in profiles {
        for &precision in precisions {
            let mm = Matmul::resolve(precision, gas_etl::training::backend_name())
                .unwrap()
                .name();
            let cfg = TdrParams {
                hidden: hidden.clone(),
                batch: *batch,
                precision,
                ..TdrParams::default()
            };
            let (t, p) = if *batch >= 1024 { (10, 6) } else { (200, 200) };
            for round in 1..=2 {
                let tdr_all = time_steps(&cfg, t, all);
                let tdr_one = time_steps(&cfg, t, 1);
                let pol_all = policy_steps(ant, hidden, *batch, precision, p, all);
                let pol_one = policy_steps(ant, hidden, *batch, precision, p, 1);
                println!(
                    "  threads, {name}, {mm}, round {round}: TDR {tdr_one:.2} steps/s on 1 thread, {tdr_all:.2} on {all}; policy (ant shapes) {pol_one:.2} on 1, {pol_all:.2} on {all}"
                );
            }
        }
    }
}

fn main() {
    let quick = std::env::args().any(|a| a == "quick");
    if std::env::args().any(|a| a == "threads") {
        // the thread-count comparison alone, at both sizes
        let profiles = vec![
            ("paper 512×3, batch 1024", vec![512, 512, 512], 1024),
            ("cpu profile 256×2, batch 256", vec![256, 256], 256),
        ];
        let mut precisions = vec![Precision::F32];
        if bf16::best().is_some() {
            precisions.push(Precision::Bf16);
        }
        threads(&profiles, &precisions, &policy_fixture(29, 8));
        return;
    }
    if std::env::args().any(|a| a == "profile-policy") {
        // one configuration only, for `perf record`: by default the CPU-profile policy update at the ant's
        // shapes, f32; `GAS_BENCH_POLICY="obs,action,hidden-hidden-…,batch,precision"` picks another (for
        // example `40,5,512-512-512,256,bf16`, scene's wide policy); `GAS_BENCH_TRAINER=fast` times the fast
        // trainer instead
        let spec = std::env::var("GAS_BENCH_POLICY").unwrap_or("29,8,256-256,256,f32".into());
        let f: Vec<&str> = spec.split(',').collect();
        assert_eq!(
            f.len(),
            5,
            "GAS_BENCH_POLICY: obs,action,hidden,batch,precision"
        );
        let fx = policy_fixture(f[0].parse().unwrap(), f[1].parse().unwrap());
        let hidden: Vec<usize> = f[2].split('-').map(|h| h.parse().unwrap()).collect();
        let batch: usize = f[3].parse().unwrap();
        let precision: Precision = f[4].parse().unwrap();
        let steps = std::env::var("GAS_BENCH_STEPS").map_or(2000, |s| s.parse().unwrap());
        println!("policy update: {spec}, {steps} updates");
        if std::env::var("GAS_BENCH_TRAINER").is_ok_and(|t| t == "fast") {
            // the fast trainer has no parts to time apart: its steps/s on the loop's default threads
            let sps = policy_steps_with(
                &fx,
                &hidden,
                batch,
                precision,
                steps as u64,
                0,
                Trainer::Fast,
            );
            println!(
                "fast trainer: {sps:.2} steps/s on {} threads",
                rayon::current_num_threads()
            );
            return;
        }
        let b = on_threads(default_train_threads(batch, &hidden), || {
            policy_breakdown(&fx, &hidden, batch, precision, steps)
        })
        .unwrap();
        println!("per update (ms): sample, forward+losses, backward, Adam, Polyak = {b:.2?}");
        return;
    }
    if std::env::args().any(|a| a == "profile") {
        // one configuration only, for `perf record`: the paper-size TDR update with the best products
        let cfg = TdrParams {
            precision: Precision::Auto,
            ..TdrParams::default()
        };
        let threads = default_train_threads(cfg.batch, &cfg.hidden);
        let b = on_threads(threads, || breakdown(&cfg, 20)).unwrap();
        println!("per update (ms): sample, forward+loss, backward, Adam, Polyak = {b:.1?}");
        return;
    }
    println!(
        "TDR and policy update speed, burn backend `{}`, {} cores (training loops on their default threads: one at the CPU profile, all at the paper's size), bf16 kernels: {}",
        gas_etl::training::backend_name(),
        rayon::current_num_threads(),
        bf16::best()
            .map(|i| i.name())
            .unwrap_or("none (this CPU lacks them)")
    );
    // the online net's shape [s; g]: 2 × batch rows
    let rate_paper = pieces(size(2048, 64), size(512, 32));
    let rate_cpu = pieces(size(512, 64), size(256, 32));
    if let Some(isa) = bf16::best() {
        for (rows, w) in [size((2048, 512), (64, 32)), size((512, 256), (64, 32))] {
            println!(
                "  bf16 kernel ({}) at [{rows}×{w}]·[{w}×{w}]: y = x·W {:.0} GFLOP/s, dx = dy·Wᵀ {:.0}, dW = xᵀ·dy {:.0}",
                isa.name(),
                bf16_rate(isa, rows, w, w, false, false),
                bf16_rate(isa, rows, w, w, false, true),
                bf16_rate(isa, w, rows, w, true, false),
            );
        }
    }
    let profiles: Vec<(&str, Vec<usize>, usize)> = if support::smoke() {
        vec![("smoke 32×2, batch 32", vec![32, 32], 32)]
    } else if quick {
        vec![("cpu profile 256×2, batch 256", vec![256, 256], 256)]
    } else {
        vec![
            ("paper 512×3, batch 1024", vec![512, 512, 512], 1024),
            ("cpu profile 256×2, batch 256", vec![256, 256], 256),
        ]
    };
    let mut precisions = vec![Precision::F32];
    if bf16::best().is_some() {
        precisions.push(Precision::Bf16);
    }
    for (name, hidden, batch) in &profiles {
        for &precision in &precisions {
            let mm = Matmul::resolve(precision, gas_etl::training::backend_name())
                .unwrap()
                .name();
            let cfg = TdrParams {
                hidden: hidden.clone(),
                batch: *batch,
                precision,
                ..TdrParams::default()
            };
            let sps = time_steps(
                &cfg,
                size(if *batch >= 1024 { 10 } else { 40 }, 3),
                default_train_threads(*batch, hidden),
            );
            let flops = update_flops(&cfg);
            let tail = if precision == Precision::F32 {
                let rate = if *batch >= 1024 { rate_paper } else { rate_cpu };
                ceiling(rate, flops)
            } else {
                format!("{:.2} GFLOP per update", flops / 1e9)
            };
            println!("  TDR {name:<30} {mm:<12} {sps:>7.2} steps/s   ({tail})");
            // the same update through the fast trainer (tdr::fast), on one thread and on every core
            let fast_cfg = TdrParams {
                trainer: Trainer::Fast,
                ..cfg.clone()
            };
            let fast_steps = size(if *batch >= 1024 { 10 } else { 40 }, 3);
            let (one, all) = (
                time_steps(&fast_cfg, fast_steps, 1),
                time_steps(&fast_cfg, fast_steps, 0),
            );
            println!(
                "  TDR {name:<30} {mm:<12} fast trainer: {one:>7.2} steps/s on 1 thread, {all:.2} on {} ({:.2}× the autodiff line at its best)",
                rayon::current_num_threads(),
                one.max(all) / sps
            );
            let b = on_threads(default_train_threads(*batch, hidden), || {
                breakdown(&cfg, size(if *batch >= 1024 { 5 } else { 20 }, 2))
            })
            .unwrap();
            println!(
                "      per update: sample {:.1} ms, forward+loss {:.1} ms, backward {:.1} ms, Adam {:.1} ms, Polyak {:.1} ms",
                b[0], b[1], b[2], b[3], b[4]
            );
        }
    }
    // maze-xy shapes (2-d observations and actions) and the ant's (29-d observations, 8-d actions)
    let fixtures = [(2, 2, policy_fixture(2, 2)), (29, 8, policy_fixture(29, 8))];
    for (name, hidden, batch) in &profiles {
        for (obs, act, fx) in &fixtures {
            for &precision in &precisions {
                let mm = Matmul::resolve(precision, gas_etl::training::backend_name())
                    .unwrap()
                    .name();
                let big = *batch >= 1024;
                let sps = policy_steps(
                    fx,
                    hidden,
                    *batch,
                    precision,
                    size(if big { 10 } else { 40 }, 3),
                    default_train_threads(*batch, hidden),
                );
                let flops =
                    policy_update_flops(*obs, *act, TdrParams::default().out_dim, hidden, *batch);
                let rate = if big { rate_paper } else { rate_cpu };
                println!(
                    "  policy {name:<27} obs {obs:>2}, action {act} {mm:<12} {sps:>7.2} steps/s   ({})",
                    ceiling(rate, flops)
                );
                fast_policy_line(
                    fx,
                    hidden,
                    *batch,
                    precision,
                    size(if big { 10 } else { 40 }, 3),
                    sps,
                );
                let b = on_threads(default_train_threads(*batch, hidden), || {
                    policy_breakdown(
                        fx,
                        hidden,
                        *batch,
                        precision,
                        size(if big { 5 } else { 20 }, 2),
                    )
                })
                .unwrap();
                println!(
                    "      per update: sample {:.1} ms, forward+losses {:.1} ms, backward {:.1} ms, Adam {:.1} ms, Polyak {:.1} ms",
                    b[0], b[1], b[2], b[3], b[4]
                );
            }
        }
    }
    // scene's wide policy (512×3, batch 256; 40-d observations, 5-d actions), the shape `benches/jax_policy.py`
    // ends with
    let scene = policy_fixture(40, 5);
    for &precision in &precisions {
        let mm = Matmul::resolve(precision, gas_etl::training::backend_name())
            .unwrap()
            .name();
        let hidden = size([512, 512, 512], [32, 32, 32]);
        let batch = size(256, 32);
        let sps = policy_steps(
            &scene,
            &hidden,
            batch,
            precision,
            size(20, 3),
            default_train_threads(batch, &hidden),
        );
        let flops = policy_update_flops(40, 5, TdrParams::default().out_dim, &hidden, batch);
        println!(
            "  policy {:<27} obs 40, action 5 {mm:<12} {sps:>7.2} steps/s   ({})",
            format!("wide {}×{}, batch {batch}", hidden[0], hidden.len()),
            ceiling(rate_paper, flops)
        );
        fast_policy_line(&scene, &hidden, batch, precision, size(20, 3), sps);
    }
    if std::env::args().any(|a| a == "no-threads") {
        return;
    }
    if !support::smoke() {
        threads(&profiles, &[Precision::F32], &fixtures[1].2);
    }
    for hidden in size(
        vec![vec![512, 512, 512], vec![256, 256]],
        vec![vec![32, 32]],
    ) {
        let label = format!("embed {}k states, ψ {hidden:?}", size(100, 2));
        let eps = embed_throughput(hidden);
        println!("  {label:<32} {eps:>9.0} states/s");
    }
}

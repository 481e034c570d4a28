//! The training layer shared by ψ (`tdr`) and the policy (`policy`): checkpoints (save, restore, export to the
//! run directory), exact resume's helpers, Polyak averaging, the uniform draws of batch sampling, tensors from
//! slices, and the name of the backend a run trains on. It knows nothing of either model.

pub mod adam;
pub mod fit;
pub mod flat;
pub mod run_dir;
mod trainer;
pub mod transitions;

use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::tensor::{Device, Tensor, TensorData};
use rand_chacha::ChaCha8Rng;
use rand_core::Rng;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

pub use trainer::Trainer;

use crate::artifact::{self, ArtifactError};
use crate::nn::linear::Matmul;
use crate::params::{self, ParamError};

/// Errors of checkpointing.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{path}: {msg}; fix: {fix}")]
    Checkpoint {
        path: PathBuf,
        msg: String,
        fix: String,
    },
    #[error(
        "the loss became non-finite at step {step}; the last good checkpoint ({last}) is kept; fix: lower the learning rate or check the data"
    )]
    NonFiniteLoss { step: u64, last: String },
    #[error(
        "stopped by {} at step {step}, with a checkpoint there ({checkpoint}); fix: rerun the same command to \
         resume from it",
        crate::interrupt::name(*signal)
    )]
    Interrupted {
        signal: i32,
        step: u64,
        checkpoint: String,
    },
    #[error(
        "could not start the training's {threads} thread(s): {msg}; fix: pass fewer --train-threads"
    )]
    Threads { threads: usize, msg: String },
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
}

/// Largest update whose training loop runs on one thread by default, as batch × widest layer², the
/// multiply-adds of its widest product (batch 256 at width 256).
pub const ONE_THREAD_UPDATE: usize = 256 * 256 * 256;

/// Threads a training loop runs its ops on unless told otherwise (`--train-threads`; 0 = every core): one for
/// small updates (batch × widest layer² ≤ [`ONE_THREAD_UPDATE`], the CPU profile), whose ops are too small to
/// share, every core for larger ones. On the project's 2-core machine one thread trained the CPU-profile
/// policy faster than two and ψ as fast, leaving a core for a second job, while two threads trained the
/// paper's size faster, as they did scene's batch-128 policy at width 512 (measured in the sessions that set
/// this rule; their commits give the figures). Results are bit-identical at any thread count, so this is a matter of speed only and not part of a
/// stage's hash.
pub fn default_train_threads(batch: usize, hidden: &[usize]) -> usize {
    let widest = hidden.iter().copied().max().unwrap_or(0);
    if batch.saturating_mul(widest).saturating_mul(widest) <= ONE_THREAD_UPDATE {
        1
    } else {
        0
    }
}

/// Run `f` (a training loop) on a pool of `threads` threads (0: in the current pool, every core by default).
///
/// Training loops reuse freed buffers from then on ([`crate::kernels::alloc::keep_freed_memory`]).
pub fn on_threads<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> Result<R, TrainError> {
    crate::kernels::alloc::keep_freed_memory();
    if threads == 0 {
        return Ok(f());
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| TrainError::Threads {
            threads,
            msg: e.to_string(),
        })?;
    Ok(pool.install(f))
}

/// Adam's betas and epsilon (Kingma & Ba 2015). The defaults are optax's, which the authors' code uses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamParams {
    /// Decay of the first-moment estimate β₁.
    pub beta_1: f64,
    /// Decay of the second-moment estimate β₂.
    pub beta_2: f64,
    /// ε added to the second moment's square root.
    pub epsilon: f64,
}

impl Default for AdamParams {
    fn default() -> Self {
        Self {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon: 1e-8,
        }
    }
}

impl AdamParams {
    pub fn check(&self) -> Result<(), ParamError> {
        for (name, b) in [("adam.beta_1", self.beta_1), ("adam.beta_2", self.beta_2)] {
            if !(0.0..1.0).contains(&b) {
                return Err(ParamError::new(
                    name,
                    format!("must lie in [0, 1) (got {b})"),
                    "give e.g. 0.9 for beta_1 and 0.999 for beta_2",
                ));
            }
        }
        params::positive("adam.epsilon", self.epsilon, "1e-8")
    }

    /// The optimiser: Adam in one pass per parameter ([`adam::FusedAdam`], bit-identical to burn's Adam, whose
    /// f32 settings and checkpoint state it shares).
    pub fn init(&self) -> burn::optim::ModuleOptimizer {
        burn::optim::ModuleOptimizer::from(self.fused())
    }

    /// The one-pass Adam itself (the fast trainers step flat buffers with it).
    pub fn fused(&self) -> adam::FusedAdam {
        adam::FusedAdam {
            beta_1: self.beta_1 as f32,
            beta_2: self.beta_2 as f32,
            epsilon: self.epsilon as f32,
        }
    }
}

/// The backend that runs the network (burn's default device: see the cargo features), recorded in every
/// checkpoint: `flex`, `ndarray`, `cube-cuda`, `cube-wgpu`, `cube-cpu`, ….
pub fn backend_name() -> &'static str {
    static NAME: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    NAME.get_or_init(|| backend_of(&format!("{:?}", Device::default())))
}

/// `Device<Flex(Cpu)>` → `flex`, `Device<Cube(Cuda(..))>` → `cube-cuda` (the device's Debug form).
fn backend_of(debug: &str) -> String {
    let debug = debug
        .strip_prefix("Device<")
        .and_then(|d| d.strip_suffix('>'))
        .unwrap_or(debug);
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_alphanumeric())
            .collect::<String>()
            .to_lowercase()
    };
    let outer = ident(debug);
    if outer == "cube" {
        let inner = debug.get(5..).map(ident).unwrap_or_default();
        format!("cube-{inner}")
    } else {
        outer
    }
}

pub fn uniform(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

pub fn tensor2(v: &[f32], rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v.to_vec(), [rows, cols]), device)
}

/// The value of a one-element tensor as f64 (NaN when it cannot be read).
pub trait ScalarF64 {
    fn into_scalar_f64(self) -> f64;
}

impl ScalarF64 for Tensor<1> {
    fn into_scalar_f64(self) -> f64 {
        self.into_data()
            .try_to_vec::<f32>()
            .map(|v| v[0] as f64)
            .unwrap_or(f64::NAN)
    }
}

/// Flattened parameter values by id.
struct Collect(Vec<(ParamId, Tensor<1>)>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let v = param.val().detach();
        let n = v.shape().num_elements();
        self.0.push((param.id, v.reshape([n])));
    }
}

/// θ̄ ← τ θ + (1 − τ) θ̄ for every parameter with the same id.
struct Polyak {
    online: std::collections::HashMap<ParamId, Tensor<1>>,
    tau: f64,
}

impl ModuleMapper for Polyak {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let id = param.id;
        let Some(on) = self.online.get(&id).cloned() else {
            return param;
        };
        let tau = self.tau;
        param.map(|t| {
            let on = on.reshape(t.shape());
            adam::polyak_one(t, on, tau)
        })
    }
}

/// Polyak-average every parameter of `target` towards the parameter of `online` with the same id.
pub fn polyak<M: Module, T: Module>(online: &M, target: T, tau: f64) -> T {
    let mut c = Collect(Vec::new());
    online.visit(&mut c);
    target.map(&mut Polyak {
        online: c.0.into_iter().collect(),
        tau,
    })
}

/// Where a run keeps its checkpoints: `DIR/checkpoints/step-N/` and `DIR/checkpoints/latest` (a file naming it).
pub fn ckpt_root(dir: &Path) -> PathBuf {
    dir.join("checkpoints")
}

/// The training loops' answer to a stop a signal asked for (`stop`, once the checkpoint at `step` is written
/// as `checkpoint`): an [`TrainError::Interrupted`] to end the stage with.
pub fn interrupted(stop: Option<i32>, step: u64, checkpoint: &str) -> Result<(), TrainError> {
    match stop {
        Some(signal) => Err(TrainError::Interrupted {
            signal,
            step,
            checkpoint: checkpoint.to_string(),
        }),
        None => Ok(()),
    }
}

/// The fix for a checkpoint that cannot be read back.
const DAMAGED_CHECKPOINT_FIX: &str = "delete that checkpoint directory to resume from the one before, or \
     retrain from the start (--force STAGE with `gas-etl run`, a new --out with the training command)";

/// The file in each checkpoint that lists the sha256 of the others, written last.
const CHECKPOINT_SUMS: &str = "sha256.json";

/// Whether checkpoint `ck` holds its files as they were written: a `state.json`, and every file its
/// `sha256.json` lists with that sha256 (checkpoints written before the list existed are trusted).
pub fn checkpoint_intact(ck: &Path) -> Result<(), String> {
    if !ck.join("state.json").is_file() {
        return Err("it has no state.json".into());
    }
    let Ok(bytes) = std::fs::read(ck.join(CHECKPOINT_SUMS)) else {
        return Ok(());
    };
    let sums: std::collections::BTreeMap<String, String> = serde_json::from_slice(&bytes)
        .map_err(|e| format!("its {CHECKPOINT_SUMS} is unreadable ({e})"))?;
    for (file, want) in &sums {
        let got = artifact::file_sha256(&ck.join(file)).map_err(|e| e.to_string())?;
        if got != *want {
            return Err(format!(
                "its {file} differs from the sha256 recorded when it was written"
            ));
        }
    }
    Ok(())
}

/// A trainer's starting point: [`latest_checkpoint`] of `dir` (looked up once: its files are hashed), and
/// how a message names it ("none" without one), which a non-finite loss or a stop falls back on.
pub fn starting_checkpoint(dir: &Path) -> (Option<PathBuf>, String) {
    let found = latest_checkpoint(dir);
    let name = found
        .as_ref()
        .map_or_else(|| "none".into(), |p| p.display().to_string());
    (found, name)
}

/// The newest intact checkpoint of a run: the one `latest` names, else (damaged: cut short by a crash of
/// the machine, say) the one before it, with a warning naming what was passed over. None without `latest`.
pub fn latest_checkpoint(dir: &Path) -> Option<PathBuf> {
    let root = ckpt_root(dir);
    let latest = std::fs::read_to_string(root.join("latest")).ok()?;
    let latest = latest.trim().to_string();
    let mut older: Vec<String> = std::fs::read_dir(&root)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("step-") && *n < latest)
        .collect();
    older.sort();
    for name in std::iter::once(latest).chain(older.into_iter().rev()) {
        let p = root.join(&name);
        if !p.is_dir() {
            continue;
        }
        match checkpoint_intact(&p) {
            Ok(()) => return Some(p),
            Err(why) => tracing::warn!(
                "checkpoint {} is damaged ({why}): passing it over for the one before",
                p.display()
            ),
        }
    }
    None
}

pub fn io(path: &Path) -> impl Fn(std::io::Error) -> TrainError + '_ {
    move |e| TrainError::Artifact(ArtifactError::io(path, e))
}

pub fn rec_err(path: &Path, fix: &str) -> impl Fn(burn::store::RecordError) -> TrainError {
    let path = path.to_path_buf();
    let fix = fix.to_string();
    move |e| {
        let msg = e.to_string();
        if msg.contains("No space left") || msg.contains("os error 28") {
            TrainError::Checkpoint {
                path: path.clone(),
                msg: format!("the disk is full ({msg})"),
                fix: "free space on that disk, then rerun: training resumes from the previous checkpoint, which is intact".into(),
            }
        } else {
            TrainError::Checkpoint {
                path: path.clone(),
                msg,
                fix: fix.clone(),
            }
        }
    }
}

/// Write a checkpoint into a temporary directory and rename it into place; `latest` is replaced atomically.
/// A failure (e.g. disk full) leaves the previous checkpoint and `latest` untouched.
pub fn save_checkpoint<M: Module, T: Module, C: Serialize, S: Serialize>(
    dir: &Path,
    cfg: &C,
    online: &M,
    target: &T,
    optim: &burn::optim::ModuleOptimizer,
    state: &S,
    step: u64,
) -> Result<PathBuf, TrainError> {
    let root = ckpt_root(dir);
    std::fs::create_dir_all(&root).map_err(io(&root))?;
    let name = format!("step-{step:010}");
    let tmp = root.join(format!(".{name}.tmp"));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    let written = write_checkpoint_files(&tmp, cfg, online, target, optim, state);
    if written.is_err() {
        // a failed write (disk full) leaves no partial checkpoint behind, and frees its space
        let _ = std::fs::remove_dir_all(&tmp);
    }
    written?;
    let final_dir = root.join(&name);
    let _ = std::fs::remove_dir_all(&final_dir);
    std::fs::rename(&tmp, &final_dir).map_err(io(&final_dir))?;
    artifact::write_atomic(&root.join("latest"), name.as_bytes())?;
    // keep the two newest checkpoints
    let mut all: Vec<_> = std::fs::read_dir(&root)
        .map_err(io(&root))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("step-"))
        .collect();
    all.sort();
    for old in all.iter().rev().skip(2) {
        let _ = std::fs::remove_dir_all(root.join(old));
    }
    Ok(final_dir)
}

fn write_checkpoint_files<M: Module, T: Module, C: Serialize, S: Serialize>(
    tmp: &Path,
    cfg: &C,
    online: &M,
    target: &T,
    optim: &burn::optim::ModuleOptimizer,
    state: &S,
) -> Result<(), TrainError> {
    let fix = "free disk space and resume";
    online
        .clone()
        .into_record()
        .save(tmp.join("model.bpk"))
        .map_err(rec_err(tmp, fix))?;
    target
        .clone()
        .into_record()
        .save(tmp.join("target.bpk"))
        .map_err(rec_err(tmp, fix))?;
    let optim_bytes = canonical_optimizer_bytes(optim).map_err(rec_err(tmp, fix))?;
    let optim_path = tmp.join("optim.bpk");
    std::fs::write(&optim_path, &optim_bytes[..]).map_err(io(&optim_path))?;
    let cfg_json = serde_json::to_string_pretty(cfg).expect("config serialises");
    std::fs::write(tmp.join("config.json"), cfg_json).map_err(io(tmp))?;
    std::fs::write(
        tmp.join("state.json"),
        serde_json::to_string(state).expect("state serialises"),
    )
    .map_err(io(tmp))?;
    let mut sums = std::collections::BTreeMap::new();
    for f in [
        "model.bpk",
        "target.bpk",
        "optim.bpk",
        "config.json",
        "state.json",
    ] {
        std::fs::File::open(tmp.join(f))
            .and_then(|f| f.sync_all())
            .map_err(io(tmp))?;
        sums.insert(f, artifact::file_sha256(&tmp.join(f))?);
    }
    let sums_path = tmp.join(CHECKPOINT_SUMS);
    std::fs::write(
        &sums_path,
        serde_json::to_string_pretty(&sums).expect("sums serialise") + "\n",
    )
    .and_then(|_| std::fs::File::open(&sums_path).and_then(|f| f.sync_all()))
    .map_err(io(&sums_path))?;
    Ok(())
}

/// The optimiser's state as a burnpack file whose tensors are in name order. burn lists them in the order of
/// its per-parameter hash map, which differs from run to run, so the same state would give other bytes each
/// time. The tensor names (keyed by parameter id), scalars and metadata are burn's own; the reader matches by
/// name, so a file written either way loads the same.
fn canonical_optimizer_bytes(
    optim: &burn::optim::ModuleOptimizer,
) -> Result<burn_pack::Bytes, burn::store::RecordError> {
    let reader = burn_pack::Reader::from_bytes(optim.into_bytes()?)?;
    let scalars = reader.scalars().clone();
    let metadata = reader.metadata().clone();
    sorted_pack(reader.into_tensors()?, &scalars, &metadata)
}

/// A burnpack of `tensors` in name order, with `scalars` and `metadata`.
pub(crate) fn sorted_pack(
    mut tensors: Vec<burn_pack::Tensor>,
    scalars: &std::collections::BTreeMap<String, burn_pack::Scalar>,
    metadata: &std::collections::BTreeMap<String, String>,
) -> Result<burn_pack::Bytes, burn::store::RecordError> {
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    let mut writer = burn_pack::Writer::new(tensors);
    for (key, value) in scalars {
        writer = writer.with_scalar(key, *value);
    }
    for (key, value) in metadata {
        writer = writer.with_metadata(key, value);
    }
    Ok(writer.into_bytes()?)
}

/// Copy the latest checkpoint's model, config and state to the run directory (what `TdrModel::load` and
/// `Policy::load` read).
pub fn export_latest(out: &Path) -> Result<(), TrainError> {
    let ck = latest_checkpoint(out).ok_or_else(|| TrainError::Checkpoint {
        path: out.to_path_buf(),
        msg: "no checkpoint was written".into(),
        fix: "rerun".into(),
    })?;
    for f in ["model.bpk", "config.json", "state.json"] {
        let bytes = std::fs::read(ck.join(f)).map_err(io(&ck))?;
        artifact::write_atomic(&out.join(f), &bytes)?;
    }
    Ok(())
}

/// Restore the weights, target network and optimiser state of checkpoint directory `ck`.
pub fn load_checkpoint<M: Module, T: Module>(
    ck: &Path,
    online: M,
    target: T,
    optim: burn::optim::ModuleOptimizer,
) -> Result<(M, T, burn::optim::ModuleOptimizer), TrainError> {
    let fix = DAMAGED_CHECKPOINT_FIX;
    let load = |f: &str| burn::store::ModuleRecord::load(ck.join(f)).map_err(rec_err(ck, fix));
    let online = online
        .try_load_record(load("model.bpk")?)
        .map_err(rec_err(ck, fix))?;
    let target = target
        .try_load_record(load("target.bpk")?)
        .map_err(rec_err(ck, fix))?
        .no_grad();
    let optim = optim.load(ck.join("optim.bpk")).map_err(rec_err(ck, fix))?;
    Ok((online, target, optim))
}

/// The running sums of `N` losses over one metrics window (`log_every` steps), and the window's speed.
pub struct LossWindow<const N: usize> {
    start: std::time::Instant,
    steps: u64,
    sums: [f64; N],
}

impl<const N: usize> LossWindow<N> {
    pub fn new() -> Self {
        LossWindow {
            start: std::time::Instant::now(),
            steps: 0,
            sums: [0.0; N],
        }
    }

    /// One step's losses.
    pub fn add(&mut self, losses: [f64; N]) {
        self.steps += 1;
        for (s, l) in self.sums.iter_mut().zip(losses) {
            *s += l;
        }
    }

    /// The mean of each loss over the window so far.
    pub fn means(&self) -> [f64; N] {
        let n = self.steps as f64;
        self.sums.map(|s| s / n)
    }

    /// Steps per second since the window started.
    pub fn steps_per_s(&self) -> f64 {
        self.steps as f64 / self.start.elapsed().as_secs_f64().max(1e-9)
    }
}

impl<const N: usize> Default for LossWindow<N> {
    fn default() -> Self {
        Self::new()
    }
}

/// The products older checkpoints (written before the precision setting existed) are read with.
pub fn f32_matmul_name() -> String {
    Matmul::F32.name().into()
}

/// What `state.json` of a checkpoint holds, for both trainers: where training stands and what it ran on. `M` is
/// the trainer's metrics row.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CheckpointState<M> {
    pub step: u64,
    /// ChaCha8 word position of the batch RNG.
    pub rng_word_pos: u128,
    /// The backend that wrote it ([`backend_name`]).
    pub backend: String,
    /// The matrix products that trained it (`f32`, `amx-bf16`, `avx512-bf16`); older checkpoints are f32.
    #[serde(default = "f32_matmul_name")]
    pub matmul: String,
    pub tool_version: String,
    /// sha256 of the training transitions table.
    pub transitions_sha256: String,
    /// sha256 of the frozen ψ's weights (the policy's checkpoints).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tdr_sha256: Option<String>,
    /// The training curve so far.
    pub metrics: Vec<M>,
    /// The loss sums of the metrics window the checkpoint falls in (none at a logged step), so that a run
    /// resumed from it logs that window's row as an uninterrupted run does.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub window_sums: Vec<f64>,
    /// The steps those sums cover.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub window_steps: u64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

impl<M: Clone> CheckpointState<M> {
    /// The state after `step` steps, with the batch RNG at `rng`, trained by this build with `matmul`.
    pub fn now(
        step: u64,
        rng: &ChaCha8Rng,
        matmul: Matmul,
        transitions_sha256: &str,
        tdr_sha256: Option<&str>,
        metrics: &[M],
    ) -> Self {
        Self {
            step,
            rng_word_pos: rng.get_word_pos(),
            backend: backend_name().into(),
            matmul: matmul.name().into(),
            tool_version: artifact::tool_version(),
            transitions_sha256: transitions_sha256.into(),
            tdr_sha256: tdr_sha256.map(String::from),
            metrics: metrics.to_vec(),
            window_sums: Vec::new(),
            window_steps: 0,
        }
    }

    /// The same, with the metrics window the checkpoint falls in.
    pub fn with_window<const N: usize>(mut self, window: &LossWindow<N>) -> Self {
        if window.steps > 0 {
            self.window_sums = window.sums.to_vec();
            self.window_steps = window.steps;
        }
        self
    }

    /// The metrics window to go on with when resuming from this state.
    pub fn window<const N: usize>(&self) -> LossWindow<N> {
        let mut w = LossWindow::new();
        if self.window_steps > 0 && self.window_sums.len() == N {
            w.steps = self.window_steps;
            w.sums.copy_from_slice(&self.window_sums);
        }
        w
    }
}

impl<M> CheckpointState<M> {
    /// Whether this build can continue the state (checkpoint `ck`) with `matmul` products: the same backend
    /// and the same products, or the trainer's error saying which differs and what to do.
    pub fn resumable_with(&self, ck: &Path, matmul: Matmul) -> Result<(), TrainError> {
        let bad = |msg: String, fix: String| TrainError::Checkpoint {
            path: ck.to_path_buf(),
            msg,
            fix,
        };
        if self.backend != backend_name() {
            return Err(bad(
                format!(
                    "written by the `{}` backend, this build runs `{}`",
                    self.backend,
                    backend_name()
                ),
                "resume with a build of that backend".into(),
            ));
        }
        if self.matmul != matmul.name() {
            let was = if self.matmul == "f32" { "f32" } else { "bf16" };
            return Err(bad(
                format!(
                    "trained with {} matrix products, this run would use {}",
                    self.matmul,
                    matmul.name()
                ),
                format!(
                    "resume with the precision it was trained with (precision \"{was}\"), or train into a new directory"
                ),
            ));
        }
        Ok(())
    }
}

/// Read checkpoint `ck` for an exact resume and return its state. Refused unless its `config.json` equals `cfg`
/// once `relax` has copied over what may change between runs (more steps, the precision setting), and unless it
/// was written by this backend, with the products `matmul` and on the table whose sha256 is `transitions`.
pub fn read_resume<C, M>(
    ck: &Path,
    cfg: &C,
    relax: impl Fn(C) -> C,
    matmul: Matmul,
    transitions: &str,
) -> Result<CheckpointState<M>, TrainError>
where
    C: DeserializeOwned + PartialEq,
    M: DeserializeOwned,
{
    let bad = |path: &Path, msg: String, fix: &str| TrainError::Checkpoint {
        path: path.to_path_buf(),
        msg,
        fix: fix.into(),
    };
    let new_dir =
        "resume with the same settings (only --steps may grow), or train into a new directory";
    let cfg_path = ck.join("config.json");
    let saved: C =
        serde_json::from_str(&std::fs::read_to_string(&cfg_path).map_err(io(&cfg_path))?)
            .map_err(|e| bad(&cfg_path, e.to_string(), new_dir))?;
    if relax(saved) != *cfg {
        return Err(bad(
            &cfg_path,
            "the checkpoint was trained with another config".into(),
            new_dir,
        ));
    }
    let state_path = ck.join("state.json");
    let state: CheckpointState<M> =
        serde_json::from_str(&std::fs::read_to_string(&state_path).map_err(io(&state_path))?)
            .map_err(|e| bad(ck, e.to_string(), DAMAGED_CHECKPOINT_FIX))?;
    state.resumable_with(ck, matmul)?;
    if state.transitions_sha256 != transitions {
        return Err(bad(
            ck,
            "the checkpoint was trained on another transitions table".into(),
            "resume with the same --transitions",
        ));
    }
    Ok(state)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_updates_train_on_one_thread_and_large_ones_on_every_core() {
        assert_eq!(default_train_threads(256, &[256, 256]), 1);
        assert_eq!(default_train_threads(64, &[32, 32]), 1);
        assert_eq!(default_train_threads(1024, &[512, 512, 512]), 0);
        assert_eq!(default_train_threads(512, &[256, 256]), 0);
        // the widest product's multiply-adds count, not its rows × columns: batch 128 at width 512 has those
        // of batch 256 at width 256 but twice the work, batch 1024 at width 128 the same work
        assert_eq!(default_train_threads(128, &[512, 512, 512]), 0);
        assert_eq!(default_train_threads(1024, &[128, 128]), 1);
        assert_eq!(Trainer::Fast.default_threads(256, &[256, 256]), 0);
        assert_eq!(Trainer::Autodiff.default_threads(256, &[256, 256]), 1);
    }

    #[test]
    fn checkpoint_state_metrics_read_back_to_the_same_bits() {
        // a resumed run carries its earlier metric rows through state.json; they must come back exact, or a
        // resumed run's metrics.parquet differs from an uninterrupted run's in the last bit
        let values = [
            0.014609136022627353_f64,
            3.999_899_404_048_919_7,
            0.24012028753757478,
        ];
        let rng = <ChaCha8Rng as rand_core::SeedableRng>::seed_from_u64(0);
        let state = CheckpointState::now(300, &rng, Matmul::F32, "00", None, &[values]);
        let ck = tempfile::tempdir().unwrap();
        // written as checkpoints write them, read back by the resume path
        std::fs::write(ck.path().join("config.json"), "7").unwrap();
        std::fs::write(
            ck.path().join("state.json"),
            serde_json::to_string(&state).unwrap(),
        )
        .unwrap();
        let back: CheckpointState<[f64; 3]> =
            read_resume(ck.path(), &7_u32, |c| c, Matmul::F32, "00").unwrap();
        for (a, b) in back.metrics[0].iter().zip(values) {
            assert_eq!(a.to_bits(), b.to_bits(), "{a} read back from {b}");
        }
    }

    #[test]
    fn backend_names() {
        assert_eq!(backend_of("Device<Flex(Cpu)>"), "flex");
        assert_eq!(backend_of("Flex(FlexDevice)"), "flex");
        assert_eq!(backend_of("NdArray(Cpu)"), "ndarray");
        assert_eq!(
            backend_of("Cube(Cuda(CudaDevice { index: 0 }))"),
            "cube-cuda"
        );
        if cfg!(not(any(
            feature = "cuda",
            feature = "wgpu",
            feature = "ndarray",
            feature = "cubecl-cpu"
        ))) && std::env::var_os("BURN_DEVICE").is_none()
        {
            assert_eq!(backend_name(), "flex", "the default build runs on flex");
        }
    }
}

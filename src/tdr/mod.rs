//! The temporal distance representation ψ (paper §3.3): `gas-etl train-tdr` and `gas-etl embed`.
//!
//! Every setting lives in [`TdrParams`] with a one-line comment, checked once into [`TdrConfig`]; the network's
//! shape is [`PsiNet`] (`init`), and [`RunConfig`] is saved as JSON beside every checkpoint (the burn Config /
//! Record split), the weights as burnpack records.

mod embed;
mod evaluate;
pub mod fast;
pub mod model;
pub mod quality;
pub use embed::*;
pub use evaluate::*;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use arrow_array::{ArrayRef, Float64Array, RecordBatch, UInt64Array};
use burn::module::Module;
use burn::tensor::{Device, Tensor};
use indicatif::ProgressBar;
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::artifact::schema;
use crate::artifact::{self, ArtifactError, Provenance, TableSummary};
use crate::graph::embeddings::Embeddings;
use crate::nn::linear;
use crate::nn::mlp::Mlp;
use crate::params::{self, ParamError};
use crate::training::fit::{Objective, RunInputs, Schedule, fit_with};
use crate::training::run_dir::{load_weights, read_run};
use crate::training::transitions::{TransitionData, TransitionsError, read_transitions, read_xy};
use crate::training::{AdamParams, Trainer};
use crate::training::{
    LossWindow, ScalarF64, TrainError, backend_name, export_latest, tensor2, uniform,
};
use model::{PsiNet, Tdr, value};

/// Errors of the TDR stages.
#[derive(Debug, thiserror::Error)]
pub enum TdrError {
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error("{path}: {msg}")]
    Data { path: PathBuf, msg: String },
    #[error(
        "{what} has {got} values but the TDR takes observations of width {want}; fix: give {want} numbers"
    )]
    Width {
        what: String,
        got: usize,
        want: usize,
    },
    #[error(transparent)]
    Train(#[from] TrainError),
    #[error(transparent)]
    Transitions(#[from] TransitionsError),
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
}

/// Every setting of ψ and its training, unchecked, with the paper's defaults (paper App. D); `[tdr]` in a
/// pipeline file. [`TdrParams::check`] gives the [`TdrConfig`] the trainer takes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, documented::DocumentedFields)]
#[serde(deny_unknown_fields)]
pub struct TdrParams {
    /// Hidden widths, each Linear → GELU → LayerNorm (paper: 512, 512, 512).
    pub hidden: Vec<usize>,
    /// ψ width (paper: 32).
    pub out_dim: usize,
    /// Ensemble members (paper: 2; member 0 is exported).
    pub ensemble: usize,
    /// LayerNorm epsilon.
    pub ln_eps: f64,
    /// Discount γ (also the goal offset Geom(1 − γ)).
    pub gamma: f64,
    /// Expectile τ of the value loss.
    pub expectile: f64,
    /// Adam learning rate.
    pub lr: f64,
    /// Adam's beta_1, beta_2 and epsilon (the authors' optax defaults).
    #[serde(default)]
    pub adam: AdamParams,
    /// Target-network Polyak rate, applied after every step.
    pub polyak: f64,
    /// Batch size.
    pub batch: usize,
    /// Training steps.
    pub steps: u64,
    /// Probability of a goal that is a future state of the same trajectory (offset Geom(1 − γ)) …
    pub p_traj_goal: f64,
    /// … else, with this probability, a uniformly random dataset state.
    pub p_random_goal: f64,
    /// RNG seed of the initialisation and the batches.
    pub seed: u64,
    /// Steps between checkpoints (an interrupted run resumes from the last one).
    pub checkpoint_every: u64,
    /// Steps between validation losses on FILE-val (0: never).
    pub val_every: u64,
    /// Steps between metric rows.
    pub log_every: u64,
    /// Matrix products of the dense layers: f32, bf16 (AMX or AVX-512 BF16, f32 accumulation, f32 weights) or auto
    /// (bf16 where the CPU has it); inference (`embed`) always runs f32.
    #[serde(default)]
    pub precision: linear::Precision,
    /// The update: autodiff (burn's, every backend) or fast (written out for ψ's network, one ensemble member
    /// per core, the same loss to float rounding; CPU only).
    #[serde(default, skip_serializing_if = "Trainer::is_autodiff")]
    pub trainer: Trainer,
}

impl Default for TdrParams {
    fn default() -> Self {
        Self {
            hidden: vec![512, 512, 512],
            out_dim: 32,
            ensemble: 2,
            ln_eps: 1e-6,
            gamma: 0.99,
            expectile: 0.999,
            lr: 3e-4,
            adam: AdamParams::default(),
            polyak: 0.005,
            batch: 1024,
            steps: 1_000_000,
            p_traj_goal: 0.625,
            p_random_goal: 0.375,
            seed: 0,
            checkpoint_every: 10_000,
            val_every: 1_000,
            log_every: 100,
            precision: linear::Precision::default(),
            trainer: Trainer::default(),
        }
    }
}

impl TdrParams {
    /// ψ's network for observations `obs_dim` wide.
    pub fn net(&self, obs_dim: usize) -> PsiNet {
        PsiNet {
            obs_dim,
            hidden: self.hidden.clone(),
            out_dim: self.out_dim,
            ensemble: self.ensemble,
            ln_eps: self.ln_eps,
        }
    }

    /// The paper's settings for a dataset (γ, τ, batch, steps over the defaults).
    pub fn for_dataset(d: &crate::settings::DatasetSettings) -> Self {
        Self {
            gamma: d.gamma,
            expectile: d.tdr_expectile,
            batch: d.batch,
            steps: d.tdr_steps,
            ..Self::default()
        }
    }

    /// Validate once, before any work: the checked form is the only one the trainer takes.
    pub fn check(&self) -> Result<TdrConfig, ParamError> {
        params::widths("hidden", &self.hidden)?;
        params::at_least_one("out_dim", self.out_dim as u64, "32")?;
        params::at_least_one("ensemble", self.ensemble as u64, "2")?;
        params::positive("ln_eps", self.ln_eps, "1e-6")?;
        params::open_unit("gamma", self.gamma, "0.99")?;
        params::open_unit("expectile", self.expectile, "0.999")?;
        params::positive("lr", self.lr, "3e-4")?;
        self.adam.check()?;
        params::unit_rate("polyak", self.polyak, "0.005")?;
        params::at_least_one("batch", self.batch as u64, "1024")?;
        params::at_least_one("steps", self.steps, "1000000")?;
        params::training_fits(
            self.batch,
            &self.hidden,
            self.ensemble,
            params::machine_memory(),
        )?;
        if !(self.p_traj_goal >= 0.0
            && self.p_random_goal >= 0.0
            && (self.p_traj_goal + self.p_random_goal - 1.0).abs() <= 1e-9)
        {
            return Err(ParamError::new(
                "p_traj_goal",
                format!(
                    "and p_random_goal must be ≥ 0 and add up to 1 (got {} + {})",
                    self.p_traj_goal, self.p_random_goal
                ),
                "give e.g. 0.625 and 0.375 (the paper's)",
            ));
        }
        params::at_least_one("checkpoint_every", self.checkpoint_every, "10000")?;
        params::at_least_one("log_every", self.log_every, "100")?;
        let matmul = linear::Matmul::resolve(self.precision, backend_name())?;
        self.trainer.check("trainer", backend_name())?;
        Ok(TdrConfig {
            params: self.clone(),
            matmul,
            threads: self.trainer.default_threads(self.batch, &self.hidden),
        })
    }
}

/// Checked settings of ψ's training: made only by [`TdrParams::check`]. Serialises as its params.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TdrConfig {
    #[serde(flatten)]
    params: TdrParams,
    /// The dense layers' products `precision` resolved to on this CPU.
    #[serde(skip)]
    matmul: linear::Matmul,
    /// Threads of the training loop (a run-time choice: results do not depend on it).
    #[serde(skip)]
    threads: usize,
}

impl std::ops::Deref for TdrConfig {
    type Target = TdrParams;
    fn deref(&self) -> &TdrParams {
        &self.params
    }
}

impl TdrConfig {
    pub fn params(&self) -> &TdrParams {
        &self.params
    }

    /// The products the dense layers use in training.
    pub fn matmul(&self) -> linear::Matmul {
        self.matmul
    }

    /// The same settings with the training loop on `threads` threads (0: every core; None keeps the default
    /// for the size, [`crate::training::default_train_threads`]).
    pub fn with_threads(mut self, threads: Option<usize>) -> Self {
        if let Some(n) = threads {
            self.threads = n;
        }
        self
    }

    /// Threads of the training loop.
    pub fn threads(&self) -> usize {
        self.threads
    }
}

/// What `config.json` beside ψ's weights holds: the observation width and the settings it was trained with
/// (the burn Config / Record split: build the net from it, then load the record).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// Observation width (from the transitions table).
    pub obs_dim: usize,
    #[serde(flatten)]
    pub params: TdrParams,
}

impl RunConfig {
    pub fn net(&self) -> PsiNet {
        self.params.net(self.obs_dim)
    }
}

/// One batch of (state, next state, goal) rows with reward and mask.
pub struct Batch {
    pub s: Vec<f32>,
    pub s_next: Vec<f32>,
    pub g: Vec<f32>,
    pub reward: Vec<f32>,
    pub mask: Vec<f32>,
}

/// Sample a batch (paper App. D): i uniform; goal with p a future state at offset Geom(1 − γ) ≥ 1 clipped to the
/// trajectory end, otherwise a uniform random state; reward −1 and mask 1 unless goal == i.
pub fn sample_batch(data: &TransitionData, cfg: &TdrConfig, rng: &mut ChaCha8Rng) -> Batch {
    let n = data.len();
    let d = data.dim;
    let b = cfg.batch;
    let mut out = Batch {
        s: Vec::with_capacity(b * d),
        s_next: Vec::with_capacity(b * d),
        g: Vec::with_capacity(b * d),
        reward: Vec::with_capacity(b),
        mask: Vec::with_capacity(b),
    };
    let ln_gamma = cfg.gamma.ln();
    for _ in 0..b {
        let i = (uniform(rng) * n as f64) as usize % n;
        let goal = if uniform(rng) < cfg.p_traj_goal {
            // Geom(p = 1 − γ) on {1, 2, …}
            let u = 1.0 - uniform(rng); // (0, 1]
            let off = (u.ln() / ln_gamma).floor() as u64 + 1;
            (i as u64 + off).min(data.traj_end[i] as u64) as usize
        } else {
            (uniform(rng) * n as f64) as usize % n
        };
        out.s.extend_from_slice(data.row(i));
        out.s_next
            .extend_from_slice(&data.next_obs[i * d..(i + 1) * d]);
        out.g.extend_from_slice(data.row(goal));
        let hit = goal == i;
        out.reward.push(if hit { 0.0 } else { -1.0 });
        out.mask.push(if hit { 0.0 } else { 1.0 });
    }
    out
}

/// The expectile value loss of paper §3.3 for one batch; returns (loss, mean ψ-distance of member 0).
pub fn loss(
    online: &Tdr,
    target: &Tdr,
    batch: &Batch,
    cfg: &TdrConfig,
    device: &Device,
) -> (Tensor<1>, Tensor<1>) {
    let b = batch.reward.len();
    let d = batch.s.len() / b;
    let s = tensor2(&batch.s, b, d, device);
    let s_next = tensor2(&batch.s_next, b, d, device);
    let g = tensor2(&batch.g, b, d, device);
    let r = tensor2(&batch.reward, b, 1, device);
    let mask = tensor2(&batch.mask, b, 1, device);
    // Target values, no gradient: one pass per member over [s'; s; g].
    let stacked = Tensor::cat(vec![s_next, s.clone(), g.clone()], 0);
    let mut v_next = Vec::new();
    let mut v_cur = Vec::new();
    for m in &target.members {
        let p = m.forward(stacked.clone()).detach();
        let pn = p.clone().narrow(0, 0, b);
        let ps = p.clone().narrow(0, b, b);
        let pg = p.narrow(0, 2 * b, b);
        v_next.push(value(pn, pg.clone()));
        v_cur.push(value(ps, pg));
    }
    let k = v_next.len();
    let min_next = v_next
        .iter()
        .skip(1)
        .fold(v_next[0].clone(), |a, x| a.min_pair(x.clone()));
    let mean_cur = v_cur
        .iter()
        .skip(1)
        .fold(v_cur[0].clone(), |a, x| a + x.clone())
        / k as f64;
    let adv = r.clone() + mask.clone() * min_next * cfg.gamma - mean_cur;
    let w =
        adv.greater_equal_elem(0.0).float() * (2.0 * cfg.expectile - 1.0) + (1.0 - cfg.expectile);
    let online_in = Tensor::cat(vec![s, g], 0);
    let mut total: Option<Tensor<1>> = None;
    let mut dist0: Option<Tensor<1>> = None;
    for (m, vn) in online.members.iter().zip(&v_next) {
        let p = m.forward(online_in.clone());
        let ps = p.clone().narrow(0, 0, b);
        let pg = p.narrow(0, b, b);
        let v = value(ps, pg);
        if dist0.is_none() {
            dist0 = Some(v.clone().detach().neg().mean());
        }
        let q = r.clone() + mask.clone() * vn.clone() * cfg.gamma;
        let l = (w.clone() * (q - v).powi_scalar(2)).mean();
        total = Some(match total {
            None => l,
            Some(t) => t + l,
        });
    }
    (total.expect("ensemble ≥ 1"), dist0.expect("ensemble ≥ 1"))
}

/// Training state saved in `state.json` of each checkpoint.
pub type TrainState = crate::training::CheckpointState<MetricRow>;

/// One row of the training curve: the metrics table's columns, and the window's speed, which `state.json` and the
/// progress line show but the table leaves out (a wall-clock figure would make it differ between equal runs).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct MetricRow {
    pub step: u64,
    pub loss: f64,
    pub mean_distance: f64,
    pub val_loss: Option<f64>,
    pub steps_per_s: f64,
}

/// A trained ψ, ready to embed: member 0 and its config.
pub struct TdrModel {
    pub config: RunConfig,
    pub net: Mlp,
    pub device: Device,
    /// sha256 of model.bpk (what downstream artifacts record as their ψ).
    pub weights_sha256: String,
    /// sha256 of the transitions table it was trained on (from `state.json`; None for a bare checkpoint).
    pub transitions_sha256: Option<String>,
}

impl TdrModel {
    /// Refuse an observation (`what` names it, e.g. `start`) whose width is not the one ψ was trained on.
    pub fn check_observation(&self, what: &str, obs: &[f32]) -> Result<(), TdrError> {
        let dim = self.config.obs_dim;
        if obs.len() == dim {
            return Ok(());
        }
        Err(TdrError::Width {
            what: what.to_string(),
            got: obs.len(),
            want: dim,
        })
    }

    /// Load the exported model of a run directory (`DIR/model.bpk` + `DIR/config.json`), or a checkpoint dir.
    pub fn load(dir: &Path) -> Result<Self, TdrError> {
        let (config, state): (RunConfig, Option<TrainState>) = read_run(
            dir,
            "TDR",
            "point --tdr at a directory written by `gas-etl train-tdr`",
        )?;
        let device = Device::default();
        let mut rng = ChaCha8Rng::seed_from_u64(config.params.seed);
        let net = load_weights(config.net().init(&mut rng, &device), dir)?;
        let wpath = dir.join("model.bpk");
        let weights_sha256 = artifact::file_sha256(&wpath)?;
        let net = net.members.into_iter().next().expect("ensemble ≥ 1");
        Ok(Self {
            config,
            net,
            device,
            weights_sha256,
            transitions_sha256: state.map(|st| st.transitions_sha256),
        })
    }

    /// ψ₀ of rows of observations (row-major), in batches.
    pub fn embed_rows(&self, obs: &[f32], progress: &ProgressBar) -> Vec<f32> {
        let d = self.config.obs_dim;
        let n = obs.len() / d;
        let chunk = 4096;
        let mut out = Vec::with_capacity(n * self.config.params.out_dim);
        let mut i = 0;
        while i < n {
            let m = chunk.min(n - i);
            let x = tensor2(&obs[i * d..(i + m) * d], m, d, &self.device);
            let y = self.net.forward(x).into_data();
            out.extend(y.try_to_vec::<f32>().expect("float output"));
            i += m;
            progress.inc(m as u64);
        }
        out
    }
}

/// What `train-tdr` did.
#[derive(Debug)]
pub struct TrainOutcome {
    pub dir: PathBuf,
    pub steps: u64,
    pub resumed_from: Option<u64>,
    pub last: Option<MetricRow>,
    pub wall_s: f64,
}

fn metrics_table(
    rows: &[MetricRow],
    path: &Path,
    prov: Provenance,
) -> Result<TableSummary, ArtifactError> {
    let schema = crate::artifact::schema::tdr_metrics();
    let cols: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from(
            rows.iter().map(|r| r.step).collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from(
            rows.iter().map(|r| r.loss).collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from(
            rows.iter().map(|r| r.mean_distance).collect::<Vec<_>>(),
        )),
        Arc::new(rows.iter().map(|r| r.val_loss).collect::<Float64Array>()),
    ];
    let batch =
        RecordBatch::try_new(schema.clone(), cols).map_err(|source| ArtifactError::Arrow {
            path: path.to_path_buf(),
            source,
        })?;
    artifact::write_table(path, schema, &[batch], prov)
}

/// ψ's ensemble, its target (a copy without gradients) and Adam, from the config's seed.
pub fn init_nets(
    cfg: &TdrConfig,
    obs_dim: usize,
    device: &Device,
) -> (Tdr, Tdr, burn::optim::ModuleOptimizer) {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let online = cfg
        .net(obs_dim)
        .init(&mut rng, device)
        .with_matmul(cfg.matmul());
    let target = online.clone().no_grad();
    (online, target, cfg.adam.init())
}

/// The training table and, when given, the validation table, which must have the same observation width.
fn read_train_val(
    transitions: &Path,
    val: Option<&Path>,
) -> Result<(TransitionData, Option<TransitionData>), TdrError> {
    let data = read_transitions(transitions)?;
    let Some(v) = val else {
        return Ok((data, None));
    };
    let val_data = read_transitions(v)?;
    if val_data.dim != data.dim {
        return Err(TdrError::Data {
            path: v.to_path_buf(),
            msg: format!(
                "observation width {} differs from the training table's {}; fix: pass the -val file of the same dataset",
                val_data.dim, data.dim
            ),
        });
    }
    Ok((data, Some(val_data)))
}

/// The loss on one validation batch (drawn from a seed fixed by `step`, so the curve is reproducible), without
/// gradients.
fn validation_loss(
    online: &Tdr,
    target: &Tdr,
    v: &TransitionData,
    cfg: &TdrConfig,
    step: u64,
    device: &Device,
) -> f64 {
    let mut vr = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_add(step));
    let vb = sample_batch(v, cfg, &mut vr);
    let (vl, _) = loss(
        &online.valid(),
        &target.valid(),
        &vb,
        cfg,
        &device.clone().inner(),
    );
    vl.into_scalar_f64()
}

/// The state of checkpoint `ck` for an exact resume of `run`: only the steps (and the precision setting, whose
/// products are checked by name) may differ from the checkpoint's.
fn resume_state(
    ck: &Path,
    run: &RunConfig,
    cfg: &TdrConfig,
    transitions_sha256: &str,
) -> Result<TrainState, TdrError> {
    let relax = |saved: RunConfig| RunConfig {
        params: TdrParams {
            steps: cfg.steps,
            precision: cfg.precision,
            trainer: cfg.trainer,
            ..saved.params
        },
        ..saved
    };
    Ok(crate::training::read_resume(
        ck,
        run,
        relax,
        cfg.matmul(),
        transitions_sha256,
    )?)
}

impl MetricRow {
    /// The row of the window that ends at `step`.
    fn of(step: u64, window: &LossWindow<2>, val_loss: Option<f64>) -> Self {
        let [loss, mean_distance] = window.means();
        MetricRow {
            step,
            loss,
            mean_distance,
            val_loss,
            steps_per_s: window.steps_per_s(),
        }
    }
}

/// ψ's part of the shared training loop ([`fit`]): batches, the expectile loss, and metrics rows with the
/// validation loss every `val_every` steps.
struct PsiObjective<'a> {
    data: &'a TransitionData,
    val: Option<&'a TransitionData>,
    cfg: &'a TdrConfig,
    device: &'a Device,
}

impl Objective<2> for PsiObjective<'_> {
    type Online = Tdr;
    type Target = Tdr;
    type Batch = Batch;
    type Parts = Tensor<1>;
    type Row = MetricRow;
    type Error = TdrError;

    fn sample(&self, rng: &mut ChaCha8Rng) -> Batch {
        sample_batch(self.data, self.cfg, rng)
    }

    fn loss(&self, online: &Tdr, target: &Tdr, batch: &Batch) -> (Tensor<1>, Tensor<1>) {
        loss(online, target, batch, self.cfg, self.device)
    }

    fn window_entries(&self, total: f64, dist: Tensor<1>) -> [f64; 2] {
        [total, dist.into_scalar_f64()]
    }

    fn row(
        &self,
        step: u64,
        window: &LossWindow<2>,
        online: &Tdr,
        target: &Tdr,
    ) -> (MetricRow, String) {
        let cfg = self.cfg;
        let val_loss = match (self.val, cfg.val_every) {
            (Some(v), e) if e > 0 && (step.is_multiple_of(e) || step == cfg.steps) => {
                Some(validation_loss(online, target, v, cfg, step, self.device))
            }
            _ => None,
        };
        let row = MetricRow::of(step, window, val_loss);
        let message = format!(
            "loss {:.4} dist {:.2} {:.1} steps/s",
            row.loss, row.mean_distance, row.steps_per_s
        );
        (row, message)
    }
}

/// `gas-etl train-tdr`: train ψ on a transitions table, checkpointing into `out`; `resume` continues from the
/// latest checkpoint exactly (same weights, optimiser state and batch RNG as an uninterrupted run).
pub fn train(
    transitions: &Path,
    val: Option<&Path>,
    out: &Path,
    cfg: &TdrConfig,
    resume: bool,
    progress: &ProgressBar,
) -> Result<TrainOutcome, TdrError> {
    let started = Instant::now();
    let (data, val_data) = read_train_val(transitions, val)?;
    let run = RunConfig {
        obs_dim: data.dim,
        params: cfg.params().clone(),
    };
    let transitions_sha256 = artifact::file_sha256(transitions)?;
    let device = Device::default().autodiff();
    let nets = init_nets(cfg, data.dim, &device);
    let batch_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x9e37_79b9_7f4a_7c15);
    let objective = PsiObjective {
        data: &data,
        val: val_data.as_ref(),
        cfg,
        device: &device,
    };
    let schedule = Schedule {
        steps: cfg.steps,
        lr: cfg.lr,
        polyak: cfg.polyak,
        log_every: cfg.log_every,
        checkpoint_every: cfg.checkpoint_every,
        threads: cfg.threads(),
        matmul: cfg.matmul(),
    };
    let inputs = RunInputs {
        config: &run,
        transitions_sha256: &transitions_sha256,
        tdr_sha256: None,
    };
    let check = |ck: &Path| resume_state(ck, &run, cfg, &transitions_sha256);
    let fast = |online, target, optim| fast::learner(online, target, optim, cfg);
    let fitted = fit_with(
        cfg.trainer,
        &objective,
        &schedule,
        out,
        &inputs,
        nets,
        fast,
        batch_rng,
        resume,
        check,
        progress,
    )?;
    let (step, resumed_from, metrics) = (fitted.steps, fitted.resumed_from, fitted.metrics);
    export_latest(out)?;
    let mut inputs = BTreeMap::new();
    inputs.insert("transitions".into(), transitions_sha256);
    let prov = Provenance::new(crate::artifact::schema::TDR_METRICS, &run, inputs);
    metrics_table(&metrics, &out.join("metrics.parquet"), prov)?;
    Ok(TrainOutcome {
        dir: out.to_path_buf(),
        steps: step,
        resumed_from,
        last: metrics.last().cloned(),
        wall_s: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `config.json` as gas-etl 0.3 wrote it beside ψ's weights (no `adam`).
    const CONFIG_0_3: &str = r#"{"obs_dim": 29, "hidden": [256, 256], "out_dim": 32, "ensemble": 2,
        "ln_eps": 1e-6, "gamma": 0.99, "expectile": 0.95, "lr": 0.0003, "polyak": 0.005, "batch": 256,
        "steps": 25000, "p_traj_goal": 0.625, "p_random_goal": 0.375, "seed": 0, "checkpoint_every": 2500,
        "val_every": 1000, "log_every": 100, "precision": "f32"}"#;

    #[test]
    fn run_configs_of_earlier_versions_load_with_the_adam_they_trained_with() {
        let run: RunConfig = serde_json::from_str(CONFIG_0_3).unwrap();
        assert_eq!(run.obs_dim, 29);
        assert_eq!(run.params.adam, AdamParams::default());
        assert_eq!(run.params.adam.epsilon, 1e-8);
        assert_eq!(run.net().hidden, vec![256, 256]);
        // an unknown key is refused through the flattened settings
        let bad = CONFIG_0_3.replace("\"seed\"", "\"sead\"");
        assert!(serde_json::from_str::<RunConfig>(&bad).is_err());
    }

    #[test]
    fn params_are_checked_by_field() {
        let field = |p: TdrParams| p.check().unwrap_err().field;
        let d = TdrParams::default;
        assert_eq!(
            field(TdrParams {
                hidden: vec![],
                ..d()
            }),
            "hidden"
        );
        assert_eq!(field(TdrParams { gamma: 1.0, ..d() }), "gamma");
        assert_eq!(field(TdrParams { lr: -1.0, ..d() }), "lr");
        assert_eq!(field(TdrParams { steps: 0, ..d() }), "steps");
        assert_eq!(
            field(TdrParams {
                p_traj_goal: 0.5,
                ..d()
            }),
            "p_traj_goal"
        );
        let mut p = d();
        p.adam.beta_2 = 1.0;
        assert_eq!(field(p), "adam.beta_2");
        let c = d().check().unwrap();
        assert_eq!(c.net(2).obs_dim, 2);
        assert_eq!(
            serde_json::to_value(&c).unwrap(),
            serde_json::to_value(d()).unwrap(),
            "the checked form serialises as its params"
        );
    }
}

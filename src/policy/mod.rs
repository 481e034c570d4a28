//! The low-level agent (paper §4.3): value V(s, z), a 2-member critic Q(s, a, z) trained on random unit
//! directions with reward ⟨ψ(s′) − ψ(s), z⟩, and a DDPG+BC actor on subgoal directions — `gas-etl train-policy`.
//! ψ is the frozen TDR; all three losses share one Adam step; the target critic follows by Polyak averaging.

mod data;
pub mod fast;
mod saved;
pub use data::*;
pub use saved::*;

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use indicatif::ProgressBar;
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::artifact;
use crate::artifact::table;
use crate::nn::linear::{Matmul, Precision};
use crate::nn::mlp::{Mlp, SequentialIds};
use crate::params::{self, ParamError};
use crate::tdr::{TdrError, TdrModel};
use crate::training::fit::{Objective, RunInputs, Schedule, fit_with};
use crate::training::run_dir::{load_weights, read_run};
use crate::training::transitions::{TransitionsError, read_transitions};
use crate::training::{
    AdamParams, LossWindow, ScalarF64, TrainError, Trainer, backend_name, export_latest, tensor2,
    uniform,
};

/// Errors of the policy stage.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error(transparent)]
    Param(#[from] ParamError),
    /// The frozen ψ could not be loaded.
    #[error(transparent)]
    Tdr(#[from] TdrError),
    #[error(transparent)]
    Train(#[from] TrainError),
    #[error(transparent)]
    Transitions(#[from] TransitionsError),
    #[error(transparent)]
    Artifact(#[from] artifact::ArtifactError),
}

/// How the actor's subgoal is chosen for transition i (paper §4.3.2; docs/method.md, Low-level policy).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Subgoal {
    /// min(i + Geom(1 − γ), F_sub(i)) — the reference code (default).
    Ref,
    /// F_sub(i) exactly — the paper's text.
    Paper,
    /// min(i + c, trajectory end) — the step-based ablation.
    Step(u32),
    /// A random unit direction — the random ablation.
    Random,
}

impl std::str::FromStr for Subgoal {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ref" => Ok(Self::Ref),
            "paper" => Ok(Self::Paper),
            "random" => Ok(Self::Random),
            _ => match s.strip_prefix("step:").and_then(|c| c.parse::<u32>().ok()) {
                Some(c) if c >= 1 => Ok(Self::Step(c)),
                _ => Err(format!(
                    "unknown subgoal rule `{s}`; fix: use ref, paper, step:C (C ≥ 1) or random"
                )),
            },
        }
    }
}

/// Every setting of the low-level agent, unchecked, with the paper's defaults (paper App. D); `[policy]` in a
/// pipeline file. [`PolicyParams::check`] gives the [`PolicyConfig`] the trainer takes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, documented::DocumentedFields)]
#[serde(deny_unknown_fields)]
pub struct PolicyParams {
    /// Hidden widths of value, critics and (unless `actor_hidden` is set) actor (paper: 512, 512, 512).
    pub hidden: Vec<usize>,
    /// Hidden widths of the actor alone (unset: `hidden`); the critics' products are most of an update, so a wide
    /// actor beside narrower value and critics trains at a fraction of a wide agent's cost.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actor_hidden: Option<Vec<usize>>,
    /// Discount γ.
    pub gamma: f64,
    /// Expectile of the value loss.
    pub value_expectile: f64,
    /// BC weight α.
    pub alpha: f64,
    /// H_TD (the F_sub threshold).
    #[serde(deserialize_with = "crate::params::whole_u32")]
    pub way_steps: u32,
    /// Subgoal rule: ref = min(i + Geom(1 − γ), F_sub(i)) (paper); step:C and random are the ablations.
    pub subgoal: Subgoal,
    /// Adam learning rate.
    pub lr: f64,
    /// Adam's beta_1, beta_2 and epsilon (ε 1e-5, burn's default, as every policy so far; the authors' optax uses
    /// 1e-8).
    #[serde(default = "policy_adam")]
    pub adam: AdamParams,
    /// Target-critic Polyak rate.
    pub polyak: f64,
    /// Batch size.
    pub batch: usize,
    /// Training steps.
    pub steps: u64,
    /// RNG seed of the initialisation and the batches.
    pub seed: u64,
    /// Steps between checkpoints (an interrupted run resumes from the last one).
    pub checkpoint_every: u64,
    /// Steps between metric rows.
    pub log_every: u64,
    /// Matrix products of training: f32, bf16 or auto (as for ψ); acting always runs f32.
    #[serde(default)]
    pub precision: Precision,
    /// The update: autodiff (burn's, every backend) or fast (written out for the agent's networks, the
    /// independent passes side by side, the same losses to float rounding; CPU only).
    #[serde(default, skip_serializing_if = "Trainer::is_autodiff")]
    pub trainer: Trainer,
}

fn policy_adam() -> AdamParams {
    AdamParams {
        epsilon: 1e-5,
        ..AdamParams::default()
    }
}

impl Default for PolicyParams {
    fn default() -> Self {
        Self {
            hidden: vec![512, 512, 512],
            actor_hidden: None,
            gamma: 0.99,
            value_expectile: 0.7,
            alpha: 1.0,
            way_steps: 8,
            subgoal: Subgoal::Ref,
            lr: 3e-4,
            adam: policy_adam(),
            polyak: 0.005,
            batch: 1024,
            steps: 1_000_000,
            seed: 0,
            checkpoint_every: 10_000,
            log_every: 100,
            precision: Precision::default(),
            trainer: Trainer::default(),
        }
    }
}

impl PolicyParams {
    /// The paper's settings for a dataset (γ, α, H, batch, steps over the defaults).
    pub fn for_dataset(d: &crate::settings::DatasetSettings) -> Self {
        Self {
            gamma: d.gamma,
            alpha: d.alpha,
            way_steps: d.way_steps,
            batch: d.batch,
            steps: d.policy_steps,
            ..Self::default()
        }
    }

    /// Validate once, before any work: the checked form is the only one the trainer takes.
    pub fn check(&self) -> Result<PolicyConfig, ParamError> {
        params::widths("hidden", &self.hidden)?;
        if let Some(w) = &self.actor_hidden {
            params::widths("actor_hidden", w)?;
        }
        params::open_unit("gamma", self.gamma, "0.99")?;
        params::open_unit("value_expectile", self.value_expectile, "0.7")?;
        params::non_negative("alpha", self.alpha, "1")?;
        params::way_steps(self.way_steps)?;
        if let Subgoal::Step(0) = self.subgoal {
            return Err(ParamError::new(
                "subgoal",
                "step:C needs C ≥ 1 (got step:0)",
                "use ref, paper, step:C with C ≥ 1, or random",
            ));
        }
        params::positive("lr", self.lr, "3e-4")?;
        self.adam.check()?;
        params::unit_rate("polyak", self.polyak, "0.005")?;
        params::at_least_one("batch", self.batch as u64, "1024")?;
        params::at_least_one("steps", self.steps, "1000000")?;
        let memory = params::machine_memory();
        params::training_fits(self.batch, &self.hidden, 2, memory)?;
        params::training_fits(self.batch, self.actor_widths(), 1, memory)?;
        params::at_least_one("checkpoint_every", self.checkpoint_every, "10000")?;
        params::at_least_one("log_every", self.log_every, "100")?;
        let matmul = Matmul::resolve(self.precision, backend_name())?;
        self.trainer.check("trainer", backend_name())?;
        Ok(PolicyConfig {
            params: self.clone(),
            matmul,
            threads: self.trainer.default_threads(
                self.batch,
                &[self.hidden.as_slice(), self.actor_widths()].concat(),
            ),
        })
    }

    /// The actor's hidden widths: `actor_hidden`, else `hidden`.
    pub fn actor_widths(&self) -> &[usize] {
        self.actor_hidden.as_deref().unwrap_or(&self.hidden)
    }
}

/// Checked settings of the agent's training: made only by [`PolicyParams::check`]. Serialises as its params.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PolicyConfig {
    #[serde(flatten)]
    params: PolicyParams,
    #[serde(skip)]
    matmul: Matmul,
    /// Threads of the training loop (a run-time choice: results do not depend on it).
    #[serde(skip)]
    threads: usize,
}

impl std::ops::Deref for PolicyConfig {
    type Target = PolicyParams;
    fn deref(&self) -> &PolicyParams {
        &self.params
    }
}

impl PolicyConfig {
    pub fn params(&self) -> &PolicyParams {
        &self.params
    }

    /// The products the dense layers use in training.
    pub fn matmul(&self) -> Matmul {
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

/// The agent's network shapes: value V(s, z), two critics Q(s, a, z) and the actor, over these widths. Built
/// with [`AgentNet::init`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentNet {
    /// Observation width (from the data).
    pub obs_dim: usize,
    /// Action width (from the data).
    pub action_dim: usize,
    /// ψ width (from the TDR).
    pub psi_dim: usize,
    /// Widths of the value and the critics.
    pub hidden: Vec<usize>,
    /// Widths of the actor.
    pub actor_hidden: Vec<usize>,
}

impl AgentNet {
    /// Fresh weights drawn from `rng`, parameter ids 1, 2, 3, ….
    pub fn init(&self, rng: &mut ChaCha8Rng, device: &Device) -> Agent {
        let (o, a, z) = (self.obs_dim, self.action_dim, self.psi_dim);
        let value = Mlp::new(o + z, &self.hidden, 1, 1e-6, rng, device);
        let critics = (0..2)
            .map(|_| Mlp::new(o + a + z, &self.hidden, 1, 1e-6, rng, device))
            .collect();
        let actor = Mlp::build(o + z, &self.actor_hidden, a, None, 1e-2, rng, device);
        Agent {
            value,
            critics,
            actor,
        }
        .map(&mut SequentialIds(1))
    }
}

/// What `config.json` beside the agent's weights holds: the widths from the data and ψ, and the settings it
/// was trained with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    pub obs_dim: usize,
    pub action_dim: usize,
    pub psi_dim: usize,
    #[serde(flatten)]
    pub params: PolicyParams,
}

impl RunConfig {
    pub fn net(&self) -> AgentNet {
        AgentNet {
            obs_dim: self.obs_dim,
            action_dim: self.action_dim,
            psi_dim: self.psi_dim,
            hidden: self.params.hidden.clone(),
            actor_hidden: self.params.actor_widths().to_vec(),
        }
    }
}

/// Value, critic ensemble and actor, optimised together.
#[derive(Module, Debug)]
pub struct Agent {
    pub value: Mlp,
    pub critics: Vec<Mlp>,
    pub actor: Mlp,
}

/// The target critic ensemble.
#[derive(Module, Debug)]
pub struct Critics {
    pub members: Vec<Mlp>,
}

impl Agent {
    /// The same agent with its dense layers multiplying as `matmul` says.
    pub fn with_matmul(self, matmul: Matmul) -> Self {
        Self {
            value: self.value.with_matmul(matmul),
            critics: self
                .critics
                .into_iter()
                .map(|c| c.with_matmul(matmul))
                .collect(),
            actor: self.actor.with_matmul(matmul),
        }
    }

    /// clip(actor mean(obs, z), −1, 1) for rows of observations and unit directions.
    pub fn act(&self, obs: Tensor<2>, z: Tensor<2>) -> Tensor<2> {
        self.actor
            .forward(Tensor::cat(vec![obs, z], 1))
            .clamp(-1.0, 1.0)
    }
}

fn min_pair(qs: Vec<Tensor<2>>) -> Tensor<2> {
    let mut it = qs.into_iter();
    let first = it.next().expect("two critics");
    it.fold(first, |a, b| a.min_pair(b))
}

/// The three losses of docs/method.md, Low-level policy (their sum, and each part for the metrics).
pub fn losses(
    agent: &Agent,
    target: &Critics,
    b: &PolicyBatch,
    cfg: &PolicyConfig,
    net: &AgentNet,
    device: &Device,
) -> (Tensor<1>, [Tensor<1>; 3]) {
    let n = b.r.len();
    let (o, ad, k) = (net.obs_dim, net.action_dim, net.psi_dim);
    let s = tensor2(&b.s, n, o, device);
    let s_next = tensor2(&b.s_next, n, o, device);
    let a = tensor2(&b.a, n, ad, device);
    let z = tensor2(&b.z, n, k, device);
    let za = tensor2(&b.z_actor, n, k, device);
    let r = tensor2(&b.r, n, 1, device);
    let saz = Tensor::cat(vec![s.clone(), a.clone(), z.clone()], 1);
    // value: expectile regression towards min_k Q̄_k(s, a, z)
    let q_target = min_pair(
        target
            .members
            .iter()
            .map(|m| m.forward(saz.clone()).detach())
            .collect(),
    );
    let v = agent
        .value
        .forward(Tensor::cat(vec![s.clone(), z.clone()], 1));
    let diff = q_target - v;
    let w = diff.clone().greater_equal_elem(0.0).float() * (2.0 * cfg.value_expectile - 1.0)
        + (1.0 - cfg.value_expectile);
    let l_v = (w * diff.powi_scalar(2)).mean();
    // critic: r + γ V(s′, z)
    let y = (r + agent
        .value
        .forward(Tensor::cat(vec![s_next, z], 1))
        .detach()
        * cfg.gamma)
        .detach();
    let mut l_q: Option<Tensor<1>> = None;
    for c in &agent.critics {
        let l = (c.forward(saz.clone()) - y.clone()).powi_scalar(2).mean();
        l_q = Some(match l_q {
            None => l,
            Some(t) => t + l,
        });
    }
    let l_q = l_q.expect("two critics");
    // actor: DDPG on the clipped mean (critic frozen for this loss) + BC log-likelihood with σ = 1
    let mean = agent
        .actor
        .forward(Tensor::cat(vec![s.clone(), za.clone()], 1));
    let a_pi = mean.clone().clamp(-1.0, 1.0);
    let frozen: Vec<Mlp> = agent.critics.iter().map(|c| c.clone().no_grad()).collect();
    let sapz = Tensor::cat(vec![s, a_pi, za], 1);
    let q = min_pair(frozen.iter().map(|c| c.forward(sapz.clone())).collect());
    let scale = q.clone().abs().mean().detach() + 1e-6;
    let log_prob =
        ((a - mean).powi_scalar(2) * -0.5 - 0.5 * (std::f64::consts::TAU).ln()).sum_dim(1);
    let l_pi = q.mean().neg() / scale - log_prob.mean() * cfg.alpha;
    let total = l_v.clone() + l_q.clone() + l_pi.clone();
    (total, [l_v, l_q, l_pi])
}

/// Training state of a policy checkpoint (with the sha256 of the frozen ψ's weights).
pub type PolicyState = crate::training::CheckpointState<PolicyMetricRow>;

/// One row of the policy's training curve: mean losses over the last `log_every` steps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "MetricArray", into = "MetricArray")]
pub struct PolicyMetricRow {
    pub step: u64,
    /// value + critic + actor.
    pub loss: f64,
    pub value_loss: f64,
    pub critic_loss: f64,
    pub actor_loss: f64,
}

/// How `state.json` stores a metric row (unchanged since the first checkpoints).
type MetricArray = (u64, f64, f64, f64, f64);

impl From<MetricArray> for PolicyMetricRow {
    fn from((step, loss, value_loss, critic_loss, actor_loss): MetricArray) -> Self {
        Self {
            step,
            loss,
            value_loss,
            critic_loss,
            actor_loss,
        }
    }
}

impl From<PolicyMetricRow> for MetricArray {
    fn from(r: PolicyMetricRow) -> Self {
        (r.step, r.loss, r.value_loss, r.critic_loss, r.actor_loss)
    }
}

/// What `train-policy` did.
pub struct PolicyOutcome {
    pub dir: PathBuf,
    pub steps: u64,
    pub resumed_from: Option<u64>,
    pub last: Option<PolicyMetricRow>,
    pub wall_s: f64,
}

/// ψ and the policy learn from one dataset: refuse a TDR trained on another transitions table.
fn same_dataset(
    transitions: &Path,
    transitions_sha256: &str,
    tdr_dir: &Path,
    model: &TdrModel,
) -> Result<(), PolicyError> {
    match &model.transitions_sha256 {
        Some(trained_on) if trained_on != transitions_sha256 => Err(TransitionsError::Data {
            path: transitions.to_path_buf(),
            msg: format!(
                "the TDR in {} was trained on another transitions table (sha256 {}…, this one is {}…); fix: \
                 train the policy on the transitions its ψ was trained on",
                tdr_dir.display(),
                &trained_on[..12.min(trained_on.len())],
                &transitions_sha256[..12]
            ),
        }
        .into()),
        _ => Ok(()),
    }
}

/// The state of checkpoint `ck` for an exact resume of `run` on the ψ whose weights hash to `tdr_sha256`: only
/// the steps (and the precision setting, whose products are checked by name) may differ.
fn resume_state(
    ck: &Path,
    run: &RunConfig,
    cfg: &PolicyConfig,
    transitions_sha256: &str,
    tdr_sha256: &str,
) -> Result<PolicyState, PolicyError> {
    let relax = |saved: RunConfig| RunConfig {
        params: PolicyParams {
            steps: cfg.steps,
            precision: cfg.precision,
            trainer: cfg.trainer,
            ..saved.params
        },
        ..saved
    };
    let st: PolicyState =
        crate::training::read_resume(ck, run, relax, cfg.matmul(), transitions_sha256)?;
    if st.tdr_sha256.as_deref() != Some(tdr_sha256) {
        return Err(TrainError::Checkpoint {
            path: ck.to_path_buf(),
            msg: "the checkpoint was trained on another ψ".into(),
            fix: "resume with the ψ it was trained with, or train into a new directory".into(),
        }
        .into());
    }
    Ok(st)
}

impl std::fmt::Display for PolicyMetricRow {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(
            f,
            "loss {:.4} (V {:.4} Q {:.4} π {:.4})",
            self.loss, self.value_loss, self.critic_loss, self.actor_loss
        )
    }
}

impl PolicyMetricRow {
    /// The row of the window that ends at `step`.
    fn of(step: u64, window: &LossWindow<4>) -> Self {
        let [loss, value_loss, critic_loss, actor_loss] = window.means();
        PolicyMetricRow {
            step,
            loss,
            value_loss,
            critic_loss,
            actor_loss,
        }
    }
}

/// The agent, its target critics (a copy without gradients) and Adam, from the config's seed.
pub fn init_nets(
    cfg: &PolicyConfig,
    net: &AgentNet,
    device: &Device,
) -> (Agent, Critics, burn::optim::ModuleOptimizer) {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let agent = net.init(&mut rng, device).with_matmul(cfg.matmul());
    let target = Critics {
        members: agent.critics.clone(),
    }
    .no_grad();
    (agent, target, cfg.adam.init())
}

/// The policy's part of the shared training loop ([`fit`]): batches with their subgoals, the value, critic
/// and actor losses, and their metrics rows.
struct AgentObjective<'a> {
    data: &'a PolicyData,
    cfg: &'a PolicyConfig,
    net: &'a AgentNet,
    device: &'a Device,
}

impl Objective<4> for AgentObjective<'_> {
    type Online = Agent;
    type Target = Critics;
    type Batch = PolicyBatch;
    type Parts = [Tensor<1>; 3];
    type Row = PolicyMetricRow;
    type Error = PolicyError;

    fn sample(&self, rng: &mut ChaCha8Rng) -> PolicyBatch {
        sample_batch(self.data, self.cfg, rng)
    }

    fn loss(
        &self,
        agent: &Agent,
        target: &Critics,
        b: &PolicyBatch,
    ) -> (Tensor<1>, [Tensor<1>; 3]) {
        losses(agent, target, b, self.cfg, self.net, self.device)
    }

    fn window_entries(&self, total: f64, parts: [Tensor<1>; 3]) -> [f64; 4] {
        let [v, q, pi] = parts.map(|p| p.into_scalar_f64());
        [total, v, q, pi]
    }

    fn row(
        &self,
        step: u64,
        window: &LossWindow<4>,
        _: &Agent,
        _: &Critics,
    ) -> (PolicyMetricRow, String) {
        let row = PolicyMetricRow::of(step, window);
        let message = format!("{row} {:.1} steps/s", window.steps_per_s());
        (row, message)
    }
}

/// `gas-etl train-policy`.
pub fn train(
    transitions: &Path,
    tdr_dir: &Path,
    out: &Path,
    cfg: &PolicyConfig,
    resume: bool,
    progress: &ProgressBar,
) -> Result<PolicyOutcome, PolicyError> {
    let started = Instant::now();
    let model = TdrModel::load(tdr_dir)?;
    let transitions_sha256 = artifact::file_sha256(transitions)?;
    same_dataset(transitions, &transitions_sha256, tdr_dir, &model)?;
    let data = load_data(transitions, &model, cfg.way_steps as f64, progress)?;
    let run = RunConfig {
        obs_dim: data.obs_dim,
        action_dim: data.action_dim,
        psi_dim: data.psi_dim,
        params: cfg.params().clone(),
    };
    let net = run.net();
    let device = Device::default().autodiff();
    let nets = init_nets(cfg, &net, &device);
    let batch_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5851_f42d_4c95_7f2d);
    let objective = AgentObjective {
        data: &data,
        cfg,
        net: &net,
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
        tdr_sha256: Some(&model.weights_sha256),
    };
    let check = |ck: &Path| resume_state(ck, &run, cfg, &transitions_sha256, &model.weights_sha256);
    let fast = |online, target, optim| fast::learner(online, target, optim, cfg, &net);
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
    let inputs = [
        ("transitions".to_string(), transitions_sha256),
        ("tdr".to_string(), model.weights_sha256),
    ];
    let prov = artifact::Provenance::new(
        crate::artifact::schema::POLICY_METRICS,
        &run,
        inputs.into_iter().collect(),
    );
    metrics_table(&metrics, &out.join(METRICS), prov)?;
    Ok(PolicyOutcome {
        dir: out.to_path_buf(),
        steps: step,
        resumed_from,
        last: metrics.last().copied(),
        wall_s: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `config.json` as gas-etl 0.3 wrote it beside the agent's weights (`way_steps` a float, no `adam`).
    const CONFIG_0_3: &str = r#"{"obs_dim": 29, "action_dim": 8, "psi_dim": 32, "hidden": [256, 256],
        "gamma": 0.99, "value_expectile": 0.7, "alpha": 1.0, "way_steps": 8.0, "subgoal": "ref",
        "lr": 0.0003, "polyak": 0.005, "batch": 256, "steps": 30000, "seed": 0, "checkpoint_every": 2500,
        "log_every": 100, "precision": "f32"}"#;

    #[test]
    fn run_configs_of_earlier_versions_load_with_the_adam_they_trained_with() {
        let run: RunConfig = serde_json::from_str(CONFIG_0_3).unwrap();
        assert_eq!((run.obs_dim, run.action_dim, run.psi_dim), (29, 8, 32));
        assert_eq!(run.params.way_steps, 8);
        // burn's default ε, which every policy before the setting existed was trained with
        assert_eq!(run.params.adam.epsilon, 1e-5);
        assert_eq!(run.params.adam, PolicyParams::default().adam);
        let bad = CONFIG_0_3.replace("\"alpha\"", "\"alfa\"");
        assert!(serde_json::from_str::<RunConfig>(&bad).is_err());
    }

    #[test]
    fn the_actor_has_its_own_widths_only_when_asked() {
        let p = PolicyParams {
            hidden: vec![16],
            ..PolicyParams::default()
        };
        // unset: the actor has `hidden`, and the settings serialise (and so hash) as before the field existed
        assert_eq!(p.actor_widths(), [16]);
        assert!(!serde_json::to_string(&p).unwrap().contains("actor_hidden"));
        let run: RunConfig = serde_json::from_str(CONFIG_0_3).unwrap();
        assert_eq!(
            (run.net().hidden, run.net().actor_hidden),
            (vec![256, 256], vec![256, 256])
        );
        let wide = PolicyParams {
            actor_hidden: Some(vec![24, 8]),
            ..p
        };
        assert_eq!(wide.actor_widths(), [24, 8]);
        // the size's thread default looks at the widest layer of all the nets
        let narrow = PolicyParams {
            hidden: vec![256, 256],
            batch: 256,
            ..PolicyParams::default()
        };
        assert_eq!(narrow.check().unwrap().threads(), 1);
        let mixed = PolicyParams {
            actor_hidden: Some(vec![512, 512, 512]),
            ..narrow
        };
        assert_eq!(mixed.check().unwrap().threads(), 0);
    }

    #[test]
    fn params_are_checked_by_field() {
        let field = |p: PolicyParams| p.check().unwrap_err().field;
        let d = PolicyParams::default;
        assert_eq!(
            field(PolicyParams {
                way_steps: 0,
                ..d()
            }),
            "way_steps"
        );
        assert_eq!(field(PolicyParams { alpha: -1.0, ..d() }), "alpha");
        assert_eq!(
            field(PolicyParams {
                subgoal: Subgoal::Step(0),
                ..d()
            }),
            "subgoal"
        );
        assert_eq!(field(PolicyParams { polyak: 0.0, ..d() }), "polyak");
        assert_eq!(
            field(PolicyParams {
                actor_hidden: Some(vec![64, 0]),
                ..d()
            }),
            "actor_hidden"
        );
        assert!(d().check().is_ok());
    }
}

//! The one training loop of both trainers (ψ in `tdr`, the policy in `policy`): resume from the newest intact
//! checkpoint, then per step sample a batch, take the loss, refuse a non-finite one, step Adam, move the target
//! network by Polyak averaging, log a metrics row every `log_every` steps, write a checkpoint every
//! `checkpoint_every` steps, at the end and when a signal asks to stop. A trainer brings what differs as an
//! [`Objective`]: its batches, its loss and the figures of its metrics rows.
//!
//! The order of the random draws and of the updates is the loop's, so a resumed run gives the weights of an
//! uninterrupted one bit for bit.

use std::path::Path;

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::Tensor;
use indicatif::ProgressBar;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::{
    CheckpointState, LossWindow, ScalarF64, TrainError, Trainer, interrupted, load_checkpoint,
    on_threads, polyak, save_checkpoint, starting_checkpoint,
};
use crate::nn::linear::Matmul;

/// What one trainer brings to [`fit`]; `N` is the number of losses its metrics window averages (the total
/// first).
pub trait Objective<const N: usize>: Sync {
    /// The network trained (under autodiff).
    type Online: Module + Send;
    /// Its Polyak-averaged target.
    type Target: Module + Send;
    type Batch;
    /// The loss's parts beside the total, read after the update.
    type Parts;
    /// A row of the trainer's metrics table.
    type Row: Clone + Serialize + Send;
    type Error: From<TrainError> + Send;

    /// A training batch, drawn from `rng`.
    fn sample(&self, rng: &mut ChaCha8Rng) -> Self::Batch;

    /// The total loss (a scalar) and its parts.
    fn loss(
        &self,
        online: &Self::Online,
        target: &Self::Target,
        batch: &Self::Batch,
    ) -> (Tensor<1>, Self::Parts);

    /// The step's entries of the metrics window: `total` and the parts' values.
    fn window_entries(&self, total: f64, parts: Self::Parts) -> [f64; N];

    /// The metrics row of the window that ends at `step`, and the progress bar's message for it.
    fn row(
        &self,
        step: u64,
        window: &LossWindow<N>,
        online: &Self::Online,
        target: &Self::Target,
    ) -> (Self::Row, String);
}

/// The loop's settings, from the trainer's checked config.
pub struct Schedule {
    pub steps: u64,
    pub lr: f64,
    pub polyak: f64,
    pub log_every: u64,
    pub checkpoint_every: u64,
    /// Training threads (0: every core), see [`super::on_threads`].
    pub threads: usize,
    /// The products the networks multiply with (recorded in each checkpoint).
    pub matmul: Matmul,
}

/// What a checkpoint records the run was trained on, and how it was configured.
pub struct RunInputs<'a, C> {
    /// The run's `config.json` (what a resume must match).
    pub config: &'a C,
    pub transitions_sha256: &'a str,
    /// The frozen ψ's weights (the policy).
    pub tdr_sha256: Option<&'a str>,
}

/// Where [`fit`] ended: the steps trained, the step it resumed from, and the metrics rows.
pub struct Fitted<R> {
    pub steps: u64,
    pub resumed_from: Option<u64>,
    pub metrics: Vec<R>,
}

/// The networks a loop trains and how one update runs on them: burn's autodiff ([`Autodiff`]) or a
/// trainer's update written out by hand ([`super::flat::Cached`] over ψ's or the agent's flat learner, the
/// `fast` trainer). Rows and checkpoints read burn's modules.
pub trait Learner<O: Objective<N>, const N: usize> {
    /// One update on `batch`: the metrics window's entries (the total loss first), or `None`, with nothing
    /// updated, when the loss is not finite.
    fn update(&mut self, obj: &O, batch: &O::Batch, schedule: &Schedule) -> Option<[f64; N]>;

    /// The online and target networks as burn's modules.
    fn modules(&mut self) -> (&O::Online, &O::Target);

    /// The networks and the optimiser, as a checkpoint holds them.
    fn checkpoint(&mut self) -> Result<(&O::Online, &O::Target, &ModuleOptimizer), TrainError>;
}

/// The burn path: the objective's loss under autodiff, burn's optimiser (the fused Adam) and Polyak step.
pub struct Autodiff<O: Objective<N>, const N: usize> {
    // held in options only so that the optimiser and the Polyak step can take them by value: a tensor no one
    // else holds is updated in place (see `adam::writable`)
    online: Option<O::Online>,
    target: Option<O::Target>,
    optim: ModuleOptimizer,
}

impl<O: Objective<N>, const N: usize> Autodiff<O, N> {
    pub fn new(online: O::Online, target: O::Target, optim: ModuleOptimizer) -> Self {
        Self {
            online: Some(online),
            target: Some(target),
            optim,
        }
    }

    fn nets(&self) -> (&O::Online, &O::Target) {
        (
            self.online
                .as_ref()
                .expect("the online network is back after each step"),
            self.target
                .as_ref()
                .expect("the target network is back after each step"),
        )
    }
}

impl<O: Objective<N>, const N: usize> Learner<O, N> for Autodiff<O, N> {
    fn update(&mut self, obj: &O, batch: &O::Batch, schedule: &Schedule) -> Option<[f64; N]> {
        let (online, target) = self.nets();
        let (total, parts) = obj.loss(online, target, batch);
        let lv = total.clone().into_scalar_f64();
        if !lv.is_finite() {
            return None;
        }
        let grads = GradientsParams::from_grads(total.backward(), online);
        let online = self.online.take().expect("online network");
        let online = self.optim.step(schedule.lr, online, grads);
        let target = self.target.take().expect("target network");
        self.target = Some(polyak(&online, target, schedule.polyak));
        self.online = Some(online);
        Some(obj.window_entries(lv, parts))
    }

    fn modules(&mut self) -> (&O::Online, &O::Target) {
        self.nets()
    }

    fn checkpoint(&mut self) -> Result<(&O::Online, &O::Target, &ModuleOptimizer), TrainError> {
        let (online, target) = self.nets();
        Ok((online, target, &self.optim))
    }
}

/// Train `nets` (online, target, optimiser) into `out` to `schedule.steps`, with the batch RNG `rng`; `learner`
/// makes the [`Learner`] that steps them (after the resume, from the networks it loaded). With `resume`, the
/// newest intact checkpoint of `out` is continued after `check` has accepted its state (same config, data and
/// products; the trainer says what must match).
#[allow(clippy::too_many_arguments)]
pub fn fit<const N: usize, O: Objective<N>, C: Serialize + Sync, L: Learner<O, N> + Send>(
    obj: &O,
    schedule: &Schedule,
    out: &Path,
    run: &RunInputs<'_, C>,
    nets: (O::Online, O::Target, ModuleOptimizer),
    learner: impl FnOnce(O::Online, O::Target, ModuleOptimizer) -> Result<L, O::Error>,
    mut rng: ChaCha8Rng,
    resume: bool,
    check: impl FnOnce(&Path) -> Result<CheckpointState<O::Row>, O::Error>,
    progress: &ProgressBar,
) -> Result<Fitted<O::Row>, O::Error> {
    let (mut online, mut target, mut optim) = nets;
    let mut step = 0u64;
    let mut metrics: Vec<O::Row> = Vec::new();
    let mut resumed_from = None;
    let mut window = LossWindow::<N>::new();
    let (found, mut last_ckpt) = starting_checkpoint(out);
    if resume && let Some(ck) = found {
        let state = check(&ck)?;
        (online, target, optim) = load_checkpoint(&ck, online, target, optim)?;
        rng.set_word_pos(state.rng_word_pos);
        step = state.step;
        window = state.window();
        metrics = state.metrics;
        resumed_from = Some(step);
        tracing::info!(step, "resumed from {}", ck.display());
    }
    let mut learner = learner(online, target, optim)?;
    progress.set_length(schedule.steps);
    progress.set_position(step);
    // small updates train faster on one thread: see training::default_train_threads
    on_threads(schedule.threads, || -> Result<(), O::Error> {
        while step < schedule.steps {
            let batch = obj.sample(&mut rng);
            let Some(entries) = learner.update(obj, &batch, schedule) else {
                return Err(TrainError::NonFiniteLoss {
                    step: step + 1,
                    last: last_ckpt,
                }
                .into());
            };
            step += 1;
            window.add(entries);
            if step.is_multiple_of(schedule.log_every) || step == schedule.steps {
                let (online, target) = learner.modules();
                let (row, message) = obj.row(step, &window, online, target);
                progress.set_message(message);
                metrics.push(row);
                window = LossWindow::new();
            }
            // a stop asked for by a signal: a checkpoint at this step, the metrics window with it
            let stop = crate::interrupt::requested();
            if step.is_multiple_of(schedule.checkpoint_every)
                || step == schedule.steps
                || stop.is_some()
            {
                let state = CheckpointState::now(
                    step,
                    &rng,
                    schedule.matmul,
                    run.transitions_sha256,
                    run.tdr_sha256,
                    &metrics,
                )
                .with_window(&window);
                let (online, target, optim) = learner.checkpoint()?;
                let ck = save_checkpoint(out, run.config, online, target, optim, &state, step)?;
                last_ckpt = ck.display().to_string();
            }
            interrupted(stop, step, &last_ckpt)?;
            progress.set_position(step);
        }
        Ok(())
    })??;
    Ok(Fitted {
        steps: step,
        resumed_from,
        metrics,
    })
}

/// [`fit`] with the learner `trainer` names: burn's [`Autodiff`], or the one `fast` makes (the trainer's flat
/// learner, see [`super::flat::Cached`]).
#[allow(clippy::too_many_arguments)]
pub fn fit_with<const N: usize, O: Objective<N>, C: Serialize + Sync, L: Learner<O, N> + Send>(
    trainer: Trainer,
    obj: &O,
    schedule: &Schedule,
    out: &Path,
    run: &RunInputs<'_, C>,
    nets: (O::Online, O::Target, ModuleOptimizer),
    fast: impl FnOnce(O::Online, O::Target, ModuleOptimizer) -> Result<L, O::Error>,
    rng: ChaCha8Rng,
    resume: bool,
    check: impl FnOnce(&Path) -> Result<CheckpointState<O::Row>, O::Error>,
    progress: &ProgressBar,
) -> Result<Fitted<O::Row>, O::Error> {
    match trainer {
        Trainer::Autodiff => {
            let autodiff = |online, target, optim| Ok(Autodiff::new(online, target, optim));
            fit(
                obj, schedule, out, run, nets, autodiff, rng, resume, check, progress,
            )
        }
        Trainer::Fast => fit(
            obj, schedule, out, run, nets, fast, rng, resume, check, progress,
        ),
    }
}

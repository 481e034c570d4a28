//! Adam's state as flat buffers, in and out of burn's optimiser, so that the fast trainers (which hold their
//! networks as flat buffers, [`crate::nn::fast`]) read and write the same checkpoints as the burn path.
//!
//! burn keeps Adam's state per parameter id: tensors `"{id}.momentum.moment_1"` and `"{id}.momentum.moment_2"`
//! and the scalar `"{id}.momentum.time"` in the optimiser's burnpack record. [`AdamSlots::of`] reads them in the
//! module's visiting order; [`AdamSlots::optimizer`] builds the optimiser burn would hold after the same steps:
//! a fresh one takes one zero-rate step on zero gradients, which gives the record's layout for every
//! parameter, and then its moments and step count are replaced by these.

use std::collections::{BTreeMap, HashMap};

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::store::RecordError;
use burn::tensor::Tensor;

use super::fit::{Learner, Objective, Schedule};
use super::{AdamParams, TrainError};
use crate::nn::fast::param_slots;

/// Adam's moments of every parameter of a module, concatenated in its visiting order, and the number of steps
/// taken (0: none, the moments are then zero).
#[derive(Clone, Debug, PartialEq)]
pub struct AdamSlots {
    pub time: usize,
    pub moment_1: Vec<f32>,
    pub moment_2: Vec<f32>,
}

fn moment_name(id: u64, which: u8) -> String {
    format!("{id}.momentum.moment_{which}")
}

fn time_name(id: u64) -> String {
    format!("{id}.momentum.time")
}

fn f32_values(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn record_error(msg: String) -> RecordError {
    RecordError::Validation(msg)
}

impl AdamSlots {
    /// No steps yet, for a module of `n` values.
    pub fn fresh(n: usize) -> Self {
        Self {
            time: 0,
            moment_1: vec![0.0; n],
            moment_2: vec![0.0; n],
        }
    }

    /// The state `optim` holds for `module`'s parameters (fresh when it holds none). Every parameter must have
    /// the same step count, as one optimiser stepping the whole module gives.
    pub fn of<M: Module>(optim: &ModuleOptimizer, module: &M) -> Result<Self, RecordError> {
        let slots = param_slots(module);
        let n: usize = slots.iter().map(|(_, k)| k).sum();
        let reader = burn_pack::Reader::from_bytes(optim.into_bytes()?)?;
        let scalars = reader.scalars().clone();
        let mut tensors: HashMap<String, Vec<f32>> = HashMap::new();
        for t in reader.into_tensors()? {
            let (name, _, _, _, bytes) = t.into_parts()?;
            tensors.insert(name, f32_values(&bytes));
        }
        if tensors.is_empty() {
            return Ok(Self::fresh(n));
        }
        let mut out = Self::fresh(n);
        let mut time = None;
        let mut at = 0;
        for (id, k) in slots {
            let id = id.val();
            for (which, dst) in [(1u8, &mut out.moment_1), (2, &mut out.moment_2)] {
                let name = moment_name(id, which);
                let v = tensors
                    .get(&name)
                    .ok_or_else(|| record_error(format!("the optimiser state lacks `{name}`")))?;
                if v.len() != k {
                    return Err(record_error(format!(
                        "`{name}` holds {} values for a parameter of {k}",
                        v.len()
                    )));
                }
                dst[at..at + k].copy_from_slice(v);
            }
            let t = scalars
                .get(&time_name(id))
                .copied()
                .and_then(|s| u64::try_from(s).ok())
                .ok_or_else(|| {
                    record_error(format!("the optimiser state lacks `{}`", time_name(id)))
                })? as usize;
            match time {
                None => time = Some(t),
                Some(t0) if t0 != t => {
                    return Err(record_error(format!(
                        "parameters of one module at different Adam steps ({t0} and {t})"
                    )));
                }
                _ => {}
            }
            at += k;
        }
        out.time = time.unwrap_or(0);
        Ok(out)
    }

    /// The optimiser (`adam`'s settings) holding this state for `module`'s parameters: what burn's optimiser
    /// would hold after `time` steps with these moments.
    pub fn optimizer<M: Module>(
        &self,
        module: &M,
        adam: &AdamParams,
    ) -> Result<ModuleOptimizer, RecordError> {
        if self.time == 0 {
            return Ok(adam.init());
        }
        struct Zeros(GradientsParams);
        impl ModuleVisitor for Zeros {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                self.0
                    .register::<D>(param.id, param.val().detach().zeros_like().inner());
            }
        }
        let mut zeros = Zeros(GradientsParams::new());
        module.visit(&mut zeros);
        let mut template = adam.init();
        let _ = template.step(0.0, module.clone(), zeros.0);
        let reader = burn_pack::Reader::from_bytes(template.into_bytes()?)?;
        let mut scalars: BTreeMap<String, burn_pack::Scalar> = reader.scalars().clone();
        let metadata = reader.metadata().clone();
        let mut offsets = HashMap::new();
        let mut at = 0;
        for (id, k) in param_slots(module) {
            offsets.insert(id.val(), (at, k));
            at += k;
        }
        let mut tensors = Vec::new();
        for t in reader.into_tensors()? {
            let (name, dtype, shape, param_id, bytes) = t.into_parts()?;
            let src = match name.rsplit_once(".momentum.moment_") {
                Some((_, "1")) => Some(&self.moment_1),
                Some((_, "2")) => Some(&self.moment_2),
                _ => None,
            };
            let bytes = match (src, param_id.and_then(|id| offsets.get(&id))) {
                (Some(src), Some(&(at, k))) => {
                    if 4 * k != bytes.len() {
                        return Err(record_error(format!(
                            "`{name}`: {} bytes in burn's layout for {k} values",
                            bytes.len()
                        )));
                    }
                    burn_pack::Bytes::from_elems(src[at..at + k].to_vec())
                }
                _ => bytes,
            };
            tensors.push(burn_pack::Tensor::new(name, dtype, shape, param_id, bytes));
        }
        for id in offsets.keys() {
            let key = time_name(*id);
            if !scalars.contains_key(&key) {
                return Err(record_error(format!(
                    "burn's optimiser record lacks `{key}`"
                )));
            }
            scalars.insert(key, burn_pack::Scalar::from(self.time as u64));
        }
        adam.init()
            .from_bytes(super::sorted_pack(tensors, &scalars, &metadata)?)
    }
}

/// A trainer's update over flat buffers (ψ's `tdr::fast::PsiLearner`, the agent's `policy::fast::AgentLearner`):
/// what [`Cached`] needs to run it in the training loop.
pub trait FlatLearner<O: Objective<N>, const N: usize> {
    /// One update on `batch`: the metrics window's entries, or `None` (nothing updated) when the loss is not
    /// finite.
    fn step(&mut self, batch: &O::Batch) -> Option<[f64; N]>;
    /// `online` (of the learner's shape and ids) holding the learner's weights.
    fn online(&self, online: O::Online) -> O::Online;
    /// The same for the target network.
    fn target(&self, target: O::Target) -> O::Target;
    /// Adam's state, in the online network's visiting order.
    fn slots(&self) -> AdamSlots;
    /// Adam's settings.
    fn adam(&self) -> &AdamParams;
}

/// A [`FlatLearner`] as the training loop's [`Learner`]: burn's modules and optimiser of its state are rebuilt
/// only when a metrics row or a checkpoint reads them.
pub struct Cached<L, O: Objective<N>, const N: usize> {
    learner: L,
    online: O::Online,
    target: O::Target,
    optim: ModuleOptimizer,
    /// Steps taken since `online` and `target` were rebuilt / since `optim` was.
    modules_stale: bool,
    optim_stale: bool,
}

/// The error of an optimiser state the fast trainer cannot take or give.
pub fn state_error(msg: String) -> TrainError {
    TrainError::Checkpoint {
        path: std::path::PathBuf::from("(the optimiser state)"),
        msg: format!("Adam's state does not fit the fast trainer: {msg}"),
        fix: "resume with trainer \"autodiff\", or train afresh".into(),
    }
}

impl<L: FlatLearner<O, N>, O: Objective<N>, const N: usize> Cached<L, O, N> {
    /// `make` builds the learner from the networks and Adam's state read out of `optim`.
    pub fn new(
        online: O::Online,
        target: O::Target,
        optim: ModuleOptimizer,
        make: impl FnOnce(&O::Online, &O::Target, AdamSlots) -> L,
    ) -> Result<Self, TrainError> {
        let slots = AdamSlots::of(&optim, &online).map_err(|e| state_error(e.to_string()))?;
        Ok(Self {
            learner: make(&online, &target, slots),
            online,
            target,
            optim,
            modules_stale: false,
            optim_stale: false,
        })
    }
}

impl<L: FlatLearner<O, N> + Send, O: Objective<N>, const N: usize> Learner<O, N>
    for Cached<L, O, N>
{
    fn update(&mut self, _: &O, batch: &O::Batch, _: &Schedule) -> Option<[f64; N]> {
        let entries = self.learner.step(batch)?;
        self.modules_stale = true;
        self.optim_stale = true;
        Some(entries)
    }

    fn modules(&mut self) -> (&O::Online, &O::Target) {
        if self.modules_stale {
            self.online = self.learner.online(self.online.clone());
            self.target = self.learner.target(self.target.clone());
            self.modules_stale = false;
        }
        (&self.online, &self.target)
    }

    fn checkpoint(&mut self) -> Result<(&O::Online, &O::Target, &ModuleOptimizer), TrainError> {
        self.modules();
        if self.optim_stale {
            self.optim = self
                .learner
                .slots()
                .optimizer(&self.online, self.learner.adam())
                .map_err(|e| state_error(e.to_string()))?;
            self.optim_stale = false;
        }
        Ok((&self.online, &self.target, &self.optim))
    }
}

/// The tests' check that a fast learner's state agrees with burn's after the same steps: weights and targets
/// within 1e-4 of the largest magnitude, Adam at the same step with moments within 1e-3. Each pair is (fast,
/// burn).
#[cfg(test)]
pub(crate) fn assert_state_agrees(
    online: (&[f32], &[f32]),
    target: (&[f32], &[f32]),
    slots: (&AdamSlots, &AdamSlots),
) {
    use crate::nn::fast::max_rel;
    let (w, t) = (max_rel(online.0, online.1), max_rel(target.0, target.1));
    assert!(w < 1e-4, "weights: {w}");
    assert!(t < 1e-4, "targets: {t}");
    let (f, b) = slots;
    assert_eq!(f.time, b.time, "Adam's step count");
    assert!(max_rel(&f.moment_1, &b.moment_1) < 1e-3, "first moments");
    assert!(max_rel(&f.moment_2, &b.moment_2) < 1e-3, "second moments");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::fast::flat_params;
    use crate::nn::mlp::{Mlp, SequentialIds};
    use burn::tensor::Device;
    use rand_chacha::ChaCha8Rng;
    use rand_core::SeedableRng;

    fn mlp() -> Mlp {
        let device = Device::default().autodiff();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        Mlp::new(6, &[8], 2, 1e-6, &mut rng, &device).map(&mut SequentialIds(1))
    }

    /// Three burn Adam steps on a module, then its state out as slots and back into an optimiser: the next step
    /// from the rebuilt optimiser gives the weights of the next step from burn's own, bit for bit.
    #[test]
    fn slots_round_trip_through_burns_optimiser() {
        let adam = AdamParams::default();
        let device = Device::default().autodiff();
        let x: Tensor<2> = Tensor::from_data(
            burn::tensor::TensorData::new(
                (0..24).map(|i| (i as f32 * 0.37).sin()).collect(),
                [4, 6],
            ),
            &device,
        );
        let mut m = mlp();
        let mut optim = adam.init();
        let step = |m: Mlp, optim: &mut ModuleOptimizer| {
            let loss = m.forward(x.clone()).powi_scalar(2).sum();
            let grads = GradientsParams::from_grads(loss.backward(), &m);
            optim.step(1e-2, m, grads)
        };
        assert_eq!(
            AdamSlots::of(&optim, &m).unwrap(),
            AdamSlots::fresh(flat_params(&m).len())
        );
        for _ in 0..3 {
            m = step(m, &mut optim);
        }
        let slots = AdamSlots::of(&optim, &m).unwrap();
        assert_eq!(slots.time, 3);
        assert!(slots.moment_2.iter().all(|v| *v > 0.0));
        let mut rebuilt = slots.optimizer(&m, &adam).unwrap();
        assert_eq!(AdamSlots::of(&rebuilt, &m).unwrap(), slots);
        let a = flat_params(&step(m.clone(), &mut optim));
        let b = flat_params(&step(m, &mut rebuilt));
        assert_eq!(
            a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
    }
}

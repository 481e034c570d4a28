//! Adam and the Polyak average in one pass over each parameter, bit-identical to burn's.
//!
//! burn's `Adam` updates a parameter with about nine element-wise tensor operations (two for each moment, the
//! square, the square root, the bias-corrected ratio, the step), each a pass over the parameter and most of them
//! a fresh buffer; on the CPU that made the optimiser a sixth of a wide policy's update. [`FusedAdam`] computes
//! the same f32 expressions in the same order, element by element, in one pass that writes the moments and the
//! parameter in place where their buffers are not shared. Its weights and moments are therefore bit-identical to
//! burn's Adam (a test checks this over several steps), and its state is burn's [`AdamState`], so a checkpoint
//! written by either loads in the other. [`polyak_one`] does the same for θ̄ ← (1 − τ) θ̄ + τ θ.
//!
//! The one-pass kernels run on burn's `flex` CPU backend; on other backends the same expressions run as tensor
//! operations.

use burn::backend::{BackendTensor, DispatchTensor, DispatchTensorKind, TensorMetadata};
use burn::optim::{AdamState, AdaptiveMomentumState, LearningRate, Optimizer};
use burn::tensor::{DType, Device, Tensor};
use burn_flex::FlexTensor;
use rayon::prelude::*;

use crate::nn::tensor::new_tensor;

/// Elements per work unit of the one-pass kernels. Elements are independent, so any split gives the same bits.
const BLOCK: usize = 32 * 1024;

/// Adam with burn's bias correction and ε placement, as one pass per parameter.
#[derive(Clone, Debug)]
pub struct FusedAdam {
    pub beta_1: f32,
    pub beta_2: f32,
    pub epsilon: f32,
}

/// One step's scalars, computed as burn's `AdaptiveMomentum` computes them.
#[derive(Clone, Copy)]
pub(crate) struct Coef {
    b1: f32,
    b2: f32,
    f1: f32,
    f2: f32,
    /// √(1 − β₂ᵗ) / (1 − β₁ᵗ)
    combined: f32,
    /// ε √(1 − β₂ᵗ)
    eps: f32,
    lr: f32,
}

impl FusedAdam {
    /// The scalars of step `time` (1 for the first) at learning rate `lr`.
    pub(crate) fn coef(&self, time: usize, lr: LearningRate) -> Coef {
        let t = time as i32;
        let bc2 = (1.0 - self.beta_2.powi(t)).sqrt();
        Coef {
            b1: self.beta_1,
            b2: self.beta_2,
            f1: 1.0 - self.beta_1,
            f2: 1.0 - self.beta_2,
            combined: bc2 / (1.0 - self.beta_1.powi(t)),
            eps: self.epsilon * bc2,
            // burn's flex backend multiplies an f32 tensor by a scalar in f32
            lr: lr as f32,
        }
    }

    /// The same step from burn's tensor operations (backends other than `flex`).
    fn composed<const D: usize>(
        &self,
        k: Coef,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<AdaptiveMomentumState<D>>,
        time: usize,
    ) -> (Tensor<D>, AdaptiveMomentumState<D>) {
        let (m, v) = match state {
            Some(s) => (
                s.moment_1
                    .mul_scalar(k.b1)
                    .add(grad.clone().mul_scalar(k.f1)),
                s.moment_2
                    .mul_scalar(k.b2)
                    .add(grad.square().mul_scalar(k.f2)),
            ),
            None => (
                grad.clone().mul_scalar(k.f1),
                grad.square().mul_scalar(k.f2),
            ),
        };
        let step = m
            .clone()
            .mul_scalar(k.combined)
            .div(v.clone().sqrt().add_scalar(k.eps));
        (
            tensor - step.mul_scalar(k.lr),
            AdaptiveMomentumState::new(time, m, v),
        )
    }
}

/// One element of the step: (parameter, m, v) after it. The expressions and their order are those of burn's
/// tensor operations, each rounded to f32 (Rust does not contract `a * b + c` into a fused multiply-add), so
/// every rounding is the same.
#[inline(always)]
fn adam_element(p: f32, g: f32, m: f32, v: f32, k: &Coef, first: bool) -> (f32, f32, f32) {
    let (m, v) = if first {
        (g * k.f1, (g * g) * k.f2)
    } else {
        (m * k.b1 + g * k.f1, v * k.b2 + (g * g) * k.f2)
    };
    let step = (m * k.combined) / (v.sqrt() + k.eps);
    (p - step * k.lr, m, v)
}

/// The step over a block of elements, in place (`first`: the moments start from the gradient alone).
pub(crate) fn adam_block(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    k: &Coef,
    first: bool,
) {
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        (*p, *m, *v) = adam_element(*p, g, *m, *v, k, first);
    }
}

/// Whether `t` is a plain (not autodiff) f32 tensor on the flex backend.
fn is_flex_f32<const D: usize>(t: &Tensor<D>) -> bool {
    t.dtype() == DType::F32
        && matches!(
            t.clone().into_dispatch().kind,
            DispatchTensorKind::Flex(BackendTensor::Float(_))
        )
}

/// The flex tensor inside `t` (checked with [`is_flex_f32`] first).
fn flex<const D: usize>(t: Tensor<D>) -> FlexTensor {
    match t.into_dispatch().kind {
        DispatchTensorKind::Flex(BackendTensor::Float(f)) => f,
        _ => unreachable!("checked to be a flex float tensor"),
    }
}

fn from_flex<const D: usize>(f: FlexTensor) -> Tensor<D> {
    Tensor::from_dispatch(DispatchTensor {
        kind: DispatchTensorKind::Flex(BackendTensor::Float(f)),
        autodiff: Default::default(),
    })
}

/// `t` with a buffer of its own holding exactly its values: itself when no one else shares its buffer (and the
/// buffer starts at its first value), otherwise a copy, so that a tensor someone else still reads never changes.
fn writable(mut t: FlexTensor) -> FlexTensor {
    let n = t.shape().num_elements();
    let own = matches!(t.layout().contiguous_offsets(), Some((0, end)) if end == n);
    if own && t.try_storage_mut::<f32>().is_some() {
        return t;
    }
    let v = match t.as_slice::<f32>() {
        Some(s) => s.to_vec(),
        None => t
            .to_contiguous()
            .as_slice::<f32>()
            .expect("contiguous f32")
            .to_vec(),
    };
    new_tensor(v, t.shape())
}

/// The first `n` values of a writable tensor.
fn values_mut(t: &mut FlexTensor, n: usize) -> &mut [f32] {
    &mut t
        .try_storage_mut::<f32>()
        .expect("a writable tensor owns its buffer")[..n]
}

/// Contiguous f32 values of a read-only tensor.
fn values(t: &FlexTensor) -> std::borrow::Cow<'_, [f32]> {
    match t.as_slice::<f32>() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(t.to_contiguous().as_slice::<f32>().expect("f32").to_vec()),
    }
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let state = state.map(|s| s.momentum);
        let time = state.as_ref().map_or(1, |s| s.time + 1);
        let k = self.coef(time, lr);
        let on_flex = is_flex_f32(&tensor)
            && is_flex_f32(&grad)
            && state
                .as_ref()
                .is_none_or(|s| is_flex_f32(&s.moment_1) && is_flex_f32(&s.moment_2));
        if !on_flex {
            let (t, s) = self.composed(k, tensor, grad, state, time);
            return (t, Some(AdamState::new(s)));
        }
        let shape = tensor.shape();
        let n = shape.num_elements();
        let mut p = writable(flex(tensor));
        let g = flex(grad);
        let first = state.is_none();
        let (mut m, mut v) = match state {
            Some(s) => (writable(flex(s.moment_1)), writable(flex(s.moment_2))),
            None => (
                new_tensor(vec![0f32; n], shape.clone()),
                new_tensor(vec![0f32; n], shape.clone()),
            ),
        };
        let gs = values(&g);
        let (ps, ms, vs) = (
            values_mut(&mut p, n),
            values_mut(&mut m, n),
            values_mut(&mut v, n),
        );
        ps.par_chunks_mut(BLOCK)
            .zip(gs.par_chunks(BLOCK))
            .zip(ms.par_chunks_mut(BLOCK))
            .zip(vs.par_chunks_mut(BLOCK))
            .for_each(|(((p, g), m), v)| adam_block(p, g, m, v, &k, first));
        let momentum = AdaptiveMomentumState::new(time, from_flex(m), from_flex(v));
        (from_flex(p), Some(AdamState::new(momentum)))
    }

    fn to_device<const D: usize>(mut state: Self::State<D>, device: &Device) -> Self::State<D> {
        state.momentum = state.momentum.to_device(device);
        state
    }
}

/// θ̄ ← θ̄ (1 − τ) + θ τ for one parameter: one in-place pass on flex, rounded as burn's
/// `t * (1 − τ) + on * τ` rounds it, and that expression from tensor operations on other backends. The result
/// is detached (a target network takes no gradients).
pub fn polyak_one<const D: usize>(target: Tensor<D>, online: Tensor<D>, tau: f64) -> Tensor<D> {
    if !(is_flex_f32(&target.clone().inner()) && is_flex_f32(&online.clone().inner())) {
        return (target.detach() * (1.0 - tau) + online * tau).detach();
    }
    let autodiff = target.is_autodiff();
    let strategy = target.gradient_checkpointing_strategy();
    let n = target.shape().num_elements();
    let mut t = writable(flex(target.inner()));
    let o = flex(online.inner());
    // flex multiplies an f32 tensor by an f64 scalar in f32
    let (a, b) = ((1.0 - tau) as f32, tau as f32);
    let os = values(&o);
    values_mut(&mut t, n)
        .par_chunks_mut(BLOCK)
        .zip(os.par_chunks(BLOCK))
        .for_each(|(t, o)| {
            for (t, &o) in t.iter_mut().zip(o) {
                *t = *t * a + o * b;
            }
        });
    let out: Tensor<D> = from_flex(t);
    if !autodiff {
        return out;
    }
    let out = Tensor::from_inner(out);
    match strategy {
        Some(s) => out.with_gradient_checkpointing_strategy(s),
        None => out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
    use burn::tensor::TensorData;

    fn bits<const D: usize>(t: Tensor<D>) -> Vec<u32> {
        t.into_data()
            .try_to_vec::<f32>()
            .unwrap()
            .iter()
            .map(|v| v.to_bits())
            .collect()
    }

    fn weights(l: &Linear) -> Vec<u32> {
        let mut w = bits(l.weight.val());
        w.extend(bits(l.bias.as_ref().unwrap().val()));
        w
    }

    /// A linear layer n → 3 with fixed weights (burn would draw them at random, and the tests' claims must
    /// hold for the one layer they run on, every time).
    fn layer(n: usize) -> Linear {
        let device = Device::default().autodiff();
        let mut lin = LinearConfig::new(n, 3).init(&device);
        let w: Vec<f32> = (0..n * 3)
            .map(|i| ((i * 7 % 13) as f32 - 6.0) / 10.0)
            .collect();
        lin.weight = burn::module::Param::from_tensor(Tensor::from_data(
            TensorData::new(w, [n, 3]),
            &device,
        ));
        lin.bias = Some(burn::module::Param::from_tensor(Tensor::from_data(
            TensorData::new(vec![0.1f32, -0.2, 0.05], [3]),
            &device,
        )));
        lin
    }

    /// Steps `from..to` of Adam on a linear layer with a fixed quadratic loss, with the given optimiser.
    fn steps(mut lin: Linear, optim: &mut ModuleOptimizer, from: usize, to: usize) -> Linear {
        let device = Device::default().autodiff();
        let n = lin.weight.val().dims()[0];
        let x: Tensor<2> = Tensor::from_data(
            TensorData::new(
                (0..4 * n)
                    .map(|i| ((i * 37 % 23) as f32 - 11.0) / 7.0)
                    .collect(),
                [4, n],
            ),
            &device,
        );
        for step in from..to {
            let y = lin.forward(x.clone());
            let loss = (y.clone() * y).sum() * (1.0 + step as f64 * 0.1);
            let grads = GradientsParams::from_grads(loss.backward(), &lin);
            lin = optim.step(3e-3, lin, grads);
        }
        lin
    }

    /// `to` steps from `base` (burn draws a layer's initial weights at random: the runs compared share one).
    fn train(mut optim: ModuleOptimizer, to: usize, base: &Linear) -> Linear {
        steps(base.clone(), &mut optim, 0, to)
    }

    fn fused() -> ModuleOptimizer {
        ModuleOptimizer::from(FusedAdam {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon: 1e-8,
        })
    }

    fn burns() -> ModuleOptimizer {
        AdamConfig::new()
            .with_beta_1(0.9)
            .with_beta_2(0.999)
            .with_epsilon(1e-8)
            .init()
    }

    #[test]
    fn fused_adam_is_bit_identical_to_burns_adam() {
        // 70,000 weights: several work blocks
        for n in [5, 70_000 / 3] {
            let base = layer(n);
            let a = train(fused(), 6, &base);
            let b = train(burns(), 6, &base);
            let (wa, wb) = (weights(&a), weights(&b));
            assert_eq!(wa.len(), wb.len());
            let differ = wa.iter().zip(&wb).filter(|(p, q)| p != q).count();
            assert_eq!(
                differ,
                0,
                "{differ} of {} weights differ (n = {n})",
                wa.len()
            );
        }
    }

    #[test]
    fn the_composed_step_of_other_backends_equals_the_fused_one() {
        // the tensor-op path (run here on flex tensors) against the one-pass kernel, first and later steps
        let adam = FusedAdam {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon: 1e-8,
        };
        let device = Device::default();
        let t = |s: usize| -> Tensor<1> {
            Tensor::from_data(
                TensorData::new(
                    (0..1000)
                        .map(|i| ((i * s) % 101) as f32 / 50.0 - 1.0)
                        .collect::<Vec<f32>>(),
                    [1000],
                ),
                &device,
            )
        };
        let (mut pf, mut pc) = (t(3), t(3));
        let (mut sf, mut sc): (Option<AdamState<1>>, Option<AdaptiveMomentumState<1>>) =
            (None, None);
        for step in 1..=4 {
            let g = t(step * 7 + 1);
            let (p, s) = adam.step(1e-2, pf, g.clone(), sf);
            (pf, sf) = (p, s);
            let (p, s) = adam.composed(adam.coef(step, 1e-2), pc, g, sc, step);
            (pc, sc) = (p, Some(s));
            assert_eq!(bits(pf.clone()), bits(pc.clone()), "step {step}");
        }
        let (f, c) = (sf.unwrap().momentum, sc.unwrap());
        assert_eq!(f.time, c.time);
        assert_eq!(bits(f.moment_2), bits(c.moment_2));
    }

    #[test]
    fn a_broken_step_is_caught() {
        // the bit-identity check above notices a changed step: a β₁ of 0.89 instead of 0.9 moves every weight
        let broken = ModuleOptimizer::from(FusedAdam {
            beta_1: 0.89,
            beta_2: 0.999,
            epsilon: 1e-8,
        });
        let base = layer(5);
        let a = train(broken, 3, &base);
        let b = train(burns(), 3, &base);
        let (wa, wb) = (weights(&a), weights(&b));
        assert!(
            wa.iter().zip(&wb).all(|(p, q)| p != q),
            "a weight did not move"
        );
    }

    #[test]
    fn checkpoints_resume_across_the_two_optimisers() {
        // 3 fused steps, saved and resumed by burn's Adam for 3 more (and the other way round), equal 6 steps of
        // burn's Adam: the state is the same record
        let base = layer(5);
        let mut reference = burns();
        let want = weights(&steps(base.clone(), &mut reference, 0, 6));
        for (first, second) in [(fused(), burns()), (burns(), fused())] {
            let mut first = first;
            let lin = steps(base.clone(), &mut first, 0, 3);
            let bytes = first.into_bytes().unwrap();
            let mut second = second.from_bytes(bytes).unwrap();
            assert_eq!(weights(&steps(lin, &mut second, 3, 6)), want);
        }
    }

    #[test]
    fn polyak_one_equals_the_composed_average() {
        let device = Device::default().autodiff();
        let vals =
            |s: usize| -> Vec<f32> { (0..50_000).map(|i| ((i * s) % 97) as f32 / 13.0).collect() };
        let t: Tensor<2> = Tensor::from_data(TensorData::new(vals(3), [500, 100]), &device);
        let o: Tensor<2> = Tensor::from_data(TensorData::new(vals(7), [500, 100]), &device);
        let tau = 0.005;
        let want = bits((t.clone().detach() * (1.0 - tau) + o.clone() * tau).detach());
        let got = polyak_one(t.clone(), o, tau);
        assert!(got.is_autodiff());
        assert_eq!(bits(got), want);
        // the original target tensor, still shared with `t`, is unchanged
        assert_eq!(
            bits(t),
            bits(Tensor::<2>::from_data(
                TensorData::new(vals(3), [500, 100]),
                &device
            ))
        );
    }
}

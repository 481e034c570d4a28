//! One fused kernel for the hidden layer's element-wise tail, GELU (tanh approximation) → LayerNorm, with its
//! own backward pass, as a burn backend extension.
//!
//! Composed from burn's tensor ops, GELU takes nine passes over the activations and LayerNorm (under autodiff,
//! where burn falls back to its composed `layer_norm`) about ten, each allocating a fresh buffer, and their
//! backward passes about twice as many: on the CPU these element-wise passes cost more than the matmuls. Here
//! the forward is one pass per row and the backward one pass per row plus a fixed-order column reduction for
//! the LayerNorm's γ and β, so results are the same on every run and thread count.
//!
//! The row kernels themselves (one build per instruction set, picked at run time) are
//! [`crate::kernels::rows`]; this module wires them into burn. They run on burn's `flex` CPU backend (with and without autodiff). On every other backend
//! [`gelu_layer_norm`] composes the same function from tensor ops (equal to float rounding, which a test
//! checks), so a checkpoint means the same network whichever backend runs it.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::Tensor;
use burn_flex::FlexTensor;
use rayon::prelude::*;

use super::tensor::{contiguous_f32, is_flex, new_tensor};
use crate::kernels::rows::{Level, backward_rows, forward_rows, gelu_block};

/// Rows per work unit; fixed, so the column sums of the backward pass add up in the same order every time.
const CHUNK_ROWS: usize = 32;

/// GELU (tanh approximation) followed by LayerNorm over the last axis: `h` is [N, D], `gamma` and `beta` are
/// \[D\]; the variance is the biased one, as in burn's and flax's LayerNorm.
pub fn gelu_layer_norm(h: Tensor<2>, gamma: Tensor<1>, beta: Tensor<1>, epsilon: f64) -> Tensor<2> {
    let h = h.into_dispatch();
    if is_flex(&h.kind) {
        Tensor::from_dispatch(<Dispatch as GeluLayerNorm>::gelu_layer_norm(
            h,
            gamma.into_dispatch(),
            beta.into_dispatch(),
            epsilon,
        ))
    } else {
        composed(Tensor::from_dispatch(h), gamma, beta, epsilon)
    }
}

/// GELU (tanh approximation) alone, fused the same way (the actor's hidden layers have no LayerNorm).
pub fn gelu(x: Tensor<2>) -> Tensor<2> {
    let x = x.into_dispatch();
    if is_flex(&x.kind) {
        Tensor::from_dispatch(<Dispatch as GeluLayerNorm>::gelu(x))
    } else {
        super::mlp::gelu_tanh(Tensor::from_dispatch(x))
    }
}

/// The same function from burn's tensor ops (every backend; the reference the kernels are tested against).
pub fn composed(h: Tensor<2>, gamma: Tensor<1>, beta: Tensor<1>, epsilon: f64) -> Tensor<2> {
    let g = super::mlp::gelu_tanh(h);
    burn::tensor::module::layer_norm(g, gamma, Some(beta), epsilon)
}

/// The extension: routed by burn's dispatch to the flex kernels, with or without autodiff.
#[backend_extension(Flex, Autodiff)]
pub trait GeluLayerNorm: Backend {
    fn gelu_layer_norm(
        h: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self>;

    fn gelu(x: FloatTensor<Self>) -> FloatTensor<Self>;
}

impl GeluLayerNorm for Flex {
    fn gelu_layer_norm(
        h: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        epsilon: f64,
    ) -> FlexTensor {
        forward(h, gamma, beta, epsilon)
    }

    fn gelu(x: FlexTensor) -> FlexTensor {
        gelu_forward(x)
    }
}

#[derive(Debug)]
struct GeluBackward;

impl Backward<Flex, 1> for GeluBackward {
    /// x: the backward pass recomputes the derivative from it.
    type State = FlexTensor;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        if let Some(node) = node_x {
            grads.register::<Flex>(node.id, gelu_backward(ops.state, grad));
        }
    }
}

#[derive(Debug)]
struct GeluLayerNormBackward;

impl Backward<Flex, 3> for GeluLayerNormBackward {
    /// (h, γ, ε): the backward pass recomputes the GELU and the row statistics from h.
    type State = (FlexTensor, FlexTensor, f64);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_h, node_gamma, node_beta] = ops.parents;
        let grad = grads.consume::<Flex>(&ops.node);
        let (h, gamma, epsilon) = ops.state;
        let (dh, dgamma, dbeta) = backward(h, gamma, grad, epsilon);
        if let Some(node) = node_h {
            grads.register::<Flex>(node.id, dh);
        }
        if let Some(node) = node_gamma {
            grads.register::<Flex>(node.id, dgamma);
        }
        if let Some(node) = node_beta {
            grads.register::<Flex>(node.id, dbeta);
        }
    }
}

impl<C: CheckpointStrategy> GeluLayerNorm for Autodiff<Flex, C> {
    fn gelu_layer_norm(
        h: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        let prep = GeluLayerNormBackward
            .prepare::<C>([h.node(), gamma.node(), beta.node()])
            .compute_bound()
            .stateful();
        let out = forward(
            h.primitive().clone(),
            gamma.primitive().clone(),
            beta.primitive().clone(),
            epsilon,
        );
        match prep {
            OpsKind::Tracked(prep) => {
                prep.finish((h.into_primitive(), gamma.into_primitive(), epsilon), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }

    fn gelu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let prep = GeluBackward
            .prepare::<C>([x.node()])
            .compute_bound()
            .stateful();
        let out = gelu_forward(x.primitive().clone());
        match prep {
            OpsKind::Tracked(prep) => prep.finish(x.into_primitive(), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }
}

fn dims(h: &FlexTensor, gamma: &FlexTensor) -> (usize, usize) {
    let shape = h.shape();
    let d = *shape.last().expect("gelu_layer_norm: h has no axes");
    assert_eq!(
        gamma.shape().num_elements(),
        d,
        "gelu_layer_norm: γ has {} elements for rows of {d}",
        gamma.shape().num_elements()
    );
    (shape.num_elements() / d.max(1), d)
}

fn forward(h: FlexTensor, gamma: FlexTensor, beta: FlexTensor, epsilon: f64) -> FlexTensor {
    let h = contiguous_f32(h, "h");
    let gamma = contiguous_f32(gamma, "γ");
    let beta = contiguous_f32(beta, "β");
    let (n, d) = dims(&h, &gamma);
    let mut out = vec![0f32; n * d];
    if d > 0 {
        let (hs, gs, bs) = (
            h.as_slice::<f32>().unwrap(),
            gamma.as_slice::<f32>().unwrap(),
            beta.as_slice::<f32>().unwrap(),
        );
        let level = Level::detected();
        out.par_chunks_mut(CHUNK_ROWS * d)
            .zip(hs.par_chunks(CHUNK_ROWS * d))
            .for_each(|(o, x)| forward_rows(level, x, gs, bs, epsilon as f32, o));
    }
    new_tensor(out, h.shape())
}

/// Element-wise work split in fixed blocks over the rayon pool.
const BLOCK: usize = 16 * 1024;

fn gelu_forward(x: FlexTensor) -> FlexTensor {
    let x = contiguous_f32(x, "x");
    let xs = x.as_slice::<f32>().unwrap();
    let mut out = vec![0f32; xs.len()];
    let level = Level::detected();
    out.par_chunks_mut(BLOCK)
        .zip(xs.par_chunks(BLOCK))
        .for_each(|(o, v)| gelu_block(level, v, None, o));
    new_tensor(out, x.shape())
}

fn gelu_backward(x: FlexTensor, grad: FlexTensor) -> FlexTensor {
    let x = contiguous_f32(x, "x");
    let grad = contiguous_f32(grad, "the gradient");
    let (xs, gs) = (
        x.as_slice::<f32>().unwrap(),
        grad.as_slice::<f32>().unwrap(),
    );
    assert_eq!(
        xs.len(),
        gs.len(),
        "gelu: gradient and input differ in size"
    );
    let mut out = vec![0f32; xs.len()];
    let level = Level::detected();
    out.par_chunks_mut(BLOCK)
        .zip(xs.par_chunks(BLOCK))
        .zip(gs.par_chunks(BLOCK))
        .for_each(|((o, v), g)| gelu_block(level, v, Some(g), o));
    new_tensor(out, x.shape())
}

/// (dh, dγ, dβ) for the upstream gradient `grad` of the output.
fn backward(
    h: FlexTensor,
    gamma: FlexTensor,
    grad: FlexTensor,
    epsilon: f64,
) -> (FlexTensor, FlexTensor, FlexTensor) {
    let h = contiguous_f32(h, "h");
    let gamma = contiguous_f32(gamma, "γ");
    let grad = contiguous_f32(grad, "the gradient");
    let (n, d) = dims(&h, &gamma);
    let mut dh = vec![0f32; n * d];
    let mut dgamma = vec![0f32; d];
    let mut dbeta = vec![0f32; d];
    if d > 0 {
        let (hs, gs, dy) = (
            h.as_slice::<f32>().unwrap(),
            gamma.as_slice::<f32>().unwrap(),
            grad.as_slice::<f32>().unwrap(),
        );
        let level = Level::detected();
        // per chunk: its rows of dh, and its partial column sums [dγ | dβ]
        let partials: Vec<Vec<f32>> = dh
            .par_chunks_mut(CHUNK_ROWS * d)
            .zip(hs.par_chunks(CHUNK_ROWS * d))
            .zip(dy.par_chunks(CHUNK_ROWS * d))
            .map(|((dx, x), g)| {
                let mut acc = vec![0f32; 2 * d];
                backward_rows(level, x, gs, g, epsilon as f32, dx, &mut acc);
                acc
            })
            .collect();
        for p in &partials {
            for j in 0..d {
                dgamma[j] += p[j];
                dbeta[j] += p[d + j];
            }
        }
    }
    (
        new_tensor(dh, h.shape()),
        new_tensor(dgamma, gamma.shape()),
        new_tensor(dbeta, gamma.shape()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};
    use rand_chacha::ChaCha8Rng;
    use rand_core::{Rng, SeedableRng};

    fn randn(n: usize, scale: f32, rng: &mut ChaCha8Rng) -> Vec<f32> {
        (0..n)
            .map(|_| {
                let u = (rng.next_u64() >> 11) as f32 / (1u64 << 53) as f32;
                (u * 2.0 - 1.0) * scale
            })
            .collect()
    }

    fn vals<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    fn close(a: &[f32], b: &[f32], tol: f32, what: &str) {
        assert_eq!(a.len(), b.len());
        for (i, (p, q)) in a.iter().zip(b).enumerate() {
            assert!(
                (p - q).abs() <= tol * (1.0 + q.abs()),
                "{what}[{i}]: fused {p} vs composed {q}"
            );
        }
    }

    /// The fused kernels against burn's composed ops, values and all three gradients, on rows whose width is
    /// not a multiple of the SIMD width and with more rows than one chunk.
    #[test]
    fn fused_matches_composed_ops_forward_and_backward() {
        let (n, d) = (70, 37);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let hv = randn(n * d, 4.0, &mut rng);
        let gv: Vec<f32> = randn(d, 0.5, &mut rng).iter().map(|v| 1.0 + v).collect();
        let bv = randn(d, 0.5, &mut rng);
        let wv = randn(n * d, 1.0, &mut rng);
        let device = Device::default().autodiff();
        let run = |fused: bool| {
            let h: Tensor<2> =
                Tensor::from_data(TensorData::new(hv.clone(), [n, d]), &device).require_grad();
            let g: Tensor<1> =
                Tensor::from_data(TensorData::new(gv.clone(), [d]), &device).require_grad();
            let b: Tensor<1> =
                Tensor::from_data(TensorData::new(bv.clone(), [d]), &device).require_grad();
            let w: Tensor<2> = Tensor::from_data(TensorData::new(wv.clone(), [n, d]), &device);
            let y = if fused {
                gelu_layer_norm(h.clone(), g.clone(), b.clone(), 1e-6)
            } else {
                composed(h.clone(), g.clone(), b.clone(), 1e-6)
            };
            let loss = (y.clone() * w).sum();
            let grads = loss.backward();
            (
                vals(y),
                vals(h.grad(&grads).unwrap()),
                vals(g.grad(&grads).unwrap()),
                vals(b.grad(&grads).unwrap()),
            )
        };
        let (fy, fh, fg, fb) = run(true);
        let (cy, ch, cg, cb) = run(false);
        close(&fy, &cy, 2e-5, "y");
        close(&fh, &ch, 2e-4, "dh");
        close(&fg, &cg, 2e-4, "dγ");
        close(&fb, &cb, 2e-5, "dβ");
    }

    #[test]
    fn fused_gelu_matches_composed_ops() {
        let (n, d) = (300, 129); // more than one block, not a multiple of the SIMD width
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let xv = randn(n * d, 6.0, &mut rng);
        let wv = randn(n * d, 1.0, &mut rng);
        let device = Device::default().autodiff();
        let run = |fused: bool| {
            let x: Tensor<2> =
                Tensor::from_data(TensorData::new(xv.clone(), [n, d]), &device).require_grad();
            let w: Tensor<2> = Tensor::from_data(TensorData::new(wv.clone(), [n, d]), &device);
            let y = if fused {
                gelu(x.clone())
            } else {
                super::super::mlp::gelu_tanh(x.clone())
            };
            let grads = (y.clone() * w).sum().backward();
            (vals(y), vals(x.grad(&grads).unwrap()))
        };
        let (fy, fx) = run(true);
        let (cy, cx) = run(false);
        close(&fy, &cy, 1e-5, "y");
        close(&fx, &cx, 1e-4, "dx");
    }

    #[test]
    fn fused_forward_without_autodiff_and_large_inputs_stay_finite() {
        let device = Device::default();
        let v = vec![-500.0f32, -60.0, -5.0, 0.0, 5.0, 60.0, 500.0, 1.0];
        let h: Tensor<2> = Tensor::from_data(TensorData::new(v.clone(), [2, 4]), &device);
        let g: Tensor<1> = Tensor::ones([4], &device);
        let b: Tensor<1> = Tensor::zeros([4], &device);
        let f = vals(gelu_layer_norm(h.clone(), g.clone(), b.clone(), 1e-6));
        let c = vals(composed(h, g, b, 1e-6));
        assert!(f.iter().all(|x| x.is_finite()), "{f:?}");
        close(&f, &c, 2e-5, "y");
        // the GELU alone, with its gradient, saturates cleanly: gelu(±500) = ±500 or 0, slope 1 or 0
        let ad = Device::default().autodiff();
        let x: Tensor<2> = Tensor::from_data(TensorData::new(v, [1, 8]), &ad).require_grad();
        let y = gelu(x.clone());
        let dx = vals(x.grad(&y.clone().sum().backward()).unwrap());
        let y = vals(y);
        assert!(y.iter().chain(&dx).all(|x| x.is_finite()), "{y:?} {dx:?}");
        assert!((y[6] - 500.0).abs() < 1e-3 && y[0].abs() < 1e-6, "{y:?}");
        assert!((dx[6] - 1.0).abs() < 1e-6 && dx[0].abs() < 1e-6, "{dx:?}");
    }

    #[test]
    fn same_inputs_give_bit_identical_gradients() {
        let (n, d) = (200, 64);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let hv = randn(n * d, 3.0, &mut rng);
        let device = Device::default().autodiff();
        let run = || {
            let h: Tensor<2> =
                Tensor::from_data(TensorData::new(hv.clone(), [n, d]), &device).require_grad();
            let g: Tensor<1> = Tensor::ones([d], &device).require_grad();
            let b: Tensor<1> = Tensor::zeros([d], &device).require_grad();
            let grads = gelu_layer_norm(h, g.clone(), b, 1e-6)
                .powi_scalar(2)
                .sum()
                .backward();
            vals(g.grad(&grads).unwrap())
        };
        assert_eq!(run(), run());
    }
}

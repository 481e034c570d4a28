//! Dense layers as a burn backend extension with its own backward pass, for both kinds of products.
//!
//! `y = x·W + b`; backward, `dx = dy·Wᵀ` and `dW = xᵀ·dy` read the transposed operands in place (no transpose is
//! materialised), and `db` is a plain f32 column sum in a fixed order. The products are
//! - f32 ([`crate::kernels::f32`]: gemm, the kernels of burn's own matmul, writing into buffers this module
//!   allocates, which saves flex's zero-and-copy of every matmul output), or
//! - bf16 ([`crate::kernels::bf16`]): x and W rounded to bf16, f32 accumulation. Weights, biases, gradients and
//!   the optimiser stay f32 (the "bf16 products, f32 master weights" recipe that GPUs train such nets with).
//!
//! The extension runs on burn's `flex` CPU backend, with and without autodiff. On other backends the f32 path
//! is burn's `Linear`, and settings refuse bf16 (see [`Matmul::resolve`]).

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::nn::Linear;
use burn::tensor::{Shape, Tensor};
use burn_flex::FlexTensor;
use serde::{Deserialize, Serialize};

use super::tensor::{contiguous_f32, is_flex, new_tensor};
use crate::kernels::bf16::{self, Isa};
use crate::kernels::{MatRef, f32 as f32k};
use crate::params::ParamError;

/// The precision setting of the dense layers' matrix products (`precision` in the TDR and policy settings).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// bf16 where the CPU has AMX or AVX-512 BF16 (and the backend is `flex`), f32 otherwise.
    Auto,
    /// bf16 products with f32 accumulation; an error where the CPU lacks them.
    Bf16,
    /// f32 products (gemm, as burn's matmul).
    #[default]
    F32,
}

impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "bf16" => Ok(Self::Bf16),
            "f32" => Ok(Self::F32),
            other => Err(format!(
                "`{other}` is not a precision: use auto, bf16 or f32"
            )),
        }
    }
}

/// How the dense layers multiply: resolved from a [`Precision`] on this machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Matmul {
    /// f32 products: gemm (on other backends than `flex`, burn's matmul).
    #[default]
    F32,
    /// bf16 products on the given instruction set.
    Bf16(Isa),
}

impl Matmul {
    /// The concrete kernel for `precision` on this CPU and the backend named `backend`; `Err` names the
    /// missing CPU feature (or the backend) when bf16 was asked for and cannot run.
    pub fn resolve(precision: Precision, backend: &str) -> Result<Self, ParamError> {
        Self::resolve_on(precision, backend, bf16::best())
    }

    /// [`Matmul::resolve`] on a CPU whose best bf16 instruction set is `isa` (`None`: it has none).
    fn resolve_on(
        precision: Precision,
        backend: &str,
        isa: Option<Isa>,
    ) -> Result<Self, ParamError> {
        match precision {
            Precision::F32 => Ok(Self::F32),
            Precision::Auto => Ok(match isa {
                Some(isa) if backend == "flex" => Self::Bf16(isa),
                _ => Self::F32,
            }),
            Precision::Bf16 if backend != "flex" => Err(ParamError::new(
                "precision",
                format!("bf16 runs on the `flex` backend only, this build runs `{backend}`"),
                "use precision \"f32\" or \"auto\"",
            )),
            Precision::Bf16 => isa.map(Self::Bf16).ok_or_else(|| {
                ParamError::new(
                    "precision",
                    format!(
                        "bf16 needs a CPU with {} or {}, this one has neither",
                        Isa::Amx.cpu_feature(),
                        Isa::Avx512Bf16.cpu_feature()
                    ),
                    "use precision \"f32\" or \"auto\"",
                )
            }),
        }
    }

    /// The name recorded in checkpoints: `f32`, `amx-bf16` or `avx512-bf16`.
    pub fn name(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::Bf16(isa) => isa.name(),
        }
    }
}

/// `lin(x)` with the given products (through the extension on `flex` for layers with a bias, as every layer
/// of this crate has; burn's `Linear` otherwise, which settings allow for f32 only).
pub fn forward(lin: &Linear, x: Tensor<2>, matmul: Matmul) -> Tensor<2> {
    let x = x.into_dispatch();
    let (Some(bias), true) = (lin.bias.as_ref(), is_flex(&x.kind)) else {
        assert_eq!(
            matmul,
            Matmul::F32,
            "bf16 linear: the layer has no bias, or the tensor is not on the flex backend"
        );
        return lin.forward(Tensor::from_dispatch(x));
    };
    Tensor::from_dispatch(<Dispatch as DenseLinear>::linear(
        x,
        lin.weight.val().into_dispatch(),
        bias.val().into_dispatch(),
        matmul,
    ))
}

/// The extension: routed by burn's dispatch to the flex kernels, with or without autodiff.
#[backend_extension(Flex, Autodiff)]
pub trait DenseLinear: Backend {
    fn linear(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        matmul: Matmul,
    ) -> FloatTensor<Self>;
}

impl DenseLinear for Flex {
    fn linear(x: FlexTensor, weight: FlexTensor, bias: FlexTensor, matmul: Matmul) -> FlexTensor {
        linear_forward(x, weight, bias, matmul)
    }
}

/// `a · b (+ bias)` with the given products, row-major.
fn product(matmul: Matmul, a: MatRef, b: MatRef, bias: &[f32]) -> Vec<f32> {
    match matmul {
        Matmul::F32 => f32k::matmul_bias(a, b, bias),
        Matmul::Bf16(isa) => {
            let mut out = vec![0f32; a.rows() * b.cols()];
            bf16::matmul_bias(isa, a, b, bias, &mut out);
            out
        }
    }
}

#[derive(Debug)]
struct LinearBackward;

impl Backward<Flex, 3> for LinearBackward {
    /// (x, W, the products).
    type State = (FlexTensor, FlexTensor, Matmul);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_x, node_w, node_b] = ops.parents;
        let grad = contiguous_f32(grads.consume::<Flex>(&ops.node), "the gradient");
        let (x, w, matmul) = ops.state;
        let x = contiguous_f32(x, "x");
        let w = contiguous_f32(w, "W");
        let (n, din, dout) = dims(&x, &w);
        let g = grad.as_slice::<f32>().unwrap();
        if let Some(node) = node_x {
            // dx = dy · Wᵀ
            let wt = MatRef::row_major(w.as_slice::<f32>().unwrap(), din, dout).t();
            let dx = product(matmul, MatRef::row_major(g, n, dout), wt, &[]);
            grads.register::<Flex>(node.id, new_tensor(dx, x.shape()));
        }
        if let Some(node) = node_w {
            // dW = xᵀ · dy
            let xt = MatRef::row_major(x.as_slice::<f32>().unwrap(), n, din).t();
            let dw = product(matmul, xt, MatRef::row_major(g, n, dout), &[]);
            grads.register::<Flex>(node.id, new_tensor(dw, w.shape()));
        }
        if let Some(node) = node_b {
            grads.register::<Flex>(
                node.id,
                new_tensor(column_sums(g, dout), Shape::new([dout])),
            );
        }
    }
}

impl<C: CheckpointStrategy> DenseLinear for Autodiff<Flex, C> {
    fn linear(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        matmul: Matmul,
    ) -> FloatTensor<Self> {
        let prep = LinearBackward
            .prepare::<C>([x.node(), weight.node(), bias.node()])
            .compute_bound()
            .stateful();
        let out = linear_forward(
            x.primitive().clone(),
            weight.primitive().clone(),
            bias.primitive().clone(),
            matmul,
        );
        match prep {
            OpsKind::Tracked(prep) => {
                prep.finish((x.into_primitive(), weight.into_primitive(), matmul), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }
}

/// (rows of x, input width, output width).
fn dims(x: &FlexTensor, w: &FlexTensor) -> (usize, usize, usize) {
    let (xs, ws) = (x.shape(), w.shape());
    assert_eq!(xs.num_dims(), 2, "linear: x must be [N, in], got {xs:?}");
    assert_eq!(ws.num_dims(), 2, "linear: W must be [in, out], got {ws:?}");
    assert_eq!(xs[1], ws[0], "linear: x is {xs:?} and W {ws:?}");
    (xs[0], ws[0], ws[1])
}

fn linear_forward(x: FlexTensor, w: FlexTensor, b: FlexTensor, matmul: Matmul) -> FlexTensor {
    let x = contiguous_f32(x, "x");
    let w = contiguous_f32(w, "W");
    let b = contiguous_f32(b, "b");
    let (n, din, dout) = dims(&x, &w);
    let bias = b.as_slice::<f32>().unwrap();
    assert_eq!(
        bias.len(),
        dout,
        "linear: the bias has {} values for {dout} outputs",
        bias.len()
    );
    let y = product(
        matmul,
        MatRef::row_major(x.as_slice::<f32>().unwrap(), n, din),
        MatRef::row_major(w.as_slice::<f32>().unwrap(), din, dout),
        bias,
    );
    new_tensor(y, Shape::new([n, dout]))
}

/// Σ over rows of a row-major [rows, cols] matrix, rows added in order (the same sums on every run).
pub(crate) fn column_sums(g: &[f32], cols: usize) -> Vec<f32> {
    let mut acc = vec![0f32; cols];
    for row in g.chunks_exact(cols.max(1)) {
        for (a, &v) in acc.iter_mut().zip(row) {
            *a += v;
        }
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::bf16::tests::{each_isa, values};
    use burn::nn::LinearConfig;
    use burn::tensor::{Device, TensorData};

    /// (y, dx, dW, db) of `sum(lin(x) ⊙ r)` for a fixed random r, with the given products.
    fn run(matmul: Matmul, n: usize, din: usize, dout: usize) -> [Vec<f32>; 4] {
        run_with(Some(matmul), n, din, dout)
    }

    /// [`run`] through this module (`Some`) or burn's own `Linear` (`None`).
    fn run_with(matmul: Option<Matmul>, n: usize, din: usize, dout: usize) -> [Vec<f32>; 4] {
        let device = Device::default().autodiff();
        let mut lin = LinearConfig::new(din, dout).init(&device);
        lin.weight = burn::module::Param::from_tensor(Tensor::from_data(
            TensorData::new(values(din * dout, 3), [din, dout]),
            &device,
        ));
        lin.bias = Some(burn::module::Param::from_tensor(Tensor::from_data(
            TensorData::new(values(dout, 4), [dout]),
            &device,
        )));
        let x: Tensor<2> =
            Tensor::from_data(TensorData::new(values(n * din, 1), [n, din]), &device)
                .require_grad();
        let r: Tensor<2> =
            Tensor::from_data(TensorData::new(values(n * dout, 2), [n, dout]), &device);
        let y = match matmul {
            Some(matmul) => forward(&lin, x.clone(), matmul),
            None => lin.forward(x.clone()),
        };
        let loss = (y.clone() * r).sum();
        let grads = loss.backward();
        let v = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
        [
            v(y),
            v(x.grad(&grads).unwrap()),
            v(lin.weight.grad(&grads).unwrap()),
            lin.bias
                .as_ref()
                .unwrap()
                .grad(&grads)
                .unwrap()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap(),
        ]
    }

    #[test]
    fn gradients_match_the_f32_layer_within_bf16_rounding() {
        each_isa(|isa| {
            let (n, din, dout) = (70, 45, 37);
            let f = run(Matmul::F32, n, din, dout);
            let b = run(Matmul::Bf16(isa), n, din, dout);
            for (what, (p, q), k) in [
                ("y", (&f[0], &b[0]), din),
                ("dx", (&f[1], &b[1]), dout),
                ("dW", (&f[2], &b[2]), n),
                ("db", (&f[3], &b[3]), n),
            ] {
                assert_eq!(p.len(), q.len(), "{what}");
                // each product sums k terms of values in [-1, 1], each rounded to bf16 (relative 2^-8)
                let tol = if what == "db" {
                    1e-4
                } else {
                    k as f32 * 2.0 * 2f32.powi(-8)
                };
                let worst = p
                    .iter()
                    .zip(q)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0f32, f32::max);
                assert!(
                    worst <= tol,
                    "{}: {what} differs by {worst} (tolerance {tol})",
                    isa.name()
                );
                assert!(
                    worst > 0.0 || what == "db",
                    "{}: {what} is exactly the f32 result: not bf16?",
                    isa.name()
                );
            }
        });
    }

    #[test]
    fn f32_layer_gives_the_bits_of_burns_linear() {
        // below and above the size at which the products run on several threads
        for (n, din, dout) in [(70, 45, 37), (300, 256, 128)] {
            let ours = run_with(Some(Matmul::F32), n, din, dout);
            let burn = run_with(None, n, din, dout);
            for (what, (p, q)) in ["y", "dx", "dW", "db"].iter().zip(ours.iter().zip(&burn)) {
                assert_eq!(p, q, "{n}×{din}×{dout}: {what} differs from burn's");
            }
        }
    }

    #[test]
    fn bf16_layer_is_bit_identical_run_to_run() {
        each_isa(|isa| {
            let a = run(Matmul::Bf16(isa), 300, 64, 96);
            let b = run(Matmul::Bf16(isa), 300, 64, 96);
            assert_eq!(a, b, "{}", isa.name());
        });
    }

    #[test]
    fn precision_resolves() {
        assert_eq!(Matmul::resolve(Precision::F32, "flex"), Ok(Matmul::F32));
        assert_eq!(Matmul::resolve(Precision::Auto, "ndarray"), Ok(Matmul::F32));
        assert!(
            Matmul::resolve(Precision::Bf16, "ndarray")
                .unwrap_err()
                .to_string()
                .contains("flex")
        );
        // both kinds of CPU, whichever this one is
        for isa in [Isa::Amx, Isa::Avx512Bf16] {
            assert_eq!(
                Matmul::resolve_on(Precision::Auto, "flex", Some(isa)),
                Ok(Matmul::Bf16(isa))
            );
            assert_eq!(
                Matmul::resolve_on(Precision::Bf16, "flex", Some(isa)),
                Ok(Matmul::Bf16(isa))
            );
        }
        assert_eq!(
            Matmul::resolve_on(Precision::Auto, "flex", None),
            Ok(Matmul::F32)
        );
        assert!(
            Matmul::resolve_on(Precision::Bf16, "flex", None)
                .unwrap_err()
                .to_string()
                .contains("avx512_bf16")
        );
        assert_eq!("bf16".parse::<Precision>(), Ok(Precision::Bf16));
        assert!("half".parse::<Precision>().is_err());
    }
}

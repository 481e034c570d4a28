//! The crate's MLP (paper App. D): hidden layers Linear → GELU (tanh approximation) → LayerNorm (or without the
//! LayerNorm, as the actor's), then a linear head. Weights are Glorot-uniform and biases zero, drawn from our own
//! ChaCha8 stream so that initialisation is the same on every backend. ψ's ensemble (`tdr`) and the policy's
//! networks (`policy`) are built from it.

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::{Device, Tensor, TensorData};

use super::linear::{self, Matmul};
use rand_chacha::ChaCha8Rng;
use rand_core::Rng;

/// One MLP member.
#[derive(Module, Debug)]
pub struct Mlp {
    pub hidden: Vec<Linear>,
    pub norms: Vec<LayerNorm>,
    pub head: Linear,
    /// The LayerNorms' ε (a constant, not a parameter).
    pub ln_eps: f64,
    /// How the dense layers multiply (a run-time choice, not part of the weights; f32 unless set).
    #[module(skip)]
    pub matmul: Matmul,
}

/// Glorot-uniform weights [fan_in, fan_out] (times `scale`) and zero bias.
fn glorot_linear(
    fan_in: usize,
    fan_out: usize,
    scale: f64,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> Linear {
    let mut lin = LinearConfig::new(fan_in, fan_out).init(device);
    let a = (6.0 / (fan_in + fan_out) as f64).sqrt();
    let w: Vec<f32> = (0..fan_in * fan_out)
        .map(|_| {
            let u = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
            ((2.0 * u - 1.0) * a * scale) as f32
        })
        .collect();
    lin.weight = Param::from_tensor(Tensor::from_data(
        TensorData::new(w, [fan_in, fan_out]),
        device,
    ));
    lin.bias = Some(Param::from_tensor(Tensor::zeros([fan_out], device)));
    lin
}

impl Mlp {
    /// Hidden layers Linear → GELU(tanh) → LayerNorm, then a linear head. (GELU → LayerNorm runs as one fused
    /// kernel on `flex`, see [`super::fused`].)
    pub fn new(
        input: usize,
        hidden: &[usize],
        output: usize,
        ln_eps: f64,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        Self::build(input, hidden, output, Some(ln_eps), 1.0, rng, device)
    }

    /// `layer_norm: None` drops the LayerNorms (the actor); `head_scale` scales the head's initial weights.
    pub fn build(
        input: usize,
        hidden: &[usize],
        output: usize,
        layer_norm: Option<f64>,
        head_scale: f64,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let mut layers = Vec::new();
        let mut norms = Vec::new();
        let mut d = input;
        for &h in hidden {
            layers.push(glorot_linear(d, h, 1.0, rng, device));
            if let Some(eps) = layer_norm {
                norms.push(LayerNormConfig::new(h).with_epsilon(eps).init(device));
            }
            d = h;
        }
        Self {
            hidden: layers,
            norms,
            head: glorot_linear(d, output, head_scale, rng, device),
            ln_eps: layer_norm.unwrap_or(0.0),
            matmul: Matmul::F32,
        }
    }

    /// The same network with its dense layers multiplying as `matmul` says.
    pub fn with_matmul(mut self, matmul: Matmul) -> Self {
        self.matmul = matmul;
        self
    }

    /// The input layer and the head always multiply in f32: raw observations (maze positions of tens of units,
    /// whose consecutive states differ by a tenth of a unit) would lose their local differences to bf16's
    /// 8-bit mantissa, and the head's outputs are the ψ distances themselves; both are a small share of the
    /// products. `matmul` applies to the hidden-to-hidden layers.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let mut h = x;
        for (i, lin) in self.hidden.iter().enumerate() {
            let matmul = if i == 0 { Matmul::F32 } else { self.matmul };
            h = match self.norms.get(i) {
                Some(ln) => match &ln.beta {
                    // one fused pass (and one backward pass) for GELU → LayerNorm
                    Some(beta) => super::fused::gelu_layer_norm(
                        linear::forward(lin, h, matmul),
                        ln.gamma.val(),
                        beta.val(),
                        self.ln_eps,
                    ),
                    None => ln.forward(super::fused::gelu(linear::forward(lin, h, matmul))),
                },
                None => super::fused::gelu(linear::forward(lin, h, matmul)),
            };
        }
        self.head.forward(h)
    }
}

/// GELU, tanh approximation: 0.5 x (1 + tanh(√(2/π) (x + 0.044715 x³))), computed through the identity
/// 0.5 (1 + tanh z) = 1 / (1 + e^(−2z)) with multiplications and one `exp` (burn's `gelu_approximate` uses
/// `powf` and `tanh`, several times slower on the CPU backends; the values agree to float rounding). This is
/// the composed form that backends other than `flex` run; `flex` runs the fused kernels of [`super::fused`].
pub fn gelu_tanh(x: Tensor<2>) -> Tensor<2> {
    const C2: f64 = 2.0 * 0.797_884_560_802_865_4; // 2 sqrt(2/π)
    let x2 = x.clone() * x.clone();
    // |2z| > 30 saturates the sigmoid in f32 anyway; the clamp keeps exp and its gradient finite
    let z2 = (x.clone() * (x2 * (0.044715 * C2) + C2)).clamp(-30.0, 30.0);
    x / (z2.neg().exp() + 1.0)
}

/// Gives parameters the ids 1, 2, 3, … in visiting order (burn draws random ids), so that two runs with the
/// same seed write byte-identical records and optimiser states.
pub struct SequentialIds(pub u64);

impl ModuleMapper for SequentialIds {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (_, value, mapper) = param.consume();
        let id = ParamId::from(self.0);
        self.0 += 1;
        Param::from_mapped_value(id, value, mapper)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gelu_gradient_is_finite_for_large_inputs() {
        let device = Device::default().autodiff();
        let x: Tensor<2> = Tensor::from_data(
            TensorData::new(vec![-500.0f32, -60.0, -5.0, 0.0, 5.0, 60.0, 500.0], [1, 7]),
            &device,
        )
        .require_grad();
        let y = gelu_tanh(x.clone()).sum();
        let g = x
            .grad(&y.backward())
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
        assert!((g[6] - 1.0).abs() < 1e-6 && g[0].abs() < 1e-6, "{g:?}");
    }

    #[test]
    fn gelu_matches_burns_tanh_approximation() {
        let device = Device::default();
        let v: Vec<f32> = (-60..=60).map(|i| i as f32 / 10.0).collect();
        let x: Tensor<2> = Tensor::from_data(TensorData::new(v.clone(), [1, v.len()]), &device);
        let a = gelu_tanh(x.clone())
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let b = burn::tensor::activation::gelu_approximate(x)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        for (p, q) in a.iter().zip(&b) {
            assert!((p - q).abs() < 1e-5, "{p} vs {q}");
        }
    }
}

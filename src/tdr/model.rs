//! The ψ network (paper App. D): an ensemble of [`Mlp`] members from observations to ψ, and the value
//! V(s, g) = −‖ψ(s) − ψ(g)‖ they define.

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use rand_chacha::ChaCha8Rng;

use crate::nn::linear::Matmul;
use crate::nn::mlp::{Mlp, SequentialIds};

/// The TDR ensemble.
#[derive(Module, Debug)]
pub struct Tdr {
    pub members: Vec<Mlp>,
}

/// ψ's network shape (paper App. D): an ensemble of MLPs from observations to ψ, each hidden layer a dense
/// layer, GELU and LayerNorm. Built with [`PsiNet::init`]; saved in `config.json` beside the weights.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PsiNet {
    /// Observation width.
    pub obs_dim: usize,
    pub hidden: Vec<usize>,
    /// ψ width.
    pub out_dim: usize,
    pub ensemble: usize,
    pub ln_eps: f64,
}

impl PsiNet {
    /// Fresh weights drawn from `rng` (Glorot uniform, zero biases), parameter ids 1, 2, 3, ….
    pub fn init(&self, rng: &mut ChaCha8Rng, device: &Device) -> Tdr {
        let t = Tdr {
            members: (0..self.ensemble)
                .map(|_| {
                    Mlp::new(
                        self.obs_dim,
                        &self.hidden,
                        self.out_dim,
                        self.ln_eps,
                        rng,
                        device,
                    )
                })
                .collect(),
        };
        t.map(&mut SequentialIds(1))
    }
}

impl Tdr {
    /// The same ensemble with its dense layers multiplying as `matmul` says.
    pub fn with_matmul(self, matmul: Matmul) -> Self {
        Self {
            members: self
                .members
                .into_iter()
                .map(|m| m.with_matmul(matmul))
                .collect(),
        }
    }
}

/// V(s, g) = −sqrt(max(‖ψ(s) − ψ(g)‖², 1e-6)), one value per row: [B, 1].
pub fn value(psi_s: Tensor<2>, psi_g: Tensor<2>) -> Tensor<2> {
    let d2 = (psi_s - psi_g).powi_scalar(2).sum_dim(1);
    d2.clamp_min(1e-6).sqrt().neg()
}

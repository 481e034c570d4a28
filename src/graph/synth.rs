//! A fixed, smooth random map of a transitions table's xy positions into ℝ^D: a stand-in embedding with the
//! geometry of real trajectories, for benchmarks and tests of the graph stages before a TDR exists
//! (`gas-etl synth-embed`). Not a learned temporal distance.
//!
//! ψ_k(x) = A_k · x + Σ_m c_km sin(W_km · x + φ_km), with Gaussian A, W (frequency ~ 1 / `length_scale`) and
//! uniform φ drawn from ChaCha8(seed); the whole map is then scaled so that the median one-step distance is 1.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rand_chacha::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};
use serde::Serialize;

use crate::artifact::schema;
use crate::artifact::table::{self, ColumnError};
use crate::artifact::{self, ArtifactError, Provenance, TableSummary};
use crate::graph::embeddings::{Embeddings, dist};

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("{path}: {source}; fix: pass a transitions table written by `gas-etl ingest`")]
    Column {
        path: PathBuf,
        #[source]
        source: ColumnError,
    },
    #[error("{path}: the table has no rows; fix: ingest a non-empty dataset")]
    Empty { path: PathBuf },
    #[error("--dim must lie in 1..={MAX_DIM} (got {0}); fix: pass e.g. --dim 32")]
    Dim(usize),
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
}

/// Configuration of the map.
#[derive(Debug, Clone, Serialize)]
pub struct SynthConfig {
    /// Output width D.
    pub dim: usize,
    /// RNG seed of the map.
    pub seed: u64,
    /// Length scale of the sine features, in input units (maze cells are 4 wide).
    pub length_scale: f64,
    /// Sine features per output dimension.
    pub features: usize,
    /// Input columns used: the first `xy_dims` values of `observation`.
    pub xy_dims: usize,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            dim: 32,
            seed: 0,
            length_scale: 8.0,
            features: 4,
            xy_dims: 2,
        }
    }
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    // Box–Muller on two uniforms in (0, 1].
    let u = |rng: &mut ChaCha8Rng| ((rng.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
    let (a, b) = (u(rng), u(rng));
    (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
}

/// Apply the map to `n` points of width `cfg.xy_dims`; returns row-major f32 ψ (before scaling).
fn map(cfg: &SynthConfig, xy: &[f64]) -> Vec<f64> {
    let k_in = cfg.xy_dims;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let lin: Vec<f64> = (0..cfg.dim * k_in)
        .map(|_| normal(&mut rng) / (k_in as f64).sqrt())
        .collect();
    let w: Vec<f64> = (0..cfg.dim * cfg.features * k_in)
        .map(|_| normal(&mut rng) / cfg.length_scale)
        .collect();
    let phase: Vec<f64> = (0..cfg.dim * cfg.features)
        .map(|_| (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * std::f64::consts::TAU)
        .collect();
    let amp = cfg.length_scale / (cfg.features as f64).sqrt();
    let n = xy.len() / k_in;
    let mut out = vec![0.0f64; n * cfg.dim];
    for i in 0..n {
        let x = &xy[i * k_in..(i + 1) * k_in];
        for d in 0..cfg.dim {
            let mut v: f64 = (0..k_in).map(|j| lin[d * k_in + j] * x[j]).sum();
            for m in 0..cfg.features {
                let base = (d * cfg.features + m) * k_in;
                let arg: f64 = (0..k_in).map(|j| w[base + j] * x[j]).sum::<f64>()
                    + phase[d * cfg.features + m];
                v += amp * arg.sin();
            }
            out[i * cfg.dim + d] = v;
        }
    }
    out
}

/// The widest ψ a synthetic map may have (ψ is 32-d in GAS; a larger width only exhausts memory).
pub const MAX_DIM: usize = 4096;

/// Embed a transitions table's observations with the synthetic map.
pub fn embed(transitions: &Path, cfg: &SynthConfig) -> Result<Embeddings, SynthError> {
    if cfg.dim == 0 || cfg.dim > MAX_DIM {
        return Err(SynthError::Dim(cfg.dim));
    }
    let col = |source| SynthError::Column {
        path: transitions.to_path_buf(),
        source,
    };
    let (mut episode, mut t, mut obs) = (Vec::new(), Vec::new(), Vec::new());
    let mut width = 0;
    for batch in artifact::open_batches(transitions, 65536)? {
        let batch = batch.map_err(|source| ArtifactError::Arrow {
            path: transitions.to_path_buf(),
            source,
        })?;
        table::extend_u32(&batch, "episode", &mut episode).map_err(col)?;
        table::extend_u32(&batch, "t", &mut t).map_err(col)?;
        width = table::extend_f32_list(&batch, "observation", &mut obs).map_err(col)?;
    }
    if episode.is_empty() {
        return Err(SynthError::Empty {
            path: transitions.to_path_buf(),
        });
    }
    let k_in = cfg.xy_dims.min(width);
    let cfg = SynthConfig {
        xy_dims: k_in,
        ..cfg.clone()
    };
    let xy: Vec<f64> = obs
        .chunks_exact(width)
        .flat_map(|r| r[..k_in].iter().map(|v| *v as f64))
        .collect();
    let psi64 = map(&cfg, &xy);
    let mut psi: Vec<f32> = psi64.iter().map(|v| *v as f32).collect();
    // Scale so that the median one-step distance (within trajectories) is 1.
    let dim = cfg.dim;
    let mut steps: Vec<f64> = (1..episode.len())
        .filter(|&i| episode[i] == episode[i - 1])
        .map(|i| dist(&psi[(i - 1) * dim..i * dim], &psi[i * dim..(i + 1) * dim]))
        .filter(|d| *d > 0.0)
        .collect();
    if !steps.is_empty() {
        steps.sort_by(f64::total_cmp);
        let median = steps[steps.len() / 2];
        psi = psi64.iter().map(|v| (*v / median) as f32).collect();
    }
    Ok(Embeddings {
        episode,
        t,
        psi,
        dim,
    })
}

/// `gas-etl synth-embed`.
pub fn run(transitions: &Path, out: &Path, cfg: &SynthConfig) -> Result<TableSummary, SynthError> {
    let emb = embed(transitions, cfg)?;
    let mut inputs = BTreeMap::new();
    inputs.insert(
        "transitions".to_string(),
        artifact::file_sha256(transitions)?,
    );
    #[derive(Serialize)]
    struct Cfg<'a> {
        synthetic: &'a SynthConfig,
    }
    let prov = Provenance::new(schema::EMBEDDINGS, &Cfg { synthetic: cfg }, inputs);
    Ok(crate::graph::embeddings::write(&emb, out, prov)?)
}

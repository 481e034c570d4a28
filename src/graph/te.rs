//! Temporal Efficiency filter (paper §4.2).
//!
//! Per trajectory τ of length T, for i < T − H: reached = τ[i + H] (H as a step count); opt = τ[F(i)] with F(i)
//! the first j > i at ψ-distance ≥ H (H as a distance), else the trajectory's last state;
//! TE(i) = cos(ψ(reached) − ψ(i), ψ(opt) − ψ(i)), each vector divided by (‖v‖ + 1e-10). State i is dropped when
//! TE(i) < θ (strict). The last H states of a trajectory are not scored and are kept.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{ArrayRef, BooleanArray, Float64Array, RecordBatch, UInt32Array};
use rayon::prelude::*;
use serde::Serialize;

use crate::artifact::schema;
use crate::artifact::{self, ArtifactError, Provenance, TableSummary};
use crate::graph::embeddings::{self, Embeddings, EmbeddingsError};
use crate::params::ParamError;

pub const TABLE: &str = "te.parquet";

#[derive(Debug, thiserror::Error)]
pub enum TeError {
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error(
        "{path}: no state is kept at θ = {thresh}; fix: lower thresh (θ_TE) or check the embedding"
    )]
    NothingKept { path: PathBuf, thresh: f64 },
    #[error(transparent)]
    Embeddings(#[from] EmbeddingsError),
    #[error(transparent)]
    Artifact(#[from] ArtifactError),
}

/// Unchecked parameters.
#[derive(
    Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, documented::DocumentedFields,
)]
#[serde(deny_unknown_fields)]
pub struct TeParams {
    /// H_TD ("way steps"): a step count for `reached` and a ψ-distance for `opt`.
    #[serde(deserialize_with = "crate::params::whole_u32")]
    pub way_steps: u32,
    /// θ_TE: states with TE < θ are dropped.
    pub thresh: f64,
}

/// Checked configuration (written into `gas.config`).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TeConfig {
    pub way_steps: u32,
    pub thresh: f64,
}

impl TeParams {
    /// The paper's H and θ_TE for a dataset.
    pub fn for_dataset(d: &crate::settings::DatasetSettings) -> Self {
        Self {
            way_steps: d.way_steps,
            thresh: d.te_thresh,
        }
    }

    pub fn check(&self) -> Result<TeConfig, ParamError> {
        crate::params::way_steps(self.way_steps)?;
        if !(self.thresh.is_finite() && (-1.0..=1.0).contains(&self.thresh)) {
            return Err(ParamError::new(
                "thresh",
                format!("must lie in [-1, 1] (got {})", self.thresh),
                "TE is a cosine: the paper uses 0.99 (0.9 for kitchen and pixels)",
            ));
        }
        Ok(TeConfig {
            way_steps: self.way_steps,
            thresh: self.thresh,
        })
    }
}

/// TE scores (NaN where not scored) and the keep mask, one entry per state.
#[derive(Debug, Clone)]
pub struct TeScores {
    pub te: Vec<f64>,
    pub kept: Vec<bool>,
}

/// Bit-for-bit equality (NaN = not scored compares equal to NaN).
impl PartialEq for TeScores {
    fn eq(&self, other: &Self) -> bool {
        self.kept == other.kept
            && self.te.len() == other.te.len()
            && self
                .te
                .iter()
                .zip(&other.te)
                .all(|(a, b)| a.to_bits() == b.to_bits())
    }
}

impl TeScores {
    pub fn kept_count(&self) -> usize {
        self.kept.iter().filter(|k| **k).count()
    }
}

/// cos(a − o, b − o) with each difference divided by (‖·‖ + 1e-10), in f64.
pub fn te_cos(origin: &[f32], reached: &[f32], opt: &[f32]) -> f64 {
    let (mut nr, mut no, mut dot) = (0.0f64, 0.0f64, 0.0f64);
    for k in 0..origin.len() {
        let o = origin[k] as f64;
        let r = reached[k] as f64 - o;
        let p = opt[k] as f64 - o;
        nr += r * r;
        no += p * p;
        dot += r * p;
    }
    dot / ((nr.sqrt() + 1e-10) * (no.sqrt() + 1e-10))
}

/// F(i) for every state of one trajectory (rows `psi[0..T]`): the first j > i with d(ψ_i, ψ_j) ≥ `h`, else
/// T − 1. The scan skips states that are provably closer than h: d(i, j') ≤ d(i, j) + (L\[j'\] − L\[j\]) with L
/// the path-length prefix; the margin covers the rounding of L. Equal to the plain scan (see the tests).
pub fn first_far(psi: &[f32], dim: usize, h: f64) -> Vec<usize> {
    let n = psi.len() / dim;
    let row = |k: usize| &psi[k * dim..(k + 1) * dim];
    let mut len = Vec::with_capacity(n);
    len.push(0.0f64);
    for k in 1..n {
        len.push(len[k - 1] + embeddings::dist(row(k - 1), row(k)));
    }
    let margin = 1e-9 * (1.0 + h + len.last().copied().unwrap_or(0.0));
    (0..n)
        .map(|i| {
            let pi = row(i);
            let mut j = i + 1;
            loop {
                if j >= n {
                    break n.saturating_sub(1);
                }
                let d = embeddings::dist(pi, row(j));
                if d >= h {
                    break j;
                }
                let gap = h - d - margin;
                if gap > 0.0 {
                    // first j' > j with len[j'] − len[j] ≥ gap
                    let target = len[j] + gap;
                    j = j + 1 + len[j + 1..].partition_point(|&l| l < target);
                } else {
                    j += 1;
                }
            }
        })
        .collect()
}

/// Scores of one trajectory (rows `psi[0..T]`), written to `out` (NaN = not scored).
fn score_trajectory(psi: &[f32], dim: usize, h: usize, out: &mut [f64]) {
    let n = out.len();
    out.fill(f64::NAN);
    if n <= h {
        return;
    }
    let row = |k: usize| &psi[k * dim..(k + 1) * dim];
    let far = first_far(psi, dim, h as f64);
    for (i, o) in out.iter_mut().enumerate().take(n - h) {
        *o = te_cos(row(i), row(i + h), row(far[i]));
    }
}

/// TE scores of every state of `emb` (trajectories in parallel).
pub fn scores(emb: &Embeddings, cfg: &TeConfig) -> TeScores {
    let starts = emb.trajectory_starts();
    let h = cfg.way_steps as usize;
    let mut te = vec![f64::NAN; emb.len()];
    // Split the output into one mutable slice per trajectory.
    let mut slices: Vec<(usize, &mut [f64])> = Vec::with_capacity(starts.len());
    let mut rest: &mut [f64] = &mut te;
    for w in starts.windows(2) {
        let (a, b) = rest.split_at_mut(w[1] - w[0]);
        slices.push((w[0], a));
        rest = b;
    }
    slices.par_iter_mut().for_each(|(s, out)| {
        let psi = &emb.psi[*s * emb.dim..(*s + out.len()) * emb.dim];
        score_trajectory(psi, emb.dim, h, out);
    });
    let kept = te.iter().map(|&x| x.is_nan() || x >= cfg.thresh).collect();
    TeScores { te, kept }
}

/// What `te-filter` did: the table written and how many states it keeps.
pub type Outcome = artifact::Outcome<(TableSummary, usize)>;

/// `gas-etl te-filter`: embeddings table → TE table.
pub fn run(
    embeddings_path: &Path,
    out: &Path,
    cfg: &TeConfig,
    force: bool,
) -> Result<Outcome, TeError> {
    let mut inputs = BTreeMap::new();
    inputs.insert(
        "embeddings".to_string(),
        artifact::file_sha256(embeddings_path)?,
    );
    let prov = Provenance::new(schema::TE, cfg, inputs);
    if let Some(done) = artifact::current(&[(out, &prov)], &[embeddings_path], force, out)? {
        return Ok(done);
    }
    let emb = embeddings::read(embeddings_path)?;
    let s = scores(&emb, cfg);
    let kept = s.kept_count();
    if kept == 0 {
        return Err(TeError::NothingKept {
            path: embeddings_path.to_path_buf(),
            thresh: cfg.thresh,
        });
    }
    let batch = to_batch(&emb, &s, out)?;
    let summary = artifact::write_table(out, schema::te(), &[batch], prov)?;
    Ok(Outcome::Written((summary, kept)))
}

fn to_batch(emb: &Embeddings, s: &TeScores, out: &Path) -> Result<RecordBatch, ArtifactError> {
    let te: Float64Array = s.te.iter().map(|&x| (!x.is_nan()).then_some(x)).collect();
    let cols: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from(emb.episode.clone())),
        Arc::new(UInt32Array::from(emb.t.clone())),
        Arc::new(te),
        Arc::new(BooleanArray::from(s.kept.clone())),
    ];
    RecordBatch::try_new(schema::te(), cols).map_err(|source| ArtifactError::Arrow {
        path: out.to_path_buf(),
        source,
    })
}

/// Brute-force twin of [`scores`]: scans every j for F(i), no skipping. For tests.
pub fn scores_brute_force(emb: &Embeddings, cfg: &TeConfig) -> TeScores {
    let h = cfg.way_steps as usize;
    let mut te = vec![f64::NAN; emb.len()];
    for w in emb.trajectory_starts().windows(2) {
        let (s, e) = (w[0], w[1]);
        let n = e - s;
        if n <= h {
            continue;
        }
        for i in 0..n - h {
            let mut opt = n - 1;
            for j in i + 1..n {
                if embeddings::dist(emb.row(s + i), emb.row(s + j)) >= h as f64 {
                    opt = j;
                    break;
                }
            }
            te[s + i] = te_cos(emb.row(s + i), emb.row(s + i + h), emb.row(s + opt));
        }
    }
    let kept = te.iter().map(|&x| x.is_nan() || x >= cfg.thresh).collect();
    TeScores { te, kept }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn emb(points: &[[f32; 2]], episodes: &[u32]) -> Embeddings {
        let mut t = Vec::new();
        let mut last = None;
        let mut c = 0;
        for &e in episodes {
            if last != Some(e) {
                c = 0;
            }
            t.push(c);
            c += 1;
            last = Some(e);
        }
        Embeddings {
            episode: episodes.to_vec(),
            t,
            psi: points.iter().flatten().copied().collect(),
            dim: 2,
        }
    }

    #[test]
    fn straight_line_is_fully_efficient() {
        let pts: Vec<[f32; 2]> = (0..20).map(|i| [i as f32, 0.0]).collect();
        let e = emb(&pts, &[0; 20]);
        let cfg = TeParams {
            way_steps: 4,
            thresh: 0.99,
        }
        .check()
        .unwrap();
        let s = scores(&e, &cfg);
        for i in 0..16 {
            assert!((s.te[i] - 1.0).abs() < 1e-9, "te[{i}] = {}", s.te[i]);
        }
        assert!(s.te[16..].iter().all(|x| x.is_nan()));
        assert!(s.kept.iter().all(|k| *k));
    }

    #[test]
    fn detour_is_dropped_and_stationary_gives_zero() {
        // Go right 4, then turn back: at i = 0 reached = 4 steps (x = 4) but opt is x = 4 too;
        // a trajectory that waits in place has a zero step vector → TE ≈ 0 → dropped.
        let mut pts: Vec<[f32; 2]> = vec![[0.0, 0.0]; 10];
        pts.extend((0..10).map(|i| [i as f32, 0.0]));
        let mut eps = vec![0u32; 10];
        eps.extend(vec![1u32; 10]);
        let e = emb(&pts, &eps);
        let cfg = TeParams {
            way_steps: 3,
            thresh: 0.5,
        }
        .check()
        .unwrap();
        let s = scores(&e, &cfg);
        assert_eq!(s.te[0], 0.0);
        assert!(!s.kept[0]);
        assert!(s.kept[7] && s.te[7].is_nan());
        assert!(s.kept[10] && (s.te[10] - 1.0).abs() < 1e-9);
        assert_eq!(s, scores_brute_force(&e, &cfg));
    }

    #[test]
    fn a_huge_or_fractional_way_steps_names_the_range() {
        let parse = |v: &str| {
            serde_json::from_str::<TeParams>(&format!(r#"{{"way_steps": {v}, "thresh": 0.9}}"#))
                .map(|p| p.way_steps)
        };
        let e = parse("1e12").unwrap_err().to_string();
        assert!(
            e.contains("from 1 to 4294967295") && e.contains("1000000000000"),
            "{e}"
        );
        assert!(parse("2.5").is_err());
        assert_eq!(parse("8.0").unwrap(), 8);
    }

    #[test]
    fn params_are_checked() {
        assert!(
            TeParams {
                way_steps: 0,
                thresh: 0.9
            }
            .check()
            .is_err()
        );
        assert!(
            TeParams {
                way_steps: 8,
                thresh: 1.5
            }
            .check()
            .is_err()
        );
        assert!(
            TeParams {
                way_steps: 8,
                thresh: f64::NAN
            }
            .check()
            .is_err()
        );
    }
}

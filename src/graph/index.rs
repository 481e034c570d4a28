//! Exact radius search over ψ points: a hash grid over a k-dimensional orthonormal projection.
//!
//! Projection onto orthonormal directions never increases distances (‖P(x − y)‖ ≤ ‖x − y‖), so every point
//! within radius r of a query lies in the 3^k grid cells (side ≥ r) around the query's cell. Candidates are then
//! decided with the exact f64 distance of [`crate::graph::embeddings::dist`], so results equal a brute-force scan.
//! The directions are the top principal axes of a deterministic sample of the data (orthogonal iteration on
//! the covariance); their quality affects speed only, never the result.

use rustc_hash::FxHashMap;

/// Number of projected dimensions (3^K cells are visited per query).
pub const K: usize = 3;

/// Relative slack on the cell side and on projected-distance pruning: absorbs the rounding of projections.
const SLACK: f64 = 1e-9;

/// An orthonormal projection ℝ^D → ℝ^K.
#[derive(Debug, Clone)]
pub struct Projection {
    dim: usize,
    /// K rows of length `dim`.
    axes: Vec<f64>,
}

impl Projection {
    /// Top-K principal axes of (a strided sample of at most 50k of) the rows of `psi`.
    pub fn principal(psi: &[f32], dim: usize) -> Self {
        let n = psi.len() / dim.max(1);
        let stride = (n / 50_000).max(1);
        let mut mean = vec![0.0f64; dim];
        let mut m = 0usize;
        for i in (0..n).step_by(stride) {
            for (k, v) in psi[i * dim..(i + 1) * dim].iter().enumerate() {
                mean[k] += *v as f64;
            }
            m += 1;
        }
        for v in &mut mean {
            *v /= m.max(1) as f64;
        }
        let mut cov = vec![0.0f64; dim * dim];
        let mut c = vec![0.0f64; dim];
        for i in (0..n).step_by(stride) {
            for (k, v) in psi[i * dim..(i + 1) * dim].iter().enumerate() {
                c[k] = *v as f64 - mean[k];
            }
            for a in 0..dim {
                for b in 0..dim {
                    cov[a * dim + b] += c[a] * c[b];
                }
            }
        }
        // Orthogonal iteration from the first K unit vectors.
        let kk = K.min(dim);
        let mut q = vec![0.0f64; K * dim];
        for r in 0..kk {
            q[r * dim + r] = 1.0;
            // break symmetry deterministically
            for k in 0..dim {
                q[r * dim + k] += 1e-3 * (((r * 31 + k * 17) % 13) as f64 - 6.0);
            }
        }
        for _ in 0..60 {
            let mut z = vec![0.0f64; K * dim];
            for r in 0..kk {
                for a in 0..dim {
                    let mut s = 0.0;
                    for b in 0..dim {
                        s += cov[a * dim + b] * q[r * dim + b];
                    }
                    z[r * dim + a] = s;
                }
            }
            q = z;
            orthonormalise(&mut q, dim, kk);
        }
        orthonormalise(&mut q, dim, kk);
        Self { dim, axes: q }
    }

    #[inline]
    pub fn project(&self, x: &[f32]) -> [f64; K] {
        let mut p = [0.0f64; K];
        for (r, pr) in p.iter_mut().enumerate() {
            let ax = &self.axes[r * self.dim..(r + 1) * self.dim];
            let mut s = 0.0;
            for (a, v) in ax.iter().zip(x) {
                s += a * *v as f64;
            }
            *pr = s;
        }
        p
    }
}

/// Gram–Schmidt on the first `k` rows; degenerate rows become a fresh unit axis orthogonal to the rest.
fn orthonormalise(q: &mut [f64], dim: usize, k: usize) {
    for r in 0..k {
        for p in 0..r {
            let dot: f64 = (0..dim).map(|i| q[r * dim + i] * q[p * dim + i]).sum();
            for i in 0..dim {
                q[r * dim + i] -= dot * q[p * dim + i];
            }
        }
        let norm: f64 = (0..dim).map(|i| q[r * dim + i].powi(2)).sum::<f64>().sqrt();
        if norm > 1e-12 {
            for i in 0..dim {
                q[r * dim + i] /= norm;
            }
        } else {
            for i in 0..dim {
                q[r * dim + i] = 0.0;
            }
        }
    }
}

type Cell = [i32; K];

/// A growing set of points indexed for radius-r queries.
#[derive(Debug, Clone)]
pub struct Grid {
    proj: Projection,
    radius: f64,
    side: f64,
    cells: FxHashMap<Cell, Vec<u32>>,
    /// Projections of inserted points, by id.
    projected: Vec<[f64; K]>,
}

impl Grid {
    /// An empty grid for queries of radius `radius` (> 0).
    pub fn new(proj: Projection, radius: f64) -> Self {
        let side = radius * (1.0 + SLACK) + 1e-12;
        Self {
            proj,
            radius,
            side,
            cells: FxHashMap::default(),
            projected: Vec::new(),
        }
    }

    fn cell(&self, p: &[f64; K]) -> Cell {
        let mut c = [0i32; K];
        for k in 0..K {
            c[k] = (p[k] / self.side).floor() as i32;
        }
        c
    }

    /// Insert the next point; its id is the number of points inserted before it.
    pub fn insert(&mut self, x: &[f32]) -> u32 {
        let id = self.projected.len() as u32;
        let p = self.proj.project(x);
        let c = self.cell(&p);
        self.cells.entry(c).or_default().push(id);
        self.projected.push(p);
        id
    }

    pub fn len(&self) -> usize {
        self.projected.len()
    }

    pub fn is_empty(&self) -> bool {
        self.projected.is_empty()
    }

    /// Call `f(id)` for every inserted point whose projection lies within the radius of `x`'s projection
    /// (a superset of the points within the radius of `x`).
    pub fn candidates(&self, x: &[f32], mut f: impl FnMut(u32)) {
        let p = self.proj.project(x);
        let c = self.cell(&p);
        let lim = self.radius * (1.0 + SLACK) + 1e-12;
        let lim2 = lim * lim;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let key = [c[0] + dx, c[1] + dy, c[2] + dz];
                    if let Some(ids) = self.cells.get(&key) {
                        for &id in ids {
                            let q = &self.projected[id as usize];
                            let d2 = (q[0] - p[0]).powi(2)
                                + (q[1] - p[1]).powi(2)
                                + (q[2] - p[2]).powi(2);
                            if d2 <= lim2 {
                                f(id);
                            }
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::embeddings::dist;

    #[test]
    fn candidates_contain_every_point_within_radius() {
        // Deterministic pseudo-random points in 8-d.
        let dim = 8;
        let mut s = 12345u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as f64 / (1u64 << 31) as f64 * 10.0) as f32
        };
        let pts: Vec<f32> = (0..2000 * dim).map(|_| next()).collect();
        let proj = Projection::principal(&pts, dim);
        let r = 3.0;
        let mut g = Grid::new(proj, r);
        for i in 0..1000 {
            g.insert(&pts[i * dim..(i + 1) * dim]);
        }
        for q in 1000..2000 {
            let x = &pts[q * dim..(q + 1) * dim];
            let mut got = Vec::new();
            g.candidates(x, |id| got.push(id));
            for i in 0..1000u32 {
                if dist(x, &pts[i as usize * dim..(i as usize + 1) * dim]) <= r {
                    assert!(got.contains(&i), "query {q} misses {i}");
                }
            }
        }
    }
}

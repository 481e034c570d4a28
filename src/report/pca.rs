//! The two principal axes of ψ that the report's figures project on (Jacobi rotations on the covariance).

/// The first two principal components of row-major `k × dim` points (the eigenvectors of their covariance
/// with the two largest eigenvalues, from [`symmetric_eigen`]; each axis's sign is fixed so that its largest
/// loading is positive).
pub fn pca2(points: &[f32], dim: usize) -> Vec<(f64, f64)> {
    let k = points.len().checked_div(dim).unwrap_or(0);
    if k == 0 {
        return Vec::new();
    }
    let mut mean = vec![0f64; dim];
    for r in points.chunks_exact(dim) {
        for (m, v) in mean.iter_mut().zip(r) {
            *m += *v as f64 / k as f64;
        }
    }
    let mut cov = vec![0f64; dim * dim];
    for r in points.chunks_exact(dim) {
        for i in 0..dim {
            let a = r[i] as f64 - mean[i];
            for j in 0..=i {
                cov[i * dim + j] += a * (r[j] as f64 - mean[j]);
            }
        }
    }
    for i in 0..dim {
        for j in 0..i {
            cov[j * dim + i] = cov[i * dim + j];
        }
    }
    let (values, vectors) = symmetric_eigen(cov, dim);
    let mut order: Vec<usize> = (0..dim).collect();
    order.sort_by(|&a, &b| values[b].total_cmp(&values[a]));
    let axes: Vec<Vec<f64>> = order
        .iter()
        .take(2)
        .map(|&c| {
            let mut v: Vec<f64> = (0..dim).map(|i| vectors[i * dim + c]).collect();
            let big = v
                .iter()
                .copied()
                .fold(0f64, |m, x| if x.abs() > m.abs() { x } else { m });
            if big < 0.0 {
                v.iter_mut().for_each(|x| *x = -*x);
            }
            v
        })
        .collect();
    let project = |r: &[f32], a: Option<&Vec<f64>>| {
        a.map_or(0.0, |a| {
            r.iter()
                .zip(&mean)
                .zip(a)
                .map(|((v, m), w)| (*v as f64 - m) * w)
                .sum()
        })
    };
    points
        .chunks_exact(dim)
        .map(|r| (project(r, axes.first()), project(r, axes.get(1))))
        .collect()
}

/// Eigenvalues and eigenvectors of the symmetric row-major `n × n` matrix `a`, by cyclic Jacobi rotations
/// (Golub & Van Loan, Matrix Computations, §8.5): each rotation zeroes one off-diagonal pair, and sweeps
/// repeat until the off-diagonal part is below round-off. Returns the eigenvalues and the row-major matrix whose
/// column `c` is the eigenvector of value `c`. Quadratic convergence makes a few sweeps enough at the sizes
/// the report meets (ψ widths of tens); a dependency of a whole linear-algebra library is not worth its build.
pub(super) fn symmetric_eigen(mut a: Vec<f64>, n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut v = vec![0f64; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    let norm2: f64 = a.iter().map(|x| x * x).sum();
    for _sweep in 0..64 {
        let off: f64 = (0..n)
            .flat_map(|p| (p + 1..n).map(move |q| (p, q)))
            .map(|(p, q)| a[p * n + q] * a[p * n + q])
            .sum();
        if off <= f64::EPSILON * f64::EPSILON * norm2 {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                // A ← Jᵀ A J and V ← V J, J the rotation in the (p, q) plane
                for k in 0..n {
                    let (kp, kq) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = c * kp - s * kq;
                    a[k * n + q] = s * kp + c * kq;
                }
                for k in 0..n {
                    let (pk, qk) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = c * pk - s * qk;
                    a[q * n + k] = s * pk + c * qk;
                }
                for k in 0..n {
                    let (kp, kq) = (v[k * n + p], v[k * n + q]);
                    v[k * n + p] = c * kp - s * kq;
                    v[k * n + q] = s * kp + c * kq;
                }
            }
        }
    }
    ((0..n).map(|i| a[i * n + i]).collect(), v)
}

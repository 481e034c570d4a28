//! Row kernels of the hidden layers' element-wise tail (GELU, tanh approximation, then LayerNorm, forward and
//! backward), compiled once per instruction-set level and picked at run time from the CPU's features.
//!
//! The loops are plain arithmetic that LLVM vectorises; each public function runs the same inlined body
//! compiled for the baseline x86-64, for AVX2 + FMA (x86-64-v3) or for AVX-512 (x86-64-v4). Reductions use a
//! fixed order (16 independent accumulators), and Rust never contracts a multiply and an add into an FMA on its
//! own, so every level gives the same bits: the tests hold each level the CPU has to the baseline, bit for bit,
//! and the baseline to an f64 reference. The burn integration (autodiff, tensors) is `nn::fused`.

use std::sync::OnceLock;

/// 2 √(2/π): GELU-tanh's 0.5 (1 + tanh z) is sigmoid(2z) with 2z = C2 (x + 0.044715 x³).
const C2: f32 = 2.0 * 0.797_884_6;
const CUBIC: f32 = 0.044715;
/// An instruction-set level the kernels run at. Only the levels this CPU has can be obtained
/// ([`Level::detected`], [`Level::supported`]), which is what makes the kernels' dispatch safe.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Level(Tier);

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Tier {
    Base,
    #[cfg(target_arch = "x86_64")]
    V3,
    #[cfg(target_arch = "x86_64")]
    V4,
}

impl Level {
    /// The highest level this CPU has (detected once).
    pub fn detected() -> Level {
        static BEST: OnceLock<Level> = OnceLock::new();
        *BEST.get_or_init(|| {
            *Level::supported()
                .last()
                .expect("the baseline is always supported")
        })
    }

    /// Every level this CPU has, lowest first (the baseline always).
    pub fn supported() -> Vec<Level> {
        #[allow(unused_mut)]
        let mut levels = vec![Level(Tier::Base)];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                levels.push(Level(Tier::V3));
                if std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512vl")
                    && std::arch::is_x86_feature_detected!("avx512dq")
                    && std::arch::is_x86_feature_detected!("avx512bw")
                {
                    levels.push(Level(Tier::V4));
                }
            }
        }
        levels
    }

    /// The level's name, as `GAS_REQUIRE_ISA` and test output spell it.
    pub fn name(self) -> &'static str {
        match self.0 {
            Tier::Base => "base",
            #[cfg(target_arch = "x86_64")]
            Tier::V3 => "avx2",
            #[cfg(target_arch = "x86_64")]
            Tier::V4 => "avx512f",
        }
    }
}

/// `multiversion!(name = body_fn(args))` defines the safe `name(level, args)`, which runs the `#[inline(always)]`
/// kernel `body_fn` compiled for `level`: the kernel is inlined into one wrapper per instruction set.
macro_rules! multiversion {
    ($(#[$doc:meta])* $name:ident = $body:ident($($arg:ident: $ty:ty),* $(,)?)) => {
        $(#[$doc])*
        pub fn $name(level: Level, $($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
            fn v4($($arg: $ty),*) {
                $body($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            fn v3($($arg: $ty),*) {
                $body($($arg),*)
            }
            match level.0 {
                Tier::Base => $body($($arg),*),
                // SAFETY: a `Level` holding V3 is only made by `Level::supported`, after detecting avx2 and fma.
                #[cfg(target_arch = "x86_64")]
                Tier::V3 => unsafe { v3($($arg),*) },
                // SAFETY: a `Level` holding V4 is only made by `Level::supported`, after detecting the AVX-512
                // subsets v4 is compiled for (and avx2 and fma).
                #[cfg(target_arch = "x86_64")]
                Tier::V4 => unsafe { v4($($arg),*) },
            }
        }
    };
}

/// gelu(x), or with `dy` the gradient dy · gelu'(x).
#[inline(always)]
fn gelu_block_impl(x: &[f32], dy: Option<&[f32]>, out: &mut [f32]) {
    match dy {
        None => {
            for (o, &v) in out.iter_mut().zip(x) {
                *o = gelu_sig(v).0;
            }
        }
        Some(dy) => {
            for ((o, &v), &g) in out.iter_mut().zip(x).zip(dy) {
                *o = g * gelu_derivative(v);
            }
        }
    }
}

/// e^x for x in [−87, 87] (clamped), with relative error below 2e-7: 2^n · p(r), r = x − n ln 2, written as plain
/// arithmetic so that the row loops vectorise.
#[inline(always)]
fn exp_approx(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const SHIFT: f32 = 12_582_912.0; // 1.5 · 2^23: adding it rounds to an integer kept in the low bits
    let x = x.clamp(-87.0, 87.0);
    let t = x * LOG2E + SHIFT;
    let n = t - SHIFT;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let k = (t.to_bits() as i32).wrapping_sub(0x4B40_0000);
    // wrapping: an overflow-checked add (test builds) would keep the row loops from vectorising
    p * f32::from_bits((k.wrapping_add(127) as u32) << 23)
}

/// (gelu(x), sigmoid(2z)) where gelu(x) = x · sigmoid(2z).
#[inline(always)]
fn gelu_sig(x: f32) -> (f32, f32) {
    let u = C2 * x * (1.0 + CUBIC * x * x);
    let s = 1.0 / (1.0 + exp_approx(-u));
    (x * s, s)
}

/// d/dx gelu(x) = s + x s (1 − s) · d(2z)/dx, s = sigmoid(2z).
#[inline(always)]
fn gelu_derivative(x: f32) -> f32 {
    gelu_derivative_from(x, gelu_sig(x).1)
}

/// gelu'(x) given s = sigmoid(2z) of x.
#[inline(always)]
fn gelu_derivative_from(x: f32, s: f32) -> f32 {
    s + x * s * (1.0 - s) * C2 * (1.0 + 3.0 * CUBIC * x * x)
}

/// Sum of a row with 16 independent accumulators (vectorisable; fixed order).
#[inline(always)]
fn row_sum(v: &[f32]) -> f32 {
    let mut acc = [0f32; 16];
    let mut chunks = v.chunks_exact(16);
    for c in &mut chunks {
        for k in 0..16 {
            acc[k] += c[k];
        }
    }
    let mut s = 0f32;
    for r in chunks.remainder() {
        s += r;
    }
    acc.iter().sum::<f32>() + s
}

/// Dot product of two rows with 16 independent accumulators (vectorisable; fixed order).
#[inline(always)]
fn row_dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 16];
    let mut ca = a.chunks_exact(16);
    let mut cb = b.chunks_exact(16);
    for (p, q) in (&mut ca).zip(&mut cb) {
        for k in 0..16 {
            acc[k] += p[k] * q[k];
        }
    }
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(p, q)| p * q)
        .sum();
    acc.iter().sum::<f32>() + tail
}

/// Centres a row in place and returns its 1 / √(var + ε): LayerNorm's statistics, in the one order every kernel
/// here computes them.
#[inline(always)]
fn centre(row: &mut [f32], eps: f32) -> f32 {
    let d = row.len() as f32;
    let mean = row_sum(row) / d;
    for o in row.iter_mut() {
        *o -= mean;
    }
    let var = row_dot(row, row) / d;
    1.0 / (var + eps).sqrt()
}

#[inline(always)]
fn forward_rows_impl(x: &[f32], gamma: &[f32], beta: &[f32], eps: f32, out: &mut [f32]) {
    let d = gamma.len();
    for (xr, or) in x.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
        for (o, &v) in or.iter_mut().zip(xr) {
            *o = gelu_sig(v).0;
        }
        let rstd = centre(or, eps);
        for ((o, &g), &b) in or.iter_mut().zip(gamma).zip(beta) {
            *o = *o * rstd * g + b;
        }
    }
}

/// [`forward_rows_impl`], also keeping what its backward pass would recompute: per value the normalised GELU
/// output (before γ and β) in `nrm` and GELU's derivative in `dgelu`, per row 1/σ in `rstd`. The same bits of
/// `out` and of the recomputed values.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn forward_rows_keep_impl(
    x: &[f32],
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    out: &mut [f32],
    nrm: &mut [f32],
    dgelu: &mut [f32],
    rstd: &mut [f32],
) {
    let d = gamma.len();
    for ((((xr, or), nr), dr), rs) in x
        .chunks_exact(d)
        .zip(out.chunks_exact_mut(d))
        .zip(nrm.chunks_exact_mut(d))
        .zip(dgelu.chunks_exact_mut(d))
        .zip(rstd.iter_mut())
    {
        for ((o, dg), &v) in or.iter_mut().zip(dr.iter_mut()).zip(xr) {
            let (g, s) = gelu_sig(v);
            *o = g;
            *dg = gelu_derivative_from(v, s);
        }
        let r = centre(or, eps);
        *rs = r;
        for (((o, n), &g), &b) in or.iter_mut().zip(nr.iter_mut()).zip(gamma).zip(beta) {
            *n = *o * r;
            *o = *n * g + b;
        }
    }
}

#[inline(always)]
fn backward_rows_impl(
    x: &[f32],
    gamma: &[f32],
    dy: &[f32],
    eps: f32,
    dx: &mut [f32],
    acc: &mut [f32],
) {
    let d = gamma.len();
    let (acc_gamma, acc_beta) = acc.split_at_mut(d);
    let mut dgelu = vec![0f32; d];
    let mut nrm = vec![0f32; d];
    for ((xr, gr), dxr) in x
        .chunks_exact(d)
        .zip(dy.chunks_exact(d))
        .zip(dx.chunks_exact_mut(d))
    {
        // recompute the GELU and its derivative, then the row's statistics
        for ((n, dg), &v) in nrm.iter_mut().zip(dgelu.iter_mut()).zip(xr) {
            let (g, s) = gelu_sig(v);
            *n = g;
            *dg = gelu_derivative_from(v, s);
        }
        let rstd = centre(&mut nrm, eps);
        for n in nrm.iter_mut() {
            *n *= rstd;
        }
        row_backward(&nrm, &dgelu, rstd, gamma, gr, dxr, acc_gamma, acc_beta);
    }
}

/// [`backward_rows_impl`] from what [`forward_rows_keep_impl`] kept, without recomputing it.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn backward_rows_kept_impl(
    nrm: &[f32],
    dgelu: &[f32],
    rstd: &[f32],
    gamma: &[f32],
    dy: &[f32],
    dx: &mut [f32],
    acc: &mut [f32],
) {
    let d = gamma.len();
    let (acc_gamma, acc_beta) = acc.split_at_mut(d);
    for ((((nr, dr), &rs), gr), dxr) in nrm
        .chunks_exact(d)
        .zip(dgelu.chunks_exact(d))
        .zip(rstd)
        .zip(dy.chunks_exact(d))
        .zip(dx.chunks_exact_mut(d))
    {
        row_backward(nr, dr, rs, gamma, gr, dxr, acc_gamma, acc_beta);
    }
}

/// One row's gradient through LayerNorm then GELU from its normalised values `nrm`, GELU's derivative and 1/σ:
/// dβ += dy, dγ += dy · n, and dx.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn row_backward(
    nrm: &[f32],
    dgelu: &[f32],
    rstd: f32,
    gamma: &[f32],
    gr: &[f32],
    dxr: &mut [f32],
    acc_gamma: &mut [f32],
    acc_beta: &mut [f32],
) {
    let d = gamma.len();
    // dβ += dy, dγ += dy · n, dn = dy · γ (kept in dx for now)
    for j in 0..d {
        acc_beta[j] += gr[j];
        acc_gamma[j] += gr[j] * nrm[j];
        dxr[j] = gr[j] * gamma[j];
    }
    let a = row_sum(dxr) / d as f32;
    let b = row_dot(dxr, nrm) / d as f32;
    for j in 0..d {
        dxr[j] = rstd * (dxr[j] - a - nrm[j] * b) * dgelu[j];
    }
}

multiversion!(
    /// gelu(x) into `out`, or with `dy` the gradient dy · gelu'(x); all three slices of one length.
    gelu_block = gelu_block_impl(x: &[f32], dy: Option<&[f32]>, out: &mut [f32])
);
multiversion!(
    /// GELU then LayerNorm of each row of `x` (rows of `gamma.len()`), scaled by γ and shifted by β, into `out`.
    forward_rows = forward_rows_impl(x: &[f32], gamma: &[f32], beta: &[f32], eps: f32, out: &mut [f32])
);
multiversion!(
    #[allow(clippy::too_many_arguments)]
    /// [`forward_rows`], also keeping for [`backward_rows_kept`] each value's normalised GELU output (`nrm`,
    /// before γ and β) and GELU derivative (`dgelu`), both the size of `x`, and each row's 1/σ (`rstd`, a value
    /// per row).
    forward_rows_keep = forward_rows_keep_impl(
        x: &[f32],
        gamma: &[f32],
        beta: &[f32],
        eps: f32,
        out: &mut [f32],
        nrm: &mut [f32],
        dgelu: &mut [f32],
        rstd: &mut [f32]
    )
);
multiversion!(
    #[allow(clippy::too_many_arguments)]
    /// [`backward_rows`] from what [`forward_rows_keep`] kept of the same rows: the same bits, without
    /// recomputing GELU and the rows' statistics.
    backward_rows_kept = backward_rows_kept_impl(
        nrm: &[f32],
        dgelu: &[f32],
        rstd: &[f32],
        gamma: &[f32],
        dy: &[f32],
        dx: &mut [f32],
        acc: &mut [f32]
    )
);
multiversion!(
    /// The gradient `dx` of [`forward_rows`] for the upstream gradient `dy`, and the rows' contributions to dγ
    /// and dβ added into `acc` ([dγ | dβ], 2 · `gamma.len()`).
    backward_rows = backward_rows_impl(
        x: &[f32],
        gamma: &[f32],
        dy: &[f32],
        eps: f32,
        dx: &mut [f32],
        acc: &mut [f32]
    )
);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::bf16::tests::values;

    /// Every level the CPU has; says SKIP (or fails, when `GAS_REQUIRE_ISA` names it) for those it lacks.
    fn levels() -> Vec<Level> {
        let have = Level::supported();
        for name in ["avx2", "avx512f"] {
            if !have.iter().any(|l| l.name() == name) {
                crate::kernels::skip_or_require(name, "the row kernels' level");
            }
        }
        have
    }

    fn gelu64(x: f64) -> f64 {
        let u = 0.797_884_560_802_865_4 * (x + 0.044715 * x * x * x);
        0.5 * x * (1.0 + u.tanh())
    }

    #[test]
    fn exp_approx_is_accurate() {
        for i in -870..=870 {
            let x = i as f32 / 10.0;
            let (a, b) = (exp_approx(x), x.exp());
            assert!((a - b).abs() <= 3e-7 * b, "exp({x}): {a} vs {b}");
        }
    }

    /// Rows of 37 (not a multiple of any SIMD width): every level gives the baseline's bits, and the baseline
    /// matches GELU → LayerNorm in f64.
    #[test]
    fn every_level_gives_the_baselines_bits_and_the_f64_values() {
        let (n, d) = (45, 37);
        let x: Vec<f32> = values(n * d, 1).iter().map(|v| v * 4.0).collect();
        let gamma: Vec<f32> = values(d, 2).iter().map(|v| 1.0 + 0.5 * v).collect();
        let beta: Vec<f32> = values(d, 3).iter().map(|v| 0.5 * v).collect();
        let dy = values(n * d, 4);
        let run = |level: Level| {
            let mut y = vec![0f32; n * d];
            forward_rows(level, &x, &gamma, &beta, 1e-6, &mut y);
            let (mut dx, mut acc) = (vec![0f32; n * d], vec![0f32; 2 * d]);
            backward_rows(level, &x, &gamma, &dy, 1e-6, &mut dx, &mut acc);
            let (mut g, mut dg) = (vec![0f32; n * d], vec![0f32; n * d]);
            gelu_block(level, &x, None, &mut g);
            gelu_block(level, &x, Some(&dy), &mut dg);
            // the same rows through the forward that keeps its values and the backward that reads them
            let mut y_keep = vec![0f32; n * d];
            let (mut nrm, mut dgelu, mut rstd) =
                (vec![0f32; n * d], vec![0f32; n * d], vec![0f32; n]);
            forward_rows_keep(
                level,
                &x,
                &gamma,
                &beta,
                1e-6,
                &mut y_keep,
                &mut nrm,
                &mut dgelu,
                &mut rstd,
            );
            let (mut dx_kept, mut acc_kept) = (vec![0f32; n * d], vec![0f32; 2 * d]);
            backward_rows_kept(
                level,
                &nrm,
                &dgelu,
                &rstd,
                &gamma,
                &dy,
                &mut dx_kept,
                &mut acc_kept,
            );
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&y_keep),
                bits(&y),
                "{}: forward_rows_keep",
                level.name()
            );
            assert_eq!(
                bits(&dx_kept),
                bits(&dx),
                "{}: backward_rows_kept dx",
                level.name()
            );
            assert_eq!(
                bits(&acc_kept),
                bits(&acc),
                "{}: backward_rows_kept dγ, dβ",
                level.name()
            );
            [y, dx, acc, g, dg]
        };
        let base = run(Level(Tier::Base));
        for level in levels() {
            let got = run(level);
            for (k, (a, b)) in got.iter().zip(&base).enumerate() {
                let same = a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits());
                assert!(
                    same,
                    "level {}: output {k} differs from the baseline",
                    level.name()
                );
            }
        }
        // the baseline against f64: forward rows and GELU with its derivative (central difference)
        let [y, _, _, g, dg] = &base;
        for r in 0..n {
            let row: Vec<f64> = x[r * d..(r + 1) * d]
                .iter()
                .map(|&v| gelu64(v as f64))
                .collect();
            let mean = row.iter().sum::<f64>() / d as f64;
            let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / d as f64;
            for j in 0..d {
                let want = (row[j] - mean) / (var + 1e-6).sqrt() * gamma[j] as f64 + beta[j] as f64;
                let got = y[r * d + j] as f64;
                assert!(
                    (got - want).abs() <= 1e-4 * (1.0 + want.abs()),
                    "y[{r},{j}] {got} vs {want}"
                );
            }
        }
        for (i, &v) in x.iter().enumerate() {
            let v = v as f64;
            assert!(
                (g[i] as f64 - gelu64(v)).abs() <= 1e-5 * (1.0 + v.abs()),
                "gelu({v})"
            );
            let slope = (gelu64(v + 1e-5) - gelu64(v - 1e-5)) / 2e-5;
            let want = dy[i] as f64 * slope;
            assert!(
                (dg[i] as f64 - want).abs() <= 1e-4 * (1.0 + want.abs()),
                "gelu'({v})"
            );
        }
    }
}

//! f32 matrix products on strided views, through the `gemm` crate (the kernels burn's `flex` backend uses for
//! its matmul, with the same threading rule).
//!
//! The dense layers' f32 path calls this instead of burn's matmul: flex allocates every matmul output as a
//! zeroed byte vector and then copies it once more to align it (`FlexTensor::empty`), a memset and a memcpy
//! of every output; [`matmul_bias`] writes a fresh vector once. The transposed operands of the backward
//! products are read in place.
//! The arithmetic is gemm's, so the products are the bits burn's matmul gives (tested in `nn::linear`).

use super::MatRef;

/// At or above this many multiply-adds a product is split over the current rayon pool: burn-flex's threshold
/// (192³), so that a layer multiplies on as many threads as it did through burn.
const PARALLEL_MACS: usize = 192 * 192 * 192;

/// `out = a · b`, f32; `out` is row-major `a.rows() × b.cols()`. Panics if the shapes disagree.
pub fn matmul(a: MatRef, b: MatRef, out: &mut [f32]) {
    product_checked(a, b, out, true)
}

/// [`matmul`] on the calling thread only, whatever the size (for callers that already run one product per
/// core, as the fast trainers run one ensemble member per core). Same bits as [`matmul`].
pub fn matmul_serial(a: MatRef, b: MatRef, out: &mut [f32]) {
    product_checked(a, b, out, false)
}

/// `out = a · b` after checking the shapes and the output's size.
fn product_checked(a: MatRef, b: MatRef, out: &mut [f32], parallel: bool) {
    let (m, n) = check(a, b, &[]);
    assert_eq!(
        out.len(),
        m * n,
        "matmul: the output holds {} values for {m}×{n}",
        out.len()
    );
    // SAFETY: `out` holds m × n values.
    unsafe { product_into(a, b, out.as_mut_ptr(), parallel) }
}

/// `a · b` plus `bias` (`b.cols()` values, or none) added to every row after the product (the two roundings
/// of burn's `x·W + b`), in a new row-major vector. The vector is not cleared first: gemm writes every value.
pub fn matmul_bias(a: MatRef, b: MatRef, bias: &[f32]) -> Vec<f32> {
    let (m, n) = check(a, b, bias);
    let mut out = Vec::with_capacity(m * n);
    // SAFETY: the capacity is m × n values, which `product_into` writes, every one of them, before the length
    // is set.
    unsafe {
        product_into(a, b, out.as_mut_ptr(), true);
        out.set_len(m * n);
    }
    if !bias.is_empty() {
        for row in out.chunks_exact_mut(n) {
            for (y, &c) in row.iter_mut().zip(bias) {
                *y += c;
            }
        }
    }
    out
}

/// (rows, cols) of `a · b`; panics if the shapes or the bias disagree.
fn check(a: MatRef, b: MatRef, bias: &[f32]) -> (usize, usize) {
    assert_eq!(
        a.cols, b.rows,
        "matmul: {}×{} · {}×{}",
        a.rows, a.cols, b.rows, b.cols
    );
    assert!(
        bias.is_empty() || bias.len() == b.cols,
        "matmul: a bias of {} values for {} columns",
        bias.len(),
        b.cols
    );
    (a.rows, b.cols)
}

/// Writes `a · b` row-major to `out`, every one of its `a.rows() × b.cols()` values (zeros when the inner
/// dimension is empty); split over the current rayon pool from [`PARALLEL_MACS`] on when `parallel`.
///
/// # Safety
/// `out` must be valid for writes of `a.rows() × b.cols()` f32 values (it need not be initialised).
unsafe fn product_into(a: MatRef, b: MatRef, out: *mut f32, parallel: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        // SAFETY: the caller's contract, m × n values.
        unsafe { std::ptr::write_bytes(out, 0, m * n) };
        return;
    }
    let parallelism = if parallel && m.saturating_mul(n).saturating_mul(k) >= PARALLEL_MACS {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    let stride = |s: usize| isize::try_from(s).expect("matmul: a stride overflows isize");
    // SAFETY: `MatRef::new` checked that every element (i, j) < (rows, cols) of both views lies inside its
    // slice, which gemm reads through the given strides; `out` is valid for m × n values (the caller's
    // contract), written row-major (column stride 1, row stride n) and never read (`read_dst` false, α 0).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            out,
            1,
            stride(n),
            false,
            a.data.as_ptr(),
            stride(a.col_stride),
            stride(a.row_stride),
            b.data.as_ptr(),
            stride(b.col_stride),
            stride(b.row_stride),
            0.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::bf16::tests::values;

    /// `a · b` for the four layouts of the operands (either may be a transposed view).
    fn products(m: usize, k: usize, n: usize) -> Vec<(String, Vec<f32>, Vec<f64>)> {
        let (a, b) = (values(m * k, 1), values(k * n, 2));
        let mut out = Vec::new();
        for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
            let (av, bv) = (MatRef::stored(&a, m, k, ta), MatRef::stored(&b, k, n, tb));
            let mut c = vec![f32::NAN; m * n];
            matmul(av, bv, &mut c);
            let r = crate::kernels::mat::reference(av, bv, |x| x);
            out.push((format!("{m}×{k}×{n} ta={ta} tb={tb}"), c, r));
        }
        out
    }

    #[test]
    fn products_match_the_f64_reference() {
        // small, odd, one-wide and above the threading threshold
        for (m, k, n) in [
            (1, 1, 1),
            (7, 3, 5),
            (70, 45, 37),
            (1, 300, 9),
            (257, 200, 300),
        ] {
            for (what, c, r) in products(m, k, n) {
                for (i, (&x, &y)) in c.iter().zip(&r).enumerate() {
                    // k terms of values in [-1, 1]: f32 rounding of each partial sum
                    let tol = k as f64 * 1e-6;
                    assert!(
                        (x as f64 - y).abs() <= tol,
                        "{what}: element {i} is {x}, the reference {y}"
                    );
                }
            }
        }
    }

    #[test]
    fn bias_is_added_to_every_row_and_empty_k_gives_the_bias() {
        let (a, b, bias) = (values(6 * 4, 1), values(4 * 3, 2), [1.0f32, -2.0, 0.5]);
        let (av, bv) = (MatRef::row_major(&a, 6, 4), MatRef::row_major(&b, 4, 3));
        let mut plain = vec![0f32; 18];
        matmul(av, bv, &mut plain);
        let with = matmul_bias(av, bv, &bias);
        assert_eq!(with.len(), 18);
        for (i, (&p, &w)) in plain.iter().zip(&with).enumerate() {
            assert_eq!(w, p + bias[i % 3], "element {i}");
        }
        assert_eq!(matmul_bias(av, bv, &[]), plain);
        let (e, none) = (MatRef::row_major(&[], 2, 0), MatRef::row_major(&[], 0, 3));
        assert_eq!(
            matmul_bias(e, none, &bias),
            [1.0, -2.0, 0.5, 1.0, -2.0, 0.5]
        );
        let mut zeros = vec![f32::NAN; 6];
        matmul(e, none, &mut zeros);
        assert_eq!(zeros, [0.0; 6]);
        assert!(matmul_bias(MatRef::row_major(&[], 0, 4), bv, &bias).is_empty());
    }

    #[test]
    fn results_are_bit_identical_across_thread_counts() {
        let (a, b) = (values(300 * 256, 5), values(256 * 320, 6));
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut c = vec![0f32; 300 * 320];
                matmul(
                    MatRef::row_major(&a, 300, 256),
                    MatRef::row_major(&b, 256, 320),
                    &mut c,
                );
                c
            })
        };
        let one = run(1);
        assert_eq!(one, run(2));
        assert_eq!(one, run(3));
        let mut serial = vec![0f32; 300 * 320];
        matmul_serial(
            MatRef::row_major(&a, 300, 256),
            MatRef::row_major(&b, 256, 320),
            &mut serial,
        );
        assert_eq!(one, serial);
    }
}

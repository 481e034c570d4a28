//! bf16 matrix products with f32 accumulation on x86-64: Intel AMX tiles (`tdpbf16ps`) where the CPU has
//! `amx_bf16`, AVX-512 BF16 (`vdpbf16ps`) where it has only that. The one place in the crate with `asm!`.
//!
//! [`matmul`] takes two f32 matrices as strided views (so a transposed operand costs nothing), rounds both
//! to bf16 (round to nearest even) while packing them into the tile layouts, multiplies with f32
//! accumulation and writes f32. Every output element is computed by the same sequence of instructions
//! whatever the thread count, so results are bit-identical across runs and pools.
//!
//! Layouts (all padded with zeros; K to 32, M and N to 32):
//! - A row-major with its rows padded to a multiple of 32 (a tile of it is 16 rows × 64 bytes at that stride);
//! - B in the VNNI pair layout, `[n-tile][k-tile][16 k-pairs][16 columns][2]`, which is what both `tdpbf16ps`
//!   and `vdpbf16ps` read: the pair `(B[2p][n], B[2p+1][n])` is one 32-bit lane.
//!
//! The AMX kernel keeps a 32 × 32 block of C in four tile registers (2 × 2 blocking); the AVX-512 kernel a
//! 8 × 32 block in sixteen zmm registers.

pub use super::mat::MatRef;
use rayon::prelude::*;
use std::sync::OnceLock;

/// A bf16 instruction set this module can run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Isa {
    /// Intel AMX tiles (`amx_tile`, `amx_bf16`): `tdpbf16ps`.
    Amx,
    /// AVX-512 BF16: `vdpbf16ps`.
    Avx512Bf16,
}

impl Isa {
    /// The name used in checkpoints and reports.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Amx => "amx-bf16",
            Isa::Avx512Bf16 => "avx512-bf16",
        }
    }

    /// The CPU feature (as `lscpu` prints it) this instruction set needs.
    pub fn cpu_feature(self) -> &'static str {
        match self {
            Isa::Amx => "amx_bf16 (with amx_tile, and Linux granting the tile state)",
            Isa::Avx512Bf16 => "avx512_bf16",
        }
    }
}

/// The fastest bf16 instruction set of this CPU, if any (detected once).
pub fn best() -> Option<Isa> {
    static BEST: OnceLock<Option<Isa>> = OnceLock::new();
    *BEST.get_or_init(|| {
        if supports(Isa::Amx) {
            Some(Isa::Amx)
        } else if supports(Isa::Avx512Bf16) {
            Some(Isa::Avx512Bf16)
        } else {
            None
        }
    })
}

/// Whether this CPU (and, for AMX, the OS) can run `isa`.
pub fn supports(isa: Isa) -> bool {
    static AMX: OnceLock<bool> = OnceLock::new();
    static AVX: OnceLock<bool> = OnceLock::new();
    match isa {
        Isa::Amx => *AMX.get_or_init(arch::amx_ready),
        Isa::Avx512Bf16 => *AVX.get_or_init(arch::avx512bf16_ready),
    }
}

/// f32 → bf16 bits, rounding to nearest even (NaN stays a quiet NaN).
#[inline(always)]
pub fn to_bf16(x: f32) -> u16 {
    let b = x.to_bits();
    let rounded = ((b + 0x7fff + ((b >> 16) & 1)) >> 16) as u16;
    let quiet = ((b >> 16) | 0x40) as u16;
    // a select rather than a branch, so that packing loops vectorise
    if (b & 0x7fff_ffff) > 0x7f80_0000 {
        quiet
    } else {
        rounded
    }
}

/// bf16 bits → f32 (exact).
#[inline(always)]
pub fn from_bf16(h: u16) -> f32 {
    f32::from_bits((h as u32) << 16)
}

/// u16 per packed tile (16 × 32 bf16 = 1 KiB).
const TILE: usize = 512;

/// u16 per packed row of A for `kt` k-tiles: one cache line more than the data, so that rows do not fall
/// at a power-of-two stride (which maps them all to a few L1 sets while a transposed A is scattered in).
const fn a_row(kt: usize) -> usize {
    kt * 32 + 32
}
/// Below this many multiply-adds a product runs on one thread (splitting costs more than it saves).
const MIN_TASK_MACS: usize = 1 << 22;

/// `out = bf16(a) · bf16(b)` with f32 accumulation; `out` is row-major `a.rows() × b.cols()`.
///
/// Panics if the shapes disagree or if the CPU cannot run `isa` (check [`supports`] first).
pub fn matmul(isa: Isa, a: MatRef, b: MatRef, out: &mut [f32]) {
    matmul_bias(isa, a, b, &[], out)
}

/// [`matmul`] plus a bias added to every row (`bias` holds `b.cols()` values, or none), in the same pass that
/// writes the output.
pub fn matmul_bias(isa: Isa, a: MatRef, b: MatRef, bias: &[f32], out: &mut [f32]) {
    assert_eq!(
        a.cols, b.rows,
        "matmul: {}×{} · {}×{}",
        a.rows, a.cols, b.rows, b.cols
    );
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(
        out.len(),
        m * n,
        "matmul: the output holds {} values for {m}×{n}",
        out.len()
    );
    assert!(
        supports(isa),
        "matmul: this CPU lacks {}",
        isa.cpu_feature()
    );
    assert!(
        bias.is_empty() || bias.len() == n,
        "matmul: a bias of {} values for {n} columns",
        bias.len()
    );
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        for row in out.chunks_exact_mut(n) {
            if bias.is_empty() {
                row.fill(0.0);
            } else {
                row.copy_from_slice(bias);
            }
        }
        return;
    }
    let kt = k.div_ceil(32);
    let mt = m.div_ceil(32) * 2;
    let nt = n.div_ceil(32) * 2;
    let mut scratch = Scratch::take();
    pack_a_into(a, mt, kt, &mut scratch.a);
    pack_b_into(b, nt, kt, &mut scratch.b);
    let (ap, bp) = (&scratch.a, &scratch.b);
    let blocks = m.div_ceil(32);
    let tasks = (m * n * k / MIN_TASK_MACS)
        .clamp(1, rayon::current_num_threads().max(1))
        .min(blocks);
    let per = blocks.div_ceil(tasks);
    let job = |(t, rows): (usize, &mut [f32])| {
        let block0 = t * per;
        let nblocks = rows.len().div_ceil(32 * n);
        arch::run(isa, ap, bp, kt, block0, nblocks, m, n, bias, rows);
    };
    if tasks == 1 {
        job((0, out));
    } else {
        out.par_chunks_mut(per * 32 * n).enumerate().for_each(job);
    }
}

/// A into row-major bf16 rows of `kt · 32` values, `mt · 16` rows (strips of 16 rows are packed in parallel).
/// The packing buffers of one thread, reused from call to call (fresh multi-megabyte buffers cost page faults
/// on every product); a nested call on the same thread gets its own.
#[derive(Default)]
struct Scratch {
    a: Vec<u16>,
    b: Vec<u16>,
}

thread_local! {
    static SCRATCH: std::cell::Cell<Option<Box<Scratch>>> = const { std::cell::Cell::new(None) };
}

impl Scratch {
    fn take() -> ScratchGuard {
        ScratchGuard(Some(SCRATCH.with(|s| s.take()).unwrap_or_default()))
    }
}

/// Gives the buffers back to the thread when dropped.
struct ScratchGuard(Option<Box<Scratch>>);

impl std::ops::Deref for ScratchGuard {
    type Target = Scratch;
    fn deref(&self) -> &Scratch {
        self.0.as_ref().expect("scratch present until drop")
    }
}

impl std::ops::DerefMut for ScratchGuard {
    fn deref_mut(&mut self) -> &mut Scratch {
        self.0.as_mut().expect("scratch present until drop")
    }
}

impl Drop for ScratchGuard {
    fn drop(&mut self) {
        let s = self.0.take();
        SCRATCH.with(|c| c.set(s));
    }
}

/// Sizes `buf` to `len` values, reusing its allocation; the packing loops then write every value (the data,
/// and zeros in the padding), so nothing is cleared twice.
fn sized(buf: &mut Vec<u16>, len: usize) {
    buf.resize(len, 0);
}

fn pack_a_into(a: MatRef, mt: usize, kt: usize, p: &mut Vec<u16>) {
    sized(p, mt * 16 * a_row(kt));
    // 16 tiles of rows per task: a transposed A is then read in runs of 256 contiguous values, while the
    // 256 destination rows of one 32-wide k block (16 KiB) stay in L1
    p.par_chunks_mut(256 * a_row(kt))
        .enumerate()
        .for_each(|(ti, rows)| arch::simd_a(a, ti * 256, rows));
}

#[inline(always)]
pub(crate) fn pack_a_strip(a: MatRef, r0: usize, strip: &mut [u16]) {
    let kp = a_row(a.cols.div_ceil(32));
    let rows = a.rows.saturating_sub(r0).min(strip.len() / kp);
    let k = a.cols;
    zero_a_padding(strip, rows, k, kp);
    if rows == 0 {
        return;
    }
    if a.col_stride == 1 {
        // rows contiguous in memory: one conversion per row
        for r in 0..rows {
            let base = (r0 + r) * a.row_stride;
            convert(&mut strip[r * kp..r * kp + k], &a.data[base..base + k]);
        }
    } else if a.row_stride == 1 {
        // columns contiguous (a transposed operand): read along each source row, write down the rows
        for kk in 0..k {
            let base = kk * a.col_stride + r0;
            for (r, &v) in a.data[base..base + rows].iter().enumerate() {
                strip[r * kp + kk] = to_bf16(v);
            }
        }
    } else {
        for r in 0..rows {
            for kk in 0..k {
                strip[r * kp + kk] = to_bf16(a.at(r0 + r, kk));
            }
        }
    }
}

/// Zeroes what the packing of a strip of A does not write: each row's tail past `k`, and the rows past `rows`.
#[inline(always)]
fn zero_a_padding(strip: &mut [u16], rows: usize, k: usize, kp: usize) {
    for (r, row) in strip.chunks_exact_mut(kp).enumerate() {
        if r < rows {
            row[k..].fill(0);
        } else {
            row.fill(0);
        }
    }
}

/// B into `[n-tile][k-tile][16 pairs][16][2]` bf16.
fn pack_b_into(b: MatRef, nt: usize, kt: usize, p: &mut Vec<u16>) {
    sized(p, nt * kt * TILE);
    p.par_chunks_mut(kt * TILE)
        .enumerate()
        .for_each(|(ti, strip)| arch::simd_b(b, ti * 16, strip));
}

#[inline(always)]
pub(crate) fn pack_b_strip(b: MatRef, n0: usize, strip: &mut [u16]) {
    let cols = b.cols.saturating_sub(n0).min(16);
    let k = b.rows;
    // tiles the loops below fill only in part start from zeros (full tiles are written whole)
    for (kb, tile) in strip.chunks_exact_mut(TILE).enumerate() {
        if cols < 16 || k < kb * 32 + 32 {
            tile.fill(0);
        }
    }
    if cols == 0 {
        return;
    }
    for (kb, tile) in strip.chunks_exact_mut(TILE).enumerate() {
        let k0 = kb * 32;
        let kk = (k - k0).min(32);
        if b.col_stride == 1 {
            // rows contiguous: interleave two consecutive rows into the pair layout
            for p in 0..kk.div_ceil(2) {
                let row = &mut tile[p * 32..p * 32 + 32];
                let base0 = (k0 + 2 * p) * b.row_stride + n0;
                let s0 = &b.data[base0..base0 + cols];
                if 2 * p + 1 < kk {
                    let base1 = base0 + b.row_stride;
                    let s1 = &b.data[base1..base1 + cols];
                    for ((d, &x), &y) in row.chunks_exact_mut(2).zip(s0).zip(s1) {
                        d[0] = to_bf16(x);
                        d[1] = to_bf16(y);
                    }
                } else {
                    for (d, &x) in row.chunks_exact_mut(2).zip(s0) {
                        d[0] = to_bf16(x);
                    }
                }
            }
        } else if b.row_stride == 1 {
            pack_b_tile_transposed(b, n0, k0, kk, cols, tile);
        } else {
            for kr in 0..kk {
                for c in 0..cols {
                    tile[(kr / 2) * 32 + c * 2 + kr % 2] = to_bf16(b.at(k0 + kr, n0 + c));
                }
            }
        }
    }
}

/// One k-block tile of a strip of a transposed B (columns contiguous): the `kk` consecutive k of each of the
/// first `cols` columns form that column's pairs. Writes only those values.
#[inline(always)]
pub(crate) fn pack_b_tile_transposed(
    b: MatRef,
    n0: usize,
    k0: usize,
    kk: usize,
    cols: usize,
    tile: &mut [u16],
) {
    for c in 0..cols {
        let base = (n0 + c) * b.col_stride + k0;
        for (kr, &v) in b.data[base..base + kk].iter().enumerate() {
            tile[(kr / 2) * 32 + c * 2 + kr % 2] = to_bf16(v);
        }
    }
}

#[inline(always)]
fn convert(dst: &mut [u16], src: &[f32]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = to_bf16(s);
    }
}

/// The same product in f64 on the bf16-rounded inputs (the reference the kernels are tested against).
pub fn reference(a: MatRef, b: MatRef) -> Vec<f64> {
    super::mat::reference(a, b, |x| from_bf16(to_bf16(x)))
}

#[cfg(target_arch = "x86_64")]
mod arch {
    use super::{Isa, MatRef, TILE, a_row};
    use std::arch::asm;
    use std::arch::x86_64::*;

    pub fn avx512bf16_ready() -> bool {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bf16")
    }

    fn has_avx512bw() -> bool {
        std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vl")
    }

    /// The packing loops, compiled for AVX-512 where the CPU has it (they are `#[inline(always)]`).
    pub fn simd_a(a: MatRef, r0: usize, strip: &mut [u16]) {
        #[target_feature(enable = "avx512f,avx512bw,avx512vl")]
        fn v4(a: MatRef, r0: usize, strip: &mut [u16]) {
            super::pack_a_strip(a, r0, strip)
        }
        if has_avx512bw() {
            if a.row_stride == 1 && a.col_stride != 1 {
                // SAFETY: the features were detected just above.
                unsafe { transpose_a(a, r0, strip) }
            } else {
                // SAFETY: the features were detected just above.
                unsafe { v4(a, r0, strip) }
            }
        } else {
            super::pack_a_strip(a, r0, strip)
        }
    }

    /// [`super::pack_a_strip`] for a transposed A (columns contiguous): 16 × 16 blocks transposed in
    /// registers, then rounded to bf16 exactly as [`super::to_bf16`] does; the ragged edges go the scalar way.
    ///
    /// # Safety
    /// The CPU must support AVX-512F and AVX-512BW.
    #[target_feature(enable = "avx512f,avx512bw,avx512vl")]
    unsafe fn transpose_a(a: MatRef, r0: usize, strip: &mut [u16]) {
        let kp = a_row(a.cols.div_ceil(32));
        let rows = a.rows.saturating_sub(r0).min(strip.len() / kp);
        let k = a.cols;
        super::zero_a_padding(strip, rows, k, kp);
        let (rf, kf) = (rows / 16 * 16, k / 16 * 16);
        for kb in (0..kf).step_by(16) {
            for rb in (0..rf).step_by(16) {
                let mut v = [_mm512_setzero_ps(); 16];
                for (i, vi) in v.iter_mut().enumerate() {
                    let base = (kb + i) * a.col_stride + r0 + rb;
                    let src = &a.data[base..base + 16];
                    // SAFETY: 16 f32 read from a slice of 16.
                    *vi = unsafe { _mm512_loadu_ps(src.as_ptr()) };
                }
                let w = transpose16(v);
                for (j, wj) in w.into_iter().enumerate() {
                    let at = (rb + j) * kp + kb;
                    let dst = &mut strip[at..at + 16];
                    // SAFETY: 16 u16 written into a slice of 16.
                    unsafe { _mm256_storeu_si256(dst.as_mut_ptr().cast(), round_bf16(wj)) };
                }
            }
        }
        // the ragged right (k ≥ kf) and bottom (r ≥ rf) edges
        for kk in 0..k {
            let r_from = if kk < kf { rf } else { 0 };
            for r in r_from..rows {
                strip[r * kp + kk] = super::to_bf16(a.at(r0 + r, kk));
            }
        }
    }

    /// Transposes 16 rows of 16 f32: `out[j][i] = v[i][j]`.
    #[inline(always)]
    fn transpose16(v: [__m512; 16]) -> [__m512; 16] {
        // SAFETY: (the whole body) register shuffles only; the caller has AVX-512F.
        unsafe {
            let mut t = [_mm512_setzero_ps(); 16];
            for i in 0..8 {
                t[2 * i] = _mm512_unpacklo_ps(v[2 * i], v[2 * i + 1]);
                t[2 * i + 1] = _mm512_unpackhi_ps(v[2 * i], v[2 * i + 1]);
            }
            // s[4i + e], 128-bit lane L = (v[4i][4L+e], v[4i+1][4L+e], v[4i+2][4L+e], v[4i+3][4L+e])
            let mut s = [_mm512_setzero_ps(); 16];
            for i in 0..4 {
                s[4 * i] = _mm512_shuffle_ps::<0x44>(t[4 * i], t[4 * i + 2]);
                s[4 * i + 1] = _mm512_shuffle_ps::<0xEE>(t[4 * i], t[4 * i + 2]);
                s[4 * i + 2] = _mm512_shuffle_ps::<0x44>(t[4 * i + 1], t[4 * i + 3]);
                s[4 * i + 3] = _mm512_shuffle_ps::<0xEE>(t[4 * i + 1], t[4 * i + 3]);
            }
            // out[4L + e] = (lane L of s[e], s[4+e], s[8+e], s[12+e])
            let mut out = [_mm512_setzero_ps(); 16];
            for e in 0..4 {
                let x0 = _mm512_shuffle_f32x4::<0x44>(s[e], s[4 + e]);
                let x1 = _mm512_shuffle_f32x4::<0xEE>(s[e], s[4 + e]);
                let x2 = _mm512_shuffle_f32x4::<0x44>(s[8 + e], s[12 + e]);
                let x3 = _mm512_shuffle_f32x4::<0xEE>(s[8 + e], s[12 + e]);
                out[e] = _mm512_shuffle_f32x4::<0x88>(x0, x2);
                out[4 + e] = _mm512_shuffle_f32x4::<0xDD>(x0, x2);
                out[8 + e] = _mm512_shuffle_f32x4::<0x88>(x1, x3);
                out[12 + e] = _mm512_shuffle_f32x4::<0xDD>(x1, x3);
            }
            out
        }
    }

    /// 16 f32 → 16 bf16, bit for bit what [`super::to_bf16`] gives.
    #[inline(always)]
    fn round_bf16(x: __m512) -> __m256i {
        // SAFETY: register arithmetic only; the caller has AVX-512F.
        unsafe { _mm512_cvtepi32_epi16(round_lanes(x)) }
    }

    /// [`round_bf16`] with each bf16 left in the low half of its 32-bit lane (the high half zero).
    #[inline(always)]
    fn round_lanes(x: __m512) -> __m512i {
        // SAFETY: (the whole body) register arithmetic only; the caller has AVX-512F.
        unsafe {
            let b = _mm512_castps_si512(x);
            let hi = _mm512_srli_epi32::<16>(b);
            let lsb = _mm512_and_si512(hi, _mm512_set1_epi32(1));
            let rounded = _mm512_srli_epi32::<16>(_mm512_add_epi32(
                _mm512_add_epi32(b, _mm512_set1_epi32(0x7fff)),
                lsb,
            ));
            let abs = _mm512_and_si512(b, _mm512_set1_epi32(0x7fff_ffff));
            let nan = _mm512_cmpgt_epu32_mask(abs, _mm512_set1_epi32(0x7f80_0000));
            let quiet = _mm512_or_si512(hi, _mm512_set1_epi32(0x40));
            _mm512_and_si512(
                _mm512_mask_blend_epi32(nan, rounded, quiet),
                _mm512_set1_epi32(0xffff),
            )
        }
    }

    /// See [`simd_a`].
    pub fn simd_b(b: MatRef, n0: usize, strip: &mut [u16]) {
        #[target_feature(enable = "avx512f,avx512bw,avx512vl")]
        fn v4(b: MatRef, n0: usize, strip: &mut [u16]) {
            super::pack_b_strip(b, n0, strip)
        }
        if has_avx512bw() {
            if b.col_stride == 1 && n0 + 16 <= b.cols {
                // SAFETY: the features were detected just above.
                unsafe { interleave_b(b, n0, strip) }
            } else if b.row_stride == 1 && b.col_stride != 1 && n0 + 16 <= b.cols {
                // SAFETY: the features were detected just above.
                unsafe { transpose_b(b, n0, strip) }
            } else {
                // SAFETY: the features were detected just above.
                unsafe { v4(b, n0, strip) }
            }
        } else {
            super::pack_b_strip(b, n0, strip)
        }
    }

    /// [`super::pack_b_strip`] for a full 16-column strip of a row-contiguous B: each pair row of the VNNI
    /// layout is the bf16 of row 2p in the low halves of 16 lanes and of row 2p + 1 in the high halves.
    ///
    /// # Safety
    /// The CPU must support AVX-512F and AVX-512BW.
    #[target_feature(enable = "avx512f,avx512bw,avx512vl")]
    unsafe fn interleave_b(b: MatRef, n0: usize, strip: &mut [u16]) {
        let k = b.rows;
        let load = |row: usize| {
            let base = row * b.row_stride + n0;
            let src = &b.data[base..base + 16];
            // SAFETY: 16 f32 read from a slice of 16.
            unsafe { _mm512_loadu_ps(src.as_ptr()) }
        };
        for (kb, tile) in strip.chunks_exact_mut(TILE).enumerate() {
            let k0 = kb * 32;
            if k < k0 + 32 {
                tile.fill(0); // the pairs past k stay zero
            }
            for p in 0..(k - k0.min(k)).min(32).div_ceil(2) {
                let r = k0 + 2 * p;
                let lo = round_lanes(load(r));
                let hi = if r + 1 < k {
                    round_lanes(load(r + 1))
                } else {
                    _mm512_setzero_si512()
                };
                let pair = _mm512_or_si512(lo, _mm512_slli_epi32::<16>(hi));
                let dst = &mut tile[p * 32..p * 32 + 32];
                // SAFETY: 64 bytes written into a slice of 32 u16.
                unsafe { _mm512_storeu_si512(dst.as_mut_ptr().cast(), pair) };
            }
        }
    }

    /// [`super::pack_b_strip`] for a full 16-column strip of a transposed B (columns contiguous, as Wᵀ in
    /// dx = dy·Wᵀ): the 32 k-values of one column are consecutive, so rounding them to bf16 in order gives
    /// that column's 16 k-pairs as 16 32-bit lanes; a 16 × 16 transpose of those lanes gives the tile's rows.
    /// A last block of fewer than 32 k goes the scalar way.
    ///
    /// # Safety
    /// The CPU must support AVX-512F and AVX-512BW.
    #[target_feature(enable = "avx512f,avx512bw,avx512vl")]
    unsafe fn transpose_b(b: MatRef, n0: usize, strip: &mut [u16]) {
        let k = b.rows;
        for (kb, tile) in strip.chunks_exact_mut(TILE).enumerate() {
            let k0 = kb * 32;
            if k0 + 32 > k {
                tile.fill(0);
                super::pack_b_tile_transposed(b, n0, k0, k - k0.min(k), 16, tile);
                continue;
            }
            let mut v = [_mm512_setzero_ps(); 16];
            for (c, vc) in v.iter_mut().enumerate() {
                let base = (n0 + c) * b.col_stride + k0;
                let src = &b.data[base..base + 32];
                // SAFETY: 2 × 16 f32 read from a slice of 32.
                let (lo, hi) = unsafe {
                    (
                        _mm512_loadu_ps(src.as_ptr()),
                        _mm512_loadu_ps(src.as_ptr().add(16)),
                    )
                };
                let pairs =
                    _mm512_inserti64x4::<1>(_mm512_castsi256_si512(round_bf16(lo)), round_bf16(hi));
                *vc = _mm512_castsi512_ps(pairs);
            }
            for (p, row) in transpose16(v).into_iter().enumerate() {
                let dst = &mut tile[p * 32..p * 32 + 32];
                // SAFETY: 64 bytes written into a slice of 32 u16.
                unsafe { _mm512_storeu_si512(dst.as_mut_ptr().cast(), _mm512_castps_si512(row)) };
            }
        }
    }

    /// CPUID.(7,0):EDX bit 22 (AMX-BF16) and bit 24 (AMX-TILE), and Linux's permission to use the tile data
    /// state (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`, granted to the whole process).
    pub fn amx_ready() -> bool {
        #[allow(unused_unsafe)]
        // SAFETY: CPUID leaf 7 exists on every x86-64 CPU that reports max leaf ≥ 7, checked first.
        let (max_leaf, edx) = unsafe { (__cpuid(0).eax, __cpuid_count(7, 0).edx) };
        if max_leaf < 7 || (edx >> 22) & 1 == 0 || (edx >> 24) & 1 == 0 {
            return false;
        }
        request_tile_permission()
    }

    #[cfg(target_os = "linux")]
    fn request_tile_permission() -> bool {
        const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
        const XFEATURE_XTILEDATA: libc::c_long = 18;
        // SAFETY: a plain syscall with integer arguments; it only changes this process's permissions.
        unsafe {
            libc::syscall(
                libc::SYS_arch_prctl,
                ARCH_REQ_XCOMP_PERM,
                XFEATURE_XTILEDATA,
            ) == 0
        }
    }

    #[cfg(not(target_os = "linux"))]
    fn request_tile_permission() -> bool {
        false
    }

    /// Computes `nblocks` 32-row blocks of C starting at block `block0` into `out` (those rows, row-major).
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        isa: Isa,
        ap: &[u16],
        bp: &[u16],
        kt: usize,
        block0: usize,
        nblocks: usize,
        m: usize,
        n: usize,
        bias: &[f32],
        out: &mut [f32],
    ) {
        assert!(super::supports(isa));
        assert!(bias.is_empty() || bias.len() == n);
        assert!(ap.len() >= (block0 + nblocks) * 32 * a_row(kt));
        assert_eq!(bp.len(), n.div_ceil(32) * 2 * kt * TILE);
        assert!(out.len() <= nblocks * 32 * n);
        // SAFETY: the CPU supports `isa` (asserted), and the packed buffers hold every tile the kernels read
        // (asserted above: 2 m-tiles per block, 2 n-tiles per 32 columns, `kt` k-tiles each).
        unsafe {
            match isa {
                Isa::Amx => amx(ap, bp, kt, block0, nblocks, m, n, bias, out),
                Isa::Avx512Bf16 => avx512(ap, bp, kt, block0, nblocks, m, n, bias, out),
            }
        }
    }

    /// The tile configuration: palette 1; tmm0–3 C (16 rows × 64 bytes), tmm4–5 A, tmm6–7 B.
    #[repr(C, align(64))]
    struct TileConfig {
        palette: u8,
        start_row: u8,
        reserved: [u8; 14],
        colsb: [u16; 16],
        rows: [u8; 16],
    }

    const CONFIG: TileConfig = TileConfig {
        palette: 1,
        start_row: 0,
        reserved: [0; 14],
        colsb: [64, 64, 64, 64, 64, 64, 64, 64, 0, 0, 0, 0, 0, 0, 0, 0],
        rows: [16, 16, 16, 16, 16, 16, 16, 16, 0, 0, 0, 0, 0, 0, 0, 0],
    };

    /// Copies the valid part (`rows` × `cols`) of a 32 × 32 block held in `buf` into `out` at `(r0, c0)`,
    /// adding `bias[c0..]` when there is one.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn copy_block(
        buf: &[f32; 1024],
        bias: &[f32],
        out: &mut [f32],
        n: usize,
        r0: usize,
        c0: usize,
        rows: usize,
        cols: usize,
    ) {
        for r in 0..rows {
            let dst = &mut out[(r0 + r) * n + c0..(r0 + r) * n + c0 + cols];
            let src = &buf[r * 32..r * 32 + cols];
            if bias.is_empty() {
                dst.copy_from_slice(src);
            } else {
                for ((d, &v), &c) in dst.iter_mut().zip(src).zip(&bias[c0..c0 + cols]) {
                    *d = v + c;
                }
            }
        }
    }

    /// # Safety
    /// The CPU must support AMX-BF16 with the tile permission granted; the buffers as checked by [`run`].
    #[allow(clippy::too_many_arguments)]
    unsafe fn amx(
        ap: &[u16],
        bp: &[u16],
        kt: usize,
        block0: usize,
        nblocks: usize,
        m: usize,
        n: usize,
        bias: &[f32],
        out: &mut [f32],
    ) {
        let stride = 64usize;
        let mut buf = [0f32; 1024];
        // SAFETY: (whole body) the tile instructions read only whole tiles inside `ap`/`bp` (see `run`) and
        // write only into `buf`; the configuration is loaded before the first tile instruction and released
        // after the last.
        unsafe {
            asm!("ldtilecfg [{}]", in(reg) &CONFIG, options(nostack, readonly));
            for blk in 0..nblocks {
                let gr = (block0 + blk) * 32; // first row of C in this block
                if gr >= m {
                    break;
                }
                let a0 = ap.as_ptr().add((block0 + blk) * 32 * a_row(kt));
                let a1 = a0.add(16 * a_row(kt));
                let a_stride = a_row(kt) * 2; // bytes per packed row of A
                for nb in 0..n.div_ceil(32) {
                    let b0 = bp.as_ptr().add(nb * 2 * kt * TILE);
                    let b1 = b0.add(kt * TILE);
                    asm!(
                        "tilezero tmm0",
                        "tilezero tmm1",
                        "tilezero tmm2",
                        "tilezero tmm3",
                        options(nostack, nomem)
                    );
                    for kb in 0..kt {
                        let (oa, o) = (kb * 32, kb * TILE);
                        asm!(
                            "tileloadd tmm4, [{a0} + {sa}*1]",
                            "tileloadd tmm6, [{b0} + {s}*1]",
                            "tdpbf16ps tmm0, tmm4, tmm6",
                            "tileloadd tmm7, [{b1} + {s}*1]",
                            "tdpbf16ps tmm1, tmm4, tmm7",
                            "tileloadd tmm5, [{a1} + {sa}*1]",
                            "tdpbf16ps tmm2, tmm5, tmm6",
                            "tdpbf16ps tmm3, tmm5, tmm7",
                            a0 = in(reg) a0.add(oa),
                            a1 = in(reg) a1.add(oa),
                            sa = in(reg) a_stride,
                            b0 = in(reg) b0.add(o),
                            b1 = in(reg) b1.add(o),
                            s = in(reg) stride,
                            options(nostack, readonly)
                        );
                    }
                    let c = buf.as_mut_ptr();
                    asm!(
                        "tilestored [{c0} + {s}*1], tmm0",
                        "tilestored [{c1} + {s}*1], tmm1",
                        "tilestored [{c2} + {s}*1], tmm2",
                        "tilestored [{c3} + {s}*1], tmm3",
                        c0 = in(reg) c,
                        c1 = in(reg) c.add(16),
                        c2 = in(reg) c.add(16 * 32),
                        c3 = in(reg) c.add(16 * 32 + 16),
                        s = in(reg) 128usize,
                        options(nostack)
                    );
                    let c0 = nb * 32;
                    copy_block(
                        &buf,
                        bias,
                        out,
                        n,
                        blk * 32,
                        c0,
                        (m - gr).min(32),
                        (n - c0).min(32),
                    );
                }
            }
            asm!("tilerelease", options(nostack, nomem));
        }
    }

    /// # Safety
    /// The CPU must support AVX-512F and AVX-512 BF16; the buffers as checked by [`run`].
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f,avx512bf16")]
    unsafe fn avx512(
        ap: &[u16],
        bp: &[u16],
        kt: usize,
        block0: usize,
        nblocks: usize,
        m: usize,
        n: usize,
        bias: &[f32],
        out: &mut [f32],
    ) {
        let mut buf = [0f32; 1024];
        for blk in 0..nblocks {
            let gr = (block0 + blk) * 32;
            if gr >= m {
                break;
            }
            for nb in 0..n.div_ceil(32) {
                let b0 = &bp[nb * 2 * kt * TILE..(nb * 2 + 1) * kt * TILE];
                let b1 = &bp[(nb * 2 + 1) * kt * TILE..(nb * 2 + 2) * kt * TILE];
                // four strips of 8 rows: two per 16-row A tile
                for strip in 0..4 {
                    let tile = (block0 + blk) * 2 + strip / 2;
                    let a = &ap[tile * 16 * a_row(kt)..(tile + 1) * 16 * a_row(kt)];
                    let r0 = (strip % 2) * 8;
                    let mut acc = [_mm512_setzero_ps(); 16];
                    let (pa, pb0, pb1) = (a.as_ptr(), b0.as_ptr(), b1.as_ptr());
                    let kp = a_row(kt);
                    for kb in 0..kt {
                        let o = kb * TILE;
                        for p in 0..16 {
                            // SAFETY: every read stays inside the strips sliced above: 64 bytes of B at
                            // `o + p * 32`, and 4 bytes of A at `row * kp + kb * 32 + p * 2` with row < 16.
                            unsafe {
                                let v0: __m512bh = std::mem::transmute(_mm512_loadu_si512(
                                    pb0.add(o + p * 32).cast(),
                                ));
                                let v1: __m512bh = std::mem::transmute(_mm512_loadu_si512(
                                    pb1.add(o + p * 32).cast(),
                                ));
                                for r in 0..8 {
                                    let pair = pa
                                        .add((r0 + r) * kp + kb * 32 + p * 2)
                                        .cast::<i32>()
                                        .read_unaligned();
                                    let av: __m512bh = std::mem::transmute(_mm512_set1_epi32(pair));
                                    acc[r * 2] = _mm512_dpbf16_ps(acc[r * 2], av, v0);
                                    acc[r * 2 + 1] = _mm512_dpbf16_ps(acc[r * 2 + 1], av, v1);
                                }
                            }
                        }
                    }
                    for r in 0..8 {
                        let row = (strip * 8 + r) * 32;
                        // SAFETY: 16 f32 at `row` and `row + 16`, inside the 1024-value buffer.
                        unsafe {
                            _mm512_storeu_ps(buf.as_mut_ptr().add(row), acc[r * 2]);
                            _mm512_storeu_ps(buf.as_mut_ptr().add(row + 16), acc[r * 2 + 1]);
                        }
                    }
                }
                let c0 = nb * 32;
                copy_block(
                    &buf,
                    bias,
                    out,
                    n,
                    blk * 32,
                    c0,
                    (m - gr).min(32),
                    (n - c0).min(32),
                );
            }
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
mod arch {
    use super::Isa;

    pub fn avx512bf16_ready() -> bool {
        false
    }

    pub fn amx_ready() -> bool {
        false
    }

    pub fn simd_a(a: super::MatRef, r0: usize, strip: &mut [u16]) {
        super::pack_a_strip(a, r0, strip)
    }

    pub fn simd_b(b: super::MatRef, n0: usize, strip: &mut [u16]) {
        super::pack_b_strip(b, n0, strip)
    }

    #[allow(clippy::too_many_arguments)]
    pub fn run(
        _: Isa,
        _: &[u16],
        _: &[u16],
        _: usize,
        _: usize,
        _: usize,
        _: usize,
        _: usize,
        _: &[f32],
        _: &mut [f32],
    ) {
        unreachable!("bf16 kernels exist only on x86-64 (supports() is false elsewhere)")
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// `n` reproducible values in [−1, 1).
    pub(crate) fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// Runs `f` for each bf16 instruction set this CPU has, and says SKIP for the others.
    pub(crate) fn each_isa(f: impl Fn(Isa)) {
        for isa in [Isa::Amx, Isa::Avx512Bf16] {
            if supports(isa) {
                f(isa);
            } else {
                crate::kernels::skip_or_require(isa.name(), isa.cpu_feature());
            }
        }
    }

    /// The three products of a dense layer (y = x·W, dx = dy·Wᵀ, dW = xᵀ·dy) on shapes that are not multiples
    /// of the tiles, against f64 on the bf16-rounded inputs: only the f32 accumulation may differ.
    #[test]
    fn kernels_match_the_f64_reference() {
        each_isa(|isa| {
            for &(m, k, n) in &[
                (1, 1, 1),
                (37, 61, 45),
                (70, 33, 17),
                (100, 300, 129),
                (64, 64, 64),
                (3, 700, 5),
            ] {
                let a = values(m * k, 1);
                let b = values(k * n, 2);
                let cases = [
                    (
                        "x·W",
                        MatRef::row_major(&a, m, k),
                        MatRef::row_major(&b, k, n),
                    ),
                    (
                        "dy·Wᵀ",
                        MatRef::row_major(&a, m, k),
                        MatRef::row_major(&b, n, k).t(),
                    ),
                    (
                        "xᵀ·dy",
                        MatRef::row_major(&a, k, m).t(),
                        MatRef::row_major(&b, k, n),
                    ),
                ];
                for (what, x, y) in cases {
                    let mut out = vec![f32::NAN; m * n];
                    matmul(isa, x, y, &mut out);
                    let r = reference(x, y);
                    for (i, (&o, &r)) in out.iter().zip(&r).enumerate() {
                        let tol = 1e-6 * (k as f64).sqrt().max(1.0) * 4.0;
                        assert!(
                            (o as f64 - r).abs() <= tol,
                            "{} {what} {m}×{k}×{n}: element {i} is {o}, the reference {r}",
                            isa.name()
                        );
                    }
                }
            }
        });
    }

    #[test]
    fn bias_is_added_to_every_row() {
        each_isa(|isa| {
            let (m, k, n) = (45, 70, 37);
            let (a, b, c) = (values(m * k, 1), values(k * n, 2), values(n, 3));
            let (x, y) = (MatRef::row_major(&a, m, k), MatRef::row_major(&b, k, n));
            let mut plain = vec![0f32; m * n];
            matmul(isa, x, y, &mut plain);
            let mut biased = vec![0f32; m * n];
            matmul_bias(isa, x, y, &c, &mut biased);
            for (i, (p, q)) in plain.iter().zip(&biased).enumerate() {
                assert_eq!(p + c[i % n], *q, "{} element {i}", isa.name());
            }
        });
    }

    #[test]
    fn results_are_bit_identical_across_runs_and_thread_counts() {
        each_isa(|isa| {
            let (m, k, n) = (2048, 256, 96);
            let (a, b) = (values(m * k, 5), values(k * n, 6));
            let run = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let mut out = vec![0f32; m * n];
                pool.install(|| {
                    matmul(
                        isa,
                        MatRef::row_major(&a, m, k),
                        MatRef::row_major(&b, k, n),
                        &mut out,
                    )
                });
                out
            };
            let one = run(1);
            assert_eq!(one, run(1), "{}: run to run", isa.name());
            assert_eq!(one, run(2), "{}: 1 vs 2 threads", isa.name());
            assert_eq!(one, run(3), "{}: 1 vs 3 threads", isa.name());
        });
    }

    /// The vectorised packing paths (transposed A, interleaved B) give the scalar packing's bits, NaN,
    /// infinities and rounding ties included.
    #[test]
    fn simd_packing_equals_the_scalar_packing() {
        let (m, k) = (70, 45);
        let mut v = values(m * k, 9);
        v[3] = f32::NAN;
        v[17] = f32::INFINITY;
        v[40] = -f32::INFINITY;
        v[41] = 1.0 + 2f32.powi(-8);
        v[42] = 1.0 + 3.0 * 2f32.powi(-8);
        let kt = k.div_ceil(32);
        for (what, a) in [
            ("A", MatRef::row_major(&v, m, k)),
            ("Aᵀ", MatRef::row_major(&v, k, m).t()),
        ] {
            let kt = a.cols.div_ceil(32);
            let (mut fast, mut plain) = (vec![0u16; 256 * a_row(kt)], vec![0u16; 256 * a_row(kt)]);
            arch::simd_a(a, 0, &mut fast);
            pack_a_strip(a, 0, &mut plain);
            assert_eq!(fast, plain, "{what}");
        }
        for (what, b) in [
            ("B", MatRef::row_major(&v, k, m)),
            ("Bᵀ", MatRef::row_major(&v, m, k).t()),
        ] {
            // strips 0 (the NaN and the ties), 16 and 48 are full, 64 is ragged; the last k block is partial
            for n0 in [0, 16, 48, 64] {
                let (mut fast, mut plain) = (vec![7u16; kt * TILE], vec![9u16; kt * TILE]);
                arch::simd_b(b, n0, &mut fast);
                pack_b_strip(b, n0, &mut plain);
                assert_eq!(fast, plain, "{what}, strip at column {n0}");
            }
        }
        // whole k blocks only (k a multiple of 32)
        let w = values(64 * 40, 4);
        let bt = MatRef::row_major(&w, 40, 64).t();
        let (mut fast, mut plain) = (vec![7u16; 2 * TILE], vec![9u16; 2 * TILE]);
        arch::simd_b(bt, 16, &mut fast);
        pack_b_strip(bt, 16, &mut plain);
        assert_eq!(fast, plain, "Bᵀ with k = 64");
    }

    #[test]
    fn rounding_is_to_nearest_even() {
        assert_eq!(to_bf16(1.0), 0x3f80);
        // 1 + 2^-8 lies halfway between 1 and 1 + 2^-7: ties go to the even mantissa (1.0)
        assert_eq!(to_bf16(1.0 + 2f32.powi(-8)), 0x3f80);
        // 1 + 3·2^-8 lies halfway between 1 + 2^-7 (odd) and 1 + 2^-6: rounds up to even
        assert_eq!(to_bf16(1.0 + 3.0 * 2f32.powi(-8)), 0x3f82);
        assert_eq!(to_bf16(1.0 + 2f32.powi(-8) + 2f32.powi(-20)), 0x3f81);
        assert_eq!(to_bf16(f32::INFINITY), 0x7f80);
        assert_eq!(to_bf16(f32::MAX), 0x7f80, "overflows to infinity");
        assert!(from_bf16(to_bf16(f32::NAN)).is_nan());
        assert_eq!(from_bf16(to_bf16(-2.5)), -2.5);
    }

    #[test]
    fn views_check_their_bounds() {
        let v = vec![0f32; 6];
        let r = std::panic::catch_unwind(|| MatRef::new(&v, 2, 4, 4, 1));
        assert!(r.is_err(), "a 2×4 view of 6 values must be refused");
        let t = MatRef::row_major(&v, 2, 3).t();
        assert_eq!((t.rows(), t.cols()), (3, 2));
    }
}

//! All dot products between the rows of two row-major matrices,
//! `C = A B^T` with `C[i, j] = Σ_p A[i, p] B[j, p]`, for long rows and few
//! of them: a convolution's weight gradient `dW = dY P(X)^T`, whose rows
//! run along the batch's pixels (tens of thousands) while `C` is only
//! `[C_out, C_in kh kw]`.
//!
//! A general GEMM handles this shape badly (its inner dimension is the
//! long one, and it packs both operands first). Here each 4 x 4 tile of `C`
//! keeps 16 vector accumulators along `p` in registers while it streams
//! through a cache-sized chunk of the 4 + 4 rows (blocks of 32 x 16
//! entries share each chunk); the lanes are summed once at the end, in
//! f64. On x86-64 the f32 kernel is compiled for AVX-512 (one 16-lane
//! register per accumulator) or, without it, for AVX2 (each accumulator
//! two 8-lane halves, a 2 x 4 quarter of the tile at a time, so the
//! accumulators and operands fit AVX2's 16 registers), with fused
//! multiply-adds, chosen at run time; both give the same sums, lane for
//! lane. Elsewhere the same code runs with separate multiplies and adds.
//! Parallel over blocks of `C`: every entry is summed in the same order
//! whatever the number of threads.
//!
//! `tests` compares it with the plain double loop in f64 and f32.

use rayon::prelude::*;

use super::host_conv::Real;

/// Vector lanes of the accumulators.
const LANES: usize = 16;
/// Rows of `A` and of `B` per tile (16 vector accumulators).
const TILE: usize = 4;
/// Rows of `A` per work item's block of `C`.
const BLOCK_ROWS: usize = 32;
/// Rows of `B` per work item's block of `C` (32 x 16 entries: small
/// enough that even a short `C` splits over the threads).
const BLOCK_COLS: usize = 16;
/// The instruction set a kernel is compiled for.
const PORTABLE: u8 = 0;
const AVX2: u8 = 1;
const AVX512: u8 = 2;

/// Pixels per streamed chunk: a block's 48 rows over 512 f32 values fill
/// 96 KiB (L2); the accumulators stay in registers through each chunk.
const CHUNK: usize = 512;

/// `C = A B^T`: `a` is `[m, n]`, `b` is `[k, n]`, both row-major; returns
/// `[m, k]` row-major.
///
/// # Panics
/// If a length does not match its shape.
pub(crate) fn row_dots<T: Real>(a: &[T], m: usize, b: &[T], k: usize, n: usize) -> Vec<T> {
    assert_eq!(a.len(), m * n, "row_dots: a is not [{m}, {n}]");
    assert_eq!(b.len(), k * n, "row_dots: b is not [{k}, {n}]");
    let mut c = vec![T::ZERO; m * k];
    if m == 0 || k == 0 {
        return c;
    }
    let (mb, kb) = (m.div_ceil(BLOCK_ROWS), k.div_ceil(BLOCK_COLS));
    // One block of C per work item, each entry summed in the same order
    // whatever the block or thread it falls in.
    let blocks: Vec<Vec<f64>> = (0..mb * kb)
        .into_par_iter()
        .map(|t| {
            let (bi, bj) = (t / kb, t % kb);
            block_dots(
                a,
                bi * BLOCK_ROWS..m.min((bi + 1) * BLOCK_ROWS),
                b,
                bj * BLOCK_COLS..k.min((bj + 1) * BLOCK_COLS),
                n,
            )
        })
        .collect();
    for (t, block) in blocks.iter().enumerate() {
        let (bi, bj) = (t / kb, t % kb);
        let (rows, cols) = (
            bi * BLOCK_ROWS..m.min((bi + 1) * BLOCK_ROWS),
            bj * BLOCK_COLS..k.min((bj + 1) * BLOCK_COLS),
        );
        let width = cols.len();
        for (di, i) in rows.enumerate() {
            for (dj, j) in cols.clone().enumerate() {
                c[i * k + j] = T::from_f64(block[di * width + dj]);
            }
        }
    }
    c
}

/// The block of `A B^T` at rows `rows` of `A` and `cols` of `B`, row-major
/// `[rows.len(), cols.len()]`, in f64.
fn block_dots<T: Real>(
    a: &[T],
    rows: std::ops::Range<usize>,
    b: &[T],
    cols: std::ops::Range<usize>,
    n: usize,
) -> Vec<f64> {
    #[cfg(target_arch = "x86_64")]
    if T::IS_F32
        && std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("fma")
    {
        // SAFETY: the CPU has the features the function is compiled for.
        #[allow(unsafe_code)]
        return unsafe { block_dots_avx512(a, rows, b, cols, n) };
    }
    #[cfg(target_arch = "x86_64")]
    if T::IS_F32
        && std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("fma")
    {
        // SAFETY: the CPU has the features the function is compiled for.
        #[allow(unsafe_code)]
        return unsafe { block_dots_avx2(a, rows, b, cols, n) };
    }
    block_dots_body::<T, PORTABLE>(a, rows, b, cols, n)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn block_dots_avx2<T: Real>(
    a: &[T],
    rows: std::ops::Range<usize>,
    b: &[T],
    cols: std::ops::Range<usize>,
    n: usize,
) -> Vec<f64> {
    block_dots_body::<T, AVX2>(a, rows, b, cols, n)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
fn block_dots_avx512<T: Real>(
    a: &[T],
    rows: std::ops::Range<usize>,
    b: &[T],
    cols: std::ops::Range<usize>,
    n: usize,
) -> Vec<f64> {
    block_dots_body::<T, AVX512>(a, rows, b, cols, n)
}

/// Rows `first..first + TILE` of `[_, n]` `data` over `range`, zeros for
/// rows at or past `end`.
#[inline(always)]
fn tile_rows<'a, T>(
    data: &'a [T],
    zeros: &'a [T],
    first: usize,
    end: usize,
    n: usize,
    range: &std::ops::Range<usize>,
) -> [&'a [T]; TILE] {
    std::array::from_fn(|d| {
        let r = first + d;
        if r < end {
            &data[r * n + range.start..r * n + range.end]
        } else {
            &zeros[..range.len()]
        }
    })
}

type Accumulators<T> = [[[T; LANES]; TILE]; TILE];

/// `acc[i][j] += ra[i][p] rb[j][p]` lane-wise over the first `body`
/// values (a multiple of [`LANES`]).
#[inline(always)]
fn tile_update<T: Real, const ISA: u8>(
    acc: &mut Accumulators<T>,
    ra: &[&[T]; TILE],
    rb: &[&[T]; TILE],
    body: usize,
) {
    #[cfg(target_arch = "x86_64")]
    if ISA != PORTABLE {
        if let (Some(a0), Some(a1), Some(a2), Some(a3), Some(b0), Some(b1), Some(b2), Some(b3)) = (
            T::f32_slice(ra[0]),
            T::f32_slice(ra[1]),
            T::f32_slice(ra[2]),
            T::f32_slice(ra[3]),
            T::f32_slice(rb[0]),
            T::f32_slice(rb[1]),
            T::f32_slice(rb[2]),
            T::f32_slice(rb[3]),
        ) {
            let acc32 = T::f32_tile(acc).expect("an f32 tile for f32 rows");
            // SAFETY: AVX512 (AVX2) is only instantiated inside functions
            // compiled for AVX-512 (AVX2) and FMA, called after checking
            // the CPU has them.
            #[allow(unsafe_code)]
            unsafe {
                if ISA == AVX512 {
                    avx512::tile_update(acc32, [a0, a1, a2, a3], [b0, b1, b2, b3], body);
                } else {
                    avx2::tile_update(acc32, [a0, a1, a2, a3], [b0, b1, b2, b3], body);
                }
            };
            return;
        }
    }
    let mut tile = *acc;
    let mut p = 0;
    while p < body {
        for (acc_i, ra_i) in tile.iter_mut().zip(ra) {
            for (acc_ij, rb_j) in acc_i.iter_mut().zip(rb) {
                for l in 0..LANES {
                    acc_ij[l] = acc_ij[l].madd::<false>(ra_i[p + l], rb_j[p + l]);
                }
            }
        }
        p += LANES;
    }
    *acc = tile;
}

/// Vector loads and stores at any address for the x86-64 kernels.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod unaligned {
    use super::{LANES, TILE};

    /// A vector at any address: dereferencing a pointer to it is one
    /// unaligned load or store, without the debug builds' run-time checks
    /// of `_mm512_loadu_ps` and its kin (which go through a stack copy).
    #[repr(C, packed)]
    #[derive(Clone, Copy)]
    struct Unaligned<V: Copy>(V);

    /// The vector `V` of f32 at `p`.
    ///
    /// # Safety
    /// `p` must be valid for reads of `size_of::<V>()` bytes.
    #[inline(always)]
    pub(super) unsafe fn load<V: Copy>(p: *const f32) -> V {
        // SAFETY: the caller's contract; `Unaligned` has alignment 1.
        unsafe { (*p.cast::<Unaligned<V>>()).0 }
    }

    /// Writes the vector `v` to `p`.
    ///
    /// # Safety
    /// `p` must be valid for writes of `size_of::<V>()` bytes.
    #[inline(always)]
    pub(super) unsafe fn store<V: Copy>(p: *mut f32, v: V) {
        // SAFETY: the caller's contract; `Unaligned` has alignment 1.
        unsafe { *p.cast::<Unaligned<V>>() = Unaligned(v) };
    }

    /// The kernels' precondition: `body` whole 16-value steps in every row.
    pub(super) fn check_tile(ra: &[&[f32]; TILE], rb: &[&[f32]; TILE], body: usize) {
        assert!(body % LANES == 0, "tile_update: body of whole vectors");
        for r in ra.iter().chain(rb) {
            assert!(r.len() >= body, "tile_update: rows shorter than the body");
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx512 {
    use std::arch::x86_64::{__m512, _mm512_fmadd_ps};

    use super::unaligned::{check_tile, load, store};
    use super::{LANES, TILE};

    /// [`super::tile_update`] for f32 with 16 zmm accumulators.
    ///
    /// # Safety
    /// The CPU must have AVX-512F and FMA.
    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn tile_update(
        acc: &mut [[[f32; LANES]; TILE]; TILE],
        ra: [&[f32]; TILE],
        rb: [&[f32]; TILE],
        body: usize,
    ) {
        check_tile(&ra, &rb, body);
        // SAFETY (all loads and stores below): every row holds `body`
        // values and `p + LANES <= body`; each accumulator is LANES values.
        unsafe {
            let [pa0, pa1, pa2, pa3] = ra.map(<[f32]>::as_ptr);
            let [pb0, pb1, pb2, pb3] = rb.map(<[f32]>::as_ptr);
            let ld = |i: usize, j: usize| load(acc[i][j].as_ptr());
            let (mut c00, mut c01, mut c02, mut c03) = (ld(0, 0), ld(0, 1), ld(0, 2), ld(0, 3));
            let (mut c10, mut c11, mut c12, mut c13) = (ld(1, 0), ld(1, 1), ld(1, 2), ld(1, 3));
            let (mut c20, mut c21, mut c22, mut c23) = (ld(2, 0), ld(2, 1), ld(2, 2), ld(2, 3));
            let (mut c30, mut c31, mut c32, mut c33) = (ld(3, 0), ld(3, 1), ld(3, 2), ld(3, 3));
            let mut p = 0;
            while p < body {
                let a0 = load(pa0.wrapping_add(p));
                let a1 = load(pa1.wrapping_add(p));
                let a2 = load(pa2.wrapping_add(p));
                let a3 = load(pa3.wrapping_add(p));
                // Column j of the tile: one load of B's row, four FMAs.
                macro_rules! column {
                    ($pb:ident, $c0:ident, $c1:ident, $c2:ident, $c3:ident) => {
                        let b = load($pb.wrapping_add(p));
                        $c0 = _mm512_fmadd_ps(a0, b, $c0);
                        $c1 = _mm512_fmadd_ps(a1, b, $c1);
                        $c2 = _mm512_fmadd_ps(a2, b, $c2);
                        $c3 = _mm512_fmadd_ps(a3, b, $c3);
                    };
                }
                column!(pb0, c00, c10, c20, c30);
                column!(pb1, c01, c11, c21, c31);
                column!(pb2, c02, c12, c22, c32);
                column!(pb3, c03, c13, c23, c33);
                p += LANES;
            }
            let c: [[__m512; TILE]; TILE] = [
                [c00, c01, c02, c03],
                [c10, c11, c12, c13],
                [c20, c21, c22, c23],
                [c30, c31, c32, c33],
            ];
            for (acc_i, c_i) in acc.iter_mut().zip(&c) {
                for (acc_ij, &c_ij) in acc_i.iter_mut().zip(c_i) {
                    store(acc_ij.as_mut_ptr(), c_ij);
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use std::arch::x86_64::_mm256_fmadd_ps;

    use super::unaligned::{check_tile, load, store};
    use super::{LANES, TILE};

    /// Lanes of one AVX2 register.
    const HALF: usize = 8;

    /// [`super::tile_update`] for f32 on AVX2: lanes `h 8..h 8 + 8` of
    /// each accumulator take the values at `p + h 8..` of every 16-value
    /// step, as the AVX-512 kernel's lanes do, one half and one pair of
    /// tile rows at a time (8 accumulators, 2 + 1 operand registers).
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn tile_update(
        acc: &mut [[[f32; LANES]; TILE]; TILE],
        ra: [&[f32]; TILE],
        rb: [&[f32]; TILE],
        body: usize,
    ) {
        check_tile(&ra, &rb, body);
        let pb = rb.map(<[f32]>::as_ptr);
        for pair in 0..TILE / 2 {
            let (i0, i1) = (2 * pair, 2 * pair + 1);
            let (pa0, pa1) = (ra[i0].as_ptr(), ra[i1].as_ptr());
            for half in 0..LANES / HALF {
                let h = half * HALF;
                // SAFETY (all loads and stores below): every row holds
                // `body` values and `p + h + HALF <= body`; each
                // accumulator holds LANES >= h + HALF values.
                unsafe {
                    let ld = |i: usize, j: usize| load(acc[i][j].as_ptr().wrapping_add(h));
                    let (mut c00, mut c01, mut c02, mut c03) =
                        (ld(i0, 0), ld(i0, 1), ld(i0, 2), ld(i0, 3));
                    let (mut c10, mut c11, mut c12, mut c13) =
                        (ld(i1, 0), ld(i1, 1), ld(i1, 2), ld(i1, 3));
                    let mut p = h;
                    while p < body {
                        let a0 = load(pa0.wrapping_add(p));
                        let a1 = load(pa1.wrapping_add(p));
                        macro_rules! column {
                            ($j:expr, $c0:ident, $c1:ident) => {
                                let b = load(pb[$j].wrapping_add(p));
                                $c0 = _mm256_fmadd_ps(a0, b, $c0);
                                $c1 = _mm256_fmadd_ps(a1, b, $c1);
                            };
                        }
                        column!(0, c00, c10);
                        column!(1, c01, c11);
                        column!(2, c02, c12);
                        column!(3, c03, c13);
                        p += LANES;
                    }
                    let st = |acc: &mut [[[f32; LANES]; TILE]; TILE], i: usize, j: usize, v| {
                        store(acc[i][j].as_mut_ptr().wrapping_add(h), v)
                    };
                    st(acc, i0, 0, c00);
                    st(acc, i0, 1, c01);
                    st(acc, i0, 2, c02);
                    st(acc, i0, 3, c03);
                    st(acc, i1, 0, c10);
                    st(acc, i1, 1, c11);
                    st(acc, i1, 2, c12);
                    st(acc, i1, 3, c13);
                }
            }
        }
    }
}

#[inline(always)]
fn block_dots_body<T: Real, const ISA: u8>(
    a: &[T],
    rows: std::ops::Range<usize>,
    b: &[T],
    cols: std::ops::Range<usize>,
    n: usize,
) -> Vec<f64> {
    let (ti_n, tj_n) = (rows.len().div_ceil(TILE), cols.len().div_ceil(TILE));
    let zeros = vec![T::ZERO; CHUNK];
    let mut acc: Vec<Accumulators<T>> = vec![[[[T::ZERO; LANES]; TILE]; TILE]; ti_n * tj_n];
    let mut out = vec![0.0f64; rows.len() * cols.len()];
    let mut start = 0;
    while start < n {
        let len = CHUNK.min(n - start);
        let body = len - len % LANES;
        let range = start..start + len;
        for ti in 0..ti_n {
            let ra = tile_rows(a, &zeros, rows.start + ti * TILE, rows.end, n, &range);
            for tj in 0..tj_n {
                let rb = tile_rows(b, &zeros, cols.start + tj * TILE, cols.end, n, &range);
                tile_update::<T, ISA>(&mut acc[ti * tj_n + tj], &ra, &rb, body);
                // The chunk's last values (fewer than a vector), in f64.
                for di in 0..TILE {
                    let i = ti * TILE + di;
                    if i >= rows.len() {
                        break;
                    }
                    for dj in 0..TILE {
                        let j = tj * TILE + dj;
                        if j >= cols.len() {
                            break;
                        }
                        for q in body..len {
                            out[i * cols.len() + j] += (ra[di][q] * rb[dj][q]).to_f64();
                        }
                    }
                }
            }
        }
        start += len;
    }
    for ti in 0..ti_n {
        for tj in 0..tj_n {
            let tile = &acc[ti * tj_n + tj];
            for di in 0..TILE {
                let i = ti * TILE + di;
                if i >= rows.len() {
                    break;
                }
                for dj in 0..TILE {
                    let j = tj * TILE + dj;
                    if j < cols.len() {
                        out[i * cols.len() + j] +=
                            tile[di][dj].iter().map(|v| v.to_f64()).sum::<f64>();
                    }
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use dhm_skin::rng::SplitMix64;

    fn plain(a: &[f64], m: usize, b: &[f64], k: usize, n: usize) -> Vec<f64> {
        let mut c = vec![0.0; m * k];
        for i in 0..m {
            for j in 0..k {
                c[i * k + j] = (0..n).map(|p| a[i * n + p] * b[j * n + p]).sum();
            }
        }
        c
    }

    #[test]
    fn row_dots_match_the_plain_loop() {
        let mut rng = SplitMix64::new(3);
        // Shapes on and off the tile, lane and chunk sizes.
        for (m, k, n) in [
            (1, 1, 1),
            (4, 4, 16),
            (3, 5, 17),
            (16, 147, 2500),
            (7, 9, 1024),
            (5, 6, 1031),
            (2, 3, 0),
        ] {
            let a: Vec<f64> = (0..m * n).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let b: Vec<f64> = (0..k * n).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let want = plain(&a, m, &b, k, n);
            let got = row_dots(&a, m, &b, k, n);
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    (g - w).abs() <= 1e-12 * (1.0 + w.abs()),
                    "{m}x{k}x{n}: {g} vs {w}"
                );
            }
            let a32: Vec<f32> = a.iter().map(|&v| v as f32).collect();
            let b32: Vec<f32> = b.iter().map(|&v| v as f32).collect();
            let got32 = row_dots(&a32, m, &b32, k, n);
            for (g, w) in got32.iter().zip(&want) {
                let tol = 1e-5 * (n as f64).sqrt() + 1e-6;
                assert!(
                    (f64::from(*g) - w).abs() <= tol,
                    "f32 {m}x{k}x{n}: {g} vs {w}"
                );
            }
        }
    }

    /// Every kernel this CPU can run against the plain loop, and the two
    /// vector kernels against each other bit for bit (same lanes, fused
    /// multiply-adds in the same order).
    #[test]
    fn every_instruction_set_gives_the_same_sums() {
        let mut rng = SplitMix64::new(9);
        for (m, k, n) in [(4, 4, 16), (5, 7, 1031), (16, 147, 2500), (9, 3, 600)] {
            let a: Vec<f32> = (0..m * n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
            let a64: Vec<f64> = a.iter().map(|&v| f64::from(v)).collect();
            let b64: Vec<f64> = b.iter().map(|&v| f64::from(v)).collect();
            let want = plain(&a64, m, &b64, k, n);
            let mut kernels: Vec<(&str, Vec<f64>)> = vec![(
                "portable",
                block_dots_body::<f32, PORTABLE>(&a, 0..m, &b, 0..k, n),
            )];
            #[cfg(target_arch = "x86_64")]
            {
                let fma = std::arch::is_x86_feature_detected!("fma");
                if fma && std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2 and FMA.
                    #[allow(unsafe_code)]
                    let c = unsafe { block_dots_avx2(&a, 0..m, &b, 0..k, n) };
                    kernels.push(("avx2", c));
                }
                if fma && std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has AVX-512F and FMA.
                    #[allow(unsafe_code)]
                    let c = unsafe { block_dots_avx512(&a, 0..m, &b, 0..k, n) };
                    kernels.push(("avx512", c));
                }
            }
            for (name, got) in &kernels {
                for (g, w) in got.iter().zip(&want) {
                    let tol = 1e-5 * (n as f64).sqrt() + 1e-6;
                    assert!((g - w).abs() <= tol, "{name} {m}x{k}x{n}: {g} vs {w}");
                }
            }
            let vector: Vec<_> = kernels.iter().filter(|(n, _)| *n != "portable").collect();
            if let [(_, x), (_, y)] = vector[..] {
                assert_eq!(x, y, "{m}x{k}x{n}: AVX2 and AVX-512 sums differ");
            }
        }
    }

    #[test]
    fn row_dots_do_not_depend_on_the_thread_count() {
        let mut rng = SplitMix64::new(5);
        let (m, k, n) = (16, 37, 3000);
        let a: Vec<f32> = (0..m * n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        let b: Vec<f32> = (0..k * n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        let many = row_dots(&a, m, &b, k, n);
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("a thread pool")
            .install(|| row_dots(&a, m, &b, k, n));
        assert_eq!(many, one);
    }
}

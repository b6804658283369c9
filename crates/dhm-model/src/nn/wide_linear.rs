//! The host kernel for the weight gradient of a wide `Linear` layer in
//! training, `dW = h^T g` (`W` row-major `[K, M]`, `M >> K`: the vertex
//! correctives' `256 x 3V` output layers, and their `[d_in, 256]` input
//! layers), f32 on the CPU.
//!
//! Burn's CPU matmul handles this shape poorly: `h^T g` took 20 ms with one
//! sample (an outer product) and 21-30 ms with 32 at `256 x 37.5k` on the
//! 2-core machine. [`weight_gradient`] writes each row of `dW` once,
//! keeps a tile of eight vectors of columns of `g` (64 with AVX2, 128 with
//! AVX-512) in L1 across a block of rows, accumulates
//! in vector registers, skips the zeros a ReLU left in `h`, and is compiled
//! per instruction set and picked at run time with `pulp` (as
//! [`crate::HostDecoder`]'s product).
//!
//! `tests` compares it with a plain f64 loop on shapes with partial tiles
//! and blocks.

use std::sync::{Mutex, PoisonError};

use rayon::prelude::*;

/// Rows of `dW` per parallel work item.
const ITEM_ROWS: usize = 16;

fn check(name: &str, what: &str, got: usize, want: usize) {
    assert_eq!(
        got, want,
        "{name}: {what} has {got} values, expected {want}"
    );
}

/// Spare output buffers of [`weight_gradient`], handed back by
/// [`recycle`]: a 38 MB gradient is above the allocator's `mmap`
/// threshold, so a fresh one costs ~10k page faults (~10 ms here) every
/// training step; a recycled one costs none.
static SPARE: Mutex<Vec<Vec<f32>>> = Mutex::new(Vec::new());
/// Buffers smaller than this are not worth keeping.
const SPARE_MIN_LEN: usize = 1 << 20;
/// At most this many spares are kept.
const SPARE_MAX: usize = 4;

/// Hands a gradient buffer that is no longer needed (e.g. after the
/// optimizer step consumed it) back to [`weight_gradient`] for reuse.
/// Small buffers and buffers beyond the few kept are simply dropped.
pub fn recycle(buffer: Vec<f32>) {
    if buffer.capacity() < SPARE_MIN_LEN {
        return;
    }
    let mut spare = SPARE.lock().unwrap_or_else(PoisonError::into_inner);
    if spare.len() < SPARE_MAX {
        spare.push(buffer);
    }
}

/// A buffer of `len` values with unspecified contents (recycled if a spare
/// is large enough, else zeros).
fn output_buffer(len: usize) -> Vec<f32> {
    let recycled = {
        let mut spare = SPARE.lock().unwrap_or_else(PoisonError::into_inner);
        spare
            .iter()
            .position(|b| b.capacity() >= len)
            .map(|i| spare.swap_remove(i))
    };
    match recycled {
        Some(mut b) => {
            b.truncate(len);
            b.resize(len, 0.0);
            b
        }
        None => vec![0.0; len],
    }
}

/// `dW = h^T g`: `dW[i, c] = sum_n h[n, i] g[n, c]`, skipping `h[n, i] == 0`.
///
/// # Shapes
/// - h: `[N, K]`; g: `[N, M]` (row-major)
/// - returns: `[K, M]`
pub fn weight_gradient(h: &[f32], g: &[f32], n: usize, k: usize, m: usize) -> Vec<f32> {
    check("weight_gradient", "h", h.len(), n * k);
    check("weight_gradient", "g", g.len(), n * m);
    // Every entry is written below, so a recycled buffer needs no zeroing.
    let mut dw = output_buffer(k * m);
    if m == 0 {
        return dw;
    }
    // Per row of dW, the samples whose h is non-zero there.
    let active: Vec<Vec<(usize, f32)>> = (0..k)
        .map(|i| {
            (0..n)
                .filter_map(|r| {
                    let s = h[r * k + i];
                    (s != 0.0).then_some((r, s))
                })
                .collect()
        })
        .collect();
    let arch = pulp::Arch::new();
    dw.par_chunks_mut(ITEM_ROWS * m)
        .enumerate()
        .for_each(|(item, out)| {
            let i0 = item * ITEM_ROWS;
            arch.dispatch(WeightGradientItem {
                g,
                m,
                active: &active[i0..i0 + out.len() / m],
                out,
            });
        });
    dw
}

struct WeightGradientItem<'a> {
    g: &'a [f32],
    m: usize,
    /// Per row of `out`: `(sample, h)` with `h != 0`.
    active: &'a [Vec<(usize, f32)>],
    /// `[rows, M]`.
    out: &'a mut [f32],
}

impl pulp::WithSimd for WeightGradientItem<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        let Self { g, m, active, out } = self;
        // Eight vectors of accumulators per tile, held in registers (an
        // array of scalars here lived on the stack: a load and a store
        // around every multiply-add).
        let tile = 8 * S::F32_LANES;
        let mut c = 0;
        while c + tile <= m {
            // The tile of g stays in L1 across this item's rows.
            for (row, samples) in out.chunks_exact_mut(m).zip(active) {
                let zero = simd.splat_f32s(0.0);
                let [mut a0, mut a1, mut a2, mut a3] = [zero; 4];
                let [mut a4, mut a5, mut a6, mut a7] = [zero; 4];
                for &(r, s) in samples {
                    let sv = simd.splat_f32s(s);
                    let (gv, _) = S::as_simd_f32s(&g[r * m + c..r * m + c + tile]);
                    a0 = simd.mul_add_f32s(sv, gv[0], a0);
                    a1 = simd.mul_add_f32s(sv, gv[1], a1);
                    a2 = simd.mul_add_f32s(sv, gv[2], a2);
                    a3 = simd.mul_add_f32s(sv, gv[3], a3);
                    a4 = simd.mul_add_f32s(sv, gv[4], a4);
                    a5 = simd.mul_add_f32s(sv, gv[5], a5);
                    a6 = simd.mul_add_f32s(sv, gv[6], a6);
                    a7 = simd.mul_add_f32s(sv, gv[7], a7);
                }
                let (ov, _) = S::as_mut_simd_f32s(&mut row[c..c + tile]);
                ov[..8].copy_from_slice(&[a0, a1, a2, a3, a4, a5, a6, a7]);
            }
            c += tile;
        }
        for (row, samples) in out.chunks_exact_mut(m).zip(active) {
            for (j, value) in row.iter_mut().enumerate().skip(c) {
                *value = samples
                    .iter()
                    .fold(0.0f32, |acc, &(r, s)| s.mul_add(g[r * m + j], acc));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dhm_skin::rng::SplitMix64;

    fn random(n: usize, rng: &mut SplitMix64, zero_share: f64) -> Vec<f32> {
        (0..n)
            .map(|_| {
                if rng.uniform(0.0, 1.0) < zero_share {
                    0.0
                } else {
                    rng.uniform(-1.0, 1.0) as f32
                }
            })
            .collect()
    }

    fn assert_close(name: &str, got: &[f32], want: &[f64]) {
        assert_eq!(got.len(), want.len(), "{name}: length");
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (*g as f64 - w).abs() <= 1e-4 * (1.0 + w.abs()),
                "{name}[{i}]: {g} vs {w}"
            );
        }
    }

    /// Shapes with full and partial tiles and items, sample counts below,
    /// at and above the register block.
    const SHAPES: [(usize, usize, usize); 6] = [
        (1, 3, 5),
        (3, 7, 64),
        (4, 16, 129),
        (6, 9, 1000),
        (9, 33, 577),
        (32, 20, 1030),
    ];

    /// A recycled buffer's old contents (here NaN) never show through.
    #[test]
    fn recycled_buffers_are_fully_overwritten() {
        let (n, k, m) = (3, 40, 30_000);
        let mut rng = SplitMix64::new(14);
        let h = random(n * k, &mut rng, 0.5);
        let g = random(n * m, &mut rng, 0.0);
        let fresh = weight_gradient(&h, &g, n, k, m);
        for _ in 0..SPARE_MAX {
            recycle(vec![f32::NAN; k * m + 17]);
        }
        let reused = weight_gradient(&h, &g, n, k, m);
        assert_eq!(reused.len(), k * m);
        assert!(reused.iter().zip(&fresh).all(|(a, b)| a == b));
    }

    #[test]
    fn weight_gradient_equals_the_plain_loop() {
        let mut rng = SplitMix64::new(12);
        for (n, k, m) in SHAPES {
            // Half zeros in h, as after a ReLU.
            let h = random(n * k, &mut rng, 0.5);
            let g = random(n * m, &mut rng, 0.0);
            let want: Vec<f64> = (0..k * m)
                .map(|e| {
                    let (i, c) = (e / m, e % m);
                    (0..n)
                        .map(|r| h[r * k + i] as f64 * g[r * m + c] as f64)
                        .sum::<f64>()
                })
                .collect();
            assert_close("weight_gradient", &weight_gradient(&h, &g, n, k, m), &want);
        }
    }
}

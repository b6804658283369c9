//! Linear blend skinning on the host with sparse weights: the forward map
//! and its vector-Jacobian product, for the CPU fast path
//! ([`crate::Kernels::Host`]).
//!
//! With the skinning transforms `A_bj = [R_bj | t_bj]` (3 x 4, row-major,
//! `T_j = G_j global_pose_inv_j` of [`crate::lbs`]) and rest vertices
//! `x_bv`, the posed vertex is
//!
//! `y_bv = M_bv [x_bv; 1]`, `M_bv = sum_j w_vj A_bj`,
//!
//! and for an upstream gradient `g_bv = dL/dy_bv`
//!
//! - `dL/dx_bv = M_bv[:, :3]^T g_bv`,
//! - `dL/dA_bj = sum_v w_vj g_bv [x_bv; 1]^T`.
//!
//! Only the non-zero weights are visited (the template has at most a few
//! per vertex), which is what makes this ~10x faster than the dense tensor
//! form. Work is split into (sample, vertex block) items run by rayon; the
//! per-joint sums of `dL/dA` are accumulated in f64 per item and reduced in
//! item order, so results do not depend on the thread count.

use std::ops::{Add, AddAssign, Mul};

use rayon::prelude::*;

/// Vertices per parallel work item.
const VERTEX_BLOCK: usize = 2048;

/// Floats of one skinning transform (`3 x 4`, row-major).
pub const TRANSFORM_LEN: usize = 12;

/// A float type the host kernels run in (`f32` for training, `f64` for
/// gradient checks).
pub trait HostFloat:
    Copy + Default + Send + Sync + Add<Output = Self> + Mul<Output = Self> + AddAssign + 'static
{
    /// From an f64 (rounding for f32).
    fn from_f64(v: f64) -> Self;
    /// To an f64 (exact).
    fn to_f64(self) -> f64;
    /// Entry `i` of a table stored in both precisions.
    fn pick(f32s: &[f32], f64s: &[f64], i: usize) -> Self;
}

impl HostFloat for f32 {
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    #[inline(always)]
    fn pick(f32s: &[f32], _: &[f64], i: usize) -> Self {
        f32s[i]
    }
}

impl HostFloat for f64 {
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn pick(_: &[f32], f64s: &[f64], i: usize) -> Self {
        f64s[i]
    }
}

/// Skinning weights in compressed-row form: for vertex `v`, the entries
/// `offsets[v]..offsets[v + 1]` of `joints` / `weights`.
#[derive(Debug, Clone, PartialEq)]
pub struct SparseSkinningWeights {
    num_vertices: usize,
    num_joints: usize,
    offsets: Vec<usize>,
    joints: Vec<usize>,
    weights: Vec<f64>,
    /// `weights` rounded to f32 (read by the f32 kernels).
    weights_f32: Vec<f32>,
}

impl SparseSkinningWeights {
    /// Keeps the non-zero entries of dense row-major weights.
    ///
    /// # Shapes
    /// - dense: `[V * J]`, vertex-major
    ///
    /// # Panics
    /// If `dense.len() != num_vertices * num_joints` (a caller bug: the rig
    /// checks its arrays).
    pub fn from_dense(dense: &[f64], num_vertices: usize, num_joints: usize) -> Self {
        assert_eq!(
            dense.len(),
            num_vertices * num_joints,
            "SparseSkinningWeights::from_dense: expected V * J = {num_vertices} * {num_joints} weights"
        );
        let mut offsets = Vec::with_capacity(num_vertices + 1);
        let mut joints = Vec::new();
        let mut weights = Vec::new();
        offsets.push(0);
        if num_joints > 0 {
            for row in dense.chunks_exact(num_joints) {
                for (j, &w) in row.iter().enumerate() {
                    if w != 0.0 {
                        joints.push(j);
                        weights.push(w);
                    }
                }
                offsets.push(joints.len());
            }
        } else {
            offsets.resize(num_vertices + 1, 0);
        }
        let weights_f32 = weights.iter().map(|&w| w as f32).collect();
        Self {
            num_vertices,
            num_joints,
            offsets,
            joints,
            weights,
            weights_f32,
        }
    }

    /// Vertices `V`.
    pub fn num_vertices(&self) -> usize {
        self.num_vertices
    }

    /// Joints `J`.
    pub fn num_joints(&self) -> usize {
        self.num_joints
    }

    /// Number of non-zero weights.
    pub fn nnz(&self) -> usize {
        self.joints.len()
    }

    /// `(joint, weight)` entries of vertex `v`.
    #[inline(always)]
    fn row<T: HostFloat>(&self, v: usize) -> impl Iterator<Item = (usize, T)> + '_ {
        (self.offsets[v]..self.offsets[v + 1])
            .map(|i| (self.joints[i], T::pick(&self.weights_f32, &self.weights, i)))
    }

    fn check<T>(&self, name: &str, skin: &[T], rest: &[T], batch: usize) {
        let (v, j) = (self.num_vertices, self.num_joints);
        assert_eq!(
            skin.len(),
            batch * j * TRANSFORM_LEN,
            "{name}: skin transforms: expected [B, J, 12] = [{batch}, {j}, 12]"
        );
        assert_eq!(
            rest.len(),
            batch * v * 3,
            "{name}: rest vertices: expected [B, V, 3] = [{batch}, {v}, 3]"
        );
    }
}

/// Work items: `(sample, first vertex, end vertex)`.
fn work_items(batch: usize, num_vertices: usize) -> Vec<(usize, usize, usize)> {
    (0..batch)
        .flat_map(|b| {
            (0..num_vertices.div_ceil(VERTEX_BLOCK)).map(move |k| {
                let start = k * VERTEX_BLOCK;
                (b, start, (start + VERTEX_BLOCK).min(num_vertices))
            })
        })
        .collect()
}

/// `M = sum_j w_j A_j` for vertex `v` of one sample.
#[inline(always)]
fn blended<T: HostFloat>(weights: &SparseSkinningWeights, skin_b: &[T], v: usize) -> [T; 12] {
    let mut m = [T::default(); TRANSFORM_LEN];
    for (j, w) in weights.row::<T>(v) {
        let a: &[T; TRANSFORM_LEN] = skin_b[j * TRANSFORM_LEN..(j + 1) * TRANSFORM_LEN]
            .try_into()
            .expect("12 entries");
        for k in 0..TRANSFORM_LEN {
            m[k] += w * a[k];
        }
    }
    m
}

/// Posed vertices `y_bv = (sum_j w_vj A_bj) [x_bv; 1]`.
///
/// # Shapes
/// - skin: `[B, J, 12]` row-major `3 x 4` skinning transforms
/// - rest: `[B, V, 3]` rest vertices (mm)
/// - returns: `[B, V, 3]` posed vertices (mm)
pub fn skin_vertices_host<T: HostFloat>(
    weights: &SparseSkinningWeights,
    skin: &[T],
    rest: &[T],
    batch: usize,
) -> Vec<T> {
    weights.check("skin_vertices_host", skin, rest, batch);
    let (nv, nj) = (weights.num_vertices, weights.num_joints);
    let mut out = vec![T::default(); batch * nv * 3];
    let items = work_items(batch, nv);
    // Split the output along the same items (they tile it in order).
    let mut chunks: Vec<&mut [T]> = Vec::with_capacity(items.len());
    let mut rest_out: &mut [T] = &mut out;
    for &(_, s, e) in &items {
        let (head, tail) = rest_out.split_at_mut((e - s) * 3);
        chunks.push(head);
        rest_out = tail;
    }
    items
        .par_iter()
        .zip(chunks.into_par_iter())
        .for_each(|(&(b, s, e), out)| {
            let skin_b = &skin[b * nj * TRANSFORM_LEN..(b + 1) * nj * TRANSFORM_LEN];
            let rest_b = &rest[(b * nv + s) * 3..(b * nv + e) * 3];
            for ((x, y), v) in rest_b
                .chunks_exact(3)
                .zip(out.chunks_exact_mut(3))
                .zip(s..e)
            {
                let m = blended(weights, skin_b, v);
                for r in 0..3 {
                    y[r] =
                        m[4 * r] * x[0] + m[4 * r + 1] * x[1] + m[4 * r + 2] * x[2] + m[4 * r + 3];
                }
            }
        });
    out
}

/// Gradients of [`skin_vertices_host`] for an upstream gradient.
#[derive(Debug, Clone, PartialEq)]
pub struct HostSkinningGrad<T> {
    /// `dL/dA`, `[B, J, 12]`.
    pub skin: Vec<T>,
    /// `dL/dx`, `[B, V, 3]`.
    pub rest: Vec<T>,
}

/// Vector-Jacobian product of [`skin_vertices_host`]: `dL/dA` and `dL/dx`
/// for `dL/dy = grad_out` (formulas in the [module docs](self)).
///
/// # Shapes
/// - skin: `[B, J, 12]`; rest: `[B, V, 3]`; grad_out: `[B, V, 3]`
/// - returns: skin `[B, J, 12]`, rest `[B, V, 3]`
pub fn skin_vertices_host_vjp<T: HostFloat>(
    weights: &SparseSkinningWeights,
    skin: &[T],
    rest: &[T],
    grad_out: &[T],
    batch: usize,
) -> HostSkinningGrad<T> {
    weights.check("skin_vertices_host_vjp", skin, rest, batch);
    let (nv, nj) = (weights.num_vertices, weights.num_joints);
    assert_eq!(
        grad_out.len(),
        batch * nv * 3,
        "skin_vertices_host_vjp: grad_out: expected [B, V, 3] = [{batch}, {nv}, 3]"
    );
    let items = work_items(batch, nv);
    let mut grad_rest = vec![T::default(); batch * nv * 3];
    let mut chunks: Vec<&mut [T]> = Vec::with_capacity(items.len());
    let mut tail: &mut [T] = &mut grad_rest;
    for &(_, s, e) in &items {
        let (head, t) = tail.split_at_mut((e - s) * 3);
        chunks.push(head);
        tail = t;
    }
    let partials: Vec<Vec<f64>> = items
        .par_iter()
        .zip(chunks.into_par_iter())
        .map(|(&(b, s, e), gx_out)| {
            let skin_b = &skin[b * nj * TRANSFORM_LEN..(b + 1) * nj * TRANSFORM_LEN];
            let mut ga = vec![0.0f64; nj * TRANSFORM_LEN];
            for (i, v) in (s..e).enumerate() {
                let base = (b * nv + v) * 3;
                let x = &rest[base..base + 3];
                let g = &grad_out[base..base + 3];
                let m = blended(weights, skin_b, v);
                // dL/dx = M[:, :3]^T g
                for c in 0..3 {
                    gx_out[i * 3 + c] = m[c] * g[0] + m[4 + c] * g[1] + m[8 + c] * g[2];
                }
                // dL/dA_j += w g [x; 1]^T
                let g64 = [g[0].to_f64(), g[1].to_f64(), g[2].to_f64()];
                let x64 = [x[0].to_f64(), x[1].to_f64(), x[2].to_f64()];
                for (j, w) in weights.row::<f64>(v) {
                    let a = &mut ga[j * TRANSFORM_LEN..(j + 1) * TRANSFORM_LEN];
                    for r in 0..3 {
                        let wg = w * g64[r];
                        a[4 * r] += wg * x64[0];
                        a[4 * r + 1] += wg * x64[1];
                        a[4 * r + 2] += wg * x64[2];
                        a[4 * r + 3] += wg;
                    }
                }
            }
            ga
        })
        .collect();
    let mut grad_skin64 = vec![0.0f64; batch * nj * TRANSFORM_LEN];
    for (&(b, _, _), ga) in items.iter().zip(&partials) {
        let dst = &mut grad_skin64[b * nj * TRANSFORM_LEN..(b + 1) * nj * TRANSFORM_LEN];
        for (d, &p) in dst.iter_mut().zip(ga) {
            *d += p;
        }
    }
    HostSkinningGrad {
        skin: grad_skin64.into_iter().map(T::from_f64).collect(),
        rest: grad_rest,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// A small random problem: weights with 1-3 non-zeros per vertex
    /// (vertex count past one block so items split samples).
    struct Problem {
        weights: SparseSkinningWeights,
        dense: Vec<f64>,
        skin: Vec<f64>,
        rest: Vec<f64>,
        batch: usize,
        nv: usize,
        nj: usize,
    }

    fn problem(batch: usize, nv: usize, nj: usize, seed: u64) -> Problem {
        let mut rng = SplitMix64::new(seed);
        let mut dense = vec![0.0; nv * nj];
        for v in 0..nv {
            let k = 1 + (v % 3);
            let mut total = 0.0;
            for i in 0..k {
                let j = (v * 7 + i * 5) % nj;
                let w = rng.uniform(0.1, 1.0);
                dense[v * nj + j] += w;
                total += w;
            }
            for j in 0..nj {
                dense[v * nj + j] /= total;
            }
        }
        let skin = (0..batch * nj * 12)
            .map(|_| rng.uniform(-2.0, 2.0))
            .collect();
        let rest = (0..batch * nv * 3)
            .map(|_| rng.uniform(-50.0, 50.0))
            .collect();
        Problem {
            weights: SparseSkinningWeights::from_dense(&dense, nv, nj),
            dense,
            skin,
            rest,
            batch,
            nv,
            nj,
        }
    }

    /// The obvious dense form, f64.
    fn dense_lbs(p: &Problem, skin: &[f64], rest: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; p.batch * p.nv * 3];
        for b in 0..p.batch {
            for v in 0..p.nv {
                for j in 0..p.nj {
                    let w = p.dense[v * p.nj + j];
                    let a = &skin[(b * p.nj + j) * 12..(b * p.nj + j + 1) * 12];
                    let x = &rest[(b * p.nv + v) * 3..(b * p.nv + v) * 3 + 3];
                    for r in 0..3 {
                        out[(b * p.nv + v) * 3 + r] += w
                            * (a[4 * r] * x[0]
                                + a[4 * r + 1] * x[1]
                                + a[4 * r + 2] * x[2]
                                + a[4 * r + 3]);
                    }
                }
            }
        }
        out
    }

    #[test]
    fn sparse_rows_keep_only_nonzero_weights() {
        let dense = [0.5, 0.0, 0.5, 0.0, 1.0, 0.0];
        let w = SparseSkinningWeights::from_dense(&dense, 2, 3);
        assert_eq!(w.nnz(), 3);
        assert_eq!(
            w.row::<f64>(0).collect::<Vec<_>>(),
            vec![(0, 0.5), (2, 0.5)]
        );
        assert_eq!(w.row::<f64>(1).collect::<Vec<_>>(), vec![(1, 1.0)]);
    }

    #[test]
    fn golden_two_joint_vertex() {
        // Joint 0: identity; joint 1: translate by (10, 0, 0). Half/half
        // weights move (1, 2, 3) by (5, 0, 0).
        let dense = [0.5, 0.5];
        let w = SparseSkinningWeights::from_dense(&dense, 1, 2);
        let mut skin = vec![0.0f64; 24];
        for a in skin.chunks_exact_mut(12) {
            a[0] = 1.0;
            a[5] = 1.0;
            a[10] = 1.0;
        }
        skin[12 + 3] = 10.0;
        let y = skin_vertices_host(&w, &skin, &[1.0, 2.0, 3.0], 1);
        assert_eq!(y, vec![6.0, 2.0, 3.0]);
    }

    #[test]
    fn forward_matches_dense_reference_f64_and_f32() {
        let p = problem(3, 2 * VERTEX_BLOCK + 17, 5, 1);
        let want = dense_lbs(&p, &p.skin, &p.rest);
        let got = skin_vertices_host(&p.weights, &p.skin, &p.rest, p.batch);
        let err = want
            .iter()
            .zip(&got)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-10, "f64 max error {err}");
        let skin32: Vec<f32> = p.skin.iter().map(|&v| v as f32).collect();
        let rest32: Vec<f32> = p.rest.iter().map(|&v| v as f32).collect();
        let got32 = skin_vertices_host(&p.weights, &skin32, &rest32, p.batch);
        let err32 = want
            .iter()
            .zip(&got32)
            .map(|(a, &b)| (a - f64::from(b)).abs())
            .fold(0.0, f64::max);
        assert!(err32 < 1e-3, "f32 max error {err32}");
    }

    /// Central finite differences of `L = sum(r * y)` in f64, for every
    /// skin entry and a sample of rest coordinates.
    #[test]
    fn vjp_matches_finite_differences() {
        let p = problem(2, VERTEX_BLOCK + 9, 4, 2);
        let mut rng = SplitMix64::new(3);
        let r: Vec<f64> = (0..p.batch * p.nv * 3)
            .map(|_| rng.uniform(-1.0, 1.0))
            .collect();
        let loss = |skin: &[f64], rest: &[f64]| -> f64 {
            skin_vertices_host(&p.weights, skin, rest, p.batch)
                .iter()
                .zip(&r)
                .map(|(y, r)| y * r)
                .sum()
        };
        let g = skin_vertices_host_vjp(&p.weights, &p.skin, &p.rest, &r, p.batch);
        let h = 1e-4;
        for i in 0..p.skin.len() {
            let (mut up, mut down) = (p.skin.clone(), p.skin.clone());
            up[i] += h;
            down[i] -= h;
            let fd = (loss(&up, &p.rest) - loss(&down, &p.rest)) / (2.0 * h);
            let tol = 1e-6 * (1.0 + fd.abs());
            assert!(
                (fd - g.skin[i]).abs() < tol,
                "skin[{i}]: fd {fd}, vjp {}",
                g.skin[i]
            );
        }
        for i in (0..p.rest.len()).step_by(97) {
            let (mut up, mut down) = (p.rest.clone(), p.rest.clone());
            up[i] += h;
            down[i] -= h;
            let fd = (loss(&p.skin, &up) - loss(&p.skin, &down)) / (2.0 * h);
            let tol = 1e-6 * (1.0 + fd.abs());
            assert!(
                (fd - g.rest[i]).abs() < tol,
                "rest[{i}]: fd {fd}, vjp {}",
                g.rest[i]
            );
        }
    }

    #[test]
    fn vjp_does_not_depend_on_the_thread_count() {
        let p = problem(4, 3 * VERTEX_BLOCK, 6, 4);
        let g: Vec<f64> = (0..p.batch * p.nv * 3)
            .map(|i| (i % 13) as f64 - 6.0)
            .collect();
        let all = skin_vertices_host_vjp(&p.weights, &p.skin, &p.rest, &g, p.batch);
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| skin_vertices_host_vjp(&p.weights, &p.skin, &p.rest, &g, p.batch));
        assert_eq!(all, one);
    }
}

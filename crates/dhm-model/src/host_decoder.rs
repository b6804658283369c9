//! The decoder half of DeepHandMesh for inference on the CPU, outside Burn:
//! pose corrective, forward kinematics and LBS on host buffers.
//!
//! At inference the identity-only parts of the decoder (skeleton corrective,
//! identity vertex corrective, corrected skinning weights) are constants of
//! the subject, so [`HostDecoder::new`] evaluates them once and folds them
//! into a refined skeleton ([`dhm_skin::HostSkeleton`]) and a rest-mesh base
//! `M + dM_beta + b2` (`b2` the pose corrective's output bias). Per call only
//! the pose corrective `dM_theta = relu(x W1 + b1) W2` runs, then host FK
//! and the sparse host LBS kernel ([`dhm_skin::host_lbs`]).
//!
//! `W2` (`256 x 3V`, 38.6 MB for the 12.5k-vertex template) dominates: it is
//! repacked once into column tiles `[T][256][64]` so that one tile streams
//! through the cache contiguously, and the product runs as a register-blocked
//! kernel (4 samples x 64 columns of accumulators) compiled for the CPU's
//! widest vector unit at run time (`pulp`). For one sample the kernel skips
//! the hidden units the ReLU zeroed, which skips their rows of `W2`.
//!
//! The tensor path ([`crate::DeepHandMesh::decode`]) is the
//! reference; `tests::matches_the_tensor_decoder` compares the two.

use std::sync::Arc;

use burn::nn::Linear;
use dhm_skin::euler_from_theta_f64;
use dhm_skin::host_lbs::{SparseSkinningWeights, TRANSFORM_LEN, skin_vertices_host};
use dhm_skin::mat64::translation;
use dhm_skin::{HostRoot, HostSkeleton, NUM_DOF, RigData};
use rayon::prelude::*;

use crate::nn::{DecoderLayout, HandDecoder, IdentityCorrectives};

/// Columns per packed tile of `W2`.
const TILE: usize = 64;
/// Samples per register block of the tile kernel.
const ROWS: usize = 4;
/// Tiles per parallel work item.
const TILES_PER_ITEM: usize = 8;

fn host_f32<const D: usize>(t: burn::tensor::Tensor<D>) -> Vec<f32> {
    t.try_into_vec_as::<f32>().expect("float tensor data")
}

/// A `Linear`'s weight and bias on the host: weight row-major `[K, N]`.
fn linear_to_host(linear: &Linear) -> (Vec<f32>, Vec<f32>, usize, usize) {
    let [k, n] = linear.weight.dims();
    let w = host_f32(linear.weight.val());
    let b = linear
        .bias
        .as_ref()
        .map(|b| host_f32(b.val()))
        .unwrap_or_else(|| vec![0.0; n]);
    (w, b, k, n)
}

/// A weight matrix `[K, N]` repacked as zero-padded column tiles
/// `[T][K][TILE]`, `T = ceil(N / TILE)`.
#[derive(Debug, Clone)]
struct PackedMatrix {
    k: usize,
    n: usize,
    packed: Vec<f32>,
}

impl PackedMatrix {
    /// # Shapes
    /// - w: row-major `[K, N]`
    fn pack(w: &[f32], k: usize, n: usize) -> Self {
        assert_eq!(w.len(), k * n, "PackedMatrix::pack: expected K * N values");
        let tiles = n.div_ceil(TILE);
        let mut packed = vec![0.0f32; tiles * k * TILE];
        for (t, tile) in packed.chunks_exact_mut(k * TILE).enumerate() {
            let (c0, c1) = (t * TILE, ((t + 1) * TILE).min(n));
            for (i, dst) in tile.chunks_exact_mut(TILE).enumerate() {
                dst[..c1 - c0].copy_from_slice(&w[i * n + c0..i * n + c1]);
            }
        }
        Self { k, n, packed }
    }

    /// `y_b = base + x_b W` for every sample `b`.
    ///
    /// # Shapes
    /// - x: `[B, K]`; base: `[N]`
    /// - returns: `[B, N]`
    fn affine(&self, x: &[f32], batch: usize, base: &[f32]) -> Vec<f32> {
        let (k, n) = (self.k, self.n);
        assert_eq!(x.len(), batch * k, "affine: x must be [B, K]");
        assert_eq!(base.len(), n, "affine: base must be [N]");
        // Tile-major partial results `[T][B][TILE]`, then scattered to rows.
        let mut tiled = vec![0.0f32; n.div_ceil(TILE) * batch * TILE];
        let arch = pulp::Arch::new();
        tiled
            .par_chunks_mut(TILES_PER_ITEM * batch * TILE)
            .enumerate()
            .for_each(|(item, out)| {
                let t0 = item * TILES_PER_ITEM;
                let tiles = out.len() / (batch * TILE);
                arch.dispatch(TileProducts {
                    x,
                    batch,
                    k,
                    w: &self.packed[t0 * k * TILE..(t0 + tiles) * k * TILE],
                    out,
                });
            });
        let mut y = vec![0.0f32; batch * n];
        y.par_chunks_mut(n).enumerate().for_each(|(b, row)| {
            for (t, chunk) in row.chunks_mut(TILE).enumerate() {
                let part = &tiled[(t * batch + b) * TILE..][..chunk.len()];
                for ((y, p), c) in chunk.iter_mut().zip(part).zip(&base[t * TILE..]) {
                    *y = p + c;
                }
            }
        });
        y
    }
}

/// Consecutive tiles of `x W`, compiled per instruction set: `pulp`
/// monomorphises `with_simd` inside a function with that set's target
/// features, and everything below is `inline(always)` so that the loops are
/// vectorised (and `mul_add` is one FMA) there. (A closure would not do: its
/// body stays a separate function compiled for the baseline CPU.)
struct TileProducts<'a> {
    x: &'a [f32],
    batch: usize,
    k: usize,
    /// `[n, K, TILE]`.
    w: &'a [f32],
    /// `[n, B, TILE]`.
    out: &'a mut [f32],
}

impl pulp::WithSimd for TileProducts<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        let (batch, k) = (self.batch, self.k);
        for (w, out) in self
            .w
            .chunks_exact(k * TILE)
            .zip(self.out.chunks_exact_mut(batch * TILE))
        {
            tile_product(simd, self.x, batch, k, w, out);
        }
    }
}

/// One tile of `x W`: `out[b][c] = sum_i x[b][i] w[i][c]`, each sum one
/// fused multiply-add after another in the order of `i` (so the tile's
/// blocking does not change a bit).
///
/// The tile goes in blocks of two vectors of columns by [`ROWS`] samples:
/// eight accumulators, which stay in registers with AVX2 as with AVX-512 (a
/// block of the whole tile by four samples, 32 vectors with AVX2, spilled
/// to the stack).
///
/// # Shapes
/// - x: `[B, K]`; w: `[K, TILE]`; out: `[B, TILE]`
#[inline(always)]
fn tile_product<S: pulp::Simd>(
    simd: S,
    x: &[f32],
    batch: usize,
    k: usize,
    w: &[f32],
    out: &mut [f32],
) {
    let block = 2 * S::F32_LANES;
    debug_assert_eq!(TILE % (2 * block), 0, "the tile is whole blocks");
    let zero = simd.splat_f32s(0.0);
    let mut r0 = 0;
    while r0 + ROWS <= batch {
        let (x0, x1, x2, x3) = (
            &x[r0 * k..(r0 + 1) * k],
            &x[(r0 + 1) * k..(r0 + 2) * k],
            &x[(r0 + 2) * k..(r0 + 3) * k],
            &x[(r0 + 3) * k..(r0 + 4) * k],
        );
        for c0 in (0..TILE).step_by(block) {
            let [mut a00, mut a01, mut a10, mut a11] = [zero; 4];
            let [mut a20, mut a21, mut a30, mut a31] = [zero; 4];
            for (i, wi) in w.chunks_exact(TILE).enumerate() {
                let (wv, _) = S::as_simd_f32s(&wi[c0..c0 + block]);
                let (w0, w1) = (wv[0], wv[1]);
                let s = simd.splat_f32s(x0[i]);
                a00 = simd.mul_add_f32s(s, w0, a00);
                a01 = simd.mul_add_f32s(s, w1, a01);
                let s = simd.splat_f32s(x1[i]);
                a10 = simd.mul_add_f32s(s, w0, a10);
                a11 = simd.mul_add_f32s(s, w1, a11);
                let s = simd.splat_f32s(x2[i]);
                a20 = simd.mul_add_f32s(s, w0, a20);
                a21 = simd.mul_add_f32s(s, w1, a21);
                let s = simd.splat_f32s(x3[i]);
                a30 = simd.mul_add_f32s(s, w0, a30);
                a31 = simd.mul_add_f32s(s, w1, a31);
            }
            for (r, pair) in [[a00, a01], [a10, a11], [a20, a21], [a30, a31]]
                .iter()
                .enumerate()
            {
                let at = (r0 + r) * TILE + c0;
                let (ov, _) = S::as_mut_simd_f32s(&mut out[at..at + block]);
                ov[..2].copy_from_slice(pair);
            }
        }
        r0 += ROWS;
    }
    // Leftover samples one at a time, over the hidden units left by the
    // ReLU, four vectors of columns a pass (the whole tile with AVX-512).
    for r in r0..batch {
        let xr = &x[r * k..(r + 1) * k];
        for c0 in (0..TILE).step_by(2 * block) {
            let [mut a0, mut a1, mut a2, mut a3] = [zero; 4];
            for (&s0, wi) in xr.iter().zip(w.chunks_exact(TILE)) {
                if s0 == 0.0 {
                    continue;
                }
                let (wv, _) = S::as_simd_f32s(&wi[c0..c0 + 2 * block]);
                let s = simd.splat_f32s(s0);
                a0 = simd.mul_add_f32s(s, wv[0], a0);
                a1 = simd.mul_add_f32s(s, wv[1], a1);
                a2 = simd.mul_add_f32s(s, wv[2], a2);
                a3 = simd.mul_add_f32s(s, wv[3], a3);
            }
            let at = r * TILE + c0;
            let (ov, _) = S::as_mut_simd_f32s(&mut out[at..at + 2 * block]);
            ov[..4].copy_from_slice(&[a0, a1, a2, a3]);
        }
    }
}

/// The pose corrective `dM_theta = relu(x W1 + b1) W2 (+ b2, folded into the
/// rest base)` on the host.
#[derive(Debug, Clone)]
struct HostPoseCorrective {
    /// `[d_in, H]` row-major.
    w1: Vec<f32>,
    /// `[H]`.
    b1: Vec<f32>,
    d_in: usize,
    w2: PackedMatrix,
}

/// The posed hands of one [`HostDecoder::decode`] call (mm).
#[derive(Debug, Clone, PartialEq)]
pub struct HostHand {
    /// Samples `B`.
    pub batch: usize,
    /// `[B, J, 3]` joint positions, row-major.
    pub joints: Vec<f32>,
    /// `[B, V, 3]` vertices, row-major.
    pub vertices: Vec<f32>,
}

/// The trained decoder of one subject, ready for inference on the host.
/// See the [module docs](self).
#[derive(Debug, Clone)]
pub struct HostDecoder {
    layout: DecoderLayout,
    num_vertices: usize,
    pose: Option<HostPoseCorrective>,
    /// `M + dM_beta + b2`, `[3V]`.
    rest_base: Vec<f32>,
    skeleton: HostSkeleton,
    weights: Arc<SparseSkinningWeights>,
}

impl HostDecoder {
    /// Evaluates the identity-only correctives of `decoder` once and copies
    /// its pose corrective to the host. `rig` is the template the decoder
    /// was built for (`HandModel::rig_data`).
    ///
    /// # Panics
    /// If `rig` has other vertex or joint counts than the decoder.
    pub fn new(decoder: &HandDecoder, rig: &RigData) -> Self {
        Self::with_identity(decoder, rig, decoder.identity_correctives())
    }

    /// [`HostDecoder::new`] with the identity-only correctives already
    /// evaluated (`decoder.identity_correctives()`, e.g. kept by a loaded
    /// run), so they are not computed a second time.
    ///
    /// # Panics
    /// If `rig` has other vertex or joint counts than the decoder.
    pub fn with_identity(
        decoder: &HandDecoder,
        rig: &RigData,
        identity: IdentityCorrectives,
    ) -> Self {
        let (nv, nj) = (decoder.num_vertices(), decoder.num_joints());
        assert_eq!(
            rig.template_vertices.len(),
            nv,
            "HostDecoder::new: the rig has {} vertices, the decoder {nv}",
            rig.template_vertices.len()
        );
        assert_eq!(
            rig.parents.len(),
            nj,
            "HostDecoder::new: the rig has {} joints, the decoder {nj}",
            rig.parents.len()
        );
        let skeleton_corrective: Option<Vec<[f64; 3]>> = identity.skeleton.map(|s| {
            let mut ds: Vec<[f64; 3]> = host_f32(s)
                .chunks_exact(3)
                .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
                .collect();
            decoder
                .skeleton_form()
                .apply_host(&mut ds, &rig.parents, &rig.local_translations());
            ds
        });
        let skeleton = HostSkeleton::new(rig, skeleton_corrective.as_deref());
        let mut rest_base: Vec<f32> = rig
            .template_vertices
            .iter()
            .flat_map(|p| p.map(|c| c as f32))
            .collect();
        if let Some(m) = identity.identity_vertex {
            for (r, d) in rest_base.iter_mut().zip(host_f32(m)) {
                *r += d;
            }
        }
        let weights = match identity.skinning_weights {
            Some(w) => {
                let dense: Vec<f64> = host_f32(w).into_iter().map(f64::from).collect();
                Arc::new(SparseSkinningWeights::from_dense(&dense, nv, nj))
            }
            None => Arc::new(SparseSkinningWeights::from_dense(
                &rig.skinning_weights,
                nv,
                nj,
            )),
        };
        let pose = decoder.pose_vertex.as_ref().map(|mlp| {
            let (w1, b1, d_in, hidden) = linear_to_host(&mlp.fc1);
            let (w2, b2, k2, n2) = linear_to_host(&mlp.fc2);
            assert_eq!((k2, n2), (hidden, 3 * nv), "pose corrective shapes");
            for (r, b) in rest_base.iter_mut().zip(&b2) {
                *r += b;
            }
            HostPoseCorrective {
                w1,
                b1,
                d_in,
                w2: PackedMatrix::pack(&w2, hidden, n2),
            }
        });
        Self {
            layout: decoder.layout(),
            num_vertices: nv,
            pose,
            rest_base,
            skeleton,
            weights,
        }
    }

    /// Number of template vertices `V`.
    pub fn num_vertices(&self) -> usize {
        self.num_vertices
    }

    /// Number of joints `J`.
    pub fn num_joints(&self) -> usize {
        self.skeleton.num_joints()
    }

    /// Poses the refined hand for `batch` pose vectors.
    ///
    /// # Shapes
    /// - theta: `[B, 28]` row-major (radians)
    /// - returns: [`HostHand`] (joints `[B, J, 3]`, vertices `[B, V, 3]`, mm)
    pub fn decode(&self, theta: &[f32], batch: usize, root: HostRoot) -> HostHand {
        assert!(batch > 0, "decode: batch must be at least 1");
        assert_eq!(
            theta.len(),
            batch * NUM_DOF,
            "theta: expected [B, 28] = {} values, got {}",
            batch * NUM_DOF,
            theta.len()
        );
        let (nv, nj) = (self.num_vertices, self.num_joints());
        // 1. Euler angles.
        let euler: Vec<Vec<[f64; 3]>> = theta
            .chunks_exact(NUM_DOF)
            .map(|t| euler_from_theta_f64(&t.iter().map(|&a| a as f64).collect::<Vec<_>>()))
            .collect();
        // 2. Rest mesh M + dM_beta + dM_theta.
        let rest = match &self.pose {
            Some(p) => {
                let x: Vec<f32> = match self.layout {
                    DecoderLayout::Paper => theta.to_vec(),
                    DecoderLayout::Reference => euler
                        .iter()
                        .flat_map(|e| e.iter().flat_map(|a| a.map(|v| v as f32)))
                        .collect(),
                };
                assert_eq!(x.len(), batch * p.d_in, "pose corrective input");
                let hidden = p.b1.len();
                let mut h = vec![0.0f32; batch * hidden];
                for (xb, hb) in x.chunks_exact(p.d_in).zip(h.chunks_exact_mut(hidden)) {
                    hb.copy_from_slice(&p.b1);
                    for (&xi, wi) in xb.iter().zip(p.w1.chunks_exact(hidden)) {
                        for (hc, &w) in hb.iter_mut().zip(wi) {
                            *hc += xi * w;
                        }
                    }
                    for hc in hb.iter_mut() {
                        *hc = hc.max(0.0);
                    }
                }
                p.w2.affine(&h, batch, &self.rest_base)
            }
            None => self.rest_base.repeat(batch),
        };
        // 3. Forward kinematics and the skinning transforms.
        let mut skin = vec![0.0f32; batch * nj * TRANSFORM_LEN];
        let mut joints = Vec::with_capacity(batch * nj * 3);
        for (e, a) in euler.iter().zip(skin.chunks_exact_mut(nj * TRANSFORM_LEN)) {
            let posed = self.skeleton.posed_transforms(e, root);
            self.skeleton.write_skinning_transforms(&posed, a);
            joints.extend(posed.iter().flat_map(|g| translation(g).map(|c| c as f32)));
        }
        // 4. LBS.
        let vertices = skin_vertices_host(&self.weights, &skin, &rest, batch);
        debug_assert_eq!(vertices.len(), batch * nv * 3);
        HostHand {
            batch,
            joints,
            vertices,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::DeepHandMesh;
    use crate::nn::{CorrectiveSwitches, HandDecoderConfig, SkeletonCorrectiveForm};
    use burn::tensor::{DType, Device, Tensor, TensorData};
    use dhm_skin::rng::SplitMix64;
    use dhm_skin::synthetic::random_reference_rig;
    use dhm_skin::{Kernels, Rig, RootMode, euler_from_theta};

    /// The tensor decoder and `pose_hand` (`DeepHandMesh::decode`).
    fn tensor_decode(
        decoder: &HandDecoder,
        rig: &Rig,
        theta: &[f32],
        b: usize,
        root: RootMode,
    ) -> (Vec<f32>, Vec<f32>) {
        let device = Device::flex();
        let theta = Tensor::<2>::from_data(TensorData::new(theta.to_vec(), [b, NUM_DOF]), &device);
        let euler = euler_from_theta(theta.clone());
        let correctives = decoder.forward(theta.clone(), euler.clone());
        let pred = DeepHandMesh::pose_with(
            rig,
            theta,
            euler,
            correctives,
            decoder.skeleton_form(),
            root,
            Kernels::Tensor,
        );
        (host_f32(pred.hand.joints), host_f32(pred.hand.vertices))
    }

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// A random 150-vertex rig: host data, tensors on flex, f32 weights.
    fn random_rig(seed: u64) -> (RigData, Rig, Vec<f32>, Device) {
        let data = random_reference_rig(seed, 150);
        let device = Device::flex();
        let rig = Rig::new(&data, &device, DType::F32).unwrap();
        let template: Vec<f32> = data.skinning_weights.iter().map(|&w| w as f32).collect();
        (data, rig, template, device)
    }

    #[test]
    fn matches_the_tensor_decoder() {
        let nv = 150;
        let (data, rig, template, device) = random_rig(5);
        let mut rng = SplitMix64::new(9);
        let (free, bones) = (
            SkeletonCorrectiveForm::Free,
            SkeletonCorrectiveForm::BoneLength,
        );
        for (layout, switches, form) in [
            (DecoderLayout::Paper, CorrectiveSwitches::paper(), free),
            (DecoderLayout::Reference, CorrectiveSwitches::all(), free),
            (DecoderLayout::Paper, CorrectiveSwitches::none(), free),
            (DecoderLayout::Paper, CorrectiveSwitches::paper(), bones),
        ] {
            device.seed(4);
            // Larger weights than the N(0, 0.01) init, so that every
            // corrective moves the mesh by millimetres.
            let decoder = HandDecoderConfig::new(layout, nv, 32)
                .with_correctives(switches)
                .with_skeleton_form(Some(form))
                .with_init_std(0.05)
                .init(&template, &device);
            let host = HostDecoder::new(&decoder, &data);
            // B = 6: one register block of 4 and two single samples.
            for b in [1usize, 6] {
                let theta: Vec<f32> = (0..b * NUM_DOF)
                    .map(|_| rng.uniform(-1.2, 1.2) as f32)
                    .collect();
                for (root, mode) in [
                    (HostRoot::Identity, RootMode::Identity),
                    (HostRoot::Rest, RootMode::Rest),
                ] {
                    let got = host.decode(&theta, b, root);
                    let (joints, vertices) = tensor_decode(&decoder, &rig, &theta, b, mode);
                    let (dj, dv) = (
                        max_abs_diff(&got.joints, &joints),
                        max_abs_diff(&got.vertices, &vertices),
                    );
                    assert!(
                        dj < 2e-3 && dv < 2e-3,
                        "{layout:?} {switches:?} {form:?} B = {b} {root:?}: joints {dj} mm, vertices {dv} mm"
                    );
                }
            }
        }
    }

    /// In bone-length form the refined rest skeleton keeps the direction of
    /// every finger bone (only lengths change); the free form turns them.
    #[test]
    fn bone_length_form_keeps_finger_bone_directions() {
        let nv = 150;
        let (data, rig, template, device) = random_rig(6);
        let rest = data.rest_joint_positions();
        let zero = vec![0.0f32; NUM_DOF];
        // Largest sine of the angle between refined and template finger
        // bones, and largest change of their lengths (mm).
        let turn_and_stretch = |form| {
            device.seed(8);
            let decoder = HandDecoderConfig::new(DecoderLayout::Paper, nv, 32)
                .with_correctives(CorrectiveSwitches::paper())
                .with_skeleton_form(Some(form))
                .with_init_std(0.05)
                .init(&template, &device);
            let (joints, _) = tensor_decode(&decoder, &rig, &zero, 1, RootMode::Rest);
            let (mut turn, mut stretch) = (0.0f64, 0.0f64);
            for (j, parent) in data.parents.iter().enumerate() {
                let Some(p) = *parent else { continue };
                if data.parents[p].is_none() {
                    continue;
                }
                let a: [f64; 3] = std::array::from_fn(|k| rest[j][k] - rest[p][k]);
                let b: [f64; 3] =
                    std::array::from_fn(|k| (joints[3 * j + k] - joints[3 * p + k]) as f64);
                let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                let cross = [
                    a[1] * b[2] - a[2] * b[1],
                    a[2] * b[0] - a[0] * b[2],
                    a[0] * b[1] - a[1] * b[0],
                ];
                turn = turn.max(norm(cross) / (norm(a) * norm(b)));
                stretch = stretch.max((norm(b) - norm(a)).abs());
            }
            (turn, stretch)
        };
        let (turn, stretch) = turn_and_stretch(SkeletonCorrectiveForm::BoneLength);
        assert!(
            turn < 1e-4,
            "bone-length form turned a finger bone: sin {turn}"
        );
        assert!(
            stretch > 0.05,
            "bone-length form changed no length ({stretch} mm)"
        );
        let (turn, _) = turn_and_stretch(SkeletonCorrectiveForm::Free);
        assert!(turn > 1e-3, "the free form should turn bones: sin {turn}");
    }

    /// Random `W [K, N]`, base `[N]` and `x [B, K]` (every `zero_every`-th
    /// input 0, as after a ReLU), and the packed product `x W + base`.
    fn packed_product_case(
        k: usize,
        n: usize,
        b: usize,
        seed: u64,
        zero_every: usize,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
        let mut rng = SplitMix64::new(seed);
        let w: Vec<f32> = (0..k * n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        let base: Vec<f32> = (0..n).map(|_| rng.uniform(-5.0, 5.0) as f32).collect();
        let x: Vec<f32> = (0..b * k)
            .map(|i| {
                if i % zero_every == 0 {
                    0.0
                } else {
                    rng.uniform(-1.0, 1.0) as f32
                }
            })
            .collect();
        let got = PackedMatrix::pack(&w, k, n).affine(&x, b, &base);
        (w, base, x, got)
    }

    /// Bit for bit: each entry one fused multiply-add after another in the
    /// order of the inputs (zeros skipped for the samples past the last
    /// whole block of `ROWS`, as the kernel does), then the base added.
    #[test]
    fn packed_product_sums_in_input_order() {
        let (k, n, b) = (29, 150, 6);
        let (w, base, x, got) = packed_product_case(k, n, b, 2, 4);
        let whole_blocks = b / ROWS * ROWS;
        for r in 0..b {
            for c in 0..n {
                let mut acc = 0.0f32;
                for i in 0..k {
                    let s = x[r * k + i];
                    if r >= whole_blocks && s == 0.0 {
                        continue;
                    }
                    acc = s.mul_add(w[i * n + c], acc);
                }
                let want = acc + base[c];
                assert_eq!(got[r * n + c].to_bits(), want.to_bits(), "[{r}, {c}]");
            }
        }
    }

    #[test]
    fn packed_product_equals_the_plain_loop() {
        // N not a multiple of the tile, B with a remainder, zeros in x.
        let (k, n, b) = (37, 200, 7);
        let (w, base, x, got) = packed_product_case(k, n, b, 1, 3);
        for r in 0..b {
            for c in 0..n {
                let want: f64 = base[c] as f64
                    + (0..k)
                        .map(|i| x[r * k + i] as f64 * w[i * n + c] as f64)
                        .sum::<f64>();
                let g = got[r * n + c] as f64;
                assert!((g - want).abs() < 1e-4, "[{r}, {c}]: {g} vs {want}");
            }
        }
    }
}

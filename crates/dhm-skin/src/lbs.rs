//! Linear blend skinning.

use std::sync::Arc;

use burn::tensor::{DType, Tensor, TensorData};

use crate::host_lbs::{HostFloat, SparseSkinningWeights, skin_vertices_host};
use crate::kinematics::RigidTransforms;
use crate::rig::Rig;
use crate::tensor_util::assert_shape;

/// Skins vertices with the posed joint transforms and the rig's inverse bind
/// matrices: `T_j = G_j global_pose_inv_j`, `m_v = sum_j w_vj T_j [x_v; 1]`.
/// The inverse bind matrices are those of the unrefined skeleton, so a
/// skeleton corrective moves the skin too (as in the reference).
///
/// The blended per-vertex matrices `sum_j w_vj T_j` are one matmul, then each
/// vertex is transformed by its own matrix (planar layout when the weights
/// are shared by the batch, see `blend_planar`).
///
/// # Shapes
/// - posed: rotations `[B, J, 3, 3]`, translations `[B, J, 3]`
/// - vertices: `[B, V, 3]` rest-pose vertices (template plus offsets), mm
/// - returns: `[B, V, 3]` posed vertices, mm
pub fn linear_blend_skinning(rig: &Rig, posed: &RigidTransforms, vertices: Tensor<3>) -> Tensor<3> {
    let weights = rig.skinning_weights.clone().unsqueeze_dim::<3>(0);
    linear_blend_skinning_with_weights(rig, weights, posed, vertices)
}

/// [`linear_blend_skinning`] with given skinning weights instead of the
/// rig's (the skinning-weight corrective): shared by the batch (`[1, V, J]`)
/// or per sample (`[B, V, J]`).
///
/// # Shapes
/// - weights: `[1, V, J]` or `[B, V, J]`
/// - posed: rotations `[B, J, 3, 3]`, translations `[B, J, 3]`
/// - vertices: `[B, V, 3]`, mm
/// - returns: `[B, V, 3]` posed vertices, mm
pub fn linear_blend_skinning_with_weights(
    rig: &Rig,
    weights: Tensor<3>,
    posed: &RigidTransforms,
    vertices: Tensor<3>,
) -> Tensor<3> {
    let (nj, nv) = (rig.num_joints(), rig.num_vertices());
    assert_shape("vertices", &vertices, [None, Some(nv), Some(3)]);
    assert_shape("weights", &weights, [None, Some(nv), Some(nj)]);
    let [b, _, _] = vertices.dims();
    // 1. Skinning transforms T_j = G_j * inverse_bind_j, as [R | t] rows
    //    (`posed` is shape-checked there).
    let per_joint = skinning_transforms(rig, posed);
    assert_eq!(
        per_joint.dims()[0],
        b,
        "posed: batch must match the vertices' {b}"
    );
    let [bw, _, _] = weights.dims();
    assert!(
        bw == 1 || bw == b,
        "weights: batch {bw} must be 1 or the vertices' batch {b}"
    );
    if bw == 1 {
        // 2-3. Blend and apply, planar layout.
        return blend_planar(weights.reshape([nv, nj]), per_joint, vertices);
    }
    // 2. Blend the [R | t] rows: [B, V, J] x [B, J, 12] -> [B, V, 3, 4].
    let blended = weights.matmul(per_joint).reshape([b, nv, 3, 4]);
    // 3. Apply each vertex's blended matrix to [x; 1].
    let ones = Tensor::<3>::ones([b, nv, 1], (&vertices.device(), vertices.dtype()));
    let homogeneous = Tensor::cat(vec![vertices, ones], 2).reshape([b, nv, 1, 4]);
    (blended * homogeneous).sum_dim(3).reshape([b, nv, 3])
}

/// The skinning transforms `T_j = G_j global_pose_inv_j` as row-major
/// `3 x 4` blocks `[R | t]`.
///
/// # Shapes
/// - posed: rotations `[B, J, 3, 3]`, translations `[B, J, 3]`
/// - returns: `[B, J, 12]`
pub fn skinning_transforms(rig: &Rig, posed: &RigidTransforms) -> Tensor<3> {
    let nj = rig.num_joints();
    let [b, _, _, _] = posed.rotation.dims();
    assert_shape(
        "posed.rotation",
        &posed.rotation,
        [Some(b), Some(nj), Some(3), Some(3)],
    );
    assert_shape(
        "posed.translation",
        &posed.translation,
        [Some(b), Some(nj), Some(3)],
    );
    let skin_rot = posed
        .rotation
        .clone()
        .matmul(rig.inverse_bind_rotation.clone().unsqueeze_dim::<4>(0));
    let skin_tr = posed
        .rotation
        .clone()
        .matmul(rig.inverse_bind_translation.clone().reshape([1, nj, 3, 1]))
        .reshape([b, nj, 3])
        + posed.translation.clone();
    Tensor::cat(vec![skin_rot, skin_tr.unsqueeze_dim::<4>(3)], 3).reshape([b, nj, 12])
}

/// Steps 2-3 of LBS with weights shared by the batch, in planar layout: the
/// twelve blended `[R | t]` entries as planes `[12, B, V]` from one
/// `[12 B, J] x [J, V]` matmul, then `y_r = sum_k A_rk x_k + A_r3` with
/// same-shape products of `[1, B, V]` planes. (Flex runs same-shape
/// elementwise ops ~10x faster per element than broadcasting ones, and a
/// last-axis `cat` slowly: ~40 % less time than the `[B, V, 3, 4]` form at
/// B = 32, V = 12.5k; `examples/profile_ops.rs` in dhm-train.)
///
/// # Shapes
/// - weights: `[V, J]`; per_joint: `[B, J, 12]` (row-major `3 x 4`)
/// - vertices: `[B, V, 3]`; returns `[B, V, 3]`
fn blend_planar(weights: Tensor<2>, per_joint: Tensor<3>, vertices: Tensor<3>) -> Tensor<3> {
    let [b, nj, _] = per_joint.dims();
    let [nv, _] = weights.dims();
    let lhs = per_joint.permute([2, 0, 1]).reshape([12 * b, nj]);
    let blended = lhs.matmul(weights.transpose()).reshape([12, b, nv]);
    let plane = |t: &Tensor<3>, k: usize| t.clone().narrow(0, k, 1);
    let planar = vertices.permute([2, 0, 1]);
    let x = [plane(&planar, 0), plane(&planar, 1), plane(&planar, 2)];
    let rows: Vec<Tensor<3>> = (0..3)
        .map(|r| {
            plane(&blended, 4 * r) * x[0].clone()
                + plane(&blended, 4 * r + 1) * x[1].clone()
                + plane(&blended, 4 * r + 2) * x[2].clone()
                + plane(&blended, 4 * r + 3)
        })
        .collect();
    Tensor::cat(rows, 0).permute([1, 2, 0])
}

/// Host copies of one host-skinning call, for its backward.
#[derive(Debug, Clone)]
pub(crate) enum HostBuffers {
    F32 {
        skin: Arc<Vec<f32>>,
        rest: Arc<Vec<f32>>,
    },
    F64 {
        skin: Arc<Vec<f64>>,
        rest: Arc<Vec<f64>>,
    },
}

/// What [`crate::StagedBackward`] needs to carry the gradient of
/// host-skinned vertices back into the skinning inputs.
#[derive(Debug, Clone)]
pub struct HostSkinningLink {
    /// Skinning transforms `[B, J, 12]` (in the upstream graph).
    pub(crate) skin: Tensor<3>,
    /// Rest vertices `[B, V, 3]` (in the upstream graph).
    pub(crate) rest: Tensor<3>,
    pub(crate) buffers: HostBuffers,
    /// The posed vertices `[B, V, 3]`: a leaf that requires grad.
    pub(crate) leaf: Tensor<3>,
    pub(crate) weights: Arc<SparseSkinningWeights>,
}

fn host_vec<T: burn::tensor::Element, const D: usize>(t: Tensor<D>) -> Vec<T> {
    t.try_into_vec_as::<T>()
        .expect("host_vec: reading a float tensor back to the host")
}

impl HostBuffers {
    /// These buffers' rest vertices skinned by other transforms `skin`
    /// (downloaded in the buffers' precision).
    ///
    /// # Shapes
    /// - skin: `[B, J, 12]`; returns `[B, V, 3]`
    pub(crate) fn skin_rest(&self, weights: &SparseSkinningWeights, skin: Tensor<3>) -> TensorData {
        fn run<T: HostFloat + burn::tensor::Element>(
            weights: &SparseSkinningWeights,
            skin: Tensor<3>,
            rest: &[T],
        ) -> TensorData {
            let b = skin.dims()[0];
            let s = host_vec::<T, 3>(skin);
            let y = skin_vertices_host(weights, &s, rest, b);
            TensorData::new(y, [b, weights.num_vertices(), 3])
        }
        match self {
            Self::F32 { rest, .. } => run::<f32>(weights, skin, rest),
            Self::F64 { rest, .. } => run::<f64>(weights, skin, rest),
        }
    }
}

/// [`linear_blend_skinning`] through the sparse host kernel
/// ([`crate::Kernels::Host`]): downloads the skinning transforms and rest
/// vertices, skins on the host, uploads the result. On an autodiff graph the
/// result is a leaf and the [`HostSkinningLink`] carries what
/// [`crate::StagedBackward`] needs; otherwise the link is `None`.
///
/// # Shapes
/// - posed: rotations `[B, J, 3, 3]`, translations `[B, J, 3]`
/// - vertices: `[B, V, 3]` rest-pose vertices, mm
/// - returns: `[B, V, 3]` posed vertices, mm
pub fn linear_blend_skinning_host(
    rig: &Rig,
    posed: &RigidTransforms,
    vertices: Tensor<3>,
) -> (Tensor<3>, Option<HostSkinningLink>) {
    let nv = rig.num_vertices();
    assert_shape("vertices", &vertices, [None, Some(nv), Some(3)]);
    let [b, _, _] = vertices.dims();
    let skin = skinning_transforms(rig, posed);
    assert_eq!(
        skin.dims()[0],
        b,
        "posed: batch must match the vertices' {b}"
    );
    let (device, dtype) = (vertices.device(), vertices.dtype());
    let weights = rig.sparse_skinning_weights();
    // Skins in the tensors' own precision; `wrap` keeps the host copies.
    fn run<T: HostFloat + burn::tensor::Element>(
        weights: &SparseSkinningWeights,
        skin: &Tensor<3>,
        rest: &Tensor<3>,
        b: usize,
        wrap: impl FnOnce(Arc<Vec<T>>, Arc<Vec<T>>) -> HostBuffers,
    ) -> (TensorData, HostBuffers) {
        let nv = weights.num_vertices();
        let s = host_vec::<T, 3>(skin.clone().detach());
        let r = host_vec::<T, 3>(rest.clone().detach());
        let y = skin_vertices_host(weights, &s, &r, b);
        (
            TensorData::new(y, [b, nv, 3]),
            wrap(Arc::new(s), Arc::new(r)),
        )
    }
    let (posed_host, buffers) = if dtype == DType::F64 {
        run::<f64>(&weights, &skin, &vertices, b, |skin, rest| {
            HostBuffers::F64 { skin, rest }
        })
    } else {
        run::<f32>(&weights, &skin, &vertices, b, |skin, rest| {
            HostBuffers::F32 { skin, rest }
        })
    };
    let out = Tensor::<3>::from_data(posed_host, (&device, dtype));
    if !(skin.is_tracked() || vertices.is_tracked()) {
        return (out, None);
    }
    let leaf = out.require_grad();
    let link = HostSkinningLink {
        skin,
        rest: vertices,
        buffers,
        leaf: leaf.clone(),
        weights,
    };
    (leaf, Some(link))
}

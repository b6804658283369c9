//! The constant data of a rigged template hand, on the host (f64) and as
//! tensors ready for batched kinematics.

use std::sync::Arc;

use burn::tensor::{DType, Device, Int, Tensor, TensorData};

use crate::host_lbs::SparseSkinningWeights;
use crate::mat64::{Mat4, transform_point};
use crate::skeleton::{Skeleton, SkeletonError};

/// A rigged template in f64 host memory, millimetres. Built by `dhm-model`
/// from the reference files; this crate knows nothing of files.
#[derive(Debug, Clone, PartialEq)]
pub struct RigData {
    /// Parent of each joint, `None` for the root. `[J]`
    pub parents: Vec<Option<usize>>,
    /// Rest transform of each joint in its parent's frame. `[J]`
    pub local_pose: Vec<Mat4>,
    /// Rest transform of each joint in model space (`G*_root` is the root's). `[J]`
    pub global_pose: Vec<Mat4>,
    /// Inverse bind matrices (of the unrefined skeleton). `[J]`
    pub global_pose_inv: Vec<Mat4>,
    /// Template vertices `[V][3]`.
    pub template_vertices: Vec<[f64; 3]>,
    /// Dense skinning weights, row-major `[V * J]`.
    pub skinning_weights: Vec<f64>,
}

/// Tensors of one depth level of the skeleton.
#[derive(Debug, Clone)]
pub(crate) struct RigLevel {
    /// Joint ids in this level. `[n]`
    pub joints: Tensor<1, Int>,
    /// Parent positions within the previous level. `[n]`
    pub parent_slots: Tensor<1, Int>,
    /// Local rest rotations. `[n, 3, 3]`
    pub local_rotation: Tensor<3>,
    /// Local rest translations. `[n, 3]`
    pub local_translation: Tensor<2>,
}

/// A rigged template as tensors on one device and float dtype.
#[derive(Debug, Clone)]
pub struct Rig {
    pub(crate) skeleton: Skeleton,
    pub(crate) levels: Vec<RigLevel>,
    /// Level-order position -> joint id inverse permutation. `[J]`
    pub(crate) joint_from_level_order: Tensor<1, Int>,
    pub(crate) root_rest_rotation: Tensor<2>,
    pub(crate) root_rest_translation: Tensor<1>,
    pub(crate) inverse_bind_rotation: Tensor<3>,
    pub(crate) inverse_bind_translation: Tensor<2>,
    pub(crate) template_vertices: Tensor<2>,
    pub(crate) skinning_weights: Tensor<2>,
    /// The same weights on the host, non-zeros only (the host LBS kernel).
    sparse_skinning_weights: Arc<SparseSkinningWeights>,
    /// Rest translation of each joint in its parent's frame (joint order).
    local_translations: Vec<[f64; 3]>,
    num_vertices: usize,
}

fn rotation_part(m: &Mat4) -> [f64; 9] {
    [
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    ]
}

impl Rig {
    /// Uploads a rig to `device` in float `dtype` (`DType::F32` for training,
    /// `DType::F64` for checks). Fails when the parents are not a valid tree.
    ///
    /// # Panics
    /// When the array lengths of `data` disagree with each other (a bug of the caller:
    /// `dhm-model` validates files before building a rig).
    pub fn new(data: &RigData, device: &Device, dtype: DType) -> Result<Self, SkeletonError> {
        let skeleton = Skeleton::new(data.parents.clone())?;
        let nj = skeleton.num_joints();
        let nv = data.template_vertices.len();
        assert_eq!(data.local_pose.len(), nj, "local_pose: one per joint");
        assert_eq!(data.global_pose.len(), nj, "global_pose: one per joint");
        assert_eq!(
            data.global_pose_inv.len(),
            nj,
            "global_pose_inv: one per joint"
        );
        assert_eq!(
            data.skinning_weights.len(),
            nv * nj,
            "skinning_weights: [V * J]"
        );
        let opts = (device, dtype);
        let float = |v: Vec<f64>, shape: Vec<usize>| TensorData::new(v, shape);
        let ints = |v: &[usize]| {
            let v: Vec<i64> = v.iter().map(|&i| i as i64).collect();
            let n = v.len();
            Tensor::<1, Int>::from_data(TensorData::new(v, [n]), device)
        };
        let mut levels = Vec::new();
        let mut level_order = Vec::new();
        for (l, joints) in skeleton.levels().iter().enumerate() {
            let n = joints.len();
            let rot: Vec<f64> = joints
                .iter()
                .flat_map(|&j| rotation_part(&data.local_pose[j]))
                .collect();
            let tr: Vec<f64> = joints
                .iter()
                .flat_map(|&j| (0..3).map(move |i| data.local_pose[j][i][3]))
                .collect();
            let slots = if l == 0 {
                vec![0]
            } else {
                skeleton.parent_slots()[l - 1].clone()
            };
            levels.push(RigLevel {
                joints: ints(joints),
                parent_slots: ints(&slots),
                local_rotation: Tensor::from_data(float(rot, vec![n, 3, 3]), opts),
                local_translation: Tensor::from_data(float(tr, vec![n, 3]), opts),
            });
            level_order.extend_from_slice(joints);
        }
        let mut inverse = vec![0usize; nj];
        for (pos, &j) in level_order.iter().enumerate() {
            inverse[j] = pos;
        }
        let root = skeleton.root();
        let g_root = &data.global_pose[root];
        let inv_rot: Vec<f64> = data
            .global_pose_inv
            .iter()
            .flat_map(rotation_part)
            .collect();
        let inv_tr: Vec<f64> = data
            .global_pose_inv
            .iter()
            .flat_map(|m| (0..3).map(move |i| m[i][3]))
            .collect();
        let verts: Vec<f64> = data.template_vertices.iter().flatten().copied().collect();
        Ok(Self {
            levels,
            joint_from_level_order: ints(&inverse),
            root_rest_rotation: Tensor::from_data(
                float(rotation_part(g_root).to_vec(), vec![3, 3]),
                opts,
            ),
            root_rest_translation: Tensor::from_data(
                float((0..3).map(|i| g_root[i][3]).collect(), vec![3]),
                opts,
            ),
            inverse_bind_rotation: Tensor::from_data(float(inv_rot, vec![nj, 3, 3]), opts),
            inverse_bind_translation: Tensor::from_data(float(inv_tr, vec![nj, 3]), opts),
            template_vertices: Tensor::from_data(float(verts, vec![nv, 3]), opts),
            skinning_weights: Tensor::from_data(
                float(data.skinning_weights.clone(), vec![nv, nj]),
                opts,
            ),
            sparse_skinning_weights: Arc::new(SparseSkinningWeights::from_dense(
                &data.skinning_weights,
                nv,
                nj,
            )),
            local_translations: data.local_translations(),
            skeleton,
            num_vertices: nv,
        })
    }

    /// The joint hierarchy.
    pub fn skeleton(&self) -> &Skeleton {
        &self.skeleton
    }

    /// Number of joints `J`.
    pub fn num_joints(&self) -> usize {
        self.skeleton.num_joints()
    }

    /// Number of template vertices `V`.
    pub fn num_vertices(&self) -> usize {
        self.num_vertices
    }

    /// [`RigData::local_translations`], kept with the tensors (joint order,
    /// mm).
    ///
    /// # Shapes
    /// - returns: `[J][3]`
    pub fn local_translations(&self) -> &[[f64; 3]] {
        &self.local_translations
    }

    /// Template vertices.
    ///
    /// # Shapes
    /// - returns: `[V, 3]`
    pub fn template_vertices(&self) -> Tensor<2> {
        self.template_vertices.clone()
    }

    /// Dense skinning weights.
    ///
    /// # Shapes
    /// - returns: `[V, J]`
    pub fn skinning_weights(&self) -> Tensor<2> {
        self.skinning_weights.clone()
    }

    /// The skinning weights on the host, non-zeros only (shared, cheap to
    /// clone).
    pub fn sparse_skinning_weights(&self) -> Arc<SparseSkinningWeights> {
        Arc::clone(&self.sparse_skinning_weights)
    }

    /// The device the rig lives on.
    pub fn device(&self) -> Device {
        self.template_vertices.device()
    }

    /// The float dtype of the rig's tensors.
    pub fn dtype(&self) -> DType {
        self.template_vertices.dtype()
    }
}

impl RigData {
    /// Rest translation of each joint in its parent's frame (translation
    /// columns of `local_pose`; for the root, its model-space position). `[J][3]`
    pub fn local_translations(&self) -> Vec<[f64; 3]> {
        self.local_pose
            .iter()
            .map(|m| [m[0][3], m[1][3], m[2][3]])
            .collect()
    }

    /// Rest joint positions (translation columns of `global_pose`). `[J][3]`
    pub fn rest_joint_positions(&self) -> Vec<[f64; 3]> {
        self.global_pose
            .iter()
            .map(|m| transform_point(m, [0.0; 3]))
            .collect()
    }
}

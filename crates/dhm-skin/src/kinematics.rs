//! Batched rigid transforms and forward kinematics.

use burn::tensor::Tensor;

use crate::euler::rotation_from_euler;
use crate::rig::Rig;
use crate::tensor_util::assert_shape;

/// A batch of rigid transforms `x -> R x + t`, one per joint.
#[derive(Debug, Clone)]
pub struct RigidTransforms {
    /// Rotations. `[B, J, 3, 3]`
    pub rotation: Tensor<4>,
    /// Translations (mm). `[B, J, 3]`
    pub translation: Tensor<3>,
}

impl RigidTransforms {
    /// Joint positions: the translation columns.
    ///
    /// # Shapes
    /// - returns: `[B, J, 3]`
    pub fn positions(&self) -> Tensor<3> {
        self.translation.clone()
    }
}

/// How the root (wrist) global transform is chosen in [`forward_kinematics`].
#[derive(Debug, Clone)]
pub enum RootTransform {
    /// `G_root = R(euler_root)`: the output lives in the wrist frame (the
    /// reference code's test/demo mode).
    Identity,
    /// `G_root = G*_root R(euler_root)`: model space, the rest pose of the file.
    Rest,
    /// `G_root = [R | t] G*_root R(euler_root)`: a rigid motion on top of the
    /// rest root, e.g. the Kabsch alignment of training mode.
    Rigid {
        /// `[B, 3, 3]`
        rotation: Tensor<3>,
        /// `[B, 3]`
        translation: Tensor<2>,
    },
}

/// Global joint transforms by traversing the hierarchy one depth level at a
/// time: `G_c = G_p (L*_c R(euler_c))`, with the refined local transform
/// `L*_c = L_c + [0 | dS_c]` (the skeleton corrective adds to the local
/// translations; the root's row of `dS` is unused, as in the reference).
///
/// With `euler = None` this is the refined rest pose `G*`.
///
/// # Shapes
/// - skeleton_corrective: `[B, J, 3]` mm
/// - euler: `[B, J, 3]` radians, or `None` for the rest pose
/// - returns: rotations `[B, J, 3, 3]`, translations `[B, J, 3]`
pub fn forward_kinematics(
    rig: &Rig,
    skeleton_corrective: Tensor<3>,
    euler: Option<Tensor<3>>,
    root: &RootTransform,
) -> RigidTransforms {
    let nj = rig.num_joints();
    assert_shape(
        "skeleton_corrective",
        &skeleton_corrective,
        [None, Some(nj), Some(3)],
    );
    let [b, _, _] = skeleton_corrective.dims();
    let joint_rotation = euler.map(|e| {
        assert_shape("euler", &e, [Some(b), Some(nj), Some(3)]);
        rotation_from_euler(e)
    });

    // 1. The root.
    let root_level = &rig.levels[0];
    let root_rot_e = joint_rotation
        .as_ref()
        .map(|r| r.clone().select(1, root_level.joints.clone()));
    let rest_rot = rig
        .root_rest_rotation
        .clone()
        .reshape([1, 1, 3, 3])
        .expand([b, 1, 3, 3]);
    let rest_tr = rig
        .root_rest_translation
        .clone()
        .reshape([1, 1, 3])
        .expand([b, 1, 3]);
    let (mut rot, mut tr): (Tensor<4>, Tensor<3>) = match root {
        RootTransform::Identity => {
            let eye = Tensor::<2>::from_data(
                burn::tensor::TensorData::new(
                    vec![1.0f64, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    [3, 3],
                ),
                (&rig.device(), rig.dtype()),
            );
            (
                eye.reshape([1, 1, 3, 3]).expand([b, 1, 3, 3]),
                Tensor::zeros([b, 1, 3], (&rig.device(), rig.dtype())),
            )
        }
        RootTransform::Rest => (rest_rot, rest_tr),
        RootTransform::Rigid {
            rotation,
            translation,
        } => {
            assert_shape("root rotation", rotation, [Some(b), Some(3), Some(3)]);
            assert_shape("root translation", translation, [Some(b), Some(3)]);
            let x = rotation.clone().unsqueeze_dim::<4>(1);
            let r = x.clone().matmul(rest_rot);
            let t = x.matmul(rest_tr.unsqueeze_dim::<4>(3)).reshape([b, 1, 3])
                + translation.clone().reshape([b, 1, 3]);
            (r, t)
        }
    };
    if let Some(re) = root_rot_e {
        rot = rot.matmul(re);
    }
    let mut rotations = vec![rot.clone()];
    let mut translations = vec![tr.clone()];

    // 2. Each further level from its parents in the level above.
    for level in &rig.levels[1..] {
        let n = level.local_rotation.dims()[0];
        let parent_rot = rot.select(1, level.parent_slots.clone());
        let parent_tr = tr.select(1, level.parent_slots.clone());
        let local_tr = level.local_translation.clone().unsqueeze_dim::<3>(0)
            + skeleton_corrective.clone().select(1, level.joints.clone());
        let mut local_rot = level
            .local_rotation
            .clone()
            .unsqueeze_dim::<4>(0)
            .expand([b, n, 3, 3]);
        if let Some(r) = &joint_rotation {
            local_rot = local_rot.matmul(r.clone().select(1, level.joints.clone()));
        }
        rot = parent_rot.clone().matmul(local_rot);
        tr = parent_rot
            .matmul(local_tr.unsqueeze_dim::<4>(3))
            .reshape([b, n, 3])
            + parent_tr;
        rotations.push(rot.clone());
        translations.push(tr.clone());
    }

    // 3. Back from level order to joint order.
    RigidTransforms {
        rotation: Tensor::cat(rotations, 1).select(1, rig.joint_from_level_order.clone()),
        translation: Tensor::cat(translations, 1).select(1, rig.joint_from_level_order.clone()),
    }
}

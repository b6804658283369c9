//! Pose loss: L1 distance between forward-kinematics joints and the
//! ground-truth joints.

use burn::tensor::Tensor;

use crate::config::PoseReduction;

/// Pose loss `L_pose`.
///
/// - [`PoseReduction::Reference`]: `mean(|p - p*| * valid)` over all
///   `B*J*3` entries; invalid joints contribute 0 but count in the denominator.
/// - [`PoseReduction::Paper`]: per sample `1/J sum_j valid_j ||p_j - p*_j||_1`,
///   mean over the batch (invalid joints contribute 0, `J` counts all joints),
///   which equals 3x the reference value.
///
/// `valid` is a float weight per joint (1 = annotated, 0 = missing; the
/// reference multiplies by it). No gradient flows to `target` or `valid`
/// unless the caller tracks them.
///
/// # Shapes
/// - `joints`: `[B, J, 3]` (mm)
/// - `target`: `[B, J, 3]` (mm)
/// - `valid`: `[B, J]`
/// - output: `[1]`
pub fn pose_loss(
    joints: Tensor<3>,
    target: Tensor<3>,
    valid: Tensor<2>,
    reduction: PoseReduction,
) -> Tensor<1> {
    let [b, j, c] = joints.dims();
    assert_eq!(
        c,
        3,
        "pose_loss: joints must be [B, J, 3], got {:?}",
        joints.dims()
    );
    assert_eq!(
        target.dims(),
        [b, j, 3],
        "pose_loss: target must match joints [B, J, 3] = {:?}",
        [b, j, 3]
    );
    assert_eq!(
        valid.dims(),
        [b, j],
        "pose_loss: valid must be [B, J] = {:?}",
        [b, j]
    );
    let abs = (joints - target).abs();
    let valid = valid.unsqueeze_dim::<3>(2);
    match reduction {
        PoseReduction::Reference => (abs * valid).mean(),
        PoseReduction::Paper => (abs.sum_dim(2) * valid).sum().div_scalar((b * j) as f64),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::{Rng, check_gradient, scalar, tensor};

    #[test]
    fn hand_computed_values() {
        // B = 1, J = 2: joint 0 off by (1, -2, 3), joint 1 off by (4, 0, 0) but invalid.
        let joints = tensor(&[1.0, -2.0, 3.0, 4.0, 0.0, 0.0], [1, 2, 3]);
        let target = tensor(&[0.0; 6], [1, 2, 3]);
        let valid = tensor(&[1.0, 0.0], [1, 2]);
        // Reference: (1 + 2 + 3) / 6 = 1.
        let r = scalar(pose_loss(
            joints.clone(),
            target.clone(),
            valid.clone(),
            PoseReduction::Reference,
        ));
        assert!((r - 1.0).abs() < 1e-12, "{r}");
        // Paper: (1 + 2 + 3) / J = 3.
        let p = scalar(pose_loss(joints, target, valid, PoseReduction::Paper));
        assert!((p - 3.0).abs() < 1e-12, "{p}");
    }

    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = Rng::new(1);
        let (b, j) = (2, 4);
        let x = rng.vec(b * j * 3, -10.0, 10.0);
        let t = rng.vec(b * j * 3, -10.0, 10.0);
        let v: Vec<f64> = (0..b * j).map(|i| (i % 3 != 0) as u8 as f64).collect();
        for reduction in [PoseReduction::Reference, PoseReduction::Paper] {
            check_gradient(
                &x,
                [b, j, 3],
                |x| pose_loss(x, tensor(&t, [b, j, 3]), tensor(&v, [b, j]), reduction),
                1e-6,
                1e-7,
            );
        }
    }

    #[test]
    #[should_panic(expected = "valid must be [B, J]")]
    fn wrong_valid_shape_panics() {
        let x = tensor(&[0.0; 6], [1, 2, 3]);
        pose_loss(
            x.clone(),
            x,
            tensor(&[1.0; 3], [1, 3]),
            PoseReduction::Reference,
        );
    }
}

//! Pose vector -> Euler angles -> rotation matrices.

use burn::tensor::Tensor;

use crate::mat64::{Mat3, mul3};
use crate::skeleton::{NUM_DOF, NUM_JOINTS, dof_entries};
use crate::tensor_util::{assert_shape, constant_like};

/// Scatters the 28-DOF pose vector into the `[22, 3]` Euler array through the
/// DOF mask (disabled entries are 0). Linear, so it is one matmul with a
/// constant 0/1 selection matrix.
///
/// # Shapes
/// - theta: `[B, 28]` radians
/// - returns: `[B, 22, 3]` Euler angles (x, y, z) per joint
pub fn euler_from_theta(theta: Tensor<2>) -> Tensor<3> {
    assert_shape("theta", &theta, [None, Some(NUM_DOF)]);
    let [b, _] = theta.dims();
    let mut select = vec![0.0; NUM_DOF * NUM_JOINTS * 3];
    for (k, (j, a)) in dof_entries().into_iter().enumerate() {
        select[k * NUM_JOINTS * 3 + j * 3 + a] = 1.0;
    }
    let select = constant_like(select, [NUM_DOF, NUM_JOINTS * 3], &theta);
    theta.matmul(select).reshape([b, NUM_JOINTS, 3])
}

/// Rotation matrices of Euler angles, `R = Rz(z) Ry(y) Rx(x)` (x applied first).
///
/// # Shapes
/// - euler: `[B, J, 3]` radians (x, y, z)
/// - returns: `[B, J, 3, 3]`
pub fn rotation_from_euler(euler: Tensor<3>) -> Tensor<4> {
    assert_shape("euler", &euler, [None, None, Some(3)]);
    let [b, j, _] = euler.dims();
    let c = euler.clone().cos();
    let s = euler.sin();
    let axis = |t: &Tensor<3>, a: usize| t.clone().slice([0..b, 0..j, a..a + 1]);
    let (cx, cy, cz) = (axis(&c, 0), axis(&c, 1), axis(&c, 2));
    let (sx, sy, sz) = (axis(&s, 0), axis(&s, 1), axis(&s, 2));
    // Rz Ry Rx, written out.
    let r00 = cz.clone() * cy.clone();
    let r01 = cz.clone() * sy.clone() * sx.clone() - sz.clone() * cx.clone();
    let r02 = cz.clone() * sy.clone() * cx.clone() + sz.clone() * sx.clone();
    let r10 = sz.clone() * cy.clone();
    let r11 = sz.clone() * sy.clone() * sx.clone() + cz.clone() * cx.clone();
    let r12 = sz * sy.clone() * cx.clone() - cz * sx.clone();
    let r20 = sy.neg();
    let r21 = cy.clone() * sx;
    let r22 = cy * cx;
    Tensor::cat(vec![r00, r01, r02, r10, r11, r12, r20, r21, r22], 2).reshape([b, j, 3, 3])
}

/// `R = Rz(z) Ry(y) Rx(x)`.
pub fn rotation_from_euler_f64(e: [f64; 3]) -> Mat3 {
    let (sx, cx) = e[0].sin_cos();
    let (sy, cy) = e[1].sin_cos();
    let (sz, cz) = e[2].sin_cos();
    let rx = [[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]];
    let ry = [[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]];
    let rz = [[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]];
    mul3(&rz, &mul3(&ry, &rx))
}

/// Theta `[28]` -> Euler `[22][3]` through the DOF mask.
pub fn euler_from_theta_f64(theta: &[f64]) -> Vec<[f64; 3]> {
    assert_eq!(theta.len(), 28, "theta: expected 28 values");
    let mut e = vec![[0.0; 3]; 22];
    for (k, (j, a)) in dof_entries().into_iter().enumerate() {
        e[j][a] = theta[k];
    }
    e
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::euler::rotation_from_euler_f64;
    use burn::tensor::{Device, TensorData};

    #[test]
    fn theta_lands_on_the_enabled_entries() {
        let device = Device::flex();
        let theta: Vec<f32> = (0..28).map(|k| k as f32 + 1.0).collect();
        let theta = Tensor::<2>::from_data(TensorData::new(theta, [1, 28]), &device);
        let e = euler_from_theta(theta).try_into_vec_as::<f32>().unwrap();
        assert_eq!(e[3 + 2], 1.0, "joint 1 z is theta[0]");
        assert_eq!(e[6 + 2], 2.0, "joint 2 z is theta[1]");
        assert_eq!(&e[9..12], &[3.0, 4.0, 5.0], "joint 3 x y z");
        assert_eq!(e[6 * 3 + 2], 9.0, "joint 6 z is theta[8]");
        assert_eq!(e[20 * 3 + 2], 28.0);
        assert_eq!(e.iter().filter(|&&v| v == 0.0).count(), 66 - 28);
    }

    #[test]
    fn rotation_matches_the_reference_and_golden_values() {
        let device = Device::flex();
        let angles = [[0.3f64, -0.7, 1.1], [0.0, 0.0, std::f64::consts::FRAC_PI_2]];
        let flat: Vec<f32> = angles.iter().flatten().map(|&v| v as f32).collect();
        let r = rotation_from_euler(Tensor::<3>::from_data(
            TensorData::new(flat, [1, 2, 3]),
            &device,
        ));
        let r = r.try_into_vec_as::<f32>().unwrap();
        for (i, a) in angles.iter().enumerate() {
            let expected = rotation_from_euler_f64(*a);
            for k in 0..9 {
                assert!((r[i * 9 + k] as f64 - expected[k / 3][k % 3]).abs() < 1e-6);
            }
        }
        // 90 degrees about z maps x to y: first column (0, 1, 0).
        let col0 = [r[9], r[12], r[15]];
        for (got, want) in col0.iter().zip([0.0, 1.0, 0.0]) {
            assert!((got - want).abs() < 1e-6, "Rz(90) x -> y, got {col0:?}");
        }
    }
}

//! The L2 regulariser of the correctives: the supplement trains its
//! low-resolution model (792 vertices) with L2 norms on `dS_beta`,
//! `dM_beta` and `dM_theta`. The supplement gives no weight or reduction;
//! this one is `sum_c mean_{b,i} ||d_c[b, i]||^2` (mm^2) over the
//! correctives present, times [`crate::CorrectiveL2Config::weight`].

use burn::tensor::Tensor;

/// The correctives the regulariser reads (each `None` when the decoder has
/// no such corrective).
#[derive(Debug, Clone, Default)]
pub struct CorrectiveInputs {
    /// `[B, J, 3]` skeleton corrective `dS_beta` (mm).
    pub skeleton: Option<Tensor<3>>,
    /// `[B, V, 3]` identity vertex corrective `dM_beta` (mm).
    pub identity_vertex: Option<Tensor<3>>,
    /// `[B, V, 3]` pose vertex corrective `dM_theta` (mm).
    pub pose_vertex: Option<Tensor<3>>,
}

/// `mean_{b,i} ||d[b, i]||^2`: the mean squared length of the offsets of
/// one corrective (mm^2).
///
/// # Shapes
/// - d: `[B, N, 3]`; returns `[1]`
pub fn mean_squared_norm(d: Tensor<3>) -> Tensor<1> {
    let [b, n, c] = d.dims();
    assert_eq!(c, 3, "d: expected [B, N, 3], got [{b}, {n}, {c}]");
    d.powi_scalar(2).sum().div_scalar((b * n) as f64)
}

/// `sum_c mean_{b,i} ||d_c[b, i]||^2` over the correctives present
/// (unweighted), `None` when none is present.
///
/// # Shapes
/// - as [`CorrectiveInputs`]; returns `[1]`
pub fn corrective_l2(inputs: &CorrectiveInputs) -> Option<Tensor<1>> {
    [
        &inputs.skeleton,
        &inputs.identity_vertex,
        &inputs.pose_vertex,
    ]
    .into_iter()
    .flatten()
    .map(|d| mean_squared_norm(d.clone()))
    .reduce(|a, b| a + b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::{Rng, check_gradient, scalar, tensor};

    #[test]
    fn golden_value_of_a_tiny_case() {
        // Offsets (1, 2, 2) and (0, 0, 0): lengths^2 9 and 0, mean 4.5.
        let s = tensor(&[1.0, 2.0, 2.0, 0.0, 0.0, 0.0], [1, 2, 3]);
        assert!((scalar(mean_squared_norm(s.clone())) - 4.5).abs() < 1e-12);
        // Two batch rows of one vertex (3, 0, 4) and (0, 1, 0): 25 and 1.
        let m = tensor(&[3.0, 0.0, 4.0, 0.0, 1.0, 0.0], [2, 1, 3]);
        let both = CorrectiveInputs {
            skeleton: Some(s),
            identity_vertex: None,
            pose_vertex: Some(m),
        };
        assert!((scalar(corrective_l2(&both).unwrap()) - (4.5 + 13.0)).abs() < 1e-12);
        assert!(corrective_l2(&CorrectiveInputs::default()).is_none());
    }

    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = Rng::new(41);
        let x = rng.vec(2 * 5 * 3, -3.0, 3.0);
        check_gradient(&x, [2, 5, 3], mean_squared_norm, 1e-6, 1e-6);
        let y = rng.vec(2 * 5 * 3, -3.0, 3.0);
        let other = tensor(&y, [2, 5, 3]);
        check_gradient(
            &x,
            [2, 5, 3],
            |x| {
                corrective_l2(&CorrectiveInputs {
                    skeleton: None,
                    identity_vertex: Some(x),
                    pose_vertex: Some(other.clone()),
                })
                .unwrap()
            },
            1e-6,
            1e-6,
        );
    }

    #[test]
    #[should_panic(expected = "expected [B, N, 3]")]
    fn wrong_shape_is_refused() {
        mean_squared_norm(tensor(&[0.0; 4], [1, 2, 2]));
    }
}

//! Depth-map loss: Smooth-L1 between rendered and ground-truth depth maps on
//! the pixels where both are defined.

use burn::tensor::Tensor;

use crate::config::DepthReduction;

/// Depth-map loss `L_depth`.
///
/// Per pixel `smooth_l1(D - D*)` with transition `beta_mm`
/// (`0.5 x^2 / beta` for `|x| < beta`, else `|x| - 0.5 beta`), multiplied by
/// the mask `D != 0 AND D* != 0` (0 = background; the mask carries no
/// gradient).
/// - [`DepthReduction::Reference`]: average over the `C` views, then mean over
///   all `B*H*W` pixels, i.e. `sum / (B*C*H*W)`.
/// - [`DepthReduction::MaskedMean`]: `sum / (number of masked pixels)`, 0 when
///   no pixel is masked.
///
/// # Shapes
/// - `rendered`: `[B, C, H, W]` (camera z, mm)
/// - `target`: `[B, C, H, W]` (mm)
/// - output: `[1]`
pub fn depth_loss(
    rendered: Tensor<4>,
    target: Tensor<4>,
    beta_mm: f64,
    reduction: DepthReduction,
) -> Tensor<1> {
    assert_eq!(
        rendered.dims(),
        target.dims(),
        "depth_loss: rendered {:?} and target {:?} must both be [B, C, H, W]",
        rendered.dims(),
        target.dims()
    );
    assert!(
        beta_mm > 0.0,
        "depth_loss: beta_mm must be > 0, got {beta_mm}"
    );
    let mask = rendered
        .clone()
        .not_equal_elem(0.0)
        .bool_and(target.clone().not_equal_elem(0.0));
    let diff = rendered - target.detach();
    let abs = diff.clone().abs();
    let quadratic = diff.square().mul_scalar(0.5 / beta_mm);
    let linear = abs.clone().sub_scalar(0.5 * beta_mm);
    let per_pixel = linear
        .mask_where(abs.lower_elem(beta_mm), quadratic)
        .mask_fill(mask.clone().bool_not(), 0.0);
    match reduction {
        DepthReduction::Reference => per_pixel.mean(),
        DepthReduction::MaskedMean => {
            let count = per_pixel
                .ones_like()
                .mask_fill(mask.bool_not(), 0.0)
                .sum()
                .clamp_min(1.0);
            per_pixel.sum() / count
        }
    }
}

/// Host Smooth-L1 `(value, d value / dx)` of one difference `x` (mm), the
/// per-pixel term of [`depth_loss`]: `(0.5 x^2 / beta, x / beta)` for
/// `|x| < beta`, else `(|x| - 0.5 beta, sign x)`.
pub fn smooth_l1_and_derivative(x: f64, beta_mm: f64) -> (f64, f64) {
    let abs = x.abs();
    if abs < beta_mm {
        (0.5 * x * x / beta_mm, x / beta_mm)
    } else {
        (abs - 0.5 * beta_mm, if x > 0.0 { 1.0 } else { -1.0 })
    }
}

/// [`depth_loss`] from its per-pixel sum formed elsewhere (e.g. by the
/// renderer's host pass, `dhm_raster::render_depth_pixel_objective` with
/// [`smooth_l1_and_derivative`] on the masked pixels): `sum / (B*C*H*W)`
/// ([`DepthReduction::Reference`]) or `sum / max(masked, 1)`
/// ([`DepthReduction::MaskedMean`]; 0 when no pixel is masked, as `sum` is).
///
/// # Shapes
/// - `sum`: `[1]`, `Σ smooth_l1(D - D*)` over the `masked` pixels where
///   both maps are non-zero; `pixels = B*C*H*W`;
/// - output: `[1]`
pub fn depth_loss_from_pixel_sum(
    sum: Tensor<1>,
    masked: usize,
    pixels: usize,
    reduction: DepthReduction,
) -> Tensor<1> {
    assert_eq!(
        sum.dims(),
        [1],
        "depth_loss_from_pixel_sum: sum must be [1]"
    );
    assert!(
        pixels > 0 && masked <= pixels,
        "depth_loss_from_pixel_sum: need 0 <= masked ({masked}) <= pixels ({pixels}), pixels > 0"
    );
    let count = match reduction {
        DepthReduction::Reference => pixels,
        DepthReduction::MaskedMean => masked.max(1),
    };
    sum.div_scalar(count as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::{Rng, check_gradient, scalar, tensor};

    #[test]
    fn hand_computed_values() {
        // B = 1, C = 2, 1 x 3 pixels.
        // view 0: diffs 0.5 (quadratic: 0.125), 3 (linear: 2.5), gt background.
        // view 1: rendered background, diff -2 (linear: 1.5), both background.
        let rendered = tensor(&[500.5, 503.0, 500.0, 0.0, 498.0, 0.0], [1, 2, 1, 3]);
        let target = tensor(&[500.0, 500.0, 0.0, 500.0, 500.0, 0.0], [1, 2, 1, 3]);
        let sum = 0.125 + 2.5 + 1.5;
        let r = scalar(depth_loss(
            rendered.clone(),
            target.clone(),
            1.0,
            DepthReduction::Reference,
        ));
        // Reference: mean over views then over B*H*W = sum / 6.
        assert!((r - sum / 6.0).abs() < 1e-12, "{r}");
        let m = scalar(depth_loss(
            rendered,
            target,
            1.0,
            DepthReduction::MaskedMean,
        ));
        assert!((m - sum / 3.0).abs() < 1e-12, "{m}");
    }

    #[test]
    fn host_smooth_l1_matches_tensor_terms_and_pixel_sum_reductions() {
        // Same example as `hand_computed_values`, summed on the host.
        let pairs = [(500.5, 500.0), (503.0, 500.0), (498.0, 500.0)];
        let sum: f64 = pairs
            .iter()
            .map(|(d, t)| smooth_l1_and_derivative(d - t, 1.0).0)
            .sum();
        assert!((sum - (0.125 + 2.5 + 1.5)).abs() < 1e-12, "{sum}");
        assert_eq!(smooth_l1_and_derivative(0.5, 1.0), (0.125, 0.5));
        assert_eq!(smooth_l1_and_derivative(-3.0, 1.0), (2.5, -1.0));
        // At |x| = beta the linear branch, as in `depth_loss`.
        assert_eq!(smooth_l1_and_derivative(1.0, 1.0), (0.5, 1.0));
        // Central differences of the value (tolerance 1e-7).
        for x in [-2.7, -0.4, 0.0, 0.3, 1.9] {
            let h = 1e-6;
            let fd = (smooth_l1_and_derivative(x + h, 1.0).0
                - smooth_l1_and_derivative(x - h, 1.0).0)
                / (2.0 * h);
            assert!(
                (fd - smooth_l1_and_derivative(x, 1.0).1).abs() < 1e-7,
                "x = {x}"
            );
        }
        let rendered = tensor(&[500.5, 503.0, 500.0, 0.0, 498.0, 0.0], [1, 2, 1, 3]);
        let target = tensor(&[500.0, 500.0, 0.0, 500.0, 500.0, 0.0], [1, 2, 1, 3]);
        for reduction in [DepthReduction::Reference, DepthReduction::MaskedMean] {
            let from_sum = scalar(depth_loss_from_pixel_sum(
                tensor(&[sum], [1]),
                3,
                6,
                reduction,
            ));
            let direct = scalar(depth_loss(rendered.clone(), target.clone(), 1.0, reduction));
            assert!(
                (from_sum - direct).abs() < 1e-12,
                "{reduction:?}: {from_sum} vs {direct}"
            );
        }
        assert_eq!(
            scalar(depth_loss_from_pixel_sum(
                tensor(&[0.0], [1]),
                0,
                6,
                DepthReduction::MaskedMean
            )),
            0.0
        );
    }

    #[test]
    fn no_foreground_gives_zero() {
        let zeros = tensor(&[0.0; 4], [1, 1, 2, 2]);
        let other = tensor(&[1.0; 4], [1, 1, 2, 2]);
        for reduction in [DepthReduction::Reference, DepthReduction::MaskedMean] {
            assert_eq!(
                scalar(depth_loss(zeros.clone(), other.clone(), 1.0, reduction)),
                0.0
            );
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = Rng::new(2);
        let n = 2 * 2 * 3 * 3;
        // Differences away from the kink at |x| = beta and from 0 depth.
        let target: Vec<f64> = (0..n)
            .map(|i| {
                if i % 5 == 0 {
                    0.0
                } else {
                    rng.uniform(400.0, 600.0)
                }
            })
            .collect();
        let rendered: Vec<f64> = target
            .iter()
            .enumerate()
            .map(|(i, t)| {
                let offset = if i % 2 == 0 {
                    rng.uniform(0.1, 0.8)
                } else {
                    rng.uniform(1.5, 4.0)
                };
                if *t == 0.0 {
                    550.0
                } else {
                    t + offset * if i % 3 == 0 { -1.0 } else { 1.0 }
                }
            })
            .collect();
        for reduction in [DepthReduction::Reference, DepthReduction::MaskedMean] {
            check_gradient(
                &rendered,
                [2, 2, 3, 3],
                |x| depth_loss(x, tensor(&target, [2, 2, 3, 3]), 1.0, reduction),
                1e-6,
                1e-6,
            );
        }
    }
}

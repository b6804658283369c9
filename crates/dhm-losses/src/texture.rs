//! The supplement's texture consistency loss on UV textures, on the host:
//! both textures are blurred (a box average), each `P x P` patch of each
//! channel is normalised to zero mean and unit deviation (the normalised
//! cross-correlation's per-patch normalisation), and
//! `L_tex = mean_{t in δ} |N(T)_t - N(T*)_t|` over the texels `δ` seen in
//! `T` (and present in `T*`). The normalisation makes the loss blind to a
//! per-patch gain and bias, so views of different exposure and colour
//! balance compare. Value and `∂L/∂T` come from one pass; the caller
//! carries the texel gradient on to the vertices (`dhm_raster::texture`).
//!
//! [`texture_consistency_loss`] visits only the texels of the patches that
//! count (a view sees a few thousand of the texture's 65k), blurring each
//! on demand; [`texture_consistency_loss_reference`] is the plain version
//! over whole textures, which the tests compare it with.
//!
//! Textures are row-major `[S * S]` RGB.

use serde::{Deserialize, Serialize};

use crate::LossError;

/// Settings of the texture consistency loss.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TextureLossConfig {
    /// Patch side `P` (texels). Default 8 (the supplement).
    pub patch: usize,
    /// Box-blur radius (texels; 1 = 3 x 3). Default 1.
    pub blur_radius: usize,
    /// Added in quadrature to each patch's deviation, so flat patches do
    /// not divide by ~0. Default 0.01 (colours in `[0, 1]`).
    pub eps: f64,
    /// Patches with fewer texels in `δ` are left out. Default 16.
    pub min_patch_texels: usize,
}

impl Default for TextureLossConfig {
    fn default() -> Self {
        Self {
            patch: 8,
            blur_radius: 1,
            eps: 0.01,
            min_patch_texels: 16,
        }
    }
}

impl TextureLossConfig {
    /// Checks value ranges.
    pub fn validate(&self) -> Result<(), LossError> {
        let bad = |field, value: String, reason| {
            Err(LossError::InvalidConfig {
                field,
                value,
                reason,
            })
        };
        if self.patch < 2 {
            return bad("texture.patch", self.patch.to_string(), "must be >= 2");
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return bad(
                "texture.eps",
                self.eps.to_string(),
                "must be finite and > 0",
            );
        }
        if self.min_patch_texels < 2 {
            return bad(
                "texture.min_patch_texels",
                self.min_patch_texels.to_string(),
                "must be >= 2",
            );
        }
        Ok(())
    }
}

/// The average of each masked texel's masked neighbours within `radius`
/// (itself included); 0 off the mask.
///
/// # Shapes
/// - x, mask: `[S * S]`; returns `[S * S]`
pub fn masked_box_blur(x: &[[f64; 3]], mask: &[bool], size: usize, radius: usize) -> Vec<[f64; 3]> {
    assert_eq!(x.len(), size * size, "x: expected [S * S]");
    assert_eq!(mask.len(), size * size, "mask: expected [S * S]");
    let mut out = vec![[0.0; 3]; x.len()];
    for y in 0..size {
        for xi in 0..size {
            let t = y * size + xi;
            if !mask[t] {
                continue;
            }
            let mut acc = [0.0; 3];
            let mut n = 0usize;
            for s in neighbours(xi, y, size, radius) {
                if mask[s] {
                    n += 1;
                    for c in 0..3 {
                        acc[c] += x[s][c];
                    }
                }
            }
            out[t] = acc.map(|a| a / n as f64);
        }
    }
    out
}

/// The transpose of [`masked_box_blur`] applied to `g` (its backward).
fn masked_box_blur_transpose(
    g: &[[f64; 3]],
    mask: &[bool],
    size: usize,
    radius: usize,
) -> Vec<[f64; 3]> {
    let mut out = vec![[0.0; 3]; g.len()];
    for y in 0..size {
        for xi in 0..size {
            let t = y * size + xi;
            if !mask[t] {
                continue;
            }
            let n = neighbours(xi, y, size, radius).filter(|&s| mask[s]).count();
            for s in neighbours(xi, y, size, radius) {
                if mask[s] {
                    for c in 0..3 {
                        out[s][c] += g[t][c] / n as f64;
                    }
                }
            }
        }
    }
    out
}

fn neighbours(x: usize, y: usize, size: usize, radius: usize) -> impl Iterator<Item = usize> {
    let (x0, x1) = (x.saturating_sub(radius), (x + radius).min(size - 1));
    let (y0, y1) = (y.saturating_sub(radius), (y + radius).min(size - 1));
    (y0..=y1).flat_map(move |yy| (x0..=x1).map(move |xx| yy * size + xx))
}

/// The texels of each `P x P` patch that are in `mask`, patches with at
/// least `min` of them.
fn patches(mask: &[bool], size: usize, p: usize, min: usize) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    for py in (0..size).step_by(p) {
        for px in (0..size).step_by(p) {
            let texels: Vec<usize> = (py..(py + p).min(size))
                .flat_map(|y| (px..(px + p).min(size)).map(move |x| y * size + x))
                .filter(|&t| mask[t])
                .collect();
            if texels.len() >= min {
                out.push(texels);
            }
        }
    }
    out
}

/// Normalises one patch's values `x`, per channel: `(x - mean) /
/// sqrt(var + eps^2)`; returns the normalised values and the deviations.
fn normalise(x: &[[f64; 3]], eps: f64) -> (Vec<[f64; 3]>, [f64; 3]) {
    let n = x.len() as f64;
    let mut mean = [0.0; 3];
    for v in x {
        for c in 0..3 {
            mean[c] += v[c] / n;
        }
    }
    let mut var = [0.0; 3];
    for v in x {
        for c in 0..3 {
            var[c] += (v[c] - mean[c]).powi(2) / n;
        }
    }
    let sd = var.map(|v| (v + eps * eps).sqrt());
    let y = x
        .iter()
        .map(|v| std::array::from_fn(|c| (v[c] - mean[c]) / sd[c]))
        .collect();
    (y, sd)
}

/// The texture consistency loss of one texture `T` against the reference
/// `T*` and its gradient `∂L/∂T` (0 off the mask). `δ = visible ∧
/// target_valid`; `None` when no patch has enough texels in `δ`.
///
/// Works on the counted patches' texels only; the same value as
/// [`texture_consistency_loss_reference`] (the same sums in the same
/// order) and the same gradient up to the order of its last sums.
///
/// # Shapes
/// - texture, visible, target, target_valid: `[S * S]`; gradient `[S * S]`
pub fn texture_consistency_loss(
    texture: &[[f64; 3]],
    visible: &[bool],
    target: &[[f64; 3]],
    target_valid: &[bool],
    size: usize,
    config: &TextureLossConfig,
) -> Option<(f64, Vec<[f64; 3]>)> {
    let n = size * size;
    let mask = loss_mask(texture, visible, target, target_valid, n);
    let (r, p) = (config.blur_radius, config.patch);
    // The counted patches' texels, in the reference's order (patches
    // row-major, texels row-major within each).
    let mut texels: Vec<usize> = Vec::new();
    let mut groups: Vec<std::ops::Range<usize>> = Vec::new();
    for py in (0..size).step_by(p) {
        for px in (0..size).step_by(p) {
            let start = texels.len();
            for y in py..(py + p).min(size) {
                texels.extend(
                    (px..(px + p).min(size))
                        .map(|x| y * size + x)
                        .filter(|&t| mask[t]),
                );
            }
            if texels.len() - start >= config.min_patch_texels {
                groups.push(start..texels.len());
            } else {
                texels.truncate(start);
            }
        }
    }
    if texels.is_empty() {
        return None;
    }
    // Each counted texel's blurred values and masked-neighbour count.
    let mut bt = Vec::with_capacity(texels.len());
    let mut bs = Vec::with_capacity(texels.len());
    let mut counts = Vec::with_capacity(texels.len());
    for &t in &texels {
        let (mut at, mut as_, mut k) = ([0.0; 3], [0.0; 3], 0usize);
        for s in neighbours(t % size, t / size, size, r) {
            if mask[s] {
                k += 1;
                for c in 0..3 {
                    at[c] += texture[s][c];
                    as_[c] += target[s][c];
                }
            }
        }
        bt.push(at.map(|a| a / k as f64));
        bs.push(as_.map(|a| a / k as f64));
        counts.push(k);
    }
    let denom = (3 * texels.len()) as f64;
    let mut value = 0.0;
    let mut g_blur = vec![[0.0; 3]; texels.len()];
    let mut g = Vec::new();
    for range in &groups {
        let (yt, sd) = normalise(&bt[range.clone()], config.eps);
        let (ys, _) = normalise(&bs[range.clone()], config.eps);
        let m = range.len() as f64;
        for c in 0..3 {
            g.clear();
            for (a, b) in yt.iter().zip(&ys) {
                let d = a[c] - b[c];
                value += d.abs();
                g.push(l1_subgradient(d) / denom);
            }
            let mean_g = g.iter().sum::<f64>() / m;
            let mean_gy = g.iter().zip(&yt).map(|(gi, y)| gi * y[c]).sum::<f64>() / m;
            for (k, gb) in g_blur[range.clone()].iter_mut().enumerate() {
                gb[c] = (g[k] - mean_g - yt[k][c] * mean_gy) / sd[c];
            }
        }
    }
    // Through the blur: each counted texel's gradient shared among its
    // masked neighbours.
    let mut grad = vec![[0.0; 3]; n];
    for ((&t, gb), &k) in texels.iter().zip(&g_blur).zip(&counts) {
        for s in neighbours(t % size, t / size, size, r) {
            if mask[s] {
                for c in 0..3 {
                    grad[s][c] += gb[c] / k as f64;
                }
            }
        }
    }
    Some((value / denom, grad))
}

/// `δ = visible ∧ target_valid`, after checking that every input is
/// `[S * S]` (`n` texels).
fn loss_mask(
    texture: &[[f64; 3]],
    visible: &[bool],
    target: &[[f64; 3]],
    target_valid: &[bool],
    n: usize,
) -> Vec<bool> {
    for (what, len) in [
        ("texture", texture.len()),
        ("visible", visible.len()),
        ("target", target.len()),
        ("target_valid", target_valid.len()),
    ] {
        assert_eq!(len, n, "{what}: expected [S * S] = {n}");
    }
    visible
        .iter()
        .zip(target_valid)
        .map(|(&a, &b)| a && b)
        .collect()
}

/// `d/dd |d|`, with the subgradient 0 at 0 (`signum` gives 1 there).
fn l1_subgradient(d: f64) -> f64 {
    if d > 0.0 {
        1.0
    } else if d < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// [`texture_consistency_loss`] computed plainly over whole textures: the
/// blur of every masked texel, the patches' texels gathered by a scan, the
/// blur's transpose over the whole texture. The reference the fast path
/// is tested against.
///
/// # Shapes
/// - as [`texture_consistency_loss`]
pub fn texture_consistency_loss_reference(
    texture: &[[f64; 3]],
    visible: &[bool],
    target: &[[f64; 3]],
    target_valid: &[bool],
    size: usize,
    config: &TextureLossConfig,
) -> Option<(f64, Vec<[f64; 3]>)> {
    let n = size * size;
    let mask = loss_mask(texture, visible, target, target_valid, n);
    let r = config.blur_radius;
    let bt = masked_box_blur(texture, &mask, size, r);
    let bs = masked_box_blur(target, &mask, size, r);
    let groups = patches(&mask, size, config.patch, config.min_patch_texels);
    let count: usize = groups.iter().map(Vec::len).sum();
    if count == 0 {
        return None;
    }
    let denom = (3 * count) as f64;
    let mut value = 0.0;
    let mut g_blur = vec![[0.0; 3]; n];
    for texels in &groups {
        let gather = |x: &[[f64; 3]]| -> Vec<[f64; 3]> { texels.iter().map(|&t| x[t]).collect() };
        let (yt, sd) = normalise(&gather(&bt), config.eps);
        let (ys, _) = normalise(&gather(&bs), config.eps);
        let m = texels.len() as f64;
        for c in 0..3 {
            // ∂L/∂N(T) = sign / denom, then through the normalisation:
            // ∂L/∂x = (g - mean g - y mean(g y)) / sd.
            let g: Vec<f64> = yt
                .iter()
                .zip(&ys)
                .map(|(a, b)| {
                    let d = a[c] - b[c];
                    value += d.abs();
                    l1_subgradient(d) / denom
                })
                .collect();
            let mean_g = g.iter().sum::<f64>() / m;
            let mean_gy = g.iter().zip(&yt).map(|(gi, y)| gi * y[c]).sum::<f64>() / m;
            for (k, &t) in texels.iter().enumerate() {
                g_blur[t][c] = (g[k] - mean_g - yt[k][c] * mean_gy) / sd[c];
            }
        }
    }
    Some((
        value / denom,
        masked_box_blur_transpose(&g_blur, &mask, size, r),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::Rng;

    fn random_texture(rng: &mut Rng, n: usize) -> Vec<[f64; 3]> {
        (0..n)
            .map(|_| {
                [
                    rng.uniform(0.0, 1.0),
                    rng.uniform(0.0, 1.0),
                    rng.uniform(0.0, 1.0),
                ]
            })
            .collect()
    }

    #[test]
    fn blur_golden_and_its_transpose() {
        // 3 x 3, mask without the corner (2, 2): the centre averages 8
        // texels, corner (0, 0) its 4 neighbours.
        let x: Vec<[f64; 3]> = (0..9).map(|i| [i as f64, 0.0, 1.0]).collect();
        let mut mask = vec![true; 9];
        mask[8] = false;
        let b = masked_box_blur(&x, &mask, 3, 1);
        assert!((b[4][0] - (0.0 + 1.0 + 2.0 + 3.0 + 4.0 + 5.0 + 6.0 + 7.0) / 8.0).abs() < 1e-12);
        assert!((b[0][0] - (0.0 + 1.0 + 3.0 + 4.0) / 4.0).abs() < 1e-12);
        assert_eq!(b[8], [0.0; 3]);
        assert_eq!(b[4][2], 1.0);
        // <B x, g> = <x, B^T g> for random x, g.
        let mut rng = Rng::new(2);
        let (x, g) = (random_texture(&mut rng, 9), random_texture(&mut rng, 9));
        let bx = masked_box_blur(&x, &mask, 3, 1);
        let btg = masked_box_blur_transpose(&g, &mask, 3, 1);
        let dot = |a: &[[f64; 3]], b: &[[f64; 3]]| -> f64 {
            a.iter()
                .zip(b)
                .map(|(p, q)| p[0] * q[0] + p[1] * q[1] + p[2] * q[2])
                .sum()
        };
        assert!((dot(&bx, &g) - dot(&x, &btg)).abs() < 1e-12);
    }

    #[test]
    fn zero_for_a_gain_and_bias_per_patch_and_positive_otherwise() {
        let mut rng = Rng::new(5);
        let size = 16;
        let target = random_texture(&mut rng, size * size);
        let valid = vec![true; size * size];
        // Each 8 x 8 patch with its own gain and bias (a camera's exposure
        // and colour balance) compares equal; the blur is per patch too
        // only inside, so use blur radius 0 here.
        let config = TextureLossConfig {
            blur_radius: 0,
            ..TextureLossConfig::default()
        };
        let scaled: Vec<[f64; 3]> = target
            .iter()
            .enumerate()
            .map(|(t, c)| {
                let patch = (t / size / 8) * 2 + (t % size) / 8;
                let (gain, bias) = (0.6 + 0.2 * patch as f64, 0.05 * patch as f64);
                c.map(|v| gain * v + bias)
            })
            .collect();
        // The eps term makes the normalisation only nearly scale-free.
        let (l, _) =
            texture_consistency_loss(&scaled, &valid, &target, &valid, size, &config).unwrap();
        assert!(l < 0.02, "{l}");
        let other = random_texture(&mut rng, size * size);
        let (l, _) =
            texture_consistency_loss(&other, &valid, &target, &valid, size, &config).unwrap();
        assert!(l > 0.5, "{l}");
        let (l, g) =
            texture_consistency_loss(&target, &valid, &target, &valid, size, &config).unwrap();
        assert_eq!(l, 0.0);
        assert!(g.iter().flatten().all(|&x| x == 0.0));
    }

    #[test]
    fn too_few_texels_give_none() {
        let size = 8;
        let t = vec![[0.5; 3]; size * size];
        let mut visible = vec![false; size * size];
        visible[..10].iter_mut().for_each(|v| *v = true);
        let valid = vec![true; size * size];
        let c = TextureLossConfig::default();
        assert!(texture_consistency_loss(&t, &visible, &t, &valid, size, &c).is_none());
    }

    #[test]
    fn gradient_matches_f64_finite_differences() {
        let mut rng = Rng::new(8);
        let size = 12;
        let n = size * size;
        let (t, target) = (random_texture(&mut rng, n), random_texture(&mut rng, n));
        let visible: Vec<bool> = (0..n).map(|_| rng.uniform(0.0, 1.0) < 0.85).collect();
        let valid: Vec<bool> = (0..n).map(|_| rng.uniform(0.0, 1.0) < 0.95).collect();
        let config = TextureLossConfig {
            patch: 6,
            min_patch_texels: 8,
            ..TextureLossConfig::default()
        };
        let f = |x: &[[f64; 3]]| {
            texture_consistency_loss(x, &visible, &target, &valid, size, &config).unwrap()
        };
        let (_, g) = f(&t);
        let step = 1e-7;
        let mut compared = 0;
        for k in 0..n {
            for c in 0..3 {
                let (mut p, mut m) = (t.clone(), t.clone());
                p[k][c] += step;
                m[k][c] -= step;
                let fd = (f(&p).0 - f(&m).0) / (2.0 * step);
                // |.| has a kink at 0: random data keeps away from it.
                assert!(
                    (fd - g[k][c]).abs() < 1e-5 * (1.0 + fd.abs()),
                    "texel {k} channel {c}: fd {fd} vs {}",
                    g[k][c]
                );
                if g[k][c].abs() > 1e-4 {
                    compared += 1;
                }
            }
        }
        assert!(compared > n, "too few non-trivial comparisons: {compared}");
    }

    /// The fast path against the plain one: the same value bit for bit,
    /// the same gradient up to summation order, on random textures with
    /// holes, several patch sizes and blur radii, and a size off the patch
    /// grid.
    #[test]
    fn the_fast_path_equals_the_reference() {
        let mut rng = Rng::new(12);
        for (size, patch, radius, seen) in [(16, 8, 1, 0.6), (21, 6, 2, 0.8), (32, 8, 0, 0.3)] {
            let n = size * size;
            let (t, target) = (random_texture(&mut rng, n), random_texture(&mut rng, n));
            let visible: Vec<bool> = (0..n).map(|_| rng.uniform(0.0, 1.0) < seen).collect();
            let valid: Vec<bool> = (0..n).map(|_| rng.uniform(0.0, 1.0) < 0.9).collect();
            let config = TextureLossConfig {
                patch,
                blur_radius: radius,
                min_patch_texels: 10,
                ..TextureLossConfig::default()
            };
            let (v, g) = texture_consistency_loss(&t, &visible, &target, &valid, size, &config)
                .expect("enough texels");
            let (vr, gr) =
                texture_consistency_loss_reference(&t, &visible, &target, &valid, size, &config)
                    .expect("enough texels");
            assert_eq!(v, vr, "size {size}: value");
            let scale = gr.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
            assert!(scale > 0.0);
            for (a, b) in g.iter().flatten().zip(gr.iter().flatten()) {
                assert!((a - b).abs() <= 1e-12 * scale, "size {size}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn bad_config_is_refused() {
        let c = TextureLossConfig {
            patch: 1,
            ..TextureLossConfig::default()
        };
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("texture.patch")
        );
        assert!(TextureLossConfig::default().validate().is_ok());
    }
}

//! Label-preserving augmentation of the encoder's input crop: an in-plane
//! rotation, a zoom and a shift of the crop, and a per-channel colour gain.
//!
//! Why no label changes: the encoder predicts the 28 finger angles only (the
//! wrist has no degree of freedom, the root is Kabsch-aligned onto the
//! ground-truth joints), the joint and depth targets live in world space and
//! in the render views' own cameras, never in the input camera. A rotation
//! of the crop about its centre is the image of the same hand seen by the
//! camera rolled about its viewing ray, a zoom is a longer or shorter focal
//! length, a shift is another crop box: each is another plausible view of the
//! same pose, so the targets stay as they are.
//!
//! Geometry (integer pixel centres, as in [`crate::crop`]): with the grid
//! centre `c = ((W - 1) / 2, (H - 1) / 2)`, the augmented crop shows at
//! `q = c + t + s R(a) (p - c)` what the crop showed at `p`
//! ([`AugmentDraw::augmented_from_crop`]); it is sampled bilinearly, black
//! outside the crop (OpenCV's constant border, like the crop itself).
//!
//! Draws are a pure function of `(seed, step, sample)`, so a resumed run sees
//! the same augmented images as an uninterrupted one.

use serde::{Deserialize, Serialize};

use crate::crop::{Affine2, ImageSize, apply_affine, bilinear_footprint, invert_affine};
use crate::synth::SynthRng;

/// Ranges of the augmentation, each drawn uniformly per sample and step.
/// All zero (the [`Default`]) is no augmentation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Augmentation {
    /// In-plane rotation in `[-rotation_deg, rotation_deg]` degrees.
    pub rotation_deg: f64,
    /// Zoom factor in `[1 - scale, 1 + scale]` (`scale < 1`).
    pub scale: f64,
    /// Shift of each axis in `[-translation, translation]` times the crop's
    /// width (height).
    pub translation: f64,
    /// Gain of each colour channel in `[1 - colour, 1 + colour]`; the result
    /// is clamped to `[0, 1]`.
    pub colour: f64,
}

impl Default for Augmentation {
    fn default() -> Self {
        Self::none()
    }
}

impl Augmentation {
    /// No augmentation.
    pub const fn none() -> Self {
        Self {
            rotation_deg: 0.0,
            scale: 0.0,
            translation: 0.0,
            colour: 0.0,
        }
    }

    /// Rotation +-30 degrees, zoom 0.85-1.15, shift +-8 % of the crop,
    /// colour gains 0.8-1.2: ranges of the kind the authors' hand pose code
    /// uses (rotation, scale, colour), plus a small shift for the crop box,
    /// which here comes from the ground-truth joints.
    pub const fn standard() -> Self {
        Self {
            rotation_deg: 30.0,
            scale: 0.15,
            translation: 0.08,
            colour: 0.2,
        }
    }

    /// Whether every range is zero.
    pub fn is_none(&self) -> bool {
        *self == Self::none()
    }

    /// Checks the ranges: finite, non-negative, `scale < 1`, `colour <= 1`.
    pub fn validate(&self) -> Result<(), String> {
        let all = [
            ("rotation_deg", self.rotation_deg),
            ("scale", self.scale),
            ("translation", self.translation),
            ("colour", self.colour),
        ];
        for (name, v) in all {
            if !v.is_finite() || v < 0.0 {
                return Err(format!(
                    "augmentation {name} must be finite and >= 0, got {v}"
                ));
            }
        }
        if self.scale >= 1.0 {
            return Err(format!(
                "augmentation scale must be < 1, got {}",
                self.scale
            ));
        }
        if self.colour > 1.0 {
            return Err(format!(
                "augmentation colour must be <= 1, got {}",
                self.colour
            ));
        }
        Ok(())
    }

    /// The draw of `(seed, step, sample)`.
    pub fn draw(&self, seed: u64, step: u64, sample: usize, size: ImageSize) -> AugmentDraw {
        let mut rng = SynthRng::new(
            seed ^ 0xa06e_0000_0000_0000,
            step.wrapping_mul(0x9e37_79b9_7f4a_7c15)
                .wrapping_add(sample as u64),
        );
        AugmentDraw {
            angle_rad: rng.symmetric(self.rotation_deg).to_radians(),
            scale: 1.0 + rng.symmetric(self.scale),
            shift: [
                rng.symmetric(self.translation) * size.width as f64,
                rng.symmetric(self.translation) * size.height as f64,
            ],
            gain: [
                1.0 + rng.symmetric(self.colour),
                1.0 + rng.symmetric(self.colour),
                1.0 + rng.symmetric(self.colour),
            ],
        }
    }
}

/// One drawn augmentation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AugmentDraw {
    /// Rotation `a` (radians; positive turns +x towards +y, i.e. clockwise
    /// on screen with y down).
    pub angle_rad: f64,
    /// Zoom `s` (> 1 shows the hand larger).
    pub scale: f64,
    /// Shift `t` (pixels).
    pub shift: [f64; 2],
    /// Per-channel colour gain (RGB).
    pub gain: [f64; 3],
}

impl AugmentDraw {
    /// The identity draw.
    pub const IDENTITY: Self = Self {
        angle_rad: 0.0,
        scale: 1.0,
        shift: [0.0, 0.0],
        gain: [1.0; 3],
    };

    /// `augmented_from_crop`: `q = c + t + s R(a) (p - c)` with `c` the
    /// centre of the pixel grid.
    pub fn augmented_from_crop(&self, size: ImageSize) -> Affine2 {
        let c = [
            0.5 * (size.width as f64 - 1.0),
            0.5 * (size.height as f64 - 1.0),
        ];
        let (sin, cos) = self.angle_rad.sin_cos();
        let (a, b, d, e) = (
            self.scale * cos,
            -self.scale * sin,
            self.scale * sin,
            self.scale * cos,
        );
        [
            [a, b, c[0] + self.shift[0] - a * c[0] - b * c[1]],
            [d, e, c[1] + self.shift[1] - d * c[0] - e * c[1]],
        ]
    }
}

/// Applies `draw` to a `[3, H, W]` image with values in `[0, 1]`: the warp
/// of [`AugmentDraw::augmented_from_crop`] (bilinear, black outside), then
/// the colour gains, clamped to `[0, 1]`.
///
/// # Shapes
/// - image: `[3, size.height, size.width]`, row-major planes
/// - returns the same shape
///
/// # Panics
/// If `image.len() != 3 * W * H` or the draw's zoom is not positive.
pub fn augment_chw(image: &[f32], size: ImageSize, draw: &AugmentDraw) -> Vec<f32> {
    let (w, h) = (size.width as usize, size.height as usize);
    assert_eq!(image.len(), 3 * w * h, "image must be [3, {h}, {w}]");
    assert!(
        draw.scale > 0.0,
        "zoom must be positive, got {}",
        draw.scale
    );
    let crop_from_augmented = invert_affine(&draw.augmented_from_crop(size))
        .expect("a rotation and a positive zoom are invertible");
    let plane = w * h;
    let mut out = vec![0f32; 3 * plane];
    for j in 0..h {
        for i in 0..w {
            let [x, y] = apply_affine(&crop_from_augmented, [i as f64, j as f64]);
            let mut acc = [0f64; 3];
            for (si, sj, wgt) in bilinear_footprint(x, y) {
                if wgt == 0.0 || si < 0 || sj < 0 || si >= w as i64 || sj >= h as i64 {
                    continue;
                }
                let src = sj as usize * w + si as usize;
                for (ch, a) in acc.iter_mut().enumerate() {
                    *a += wgt * image[ch * plane + src] as f64;
                }
            }
            for (ch, a) in acc.iter().enumerate() {
                out[ch * plane + j * w + i] = (a * draw.gain[ch]).clamp(0.0, 1.0) as f32;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn size(w: u32, h: u32) -> ImageSize {
        ImageSize {
            width: w,
            height: h,
        }
    }

    /// A `[3, h, w]` test image whose channel `c` at `(i, j)` is
    /// `(c + 1) * (1 + i + w j) / (4 w h)`, all in `(0, 1)`.
    fn ramp(w: usize, h: usize) -> Vec<f32> {
        let mut v = vec![0f32; 3 * w * h];
        for c in 0..3 {
            for p in 0..w * h {
                v[c * w * h + p] = ((c + 1) * (1 + p)) as f32 / (4 * w * h) as f32;
            }
        }
        v
    }

    #[test]
    fn the_identity_draw_returns_the_image_unchanged() {
        let img = ramp(5, 4);
        assert_eq!(augment_chw(&img, size(5, 4), &AugmentDraw::IDENTITY), img);
        let none = Augmentation::none().draw(3, 9, 2, size(5, 4));
        assert_eq!(none, AugmentDraw::IDENTITY);
        assert!(Augmentation::default().is_none());
    }

    #[test]
    fn a_quarter_turn_permutes_the_pixels_about_the_grid_centre() {
        // 4 x 4 grid, centre (1.5, 1.5): a = +90 degrees maps p to
        // q = c + R(90)(p - c) = (1.5 - (y - 1.5), 1.5 + (x - 1.5)) = (3 - y, x).
        let (w, h) = (4usize, 4usize);
        let img = ramp(w, h);
        let draw = AugmentDraw {
            angle_rad: std::f64::consts::FRAC_PI_2,
            ..AugmentDraw::IDENTITY
        };
        let out = augment_chw(&img, size(4, 4), &draw);
        for c in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    let (qx, qy) = (3 - y, x);
                    let got = out[c * 16 + qy * w + qx];
                    let want = img[c * 16 + y * w + x];
                    assert!(
                        (got - want).abs() < 1e-6,
                        "c {c} p ({x},{y}): {got} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_zoom_and_shift_have_the_hand_derived_values() {
        // 3 x 1 image, one channel pattern [0.1, 0.5, 0.9] (rows: 1), centre
        // (1, 0). Zoom 2, shift 0: output x samples the crop at 1 + (x - 1) / 2,
        // i.e. 0.5, 1, 1.5: values 0.3, 0.5, 0.7.
        let img: Vec<f32> = [0.1, 0.5, 0.9].repeat(3);
        let draw = AugmentDraw {
            scale: 2.0,
            ..AugmentDraw::IDENTITY
        };
        let out = augment_chw(&img, size(3, 1), &draw);
        for (g, w) in out[..3].iter().zip([0.3f32, 0.5, 0.7]) {
            assert!((g - w).abs() < 1e-6, "{out:?}");
        }
        // Shift +1 pixel: output x samples x - 1: black, 0.1, 0.5.
        let draw = AugmentDraw {
            shift: [1.0, 0.0],
            ..AugmentDraw::IDENTITY
        };
        let out = augment_chw(&img, size(3, 1), &draw);
        assert_eq!(&out[..3], &[0.0, 0.1, 0.5]);
        // Gains scale each channel and clamp at 1.
        let draw = AugmentDraw {
            gain: [2.0, 0.5, 1.0],
            ..AugmentDraw::IDENTITY
        };
        let out = augment_chw(&img, size(3, 1), &draw);
        assert_eq!(out, vec![0.2, 1.0, 1.0, 0.05, 0.25, 0.45, 0.1, 0.5, 0.9]);
    }

    #[test]
    fn a_bright_pixel_moves_where_the_affine_says() {
        let (w, h) = (21usize, 17usize);
        let mut img = vec![0f32; 3 * w * h];
        let p = [6.0, 11.0];
        for c in 0..3 {
            img[c * w * h + 11 * w + 6] = 1.0;
        }
        let draw = AugmentDraw {
            angle_rad: 0.4,
            scale: 1.1,
            shift: [1.5, -2.0],
            gain: [1.0; 3],
        };
        let out = augment_chw(&img, size(21, 17), &draw);
        // The intensity-weighted centroid of the output is the mapped point.
        let (mut sx, mut sy, mut s) = (0.0, 0.0, 0.0);
        for j in 0..h {
            for i in 0..w {
                let v = out[j * w + i] as f64;
                sx += v * i as f64;
                sy += v * j as f64;
                s += v;
            }
        }
        let q = apply_affine(&draw.augmented_from_crop(size(21, 17)), p);
        assert!(s > 0.5);
        assert!(
            (sx / s - q[0]).abs() < 0.35 && (sy / s - q[1]).abs() < 0.35,
            "{q:?}"
        );
    }

    #[test]
    fn draws_are_deterministic_and_within_the_ranges() {
        let aug = Augmentation::standard();
        let s = size(128, 128);
        assert_eq!(aug.draw(1, 5, 3, s), aug.draw(1, 5, 3, s));
        assert_ne!(aug.draw(1, 5, 3, s), aug.draw(1, 5, 4, s));
        assert_ne!(aug.draw(1, 5, 3, s), aug.draw(1, 6, 3, s));
        assert_ne!(aug.draw(1, 5, 3, s), aug.draw(2, 5, 3, s));
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        for step in 0..500 {
            let d = aug.draw(0, step, 0, s);
            assert!(d.angle_rad.abs() <= 30f64.to_radians());
            assert!((0.85..=1.15).contains(&d.scale));
            assert!(d.shift.iter().all(|t| t.abs() <= 0.08 * 128.0));
            assert!(d.gain.iter().all(|g| (0.8..=1.2).contains(g)));
            lo = lo.min(d.angle_rad);
            hi = hi.max(d.angle_rad);
        }
        // The draws spread over the range.
        assert!(lo < -0.4 && hi > 0.4, "{lo} {hi}");
    }

    #[test]
    fn bad_ranges_are_rejected() {
        assert!(Augmentation::standard().validate().is_ok());
        let bad = [
            Augmentation {
                scale: 1.0,
                ..Augmentation::none()
            },
            Augmentation {
                rotation_deg: -1.0,
                ..Augmentation::none()
            },
            Augmentation {
                colour: f64::NAN,
                ..Augmentation::none()
            },
            Augmentation {
                colour: 1.5,
                ..Augmentation::none()
            },
        ];
        for b in bad {
            assert!(b.validate().is_err(), "{b:?}");
        }
    }
}

//! Hand crop geometry: crop box, image-to-crop affine, bilinear warps.
//!
//! **Pixel convention.** Continuous image coordinates `(x, y)`: x to the
//! right, y down, in pixels; pixel `(i, j)` (column `i`, row `j`) covers
//! `[i, i+1) x [j, j+1)` and has its centre at `(i + 0.5, j + 0.5)`. The
//! projected joints of [`crate::krt::CameraCalibration::project`] and the
//! renderer use the same convention. All affines here map continuous
//! coordinates to continuous coordinates, so an output pixel `(i, j)` samples
//! the source at `source_from_crop * (i + 0.5, j + 0.5)`.
//!
//! (The reference code clips the box to `[0, W-1]` and warps with OpenCV,
//! whose pixel centres are at integers; that is a sub-pixel difference from
//! ours, which clips to `[0, W] x [0, H]`.)
//!
//! **Depth maps stored at another resolution** (`w' x h'` instead of the
//! `334 x 512` of `KRT_512`): the crop box is scaled proportionally,
//! `x' = x w'/w`, `y' = y h'/h` ([`scale_crop_box`]), and the crop affine of
//! the scaled box is used for that map.

use serde::{Deserialize, Serialize};

use crate::keypoints::{JOINT_COUNT, JointAnnotation};
use crate::krt::CameraCalibration;
use crate::pickle::DepthMap;

/// A 2x3 affine `[[a, b, c], [d, e, f]]`: `x' = a x + b y + c`, `y' = d x + e y + f`.
pub type Affine2 = [[f64; 3]; 2];

/// Width and height of an image, pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImageSize {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
}

/// An axis-aligned box in continuous image coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CropBox {
    /// Left edge.
    pub x_min: f64,
    /// Top edge.
    pub y_min: f64,
    /// Right edge.
    pub x_max: f64,
    /// Bottom edge.
    pub y_max: f64,
}

impl CropBox {
    /// `x_max - x_min`.
    pub fn width(&self) -> f64 {
        self.x_max - self.x_min
    }
    /// `y_max - y_min`.
    pub fn height(&self) -> f64 {
        self.y_max - self.y_min
    }
}

/// Crop parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CropConfig {
    /// Factor on the joints' bounding-box width and height, about its
    /// centre. Default 1.5 (reference).
    pub box_scale: f64,
    /// Crop size. Default 256 x 256 (reference).
    pub output: ImageSize,
}

impl Default for CropConfig {
    fn default() -> Self {
        Self {
            box_scale: 1.5,
            output: ImageSize {
                width: 256,
                height: 256,
            },
        }
    }
}

/// Projects the valid joints into the camera: `[u, v]` of each valid joint
/// in front of the camera (joints behind it are left out).
pub fn project_valid_joints(
    camera: &CameraCalibration,
    annotation: &JointAnnotation,
) -> Vec<[f64; 2]> {
    (0..JOINT_COUNT)
        .filter(|&j| annotation.valid[j])
        .filter_map(|j| camera.project(annotation.joints[j]))
        .map(|[u, v, _]| [u, v])
        .collect()
}

/// The hand crop box: the 2-D bounding box of `points` (projected valid
/// joints), width and height each scaled by `box_scale` about its centre,
/// clipped to `[0, width] x [0, height]`. `None` when there are no points or
/// the clipped box has no area (e.g. one joint, or all outside the image).
pub fn hand_crop_box(points: &[[f64; 2]], image: ImageSize, box_scale: f64) -> Option<CropBox> {
    let first = points.first()?;
    let (mut x0, mut y0, mut x1, mut y1) = (first[0], first[1], first[0], first[1]);
    for p in points {
        x0 = x0.min(p[0]);
        y0 = y0.min(p[1]);
        x1 = x1.max(p[0]);
        y1 = y1.max(p[1]);
    }
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let (hw, hh) = (0.5 * (x1 - x0) * box_scale, 0.5 * (y1 - y0) * box_scale);
    let b = CropBox {
        x_min: (cx - hw).max(0.0),
        y_min: (cy - hh).max(0.0),
        x_max: (cx + hw).min(image.width as f64),
        y_max: (cy + hh).min(image.height as f64),
    };
    (b.width() > 0.0 && b.height() > 0.0 && b.width().is_finite() && b.height().is_finite())
        .then_some(b)
}

/// The crop of one camera view: the box of the projected valid joints and
/// its `crop_from_image` affine; `None` if fewer than two distinct joints
/// project into the image.
pub fn view_crop(
    camera: &CameraCalibration,
    annotation: &JointAnnotation,
    config: &CropConfig,
) -> Option<(CropBox, Affine2)> {
    let image = ImageSize {
        width: camera.width,
        height: camera.height,
    };
    let b = hand_crop_box(
        &project_valid_joints(camera, annotation),
        image,
        config.box_scale,
    )?;
    Some((b, crop_affine(&b, config.output)))
}

/// The same box in an image of another resolution (proportional scaling).
pub fn scale_crop_box(b: &CropBox, from: ImageSize, to: ImageSize) -> CropBox {
    let sx = to.width as f64 / from.width as f64;
    let sy = to.height as f64 / from.height as f64;
    CropBox {
        x_min: b.x_min * sx,
        y_min: b.y_min * sy,
        x_max: b.x_max * sx,
        y_max: b.y_max * sy,
    }
}

/// `crop_from_image`: maps the box onto `[0, out.width] x [0, out.height]`
/// (continuous to continuous; the box corners go to the crop corners).
pub fn crop_affine(b: &CropBox, out: ImageSize) -> Affine2 {
    let sx = out.width as f64 / b.width();
    let sy = out.height as f64 / b.height();
    [[sx, 0.0, -b.x_min * sx], [0.0, sy, -b.y_min * sy]]
}

/// Inverse of an invertible affine (`None` if singular).
pub fn invert_affine(a: &Affine2) -> Option<Affine2> {
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let (i00, i01, i10, i11) = (a[1][1] / det, -a[0][1] / det, -a[1][0] / det, a[0][0] / det);
    Some([
        [i00, i01, -(i00 * a[0][2] + i01 * a[1][2])],
        [i10, i11, -(i10 * a[0][2] + i11 * a[1][2])],
    ])
}

/// Applies an affine to a point.
pub fn apply_affine(a: &Affine2, p: [f64; 2]) -> [f64; 2] {
    [
        a[0][0] * p[0] + a[0][1] * p[1] + a[0][2],
        a[1][0] * p[0] + a[1][1] * p[1] + a[1][2],
    ]
}

/// Bilinear taps of continuous point `(x, y)`: top-left pixel index and weights.
fn bilinear_taps(x: f64, y: f64) -> (i64, i64, f64, f64) {
    let (sx, sy) = (x - 0.5, y - 0.5);
    let (fx, fy) = (sx.floor(), sy.floor());
    (fx as i64, fy as i64, sx - fx, sy - fy)
}

/// Bilinear sample of an RGB image at continuous `(x, y)`; taps outside the
/// image count as black (OpenCV's constant border). Values in `0..=255`.
pub fn sample_rgb_bilinear(image: &image::RgbImage, x: f64, y: f64) -> [f32; 3] {
    let (w, h) = (image.width() as i64, image.height() as i64);
    let (i0, j0, ax, ay) = bilinear_taps(x, y);
    let mut out = [0.0f64; 3];
    for (di, dj, wgt) in [
        (0, 0, (1.0 - ax) * (1.0 - ay)),
        (1, 0, ax * (1.0 - ay)),
        (0, 1, (1.0 - ax) * ay),
        (1, 1, ax * ay),
    ] {
        let (i, j) = (i0 + di, j0 + dj);
        if wgt == 0.0 || i < 0 || j < 0 || i >= w || j >= h {
            continue;
        }
        let p = image.get_pixel(i as u32, j as u32).0;
        for c in 0..3 {
            out[c] += wgt * p[c] as f64;
        }
    }
    out.map(|v| v as f32)
}

/// Warps an RGB image into a crop, bilinear, black outside the image.
///
/// # Panics
/// If `crop_from_image` is singular (a bug: [`crop_affine`] of a box from
/// [`hand_crop_box`] never is).
///
/// # Shapes
/// Output: `out.height` rows of `out.width` pixels, row-major, values `0..=255`.
pub fn warp_rgb_f32(
    image: &image::RgbImage,
    crop_from_image: &Affine2,
    out: ImageSize,
) -> Vec<[f32; 3]> {
    let image_from_crop =
        invert_affine(crop_from_image).expect("crop_from_image must be invertible");
    let mut pixels = Vec::with_capacity((out.width * out.height) as usize);
    for j in 0..out.height {
        for i in 0..out.width {
            let [x, y] = apply_affine(&image_from_crop, [i as f64 + 0.5, j as f64 + 0.5]);
            pixels.push(sample_rgb_bilinear(image, x, y));
        }
    }
    pixels
}

/// [`warp_rgb_f32`] rounded to 8 bits.
pub fn warp_rgb(
    image: &image::RgbImage,
    crop_from_image: &Affine2,
    out: ImageSize,
) -> image::RgbImage {
    let pixels = warp_rgb_f32(image, crop_from_image, out);
    image::RgbImage::from_fn(out.width, out.height, |i, j| {
        image::Rgb(pixels[(j * out.width + i) as usize].map(|v| v.round().clamp(0.0, 255.0) as u8))
    })
}

/// How depth is resampled (depth 0 = no depth).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum DepthInterpolation {
    /// Bilinear where all four taps are inside the map and non-zero;
    /// otherwise the depth of the pixel containing the point (0 outside the
    /// map). Never blends a surface with the background. Default.
    #[default]
    BilinearIfAllValid,
    /// The depth of the pixel containing the point.
    Nearest,
    /// Plain bilinear with zeros outside, as the reference (`cv2.warpAffine`
    /// `INTER_LINEAR`): blends depth with the 0 background at silhouettes,
    /// giving depths between the hand and 0. For comparison only.
    BilinearBlendingZeros,
}

/// Samples a depth map at continuous `(x, y)`.
pub fn sample_depth(depth: &DepthMap, x: f64, y: f64, mode: DepthInterpolation) -> f32 {
    let (w, h) = (depth.width as i64, depth.height as i64);
    let tap = |i: i64, j: i64| -> Option<f32> {
        (i >= 0 && j >= 0 && i < w && j < h).then(|| depth.depth_mm[(j * w + i) as usize])
    };
    let nearest = || tap(x.floor() as i64, y.floor() as i64).unwrap_or(0.0);
    if mode == DepthInterpolation::Nearest {
        return nearest();
    }
    let (i0, j0, ax, ay) = bilinear_taps(x, y);
    let taps = [
        (tap(i0, j0), (1.0 - ax) * (1.0 - ay)),
        (tap(i0 + 1, j0), ax * (1.0 - ay)),
        (tap(i0, j0 + 1), (1.0 - ax) * ay),
        (tap(i0 + 1, j0 + 1), ax * ay),
    ];
    match mode {
        DepthInterpolation::BilinearIfAllValid => {
            if taps.iter().all(|(d, _)| matches!(d, Some(v) if *v > 0.0)) {
                taps.iter()
                    .map(|(d, wgt)| d.unwrap_or(0.0) as f64 * wgt)
                    .sum::<f64>() as f32
            } else {
                nearest()
            }
        }
        _ => taps
            .iter()
            .map(|(d, wgt)| d.unwrap_or(0.0) as f64 * wgt)
            .sum::<f64>() as f32,
    }
}

/// Warps a depth map into a crop.
///
/// # Panics
/// If `crop_from_depth` is singular (a bug, as for [`warp_rgb_f32`]).
///
/// # Shapes
/// Output: `out.height x out.width`.
pub fn warp_depth(
    depth: &DepthMap,
    crop_from_depth: &Affine2,
    out: ImageSize,
    mode: DepthInterpolation,
) -> DepthMap {
    let depth_from_crop =
        invert_affine(crop_from_depth).expect("crop_from_depth must be invertible");
    let mut values = Vec::with_capacity((out.width * out.height) as usize);
    for j in 0..out.height {
        for i in 0..out.width {
            let [x, y] = apply_affine(&depth_from_crop, [i as f64 + 0.5, j as f64 + 0.5]);
            values.push(sample_depth(depth, x, y, mode));
        }
    }
    DepthMap {
        width: out.width as usize,
        height: out.height as usize,
        depth_mm: values,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const IMAGE: ImageSize = ImageSize {
        width: 334,
        height: 512,
    };

    #[test]
    fn crop_box_hand_computed() {
        // bbox [10,30]x[20,60], centre (20,40), w 20, h 40 -> 30 x 60
        let b = hand_crop_box(&[[10.0, 60.0], [30.0, 20.0], [15.0, 25.0]], IMAGE, 1.5).unwrap();
        assert_eq!(
            b,
            CropBox {
                x_min: 5.0,
                y_min: 10.0,
                x_max: 35.0,
                y_max: 70.0
            }
        );
        // clipped on the left / bottom
        let b = hand_crop_box(&[[2.0, 500.0], [12.0, 510.0]], IMAGE, 1.5).unwrap();
        assert_eq!(
            b,
            CropBox {
                x_min: 0.0,
                y_min: 497.5,
                x_max: 14.5,
                y_max: 512.0
            }
        );
        assert!(hand_crop_box(&[], IMAGE, 1.5).is_none());
        assert!(hand_crop_box(&[[5.0, 5.0]], IMAGE, 1.5).is_none());
        assert!(hand_crop_box(&[[-50.0, 5.0], [-10.0, 9.0]], IMAGE, 1.5).is_none());
    }

    #[test]
    fn affine_hand_computed_and_inverse() {
        let b = CropBox {
            x_min: 5.0,
            y_min: 10.0,
            x_max: 35.0,
            y_max: 70.0,
        };
        let a = crop_affine(
            &b,
            ImageSize {
                width: 256,
                height: 256,
            },
        );
        // exact: 256/30, 256/60
        assert_eq!(a[0][0], 256.0 / 30.0);
        assert_eq!(a[1][1], 256.0 / 60.0);
        let tol = 1e-12;
        let c = apply_affine(&a, [5.0, 10.0]);
        assert!(c[0].abs() < tol && c[1].abs() < tol);
        let c = apply_affine(&a, [35.0, 70.0]);
        assert!((c[0] - 256.0).abs() < tol && (c[1] - 256.0).abs() < tol);
        let c = apply_affine(&a, [20.0, 40.0]);
        assert!((c[0] - 128.0).abs() < tol && (c[1] - 128.0).abs() < tol);
        let inv = invert_affine(&a).unwrap();
        let back = apply_affine(&inv, apply_affine(&a, [17.0, -3.0]));
        assert!((back[0] - 17.0).abs() < tol && (back[1] + 3.0).abs() < tol);
        // depth at half resolution: box scales proportionally
        let s = scale_crop_box(
            &b,
            IMAGE,
            ImageSize {
                width: 167,
                height: 256,
            },
        );
        assert_eq!(
            s,
            CropBox {
                x_min: 2.5,
                y_min: 5.0,
                x_max: 17.5,
                y_max: 35.0
            }
        );
    }

    fn ramp() -> image::RgbImage {
        // value 40 i + 8 j (red), 255 - that (green), constant 7 (blue)
        image::RgbImage::from_fn(4, 4, |i, j| {
            image::Rgb([(40 * i + 8 * j) as u8, (255 - 40 * i - 8 * j) as u8, 7])
        })
    }

    #[test]
    fn rgb_warp_identity_and_zoom() {
        let img = ramp();
        let full = CropBox {
            x_min: 0.0,
            y_min: 0.0,
            x_max: 4.0,
            y_max: 4.0,
        };
        let size = ImageSize {
            width: 4,
            height: 4,
        };
        assert_eq!(warp_rgb(&img, &crop_affine(&full, size), size), img);
        // 2x zoom on [1,3]^2: out (0,0) centre (0.5,0.5) -> src (1.25,1.25):
        // bilinear of a linear ramp is exact: 40*0.75 + 8*0.75 = 36
        let zoom = warp_rgb_f32(
            &img,
            &crop_affine(
                &CropBox {
                    x_min: 1.0,
                    y_min: 1.0,
                    x_max: 3.0,
                    y_max: 3.0,
                },
                size,
            ),
            size,
        );
        assert!((zoom[0][0] - 36.0).abs() < 1e-4, "{:?}", zoom[0]);
        assert!((zoom[0][1] - 219.0).abs() < 1e-4);
        // out (3,2) centre (3.5,2.5) -> src (2.75, 2.25): 40*2.25 + 8*1.75 = 104
        assert!((zoom[2 * 4 + 3][0] - 104.0).abs() < 1e-4, "{:?}", zoom[11]);
        // outside the image: black border blended: src (-0.25.., ) -> half weight outside
        let shifted = warp_rgb_f32(
            &img,
            &crop_affine(
                &CropBox {
                    x_min: -1.0,
                    y_min: 0.0,
                    x_max: 3.0,
                    y_max: 4.0,
                },
                size,
            ),
            size,
        );
        // out (0,0) -> src (-0.5, 0.5): both taps in column -1 -> black
        assert_eq!(shifted[0], [0.0, 0.0, 0.0]);
        // out (1,0) -> src (0.5, 0.5): pixel (0,0) exactly
        assert_eq!(shifted[1], [0.0, 255.0, 7.0]);
    }

    fn depth(values: [f32; 4]) -> DepthMap {
        DepthMap {
            width: 2,
            height: 2,
            depth_mm: values.to_vec(),
        }
    }

    #[test]
    fn depth_sampling_does_not_blend_background() {
        let d = depth([100.0, 0.0, 100.0, 100.0]);
        // (0.9, 0.6): sx 0.4, sy 0.1 over taps (0,0)=100 (1,0)=0 (0,1)=100 (1,1)=100
        assert_eq!(
            sample_depth(&d, 0.9, 0.6, DepthInterpolation::BilinearIfAllValid),
            100.0
        );
        assert_eq!(
            sample_depth(&d, 1.1, 0.6, DepthInterpolation::BilinearIfAllValid),
            0.0
        );
        assert_eq!(
            sample_depth(&d, 0.9, 0.6, DepthInterpolation::Nearest),
            100.0
        );
        // 0.54*100 + 0.36*0 + 0.06*100 + 0.04*100 = 64
        let blended = sample_depth(&d, 0.9, 0.6, DepthInterpolation::BilinearBlendingZeros);
        assert!((blended - 64.0).abs() < 1e-4, "{blended}");
        let d = depth([100.0, 200.0, 300.0, 400.0]);
        assert!(
            (sample_depth(&d, 1.0, 1.0, DepthInterpolation::BilinearIfAllValid) - 250.0).abs()
                < 1e-4
        );
        // at the border a tap is outside: nearest
        assert_eq!(
            sample_depth(&d, 0.2, 0.2, DepthInterpolation::BilinearIfAllValid),
            100.0
        );
        assert_eq!(
            sample_depth(&d, -0.2, 0.2, DepthInterpolation::BilinearIfAllValid),
            0.0
        );
    }

    #[test]
    fn depth_warp_through_affine() {
        let d = depth([100.0, 200.0, 300.0, 400.0]);
        // 1x1 crop of box [0.5,1.5]^2: its centre (1,1) samples all four taps
        let b = CropBox {
            x_min: 0.5,
            y_min: 0.5,
            x_max: 1.5,
            y_max: 1.5,
        };
        let one = ImageSize {
            width: 1,
            height: 1,
        };
        let w = warp_depth(
            &d,
            &crop_affine(&b, one),
            one,
            DepthInterpolation::BilinearIfAllValid,
        );
        assert_eq!((w.width, w.height), (1, 1));
        assert!((w.depth_mm[0] - 250.0).abs() < 1e-4);
        let two = ImageSize {
            width: 2,
            height: 2,
        };
        let full = CropBox {
            x_min: 0.0,
            y_min: 0.0,
            x_max: 2.0,
            y_max: 2.0,
        };
        assert_eq!(
            warp_depth(
                &d,
                &crop_affine(&full, two),
                two,
                DepthInterpolation::BilinearIfAllValid
            ),
            d
        );
    }

    #[test]
    fn projects_only_valid_joints() {
        let camera = CameraCalibration {
            name: "400001".into(),
            fx: 100.0,
            fy: 100.0,
            cx: 50.0,
            cy: 60.0,
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            position: [0.0, 0.0, 0.0],
            width: 334,
            height: 512,
        };
        let mut a = JointAnnotation {
            joints: [[0.0, 0.0, 100.0]; JOINT_COUNT],
            valid: [false; JOINT_COUNT],
        };
        a.valid[0] = true;
        a.joints[0] = [10.0, 20.0, 100.0];
        a.valid[21] = true;
        a.joints[21] = [0.0, 0.0, -100.0]; // behind
        assert_eq!(project_valid_joints(&camera, &a), vec![[60.0, 80.0]]);
        assert!(view_crop(&camera, &a, &CropConfig::default()).is_none());
        a.valid[5] = true;
        a.joints[5] = [30.0, 60.0, 100.0]; // projects to (80, 120)
        let (b, affine) = view_crop(&camera, &a, &CropConfig::default()).unwrap();
        // bbox [60,80]x[80,120] scaled 1.5 about (70,100)
        assert_eq!(
            b,
            CropBox {
                x_min: 55.0,
                y_min: 70.0,
                x_max: 85.0,
                y_max: 130.0
            }
        );
        assert_eq!(
            affine,
            crop_affine(
                &b,
                ImageSize {
                    width: 256,
                    height: 256
                }
            )
        );
    }
}

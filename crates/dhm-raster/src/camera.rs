//! Pinhole cameras with an optional image-space affine (the crop).
//!
//! Spaces: `p_camera = R (p_world - campos)` (x right, y down, z forward, mm);
//! pinhole `u = fx x/z + cx`, `v = fy y/z + cy` (pixels of the full image);
//! then the optional 2x3 affine `[u', v'] = A [u, v, 1]` (pixels of the output
//! image, e.g. the 256x256 crop). The rasterizer samples output pixel
//! `(i, j)` (column `i`, row `j`) at image coordinates given by
//! [`PIXEL_CENTER`].

use serde::{Deserialize, Serialize};

use crate::RasterError;

/// Where the centre of pixel `(i, j)` (column `i`, row `j`) lies in image
/// coordinates `(u, v)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum PixelCenter {
    /// Centre at `(i, j)`: the OpenCV convention. `cv2.warpAffine(src, A)`
    /// samples output pixel `(i, j)` at `A^-1 [i, j, 1]` of the input with the
    /// same convention, which is how the reference code crops images and
    /// ground-truth depth maps; calibrations (`KRT_512`) use it too.
    Integer,
    /// Centre at `(i + 0.5, j + 0.5)` (OpenGL / PyTorch3D convention).
    HalfInteger,
}

impl PixelCenter {
    /// Offset added to integer pixel indices to get the sample coordinate.
    pub const fn offset(self) -> f64 {
        match self {
            PixelCenter::Integer => 0.0,
            PixelCenter::HalfInteger => 0.5,
        }
    }
}

/// The pixel-centre convention of this crate: pixel `(i, j)` is sampled at
/// `(u, v) = (i, j)` ([`PixelCenter::Integer`]), matching OpenCV's
/// `warpAffine`, so a ground-truth depth map warped bilinearly with the same
/// 2x3 affine as [`Camera::with_crop`] lines up pixel for pixel with our
/// renders.
pub const PIXEL_CENTER: PixelCenter = PixelCenter::Integer;

/// Pinhole intrinsics in pixels of the full (uncropped) image.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along u (pixels).
    pub fx: f64,
    /// Focal length along v (pixels).
    pub fy: f64,
    /// Principal point u (pixels).
    pub cx: f64,
    /// Principal point v (pixels).
    pub cy: f64,
}

/// A 2x3 image-space affine, row-major: `[u', v'] = A [u, v, 1]`.
pub type ImageAffine = [[f64; 3]; 2];

/// A calibrated pinhole camera plus the image it renders into.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Intrinsics of the full image.
    pub intrinsics: Intrinsics,
    /// Rotation `R` of `camera_from_world` (row-major, orthonormal, det +1).
    pub rotation: [[f64; 3]; 3],
    /// Camera centre in world space (mm).
    pub campos: [f64; 3],
    /// Optional affine applied after projection (e.g. the crop); `None` = identity.
    pub image_affine: Option<ImageAffine>,
    /// Output image width (pixels).
    pub width: u32,
    /// Output image height (pixels).
    pub height: u32,
}

fn mat3_vec(m: &[[f64; 3]; 3], p: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2],
        m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2],
        m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2],
    ]
}

/// Composes two 2x3 affines: `outer ∘ inner`.
pub fn compose_affine(outer: &ImageAffine, inner: &ImageAffine) -> ImageAffine {
    let mut out = [[0.0; 3]; 2];
    for r in 0..2 {
        for c in 0..3 {
            out[r][c] = outer[r][0] * inner[0][c] + outer[r][1] * inner[1][c];
        }
        out[r][2] += outer[r][2];
    }
    out
}

/// The crop affine of the reference code: maps the box centre
/// `(center_u, center_v)` to the output centre `(out_w / 2, out_h / 2)` and
/// scales `box_w -> out_w`, `box_h -> out_h` (no rotation).
pub fn crop_affine(
    center_u: f64,
    center_v: f64,
    box_w: f64,
    box_h: f64,
    out_w: u32,
    out_h: u32,
) -> ImageAffine {
    let sx = out_w as f64 / box_w;
    let sy = out_h as f64 / box_h;
    [
        [sx, 0.0, 0.5 * out_w as f64 - sx * center_u],
        [0.0, sy, 0.5 * out_h as f64 - sy * center_v],
    ]
}

impl Camera {
    /// Builds and validates a camera from `camera_from_world = [R | t]`
    /// (as in `KRT` files): `campos = -R^T t`.
    pub fn from_rt(
        intrinsics: Intrinsics,
        rotation: [[f64; 3]; 3],
        translation: [f64; 3],
        width: u32,
        height: u32,
    ) -> Result<Camera, RasterError> {
        let r = &rotation;
        let t = translation;
        let campos = [
            -(r[0][0] * t[0] + r[1][0] * t[1] + r[2][0] * t[2]),
            -(r[0][1] * t[0] + r[1][1] * t[1] + r[2][1] * t[2]),
            -(r[0][2] * t[0] + r[1][2] * t[1] + r[2][2] * t[2]),
        ];
        let camera = Camera {
            intrinsics,
            rotation,
            campos,
            image_affine: None,
            width,
            height,
        };
        camera.validate()?;
        Ok(camera)
    }

    /// Checks finiteness, positive focal lengths and image size, an
    /// orthonormal right-handed rotation (tolerance 1e-4) and an invertible affine.
    pub fn validate(&self) -> Result<(), RasterError> {
        let bad = |field: &'static str, why: String| Err(RasterError::InvalidCamera { field, why });
        let k = &self.intrinsics;
        if !(k.fx.is_finite() && k.fx > 0.0 && k.fy.is_finite() && k.fy > 0.0) {
            return bad("intrinsics", format!("fx={} fy={} must be > 0", k.fx, k.fy));
        }
        if !(k.cx.is_finite() && k.cy.is_finite()) {
            return bad("intrinsics", format!("cx={} cy={} not finite", k.cx, k.cy));
        }
        if self.width == 0 || self.height == 0 {
            return bad("width/height", format!("{}x{}", self.width, self.height));
        }
        if self.campos.iter().any(|c| !c.is_finite()) {
            return bad("campos", format!("{:?} not finite", self.campos));
        }
        let r = &self.rotation;
        for a in 0..3 {
            for b in 0..3 {
                let dot: f64 = (0..3).map(|i| r[a][i] * r[b][i]).sum();
                let want = if a == b { 1.0 } else { 0.0 };
                // Written so that NaN fails the check.
                if (dot - want).abs().partial_cmp(&1e-4) != Some(std::cmp::Ordering::Less) {
                    return bad(
                        "rotation",
                        format!("not orthonormal: R R^T[{a}][{b}] = {dot}"),
                    );
                }
            }
        }
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        if det < 0.0 {
            return bad("rotation", format!("det = {det} < 0 (reflection)"));
        }
        if let Some(a) = &self.image_affine {
            let d = a[0][0] * a[1][1] - a[0][1] * a[1][0];
            if !(d.is_finite() && d.abs() > 1e-12) || a.iter().flatten().any(|x| !x.is_finite()) {
                return bad("image_affine", format!("{a:?} not invertible"));
            }
        }
        Ok(())
    }

    /// Returns this camera rendering into a `width x height` image whose
    /// coordinates are `affine` applied to this camera's image coordinates
    /// (composed after any existing affine).
    pub fn with_crop(&self, affine: ImageAffine, width: u32, height: u32) -> Camera {
        let image_affine = Some(match &self.image_affine {
            Some(inner) => compose_affine(&affine, inner),
            None => affine,
        });
        Camera {
            image_affine,
            width,
            height,
            ..self.clone()
        }
    }

    /// `p_camera = R (p_world - campos)` (mm).
    pub fn camera_from_world(&self, p_world: [f64; 3]) -> [f64; 3] {
        let d = [
            p_world[0] - self.campos[0],
            p_world[1] - self.campos[1],
            p_world[2] - self.campos[2],
        ];
        mat3_vec(&self.rotation, d)
    }

    /// The 2x3 map from normalised coordinates `(x/z, y/z, 1)` to output
    /// image coordinates: `A K` (K's first two rows).
    pub fn image_from_normalized(&self) -> ImageAffine {
        let k = &self.intrinsics;
        let kmat = [[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy]];
        match &self.image_affine {
            Some(a) => compose_affine(a, &kmat),
            None => kmat,
        }
    }

    /// Pinhole projection plus affine: `(u', v')` in output pixels; undefined for `z <= 0`.
    pub fn image_from_camera(&self, p_camera: [f64; 3]) -> [f64; 2] {
        let m = self.image_from_normalized();
        let xn = p_camera[0] / p_camera[2];
        let yn = p_camera[1] / p_camera[2];
        [
            m[0][0] * xn + m[0][1] * yn + m[0][2],
            m[1][0] * xn + m[1][1] * yn + m[1][2],
        ]
    }

    /// Projects a world point: `(u', v', z)` with `z` the camera depth (mm).
    pub fn project(&self, p_world: [f64; 3]) -> (f64, f64, f64) {
        let p = self.camera_from_world(p_world);
        let [u, v] = self.image_from_camera(p);
        (u, v, p[2])
    }

    /// Inverse of [`Camera::image_from_normalized`]: `(x/z, y/z)` of the ray
    /// through output image point `(u, v)` is `L [u, v] + o`; returns `(L, o)`.
    pub(crate) fn normalized_from_image(&self) -> ([[f64; 2]; 2], [f64; 2]) {
        let m = self.image_from_normalized();
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        let l = [
            [m[1][1] / det, -m[0][1] / det],
            [-m[1][0] / det, m[0][0] / det],
        ];
        let o = [
            -(l[0][0] * m[0][2] + l[0][1] * m[1][2]),
            -(l[1][0] * m[0][2] + l[1][1] * m[1][2]),
        ];
        (l, o)
    }

    /// Camera-space ray direction `(x/z, y/z, 1)` through the centre of
    /// output pixel `(i, j)` (see [`PIXEL_CENTER`]).
    pub fn pixel_ray(&self, i: u32, j: u32) -> [f64; 3] {
        let (l, o) = self.normalized_from_image();
        let u = i as f64 + PIXEL_CENTER.offset();
        let v = j as f64 + PIXEL_CENTER.offset();
        [
            l[0][0] * u + l[0][1] * v + o[0],
            l[1][0] * u + l[1][1] * v + o[1],
            1.0,
        ]
    }

    /// A camera at `campos` looking at `target` with image "up" close to
    /// `-up_hint` on screen (y down), useful for synthetic views and tests.
    pub fn look_at(
        intrinsics: Intrinsics,
        campos: [f64; 3],
        target: [f64; 3],
        up_hint: [f64; 3],
        width: u32,
        height: u32,
    ) -> Result<Camera, RasterError> {
        let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        let cross = |a: [f64; 3], b: [f64; 3]| {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        };
        let norm = |a: [f64; 3]| {
            let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
            [a[0] / n, a[1] / n, a[2] / n]
        };
        let z = norm(sub(target, campos));
        // y points down on screen: y = z x up gives x = y x z pointing right.
        let x = norm(cross(z, [-up_hint[0], -up_hint[1], -up_hint[2]]));
        let x = [-x[0], -x[1], -x[2]];
        let y = cross(z, x);
        let camera = Camera {
            intrinsics,
            rotation: [x, y, z],
            campos,
            image_affine: None,
            width,
            height,
        };
        camera.validate()?;
        Ok(camera)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> Camera {
        Camera::look_at(
            Intrinsics {
                fx: 300.0,
                fy: 310.0,
                cx: 60.0,
                cy: 50.0,
            },
            [100.0, -50.0, -400.0],
            [0.0, 10.0, 0.0],
            [0.0, 1.0, 0.0],
            128,
            100,
        )
        .unwrap()
    }

    #[test]
    fn look_at_is_right_handed_and_centres_target() {
        let c = cam();
        let (u, v, z) = c.project([0.0, 10.0, 0.0]);
        // Tolerance 1e-9 px: the target lies on the optical axis.
        assert!(
            (u - 60.0).abs() < 1e-9 && (v - 50.0).abs() < 1e-9,
            "{u} {v}"
        );
        assert!(z > 0.0);
        // Up in the world is up on screen (smaller v).
        let (_, v_up, _) = c.project([0.0, 20.0, 0.0]);
        assert!(v_up < v);
    }

    #[test]
    fn from_rt_matches_campos_formula() {
        let c = cam();
        let r = c.rotation;
        // t = -R campos
        let t = mat3_vec(&r, c.campos).map(|x| -x);
        let c2 = Camera::from_rt(c.intrinsics, r, t, c.width, c.height).unwrap();
        for k in 0..3 {
            assert!((c2.campos[k] - c.campos[k]).abs() < 1e-9);
        }
    }

    #[test]
    fn crop_is_applied_after_projection_and_ray_inverts_it() {
        let c = cam();
        let a = crop_affine(40.0, 30.0, 50.0, 60.0, 256, 256);
        let cc = c.with_crop(a, 256, 256);
        let p = [5.0, -7.0, 20.0];
        let (u, v, z) = c.project(p);
        let (u2, v2, z2) = cc.project(p);
        // Tolerance 1e-9 px (exact affine arithmetic in f64).
        assert!((u2 - (a[0][0] * u + a[0][2])).abs() < 1e-9);
        assert!((v2 - (a[1][1] * v + a[1][2])).abs() < 1e-9);
        assert_eq!(z, z2);
        // The box centre maps to the crop centre.
        let a_u = a[0][0] * 40.0 + a[0][2];
        assert!((a_u - 128.0).abs() < 1e-12);
        // The pixel ray through pixel (17, 200) projects back onto it.
        let r = cc.pixel_ray(17, 200);
        let [u3, v3] = cc.image_from_camera([r[0] * 300.0, r[1] * 300.0, 300.0]);
        assert!((u3 - 17.0).abs() < 1e-9 && (v3 - 200.0).abs() < 1e-9);
    }

    #[test]
    fn validate_rejects_bad_fields() {
        let mut c = cam();
        c.rotation[0][0] *= 2.0;
        assert!(matches!(
            c.validate(),
            Err(RasterError::InvalidCamera {
                field: "rotation",
                ..
            })
        ));
        let mut c = cam();
        c.intrinsics.fx = -1.0;
        assert!(c.validate().is_err());
        let mut c = cam();
        c.width = 0;
        assert!(c.validate().is_err());
    }

    #[test]
    fn serde_round_trip() {
        let c = cam().with_crop(crop_affine(1.0, 2.0, 3.0, 4.0, 8, 8), 8, 8);
        let s = serde_json::to_string(&c).unwrap();
        let back: Camera = serde_json::from_str(&s).unwrap();
        // serde_json's default float parsing may be off by one ulp: 1e-12 relative.
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(1.0);
        assert!(
            close(c.intrinsics.fx, back.intrinsics.fx)
                && close(c.intrinsics.cy, back.intrinsics.cy)
        );
        for r in 0..3 {
            for k in 0..3 {
                assert!(close(c.rotation[r][k], back.rotation[r][k]));
            }
            assert!(close(c.campos[r], back.campos[r]));
        }
        let (a, b) = (c.image_affine.unwrap(), back.image_affine.unwrap());
        for r in 0..2 {
            for k in 0..3 {
                assert!(close(a[r][k], b[r][k]));
            }
        }
        assert_eq!((c.width, c.height), (back.width, back.height));
    }
}

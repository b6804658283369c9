//! The studio's textured skin: a procedural albedo in the hand model's UV
//! space, and each camera's response (gain and colour bias).
//!
//! The texture is painted on the template's rest surface through its UV
//! layout (`dhm_raster::texture::TexelMap`), so every detail sits at one
//! place on the skin whatever the pose:
//! - pigment: the subject's skin colour times smooth 3-D value noise of the
//!   rest position (features of about 5 mm and 1.7 mm, freckles at the
//!   peaks of a 1.2 mm noise, and a slower redness variation), continuous
//!   across UV seams because it is a function of the surface point, not of
//!   the UV;
//! - creases: darker bands (about 2 mm wide) across each finger joint
//!   (MCP, PIP, DIP; a second one on the palm side), where
//!   the rest surface crosses the plane through the joint normal to the
//!   finger, stronger on the palm side;
//! - nails: a paler, pinker patch on the back of each distal phalanx.
//!
//! The palm side of a joint is `+y` of its rest frame (positive `z`
//! rotations flex toward the palm; the bone runs along `x`).

use serde::{Deserialize, Serialize};

use dhm_raster::texture::{ColorImage, NO_TEXEL_FACE, TexelMap};
use dhm_skin::RigData;
use dhm_skin::joint;

use super::SynthRng;

/// Which skin the studio renders.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SkinLook {
    /// One flat colour per subject (every camera alike).
    #[default]
    Flat,
    /// The procedural texture of this module and a gain and colour bias per
    /// camera (what the texture consistency loss needs).
    Textured,
}

/// Relative brightness variation of the pigment: of the 5 mm and 1.7 mm
/// noise, and the darkening at the freckles' centres.
pub const PIGMENT_CONTRAST: [f64; 3] = [0.25, 0.15, 0.4];

/// Side of the studio's skin textures (texels).
pub const SKIN_TEXTURE_SIZE: u32 = 1024;

/// One camera's response: `out = gain * in + bias` per channel, in `[0, 1]`
/// colour units, clamped.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraResponse {
    /// Overall gain (exposure).
    pub gain: f64,
    /// Per-channel offset (colour balance).
    pub bias: [f64; 3],
}

impl CameraResponse {
    /// Draws a response: gain in `[0.85, 1.15]`, biases in `[-0.03, 0.03]`.
    pub fn sample(rng: &mut SynthRng) -> Self {
        Self {
            gain: 1.0 + rng.symmetric(0.15),
            bias: std::array::from_fn(|_| rng.symmetric(0.03)),
        }
    }

    /// The response applied to one RGB8 colour.
    pub fn apply(&self, rgb: [u8; 3]) -> [u8; 3] {
        std::array::from_fn(|c| {
            let x = self.gain * rgb[c] as f64 / 255.0 + self.bias[c];
            (x * 255.0).round().clamp(0.0, 255.0) as u8
        })
    }
}

/// Smooth 3-D value noise in `[-1, 1]` (trilinear with a smoothstep fade
/// between hashed lattice values), period-free, `scale` mm per cell.
fn value_noise(p: [f64; 3], scale: f64, seed: u64) -> f64 {
    let q = p.map(|x| x / scale);
    let base = q.map(f64::floor);
    let f = [q[0] - base[0], q[1] - base[1], q[2] - base[2]];
    let fade = f.map(|t| t * t * (3.0 - 2.0 * t));
    let lattice = |dx: i64, dy: i64, dz: i64| {
        let key = [
            base[0] as i64 + dx,
            base[1] as i64 + dy,
            base[2] as i64 + dz,
        ];
        let mut h = seed ^ 0x9e37_79b9_7f4a_7c15;
        for k in key {
            h ^= (k as u64).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            h = h.rotate_left(27).wrapping_mul(0x94d0_49bb_1331_11eb);
        }
        (h >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    let mut acc = 0.0;
    for (dz, wz) in [(0, 1.0 - fade[2]), (1, fade[2])] {
        for (dy, wy) in [(0, 1.0 - fade[1]), (1, fade[1])] {
            for (dx, wx) in [(0, 1.0 - fade[0]), (1, fade[0])] {
                acc += wx * wy * wz * lattice(dx, dy, dz);
            }
        }
    }
    acc
}

/// The finger chains base to tip (each ends at a tip joint).
const FINGERS: [[usize; 4]; 5] = [
    [
        joint::THUMB1,
        joint::THUMB2,
        joint::THUMB3,
        joint::THUMB_NULL,
    ],
    [
        joint::INDEX1,
        joint::INDEX2,
        joint::INDEX3,
        joint::INDEX_NULL,
    ],
    [
        joint::MIDDLE1,
        joint::MIDDLE2,
        joint::MIDDLE3,
        joint::MIDDLE_NULL,
    ],
    [joint::RING1, joint::RING2, joint::RING3, joint::RING_NULL],
    [
        joint::PINKY1,
        joint::PINKY2,
        joint::PINKY3,
        joint::PINKY_NULL,
    ],
];

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn unit(a: [f64; 3]) -> [f64; 3] {
    let l = dot(a, a).sqrt();
    if l > 0.0 { a.map(|x| x / l) } else { a }
}

/// Distance from `x` to the segment `a b` and the position along it (0 at
/// `a`, 1 at `b`).
fn to_segment(x: [f64; 3], a: [f64; 3], b: [f64; 3]) -> (f64, f64) {
    let ab = sub(b, a);
    let t = (dot(sub(x, a), ab) / dot(ab, ab).max(1e-12)).clamp(0.0, 1.0);
    let c = [a[0] + t * ab[0], a[1] + t * ab[1], a[2] + t * ab[2]];
    let d = sub(x, c);
    (dot(d, d).sqrt(), t)
}

/// Paints the subject's skin texture (`size x size`, `[0, 1]` RGB) on the
/// template's UV layout.
///
/// - `uvs`, `face_uvs`: the hand model's texture coordinates (one corner
///   triple per face of `faces`);
/// - `skin_rgb`: the subject's base colour; `rng`: the subject's texture
///   stream (its noise seed).
pub fn skin_texture(
    rig: &RigData,
    faces: &[[u32; 3]],
    uvs: &[[f32; 2]],
    face_uvs: &[[u32; 3]],
    skin_rgb: [u8; 3],
    size: u32,
    rng: &mut SynthRng,
) -> Result<ColorImage, dhm_raster::RasterError> {
    let map = TexelMap::new(uvs, face_uvs, size)?;
    let seed = rng.next_u64();
    let base = skin_rgb.map(|c| c as f64 / 255.0);
    let joints = rig.rest_joint_positions();
    // Rest frames: column 1 of each joint's rotation is its palm direction.
    let palm_dir = |j: usize| {
        unit([
            rig.global_pose[j][0][1],
            rig.global_pose[j][1][1],
            rig.global_pose[j][2][1],
        ])
    };
    let verts = &rig.template_vertices;
    let mut rgb = vec![base.map(|c| c as f32); (size * size) as usize];
    for (t, (&f, b)) in map.face.iter().zip(&map.bary).enumerate() {
        if f == NO_TEXEL_FACE {
            continue;
        }
        let tri = faces[f as usize];
        let q = tri.map(|k| verts[k as usize]);
        let x: [f64; 3] = std::array::from_fn(|d| (0..3).map(|k| b[k] as f64 * q[k][d]).sum());
        let e1 = sub(q[1], q[0]);
        let e2 = sub(q[2], q[0]);
        let normal = unit([
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        ]);
        // Pigment.
        let bright = 1.0
            + PIGMENT_CONTRAST[0] * value_noise(x, 5.0, seed)
            + PIGMENT_CONTRAST[1] * value_noise(x, 1.7, seed ^ 1);
        // Freckles: the peaks of a finer noise, darker.
        let freckle = ((value_noise(x, 1.2, seed ^ 3) - 0.45) / 0.25).clamp(0.0, 1.0);
        let bright = bright * (1.0 - PIGMENT_CONTRAST[2] * freckle);
        let red = 0.04 * value_noise(x, 9.0, seed ^ 2);
        let mut c = [
            base[0] * bright + red,
            base[1] * bright - 0.5 * red,
            base[2] * bright - 0.5 * red,
        ];
        for finger in FINGERS {
            // Creases across the three joints of the finger.
            for k in 0..3 {
                let j = finger[k];
                let parent = rig.parents[j].unwrap_or(joint::WRIST);
                let axis = unit(sub(joints[finger[k + 1]], joints[parent]));
                let r = sub(x, joints[j]);
                let along = dot(r, axis);
                let radial = sub(r, axis.map(|a| a * along));
                if dot(radial, radial).sqrt() > 14.0 {
                    continue;
                }
                let palm_side = dot(normal, palm_dir(j)) > 0.0;
                let (width, depth) = if palm_side { (1.0, 0.30) } else { (0.7, 0.18) };
                let fall = (-(along / width).powi(2)).exp();
                // Two lines 2.5 mm apart on the palm side.
                let second = if palm_side {
                    (-((along - 2.5) / width).powi(2)).exp()
                } else {
                    0.0
                };
                let dark = 1.0 - depth * fall.max(0.7 * second);
                c = c.map(|v| v * dark);
            }
            // The nail on the back of the distal phalanx.
            let (dip, tip) = (joints[finger[2]], joints[finger[3]]);
            let (dist, along) = to_segment(x, dip, tip);
            let back = -dot(normal, palm_dir(finger[2]));
            if along > 0.45 && dist < 12.0 && back > 0.55 {
                let edge =
                    ((back - 0.55) / 0.15).clamp(0.0, 1.0) * ((along - 0.45) / 0.1).clamp(0.0, 1.0);
                let nail = [0.95, 0.80, 0.80];
                c = std::array::from_fn(|d| c[d] + edge * (nail[d] - c[d]) * 0.8);
            }
        }
        rgb[t] = c.map(|v| v.clamp(0.0, 1.0) as f32);
    }
    Ok(ColorImage {
        width: size,
        height: size,
        rgb,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_noise_is_smooth_bounded_and_seeded() {
        let mut worst_step = 0.0f64;
        let mut range = (f64::INFINITY, f64::NEG_INFINITY);
        for i in 0..2000 {
            let p = [i as f64 * 0.05, 3.0 + (i as f64 * 0.013).sin(), -2.0];
            let a = value_noise(p, 5.0, 7);
            let b = value_noise([p[0] + 0.01, p[1], p[2]], 5.0, 7);
            worst_step = worst_step.max((a - b).abs());
            range = (range.0.min(a), range.1.max(a));
        }
        // 0.01 mm of a 5 mm cell moves the value by at most ~ 1.5 * 2 / 500.
        assert!(worst_step < 0.01, "{worst_step}");
        assert!(
            range.0 >= -1.0 && range.1 <= 1.0 && range.1 - range.0 > 0.5,
            "{range:?}"
        );
        assert_ne!(
            value_noise([1.3, 2.1, 0.4], 5.0, 7),
            value_noise([1.3, 2.1, 0.4], 5.0, 8)
        );
    }

    #[test]
    fn camera_response_golden() {
        let r = CameraResponse {
            gain: 1.1,
            bias: [0.0, -0.02, 0.5],
        };
        assert_eq!(r.apply([100, 100, 250]), [110, 105, 255]);
    }

    #[test]
    fn the_bundled_hand_gets_creases_nails_and_pigment() {
        let model =
            dhm_model::HandModel::load(&dhm_model::bundled_low_res_hand_model_dir()).unwrap();
        let files = model.files();
        let uvs: Vec<[f32; 2]> = files.uvs.iter().map(|p| p.map(|x| x as f32)).collect();
        let tex = skin_texture(
            model.rig_data(),
            model.faces(),
            &uvs,
            &files.face_uvs,
            [200, 150, 130],
            256,
            &mut SynthRng::new(3, 9),
        )
        .unwrap();
        let map = TexelMap::new(&uvs, &files.face_uvs, 256).unwrap();
        let covered: Vec<[f32; 3]> = (0..tex.rgb.len())
            .filter(|&t| map.face[t] != NO_TEXEL_FACE)
            .map(|t| tex.rgb[t])
            .collect();
        let lum = |c: &[f32; 3]| (c[0] + c[1] + c[2]) / 3.0;
        let base = (200.0 + 150.0 + 130.0) / 3.0 / 255.0;
        let dark = covered.iter().filter(|c| lum(c) < 0.8 * base).count();
        let pale = covered.iter().filter(|c| c[2] > 0.7).count();
        let n = covered.len();
        assert!(n > 1000, "{n}");
        // Creases cover a few per cent of the skin, nails somewhat less.
        assert!(dark > n / 200 && dark < n / 5, "dark texels {dark} of {n}");
        assert!(pale > n / 500 && pale < n / 10, "nail texels {pale} of {n}");
        let mean = covered.iter().map(lum).sum::<f32>() / n as f32;
        let sd = (covered.iter().map(|c| (lum(c) - mean).powi(2)).sum::<f32>() / n as f32).sqrt();
        assert!(sd > 0.02, "pigment varies: sd {sd}");
    }
}

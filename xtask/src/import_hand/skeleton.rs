//! From the 25 WebXR hand joints of the GLB to the 22-joint reference
//! skeleton: joint mapping, skinning-weight folding, rest frames.
//!
//! Frame convention (all joints but the wrist): `x` along the bone toward the
//! child joint (tips copy their parent's frame), `y` toward the volar (palm)
//! side, `z = x × y`. For the fingers `z` points radially (toward the thumb).
//! A positive rotation about local `z` turns `x` toward `y`: **positive z =
//! flexion** for every finger and the thumb. The volar direction of a joint is
//! the GLB joint's `-Y` axis (WebXR convention: `+Y` out of the back of the
//! hand, `-Z` along the bone), made orthogonal to `x`. Wrist: `x` toward
//! `middle1`, `y` = the palm normal made orthogonal to `x`, `z = x × y`.

use anyhow::{Context, Result, ensure};
use glam::{DMat3, DMat4, DVec3};

/// Reference joint names (without the `b_r_` prefix), in reference index order.
pub use dhm_model::files::JOINT_NAMES as REFERENCE_JOINT_NAMES;
/// Number of reference joints.
pub const JOINT_COUNT: usize = 22;
/// Index of the wrist (root).
pub const WRIST: usize = 21;
/// Index of `thumb0`, the joint the GLB does not have.
pub const THUMB0: usize = 4;
/// Index of `thumb1` (the GLB `thumb-metacarpal`, CMC joint).
pub const THUMB1: usize = 3;

/// Where `thumb0` sits on the segment wrist -> thumb1 (0 = wrist, 1 = thumb1).
pub const THUMB0_FRACTION: f64 = 0.5;

/// Finger prefixes in the WebXR joint names, in reference finger order.
const WEBXR_FINGERS: [&str; 4] = [
    "index-finger",
    "middle-finger",
    "ring-finger",
    "pinky-finger",
];

/// The parent of reference joint `j`: tip -> 3 -> 2 -> 1 -> (thumb0 ->) wrist.
pub fn reference_parent(j: usize) -> Option<usize> {
    match j {
        WRIST => None,
        THUMB0 | 8 | 12 | 16 | 20 => Some(WRIST),
        _ => Some(j + 1),
    }
}

/// The WebXR joint whose position defines reference joint `j` (`None` for thumb0).
pub fn webxr_source_of(j: usize) -> Option<String> {
    match j {
        0 => Some("thumb-tip".into()),
        1 => Some("thumb-phalanx-distal".into()),
        2 => Some("thumb-phalanx-proximal".into()),
        3 => Some("thumb-metacarpal".into()),
        THUMB0 => None,
        WRIST => Some("wrist".into()),
        _ => {
            let finger = WEBXR_FINGERS[(j - 5) / 4];
            let part = [
                "tip",
                "phalanx-distal",
                "phalanx-intermediate",
                "phalanx-proximal",
            ][(j - 5) % 4];
            Some(format!("{finger}-{part}"))
        }
    }
}

/// The reference joint that receives the skinning weight of a WebXR joint.
///
/// Finger metacarpals fold into the wrist (palm); tips fold into their `*3`
/// joint (which carries the distal phalanx). Unknown names are `None`.
pub fn weight_target_of(webxr_name: &str) -> Option<usize> {
    match webxr_name {
        "wrist" => return Some(WRIST),
        "thumb-metacarpal" => return Some(3),
        "thumb-phalanx-proximal" => return Some(2),
        "thumb-phalanx-distal" | "thumb-tip" => return Some(1),
        _ => {}
    }
    let (f, finger) = WEBXR_FINGERS
        .iter()
        .enumerate()
        .find(|(_, finger)| webxr_name.starts_with(*finger))?;
    let base = 5 + 4 * f;
    match &webxr_name[finger.len()..] {
        "-metacarpal" => Some(WRIST),
        "-phalanx-proximal" => Some(base + 3),
        "-phalanx-intermediate" => Some(base + 2),
        "-phalanx-distal" | "-tip" => Some(base + 1),
        _ => None,
    }
}

/// All 25 WebXR joint names the importer expects.
pub fn expected_webxr_joint_names() -> Vec<String> {
    let mut names: Vec<String> = [
        "wrist",
        "thumb-metacarpal",
        "thumb-phalanx-proximal",
        "thumb-phalanx-distal",
        "thumb-tip",
    ]
    .into_iter()
    .map(String::from)
    .collect();
    for finger in WEBXR_FINGERS {
        for part in [
            "metacarpal",
            "phalanx-proximal",
            "phalanx-intermediate",
            "phalanx-distal",
            "tip",
        ] {
            names.push(format!("{finger}-{part}"));
        }
    }
    names
}

/// The rest skeleton in reference order, millimetres.
#[derive(Debug, Clone)]
pub struct RestSkeleton {
    /// Parent of each joint. `[22]`.
    pub parents: Vec<Option<usize>>,
    /// `model_from_joint` rest transforms (rotation = joint frame,
    /// translation = joint position, mm). `[22]`.
    pub model_from_joint: Vec<DMat4>,
}

impl RestSkeleton {
    /// Joint position `j` (mm).
    pub fn position(&self, j: usize) -> DVec3 {
        self.model_from_joint[j].w_axis.truncate()
    }
}

/// Builds the rest skeleton from the GLB joints.
///
/// `names[k]` and `model_from_webxr_joint[k]` describe GLB skin joint `k`
/// (bind-pose transform, mm). Returns the skeleton and `glb_to_reference`
/// (skin joint index -> reference joint receiving its weight).
pub fn build_rest_skeleton(
    names: &[String],
    model_from_webxr_joint: &[DMat4],
) -> Result<(RestSkeleton, Vec<usize>)> {
    ensure!(
        names.len() == model_from_webxr_joint.len(),
        "{} joint names for {} joint transforms",
        names.len(),
        model_from_webxr_joint.len()
    );
    let find = |name: &str| -> Result<usize> {
        names
            .iter()
            .position(|n| n == name)
            .with_context(|| format!("GLB skin has no joint named {name:?} (joints: {names:?})"))
    };
    for name in expected_webxr_joint_names() {
        find(&name)?;
    }
    let glb_to_reference = names
        .iter()
        .map(|n| {
            weight_target_of(n)
                .with_context(|| format!("GLB joint {n:?} is not a WebXR hand joint"))
        })
        .collect::<Result<Vec<_>>>()?;

    // 1. Positions (and the GLB frame used as the volar hint) per reference joint.
    let mut source_frame = vec![DMat4::IDENTITY; JOINT_COUNT];
    for j in 0..JOINT_COUNT {
        if let Some(src) = webxr_source_of(j) {
            source_frame[j] = model_from_webxr_joint[find(&src)?];
        }
    }
    let wrist = source_frame[WRIST].w_axis.truncate();
    let thumb1 = source_frame[THUMB1].w_axis.truncate();
    let mut positions: Vec<DVec3> = source_frame.iter().map(|m| m.w_axis.truncate()).collect();
    positions[THUMB0] = wrist + THUMB0_FRACTION * (thumb1 - wrist);
    // thumb0 takes its volar hint from the thumb metacarpal.
    source_frame[THUMB0] = source_frame[THUMB1];

    // 2. Palm normal of a right hand: (index1 - wrist) × (pinky1 - wrist)
    //    points out of the palm (volar side).
    let palm_normal = palm_normal(&positions);

    // 3. Frames.
    let parents: Vec<Option<usize>> = (0..JOINT_COUNT).map(reference_parent).collect();
    let child_of = |j: usize| (0..JOINT_COUNT).find(|&c| parents[c] == Some(j) && j != WRIST);
    let mut rotations = vec![DMat3::IDENTITY; JOINT_COUNT];
    let mut order: Vec<usize> = (0..JOINT_COUNT).collect();
    // Tips copy their parent's frame, so compute non-tips first.
    order.sort_by_key(|&j| child_of(j).is_none() && j != WRIST);
    for &j in &order {
        let (x_dir, volar_hint) = if j == WRIST {
            (positions[12] - positions[WRIST], palm_normal)
        } else if let Some(c) = child_of(j) {
            (
                positions[c] - positions[j],
                -source_frame[j].y_axis.truncate(),
            )
        } else {
            let p = parents[j].expect("tips have parents");
            rotations[j] = rotations[p];
            continue;
        };
        rotations[j] = frame_from_bone_and_volar(x_dir, volar_hint).with_context(|| {
            format!(
                "joint {}: degenerate bone or volar hint",
                REFERENCE_JOINT_NAMES[j]
            )
        })?;
    }
    let model_from_joint = (0..JOINT_COUNT)
        .map(|j| DMat4::from_mat3_translation(rotations[j], positions[j]))
        .collect();
    Ok((
        RestSkeleton {
            parents,
            model_from_joint,
        },
        glb_to_reference,
    ))
}

/// Unit palm normal (volar) of a right hand from joint positions in reference order.
pub fn palm_normal(positions: &[DVec3]) -> DVec3 {
    (positions[8] - positions[WRIST])
        .cross(positions[20] - positions[WRIST])
        .normalize()
}

/// Orthonormal right-handed frame: `x` along `bone`, `y` = `volar` made
/// orthogonal to `x`, `z = x × y`. `None` if either is degenerate or they are
/// closer than 30 degrees to parallel.
pub fn frame_from_bone_and_volar(bone: DVec3, volar: DVec3) -> Option<DMat3> {
    let x = bone.try_normalize()?;
    let v = volar.try_normalize()?;
    let y_raw = v - v.dot(x) * x;
    if y_raw.length() < 0.5 {
        return None;
    }
    let y = y_raw.normalize();
    let z = x.cross(y);
    Some(DMat3::from_cols(x, y, z))
}

/// Euler rotation `R = Rz · Ry · Rx` (x applied first), radians.
pub fn euler_rotation(euler: [f64; 3]) -> DMat4 {
    DMat4::from_rotation_z(euler[2])
        * DMat4::from_rotation_y(euler[1])
        * DMat4::from_rotation_x(euler[0])
}

/// Posed `model_from_joint`: `G_root = G*_root · R(e_root)`, `G_c = G_p · L_c · R(e_c)`
/// with `L_c = inverse(G*_p) · G*_c` the rest local transforms.
pub fn forward_kinematics(skeleton: &RestSkeleton, euler: &[[f64; 3]; JOINT_COUNT]) -> Vec<DMat4> {
    let rest = &skeleton.model_from_joint;
    let mut posed = vec![DMat4::IDENTITY; JOINT_COUNT];
    // Every parent has a larger index than its children, so go downward.
    for j in (0..JOINT_COUNT).rev() {
        posed[j] = match skeleton.parents[j] {
            Some(p) => {
                debug_assert!(p > j, "parent {p} of joint {j} must come later");
                posed[p] * (rest[p].inverse() * rest[j]) * euler_rotation(euler[j])
            }
            None => rest[j] * euler_rotation(euler[j]),
        };
    }
    posed
}

/// Displacement (mm) of the tip of the chain below `joint` when `joint`
/// alone rotates by `angle` radians about its local z axis.
pub fn tip_displacement_for_z_rotation(skeleton: &RestSkeleton, joint: usize, angle: f64) -> DVec3 {
    let mut tip = joint;
    while let Some(child) = (0..JOINT_COUNT).find(|&c| skeleton.parents[c] == Some(tip)) {
        tip = child;
    }
    let mut euler = [[0.0; 3]; JOINT_COUNT];
    euler[joint][2] = angle;
    let posed = forward_kinematics(skeleton, &euler);
    posed[tip].w_axis.truncate() - skeleton.position(tip)
}

/// Maps per-vertex GLB influences onto reference joints: merges duplicates,
/// drops zeros, renormalises to sum 1. Returns the rows and the largest
/// `|sum - 1|` before renormalisation.
pub fn fold_weights(
    influences: &[Vec<(usize, f64)>],
    glb_to_reference: &[usize],
) -> (Vec<Vec<(usize, f64)>>, f64) {
    let mut max_deviation = 0.0f64;
    let rows = influences
        .iter()
        .map(|row| {
            let mut dense = [0.0f64; JOINT_COUNT];
            for &(k, w) in row {
                dense[glb_to_reference[k]] += w;
            }
            let sum: f64 = dense.iter().sum();
            max_deviation = max_deviation.max((sum - 1.0).abs());
            dense
                .iter()
                .enumerate()
                .filter(|(_, w)| **w > 0.0)
                .map(|(j, w)| (j, w / sum))
                .collect()
        })
        .collect();
    (rows, max_deviation)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mapping_covers_every_webxr_joint_and_every_weighted_reference_joint() {
        let mut hit = [false; JOINT_COUNT];
        for name in expected_webxr_joint_names() {
            let j = weight_target_of(&name).unwrap_or_else(|| panic!("{name} unmapped"));
            hit[j] = true;
        }
        // Tips and thumb0 receive no weight; every other joint does.
        for j in 0..JOINT_COUNT {
            let tip = matches!(j, 0 | 5 | 9 | 13 | 17);
            assert_eq!(
                hit[j],
                !tip && j != THUMB0,
                "joint {}",
                REFERENCE_JOINT_NAMES[j]
            );
        }
        assert_eq!(weight_target_of("index-finger-metacarpal"), Some(WRIST));
        assert_eq!(weight_target_of("ring-finger-tip"), Some(14));
        assert_eq!(
            webxr_source_of(16).as_deref(),
            Some("ring-finger-phalanx-proximal")
        );
        assert_eq!(webxr_source_of(17).as_deref(), Some("pinky-finger-tip"));
    }

    #[test]
    fn parents_form_the_reference_tree() {
        for j in 0..JOINT_COUNT {
            assert_eq!(
                reference_parent(j),
                dhm_skin::REFERENCE_PARENTS[j],
                "joint {j}"
            );
        }
        assert_eq!(reference_parent(0), Some(1));
        assert_eq!(reference_parent(3), Some(4));
        assert_eq!(reference_parent(4), Some(21));
        assert_eq!(reference_parent(8), Some(21));
        assert_eq!(reference_parent(5), Some(6));
        assert_eq!(reference_parent(21), None);
    }

    #[test]
    fn frame_is_orthonormal_right_handed() {
        let r = frame_from_bone_and_volar(DVec3::new(1.0, 2.0, 0.5), DVec3::new(0.0, 1.0, -1.0))
            .unwrap();
        // Tolerance 1e-12: f64 round-off.
        assert!(
            (r.transpose() * r - DMat3::IDENTITY)
                .abs()
                .to_cols_array()
                .iter()
                .all(|e| *e < 1e-12)
        );
        assert!((r.determinant() - 1.0).abs() < 1e-12);
        assert!(r.x_axis.dot(DVec3::new(1.0, 2.0, 0.5).normalize()) > 1.0 - 1e-12);
        assert!(frame_from_bone_and_volar(DVec3::X, DVec3::X * 2.0).is_none());
    }

    #[test]
    fn fold_weights_merges_and_renormalises() {
        // GLB joints 0 -> ref 21, 1 -> ref 21, 2 -> ref 8.
        let (rows, dev) = fold_weights(&[vec![(0, 0.25), (1, 0.25), (2, 0.4)]], &[21, 21, 8]);
        assert_eq!(rows[0].len(), 2);
        // Tolerance 1e-15: exact binary fractions plus one division.
        assert!((rows[0][0].1 - 0.4 / 0.9).abs() < 1e-15 && rows[0][0].0 == 8);
        assert!((rows[0][1].1 - 0.5 / 0.9).abs() < 1e-15 && rows[0][1].0 == 21);
        assert!((dev - 0.1).abs() < 1e-12);
    }
}

//! The test oracle: slow, obvious f64 implementations of the whole
//! posing pipeline and of the reference code's Kabsch alignment, one joint
//! and one vertex at a time, written straight from the reference
//! conventions. The batched tensor code and the host kernels are tested
//! against them; `dhm pose` checks its f64 output with them, and the
//! synthetic studio poses its ground-truth subject with them (the ground
//! truth should come from the obvious implementation). Never on a hot path.

use crate::euler::rotation_from_euler_f64;
use crate::mat64::{
    IDENTITY4, Mat3, Mat4, det3, mat3_vec, mul3, mul4, rigid4, svd3, transform_point, translation,
    transpose3,
};
use crate::rig::RigData;
use crate::skeleton::{ALIGNMENT_JOINTS, topological_order};

/// How the root joint's global transform is chosen.
#[derive(Debug, Clone)]
pub enum RootF64 {
    /// `G_root = R(euler_root)`: the output lives in the wrist frame (test mode).
    Identity,
    /// `G_root = G*_root R(euler_root)`: model space.
    Rest,
    /// `G_root = X G*_root R(euler_root)`, `X` the Kabsch alignment of the refined
    /// rest alignment joints onto these world joints `[J][3]` (train mode).
    Aligned(Vec<[f64; 3]>),
}

/// Result of [`pose_hand_f64`].
#[derive(Debug, Clone)]
pub struct PosedF64 {
    /// Refined rest global transforms `G*` (model space).
    pub rest: Vec<Mat4>,
    /// Posed global transforms `G`.
    pub posed: Vec<Mat4>,
    /// Posed joint positions `[J][3]`.
    pub joints: Vec<[f64; 3]>,
    /// Posed vertices `[V][3]`.
    pub vertices: Vec<[f64; 3]>,
    /// The root alignment `X` (identity unless aligned).
    pub alignment: Mat4,
}

/// The whole reference pipeline in f64: refined skeleton, root, FK, LBS.
pub fn pose_hand_f64(
    rig: &RigData,
    euler: &[[f64; 3]],
    skeleton_corrective: &[[f64; 3]],
    vertex_offset: Option<&[[f64; 3]]>,
    root: &RootF64,
) -> PosedF64 {
    let nj = rig.parents.len();
    assert_eq!(euler.len(), nj, "euler: expected one row per joint");
    assert_eq!(
        skeleton_corrective.len(),
        nj,
        "skeleton_corrective: one row per joint"
    );
    let order = topological_order(&rig.parents);
    // 1. refined local transforms L*_j = L_j + [0 | dS_j].
    let local: Vec<Mat4> = (0..nj)
        .map(|j| {
            let mut l = rig.local_pose[j];
            for i in 0..3 {
                l[i][3] += skeleton_corrective[j][i];
            }
            l
        })
        .collect();
    // 2. refined rest pose G*.
    let root_joint = rig
        .parents
        .iter()
        .position(|p| p.is_none())
        .expect("one root");
    let mut rest = vec![IDENTITY4; nj];
    for &j in &order {
        rest[j] = match rig.parents[j] {
            None => rig.global_pose[j],
            Some(p) => mul4(&rest[p], &local[j]),
        };
    }
    // 3. root alignment.
    let alignment = match root {
        RootF64::Identity | RootF64::Rest => IDENTITY4,
        RootF64::Aligned(target) => {
            let src: Vec<[f64; 3]> = ALIGNMENT_JOINTS
                .iter()
                .map(|&j| translation(&rest[j]))
                .collect();
            let dst: Vec<[f64; 3]> = ALIGNMENT_JOINTS.iter().map(|&j| target[j]).collect();
            let (r, t) = kabsch_svd_f64(&src, &dst);
            rigid4(&r, t)
        }
    };
    // 4. posed FK.
    let mut posed = vec![IDENTITY4; nj];
    for &j in &order {
        let rot = rigid4(&rotation_from_euler_f64(euler[j]), [0.0; 3]);
        posed[j] = match rig.parents[j] {
            None => match root {
                RootF64::Identity => rot,
                _ => mul4(&alignment, &mul4(&rest[root_joint], &rot)),
            },
            Some(p) => mul4(&posed[p], &mul4(&local[j], &rot)),
        };
    }
    // 5. LBS with the inverse bind matrices of the file.
    let skin: Vec<Mat4> = (0..nj)
        .map(|j| mul4(&posed[j], &rig.global_pose_inv[j]))
        .collect();
    let vertices = rig
        .template_vertices
        .iter()
        .enumerate()
        .map(|(v, x)| {
            let mut p = *x;
            if let Some(off) = vertex_offset {
                for i in 0..3 {
                    p[i] += off[v][i];
                }
            }
            let mut out = [0.0; 3];
            for j in 0..nj {
                let w = rig.skinning_weights[v * nj + j];
                if w != 0.0 {
                    let q = transform_point(&skin[j], p);
                    for i in 0..3 {
                        out[i] += w * q[i];
                    }
                }
            }
            out
        })
        .collect();
    let joints = posed.iter().map(translation).collect();
    PosedF64 {
        rest,
        posed,
        joints,
        vertices,
        alignment,
    }
}

/// Kabsch alignment exactly as the reference code: `H = (A - a)^T (B - b)`,
/// SVD `H = U S V^T`, `R = V U^T`, flip the sign of V's last column when
/// `det(R) < 0`, `t = b - R a`. Returns `(R, t)` with `R a_i + t ~ b_i`.
pub fn kabsch_svd_f64(a: &[[f64; 3]], b: &[[f64; 3]]) -> (Mat3, [f64; 3]) {
    assert_eq!(a.len(), b.len(), "kabsch: point counts differ");
    let n = a.len() as f64;
    let ca = centroid(a);
    let cb = centroid(b);
    let mut h = [[0.0; 3]; 3];
    for (p, q) in a.iter().zip(b) {
        for i in 0..3 {
            for j in 0..3 {
                h[i][j] += (p[i] - ca[i]) * (q[j] - cb[j]);
            }
        }
    }
    let _ = n;
    let (u, _s, mut v) = svd3(&h);
    let mut r = mul3(&v, &transpose3(&u));
    if det3(&r) < 0.0 {
        for row in v.iter_mut() {
            row[2] = -row[2];
        }
        r = mul3(&v, &transpose3(&u));
    }
    let rc = mat3_vec(&r, ca);
    (r, [cb[0] - rc[0], cb[1] - rc[1], cb[2] - rc[2]])
}

fn centroid(p: &[[f64; 3]]) -> [f64; 3] {
    let mut c = [0.0; 3];
    for q in p {
        for i in 0..3 {
            c[i] += q[i] / p.len() as f64;
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kabsch_recovers_a_known_motion() {
        let r = rotation_from_euler_f64([0.4, -1.2, 2.5]);
        let t = [10.0, -200.0, 35.0];
        let a = [
            [0.0, 0.0, 0.0],
            [80.0, 5.0, 1.0],
            [75.0, 25.0, -3.0],
            [70.0, 45.0, 2.0],
            [60.0, 62.0, 0.0],
        ];
        let b: Vec<[f64; 3]> = a
            .iter()
            .map(|p| {
                let q = mat3_vec(&r, *p);
                [q[0] + t[0], q[1] + t[1], q[2] + t[2]]
            })
            .collect();
        let (r2, t2) = kabsch_svd_f64(&a, &b);
        for i in 0..3 {
            assert!((t2[i] - t[i]).abs() < 1e-9);
            for j in 0..3 {
                assert!((r2[i][j] - r[i][j]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn kabsch_never_returns_a_reflection() {
        // Mirror images: the best proper rotation, det +1.
        let a = [
            [1.0, 0.0, 0.0],
            [0.0, 2.0, 0.0],
            [0.0, 0.0, 3.0],
            [1.0, 1.0, 1.0],
        ];
        let b: Vec<[f64; 3]> = a.iter().map(|p| [-p[0], p[1], p[2]]).collect();
        let (r, _) = kabsch_svd_f64(&a, &b);
        assert!((det3(&r) - 1.0).abs() < 1e-12);
    }
}

//! Slow, obvious f64 implementations of the kinematics, one joint and one
//! vertex at a time, written straight from the reference conventions. They
//! are the test oracle for the batched tensor code and the f64 check of
//! `dhm pose`; never use them on a hot path.

use crate::rig::RigData;
use crate::skeleton::{ALIGNMENT_JOINTS, dof_entries};

/// Row-major 4x4 matrix.
pub type Mat4 = [[f64; 4]; 4];
/// Row-major 3x3 matrix.
pub type Mat3 = [[f64; 3]; 3];

/// The 4x4 identity.
pub const IDENTITY4: Mat4 = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// `a * b` for 4x4 matrices.
pub fn mul4(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut out = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            out[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

/// `a * b` for 3x3 matrices.
pub fn mul3(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

/// Transpose of a 3x3 matrix.
pub fn transpose3(a: &Mat3) -> Mat3 {
    let mut t = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            t[i][j] = a[j][i];
        }
    }
    t
}

/// Determinant of a 3x3 matrix.
pub fn det3(a: &Mat3) -> f64 {
    a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
        - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
}

/// A rigid 4x4 transform from rotation and translation.
pub fn rigid4(r: &Mat3, t: [f64; 3]) -> Mat4 {
    let mut m = IDENTITY4;
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = r[i][j];
        }
        m[i][3] = t[i];
    }
    m
}

/// `m * [p; 1]`, dropping the homogeneous coordinate.
pub fn transform_point(m: &Mat4, p: [f64; 3]) -> [f64; 3] {
    let mut out = [0.0; 3];
    for i in 0..3 {
        out[i] = m[i][0] * p[0] + m[i][1] * p[1] + m[i][2] * p[2] + m[i][3];
    }
    out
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

/// Translation column of a 4x4 transform.
pub fn translation(m: &Mat4) -> [f64; 3] {
    [m[0][3], m[1][3], m[2][3]]
}

/// Joints ordered so that parents come before children.
pub fn topological_order(parents: &[Option<usize>]) -> Vec<usize> {
    let n = parents.len();
    let mut done = vec![false; n];
    let mut order = Vec::with_capacity(n);
    while order.len() < n {
        let before = order.len();
        for j in 0..n {
            if !done[j] && parents[j].is_none_or(|p| done[p]) {
                done[j] = true;
                order.push(j);
            }
        }
        assert!(order.len() > before, "parents must be acyclic");
    }
    order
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

/// `m * v` for a 3x3 matrix.
pub fn mat3_vec(m: &Mat3, v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// SVD of a 3x3 matrix by one-sided Jacobi: `a = U diag(s) V^T`, singular
/// values sorted in decreasing order, `U` and `V` orthogonal.
pub fn svd3(a: &Mat3) -> (Mat3, [f64; 3], Mat3) {
    // Work on the columns of W = A V; V accumulates the rotations.
    let mut w = *a;
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..60 {
        let mut off = 0.0f64;
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            let (mut alpha, mut beta, mut gamma) = (0.0, 0.0, 0.0);
            for i in 0..3 {
                alpha += w[i][p] * w[i][p];
                beta += w[i][q] * w[i][q];
                gamma += w[i][p] * w[i][q];
            }
            off = off.max(gamma.abs() / (alpha * beta).sqrt().max(1e-300));
            if gamma.abs() < 1e-300 {
                continue;
            }
            let zeta = (beta - alpha) / (2.0 * gamma);
            let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
            let t = if zeta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (1.0 + t * t).sqrt();
            let s = c * t;
            for m in [&mut w, &mut v] {
                for row in m.iter_mut() {
                    let (x, y) = (row[p], row[q]);
                    row[p] = c * x - s * y;
                    row[q] = s * x + c * y;
                }
            }
        }
        if off < 1e-15 {
            break;
        }
    }
    let mut s = [0.0; 3];
    for j in 0..3 {
        s[j] = (0..3).map(|i| w[i][j] * w[i][j]).sum::<f64>().sqrt();
    }
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&x, &y| s[y].total_cmp(&s[x]));
    let mut u = [[0.0; 3]; 3];
    let mut vs = [[0.0; 3]; 3];
    let mut ss = [0.0; 3];
    for (k, &j) in idx.iter().enumerate() {
        ss[k] = s[j];
        for i in 0..3 {
            vs[i][k] = v[i][j];
            u[i][k] = if s[j] > 1e-300 { w[i][j] / s[j] } else { 0.0 };
        }
    }
    // Complete U where singular values vanish (rank-deficient input).
    if ss[2] <= 1e-12 * ss[0].max(1e-300) {
        let c = cross([u[0][0], u[1][0], u[2][0]], [u[0][1], u[1][1], u[2][1]]);
        for i in 0..3 {
            u[i][2] = c[i];
        }
    }
    (u, ss, vs)
}

/// Cross product.
pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn svd_reconstructs() {
        let a = [[2.0, -1.0, 0.5], [0.3, 4.0, 1.0], [-2.0, 0.1, 3.0]];
        let (u, s, v) = svd3(&a);
        let us = [
            [u[0][0] * s[0], u[0][1] * s[1], u[0][2] * s[2]],
            [u[1][0] * s[0], u[1][1] * s[1], u[1][2] * s[2]],
            [u[2][0] * s[0], u[2][1] * s[1], u[2][2] * s[2]],
        ];
        let r = mul3(&us, &transpose3(&v));
        for i in 0..3 {
            for j in 0..3 {
                assert!((r[i][j] - a[i][j]).abs() < 1e-12);
            }
        }
        assert!(s[0] >= s[1] && s[1] >= s[2]);
    }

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

//! Small f64 matrix helpers on plain arrays (row-major `[[f64; 4]; 4]`
//! rigid transforms, 3x3 products, a 3x3 SVD): the host-side math of the
//! f64 forward kinematics, the rig's rest transforms, the hand-model files
//! and the test oracle.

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

/// Translation column of a 4x4 transform.
pub fn translation(m: &Mat4) -> [f64; 3] {
    [m[0][3], m[1][3], m[2][3]]
}

/// `m * v` for a 3x3 matrix.
pub fn mat3_vec(m: &Mat3, v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// Cross product.
pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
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
}

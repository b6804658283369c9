//! Differentiable rigid (Kabsch) alignment.
//!
//! The reference takes the SVD of the cross-covariance `H` and sets
//! `R = V U^T` with a reflection fix. The same optimal proper rotation is the
//! top eigenvector `q` of Horn's symmetric 4x4 matrix `N(H)` (as a unit
//! quaternion). We solve that 4x4 eigenproblem on the host (detached), then
//! re-attach first-order sensitivity with ordinary tensor ops:
//! `q = q* + P (N - stopgrad(N)) q*`, `P = sum_{i>0} v_i v_i^T / (l_0 - l_i)`,
//! which has the value `q*` and exactly the eigenvector derivative
//! `dq = (l_0 I - N)^+ dN q*`. So gradients flow through the alignment into
//! both point sets, as they flow through the SVD in the reference.

use burn::tensor::Tensor;

use crate::tensor_util::{assert_shape, constant_like};

/// Maps the 9 entries of `H` (row-major, `S_ab = H[a][b]`) to the 16 entries
/// of Horn's matrix `N`.
fn horn_matrix() -> Vec<f64> {
    // N rows (w, x, y, z); entries as sums of +-S_ab.
    let s = |a: usize, b: usize| a * 3 + b;
    let terms: [[&[(usize, f64)]; 4]; 4] = [
        [
            &[(s(0, 0), 1.0), (s(1, 1), 1.0), (s(2, 2), 1.0)],
            &[(s(1, 2), 1.0), (s(2, 1), -1.0)],
            &[(s(2, 0), 1.0), (s(0, 2), -1.0)],
            &[(s(0, 1), 1.0), (s(1, 0), -1.0)],
        ],
        [
            &[(s(1, 2), 1.0), (s(2, 1), -1.0)],
            &[(s(0, 0), 1.0), (s(1, 1), -1.0), (s(2, 2), -1.0)],
            &[(s(0, 1), 1.0), (s(1, 0), 1.0)],
            &[(s(2, 0), 1.0), (s(0, 2), 1.0)],
        ],
        [
            &[(s(2, 0), 1.0), (s(0, 2), -1.0)],
            &[(s(0, 1), 1.0), (s(1, 0), 1.0)],
            &[(s(0, 0), -1.0), (s(1, 1), 1.0), (s(2, 2), -1.0)],
            &[(s(1, 2), 1.0), (s(2, 1), 1.0)],
        ],
        [
            &[(s(0, 1), 1.0), (s(1, 0), -1.0)],
            &[(s(2, 0), 1.0), (s(0, 2), 1.0)],
            &[(s(1, 2), 1.0), (s(2, 1), 1.0)],
            &[(s(0, 0), -1.0), (s(1, 1), -1.0), (s(2, 2), 1.0)],
        ],
    ];
    let mut m = vec![0.0; 9 * 16];
    for (r, row) in terms.iter().enumerate() {
        for (c, entry) in row.iter().enumerate() {
            for &(k, sign) in entry.iter() {
                m[k * 16 + r * 4 + c] += sign;
            }
        }
    }
    m
}

/// Maps `q q^T` (16 entries, quaternion order w, x, y, z) to the 9 entries of
/// the rotation matrix; homogeneous of degree 2, exact for unit `q`.
fn quaternion_to_rotation_matrix() -> Vec<f64> {
    let mut m = vec![0.0; 16 * 9];
    let mut add = |a: usize, b: usize, row: usize, col: usize, v: f64| {
        m[(a * 4 + b) * 9 + row * 3 + col] += v;
    };
    let (w, x, y, z) = (0, 1, 2, 3);
    // Diagonal: w^2 + x^2 - y^2 - z^2, etc.
    for (i, signs) in [
        [1.0, 1.0, -1.0, -1.0],
        [1.0, -1.0, 1.0, -1.0],
        [1.0, -1.0, -1.0, 1.0],
    ]
    .iter()
    .enumerate()
    {
        for (k, &s) in signs.iter().enumerate() {
            add(k, k, i, i, s);
        }
    }
    // Off-diagonal: 2(xy - wz) etc., split symmetrically over (a,b) and (b,a).
    let mut off = |a: usize, b: usize, row: usize, col: usize, v: f64| {
        add(a, b, row, col, v);
        add(b, a, row, col, v);
    };
    off(x, y, 0, 1, 1.0);
    off(w, z, 0, 1, -1.0);
    off(x, z, 0, 2, 1.0);
    off(w, y, 0, 2, 1.0);
    off(x, y, 1, 0, 1.0);
    off(w, z, 1, 0, 1.0);
    off(y, z, 1, 2, 1.0);
    off(w, x, 1, 2, -1.0);
    off(x, z, 2, 0, 1.0);
    off(w, y, 2, 0, -1.0);
    off(y, z, 2, 1, 1.0);
    off(w, x, 2, 1, 1.0);
    m
}

/// Eigen-decomposition of a symmetric 4x4 matrix by cyclic Jacobi.
/// Returns eigenvalues (descending) and eigenvectors as columns `v[i][k]`.
pub(crate) fn symmetric_eigen4(a: [[f64; 4]; 4]) -> ([f64; 4], [[f64; 4]; 4]) {
    let mut a = a;
    let mut v = [[0.0; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..100 {
        let off: f64 = (0..4)
            .flat_map(|i| (0..4).map(move |j| (i, j)))
            .filter(|(i, j)| i != j)
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        let scale: f64 = (0..4).map(|i| a[i][i] * a[i][i]).sum::<f64>() + off;
        if off <= 1e-30 * scale.max(1e-300) {
            break;
        }
        for p in 0..4 {
            for q in p + 1..4 {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..4 {
                    let (akp, akq) = (a[k][p], a[k][q]);
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..4 {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let (vp, vq) = (row[p], row[q]);
                    row[p] = c * vp - s * vq;
                    row[q] = s * vp + c * vq;
                }
            }
        }
    }
    let mut idx = [0usize, 1, 2, 3];
    idx.sort_by(|&x, &y| a[y][y].total_cmp(&a[x][x]));
    let mut vals = [0.0; 4];
    let mut vecs = [[0.0; 4]; 4];
    for (k, &i) in idx.iter().enumerate() {
        vals[k] = a[i][i];
        for r in 0..4 {
            vecs[r][k] = v[r][i];
        }
    }
    (vals, vecs)
}

/// Why weighted target points cannot fix a rotation, or `None` when they
/// can: fewer than three points of positive weight, all of them at one
/// point, or all on one line (within `1e-6` of their spread, mm). A rigid
/// alignment onto such targets has no unique rotation, and
/// [`kabsch_align`] would return an arbitrary one.
///
/// # Shapes
/// - points: `[N]` (mm); weights: `[N]` (non-negative)
pub fn alignment_degeneracy(points: &[[f64; 3]], weights: &[f64]) -> Option<String> {
    assert_eq!(points.len(), weights.len(), "one weight per point");
    let used: Vec<glam::DVec3> = points
        .iter()
        .zip(weights)
        .filter(|(_, w)| **w > 0.0)
        .map(|(p, _)| glam::DVec3::from_array(*p))
        .collect();
    if used.len() < 3 {
        return Some(format!(
            "{} of {} alignment points are valid, at least 3 are needed",
            used.len(),
            points.len()
        ));
    }
    if used.iter().any(|p| !p.is_finite()) {
        return Some("an alignment point is not finite".into());
    }
    let far = used
        .iter()
        .copied()
        .max_by(|a, b| {
            a.distance_squared(used[0])
                .total_cmp(&b.distance_squared(used[0]))
        })
        .expect("three points");
    let spread = far.distance(used[0]);
    if spread <= 1e-6 {
        return Some("the valid alignment points coincide".into());
    }
    let axis = (far - used[0]) / spread;
    let off_line = used
        .iter()
        .map(|p| (*p - used[0]).reject_from_normalized(axis).length())
        .fold(0.0f64, f64::max);
    if off_line <= 1e-6 * spread.max(1.0) {
        return Some("the valid alignment points lie on one line".into());
    }
    None
}

/// Rigid alignment (rotation + translation, no scale) of `source` onto
/// `target`, minimising `sum_i w_i |R s_i + t - t_i|^2`, differentiable in
/// both point sets. Equals the reference Kabsch (SVD with reflection fix).
/// Weights `None` = all ones (the reference); zero weights drop points.
///
/// # Shapes
/// - source: `[B, N, 3]`
/// - target: `[B, N, 3]`
/// - weights: `[B, N]` (non-negative, at least 3 non-collinear points weighted)
/// - returns: rotation `[B, 3, 3]`, translation `[B, 3]`
pub fn kabsch_align(
    source: Tensor<3>,
    target: Tensor<3>,
    weights: Option<Tensor<2>>,
) -> (Tensor<3>, Tensor<2>) {
    assert_shape("source", &source, [None, None, Some(3)]);
    let [b, n, _] = source.dims();
    let like = source.clone();
    assert_shape("target", &target, [Some(b), Some(n), Some(3)]);
    let w = match weights {
        Some(w) => {
            assert_shape("weights", &w, [Some(b), Some(n)]);
            w.reshape([b, n, 1])
        }
        None => constant_like(vec![1.0; b * n], [b, n, 1], &like),
    };
    let w_sum = w.clone().sum_dim(1); // [B,1,1]
    let source_centroid = (source.clone() * w.clone()).sum_dim(1) / w_sum.clone(); // [B,1,3]
    let target_centroid = (target.clone() * w.clone()).sum_dim(1) / w_sum;
    let a = source - source_centroid.clone();
    let bb = target - target_centroid.clone();
    // H[a][b] = sum_i w_i A_ia B_ib
    let h = (a * w).swap_dims(1, 2).matmul(bb); // [B,3,3]
    let n_mat = h
        .reshape([b, 9])
        .matmul(constant_like(horn_matrix(), [9, 16], &like))
        .reshape([b, 4, 4]);

    // Host: top eigenvector and the pseudo-inverse of (l0 I - N) on its complement.
    let n_host: Vec<f64> = n_mat
        .clone()
        .detach()
        .try_into_vec_as::<f64>()
        .expect("N to host");
    let mut q_star = Vec::with_capacity(b * 4);
    let mut p_mat = Vec::with_capacity(b * 16);
    for k in 0..b {
        let mut m = [[0.0; 4]; 4];
        for r in 0..4 {
            for c in 0..4 {
                // Symmetrise against round-off.
                m[r][c] = 0.5 * (n_host[k * 16 + r * 4 + c] + n_host[k * 16 + c * 4 + r]);
            }
        }
        let (vals, vecs) = symmetric_eigen4(m);
        // Sign convention: w >= 0 (q and -q are the same rotation).
        let sign = if vecs[0][0] < 0.0 { -1.0 } else { 1.0 };
        for r in 0..4 {
            q_star.push(sign * vecs[r][0]);
        }
        let scale = vals[0].abs().max(1e-12);
        let mut p = [[0.0; 4]; 4];
        for i in 1..4 {
            let gap = (vals[0] - vals[i]).max(1e-9 * scale);
            for r in 0..4 {
                for c in 0..4 {
                    p[r][c] += vecs[r][i] * vecs[c][i] / gap;
                }
            }
        }
        p_mat.extend(p.iter().flatten());
    }
    let q_star = constant_like(q_star, [b, 4, 1], &like);
    let p_mat = constant_like(p_mat, [b, 4, 4], &like);
    let dn = n_mat.clone() - n_mat.detach();
    let q = q_star.clone() + p_mat.matmul(dn.matmul(q_star)); // [B,4,1]
    let qq = q.clone().matmul(q.swap_dims(1, 2)).reshape([b, 16]);
    let rotation = qq
        .matmul(constant_like(
            quaternion_to_rotation_matrix(),
            [16, 9],
            &like,
        ))
        .reshape([b, 3, 3]);
    let translation = target_centroid.reshape([b, 3])
        - rotation
            .clone()
            .matmul(source_centroid.reshape([b, 3, 1]))
            .reshape([b, 3]);
    (rotation, translation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::euler::rotation_from_euler_f64;
    use crate::mat64::mat3_vec;
    use crate::reference::kabsch_svd_f64;
    use crate::rng::SplitMix64;
    use burn::tensor::{DType, Device, TensorData};

    fn points(v: &[[f64; 3]], device: &Device) -> Tensor<3> {
        Tensor::from_data(
            TensorData::new(
                v.iter().flatten().copied().collect::<Vec<_>>(),
                [1, v.len(), 3],
            ),
            (device, DType::F64),
        )
    }

    #[test]
    fn recovers_a_known_rigid_motion_and_matches_svd_kabsch() {
        let device = Device::flex();
        let mut rng = SplitMix64::new(1);
        for trial in 0..20 {
            let a: Vec<[f64; 3]> = (0..5)
                .map(|_| {
                    [
                        rng.uniform(-50.0, 50.0),
                        rng.uniform(-50.0, 50.0),
                        rng.uniform(-10.0, 10.0),
                    ]
                })
                .collect();
            let r = rotation_from_euler_f64([
                rng.uniform(-3.0, 3.0),
                rng.uniform(-1.5, 1.5),
                rng.uniform(-3.0, 3.0),
            ]);
            let t = [
                rng.uniform(-500.0, 500.0),
                rng.uniform(-500.0, 500.0),
                rng.uniform(-500.0, 500.0),
            ];
            let noise = if trial % 2 == 0 { 0.0 } else { 5.0 };
            let b: Vec<[f64; 3]> = a
                .iter()
                .map(|p| {
                    let q = mat3_vec(&r, *p);
                    [
                        q[0] + t[0] + rng.uniform(-noise, noise),
                        q[1] + t[1] + rng.uniform(-noise, noise),
                        q[2] + t[2] + rng.uniform(-noise, noise),
                    ]
                })
                .collect();
            let (rt, tt) = kabsch_align(points(&a, &device), points(&b, &device), None);
            let rt: Vec<f64> = rt.try_into_vec_as::<f64>().unwrap();
            let tt: Vec<f64> = tt.try_into_vec_as::<f64>().unwrap();
            let (rr, tr) = kabsch_svd_f64(&a, &b);
            for i in 0..3 {
                assert!((tt[i] - tr[i]).abs() < 1e-8, "translation vs SVD Kabsch");
                for j in 0..3 {
                    assert!(
                        (rt[i * 3 + j] - rr[i][j]).abs() < 1e-10,
                        "rotation vs SVD Kabsch"
                    );
                    if noise == 0.0 {
                        assert!(
                            (rt[i * 3 + j] - r[i][j]).abs() < 1e-10,
                            "known rotation recovered"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn alignment_gradient_matches_finite_differences() {
        let device = Device::flex().autodiff();
        let mut rng = SplitMix64::new(4);
        let a: Vec<[f64; 3]> = (0..5)
            .map(|_| {
                [
                    rng.uniform(-50.0, 50.0),
                    rng.uniform(-50.0, 50.0),
                    rng.uniform(-20.0, 20.0),
                ]
            })
            .collect();
        let b: Vec<[f64; 3]> = (0..5)
            .map(|_| {
                [
                    rng.uniform(-50.0, 50.0),
                    rng.uniform(-50.0, 50.0),
                    rng.uniform(-20.0, 20.0),
                ]
            })
            .collect();
        let r_up: Vec<f64> = (0..12).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let objective = |a: &[[f64; 3]], b: &[[f64; 3]]| {
            let (r, t) = kabsch_svd_f64(a, b);
            let flat: Vec<f64> = r.iter().flatten().copied().chain(t).collect();
            flat.iter().zip(&r_up).map(|(x, y)| x * y).sum::<f64>()
        };
        let at = points(&a, &device).require_grad();
        let bt = points(&b, &device).require_grad();
        let (r, t) = kabsch_align(at.clone(), bt.clone(), None);
        let up_r = Tensor::<3>::from_data(
            TensorData::new(r_up[..9].to_vec(), [1, 3, 3]),
            (&device, DType::F64),
        );
        let up_t = Tensor::<2>::from_data(
            TensorData::new(r_up[9..].to_vec(), [1, 3]),
            (&device, DType::F64),
        );
        let grads = ((r * up_r).sum() + (t * up_t).sum()).backward();
        for (which, tensor) in [&at, &bt].iter().enumerate() {
            let g: Vec<f64> = tensor
                .grad(&grads)
                .unwrap()
                .try_into_vec_as::<f64>()
                .unwrap();
            for k in 0..15 {
                let h = 1e-6;
                let bump = |d: f64| {
                    let (mut a2, mut b2) = (a.clone(), b.clone());
                    let arr = if which == 0 { &mut a2 } else { &mut b2 };
                    arr[k / 3][k % 3] += d;
                    objective(&a2, &b2)
                };
                let fd = (bump(h) - bump(-h)) / (2.0 * h);
                assert!(
                    (g[k] - fd).abs() < 1e-6 * (1.0 + fd.abs()),
                    "set {which} entry {k}: {} vs {fd}",
                    g[k]
                );
            }
        }
    }
    #[test]
    fn degenerate_alignment_targets_are_named() {
        let p = |x: f64, y: f64, z: f64| [x, y, z];
        let good = [p(0., 0., 0.), p(10., 0., 0.), p(0., 10., 0.), p(5., 5., 5.)];
        assert_eq!(alignment_degeneracy(&good, &[1.0; 4]), None);
        // Too few valid.
        let e = alignment_degeneracy(&good, &[1.0, 0.0, 0.0, 1.0]).unwrap();
        assert!(e.contains("2 of 4"), "{e}");
        assert!(
            alignment_degeneracy(&good, &[0.0; 4])
                .unwrap()
                .contains("0 of 4")
        );
        // Coincident.
        let same = [p(3., 4., 5.); 4];
        assert!(
            alignment_degeneracy(&same, &[1.0; 4])
                .unwrap()
                .contains("coincide")
        );
        // Collinear (and a point off the line with weight 0 does not count).
        let line = [p(0., 0., 0.), p(1., 1., 1.), p(2., 2., 2.), p(0., 9., 0.)];
        let e = alignment_degeneracy(&line, &[1.0, 1.0, 1.0, 0.0]).unwrap();
        assert!(e.contains("one line"), "{e}");
        assert_eq!(alignment_degeneracy(&line, &[1.0; 4]), None);
        // Not finite.
        let bad = [p(0., 0., 0.), p(1., 0., 0.), p(f64::NAN, 0., 0.)];
        assert!(
            alignment_degeneracy(&bad, &[1.0; 3])
                .unwrap()
                .contains("finite")
        );
    }
}

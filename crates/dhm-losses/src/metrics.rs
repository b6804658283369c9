//! Evaluation metrics on host `f64` arrays (mm): the paper's joint error
//! `P_err` and mesh error `M_err`, the reverse mesh direction, and the exact
//! per-vertex error when prediction and ground truth share a topology.
//!
//! - `P_err`: mean Euclidean distance between predicted and annotated joints,
//!   over the valid joints only ([`joint_position_error_mm`]).
//! - `M_err`: mean distance from every output vertex to the closest point of
//!   the reference (scan) *surface*, point-to-triangle through
//!   [`TriangleBvh`] ([`mesh_surface_error`]). The reverse direction (scan
//!   vertices to the output surface) penalises missing parts that `M_err`
//!   cannot see; the symmetric value is the average of the two means.
//! - `V_err`: mean `|p_v - g_v|` over vertices ([`vertex_error_mm`]), only
//!   meaningful for synthetic data with ground-truth meshes of the template
//!   topology.
//!
//! Averaging over a test set goes through [`ErrorAccumulator`]: its mean is
//! over *all* values of *all* samples (for `P_err`: every valid joint of
//! every sample, so a sample with fewer valid joints weighs less), not the
//! mean of per-sample means.
//!
//! Nothing here is differentiable and nothing reads files.

use serde::{Deserialize, Serialize};

use crate::LossError;
use crate::nearest::TriangleBvh;

/// Errors of the mesh metrics (bad meshes from files).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MetricError {
    /// A mesh needed for a metric has no vertex or no triangle.
    #[error("{mesh} mesh: has no {what}, the surface error is undefined")]
    EmptyMesh {
        /// Which mesh (`"output"` or `"scan"`).
        mesh: &'static str,
        /// What is missing (`"vertices"` or `"triangles"`).
        what: &'static str,
    },
    /// A triangle of a mesh refers to a missing vertex.
    #[error("{mesh} mesh: {source}")]
    Faces {
        /// Which mesh (`"output"` or `"scan"`).
        mesh: &'static str,
        /// The face error.
        #[source]
        source: LossError,
    },
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Distances (mm) between predicted and annotated joints, valid joints only,
/// in joint order.
///
/// # Shapes
/// - pred, gt, valid: `[J]`.
///
/// # Panics
/// If the three lengths differ (a bug of the caller).
pub fn joint_distances_mm(pred: &[[f64; 3]], gt: &[[f64; 3]], valid: &[bool]) -> Vec<f64> {
    assert_eq!(pred.len(), gt.len(), "gt joints: expected [J] = pred's");
    assert_eq!(pred.len(), valid.len(), "joint validity: expected [J]");
    pred.iter()
        .zip(gt)
        .zip(valid)
        .filter(|(_, v)| **v)
        .map(|((p, g), _)| distance(*p, *g))
        .collect()
}

/// `P_err` of one sample: the mean joint distance (mm) over the valid joints;
/// `None` when no joint is valid.
///
/// # Shapes
/// - pred, gt, valid: `[J]`.
///
/// # Panics
/// If the three lengths differ (a bug of the caller).
pub fn joint_position_error_mm(pred: &[[f64; 3]], gt: &[[f64; 3]], valid: &[bool]) -> Option<f64> {
    mean(&joint_distances_mm(pred, gt, valid))
}

/// Per-vertex distances `|p_v - g_v|` (mm); `None` when the vertex counts
/// differ (the topologies cannot match).
///
/// # Shapes
/// - pred, gt: `[V]`; returns `[V]`.
pub fn vertex_errors_mm(pred: &[[f64; 3]], gt: &[[f64; 3]]) -> Option<Vec<f64>> {
    (pred.len() == gt.len()).then(|| pred.iter().zip(gt).map(|(p, g)| distance(*p, *g)).collect())
}

/// `V_err`: mean `|p_v - g_v|` (mm) over the vertices; `None` when the vertex
/// counts differ or the meshes are empty.
///
/// # Shapes
/// - pred, gt: `[V]`.
pub fn vertex_error_mm(pred: &[[f64; 3]], gt: &[[f64; 3]]) -> Option<f64> {
    mean(&vertex_errors_mm(pred, gt)?)
}

/// Both directions of the surface error of one output mesh against one
/// reference (scan) mesh.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeshSurfaceError {
    /// `M_err`: mean over output vertices of the distance to the closest
    /// point of the scan surface (mm).
    pub output_to_scan_mm: f64,
    /// Mean over scan vertices of the distance to the closest point of the
    /// output surface (mm).
    pub scan_to_output_mm: f64,
    /// `(output_to_scan_mm + scan_to_output_mm) / 2`.
    pub symmetric_mm: f64,
    /// `[V_out]`: output-to-scan distance of every output vertex (mm), for
    /// colour maps.
    pub per_vertex_mm: Vec<f64>,
    /// `[V_scan]`: scan-to-output distance of every scan vertex (mm).
    pub per_scan_vertex_mm: Vec<f64>,
}

/// A reference (scan) surface prepared once for many output meshes (e.g. the
/// predictions of every camera of one frame).
#[derive(Clone)]
pub struct ReferenceSurface {
    vertices: Vec<[f64; 3]>,
    bvh: TriangleBvh,
}

impl ReferenceSurface {
    /// Builds the triangle BVH of the scan.
    ///
    /// # Shapes
    /// - vertices: `[V_scan]` (mm); triangles: `[F_scan]` ids into `vertices`.
    pub fn new(vertices: &[[f64; 3]], triangles: &[[u32; 3]]) -> Result<Self, MetricError> {
        check_mesh("scan", vertices, triangles)?;
        let bvh = TriangleBvh::new(vertices, triangles).map_err(|source| MetricError::Faces {
            mesh: "scan",
            source,
        })?;
        Ok(Self {
            vertices: vertices.to_vec(),
            bvh,
        })
    }

    /// Surface errors of one output mesh against this scan, both
    /// directions (the reverse one builds a BVH of the output mesh).
    ///
    /// # Shapes
    /// - pred_verts: `[V_out]` (mm, same frame as the scan); pred_faces: `[F_out]`.
    pub fn mesh_surface_error(
        &self,
        pred_verts: &[[f64; 3]],
        pred_faces: &[[u32; 3]],
    ) -> Result<MeshSurfaceError, MetricError> {
        check_mesh("output", pred_verts, pred_faces)?;
        let output_bvh =
            TriangleBvh::new(pred_verts, pred_faces).map_err(|source| MetricError::Faces {
                mesh: "output",
                source,
            })?;
        let (per_vertex_mm, per_scan_vertex_mm) = rayon::join(
            || self.bvh.surface_distances(pred_verts),
            || output_bvh.surface_distances(&self.vertices),
        );
        // Both lists are non-empty (checked above).
        let output_to_scan_mm = mean(&per_vertex_mm).unwrap_or(f64::NAN);
        let scan_to_output_mm = mean(&per_scan_vertex_mm).unwrap_or(f64::NAN);
        Ok(MeshSurfaceError {
            output_to_scan_mm,
            scan_to_output_mm,
            symmetric_mm: 0.5 * (output_to_scan_mm + scan_to_output_mm),
            per_vertex_mm,
            per_scan_vertex_mm,
        })
    }
}

fn check_mesh(
    mesh: &'static str,
    vertices: &[[f64; 3]],
    triangles: &[[u32; 3]],
) -> Result<(), MetricError> {
    if vertices.is_empty() {
        return Err(MetricError::EmptyMesh {
            mesh,
            what: "vertices",
        });
    }
    if triangles.is_empty() {
        return Err(MetricError::EmptyMesh {
            mesh,
            what: "triangles",
        });
    }
    Ok(())
}

/// `M_err` (output vertices to the scan surface), its reverse and the
/// symmetric mean for one output mesh and one scan. Builds the scan BVH; use
/// [`ReferenceSurface`] to reuse it across several outputs.
///
/// # Shapes
/// - pred_verts: `[V_out]`, pred_faces: `[F_out]`;
/// - scan_verts: `[V_scan]`, scan_faces: `[F_scan]` (mm, one frame).
pub fn mesh_surface_error(
    pred_verts: &[[f64; 3]],
    pred_faces: &[[u32; 3]],
    scan_verts: &[[f64; 3]],
    scan_faces: &[[u32; 3]],
) -> Result<MeshSurfaceError, MetricError> {
    ReferenceSurface::new(scan_verts, scan_faces)?.mesh_surface_error(pred_verts, pred_faces)
}

/// Running totals of one error metric over a test set.
///
/// [`add_sample`](Self::add_sample) takes the per-item distances of one
/// sample (valid joints for `P_err`, output vertices for `M_err`). The
/// [`mean_mm`](Self::mean_mm) is over every finite value of every sample;
/// the per-sample means are kept as well (one `f64` per sample, so cheap)
/// for their median. Non-finite values are left out and counted.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ErrorAccumulator {
    sum: f64,
    count: usize,
    max: Option<f64>,
    non_finite: usize,
    sample_means: Vec<f64>,
}

/// A serialisable snapshot of an [`ErrorAccumulator`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ErrorSummary {
    /// Mean over all finite values of all samples (mm).
    pub mean_mm: Option<f64>,
    /// Largest single value (mm).
    pub max_mm: Option<f64>,
    /// Median of the per-sample means (mm).
    pub median_sample_mean_mm: Option<f64>,
    /// Number of finite values.
    pub count: usize,
    /// Number of samples with at least one finite value.
    pub samples: usize,
    /// Number of non-finite values left out.
    pub non_finite: usize,
}

impl ErrorAccumulator {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds the per-item distances (mm) of one sample. A sample without any
    /// finite value adds no per-sample mean.
    ///
    /// # Shapes
    /// - distances_mm: `[N]` (any `N`, e.g. the valid joints of the sample).
    pub fn add_sample(&mut self, distances_mm: &[f64]) {
        let (mut sum, mut count) = (0.0, 0usize);
        for &d in distances_mm {
            if d.is_finite() {
                sum += d;
                count += 1;
                self.max = Some(self.max.map_or(d, |m| m.max(d)));
            } else {
                self.non_finite += 1;
            }
        }
        if count > 0 {
            self.sum += sum;
            self.count += count;
            self.sample_means.push(sum / count as f64);
        }
    }

    /// Adds the valid joint distances of one sample (see [`joint_distances_mm`]).
    ///
    /// # Shapes
    /// - pred, gt, valid: `[J]`.
    ///
    /// # Panics
    /// If the three lengths differ.
    pub fn add_joints(&mut self, pred: &[[f64; 3]], gt: &[[f64; 3]], valid: &[bool]) {
        self.add_sample(&joint_distances_mm(pred, gt, valid));
    }

    /// Adds everything another accumulator saw (e.g. from another thread).
    pub fn merge(&mut self, other: &ErrorAccumulator) {
        self.sum += other.sum;
        self.count += other.count;
        self.non_finite += other.non_finite;
        self.max = match (self.max, other.max) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };
        self.sample_means.extend_from_slice(&other.sample_means);
    }

    /// Number of finite values added.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Number of samples that had at least one finite value.
    pub fn samples(&self) -> usize {
        self.sample_means.len()
    }

    /// Number of non-finite values left out.
    pub fn non_finite(&self) -> usize {
        self.non_finite
    }

    /// Mean over all finite values of all samples (mm).
    pub fn mean_mm(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum / self.count as f64)
    }

    /// Largest single value (mm).
    pub fn max_mm(&self) -> Option<f64> {
        self.max
    }

    /// Mean of the per-sample means (mm): every sample weighs the same.
    pub fn mean_of_sample_means_mm(&self) -> Option<f64> {
        mean(&self.sample_means)
    }

    /// Median of the per-sample means (mm); the average of the two middle
    /// ones for an even count.
    pub fn median_sample_mean_mm(&self) -> Option<f64> {
        let mut m = self.sample_means.clone();
        if m.is_empty() {
            return None;
        }
        m.sort_by(f64::total_cmp);
        let n = m.len();
        Some(if n % 2 == 1 {
            m[n / 2]
        } else {
            0.5 * (m[n / 2 - 1] + m[n / 2])
        })
    }

    /// A serialisable snapshot.
    pub fn summary(&self) -> ErrorSummary {
        ErrorSummary {
            mean_mm: self.mean_mm(),
            max_mm: self.max_mm(),
            median_sample_mean_mm: self.median_sample_mean_mm(),
            count: self.count,
            samples: self.samples(),
            non_finite: self.non_finite,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nearest::nearest_triangle_point_brute_force;
    use crate::test_util::Rng;

    /// The unit square `[0, 1]^2` at `z = 0`, two triangles.
    fn unit_square() -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        (
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
            vec![[0, 1, 2], [0, 2, 3]],
        )
    }

    /// An `n x n`-cell grid on `[0, n * step]^2` at height `z`, gently
    /// non-uniform in x so the triangles differ.
    fn grid(n: u32, step: f64, z: f64) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let mut verts = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                let x = step * i as f64 + 0.1 * step * ((i * 7 + j * 3) % 5) as f64 / 5.0;
                verts.push([x, step * j as f64, z]);
            }
        }
        let mut faces = Vec::new();
        let id = |i: u32, j: u32| j * (n + 1) + i;
        for j in 0..n {
            for i in 0..n {
                faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        (verts, faces)
    }

    #[test]
    fn joint_error_ignores_invalid_joints() {
        let gt = [[0.0; 3], [0.0; 3], [10.0, 0.0, 0.0]];
        // Distances 5 (3-4-5), 100 (invalid), 12 (5-12-13 has 13; use 12 along y).
        let pred = [[3.0, 4.0, 0.0], [100.0, 0.0, 0.0], [10.0, 12.0, 0.0]];
        let valid = [true, false, true];
        // Golden: (5 + 12) / 2 = 8.5; tolerance 1e-12 mm.
        let e = joint_position_error_mm(&pred, &gt, &valid).unwrap();
        assert!((e - 8.5).abs() < 1e-12, "{e}");
        assert_eq!(joint_distances_mm(&pred, &gt, &valid), vec![5.0, 12.0]);
        assert_eq!(joint_position_error_mm(&pred, &gt, &[false; 3]), None);
    }

    #[test]
    #[should_panic(expected = "joint validity")]
    fn joint_error_panics_on_length_mismatch() {
        joint_position_error_mm(&[[0.0; 3]], &[[0.0; 3]], &[true, true]);
    }

    #[test]
    fn accumulator_means_over_all_joints_not_samples() {
        let mut acc = ErrorAccumulator::new();
        // Sample 1: one valid joint at 2 mm; sample 2: three valid at 4, 4, 10 mm.
        acc.add_sample(&[2.0]);
        acc.add_sample(&[4.0, 4.0, 10.0]);
        // Golden: overall (2 + 18) / 4 = 5; mean of sample means (2 + 6) / 2 = 4.
        assert_eq!(acc.count(), 4);
        assert_eq!(acc.samples(), 2);
        assert!((acc.mean_mm().unwrap() - 5.0).abs() < 1e-12);
        assert!((acc.mean_of_sample_means_mm().unwrap() - 4.0).abs() < 1e-12);
        assert_eq!(acc.max_mm(), Some(10.0));
        // Median of {2, 6} = 4; adding a third sample mean 100 gives median 6.
        assert_eq!(acc.median_sample_mean_mm(), Some(4.0));
        let mut other = ErrorAccumulator::new();
        other.add_sample(&[100.0, f64::NAN]);
        other.add_sample(&[f64::INFINITY]);
        acc.merge(&other);
        assert_eq!(acc.median_sample_mean_mm(), Some(6.0));
        assert_eq!(acc.non_finite(), 2);
        assert_eq!(acc.samples(), 3);
        assert_eq!(acc.max_mm(), Some(100.0));
        let s = acc.summary();
        assert_eq!((s.count, s.samples, s.non_finite), (5, 3, 2));
        assert!((s.mean_mm.unwrap() - 120.0 / 5.0).abs() < 1e-12);
        assert_eq!(ErrorAccumulator::new().summary().mean_mm, None);
    }

    #[test]
    fn accumulator_add_joints_matches_p_err() {
        let mut acc = ErrorAccumulator::new();
        let gt = [[0.0; 3]; 2];
        acc.add_joints(&[[0.0, 0.0, 3.0], [0.0, 0.0, 9.0]], &gt, &[true, false]);
        assert_eq!(acc.mean_mm(), Some(3.0));
        acc.add_joints(&[[0.0; 3]; 2], &gt, &[false, false]);
        assert_eq!(acc.samples(), 1);
    }

    #[test]
    fn vertex_error_golden_and_topology_mismatch() {
        let gt = [[0.0; 3], [1.0, 1.0, 1.0]];
        let pred = [[0.0, 3.0, 4.0], [1.0, 1.0, 1.0]];
        assert_eq!(vertex_errors_mm(&pred, &gt), Some(vec![5.0, 0.0]));
        assert_eq!(vertex_error_mm(&pred, &gt), Some(2.5));
        assert_eq!(vertex_error_mm(&pred, &gt[..1]), None);
        assert_eq!(vertex_errors_mm(&pred, &gt[..1]), None);
        assert_eq!(vertex_error_mm(&[], &[]), None);
    }

    #[test]
    fn point_above_the_unit_square() {
        let (sv, sf) = unit_square();
        // Output: one small triangle whose vertices are at hand-derived
        // distances from the square: above the face (2), beside edge x = 1 (1),
        // diagonally off corner (1, 1) by (3, 4) in x-y (5).
        let pv = [[0.25, 0.75, 2.0], [2.0, 0.5, 0.0], [4.0, 5.0, 0.0]];
        let pf = [[0, 1, 2]];
        let e = mesh_surface_error(&pv, &pf, &sv, &sf).unwrap();
        // Tolerance 1e-12 mm.
        for (got, want) in e.per_vertex_mm.iter().zip([2.0, 1.0, 5.0]) {
            assert!((got - want).abs() < 1e-12, "{:?}", e.per_vertex_mm);
        }
        assert!((e.output_to_scan_mm - 8.0 / 3.0).abs() < 1e-12);
        assert_eq!(e.per_scan_vertex_mm.len(), 4);
        assert!((e.symmetric_mm - 0.5 * (e.output_to_scan_mm + e.scan_to_output_mm)).abs() < 1e-15);
    }

    #[test]
    fn shifted_copy_gives_exactly_the_shift() {
        let (sv, sf) = grid(12, 2.5, 0.0);
        let (pv, pf) = grid(12, 2.5, 3.25);
        let e = mesh_surface_error(&pv, &pf, &sv, &sf).unwrap();
        // Every vertex sits exactly above the other plane: 3.25 both ways (1e-12 mm).
        for d in e.per_vertex_mm.iter().chain(&e.per_scan_vertex_mm) {
            assert!((d - 3.25).abs() < 1e-12, "{d}");
        }
        assert!((e.output_to_scan_mm - 3.25).abs() < 1e-12);
        assert!((e.scan_to_output_mm - 3.25).abs() < 1e-12);
        assert!((e.symmetric_mm - 3.25).abs() < 1e-12);
    }

    #[test]
    fn reverse_direction_differs_on_a_sub_mesh() {
        // Scan: [0, 2] x [0, 1] (vertices at x = 0, 1, 2); output: its left
        // half, the unit square. Every output vertex lies on the scan (0), but
        // the two scan vertices at x = 2 are 1 mm from the output: 2/6.
        let sv = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [2.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.0],
            [2.0, 1.0, 0.0],
        ];
        let sf = [[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]];
        let (pv, pf) = unit_square();
        let e = mesh_surface_error(&pv, &pf, &sv, &sf).unwrap();
        assert!(e.output_to_scan_mm.abs() < 1e-12);
        assert!((e.scan_to_output_mm - 1.0 / 3.0).abs() < 1e-12);
        assert!((e.symmetric_mm - 1.0 / 6.0).abs() < 1e-12);
        let want = [0.0, 0.0, 1.0, 0.0, 0.0, 1.0];
        for (got, want) in e.per_scan_vertex_mm.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{:?}", e.per_scan_vertex_mm);
        }
    }

    #[test]
    fn bvh_path_matches_brute_force_on_random_meshes() {
        let mut rng = Rng::new(23);
        for &(n_out, n_scan) in &[(1usize, 1usize), (5, 40), (300, 800)] {
            let soup = |rng: &mut Rng, n: usize| {
                let mut v = Vec::new();
                let mut f = Vec::new();
                for t in 0..n {
                    let c = rng.point(-30.0, 30.0);
                    for _ in 0..3 {
                        let o = rng.point(-4.0, 4.0);
                        v.push([c[0] + o[0], c[1] + o[1], c[2] + o[2]]);
                    }
                    let b = 3 * t as u32;
                    f.push([b, b + 1, b + 2]);
                }
                (v, f)
            };
            let (pv, pf) = soup(&mut rng, n_out);
            let (sv, sf) = soup(&mut rng, n_scan);
            let e = mesh_surface_error(&pv, &pf, &sv, &sf).unwrap();
            let brute = |verts: &[[f64; 3]], faces: &[[u32; 3]], q: &[[f64; 3]]| -> Vec<f64> {
                q.iter()
                    .map(|p| {
                        nearest_triangle_point_brute_force(verts, faces, *p)
                            .unwrap()
                            .distance_squared
                            .sqrt()
                    })
                    .collect()
            };
            // Exact agreement: the BVH returns the same triangle and the same
            // bit-identical distance as the brute force (see `nearest`).
            assert_eq!(e.per_vertex_mm, brute(&sv, &sf, &pv));
            assert_eq!(e.per_scan_vertex_mm, brute(&pv, &pf, &sv));
            let mean_out = e.per_vertex_mm.iter().sum::<f64>() / pv.len() as f64;
            assert_eq!(e.output_to_scan_mm, mean_out);
        }
    }

    #[test]
    fn reference_surface_is_reusable() {
        let (sv, sf) = grid(4, 1.0, 0.0);
        let scan = ReferenceSurface::new(&sv, &sf).unwrap();
        for z in [0.5, 1.5] {
            let (pv, pf) = grid(4, 1.0, z);
            let e = scan.mesh_surface_error(&pv, &pf).unwrap();
            assert!((e.output_to_scan_mm - z).abs() < 1e-12);
        }
    }

    #[test]
    fn bad_meshes_are_errors_naming_the_mesh() {
        let (v, f) = unit_square();
        assert_eq!(
            mesh_surface_error(&v, &f, &v, &[]).unwrap_err(),
            MetricError::EmptyMesh {
                mesh: "scan",
                what: "triangles"
            }
        );
        assert_eq!(
            mesh_surface_error(&[], &[], &v, &f).unwrap_err(),
            MetricError::EmptyMesh {
                mesh: "output",
                what: "vertices"
            }
        );
        let err = mesh_surface_error(&v, &[[0, 1, 9]], &v, &f).unwrap_err();
        assert!(matches!(err, MetricError::Faces { mesh: "output", .. }));
        assert!(
            err.to_string().starts_with("output mesh: faces: face 0"),
            "{err}"
        );
    }
}

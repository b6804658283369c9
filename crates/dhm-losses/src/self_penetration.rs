//! How deep a posed hand mesh's parts penetrate each other (the paper's
//! argument for the penetration loss, as a number; its smoothness is
//! [`crate::UniformLaplacian::mean_magnitude_mm`]).
//!
//! Self-penetration: the mesh's vertices carry a part label (the skin
//! segment of a skeleton joint). A vertex of part `A` penetrates when it
//! lies inside the surface of a part `B` that is neither `A`, its parent or
//! child, nor its sibling (those share skin at the joints): the closest
//! point `q` on `B`'s triangles is nearer than [`PROBE_RADIUS_MM`] and the
//! vertex lies behind the surface there, `(v - q) . n(q) < 0` with `n(q)`
//! the area-weighted vertex normals interpolated at `q` (robust at edges
//! and corners, where a face normal is not). The depth is `|v - q|`. A hit
//! on a triangle touching the open boundary of `B`'s triangles (where it
//! meets the parts it is not tested against) is not counted: next to an
//! open edge there is no surface to be behind.

use glam::DVec3;
use rayon::prelude::*;

use crate::LossError;
use crate::nearest::TriangleBvh;

/// Vertices farther than this from another part's surface are never
/// counted as inside it (the inside test is local to the surface).
pub const PROBE_RADIUS_MM: f64 = 15.0;

/// Self-penetration of one posed mesh.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SelfPenetration {
    /// The deepest penetration of any vertex (mm); 0 without any.
    pub max_depth_mm: f64,
    /// Vertices inside another part.
    pub penetrating_vertices: usize,
}

/// One part's query: its vertices and the triangles it may penetrate.
struct PartProbe {
    vertices: Vec<usize>,
    /// Triangles of the parts it is tested against.
    triangles: Vec<[u32; 3]>,
    /// Per mesh vertex: on the open boundary of `triangles` (an edge of
    /// only one of them). Hits on a triangle touching the boundary are not
    /// counted: there the inside test has no surface to be behind.
    boundary: Vec<bool>,
}

/// The vertices on edges that only one of `triangles` uses.
fn boundary_vertices(triangles: &[[u32; 3]], num_vertices: usize) -> Vec<bool> {
    let mut edges: Vec<(u32, u32)> = triangles
        .iter()
        .flat_map(|t| (0..3).map(move |k| (t[k].min(t[(k + 1) % 3]), t[k].max(t[(k + 1) % 3]))))
        .collect();
    edges.sort_unstable();
    let mut boundary = vec![false; num_vertices];
    let mut i = 0;
    while i < edges.len() {
        let mut j = i + 1;
        while j < edges.len() && edges[j] == edges[i] {
            j += 1;
        }
        if j - i == 1 {
            boundary[edges[i].0 as usize] = true;
            boundary[edges[i].1 as usize] = true;
        }
        i = j;
    }
    boundary
}

/// The self-penetration test of one mesh topology and part labelling,
/// applied to any vertex positions of it.
pub struct SelfPenetrationProbe {
    triangles: Vec<[u32; 3]>,
    num_vertices: usize,
    parts: Vec<PartProbe>,
}

impl SelfPenetrationProbe {
    /// `vertex_part[v]` is the part of vertex `v` (a joint id); `parents`
    /// the joint tree (`None` for the root). A triangle belongs to a part
    /// when all three of its vertices do (triangles spanning two parts are
    /// skipped: they are the seams).
    ///
    /// # Errors
    /// A triangle naming a missing vertex, or a part id outside `parents`.
    pub fn new(
        triangles: &[[u32; 3]],
        vertex_part: &[usize],
        parents: &[Option<usize>],
    ) -> Result<Self, LossError> {
        let nv = vertex_part.len();
        LossError::check_faces(triangles, nv)?;
        let nj = parents.len();
        if let Some((vertex, &joint)) = vertex_part.iter().enumerate().find(|(_, p)| **p >= nj) {
            return Err(LossError::SegmentationOutOfRange {
                vertex,
                joint,
                num_joints: nj,
            });
        }
        let adjacent = |a: usize, b: usize| {
            a == b
                || parents[a] == Some(b)
                || parents[b] == Some(a)
                || (parents[a].is_some() && parents[a] == parents[b])
        };
        let triangle_part: Vec<Option<usize>> = triangles
            .iter()
            .map(|t| {
                let p = vertex_part[t[0] as usize];
                t.iter().all(|&v| vertex_part[v as usize] == p).then_some(p)
            })
            .collect();
        let parts = (0..nj)
            .map(|a| {
                let others: Vec<[u32; 3]> = triangles
                    .iter()
                    .zip(&triangle_part)
                    .filter(|(_, p)| p.is_some_and(|b| !adjacent(a, b)))
                    .map(|(t, _)| *t)
                    .collect();
                PartProbe {
                    vertices: (0..nv).filter(|&v| vertex_part[v] == a).collect(),
                    boundary: boundary_vertices(&others, nv),
                    triangles: others,
                }
            })
            .collect();
        Ok(Self {
            triangles: triangles.to_vec(),
            num_vertices: nv,
            parts,
        })
    }

    /// The self-penetration of the mesh at `vertices` (mm).
    ///
    /// # Panics
    /// If `vertices` is not one position per vertex of the topology.
    pub fn measure(&self, vertices: &[[f64; 3]]) -> SelfPenetration {
        assert_eq!(
            vertices.len(),
            self.num_vertices,
            "self-penetration: {} vertices for a {}-vertex topology",
            vertices.len(),
            self.num_vertices
        );
        let normals = vertex_normals(vertices, &self.triangles);
        let per_part: Vec<(f64, usize)> = self
            .parts
            .par_iter()
            .map(|part| {
                if part.vertices.is_empty() || part.triangles.is_empty() {
                    return (0.0, 0);
                }
                let bvh = TriangleBvh::new(vertices, &part.triangles)
                    .expect("triangles were checked against the vertex count");
                let (mut deepest, mut count) = (0.0f64, 0usize);
                for &v in &part.vertices {
                    let Some(hit) = bvh.nearest(vertices[v]) else {
                        continue;
                    };
                    let depth = hit.distance_squared.sqrt();
                    if depth > PROBE_RADIUS_MM {
                        continue;
                    }
                    let t = part.triangles[hit.triangle];
                    if t.iter().any(|&i| part.boundary[i as usize]) {
                        continue;
                    }
                    let n = interpolated_normal(vertices, &normals, t, hit.point);
                    let p = DVec3::from_array(vertices[v]) - DVec3::from_array(hit.point);
                    if p.dot(n) < 0.0 {
                        deepest = deepest.max(depth);
                        count += 1;
                    }
                }
                (deepest, count)
            })
            .collect();
        SelfPenetration {
            max_depth_mm: per_part.iter().fold(0.0, |m, p| m.max(p.0)),
            penetrating_vertices: per_part.iter().map(|p| p.1).sum(),
        }
    }
}

/// Area-weighted vertex normals (unnormalised sums of face cross
/// products; the faces are counter-clockwise seen from outside).
fn vertex_normals(vertices: &[[f64; 3]], triangles: &[[u32; 3]]) -> Vec<DVec3> {
    let mut n = vec![DVec3::ZERO; vertices.len()];
    for t in triangles {
        let [a, b, c] = t.map(|i| DVec3::from_array(vertices[i as usize]));
        let face = (b - a).cross(c - a);
        for &i in t {
            n[i as usize] += face;
        }
    }
    n
}

/// The vertex normals of triangle `t` interpolated at its point `q`
/// (barycentric weights).
fn interpolated_normal(
    vertices: &[[f64; 3]],
    normals: &[DVec3],
    t: [u32; 3],
    q: [f64; 3],
) -> DVec3 {
    let [a, b, c] = t.map(|i| DVec3::from_array(vertices[i as usize]));
    let q = DVec3::from_array(q);
    let n = (b - a).cross(c - a);
    let area = n.length_squared();
    if area <= 0.0 {
        return normals[t[0] as usize];
    }
    // Barycentrics from the sub-triangle areas.
    let wa = (b - q).cross(c - q).dot(n) / area;
    let wb = (c - q).cross(a - q).dot(n) / area;
    let wc = 1.0 - wa - wb;
    let [na, nb, nc] = t.map(|i| normals[i as usize].normalize_or_zero());
    wa * na + wb * nb + wc * nc
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A closed axis-aligned box `[lo, hi]` as 12 outward CCW triangles.
    fn cube(lo: [f64; 3], hi: [f64; 3], first: u32) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let v: Vec<[f64; 3]> = (0..8)
            .map(|i| {
                [
                    if i & 1 == 0 { lo[0] } else { hi[0] },
                    if i & 2 == 0 { lo[1] } else { hi[1] },
                    if i & 4 == 0 { lo[2] } else { hi[2] },
                ]
            })
            .collect();
        let quads = [
            [0, 2, 3, 1], // z = lo
            [4, 5, 7, 6], // z = hi
            [0, 1, 5, 4], // y = lo
            [2, 6, 7, 3], // y = hi
            [0, 4, 6, 2], // x = lo
            [1, 3, 7, 5], // x = hi
        ];
        let mut t = Vec::new();
        for q in quads {
            t.push([q[0] + first, q[1] + first, q[2] + first]);
            t.push([q[0] + first, q[2] + first, q[3] + first]);
        }
        (v, t)
    }

    /// Two boxes as parts 0 and 2 of a 3-joint chain 0 -> 1 -> 2 (so they
    /// are not adjacent); box B shifted along x by `shift`.
    fn two_boxes(shift: f64) -> (Vec<[f64; 3]>, Vec<[u32; 3]>, Vec<usize>) {
        let (mut v, mut t) = cube([0.0; 3], [10.0; 3], 0);
        let (vb, tb) = cube([shift, 2.0, 2.0], [shift + 6.0, 8.0, 8.0], 8);
        v.extend(vb);
        t.extend(tb);
        let part = [vec![0; 8], vec![2; 8]].concat();
        (v, t, part)
    }

    const CHAIN: [Option<usize>; 3] = [None, Some(0), Some(1)];

    #[test]
    fn box_outward_normals() {
        // The test meshes are outward: every face normal points away from
        // the box centre.
        let (v, t) = cube([0.0; 3], [10.0; 3], 0);
        for tri in &t {
            let [a, b, c] = tri.map(|i| DVec3::from_array(v[i as usize]));
            let n = (b - a).cross(c - a);
            assert!(
                n.dot((a + b + c) / 3.0 - DVec3::splat(5.0)) > 0.0,
                "{tri:?}"
            );
        }
    }

    #[test]
    fn separate_parts_do_not_penetrate() {
        let (v, t, part) = two_boxes(20.0);
        let probe = SelfPenetrationProbe::new(&t, &part, &CHAIN).unwrap();
        assert_eq!(
            probe.measure(&v),
            SelfPenetration {
                max_depth_mm: 0.0,
                penetrating_vertices: 0
            }
        );
    }

    #[test]
    fn a_box_pushed_into_another_is_measured() {
        // B spans x in [7, 13], y and z in [2, 8]: its 4 vertices at x = 7
        // lie inside A, 2 mm from A's nearest faces (y = 0 or z = 0; x = 10
        // is 3 mm away), and A's vertices are outside B.
        let (v, t, part) = two_boxes(7.0);
        let probe = SelfPenetrationProbe::new(&t, &part, &CHAIN).unwrap();
        let m = probe.measure(&v);
        assert_eq!(m.penetrating_vertices, 4, "{m:?}");
        assert!((m.max_depth_mm - 2.0).abs() < 1e-9, "{m:?}");
        // Adjacent parts (a parent and its child) are never tested.
        let part_adjacent: Vec<usize> = part.iter().map(|&p| p.min(1)).collect();
        let probe = SelfPenetrationProbe::new(&t, &part_adjacent, &CHAIN).unwrap();
        assert_eq!(probe.measure(&v).penetrating_vertices, 0);
    }

    #[test]
    fn bad_topology_is_an_error() {
        let (_, t, part) = two_boxes(20.0);
        assert!(SelfPenetrationProbe::new(&t, &part[..10], &CHAIN).is_err());
        let mut bad = part.clone();
        bad[0] = 7;
        assert!(SelfPenetrationProbe::new(&t, &bad, &CHAIN).is_err());
    }
}

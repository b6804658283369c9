//! Triangle meshes with per-corner UVs and sparse skinning weights: seam
//! welding, topology checks (watertight, manifold, genus), orientation and
//! triangle-quality statistics.

use std::collections::HashMap;

use anyhow::{Result, ensure};
use glam::DVec3;

/// A triangle mesh with per-vertex skinning weights and per-corner UVs.
#[derive(Debug, Clone, PartialEq)]
pub struct SkinnedMesh {
    /// Vertex positions (mm). `[V]`.
    pub positions: Vec<DVec3>,
    /// Texture coordinates (OBJ convention, v up). `[T]`.
    pub uvs: Vec<[f64; 2]>,
    /// Triangles, counter-clockwise seen from outside. `[F]`.
    pub faces: Vec<[u32; 3]>,
    /// UV index of each face corner. `[F]`.
    pub face_uvs: Vec<[u32; 3]>,
    /// Sparse skinning weights `(joint, weight)`, sorted by joint, sum 1. `[V]`.
    pub weights: Vec<Vec<(usize, f64)>>,
}

/// What welding did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeldReport {
    /// Vertices before welding.
    pub stored_vertices: usize,
    /// Vertices after welding.
    pub welded_vertices: usize,
    /// Largest distance between two merged vertices (mm).
    pub max_merge_distance: f64,
    /// Largest difference of a skinning weight between merged vertices.
    pub max_merged_weight_difference: f64,
}

/// Welds vertices closer than `tolerance` (same units as `positions`).
///
/// Merged vertices take the position and weights of their lowest-index
/// member; welded vertices keep the order of their first stored vertex. UVs
/// stay per corner: one UV per distinct (welded vertex, UV value) pair.
/// `weights` are per stored vertex, in the same format as [`SkinnedMesh::weights`].
pub fn weld(
    positions: &[DVec3],
    uvs: &[[f64; 2]],
    triangles: &[[u32; 3]],
    weights: &[Vec<(usize, f64)>],
    tolerance: f64,
) -> (SkinnedMesh, WeldReport) {
    let n = positions.len();
    assert!(
        uvs.len() == n && weights.len() == n,
        "weld: uvs/weights must have one entry per position"
    );
    // Union-find over a sweep along x (sorted, deterministic).
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let mut by_x: Vec<usize> = (0..n).collect();
    by_x.sort_by(|&a, &b| positions[a].x.total_cmp(&positions[b].x).then(a.cmp(&b)));
    for (s, &a) in by_x.iter().enumerate() {
        for &b in &by_x[s + 1..] {
            if positions[b].x - positions[a].x > tolerance {
                break;
            }
            if positions[a].distance(positions[b]) <= tolerance {
                let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
                // Keep the lowest index as the representative.
                let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
                parent[hi] = lo;
            }
        }
    }
    let mut welded_of = vec![u32::MAX; n];
    let mut representatives = Vec::new();
    for i in 0..n {
        let r = root(&mut parent, i);
        if welded_of[r] == u32::MAX {
            welded_of[r] = representatives.len() as u32;
            representatives.push(r);
        }
        welded_of[i] = welded_of[r];
    }
    let mut max_merge_distance = 0.0f64;
    let mut max_merged_weight_difference = 0.0f64;
    for i in 0..n {
        let r = representatives[welded_of[i] as usize];
        max_merge_distance = max_merge_distance.max(positions[i].distance(positions[r]));
        max_merged_weight_difference =
            max_merged_weight_difference.max(sparse_max_abs_difference(&weights[i], &weights[r]));
    }

    let mut uv_index: HashMap<(u32, u64, u64), u32> = HashMap::new();
    let mut welded_uvs = Vec::new();
    let mut uv_of_stored = vec![0u32; n];
    for i in 0..n {
        let key = (welded_of[i], uvs[i][0].to_bits(), uvs[i][1].to_bits());
        let next = welded_uvs.len() as u32;
        let t = *uv_index.entry(key).or_insert(next);
        if t == next {
            welded_uvs.push(uvs[i]);
        }
        uv_of_stored[i] = t;
    }
    let mesh = SkinnedMesh {
        positions: representatives.iter().map(|&r| positions[r]).collect(),
        uvs: welded_uvs,
        faces: triangles
            .iter()
            .map(|t| t.map(|i| welded_of[i as usize]))
            .collect(),
        face_uvs: triangles
            .iter()
            .map(|t| t.map(|i| uv_of_stored[i as usize]))
            .collect(),
        weights: representatives
            .iter()
            .map(|&r| weights[r].clone())
            .collect(),
    };
    let report = WeldReport {
        stored_vertices: n,
        welded_vertices: representatives.len(),
        max_merge_distance,
        max_merged_weight_difference,
    };
    (mesh, report)
}

fn sparse_max_abs_difference(a: &[(usize, f64)], b: &[(usize, f64)]) -> f64 {
    let get =
        |row: &[(usize, f64)], j: usize| row.iter().find(|(k, _)| *k == j).map_or(0.0, |(_, w)| *w);
    a.iter()
        .chain(b)
        .map(|&(j, _)| (get(a, j) - get(b, j)).abs())
        .fold(0.0, f64::max)
}

/// Topology of a triangle mesh.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topology {
    /// Vertices referenced by at least one face.
    pub used_vertices: usize,
    /// Vertices in the mesh (referenced or not).
    pub vertices: usize,
    /// Distinct undirected edges.
    pub edges: usize,
    /// Faces.
    pub faces: usize,
    /// Faces with a repeated vertex.
    pub degenerate_faces: usize,
    /// Edges with one face.
    pub boundary_edges: usize,
    /// Edges with three or more faces.
    pub non_manifold_edges: usize,
    /// Edges whose two faces traverse them in the same direction.
    pub inconsistently_oriented_edges: usize,
    /// Vertices whose faces do not form a single closed fan.
    pub non_manifold_vertices: usize,
    /// Connected components (over faces).
    pub components: usize,
}

impl Topology {
    /// Euler characteristic `V - E + F` (over used vertices).
    pub fn euler_characteristic(&self) -> i64 {
        self.used_vertices as i64 - self.edges as i64 + self.faces as i64
    }

    /// Watertight, edge- and vertex-manifold, consistently oriented, no degenerate faces.
    pub fn is_closed_oriented_manifold(&self) -> bool {
        self.degenerate_faces == 0
            && self.boundary_edges == 0
            && self.non_manifold_edges == 0
            && self.inconsistently_oriented_edges == 0
            && self.non_manifold_vertices == 0
    }

    /// Genus of a closed connected orientable surface (`None` otherwise).
    pub fn genus(&self) -> Option<i64> {
        let chi = self.euler_characteristic();
        (self.is_closed_oriented_manifold() && self.components == 1 && chi % 2 == 0)
            .then(|| (2 - chi) / 2)
    }
}

/// Computes the [`Topology`] of `faces` over `vertex_count` vertices.
pub fn topology(vertex_count: usize, faces: &[[u32; 3]]) -> Topology {
    // Directed edge -> count; undirected edge -> count.
    let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
    let mut undirected: HashMap<(u32, u32), u32> = HashMap::new();
    let mut degenerate_faces = 0;
    let mut used = vec![false; vertex_count];
    for f in faces {
        if f[0] == f[1] || f[1] == f[2] || f[2] == f[0] {
            degenerate_faces += 1;
        }
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            used[a as usize] = true;
            *directed.entry((a, b)).or_default() += 1;
            *undirected.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    let mut boundary_edges = 0;
    let mut non_manifold_edges = 0;
    let mut inconsistently_oriented_edges = 0;
    for (&(a, b), &count) in &undirected {
        match count {
            1 => boundary_edges += 1,
            2 => {
                if directed.get(&(a, b)).copied().unwrap_or(0) != 1 {
                    inconsistently_oriented_edges += 1;
                }
            }
            _ => non_manifold_edges += 1,
        }
    }

    // Vertex fans: around each vertex, the corner edges (next, prev) must chain
    // into exactly one cycle.
    let mut fan: Vec<Vec<(u32, u32)>> = vec![Vec::new(); vertex_count];
    for f in faces {
        for k in 0..3 {
            fan[f[k] as usize].push((f[(k + 1) % 3], f[(k + 2) % 3]));
        }
    }
    let mut non_manifold_vertices = 0;
    for corners in fan.iter().filter(|c| !c.is_empty()) {
        let next: HashMap<u32, u32> = corners.iter().copied().collect();
        let single_cycle = next.len() == corners.len() && {
            let start = corners[0].0;
            let mut v = start;
            let mut steps = 0;
            loop {
                match next.get(&v) {
                    Some(&w) => {
                        v = w;
                        steps += 1;
                    }
                    None => break false,
                }
                if v == start {
                    break steps == corners.len();
                }
                if steps > corners.len() {
                    break false;
                }
            }
        };
        if !single_cycle {
            non_manifold_vertices += 1;
        }
    }

    // Components via union-find over face vertices.
    let mut parent: Vec<usize> = (0..vertex_count).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for f in faces {
        for k in 1..3 {
            let (a, b) = (
                root(&mut parent, f[0] as usize),
                root(&mut parent, f[k] as usize),
            );
            parent[a.max(b)] = a.min(b);
        }
    }
    let components = (0..vertex_count)
        .filter(|&v| used[v] && root(&mut parent, v) == v)
        .count();

    Topology {
        used_vertices: used.iter().filter(|u| **u).count(),
        vertices: vertex_count,
        edges: undirected.len(),
        faces: faces.len(),
        degenerate_faces,
        boundary_edges,
        non_manifold_edges,
        inconsistently_oriented_edges,
        non_manifold_vertices,
        components,
    }
}

/// Signed volume enclosed by the faces (positive when they face outward).
pub fn signed_volume(positions: &[DVec3], faces: &[[u32; 3]]) -> f64 {
    faces
        .iter()
        .map(|f| {
            let [a, b, c] = f.map(|i| positions[i as usize]);
            a.dot(b.cross(c)) / 6.0
        })
        .sum()
}

impl SkinnedMesh {
    /// Reverses every face (and its UV corners) so the mesh faces the other way.
    pub fn flip_orientation(&mut self) {
        for f in self.faces.iter_mut().chain(self.face_uvs.iter_mut()) {
            f.swap(1, 2);
        }
    }

    /// Checks the mesh is a closed, consistently oriented, genus-0 manifold
    /// with one component; flips it if its signed volume is negative.
    /// Returns whether it flipped.
    pub fn orient_outward(&mut self) -> Result<bool> {
        let topo = topology(self.positions.len(), &self.faces);
        ensure!(
            topo.genus() == Some(0) && topo.used_vertices == topo.vertices,
            "mesh is not a closed genus-0 manifold: {topo:?}"
        );
        let flip = signed_volume(&self.positions, &self.faces) < 0.0;
        if flip {
            self.flip_orientation();
        }
        Ok(flip)
    }
}

/// Triangle-quality statistics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quality {
    /// Smallest interior angle of any triangle (degrees).
    pub min_angle_deg: f64,
    /// Largest interior angle of any triangle (degrees).
    pub max_angle_deg: f64,
    /// Shortest edge (mesh units).
    pub min_edge: f64,
    /// Mean edge length over distinct edges.
    pub mean_edge: f64,
    /// 99th percentile of the edge lengths.
    pub p99_edge: f64,
    /// Longest edge.
    pub max_edge: f64,
}

/// Computes [`Quality`] of a mesh.
pub fn quality(positions: &[DVec3], faces: &[[u32; 3]]) -> Quality {
    let mut min_angle = f64::INFINITY;
    let mut max_angle = 0.0f64;
    for f in faces {
        let p = f.map(|i| positions[i as usize]);
        for k in 0..3 {
            let (u, v) = (p[(k + 1) % 3] - p[k], p[(k + 2) % 3] - p[k]);
            let angle = u.angle_between(v).to_degrees();
            min_angle = min_angle.min(angle);
            max_angle = max_angle.max(angle);
        }
    }
    let mut edges: Vec<(u32, u32)> = faces
        .iter()
        .flat_map(|f| (0..3).map(move |k| (f[k].min(f[(k + 1) % 3]), f[k].max(f[(k + 1) % 3]))))
        .collect();
    edges.sort_unstable();
    edges.dedup();
    let mut lengths: Vec<f64> = edges
        .iter()
        .map(|&(a, b)| positions[a as usize].distance(positions[b as usize]))
        .collect();
    lengths.sort_by(f64::total_cmp);
    Quality {
        min_angle_deg: min_angle,
        max_angle_deg: max_angle,
        min_edge: lengths.iter().copied().fold(f64::INFINITY, f64::min),
        mean_edge: lengths.iter().sum::<f64>() / lengths.len().max(1) as f64,
        p99_edge: lengths
            .get(lengths.len() * 99 / 100)
            .copied()
            .unwrap_or(0.0),
        max_edge: lengths.iter().copied().fold(0.0, f64::max),
    }
}

/// Closest point of triangle `(a, b, c)` to `p` (Ericson, Real-Time Collision
/// Detection, 5.1.5).
pub fn closest_point_on_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> DVec3 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// For each point, the distance to the closest point of the mesh `(positions,
/// faces)`. Uses a uniform grid of triangle bounding boxes; exact.
pub fn distances_to_mesh(points: &[DVec3], positions: &[DVec3], faces: &[[u32; 3]]) -> Vec<f64> {
    let lo = positions.iter().copied().fold(DVec3::INFINITY, DVec3::min);
    let hi = positions
        .iter()
        .copied()
        .fold(DVec3::NEG_INFINITY, DVec3::max);
    let cell = ((hi - lo).max_element() / 32.0).max(1e-9);
    let dims = ((hi - lo) / cell).floor().as_ivec3() + 1;
    let cell_of = |p: DVec3| {
        ((p - lo) / cell)
            .floor()
            .as_ivec3()
            .clamp(glam::IVec3::ZERO, dims - 1)
    };
    let index = |c: glam::IVec3| (c.x + dims.x * (c.y + dims.y * c.z)) as usize;
    let mut grid: Vec<Vec<u32>> = vec![Vec::new(); (dims.x * dims.y * dims.z) as usize];
    for (f, face) in faces.iter().enumerate() {
        let p = face.map(|i| positions[i as usize]);
        let (a, b) = (
            cell_of(p[0].min(p[1]).min(p[2])),
            cell_of(p[0].max(p[1]).max(p[2])),
        );
        for z in a.z..=b.z {
            for y in a.y..=b.y {
                for x in a.x..=b.x {
                    grid[index(glam::IVec3::new(x, y, z))].push(f as u32);
                }
            }
        }
    }
    points
        .iter()
        .map(|&p| {
            // Grow a cube of cells until the best distance is certainly inside it.
            let centre = cell_of(p);
            let mut best = f64::INFINITY;
            let mut ring = 0;
            loop {
                let r = glam::IVec3::splat(ring);
                let (a, b) = (
                    (centre - r).max(glam::IVec3::ZERO),
                    (centre + r).min(dims - 1),
                );
                for z in a.z..=b.z {
                    for y in a.y..=b.y {
                        for x in a.x..=b.x {
                            let c = glam::IVec3::new(x, y, z);
                            if (c - centre).abs().max_element() != ring {
                                continue;
                            }
                            for &f in &grid[index(c)] {
                                let t = faces[f as usize].map(|i| positions[i as usize]);
                                best = best.min(
                                    p.distance(closest_point_on_triangle(p, t[0], t[1], t[2])),
                                );
                            }
                        }
                    }
                }
                // Cells within `ring` cover every point closer than `ring * cell`
                // (p lies inside, or is clamped onto, the centre cell).
                let covered = ring as f64 * cell
                    - (p - lo - (centre.as_dvec3() + 0.5) * cell)
                        .abs()
                        .max_element()
                    + 0.5 * cell;
                if best <= covered || (a == glam::IVec3::ZERO && b == dims - 1) {
                    break best;
                }
                ring += 1;
            }
        })
        .collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Regular octahedron, outward counter-clockwise faces.
    pub(crate) fn octahedron() -> (Vec<DVec3>, Vec<[u32; 3]>) {
        let p = vec![
            DVec3::X,
            -DVec3::X,
            DVec3::Y,
            -DVec3::Y,
            DVec3::Z,
            -DVec3::Z,
        ];
        let f = vec![
            [0, 2, 4],
            [2, 1, 4],
            [1, 3, 4],
            [3, 0, 4],
            [2, 0, 5],
            [1, 2, 5],
            [3, 1, 5],
            [0, 3, 5],
        ];
        (p, f)
    }

    #[test]
    fn octahedron_is_closed_genus_zero_and_outward() {
        let (p, f) = octahedron();
        let t = topology(p.len(), &f);
        assert!(t.is_closed_oriented_manifold(), "{t:?}");
        assert_eq!(
            (t.edges, t.euler_characteristic(), t.genus(), t.components),
            (12, 2, Some(0), 1)
        );
        // Volume of the unit octahedron = 4/3 (tolerance 1e-12: round-off).
        assert!((signed_volume(&p, &f) - 4.0 / 3.0).abs() < 1e-12);
        let q = quality(&p, &f);
        assert!((q.min_angle_deg - 60.0).abs() < 1e-9 && (q.max_edge - 2f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn topology_detects_holes_flips_and_pinches() {
        let (p, mut f) = octahedron();
        let open = topology(p.len(), &f[1..]);
        assert_eq!(open.boundary_edges, 3);
        assert_eq!(open.genus(), None);
        f[0].swap(1, 2);
        assert_eq!(topology(p.len(), &f).inconsistently_oriented_edges, 3);
        // Two octahedra sharing one vertex: a pinched (non-manifold) vertex.
        let (_, g) = octahedron();
        let shift = |i: u32| if i == 0 { 0 } else { i + 5 };
        let mut two: Vec<[u32; 3]> = g.clone();
        two.extend(g.iter().map(|t| t.map(shift)));
        let t = topology(11, &two);
        assert_eq!(
            (
                t.non_manifold_vertices,
                t.boundary_edges,
                t.non_manifold_edges
            ),
            (1, 0, 0)
        );
    }

    #[test]
    fn distances_to_mesh_match_brute_force() {
        let (p, f) = octahedron();
        // Closest point of the face (1,0,0),(0,1,0),(0,0,1) to (1,1,1) is its centroid.
        let c = closest_point_on_triangle(DVec3::ONE, p[0], p[2], p[4]);
        // Tolerance 1e-12: round-off.
        assert!(c.distance(DVec3::splat(1.0 / 3.0)) < 1e-12);
        assert!(
            closest_point_on_triangle(DVec3::new(2.0, -1.0, 0.0), p[0], p[2], p[4]).distance(p[0])
                < 1e-12
        );
        let points: Vec<DVec3> = (0..200)
            .map(|i| {
                let t = i as f64 * 0.37;
                DVec3::new(t.sin() * 1.7, (1.3 * t).cos() * 0.9, (0.7 * t).sin() * 2.5)
            })
            .collect();
        let fast = distances_to_mesh(&points, &p, &f);
        for (q, d) in points.iter().zip(&fast) {
            let brute = f
                .iter()
                .map(|t| {
                    q.distance(closest_point_on_triangle(
                        *q,
                        p[t[0] as usize],
                        p[t[1] as usize],
                        p[t[2] as usize],
                    ))
                })
                .fold(f64::INFINITY, f64::min);
            assert!((brute - d).abs() < 1e-12, "{q}: grid {d}, brute {brute}");
        }
    }

    #[test]
    fn weld_merges_close_vertices_and_keeps_seam_uvs() {
        // Two triangles sharing an edge, stored with split vertices 2/3 and 1/4.
        let p = vec![
            DVec3::ZERO,
            DVec3::X,
            DVec3::Y,
            DVec3::Y + DVec3::splat(1e-9),
            DVec3::X,
            DVec3::new(1.0, 1.0, 0.0),
        ];
        let uv = vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [0.0, 1.0],
            [0.5, 0.5],
            [1.0, 0.0],
            [1.0, 1.0],
        ];
        let w: Vec<Vec<(usize, f64)>> = (0..6).map(|i| vec![(i % 2, 1.0)]).collect();
        let (m, r) = weld(&p, &uv, &[[0, 1, 2], [4, 5, 3]], &w, 1e-7);
        assert_eq!(r.welded_vertices, 4);
        assert_eq!(m.faces, vec![[0, 1, 2], [1, 3, 2]]);
        // Vertex 1/4 share a UV value, 2/3 do not: 5 UVs.
        assert_eq!(m.uvs.len(), 5);
        assert_eq!(m.face_uvs, vec![[0, 1, 2], [1, 4, 3]]);
        assert!(r.max_merge_distance < 2e-9 && r.max_merged_weight_difference == 1.0);
    }
}

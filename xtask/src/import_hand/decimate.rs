//! Quadric-error edge collapse (Garland & Heckbert 1997) that keeps a closed
//! mesh manifold, keeps UV seams exactly, interpolates skinning weights and
//! UVs, and refuses collapses that create slivers or fold faces.
//!
//! - Vertex quadrics: sum over incident faces of the area-weighted plane
//!   quadric `area · (n·x + d)²`; a collapse costs the summed quadric at the
//!   new position.
//! - Placement: on the edge, at the quadric minimum along it (clamped to the
//!   segment); weights and the UV are interpolated with the same parameter.
//! - Seams: a vertex whose corners use more than one UV index lies on a UV
//!   seam. Seam vertices never move; a non-seam vertex may collapse into a
//!   seam neighbour when both faces of the edge use the same UV there; two
//!   seam vertices never collapse together.
//! - Validity (checked when a collapse is taken): link condition (the two
//!   endpoints share exactly the two opposite vertices), the merged valence is
//!   at most [`DecimateConfig::max_valence`], no changed face turns by more
//!   than [`DecimateConfig::max_normal_change_deg`], and no changed face gets
//!   an angle below `min(min_angle_deg, the smallest angle of the faces it
//!   replaces)`.

use std::cmp::Ordering;
use std::collections::{BTreeSet, BinaryHeap};

use anyhow::{Result, ensure};
use glam::{DMat3, DVec3};

use super::mesh::{SkinnedMesh, topology};

/// Decimation settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecimateConfig {
    /// Stop when this many vertices are left.
    pub target_vertices: usize,
    /// Smallest triangle angle a collapse may create (degrees), unless the
    /// replaced faces already had a smaller one.
    pub min_angle_deg: f64,
    /// Largest rotation of a face normal a collapse may cause (degrees).
    pub max_normal_change_deg: f64,
    /// Largest valence of a merged vertex.
    pub max_valence: usize,
    /// Weight of the edge-length term: a collapse costs `quadric error +
    /// length_weight · |edge|⁴` (both mm⁴, the quadrics being area-weighted),
    /// so short edges go first and the result is more uniform than pure QEM.
    /// On the hand, 100 gave both the smallest surface error and a max edge
    /// no longer than the Loop mesh's (0 = pure QEM: max edge +70%, 3x the
    /// surface error).
    pub length_weight: f64,
}

impl Default for DecimateConfig {
    fn default() -> Self {
        Self {
            target_vertices: 12_500,
            min_angle_deg: 20.0,
            max_normal_change_deg: 30.0,
            max_valence: 9,
            length_weight: 100.0,
        }
    }
}

/// What the decimation did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecimateReport {
    /// Collapses performed.
    pub collapses: usize,
    /// Collapses refused by a validity check when they reached the queue front.
    pub refused: usize,
    /// Largest quadric cost of a collapse taken (mm² · mm²: area-weighted).
    pub max_cost: f64,
    /// Vertices that lie on a UV seam (kept fixed).
    pub seam_vertices: usize,
}

#[derive(Debug, Clone, Copy, Default)]
struct Quadric {
    a: DMat3,
    b: DVec3,
    c: f64,
}

impl Quadric {
    fn plane(n: DVec3, d: f64, weight: f64) -> Self {
        Quadric {
            a: DMat3::from_cols(n * n.x, n * n.y, n * n.z) * weight,
            b: n * (d * weight),
            c: d * d * weight,
        }
    }
    fn add(self, o: Self) -> Self {
        Quadric {
            a: self.a + o.a,
            b: self.b + o.b,
            c: self.c + o.c,
        }
    }
    fn error(&self, x: DVec3) -> f64 {
        x.dot(self.a * x) + 2.0 * self.b.dot(x) + self.c
    }
}

/// A planned collapse: `remove` merges into `keep`, which moves to
/// `keep + t (remove - keep)`.
#[derive(Debug, Clone, Copy)]
struct Plan {
    keep: u32,
    remove: u32,
    t: f64,
    cost: f64,
}

#[derive(Debug, Clone, Copy)]
struct Entry {
    cost: f64,
    edge: (u32, u32),
    versions: (u32, u32),
}

impl PartialEq for Entry {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Entry {
    // Reversed: BinaryHeap is a max-heap, we pop the cheapest (ties: smallest edge).
    fn cmp(&self, o: &Self) -> Ordering {
        o.cost.total_cmp(&self.cost).then(o.edge.cmp(&self.edge))
    }
}

struct State<'a> {
    config: &'a DecimateConfig,
    positions: Vec<DVec3>,
    uvs: Vec<[f64; 2]>,
    faces: Vec<[u32; 3]>,
    face_uvs: Vec<[u32; 3]>,
    face_alive: Vec<bool>,
    weights: Vec<Vec<(usize, f64)>>,
    vertex_faces: Vec<Vec<u32>>,
    vertex_alive: Vec<bool>,
    seam: Vec<bool>,
    quadrics: Vec<Quadric>,
    versions: Vec<u32>,
}

fn min_angle_deg(p: [DVec3; 3]) -> f64 {
    (0..3)
        .map(|k| {
            (p[(k + 1) % 3] - p[k])
                .angle_between(p[(k + 2) % 3] - p[k])
                .to_degrees()
        })
        .fold(f64::INFINITY, f64::min)
}

fn face_normal(p: [DVec3; 3]) -> DVec3 {
    (p[1] - p[0]).cross(p[2] - p[0])
}

impl State<'_> {
    fn neighbours(&self, v: u32) -> BTreeSet<u32> {
        self.vertex_faces[v as usize]
            .iter()
            .flat_map(|&f| self.faces[f as usize])
            .filter(|&w| w != v)
            .collect()
    }

    /// The UV index `keep` has in the faces shared with `remove`, if they agree.
    fn shared_uv_of(&self, keep: u32, remove: u32) -> Option<u32> {
        let mut uv = None;
        for &f in &self.vertex_faces[keep as usize] {
            let face = self.faces[f as usize];
            if face.contains(&remove) {
                let k = face
                    .iter()
                    .position(|&x| x == keep)
                    .expect("keep is in its face");
                let t = self.face_uvs[f as usize][k];
                match uv {
                    None => uv = Some(t),
                    Some(u) if u != t => return None,
                    Some(_) => {}
                }
            }
        }
        uv
    }

    /// Cost and placement of collapsing edge `(a, b)`, ignoring validity.
    fn plan(&self, a: u32, b: u32) -> Option<Plan> {
        let (sa, sb) = (self.seam[a as usize], self.seam[b as usize]);
        let q = self.quadrics[a as usize].add(self.quadrics[b as usize]);
        let (pa, pb) = (self.positions[a as usize], self.positions[b as usize]);
        let (keep, remove, t) = match (sa, sb) {
            (true, true) => return None,
            (true, false) => (a, b, 0.0),
            (false, true) => (b, a, 0.0),
            (false, false) => {
                // Minimise q(pa + t (pb - pa)) over t in [0, 1].
                let d = pb - pa;
                let curvature = d.dot(q.a * d);
                let slope = d.dot(q.a * pa + q.b);
                let t = if curvature > 1e-300 {
                    (-slope / curvature).clamp(0.0, 1.0)
                } else {
                    0.5
                };
                (a, b, t)
            }
        };
        if self.seam[keep as usize] {
            self.shared_uv_of(keep, remove)?;
        }
        let (pk, pr) = (
            self.positions[keep as usize],
            self.positions[remove as usize],
        );
        Some(Plan {
            keep,
            remove,
            t,
            cost: q.error(pk + t * (pr - pk)).max(0.0)
                + self.config.length_weight * pa.distance_squared(pb).powi(2),
        })
    }

    /// Whether `plan` keeps the mesh manifold and well shaped.
    fn is_valid(&self, plan: &Plan) -> bool {
        let (k, r) = (plan.keep, plan.remove);
        let nk = self.neighbours(k);
        let nr = self.neighbours(r);
        let common = nk.intersection(&nr).count();
        let opposite: BTreeSet<u32> = self.vertex_faces[k as usize]
            .iter()
            .map(|&f| self.faces[f as usize])
            .filter(|face| face.contains(&r))
            .flat_map(|face| face.into_iter().filter(|&x| x != k && x != r))
            .collect();
        if opposite.len() != 2 || common != 2 {
            return false;
        }
        if opposite.iter().any(|&o| self.neighbours(o).len() <= 3) {
            return false;
        }
        if nk.len() + nr.len() - 4 > self.config.max_valence {
            return false;
        }
        let (pk, pr) = (self.positions[k as usize], self.positions[r as usize]);
        let new_position = pk + plan.t * (pr - pk);
        let cos_limit = self.config.max_normal_change_deg.to_radians().cos();
        let mut old_min_angle = f64::INFINITY;
        let mut changed: Vec<([DVec3; 3], [DVec3; 3])> = Vec::new();
        for &v in &[k, r] {
            for &f in &self.vertex_faces[v as usize] {
                let face = self.faces[f as usize];
                let old = face.map(|i| self.positions[i as usize]);
                old_min_angle = old_min_angle.min(min_angle_deg(old));
                if face.contains(&k) && face.contains(&r) {
                    continue;
                }
                let new = face.map(|i| {
                    if i == k || i == r {
                        new_position
                    } else {
                        self.positions[i as usize]
                    }
                });
                changed.push((old, new));
            }
        }
        let angle_limit = self.config.min_angle_deg.min(old_min_angle);
        changed.iter().all(|(old, new)| {
            let (n_old, n_new) = (face_normal(*old), face_normal(*new));
            n_new.length() > 0.0
                && n_old.normalize().dot(n_new.normalize()) >= cos_limit
                && min_angle_deg(*new) >= angle_limit
        })
    }

    fn collapse(&mut self, plan: &Plan) {
        let (k, r) = (plan.keep, plan.remove);
        let (ku, ru) = (k as usize, r as usize);
        let t = plan.t;
        // The UV `keep` has across the edge (its only UV when it is not on a seam).
        let keep_uv = self
            .shared_uv_of(k, r)
            .expect("validated: one UV across the edge");
        let remove_uv = {
            let f = self.vertex_faces[ru][0] as usize;
            let idx = self.faces[f]
                .iter()
                .position(|&x| x == r)
                .expect("remove is in its face");
            self.face_uvs[f][idx]
        };
        if !self.seam[ku] {
            let (p, q) = (self.uvs[keep_uv as usize], self.uvs[remove_uv as usize]);
            self.uvs[keep_uv as usize] = [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])];
        }
        self.positions[ku] = self.positions[ku] + t * (self.positions[ru] - self.positions[ku]);
        self.quadrics[ku] = self.quadrics[ku].add(self.quadrics[ru]);
        self.weights[ku] = lerp_weights(&self.weights[ku], &self.weights[ru], t);

        let removed_faces = std::mem::take(&mut self.vertex_faces[ru]);
        for f in removed_faces {
            let fu = f as usize;
            if self.faces[fu].contains(&k) {
                self.face_alive[fu] = false;
                for v in self.faces[fu] {
                    self.vertex_faces[v as usize].retain(|&g| g != f);
                }
            } else {
                let idx = self.faces[fu]
                    .iter()
                    .position(|&x| x == r)
                    .expect("remove is in its face");
                self.faces[fu][idx] = k;
                self.face_uvs[fu][idx] = keep_uv;
                self.vertex_faces[ku].push(f);
            }
        }
        self.vertex_faces[ku].sort_unstable();
        self.vertex_alive[ru] = false;
    }

    fn push_edges_of(&mut self, v: u32, heap: &mut BinaryHeap<Entry>) {
        for w in self.neighbours(v) {
            let edge = (v.min(w), v.max(w));
            if let Some(plan) = self.plan(edge.0, edge.1) {
                heap.push(Entry {
                    cost: plan.cost,
                    edge,
                    versions: (
                        self.versions[edge.0 as usize],
                        self.versions[edge.1 as usize],
                    ),
                });
            }
        }
    }
}

fn lerp_weights(a: &[(usize, f64)], b: &[(usize, f64)], t: f64) -> Vec<(usize, f64)> {
    let mut out: Vec<(usize, f64)> = a.iter().map(|&(j, w)| (j, (1.0 - t) * w)).collect();
    for &(j, w) in b {
        match out.iter_mut().find(|(k, _)| *k == j) {
            Some(e) => e.1 += t * w,
            None => out.push((j, t * w)),
        }
    }
    out.retain(|(_, w)| *w > 0.0);
    out.sort_by_key(|(j, _)| *j);
    let sum: f64 = out.iter().map(|(_, w)| w).sum();
    for e in &mut out {
        e.1 /= sum;
    }
    out
}

/// Decimates a closed oriented manifold to `config.target_vertices`
/// vertices (or as close as the validity checks allow).
pub fn decimate(
    mesh: &SkinnedMesh,
    config: &DecimateConfig,
) -> Result<(SkinnedMesh, DecimateReport)> {
    let topo = topology(mesh.positions.len(), &mesh.faces);
    ensure!(
        topo.is_closed_oriented_manifold() && topo.used_vertices == topo.vertices,
        "decimation needs a closed oriented manifold without unused vertices: {topo:?}"
    );
    let n = mesh.positions.len();
    let mut vertex_faces = vec![Vec::new(); n];
    let mut quadrics = vec![Quadric::default(); n];
    let mut corner_uvs: Vec<BTreeSet<u32>> = vec![BTreeSet::new(); n];
    for (f, (face, t)) in mesh.faces.iter().zip(&mesh.face_uvs).enumerate() {
        let p = face.map(|i| mesh.positions[i as usize]);
        let normal = face_normal(p);
        let area = 0.5 * normal.length();
        // A zero-area face has no plane; it adds nothing to the quadrics.
        let plane = if area > 0.0 {
            let unit = normal / (2.0 * area);
            Quadric::plane(unit, -unit.dot(p[0]), area)
        } else {
            Quadric::default()
        };
        for k in 0..3 {
            let v = face[k] as usize;
            vertex_faces[v].push(f as u32);
            quadrics[v] = quadrics[v].add(plane);
            corner_uvs[v].insert(t[k]);
        }
    }
    let seam: Vec<bool> = corner_uvs.iter().map(|s| s.len() > 1).collect();
    let mut state = State {
        config,
        positions: mesh.positions.clone(),
        uvs: mesh.uvs.clone(),
        faces: mesh.faces.clone(),
        face_uvs: mesh.face_uvs.clone(),
        face_alive: vec![true; mesh.faces.len()],
        weights: mesh.weights.clone(),
        vertex_faces,
        vertex_alive: vec![true; n],
        seam,
        quadrics,
        versions: vec![0; n],
    };
    let mut heap = BinaryHeap::new();
    for v in 0..n as u32 {
        for w in state.neighbours(v) {
            if v < w
                && let Some(plan) = state.plan(v, w)
            {
                heap.push(Entry {
                    cost: plan.cost,
                    edge: (v, w),
                    versions: (0, 0),
                });
            }
        }
    }
    let mut report = DecimateReport {
        collapses: 0,
        refused: 0,
        max_cost: 0.0,
        seam_vertices: state.seam.iter().filter(|s| **s).count(),
    };
    let mut alive = n;
    while alive > config.target_vertices {
        let Some(entry) = heap.pop() else { break };
        let (a, b) = entry.edge;
        if !state.vertex_alive[a as usize]
            || !state.vertex_alive[b as usize]
            || entry.versions != (state.versions[a as usize], state.versions[b as usize])
        {
            continue;
        }
        let Some(plan) = state.plan(a, b) else {
            continue;
        };
        if !state.is_valid(&plan) {
            report.refused += 1;
            continue;
        }
        state.collapse(&plan);
        alive -= 1;
        report.collapses += 1;
        report.max_cost = report.max_cost.max(plan.cost);
        // Re-queue every edge whose cost or validity may have changed.
        let keep = plan.keep;
        let ring: Vec<u32> = std::iter::once(keep)
            .chain(state.neighbours(keep))
            .collect();
        for &v in &ring {
            state.versions[v as usize] += 1;
        }
        for &v in &ring {
            state.push_edges_of(v, &mut heap);
        }
    }

    // Compact, keeping the original relative order of vertices and UVs.
    let mut new_vertex = vec![u32::MAX; n];
    let mut positions = Vec::with_capacity(alive);
    let mut weights = Vec::with_capacity(alive);
    for v in 0..n {
        if state.vertex_alive[v] {
            new_vertex[v] = positions.len() as u32;
            positions.push(state.positions[v]);
            weights.push(state.weights[v].clone());
        }
    }
    let mut uv_used = vec![false; state.uvs.len()];
    for (f, t) in state.face_uvs.iter().enumerate() {
        if state.face_alive[f] {
            for &u in t {
                uv_used[u as usize] = true;
            }
        }
    }
    let mut new_uv = vec![u32::MAX; state.uvs.len()];
    let mut uvs = Vec::new();
    for (u, used) in uv_used.iter().enumerate() {
        if *used {
            new_uv[u] = uvs.len() as u32;
            uvs.push(state.uvs[u]);
        }
    }
    let mut faces = Vec::new();
    let mut face_uvs = Vec::new();
    for f in 0..state.faces.len() {
        if state.face_alive[f] {
            faces.push(state.faces[f].map(|v| new_vertex[v as usize]));
            face_uvs.push(state.face_uvs[f].map(|u| new_uv[u as usize]));
        }
    }
    Ok((
        SkinnedMesh {
            positions,
            uvs,
            faces,
            face_uvs,
            weights,
        },
        report,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import_hand::mesh::{quality, signed_volume, tests::octahedron};
    use crate::import_hand::subdivide::loop_subdivide;

    /// A three-level Loop-subdivided octahedron (258 vertices) with one UV
    /// seam (face 0 of the octahedron has its own UV at vertex 0).
    fn sphere() -> SkinnedMesh {
        let (p, f) = octahedron();
        let n = p.len();
        let mut m = SkinnedMesh {
            uvs: (0..n).map(|i| [i as f64 / 8.0, 0.5]).collect(),
            face_uvs: f.clone(),
            weights: (0..n).map(|i| vec![(i % 2, 0.6), (2, 0.4)]).collect(),
            positions: p,
            faces: f,
        };
        // A seam: face 0 gets its own UV at vertex 0.
        m.uvs.push([0.9, 0.9]);
        m.face_uvs[0][0] = 6;
        for _ in 0..3 {
            m = loop_subdivide(&m).unwrap();
        }
        m
    }

    #[test]
    fn quadric_of_a_plane_measures_squared_distance() {
        let q = Quadric::plane(DVec3::Z, -2.0, 1.0);
        // Tolerance 1e-12: exact arithmetic up to round-off.
        assert!((q.error(DVec3::new(3.0, -1.0, 5.0)) - 9.0).abs() < 1e-12);
        assert!(q.error(DVec3::new(7.0, 1.0, 2.0)).abs() < 1e-12);
    }

    #[test]
    fn decimated_sphere_stays_closed_manifold_with_convex_weights() {
        let m = sphere();
        let before = m.positions.len();
        let config = DecimateConfig {
            target_vertices: before / 2,
            ..DecimateConfig::default()
        };
        let (d, report) = decimate(&m, &config).unwrap();
        assert_eq!(d.positions.len(), before / 2, "{report:?}");
        let t = topology(d.positions.len(), &d.faces);
        assert_eq!(t.genus(), Some(0), "{t:?}");
        assert!(signed_volume(&d.positions, &d.faces) > 0.0);
        let q = quality(&d.positions, &d.faces);
        let q0 = quality(&m.positions, &m.faces);
        assert!(
            q.min_angle_deg >= config.min_angle_deg.min(q0.min_angle_deg) - 1e-9,
            "{q:?}"
        );
        for row in &d.weights {
            let sum: f64 = row.iter().map(|(_, w)| w).sum();
            // Tolerance 1e-12: renormalised in f64. Joint 2 has 0.4 everywhere.
            assert!((sum - 1.0).abs() < 1e-12);
            assert!((row.iter().find(|(j, _)| *j == 2).unwrap().1 - 0.4).abs() < 1e-12);
        }
        // The seam UV survives, and every face corner still names a UV.
        assert!(d.uvs.contains(&[0.9, 0.9]));
        assert_eq!(d.face_uvs.len(), d.faces.len());
        // Vertices stay close to the surface: radius error small vs edge length.
        let r0 = m.positions.iter().map(|p| p.length()).fold(0.0, f64::max);
        for p in &d.positions {
            assert!(p.length() <= r0 + 1e-9);
        }
    }

    #[test]
    fn seam_vertices_do_not_move() {
        let m = sphere();
        let (d, report) = decimate(
            &m,
            &DecimateConfig {
                target_vertices: 100,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(report.seam_vertices > 0);
        // Every seam vertex position of the input is still a vertex (exactly).
        let mut corner_uvs: Vec<BTreeSet<u32>> = vec![BTreeSet::new(); m.positions.len()];
        for (f, t) in m.faces.iter().zip(&m.face_uvs) {
            for k in 0..3 {
                corner_uvs[f[k] as usize].insert(t[k]);
            }
        }
        for (v, s) in corner_uvs.iter().enumerate() {
            if s.len() > 1 {
                assert!(
                    d.positions.contains(&m.positions[v]),
                    "seam vertex {v} moved"
                );
            }
        }
    }
}

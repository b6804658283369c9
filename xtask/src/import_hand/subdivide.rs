//! Loop subdivision (Loop 1987, original weights) of a closed triangle mesh,
//! with skinning weights pushed through the same stencils and UVs subdivided
//! linearly per face corner (seams kept).
//!
//! Rules, for a vertex of valence `n` with neighbours `q_i`, and an edge
//! `(a, b)` with opposite vertices `c, d`:
//! - even (old) vertex: `(1 - n β) p + β Σ q_i`,
//!   `β = (5/8 - (3/8 + cos(2π/n)/4)²) / n` (Loop's original; `β = 3/16` for
//!   `n = 3`, which coincides with Warren's rule there);
//! - odd (edge) vertex: `3/8 (a + b) + 1/8 (c + d)`.
//!
//! All stencil coefficients are positive and sum to 1, so convex quantities
//! (skinning weights) stay non-negative and sum to 1.

use std::collections::{BTreeSet, HashMap};

use anyhow::{Result, ensure};
use glam::DVec3;

use super::mesh::{SkinnedMesh, topology};

/// Loop's original even-vertex weight `β(n)`.
pub fn loop_beta(valence: usize) -> f64 {
    let n = valence as f64;
    let c = 3.0 / 8.0 + (2.0 * std::f64::consts::PI / n).cos() / 4.0;
    (5.0 / 8.0 - c * c) / n
}

/// One level of Loop subdivision.
///
/// New vertices: the `V` old (even) vertices first, in order, then one odd
/// vertex per edge in order of first appearance over faces. Each face
/// `(a, b, c)` becomes `(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)`.
/// Errors if the mesh is not a closed consistently oriented manifold.
pub fn loop_subdivide(mesh: &SkinnedMesh) -> Result<SkinnedMesh> {
    let topo = topology(mesh.positions.len(), &mesh.faces);
    ensure!(
        topo.is_closed_oriented_manifold() && topo.used_vertices == topo.vertices,
        "Loop subdivision needs a closed oriented manifold without unused vertices: {topo:?}"
    );
    let v_count = mesh.positions.len();

    // Edges in order of first appearance; opposite vertices of each edge.
    let mut edge_index: HashMap<(u32, u32), u32> = HashMap::new();
    let mut edges: Vec<[u32; 2]> = Vec::new();
    let mut opposite: Vec<Vec<u32>> = Vec::new();
    let mut neighbours: Vec<BTreeSet<u32>> = vec![BTreeSet::new(); v_count];
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b, c) = (f[k], f[(k + 1) % 3], f[(k + 2) % 3]);
            let key = (a.min(b), a.max(b));
            let e = *edge_index.entry(key).or_insert_with(|| {
                edges.push([key.0, key.1]);
                opposite.push(Vec::new());
                (edges.len() - 1) as u32
            });
            opposite[e as usize].push(c);
            neighbours[a as usize].insert(b);
            neighbours[b as usize].insert(a);
        }
    }

    // Stencils: new vertex = Σ coefficient · old vertex.
    let mut stencils: Vec<Vec<(u32, f64)>> = Vec::with_capacity(v_count + edges.len());
    for (v, nb) in neighbours.iter().enumerate() {
        let beta = loop_beta(nb.len());
        let mut s = vec![(v as u32, 1.0 - nb.len() as f64 * beta)];
        s.extend(nb.iter().map(|&q| (q, beta)));
        stencils.push(s);
    }
    for (e, [a, b]) in edges.iter().enumerate() {
        let [c, d] = [opposite[e][0], opposite[e][1]];
        stencils.push(vec![
            (*a, 3.0 / 8.0),
            (*b, 3.0 / 8.0),
            (c, 1.0 / 8.0),
            (d, 1.0 / 8.0),
        ]);
    }

    let positions: Vec<DVec3> = stencils
        .iter()
        .map(|s| s.iter().map(|&(i, c)| c * mesh.positions[i as usize]).sum())
        .collect();
    let weights = stencils
        .iter()
        .map(|s| blend_weights(&mesh.weights, s))
        .collect();

    // UVs: old UVs kept; one midpoint UV per (edge, UV pair), so seams stay split.
    let mut uvs = mesh.uvs.clone();
    let mut uv_midpoint: HashMap<(u32, u32, u32), u32> = HashMap::new();
    let mut faces = Vec::with_capacity(4 * mesh.faces.len());
    let mut face_uvs = Vec::with_capacity(4 * mesh.faces.len());
    for (f, t) in mesh.faces.iter().zip(&mesh.face_uvs) {
        let mut mid = [0u32; 3];
        let mut mid_uv = [0u32; 3];
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            let e = edge_index[&(a.min(b), a.max(b))];
            mid[k] = v_count as u32 + e;
            // UV pair ordered by the vertex order of the edge.
            let (ta, tb) = if a < b {
                (t[k], t[(k + 1) % 3])
            } else {
                (t[(k + 1) % 3], t[k])
            };
            mid_uv[k] = *uv_midpoint.entry((e, ta, tb)).or_insert_with(|| {
                let (p, q) = (mesh.uvs[ta as usize], mesh.uvs[tb as usize]);
                uvs.push([0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1])]);
                (uvs.len() - 1) as u32
            });
        }
        let [a, b, c] = *f;
        let [ab, bc, ca] = mid;
        let [ta, tb, tc] = *t;
        let [tab, tbc, tca] = mid_uv;
        faces.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
        face_uvs.extend([
            [ta, tab, tca],
            [tab, tb, tbc],
            [tca, tbc, tc],
            [tab, tbc, tca],
        ]);
    }
    Ok(SkinnedMesh {
        positions,
        uvs,
        faces,
        face_uvs,
        weights,
    })
}

/// `Σ c_i w_i` of sparse weight rows, sorted by joint, renormalised to sum 1
/// (removes round-off only: coefficients are positive and sum to 1).
fn blend_weights(rows: &[Vec<(usize, f64)>], stencil: &[(u32, f64)]) -> Vec<(usize, f64)> {
    let mut out: Vec<(usize, f64)> = Vec::new();
    for &(i, c) in stencil {
        for &(j, w) in &rows[i as usize] {
            match out.iter_mut().find(|(k, _)| *k == j) {
                Some(entry) => entry.1 += c * w,
                None => out.push((j, c * w)),
            }
        }
    }
    out.retain(|(_, w)| *w > 0.0);
    out.sort_by_key(|(j, _)| *j);
    let sum: f64 = out.iter().map(|(_, w)| w).sum();
    for entry in &mut out {
        entry.1 /= sum;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import_hand::mesh::tests::octahedron;
    use crate::import_hand::mesh::{signed_volume, topology};

    fn skinned(p: Vec<DVec3>, f: Vec<[u32; 3]>) -> SkinnedMesh {
        let n = p.len();
        SkinnedMesh {
            uvs: (0..n).map(|i| [i as f64, 0.0]).collect(),
            face_uvs: f.clone(),
            weights: (0..n).map(|i| vec![(i % 3, 0.75), (3, 0.25)]).collect(),
            positions: p,
            faces: f,
        }
    }

    #[test]
    fn beta_matches_hand_values() {
        // Tolerance 1e-15: closed forms in f64.
        assert!((loop_beta(3) - 3.0 / 16.0).abs() < 1e-15);
        assert!((loop_beta(4) - 31.0 / 256.0).abs() < 1e-15);
        assert!((loop_beta(6) - 1.0 / 16.0).abs() < 1e-15);
    }

    #[test]
    fn octahedron_one_level_matches_hand_computed_positions() {
        let (p, f) = octahedron();
        let s = loop_subdivide(&skinned(p, f)).unwrap();
        assert_eq!((s.positions.len(), s.faces.len()), (6 + 12, 32));
        // Even vertex (1,0,0): neighbours sum to 0, β(4) = 31/256 ->
        // (1 - 4·31/256) (1,0,0) = 33/64 (1,0,0).
        assert!(s.positions[0].distance(DVec3::new(33.0 / 64.0, 0.0, 0.0)) < 1e-15);
        // Odd vertex on edge (0,2) = (1,0,0)-(0,1,0), opposite (0,0,±1):
        // 3/8 (1,1,0) + 1/8 ((0,0,1) + (0,0,-1)) = (3/8, 3/8, 0).
        let e02 = (0..s.positions.len())
            .find(|&i| i >= 6 && s.positions[i].distance(DVec3::new(0.375, 0.375, 0.0)) < 1e-15);
        assert!(e02.is_some(), "no odd vertex at (3/8, 3/8, 0)");
        let t = topology(s.positions.len(), &s.faces);
        assert_eq!(t.genus(), Some(0));
        assert!(signed_volume(&s.positions, &s.faces) > 0.0);
    }

    #[test]
    fn tetrahedron_one_level_matches_hand_computed_positions() {
        let p = vec![
            DVec3::new(1.0, 1.0, 1.0),
            DVec3::new(1.0, -1.0, -1.0),
            DVec3::new(-1.0, 1.0, -1.0),
            DVec3::new(-1.0, -1.0, 1.0),
        ];
        let f = vec![[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]];
        assert!(signed_volume(&p, &f) > 0.0);
        let s = loop_subdivide(&skinned(p.clone(), f)).unwrap();
        // Even: (1 - 3·3/16) p + 3/16 (-p) = p/4 (the other three sum to -p).
        for i in 0..4 {
            assert!(
                s.positions[i].distance(p[i] / 4.0) < 1e-15,
                "even vertex {i}"
            );
        }
        // Odd on (a,b): 3/8 (a+b) + 1/8 (c+d) = (a+b)/4 since c+d = -(a+b).
        let mut expected: Vec<DVec3> = Vec::new();
        for a in 0..4 {
            for b in a + 1..4 {
                expected.push((p[a] + p[b]) / 4.0);
            }
        }
        for e in &s.positions[4..] {
            assert!(
                expected.iter().any(|x| x.distance(*e) < 1e-15),
                "odd vertex {e}"
            );
        }
        assert_eq!(s.positions.len(), 10);
    }

    #[test]
    fn weights_stay_convex_and_uvs_are_midpoints() {
        let (p, f) = octahedron();
        let m = skinned(p, f);
        let s = loop_subdivide(&loop_subdivide(&m).unwrap()).unwrap();
        for row in &s.weights {
            let sum: f64 = row.iter().map(|(_, w)| w).sum();
            // Tolerance 1e-12: round-off after renormalisation.
            assert!((sum - 1.0).abs() < 1e-12 && row.iter().all(|(_, w)| *w > 0.0));
            // Joint 3 has weight 0.25 everywhere, so it stays 0.25.
            let w3 = row.iter().find(|(j, _)| *j == 3).unwrap().1;
            assert!((w3 - 0.25).abs() < 1e-12);
        }
        // One level: uv of the edge (0,2) midpoint in face 0 = mean of uvs 0 and 2.
        let s1 = loop_subdivide(&m).unwrap();
        let tab = s1.face_uvs[0][1];
        assert_eq!(s1.uvs[tab as usize], [1.0, 0.0]);
    }

    #[test]
    fn seam_uvs_stay_split() {
        // Give face 0 its own UV for vertex 0: the edges (0,2) and (0,4) become seams.
        let (p, f) = octahedron();
        let mut m = skinned(p, f);
        m.uvs.push([10.0, 10.0]);
        m.face_uvs[0][0] = 6;
        let s = loop_subdivide(&m).unwrap();
        // 12 edges, 2 of them seams -> 14 midpoint UVs; plus 7 old UVs.
        assert_eq!(s.uvs.len(), 7 + 14);
    }

    #[test]
    fn rejects_open_mesh() {
        let (p, f) = octahedron();
        assert!(loop_subdivide(&skinned(p, f[1..].to_vec())).is_err());
    }
}

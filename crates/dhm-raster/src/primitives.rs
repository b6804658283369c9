//! Closed test meshes (unit spheres), faces counter-clockwise seen from outside.

use std::collections::HashMap;

/// Orients every face of a mesh that is star-shaped around the origin
/// so that its normal points away from the origin.
fn orient_outward(verts: &[[f32; 3]], faces: &mut [[u32; 3]]) {
    for tri in faces.iter_mut() {
        let p = tri.map(|k| verts[k as usize].map(|x| x as f64));
        let e1 = [p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]];
        let e2 = [p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]];
        let n = [
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        ];
        let c: f64 = (0..3).map(|d| n[d] * (p[0][d] + p[1][d] + p[2][d])).sum();
        if c < 0.0 {
            tri.swap(1, 2);
        }
    }
}

/// Unit icosphere: the icosahedron subdivided `subdivisions` times, vertices
/// projected onto the unit sphere. `20 * 4^s` faces, `10 * 4^s + 2` vertices.
///
/// # Shapes
/// - returns (verts `[V]`, faces `[F][3]`).
pub fn icosphere(subdivisions: u32) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let t = (1.0 + 5.0f64.sqrt()) / 2.0;
    let mut verts: Vec<[f64; 3]> = vec![
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ];
    let normalize = |p: [f64; 3]| {
        let l = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        [p[0] / l, p[1] / l, p[2] / l]
    };
    for v in verts.iter_mut() {
        *v = normalize(*v);
    }
    let mut faces: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..subdivisions {
        let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
        let mut midpoint = |a: u32, b: u32, verts: &mut Vec<[f64; 3]>| {
            let key = (a.min(b), a.max(b));
            *mid.entry(key).or_insert_with(|| {
                let (pa, pb) = (verts[a as usize], verts[b as usize]);
                verts.push(normalize([pa[0] + pb[0], pa[1] + pb[1], pa[2] + pb[2]]));
                (verts.len() - 1) as u32
            })
        };
        let mut next = Vec::with_capacity(faces.len() * 4);
        for &[a, b, c] in &faces {
            let ab = midpoint(a, b, &mut verts);
            let bc = midpoint(b, c, &mut verts);
            let ca = midpoint(c, a, &mut verts);
            next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        faces = next;
    }
    let verts: Vec<[f32; 3]> = verts.iter().map(|p| p.map(|x| x as f32)).collect();
    orient_outward(&verts, &mut faces);
    (verts, faces)
}

/// Unit UV sphere with `rings` latitude bands and `segments` longitudes:
/// `(rings - 1) * segments + 2` vertices, `2 * segments * (rings - 1)` faces
/// (e.g. 101 x 125: 12,502 vertices, 25,000 faces).
///
/// # Shapes
/// - returns (verts `[V]`, faces `[F][3]`).
pub fn uv_sphere(rings: u32, segments: u32) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    assert!(
        rings >= 2 && segments >= 3,
        "uv_sphere: rings >= 2, segments >= 3"
    );
    let mut verts = vec![[0.0f32, 0.0, 1.0]];
    for r in 1..rings {
        let theta = std::f64::consts::PI * r as f64 / rings as f64;
        for s in 0..segments {
            let phi = 2.0 * std::f64::consts::PI * s as f64 / segments as f64;
            verts.push([
                (theta.sin() * phi.cos()) as f32,
                (theta.sin() * phi.sin()) as f32,
                theta.cos() as f32,
            ]);
        }
    }
    verts.push([0.0, 0.0, -1.0]);
    let south = (verts.len() - 1) as u32;
    let ring = |r: u32, s: u32| 1 + (r - 1) * segments + s % segments;
    let mut faces = Vec::new();
    for s in 0..segments {
        faces.push([0, ring(1, s), ring(1, s + 1)]);
        faces.push([south, ring(rings - 1, s + 1), ring(rings - 1, s)]);
    }
    for r in 1..rings - 1 {
        for s in 0..segments {
            let (a, b) = (ring(r, s), ring(r, s + 1));
            let (c, d) = (ring(r + 1, s), ring(r + 1, s + 1));
            faces.push([a, c, d]);
            faces.push([a, d, b]);
        }
    }
    orient_outward(&verts, &mut faces);
    (verts, faces)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_and_closedness() {
        let (v, f) = icosphere(2);
        assert_eq!((v.len(), f.len()), (162, 320));
        let (v, f) = uv_sphere(101, 125);
        assert_eq!((v.len(), f.len()), (12_502, 25_000));
        // Closed 2-manifold: every directed edge appears once and its reverse once.
        for (v, f) in [icosphere(2), uv_sphere(6, 7)] {
            let mut edges = std::collections::HashSet::new();
            for t in &f {
                for k in 0..3 {
                    assert!(
                        edges.insert((t[k], t[(k + 1) % 3])),
                        "duplicate directed edge"
                    );
                }
            }
            for &(a, b) in &edges {
                assert!(edges.contains(&(b, a)), "open edge {a}-{b}");
            }
            assert_eq!(
                v.len() + f.len() - edges.len() / 2,
                2,
                "Euler characteristic"
            );
        }
    }
}

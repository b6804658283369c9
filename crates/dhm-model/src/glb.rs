//! A triangle mesh as binary glTF 2.0 (`.glb`), for Blender and web
//! viewers: one mesh, one primitive with `POSITION` (and smooth `NORMAL`)
//! and `u32` indices. glTF's unit is the metre, so millimetre inputs are
//! written scaled by 1/1000 (the one place the project leaves millimetres,
//! because the format demands it).

use std::path::Path;

use crate::atomic::write_atomic;
use crate::error::HandModelError;

/// Area-weighted vertex normals of a triangle mesh (unit length; zero for
/// a vertex in no triangle of positive area).
fn vertex_normals(vertices: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<[f32; 3]> {
    let mut n = vec![[0.0f64; 3]; vertices.len()];
    for f in faces {
        let [a, b, c] = f.map(|i| vertices[i as usize]);
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let cross = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        for &i in f {
            for k in 0..3 {
                n[i as usize][k] += cross[k];
            }
        }
    }
    n.iter()
        .map(|v| {
            let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if len > 0.0 {
                [
                    (v[0] / len) as f32,
                    (v[1] / len) as f32,
                    (v[2] / len) as f32,
                ]
            } else {
                [0.0; 3]
            }
        })
        .collect()
}

/// The bytes of a `.glb` holding the mesh (`vertices` in mm).
///
/// # Shapes
/// - vertices: `[V][3]` mm; faces: `[F][3]` 0-based
///
/// # Panics
/// If a face names a vertex out of range (a validated model has none).
pub fn glb_bytes(vertices: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<u8> {
    let nv = vertices.len();
    assert!(
        faces.iter().flatten().all(|&i| (i as usize) < nv),
        "glb: a face names a vertex out of range"
    );
    let positions: Vec<[f32; 3]> = vertices
        .iter()
        .map(|p| p.map(|c| (c * 1e-3) as f32))
        .collect();
    let normals = vertex_normals(vertices, faces);
    let mut min = [f32::INFINITY; 3];
    let mut max = [f32::NEG_INFINITY; 3];
    for p in &positions {
        for k in 0..3 {
            min[k] = min[k].min(p[k]);
            max[k] = max[k].max(p[k]);
        }
    }
    let mut bin = Vec::with_capacity(nv * 24 + faces.len() * 12);
    for p in &positions {
        p.iter()
            .for_each(|c| bin.extend_from_slice(&c.to_le_bytes()));
    }
    for n in &normals {
        n.iter()
            .for_each(|c| bin.extend_from_slice(&c.to_le_bytes()));
    }
    for f in faces {
        f.iter()
            .for_each(|i| bin.extend_from_slice(&i.to_le_bytes()));
    }
    let (pos_len, idx_len) = (nv * 12, faces.len() * 12);
    let json = serde_json::json!({
        "asset": {"version": "2.0", "generator": "DeepHandMesh in Rust"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "hand"}],
        "meshes": [{"name": "hand", "primitives": [{
            "attributes": {"POSITION": 0, "NORMAL": 1},
            "indices": 2,
            "mode": 4
        }]}],
        "buffers": [{"byteLength": bin.len()}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": pos_len, "target": 34962},
            {"buffer": 0, "byteOffset": pos_len, "byteLength": pos_len, "target": 34962},
            {"buffer": 0, "byteOffset": 2 * pos_len, "byteLength": idx_len, "target": 34963}
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": nv, "type": "VEC3",
             "min": min, "max": max},
            {"bufferView": 1, "componentType": 5126, "count": nv, "type": "VEC3"},
            {"bufferView": 2, "componentType": 5125, "count": faces.len() * 3, "type": "SCALAR"}
        ]
    });
    let mut json = serde_json::to_vec(&json).expect("a JSON value serialises");
    while json.len() % 4 != 0 {
        json.push(b' ');
    }
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}

/// Writes [`glb_bytes`] atomically.
pub fn write_glb_mm(
    path: &Path,
    vertices: &[[f64; 3]],
    faces: &[[u32; 3]],
) -> Result<(), HandModelError> {
    write_atomic(path, &glb_bytes(vertices, faces)).map_err(|source| HandModelError::Io {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tetrahedron_in_glb_has_the_layout_of_the_format() {
        let v = [
            [0.0, 0.0, 0.0],
            [1000.0, 0.0, 0.0],
            [0.0, 1000.0, 0.0],
            [0.0, 0.0, 1000.0],
        ];
        let f = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
        let b = glb_bytes(&v, &f);
        assert_eq!(&b[..4], b"glTF");
        assert_eq!(u32::from_le_bytes(b[4..8].try_into().unwrap()), 2);
        assert_eq!(
            u32::from_le_bytes(b[8..12].try_into().unwrap()) as usize,
            b.len()
        );
        let jl = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
        assert_eq!(&b[16..20], b"JSON");
        let json: serde_json::Value = serde_json::from_slice(&b[20..20 + jl]).unwrap();
        assert_eq!(json["accessors"][0]["count"], 4);
        assert_eq!(json["accessors"][2]["count"], 12);
        // Metres: 1000 mm -> 1.
        assert_eq!(json["accessors"][0]["max"][0], 1.0);
        let bl = u32::from_le_bytes(b[20 + jl..24 + jl].try_into().unwrap()) as usize;
        assert_eq!(&b[24 + jl..28 + jl], b"BIN\0");
        assert_eq!(bl, 4 * 12 * 2 + 4 * 12);
        let bin = &b[28 + jl..];
        let x1 = f32::from_le_bytes(bin[12..16].try_into().unwrap());
        assert_eq!(x1, 1.0);
        // The last index is 3.
        let last = u32::from_le_bytes(bin[bl - 4..bl].try_into().unwrap());
        assert_eq!(last, 3);
    }
}

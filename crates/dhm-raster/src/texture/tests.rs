//! Texel maps, bilinear samples, unwrapping against a slow reference, and
//! the objective's vertex gradient against finite differences.

use burn::tensor::{Device, Tensor, TensorData};

use super::*;
use crate::camera::Intrinsics;
use dhm_skin::rng::SplitMix64 as Rng;

fn camera(campos: [f64; 3], target: [f64; 3], w: u32, h: u32) -> Camera {
    Camera::look_at(
        Intrinsics {
            fx: 60.0,
            fy: 61.0,
            cx: w as f64 / 2.0 - 0.3,
            cy: h as f64 / 2.0 + 0.2,
        },
        campos,
        target,
        [0.0, 1.0, 0.0],
        w,
        h,
    )
    .unwrap()
}

/// A smooth colour field over the image, different per channel.
fn smooth_image(w: u32, h: u32) -> ColorImage {
    let rgb = (0..h)
        .flat_map(|y| {
            (0..w).map(move |x| {
                let (x, y) = (x as f32, y as f32);
                [
                    0.5 + 0.4 * (0.21 * x + 0.05 * y).sin(),
                    0.5 + 0.4 * (0.13 * y - 0.07 * x).cos(),
                    0.5 + 0.3 * (0.11 * (x + y)).sin(),
                ]
            })
        })
        .collect();
    ColorImage {
        width: w,
        height: h,
        rgb,
    }
}

/// A `n x n` grid of quads in the plane `z = z0` spanning `[-a, a]^2`,
/// UVs from its position, with a gentle bump so that faces differ.
fn grid(
    n: usize,
    a: f32,
    z0: f32,
    bump: f32,
) -> (Vec<[f32; 3]>, Faces, Vec<[f32; 2]>, Vec<[u32; 3]>) {
    let mut verts = Vec::new();
    let mut uvs = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            let (s, t) = (i as f32 / n as f32, j as f32 / n as f32);
            let (x, y) = (-a + 2.0 * a * s, -a + 2.0 * a * t);
            let z = z0 - bump * (std::f32::consts::PI * s).sin() * (std::f32::consts::PI * t).sin();
            verts.push([x, y, z]);
            uvs.push([s, t]);
        }
    }
    let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
    let mut faces = Vec::new();
    for j in 0..n {
        for i in 0..n {
            // Wound so that the normal points to -z (towards a camera at -z).
            faces.push([id(i, j), id(i, j + 1), id(i + 1, j)]);
            faces.push([id(i + 1, j), id(i, j + 1), id(i + 1, j + 1)]);
        }
    }
    let nv = verts.len();
    (verts, Faces::new(faces.clone(), nv).unwrap(), uvs, faces)
}

#[test]
fn texel_map_golden_one_triangle() {
    // UV triangle (0,0), (1,0), (0,1) in a 4 x 4 texture: texel (x, y) has
    // its centre at u = (x + .5)/4, v = 1 - (y + .5)/4, inside iff x <= y.
    let map = TexelMap::new(&[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], &[[0, 1, 2]], 4).unwrap();
    assert_eq!(map.covered(), 10);
    for y in 0..4 {
        for x in 0..4 {
            let t = y * 4 + x;
            assert_eq!(map.face[t] == 0, x <= y, "texel ({x}, {y})");
        }
    }
    // Texel (0, 3): u = v = 1/8, barycentrics (1 - u - v, u, v).
    let b = map.bary[12];
    for (got, want) in b.iter().zip([0.75, 0.125, 0.125]) {
        assert!((got - want).abs() < 1e-6, "{b:?}");
    }
}

#[test]
fn texel_map_rejects_bad_input() {
    let e = TexelMap::new(&[[0.0, 0.0]], &[[0, 1, 0]], 4).unwrap_err();
    assert!(
        e.to_string()
            .contains("face 0 refers to texture coordinate 1"),
        "{e}"
    );
    assert!(TexelMap::new(&[[0.0, 0.0]], &[], 0).is_err());
}

#[test]
fn bilinear_golden_and_derivatives() {
    let img = ColorImage {
        width: 2,
        height: 2,
        rgb: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 1.0]],
    };
    let s = img.bilinear(0.25, 0.5).unwrap();
    assert_eq!(s.value, [0.25, 0.5, 0.125]);
    assert_eq!(s.d_du, [1.0, 0.0, 0.5]);
    assert_eq!(s.d_dv, [0.0, 1.0, 0.25]);
    assert!(img.bilinear(1.2, 0.5).is_none());
    assert!(img.bilinear(-0.1, 0.5).is_none());
}

/// The slow reference of one texel: its surface point from the UV layout
/// directly (inverting the grid's UVs), visibility by intersecting the
/// segment to the camera with every face, the colour by projection.
fn reference_texel(
    verts: &[[f32; 3]],
    faces: &Faces,
    uvs: &[[f32; 2]],
    face_uvs: &[[u32; 3]],
    size: u32,
    t: usize,
    view: ImageView,
    config: &UnwrapConfig,
) -> Option<[f64; 3]> {
    let s = size as f64;
    let (x, y) = ((t as u32 % size) as f64, (t as u32 / size) as f64);
    let uv = [(x + 0.5) / s, 1.0 - (y + 0.5) / s];
    // The face containing uv, by brute force (last one wins, as the map).
    let mut hit = None;
    for (f, tri) in face_uvs.iter().enumerate() {
        let p = tri.map(|k| uvs[k as usize].map(f64::from));
        let det =
            (p[1][0] - p[0][0]) * (p[2][1] - p[0][1]) - (p[2][0] - p[0][0]) * (p[1][1] - p[0][1]);
        let l1 = ((uv[0] - p[0][0]) * (p[2][1] - p[0][1])
            - (p[2][0] - p[0][0]) * (uv[1] - p[0][1]))
            / det;
        let l2 = ((p[1][0] - p[0][0]) * (uv[1] - p[0][1])
            - (uv[0] - p[0][0]) * (p[1][1] - p[0][1]))
            / det;
        let l0 = 1.0 - l1 - l2;
        if l0 >= -1e-12 && l1 >= -1e-12 && l2 >= -1e-12 {
            hit = Some((f, [l0, l1, l2]));
        }
    }
    let (f, l) = hit?;
    let tri = faces.indices()[f];
    let q = tri.map(|k| verts[k as usize].map(f64::from));
    let xw: [f64; 3] = std::array::from_fn(|d| (0..3).map(|k| l[k] * q[k][d]).sum());
    let cam = view.camera;
    // Facing.
    let e1: [f64; 3] = std::array::from_fn(|d| q[1][d] - q[0][d]);
    let e2: [f64; 3] = std::array::from_fn(|d| q[2][d] - q[0][d]);
    let n = [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ];
    // Facing is decided at the face's centroid.
    let centroid: [f64; 3] = std::array::from_fn(|d| (q[0][d] + q[1][d] + q[2][d]) / 3.0);
    let to_cam: [f64; 3] = std::array::from_fn(|d| cam.campos[d] - centroid[d]);
    let len = |a: [f64; 3]| (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    let cos = (n[0] * to_cam[0] + n[1] * to_cam[1] + n[2] * to_cam[2]) / (len(n) * len(to_cam));
    if cos < config.min_facing_cos {
        return None;
    }
    // Occlusion: any other face crossing the segment well before X.
    for (g, tri) in faces.indices().iter().enumerate() {
        if g == f {
            continue;
        }
        let p = tri.map(|k| verts[k as usize].map(f64::from));
        if let Some(dist) = segment_hits_triangle(xw, cam.campos, p)
            && dist > config.depth_tolerance_mm
        {
            return None;
        }
    }
    let (u, v, _) = cam.project(xw);
    view.image.bilinear(u, v).map(|b| b.value)
}

/// Distance from `a` along the segment `a -> b` where it crosses the
/// triangle, if it does (Möller-Trumbore).
fn segment_hits_triangle(a: [f64; 3], b: [f64; 3], p: [[f64; 3]; 3]) -> Option<f64> {
    let sub = |x: [f64; 3], y: [f64; 3]| [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
    let cross = |x: [f64; 3], y: [f64; 3]| {
        [
            x[1] * y[2] - x[2] * y[1],
            x[2] * y[0] - x[0] * y[2],
            x[0] * y[1] - x[1] * y[0],
        ]
    };
    let dot = |x: [f64; 3], y: [f64; 3]| x[0] * y[0] + x[1] * y[1] + x[2] * y[2];
    let d = sub(b, a);
    let (e1, e2) = (sub(p[1], p[0]), sub(p[2], p[0]));
    let h = cross(d, e2);
    let det = dot(e1, h);
    if det.abs() < 1e-12 {
        return None;
    }
    let s = sub(a, p[0]);
    let u = dot(s, h) / det;
    let q = cross(s, e1);
    let v = dot(d, q) / det;
    let t = dot(e2, q) / det;
    (u >= 0.0 && v >= 0.0 && u + v <= 1.0 && t > 0.0 && t < 1.0).then(|| t * dot(d, d).sqrt())
}

/// A back grid half hidden by a smaller front grid.
fn occluded_scene() -> (Vec<[f32; 3]>, Faces, Vec<[f32; 2]>, Vec<[u32; 3]>) {
    let (back, _, back_uv, back_f) = grid(6, 30.0, 200.0, 4.0);
    let (front, _, front_uv, front_f) = grid(3, 10.0, 170.0, 2.0);
    let nb = back.len() as u32;
    let verts: Vec<[f32; 3]> = back
        .iter()
        .copied()
        .chain(front.iter().map(|p| [p[0] + 8.0, p[1] - 5.0, p[2]]))
        .collect();
    // The front grid's UVs go to the upper half of the texture.
    let uvs: Vec<[f32; 2]> = back_uv
        .iter()
        .map(|&[u, v]| [u, 0.5 * v])
        .chain(front_uv.iter().map(|&[u, v]| [u, 0.5 + 0.5 * v]))
        .collect();
    let face_uvs: Vec<[u32; 3]> = back_f
        .iter()
        .copied()
        .chain(front_f.iter().map(|t| t.map(|k| k + nb)))
        .collect();
    let nv = verts.len();
    (
        verts,
        Faces::new(face_uvs.clone(), nv).unwrap(),
        uvs,
        face_uvs,
    )
}

#[test]
fn unwrapping_matches_the_slow_reference() {
    let (verts, faces, uvs, face_uvs) = occluded_scene();
    let size = 48;
    let map = TexelMap::new(&uvs, &face_uvs, size).unwrap();
    let config = UnwrapConfig::default();
    let (w, h) = (64, 56);
    let image = smooth_image(w, h);
    for campos in [[0.0, 0.0, 0.0], [25.0, -10.0, 20.0]] {
        let cam = camera(campos, [0.0, 0.0, 200.0], w, h);
        let view = ImageView {
            camera: &cam,
            image: &image,
        };
        let got = unwrap_texture(&verts, &faces, &map, view, &config);
        let frag = crate::rasterize(&verts, &faces, &cam, &config.raster);
        // Whether the pixels around a texel's projection hold a silhouette
        // or an occlusion edge (background, or a jump in depth).
        let near_an_edge = |t: usize| {
            let f = map.face[t];
            let x = surface_point(&verts, &faces, f, &map.bary[t]);
            let (u, v, z) = cam.project(x);
            let (i, j) = (u.round() as i64, v.round() as i64);
            (-1..=1).any(|dj| {
                (-1..=1).any(|di| {
                    let (a, b) = (i + di, j + dj);
                    if a < 0 || b < 0 || a >= w as i64 || b >= h as i64 {
                        return true;
                    }
                    let d = frag.depth[(b * w as i64 + a) as usize] as f64;
                    d == 0.0 || (d - z).abs() > 2.0 * config.depth_tolerance_mm
                })
            })
        };
        let (mut seen, mut differ) = (0, 0);
        for t in 0..(size * size) as usize {
            let want = reference_texel(&verts, &faces, &uvs, &face_uvs, size, t, view, &config);
            match want {
                Some(c) if got.visible[t] => {
                    seen += 1;
                    for ch in 0..3 {
                        assert!(
                            (got.rgb[t][ch] as f64 - c[ch]).abs() < 1e-4,
                            "texel {t}: {:?} vs {c:?}",
                            got.rgb[t]
                        );
                    }
                }
                None if !got.visible[t] => {}
                _ => {
                    // A z-buffer read at the nearest pixel and an exact ray
                    // test may disagree only at an edge of the view.
                    assert!(
                        near_an_edge(t),
                        "texel {t}: op {} reference {}",
                        got.visible[t],
                        want.is_some()
                    );
                    differ += 1;
                }
            }
        }
        let n = (size * size) as usize;
        assert!(seen > n / 4, "too few visible texels: {seen}");
        assert!(
            differ < n / 20,
            "visibility differs on {differ} of {n} texels"
        );
    }
}

#[test]
fn occluded_texels_are_not_seen() {
    // From straight ahead the front grid hides part of the back grid: the
    // back grid's texels (lower half) are not all seen, the front grid's
    // (upper half) are.
    let (verts, faces, uvs, face_uvs) = occluded_scene();
    let map = TexelMap::new(&uvs, &face_uvs, 32).unwrap();
    let cam = camera([0.0, 0.0, 0.0], [0.0, 0.0, 200.0], 64, 56);
    let image = smooth_image(64, 56);
    let t = unwrap_texture(
        &verts,
        &faces,
        &map,
        ImageView {
            camera: &cam,
            image: &image,
        },
        &UnwrapConfig::default(),
    );
    let half = (32 * 32 / 2) as usize;
    let count = |r: std::ops::Range<usize>| r.filter(|&k| t.visible[k]).count();
    let (front, back) = (count(0..half), count(half..2 * half));
    let covered_front = (0..half).filter(|&k| map.face[k] != NO_TEXEL_FACE).count();
    let covered_back = (half..2 * half)
        .filter(|&k| map.face[k] != NO_TEXEL_FACE)
        .count();
    assert!(
        front as f64 > 0.95 * covered_front as f64,
        "{front} of {covered_front}"
    );
    assert!(
        (back as f64) < 0.9 * covered_back as f64,
        "{back} of {covered_back}"
    );
}

/// `Σ_t r_t · T_t` over the visible texels (random fixed weights).
fn weighted_sum(
    r: &[[f64; 3]],
) -> impl Fn(usize, usize, &UnwrappedTexture) -> Option<(f64, Vec<[f64; 3]>)> + Sync + '_ {
    move |_, _, tex: &UnwrappedTexture| {
        let mut value = 0.0;
        let mut g = vec![[0.0; 3]; tex.rgb.len()];
        for t in 0..tex.rgb.len() {
            if tex.visible[t] {
                for c in 0..3 {
                    value += r[t][c] * tex.rgb[t][c] as f64;
                }
                g[t] = r[t];
            }
        }
        Some((value, g))
    }
}

#[test]
fn texel_jacobian_matches_f64_finite_differences() {
    // The per-texel chain (projection, bilinear sample) in f64: move the
    // surface point, keep the sample's pixel cell.
    let (w, h) = (64, 56);
    let image = smooth_image(w, h);
    let cam = camera([5.0, 3.0, -2.0], [0.0, 0.0, 200.0], w, h);
    let mut rng = Rng::new(3);
    let sample = |x: [f64; 3]| {
        let (u, v, _) = cam.project(x);
        image.bilinear(u, v).unwrap().value
    };
    let (verts, faces, uvs, face_uvs) = grid(1, 20.0, 200.0, 0.0);
    let map = TexelMap::new(&uvs, &face_uvs, 8).unwrap();
    let mut compared = 0;
    for _ in 0..20 {
        let x = [rng.uniform(-15.0, 15.0), rng.uniform(-15.0, 15.0), 200.0];
        // The analytic ∂T/∂X through unwrap_view's Jacobian: one texel whose
        // surface point is x (a one-face mesh placed so that it is).
        let shift = [x[0] - 0.0, x[1] - 0.0, 0.0];
        let moved: Vec<[f32; 3]> = verts
            .iter()
            .map(|p| [p[0] + shift[0] as f32, p[1] + shift[1] as f32, p[2]])
            .collect();
        let t = 4 * 8 + 4; // texel near the centre of the quad
        let xs = surface_point(&moved, &faces, map.face[t], &map.bary[t]);
        let zb: Vec<f32> = {
            let frag = crate::rasterize(&moved, &faces, &cam, &RasterConfig::default());
            frag.depth
        };
        let view = ImageView {
            camera: &cam,
            image: &image,
        };
        let cam_verts: Vec<[f64; 3]> = moved
            .iter()
            .map(|p| cam.camera_from_world(p.map(f64::from)))
            .collect();
        let (_, jac) = unwrap_view(
            &faces,
            &map,
            view,
            &zb,
            &cam_verts,
            &UnwrapConfig::default(),
            true,
        );
        let Some(j) = jac.iter().find(|j| j.texel as usize == t) else {
            continue;
        };
        let step = 1e-6;
        for d in 0..3 {
            let (mut xp, mut xm) = (xs, xs);
            xp[d] += step;
            xm[d] -= step;
            let (sp, sm) = (sample(xp), sample(xm));
            for c in 0..3 {
                let fd = (sp[c] - sm[c]) / (2.0 * step);
                assert!(
                    (fd - j.d_dx[c][d]).abs() < 1e-6 * (1.0 + fd.abs()),
                    "channel {c} coord {d}: fd {fd} vs {}",
                    j.d_dx[c][d]
                );
            }
        }
        compared += 1;
    }
    assert!(compared > 10, "only {compared} texels compared");
}

#[test]
fn objective_gradient_matches_finite_differences_of_the_vertices() {
    let (verts, faces, uvs, face_uvs) = grid(4, 20.0, 200.0, 5.0);
    let size = 32;
    let map = TexelMap::new(&uvs, &face_uvs, size).unwrap();
    let (w, h) = (64, 56);
    let image = smooth_image(w, h);
    let cams = [
        camera([0.0, 0.0, 0.0], [0.0, 0.0, 200.0], w, h),
        camera([30.0, 10.0, 10.0], [0.0, 0.0, 200.0], w, h),
    ];
    let views: Vec<Vec<ImageView>> = vec![
        cams.iter()
            .map(|c| ImageView {
                camera: c,
                image: &image,
            })
            .collect(),
    ];
    let mut rng = Rng::new(9);
    let r: Vec<[f64; 3]> = (0..(size * size) as usize)
        .map(|_| {
            [
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
            ]
        })
        .collect();
    let objective = weighted_sum(&r);
    let config = UnwrapConfig::default();
    let (_, _, grad) =
        texture_objective_host(&verts, &faces, &map, &views, &config, &objective, true);
    let visible = |v: &[[f32; 3]]| -> Vec<Vec<bool>> {
        cams.iter()
            .map(|c| {
                unwrap_texture(
                    v,
                    &faces,
                    &map,
                    ImageView {
                        camera: c,
                        image: &image,
                    },
                    &config,
                )
                .visible
            })
            .collect()
    };
    let base = visible(&verts);
    let mut compared = 0;
    for vi in 0..verts.len() {
        for d in 0..3 {
            // f32 vertices: a step of 1e-2 mm, visibility held as in the
            // op (skip steps that change it).
            let hstep = 1e-2f32;
            let (mut vp, mut vm) = (verts.clone(), verts.clone());
            vp[vi][d] += hstep;
            vm[vi][d] -= hstep;
            if visible(&vp) != base || visible(&vm) != base {
                continue;
            }
            let step = vp[vi][d] as f64 - vm[vi][d] as f64;
            let fp =
                texture_objective_host(&vp, &faces, &map, &views, &config, &objective, false).0;
            let fm =
                texture_objective_host(&vm, &faces, &map, &views, &config, &objective, false).0;
            let fd = (fp - fm) / step;
            let g = grad[vi][d];
            assert!(
                (fd - g).abs() < 2e-2 + 2e-2 * g.abs(),
                "vertex {vi} coord {d}: fd {fd} vs analytic {g}"
            );
            if g.abs() > 0.05 {
                compared += 1;
            }
        }
    }
    assert!(compared > 20, "too few non-trivial comparisons: {compared}");
}

#[test]
fn burn_op_value_and_gradient_equal_the_host_pass() {
    let (verts, faces, uvs, face_uvs) = grid(4, 20.0, 200.0, 5.0);
    let map = TexelMap::new(&uvs, &face_uvs, 32).unwrap();
    let image = smooth_image(64, 56);
    let cam = camera([0.0, 0.0, 0.0], [0.0, 0.0, 200.0], 64, 56);
    let views = vec![
        vec![ImageView {
            camera: &cam,
            image: &image,
        }];
        2
    ];
    let moved: Vec<[f32; 3]> = verts
        .iter()
        .map(|p| [p[0] + 1.5, p[1] - 0.5, p[2]])
        .collect();
    let both: Vec<[f32; 3]> = verts.iter().chain(&moved).copied().collect();
    let mut rng = Rng::new(4);
    let r: Vec<[f64; 3]> = (0..32 * 32)
        .map(|_| {
            [
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
            ]
        })
        .collect();
    let objective = weighted_sum(&r);
    let config = UnwrapConfig::default();
    let (value, counted, grad) =
        texture_objective_host(&both, &faces, &map, &views, &config, &objective, true);
    let device = Device::flex().autodiff();
    let flat: Vec<f32> = both.iter().flatten().copied().collect();
    let x =
        Tensor::<3>::from_data(TensorData::new(flat, [2, verts.len(), 3]), &device).require_grad();
    let out = unwrap_texture_objective(x.clone(), &faces, &map, &views, &config, &objective);
    assert_eq!(out.counted, counted);
    assert_eq!(out.value, value);
    let got: Vec<f32> = out
        .sum
        .clone()
        .into_data()
        .try_into_vec_as::<f32>()
        .unwrap();
    assert!((got[0] as f64 - value).abs() <= 1e-5 * value.abs().max(1.0));
    let grads = out.sum.backward();
    let g: Vec<f32> = x
        .grad(&grads)
        .unwrap()
        .into_data()
        .try_into_vec_as::<f32>()
        .unwrap();
    for (a, b) in g.iter().zip(grad.iter().flatten()) {
        assert!(
            (*a as f64 - b).abs() <= 1e-6 * (1.0 + b.abs()),
            "{a} vs {b}"
        );
    }
}

#[test]
fn uv_texture_sample_golden() {
    // 2 x 2 texture: texel centres at u, v in {0.25, 0.75}; row 0 at v = 1.
    let t = crate::UvTexture {
        uvs: Vec::new(),
        face_uvs: Vec::new(),
        image: ColorImage {
            width: 2,
            height: 2,
            rgb: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 1.0]],
        },
    };
    assert_eq!(t.sample([0.25, 0.75]), [0.0; 3]);
    assert_eq!(t.sample([0.75, 0.25]), [1.0; 3]);
    assert_eq!(t.sample([0.5, 0.75]), [0.5, 0.0, 0.0]);
    // Clamped past the border.
    assert_eq!(t.sample([-1.0, 2.0]), [0.0; 3]);
}

#[test]
fn a_textured_render_unwraps_back_to_its_texture() {
    // Shade the grid with a smooth texture and no lighting term (ambient 1),
    // then unwrap the image: every seen texel is the texture, up to 8-bit
    // rounding and the image's resampling.
    let (verts, faces, uvs, face_uvs) = grid(8, 20.0, 200.0, 3.0);
    let size = 64u32;
    let texture = ColorImage {
        width: size,
        height: size,
        rgb: (0..size * size)
            .map(|t| {
                let (x, y) = ((t % size) as f32, (t / size) as f32);
                [
                    0.5 + 0.3 * (0.15 * x).sin(),
                    0.5 + 0.3 * (0.1 * y).cos(),
                    0.4,
                ]
            })
            .collect(),
    };
    let uv_texture = std::sync::Arc::new(crate::UvTexture {
        uvs: uvs.clone(),
        face_uvs: face_uvs.clone(),
        image: texture.clone(),
    });
    let (w, h) = (160, 150);
    let cam = Camera::look_at(
        Intrinsics {
            fx: 400.0,
            fy: 400.0,
            cx: 80.0,
            cy: 75.0,
        },
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 200.0],
        [0.0, 1.0, 0.0],
        w,
        h,
    )
    .unwrap();
    let frag = crate::rasterize(&verts, &faces, &cam, &RasterConfig::default());
    let shaded = crate::shade(
        &verts,
        &faces,
        &cam,
        &frag,
        &crate::ShadeConfig {
            albedo: crate::Albedo::Texture(uv_texture),
            ambient: 1.0,
            ..Default::default()
        },
        None,
    )
    .unwrap();
    let image = ColorImage::from_rgb8(&shaded);
    let map = TexelMap::new(&uvs, &face_uvs, size).unwrap();
    let got = unwrap_texture(
        &verts,
        &faces,
        &map,
        ImageView {
            camera: &cam,
            image: &image,
        },
        &UnwrapConfig::default(),
    );
    let seen: Vec<usize> = (0..got.visible.len()).filter(|&t| got.visible[t]).collect();
    assert!(
        seen.len() as f64 > 0.8 * map.covered() as f64,
        "{} of {}",
        seen.len(),
        map.covered()
    );
    let (got, texture) = (&got, &texture);
    let worst = seen
        .iter()
        .flat_map(|&t| (0..3).map(move |c| (got.rgb[t][c], texture.rgb[t][c])))
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 0.03, "largest texel difference {worst}");
}

#[test]
fn mean_texture_and_texel_spread_golden() {
    let tex = |rgb: [[f32; 3]; 4], visible: [bool; 4]| UnwrappedTexture {
        size: 2,
        rgb: rgb.to_vec(),
        visible: visible.to_vec(),
    };
    let a = tex(
        [[0.2; 3], [0.4; 3], [0.0; 3], [1.0, 0.0, 0.5]],
        [true, true, false, true],
    );
    let b = tex(
        [[0.4; 3], [0.0; 3], [0.0; 3], [1.0, 0.0, 0.5]],
        [true, false, false, true],
    );
    let m = mean_texture(&[a.clone(), b.clone()]);
    assert_eq!(m.visible, vec![true, true, false, true]);
    assert!((m.rgb[0][0] - 0.3).abs() < 1e-7);
    assert_eq!(m.rgb[1], [0.4; 3]);
    let s = texel_spread(&[a, b], 2);
    // Texel 0: values 0.2 and 0.4 in every channel, deviation 0.1; texel 1
    // seen once (fewer than 2); texel 3 the same in both.
    assert!((s[0].unwrap() - 0.1).abs() < 1e-7, "{s:?}");
    assert_eq!(s[1], None);
    assert_eq!(s[2], None);
    assert!(s[3].unwrap().abs() < 1e-12);
}

#[test]
fn a_coarser_visibility_buffer_sees_nearly_the_same_texels() {
    let (verts, faces, uvs, face_uvs) = occluded_scene();
    let map = TexelMap::new(&uvs, &face_uvs, 48).unwrap();
    let image = smooth_image(128, 112);
    let cam = camera([25.0, -10.0, 20.0], [0.0, 0.0, 200.0], 128, 112);
    let view = ImageView {
        camera: &cam,
        image: &image,
    };
    let fine = unwrap_texture(&verts, &faces, &map, view, &UnwrapConfig::default());
    let coarse = unwrap_texture(
        &verts,
        &faces,
        &map,
        view,
        &UnwrapConfig {
            visibility_scale: 2,
            depth_tolerance_mm: 2.0,
            ..UnwrapConfig::default()
        },
    );
    let seen = fine.visible.iter().filter(|&&v| v).count();
    let both = (0..fine.visible.len())
        .filter(|&t| fine.visible[t] && coarse.visible[t])
        .count();
    let either = (0..fine.visible.len())
        .filter(|&t| fine.visible[t] || coarse.visible[t])
        .count();
    assert!(seen > 300, "{seen}");
    // The coarse buffer loses a band along silhouettes and occlusion edges
    // (one coarse pixel: two fine ones, ~12 % of this small scene's
    // texels) and adds almost nothing.
    let coarse_seen = coarse.visible.iter().filter(|&&v| v).count();
    assert!(both as f64 >= 0.85 * either as f64, "{both} of {either}");
    assert!(
        coarse_seen - both <= seen / 50,
        "coarse-only texels: {}",
        coarse_seen - both
    );
    // Where both see a texel they sample the same image point.
    for t in 0..fine.visible.len() {
        if fine.visible[t] && coarse.visible[t] {
            assert_eq!(fine.rgb[t], coarse.rgb[t]);
        }
    }
}

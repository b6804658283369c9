//! Cross-module tests: golden values, exact geometry, fast vs naive,
//! finite differences, the Burn op's gradients, a fitting run, shading.

use burn::tensor::{Device, Tensor, TensorData};

use crate::grad::{cross3, dot3, sub3};
use crate::primitives::icosphere;
use crate::raster::rasterize_naive;
use crate::*;
use dhm_skin::rng::SplitMix64 as Rng;

fn identity_camera(f: f64, c: f64, w: u32, h: u32) -> Camera {
    Camera {
        intrinsics: Intrinsics {
            fx: f,
            fy: f,
            cx: c,
            cy: c,
        },
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        campos: [0.0; 3],
        image_affine: None,
        width: w,
        height: h,
    }
}

fn look_at(campos: [f64; 3], target: [f64; 3], f: f64, w: u32, h: u32) -> Camera {
    Camera::look_at(
        Intrinsics {
            fx: f,
            fy: f * 1.02,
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

fn sphere_mesh(subdiv: u32, radius: f32, center: [f32; 3]) -> (Vec<[f32; 3]>, Faces) {
    let (v, f) = icosphere(subdiv);
    let v: Vec<[f32; 3]> = v
        .iter()
        .map(|p| [0, 1, 2].map(|d| p[d] * radius + center[d]))
        .collect();
    let n = v.len();
    (v, Faces::new(f, n).unwrap())
}

fn f64v(p: [f32; 3]) -> [f64; 3] {
    p.map(|x| x as f64)
}

/// Ray-plane depth of pixel `(i, j)` against the plane of a world triangle.
fn plane_depth(cam: &Camera, tri: [[f64; 3]; 3], i: u32, j: u32) -> f64 {
    let p = tri.map(|x| cam.camera_from_world(x));
    let n = cross3(sub3(p[1], p[0]), sub3(p[2], p[0]));
    dot3(n, p[0]) / dot3(n, cam.pixel_ray(i, j))
}

#[test]
fn golden_one_triangle_4x4() {
    // fx = fy = 10, c = 0: u = 10 x / z. The vertices project to (0,0),
    // (0,3), (3,0) with depths 10, 20, 40; screen barycentrics
    // l1 = v/3, l2 = u/3, so 1/D = l0/10 + l1/20 + l2/40 = (12 - 3u - 2v)/120.
    let cam = identity_camera(10.0, 0.0, 4, 4);
    let verts = vec![[0.0, 0.0, 10.0], [0.0, 6.0, 20.0], [12.0, 0.0, 40.0]];
    let faces = Faces::new(vec![[0, 1, 2]], 3).unwrap();
    let frag = rasterize(&verts, &faces, &cam, &RasterConfig::default());
    #[rustfmt::skip]
    let expected: [f64; 16] = [
        120.0 / 12.0, 120.0 / 9.0, 120.0 / 6.0, 120.0 / 3.0,
        120.0 / 10.0, 120.0 / 7.0, 120.0 / 4.0, 0.0,
        120.0 / 8.0,  120.0 / 5.0, 0.0,         0.0,
        120.0 / 6.0,  0.0,         0.0,         0.0,
    ];
    for p in 0..16 {
        // Tolerance: f32 rounding of the depth, 1e-5 mm at <= 40 mm.
        assert!(
            (frag.depth[p] as f64 - expected[p]).abs() < 1e-5,
            "pixel {p}: {} vs {}",
            frag.depth[p],
            expected[p]
        );
        assert_eq!(frag.face[p], if expected[p] > 0.0 { 0 } else { NO_FACE });
    }
    // Pixel (1, 1): l = 1/3 each, D = 120/7, w_k = l_k D / z_k = 4/7, 2/7, 1/7.
    let w = frag.bary[5];
    for (k, want) in [4.0 / 7.0, 2.0 / 7.0, 1.0 / 7.0].into_iter().enumerate() {
        assert!((w[k] as f64 - want).abs() < 1e-6, "bary {k}: {w:?}");
    }
}

#[test]
fn culling_back_facing_triangle() {
    let cam = identity_camera(10.0, 0.0, 4, 4);
    // Clockwise on screen (normal +z, away from the camera): a back face.
    let verts = vec![[0.0, 0.0, 10.0], [12.0, 0.0, 40.0], [0.0, 6.0, 20.0]];
    let faces = Faces::new(vec![[0, 1, 2]], 3).unwrap();
    let back = rasterize(&verts, &faces, &cam, &RasterConfig::default());
    assert!(back.face.iter().all(|&f| f == NO_FACE));
    assert!(back.depth.iter().all(|&d| d == 0.0));
    let none = RasterConfig {
        cull: CullMode::None,
        ..RasterConfig::default()
    };
    let shown = rasterize(&verts, &faces, &cam, &none);
    assert_eq!(shown.face.iter().filter(|&&f| f == 0).count(), 10);
    // Same depths as the front-facing golden triangle (pixel (1,1) = 120/7).
    assert!((shown.depth[5] as f64 - 120.0 / 7.0).abs() < 1e-5);
    let front = RasterConfig {
        cull: CullMode::Front,
        ..RasterConfig::default()
    };
    assert_eq!(rasterize(&verts, &faces, &cam, &front), shown);
}

#[test]
fn closed_sphere_culling_modes() {
    let (v, faces) = sphere_mesh(3, 40.0, [0.0, 0.0, 0.0]);
    let cam = look_at([30.0, 20.0, -300.0], [0.0; 3], 150.0, 48, 40);
    let back = rasterize(&v, &faces, &cam, &RasterConfig::default());
    let none = rasterize(
        &v,
        &faces,
        &cam,
        &RasterConfig {
            cull: CullMode::None,
            ..Default::default()
        },
    );
    let inside = rasterize(
        &v,
        &faces,
        &cam,
        &RasterConfig {
            cull: CullMode::Front,
            ..Default::default()
        },
    );
    let covered = back.face.iter().filter(|&&f| f != NO_FACE).count();
    assert!(covered > 200, "sphere should cover many pixels: {covered}");
    for p in 0..back.face.len() {
        if back.face[p] != NO_FACE {
            // Front faces are the nearest: no-culling gives the same hit.
            assert_eq!(none.face[p], back.face[p], "pixel {p}");
            // The inside (front culled) is farther.
            assert!(inside.depth[p] > back.depth[p]);
        }
    }
}

#[test]
fn tilted_plane_matches_exact_ray_intersection() {
    let cam = look_at([40.0, -30.0, -500.0], [5.0, 3.0, 0.0], 220.0, 64, 48).with_crop(
        crop_affine(32.0, 24.0, 40.0, 30.0, 80, 60),
        80,
        60,
    );
    // A quad tilted about two axes, ~300 mm wide, facing the camera.
    let c = [0.0f64, 0.0, 0.0];
    let (a, b) = ([150.0, 20.0, 60.0], [-25.0, 140.0, 45.0]);
    let corner = |s: f64, t: f64| [0, 1, 2].map(|d| (c[d] + s * a[d] + t * b[d]) as f32);
    let verts = vec![
        corner(-1.0, -1.0),
        corner(1.0, -1.0),
        corner(1.0, 1.0),
        corner(-1.0, 1.0),
    ];
    // Orientation: normal a x b has -z component... pick the facing one.
    let n = cross3(a, b);
    let facing = dot3(n, sub3(c, cam.campos)) < 0.0;
    let tris = if facing {
        vec![[0, 1, 2], [0, 2, 3]]
    } else {
        vec![[0, 2, 1], [0, 3, 2]]
    };
    let faces = Faces::new(tris.clone(), 4).unwrap();
    let frag = rasterize(&verts, &faces, &cam, &RasterConfig::default());
    let mut checked = 0;
    for j in 0..cam.height {
        for i in 0..cam.width {
            let p = (j * cam.width + i) as usize;
            if frag.face[p] == NO_FACE {
                continue;
            }
            let tri = tris[frag.face[p] as usize].map(|k| f64v(verts[k as usize]));
            let exact = plane_depth(&cam, tri, i, j);
            // Tolerance: 2e-6 relative (f32 storage of a ~500 mm depth is 3e-5 mm).
            assert!(
                (frag.depth[p] as f64 - exact).abs() < 2e-6 * exact,
                "pixel ({i},{j}): {} vs {exact}",
                frag.depth[p]
            );
            checked += 1;
        }
    }
    assert!(
        checked > 1000,
        "plane should fill most of the crop: {checked}"
    );
}

#[test]
fn sphere_depth_matches_plane_of_hit_and_true_sphere() {
    let radius = 50.0f64;
    let center = [3.0f32, -4.0, 10.0];
    let (v, faces) = sphere_mesh(4, radius as f32, center);
    let cam = look_at([60.0, 40.0, -400.0], [0.0; 3], 300.0, 96, 80);
    let frag = rasterize(&v, &faces, &cam, &RasterConfig::default());
    // Tessellation error bound: max distance from a face plane to the sphere.
    let mut sag = 0.0f64;
    for tri in faces.indices() {
        let p = tri.map(|k| f64v(v[k as usize]));
        let n = cross3(sub3(p[1], p[0]), sub3(p[2], p[0]));
        let nn = dot3(n, n).sqrt();
        let d_plane = dot3(n, sub3(p[0], f64v(center))) / nn;
        sag = sag.max(radius - d_plane);
    }
    let c_cam = cam.camera_from_world(f64v(center));
    let (w, h) = (cam.width, cam.height);
    let mut checked = 0;
    for j in 1..h - 1 {
        for i in 1..w - 1 {
            let p = (j * w + i) as usize;
            if frag.face[p] == NO_FACE {
                continue;
            }
            let tri = faces.indices()[frag.face[p] as usize].map(|k| f64v(v[k as usize]));
            let d = frag.depth[p] as f64;
            let exact_plane = plane_depth(&cam, tri, i, j);
            // Tolerance 2e-6 relative: f32 depth storage.
            assert!((d - exact_plane).abs() < 2e-6 * exact_plane, "({i},{j})");
            // True sphere: |t r - c|^2 = R^2, nearest root.
            let r = cam.pixel_ray(i, j);
            let (qa, qb) = (dot3(r, r), -2.0 * dot3(r, c_cam));
            let qc = dot3(c_cam, c_cam) - radius * radius;
            let disc = qb * qb - 4.0 * qa * qc;
            if disc <= 0.0 {
                continue;
            }
            let t = (-qb - disc.sqrt()) / (2.0 * qa);
            let hit = r.map(|x| x * t);
            let normal = sub3(hit, c_cam).map(|x| x / radius);
            let cos = -dot3(normal, r) / dot3(r, r).sqrt();
            if cos < 0.5 {
                continue; // near the silhouette the along-ray error is unbounded
            }
            // The inscribed mesh is behind the true sphere by at most sag / cos
            // (plus 1e-4 mm for f32 rounding).
            assert!(
                d >= t - 1e-4,
                "({i},{j}) mesh in front of sphere: {d} < {t}"
            );
            assert!(
                d - t <= sag / cos + 1e-4,
                "({i},{j}): {d} vs {t}, sag {sag}"
            );
            checked += 1;
        }
    }
    assert!(checked > 1000, "{checked}");
}

fn random_soup(rng: &mut Rng, n: usize, cam: &Camera) -> (Vec<[f32; 3]>, Faces) {
    let mut verts = Vec::new();
    let mut tris = Vec::new();
    for t in 0..n {
        // Triangle centre inside the view frustum, sizes from tiny to large.
        let z = rng.uniform(100.0, 400.0);
        let cu = rng.uniform(-0.2, 1.2) * cam.width as f64;
        let cv = rng.uniform(-0.2, 1.2) * cam.height as f64;
        let size = if t % 5 == 0 { 60.0 } else { 6.0 };
        let k = &cam.intrinsics;
        let centre = [(cu - k.cx) / k.fx * z, (cv - k.cy) / k.fy * z, z];
        for _ in 0..3 {
            let off = [0, 1, 2].map(|_| rng.uniform(-size, size));
            let pc = [0, 1, 2].map(|d| centre[d] + off[d]);
            // Camera is identity-rotated at campos; world = camera + campos.
            verts.push([0, 1, 2].map(|d| (pc[d] + cam.campos[d]) as f32));
        }
        let b = (3 * t) as u32;
        tris.push([b, b + 1, b + 2]);
    }
    let nv = verts.len();
    (verts, Faces::new(tris, nv).unwrap())
}

#[test]
fn fast_matches_naive_on_random_soups() {
    let mut rng = Rng::new(7);
    for seed in 0..6 {
        let mut cam = identity_camera(60.0, 20.0, 41, 37);
        cam.campos = [10.0, -5.0, 2.0];
        if seed % 2 == 1 {
            cam = cam.with_crop(crop_affine(20.0, 18.0, 30.0, 28.0, 45, 40), 45, 40);
        }
        let (v, faces) = random_soup(&mut rng, 400, &cam);
        for cull in [CullMode::Back, CullMode::None, CullMode::Front] {
            let config = RasterConfig {
                cull,
                ..Default::default()
            };
            let fast = rasterize(&v, &faces, &cam, &config);
            let (face, depth) = rasterize_naive(&v, &faces, &cam, &config);
            assert_eq!(fast.face, face, "seed {seed} {cull:?}: face ids");
            assert_eq!(fast.depth, depth, "seed {seed} {cull:?}: depth");
            let covered = face.iter().filter(|&&f| f != NO_FACE).count();
            assert!(covered > face.len() / 4, "soup should overlap a lot");
        }
    }
}

/// Two views of a randomly bumped sphere, for gradient tests.
fn bumpy_scene(rng: &mut Rng) -> (Vec<[f32; 3]>, Faces, Vec<Camera>) {
    let (mut v, faces) = sphere_mesh(2, 40.0, [2.0, -1.0, 5.0]);
    for p in v.iter_mut() {
        for x in p.iter_mut() {
            *x += rng.uniform(-3.0, 3.0) as f32;
        }
    }
    let cams = vec![
        look_at([20.0, 10.0, -250.0], [0.0; 3], 90.0, 32, 30),
        look_at([-240.0, -30.0, 60.0], [0.0; 3], 100.0, 32, 30),
    ];
    (v, faces, cams)
}

#[test]
fn analytic_gradient_matches_central_differences() {
    let mut rng = Rng::new(11);
    let (v, faces, cams) = bumpy_scene(&mut rng);
    let config = RasterConfig::default();
    let npix = 32 * 30;
    let r: Vec<f64> = (0..2 * npix).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let base: Vec<Fragments> = cams
        .iter()
        .map(|c| rasterize(&v, &faces, c, &config))
        .collect();
    let mut compared = 0;
    for vi in (0..v.len()).step_by(7) {
        for d in 0..3 {
            let h = 0.02f32;
            let (mut vp, mut vm) = (v.clone(), v.clone());
            vp[vi][d] += h;
            vm[vi][d] -= h;
            let step = vp[vi][d] as f64 - vm[vi][d] as f64; // actually stored difference
            let mut fd = 0.0f64;
            let mut analytic = 0.0f64;
            for (c, cam) in cams.iter().enumerate() {
                let fp = rasterize(&vp, &faces, cam, &config);
                let fm = rasterize(&vm, &faces, cam, &config);
                for p in 0..npix {
                    let f0 = base[c].face[p];
                    if f0 == NO_FACE || fp.face[p] != f0 || fm.face[p] != f0 {
                        continue; // visibility changes: no derivative there
                    }
                    let rp = r[c * npix + p];
                    fd += rp * (fp.depth[p] as f64 - fm.depth[p] as f64) / step;
                    let (f, jac) = depth_vertex_jacobian(&v, &faces, cam, &base[c], p).unwrap();
                    let tri = faces.indices()[f as usize];
                    for k in 0..3 {
                        if tri[k] as usize == vi {
                            analytic += rp * jac[k][d];
                        }
                    }
                }
            }
            // Tolerance: f32 depth rounding (3e-5 mm / 0.04 mm step per pixel)
            // plus O(h^2): 2e-3 absolute + 1% relative.
            assert!(
                (fd - analytic).abs() < 2e-3 + 1e-2 * analytic.abs(),
                "vertex {vi} coord {d}: fd {fd} vs analytic {analytic}"
            );
            if analytic.abs() > 1e-2 {
                compared += 1;
            }
        }
    }
    assert!(compared > 20, "too few non-trivial comparisons: {compared}");
}

fn to_tensor(verts: &[[f32; 3]], batch: usize, device: &Device) -> Tensor<3> {
    let flat: Vec<f32> = verts.iter().flatten().copied().collect();
    let nv = verts.len() / batch;
    Tensor::<3>::from_data(TensorData::new(flat, [batch, nv, 3]), device)
}

#[test]
fn burn_op_forward_and_gradient_equal_host_analytic() {
    let mut rng = Rng::new(5);
    let (v0, faces, cams) = bumpy_scene(&mut rng);
    // Batch 2: the second mesh shifted and with its own cameras order.
    let v1: Vec<[f32; 3]> = v0
        .iter()
        .map(|p| [p[0] + 4.0, p[1] - 3.0, p[2] + 2.0])
        .collect();
    let verts: Vec<[f32; 3]> = v0.iter().chain(v1.iter()).copied().collect();
    let cameras = vec![cams.clone(), vec![cams[1].clone(), cams[0].clone()]];
    let config = RasterConfig::default();
    let device = Device::flex().autodiff();
    let x = to_tensor(&verts, 2, &device).require_grad();
    let out = render_depth(x.clone(), &faces, &cameras, &config);
    assert_eq!(out.dims(), [2, 2, 30, 32]);
    let frags = rasterize_batch(&verts, &faces, &cameras, &config);
    let host_depth: Vec<f32> = frags.iter().flat_map(|f| f.depth.iter().copied()).collect();
    let out_host: Vec<f32> = out.clone().into_data().try_into_vec_as::<f32>().unwrap();
    assert_eq!(
        out_host, host_depth,
        "forward must equal the host depth exactly"
    );

    let r: Vec<f32> = (0..host_depth.len())
        .map(|_| rng.uniform(-1.0, 1.0) as f32)
        .collect();
    let r_t = Tensor::<4>::from_data(TensorData::new(r.clone(), [2, 2, 30, 32]), &device);
    let grads = (out * r_t).sum().backward();
    let g = x.grad(&grads).expect("verts gradient");
    let g: Vec<f32> = g.into_data().try_into_vec_as::<f32>().unwrap();
    let want = depth_vjp(&verts, &faces, &cameras, &frags, &r);
    let scale = want.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(scale > 0.1, "non-trivial gradient expected");
    for (i, w) in want.iter().enumerate() {
        for d in 0..3 {
            // Tolerance: f32 accumulation, 1e-5 of the largest entry.
            let got = g[i * 3 + d] as f64;
            assert!(
                (got - w[d]).abs() < 1e-5 * scale + 1e-6,
                "v{i}.{d}: {got} vs {}",
                w[d]
            );
        }
    }
}

/// Past the 32,768-index chunk size in every gather and in the scatter:
/// both chunkings of `render_depth` against the host vector-Jacobian product.
#[test]
fn burn_op_chunked_and_whole_indexing_agree_with_host() {
    let (unit, f) = icosphere(4);
    let faces = Faces::new(f, unit.len()).unwrap();
    let batch = 4;
    let verts: Vec<[f32; 3]> = (0..batch)
        .flat_map(|b| {
            unit.iter()
                .map(move |p| [p[0] * 50.0 + b as f32, p[1] * 45.0, p[2] * 40.0 - b as f32])
        })
        .collect();
    let cams = vec![
        look_at([0.0, 20.0, -260.0], [0.0; 3], 300.0, 160, 150),
        look_at([250.0, -10.0, 40.0], [0.0; 3], 300.0, 160, 150),
    ];
    let cameras = vec![cams; batch];
    let frags = rasterize_batch(&verts, &faces, &cameras, &RasterConfig::default());
    let covered: usize = frags
        .iter()
        .map(|f| f.face.iter().filter(|&&x| x != NO_FACE).count())
        .sum();
    assert!(
        covered > 40_000,
        "covered {covered}: more than one scatter chunk"
    );
    assert!(
        batch * faces.len() * 3 > 40_000,
        "more than one gather chunk"
    );
    let n = frags.len() * 160 * 150;
    let mut rng = Rng::new(9);
    let r: Vec<f32> = (0..n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
    let want = depth_vjp(&verts, &faces, &cameras, &frags, &r);
    let scale = want.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
    let device = Device::flex().autodiff();
    let r_t = Tensor::<4>::from_data(TensorData::new(r, [batch, 2, 150, 160]), &device);
    for chunking in [IndexChunking::Chunked, IndexChunking::Whole] {
        let config = RasterConfig {
            index_chunking: chunking,
            ..RasterConfig::default()
        };
        let x = to_tensor(&verts, batch, &device).require_grad();
        let out = render_depth(x.clone(), &faces, &cameras, &config);
        let depth: Vec<f32> = out.clone().into_data().try_into_vec_as::<f32>().unwrap();
        let host: Vec<f32> = frags.iter().flat_map(|f| f.depth.iter().copied()).collect();
        assert_eq!(depth, host, "{chunking:?}: forward equals the host depth");
        let g: Vec<f32> = x
            .grad(&(out * r_t.clone()).sum().backward())
            .unwrap()
            .into_data()
            .try_into_vec_as::<f32>()
            .unwrap();
        for (i, w) in want.iter().enumerate() {
            for d in 0..3 {
                // Tolerance: f32 accumulation, 1e-5 of the largest entry.
                let got = g[i * 3 + d] as f64;
                assert!(
                    (got - w[d]).abs() < 1e-5 * scale + 1e-6,
                    "{chunking:?}: v{i}.{d}: {got} vs {}",
                    w[d]
                );
            }
        }
    }
}

#[test]
fn burn_op_without_autodiff_and_empty_views() {
    let (v, faces) = sphere_mesh(2, 30.0, [0.0, 0.0, 0.0]);
    let cam = look_at([0.0, 0.0, -200.0], [0.0; 3], 60.0, 16, 12);
    let device = Device::flex();
    let out = render_depth(
        to_tensor(&v, 1, &device),
        &faces,
        &[vec![cam.clone()]],
        &RasterConfig::default(),
    );
    let host = rasterize(&v, &faces, &cam, &RasterConfig::default());
    assert_eq!(
        out.into_data().try_into_vec_as::<f32>().unwrap(),
        host.depth
    );
    // Mesh behind the camera: nothing covered, gradient exactly zero.
    let ad = Device::flex().autodiff();
    let behind: Vec<[f32; 3]> = v.iter().map(|p| [p[0], p[1], p[2] - 400.0]).collect();
    let x = to_tensor(&behind, 1, &ad).require_grad();
    let out = render_depth(x.clone(), &faces, &[vec![cam]], &RasterConfig::default());
    let grads = out.sum().backward();
    let g: Vec<f32> = x
        .grad(&grads)
        .unwrap()
        .into_data()
        .try_into_vec_as::<f32>()
        .unwrap();
    assert!(g.iter().all(|&x| x == 0.0));
}

/// How the fitting loss is formed from the rendered depth.
#[derive(Clone, Copy, Debug)]
enum FitPath {
    /// `render_depth` then tensor ops.
    Tensor,
    /// `render_depth_pixel_objective` with the same per-pixel term.
    PixelObjective,
}

fn fit_sphere(path: FitPath) {
    let (unit, f) = icosphere(3);
    let faces = Faces::new(f, unit.len()).unwrap();
    let n = unit.len();
    let cams = vec![vec![
        look_at([0.0, 0.0, -300.0], [0.0; 3], 110.0, 64, 64),
        look_at([-300.0, 0.0, 30.0], [0.0; 3], 110.0, 64, 64),
        look_at([20.0, 300.0, -40.0], [0.0; 3], 110.0, 64, 64),
    ]];
    let config = RasterConfig::default();
    let target_c = [6.0f32, -4.0, 5.0];
    let target_r = 40.0f32;
    let target_v: Vec<[f32; 3]> = unit
        .iter()
        .map(|p| [0, 1, 2].map(|d| p[d] * target_r + target_c[d]))
        .collect();
    let target: Vec<f32> = rasterize_batch(&target_v, &faces, &cams, &config)
        .iter()
        .flat_map(|fr| fr.depth.iter().copied())
        .collect();
    let device = Device::flex().autodiff();
    let unit_t = to_tensor(&unit, 1, &device);
    let target_t = Tensor::<4>::from_data(TensorData::new(target.clone(), [1, 3, 64, 64]), &device);
    let target_mask = target_t.clone().greater_elem(0.0).float();
    // Parameters [tx, ty, tz, r], plain Adam on the host.
    let mut theta = [0.0f64, 0.0, 0.0, 34.0];
    let (mut m, mut s) = ([0.0f64; 4], [0.0f64; 4]);
    let lr = 0.6;
    let mut first_loss = None;
    let mut loss_val = 0.0;
    for step in 1..=60 {
        let t = Tensor::<1>::from_data(
            TensorData::new(theta.map(|x| x as f32).to_vec(), [4]),
            &device,
        )
        .require_grad();
        let trans = t.clone().slice(0..3).reshape([1, 1, 3]);
        let rad = t.clone().slice(3..4).reshape([1, 1, 1]);
        let verts = unit_t.clone() * rad + trans;
        let loss = match path {
            FitPath::Tensor => {
                let out = render_depth(verts, &faces, &cams, &config);
                let mask = out.clone().greater_elem(0.0).float() * target_mask.clone();
                let diff = (out - target_t.clone()) * mask;
                (diff.clone() * diff).sum() / (3.0 * 64.0 * 64.0)
            }
            FitPath::PixelObjective => {
                let phi = |p: usize, d: f32| {
                    let t = target[p];
                    let x = d as f64 - t as f64;
                    (t > 0.0).then_some((x * x, 2.0 * x))
                };
                render_depth_pixel_objective(verts, &faces, &cams, &config, &phi).sum
                    / (3.0 * 64.0 * 64.0)
            }
        };
        loss_val = loss.clone().into_scalar::<f32>() as f64;
        first_loss.get_or_insert(loss_val);
        let g: Vec<f32> = t
            .grad(&loss.backward())
            .unwrap()
            .into_data()
            .try_into_vec_as::<f32>()
            .unwrap();
        for k in 0..4 {
            let gk = g[k] as f64;
            m[k] = 0.9 * m[k] + 0.1 * gk;
            s[k] = 0.999 * s[k] + 0.001 * gk * gk;
            let mh = m[k] / (1.0 - 0.9f64.powi(step));
            let sh = s[k] / (1.0 - 0.999f64.powi(step));
            theta[k] -= lr * mh / (sh.sqrt() + 1e-8);
        }
    }
    let _ = n;
    // Tolerance: 0.3 mm on each parameter after 60 steps from 6-8 mm away.
    for d in 0..3 {
        assert!(
            (theta[d] - target_c[d] as f64).abs() < 0.3,
            "{path:?}: centre {theta:?}, loss {first_loss:?} -> {loss_val}"
        );
    }
    assert!(
        (theta[3] - target_r as f64).abs() < 0.3,
        "{path:?}: radius {theta:?}"
    );
}

#[test]
fn fit_sphere_translation_and_radius_from_depth() {
    fit_sphere(FitPath::Tensor);
}

#[test]
fn fit_sphere_through_pixel_objective() {
    fit_sphere(FitPath::PixelObjective);
}

/// Per-pixel objectives of a two-sample batch: a linear one (its gradient is
/// `depth_vjp` of the weights) and a masked quadratic one (`φ' = D - t`).
#[test]
fn pixel_objective_value_and_gradient_equal_host_analytic() {
    let mut rng = Rng::new(21);
    let (v0, faces, cams) = bumpy_scene(&mut rng);
    let v1: Vec<[f32; 3]> = v0
        .iter()
        .map(|p| [p[0] - 3.0, p[1] + 2.0, p[2] + 4.0])
        .collect();
    let verts: Vec<[f32; 3]> = v0.iter().chain(v1.iter()).copied().collect();
    let cameras = vec![cams.clone(), vec![cams[1].clone(), cams[0].clone()]];
    let config = RasterConfig::default();
    let frags = rasterize_batch(&verts, &faces, &cameras, &config);
    let depth: Vec<f32> = frags.iter().flat_map(|f| f.depth.iter().copied()).collect();
    let n = depth.len();
    let r: Vec<f32> = (0..n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
    // Target: the depth shifted by up to 2 mm, missing on every 5th pixel.
    let target: Vec<f32> = (0..n)
        .map(|p| {
            let off = rng.uniform(-2.0, 2.0) as f32;
            if p % 5 == 0 { 0.0 } else { depth[p] + off }
        })
        .collect();
    let device = Device::flex().autodiff();
    let linear = |p: usize, d: f32| Some((r[p] as f64 * d as f64, r[p] as f64));
    let quadratic = |p: usize, d: f32| {
        let x = d as f64 - target[p] as f64;
        (target[p] != 0.0).then_some((0.5 * x * x, x))
    };
    type Phi<'a> = &'a (dyn Fn(usize, f32) -> Option<(f64, f64)> + Sync);
    let cases: [(&str, Phi, Vec<f32>); 2] = [
        ("linear", &linear, r.clone()),
        (
            "quadratic",
            &quadratic,
            (0..n)
                .map(|p| {
                    if depth[p] > 0.0 && target[p] != 0.0 {
                        depth[p] - target[p]
                    } else {
                        0.0
                    }
                })
                .collect(),
        ),
    ];
    for (name, phi, upstream) in cases {
        let x = to_tensor(&verts, 2, &device).require_grad();
        let out = render_depth_pixel_objective(x.clone(), &faces, &cameras, &config, phi);
        let mut want_value = 0.0f64;
        let mut want_count = 0;
        for p in 0..n {
            if depth[p] > 0.0
                && let Some((v, _)) = phi(p, depth[p])
            {
                want_value += v;
                want_count += 1;
            }
        }
        assert_eq!(out.counted, want_count, "{name}: counted pixels");
        assert!(want_count > 100, "{name}: non-trivial coverage");
        // Tolerance: same terms, same order of views; f64 sums.
        assert!(
            (out.value - want_value).abs() < 1e-9 * want_value.abs().max(1.0),
            "{name}: value {} vs {want_value}",
            out.value
        );
        let sum = out.sum.clone().into_scalar::<f32>() as f64;
        assert!(
            (sum - want_value).abs() < 1e-6 * want_value.abs().max(1.0),
            "{name}: tensor value {sum} vs {want_value}"
        );
        let g: Vec<f32> = x
            .grad(&out.sum.backward())
            .expect("verts gradient")
            .into_data()
            .try_into_vec_as::<f32>()
            .unwrap();
        let want = depth_vjp(&verts, &faces, &cameras, &frags, &upstream);
        let scale = want.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(scale > 0.1, "{name}: non-trivial gradient expected");
        for (i, w) in want.iter().enumerate() {
            for d in 0..3 {
                // Tolerance: f32 corner weights and upload, 1e-5 of the largest entry.
                let got = g[i * 3 + d] as f64;
                assert!(
                    (got - w[d]).abs() < 1e-5 * scale + 1e-6,
                    "{name}: v{i}.{d}: {got} vs {}",
                    w[d]
                );
            }
        }
    }
}

#[test]
fn pixel_objective_without_autodiff_and_behind_camera() {
    let (v, faces) = sphere_mesh(2, 30.0, [0.0, 0.0, 0.0]);
    let cam = look_at([0.0, 0.0, -200.0], [0.0; 3], 60.0, 16, 12);
    let cams = vec![vec![cam]];
    let config = RasterConfig::default();
    let ones = |_: usize, d: f32| Some((d as f64, 1.0));
    let out = render_depth_pixel_objective(
        to_tensor(&v, 1, &Device::flex()),
        &faces,
        &cams,
        &config,
        &ones,
    );
    let host = render_depth_batch(&v, &faces, &cams, &config);
    let total: f64 = host.iter().map(|&d| d as f64).sum();
    assert!(
        (out.value - total).abs() < 1e-9 * total,
        "{} vs {total}",
        out.value
    );
    assert_eq!(out.counted, host.iter().filter(|&&d| d > 0.0).count());
    // Nothing covered: value 0, gradient exactly zero but connected.
    let ad = Device::flex().autodiff();
    let behind: Vec<[f32; 3]> = v.iter().map(|p| [p[0], p[1], p[2] - 400.0]).collect();
    let x = to_tensor(&behind, 1, &ad).require_grad();
    let out = render_depth_pixel_objective(x.clone(), &faces, &cams, &config, &ones);
    assert_eq!((out.value, out.counted), (0.0, 0));
    let g: Vec<f32> = x
        .grad(&out.sum.backward())
        .unwrap()
        .into_data()
        .try_into_vec_as::<f32>()
        .unwrap();
    assert!(g.iter().all(|&x| x == 0.0));
}

#[test]
fn shading_and_png_output() {
    let (v, faces) = sphere_mesh(3, 40.0, [0.0; 3]);
    let cam = look_at([0.0, 0.0, -300.0], [0.0; 3], 80.0, 40, 40);
    let frag = rasterize(&v, &faces, &cam, &RasterConfig::default());
    let mut bg = image::RgbImage::new(40, 40);
    bg.put_pixel(0, 0, image::Rgb([1, 2, 3]));
    let img = shade(&v, &faces, &cam, &frag, &ShadeConfig::default(), Some(&bg)).unwrap();
    assert_eq!(img.get_pixel(0, 0).0, [1, 2, 3], "background kept");
    // Head light: the centre faces the light (full Lambert), the rim does not.
    let centre = img.get_pixel(20, 20).0;
    let want = SKIN_COLOR.map(|c| c as i32);
    for k in 0..3 {
        // Tolerance: 3 grey levels (smooth normals are not exactly radial).
        assert!((centre[k] as i32 - want[k]).abs() <= 3, "{centre:?}");
    }
    let rim = (0..40)
        .map(|i| 20 * 40 + i)
        .find(|&p| frag.face[p] != NO_FACE)
        .unwrap();
    assert!(img.get_pixel(rim as u32 % 40, 20).0[0] < centre[0]);
    // Per-vertex colours: pure green everywhere gives zero red.
    let green = ShadeConfig {
        albedo: Albedo::PerVertex(vec![[0.0, 1.0, 0.0]; v.len()]),
        ..Default::default()
    };
    let g = shade(&v, &faces, &cam, &frag, &green, None).unwrap();
    assert_eq!(g.get_pixel(20, 20).0[0], 0);
    assert!(g.get_pixel(20, 20).0[1] > 240);
    let bad = ShadeConfig {
        albedo: Albedo::PerVertex(vec![[0.0; 3]; 3]),
        ..Default::default()
    };
    assert!(matches!(
        shade(&v, &faces, &cam, &frag, &bad, None),
        Err(RasterError::BufferSize { .. })
    ));

    let back = image::load_from_memory(&rgb_png(&img).unwrap())
        .unwrap()
        .to_rgb8();
    assert_eq!(back, img);
    let dm = DepthMap {
        width: 40,
        height: 40,
        depth: frag.depth.clone(),
    };
    let gray = image::load_from_memory(&depth_png(&dm).unwrap())
        .unwrap()
        .to_luma8();
    assert_eq!(gray.get_pixel(0, 0).0[0], 0, "background black");
    assert_eq!(
        gray.as_raw().iter().copied().max(),
        Some(255),
        "nearest is white"
    );
    let short = DepthMap {
        width: 40,
        height: 40,
        depth: vec![0.0; 3],
    };
    assert!(matches!(
        depth_png(&short),
        Err(RasterError::BufferSize { .. })
    ));
}

#[test]
fn render_depth_maps_equals_rasterize() {
    let (v, faces) = sphere_mesh(2, 30.0, [0.0; 3]);
    let cams = vec![
        look_at([0.0, 0.0, -200.0], [0.0; 3], 60.0, 16, 12),
        look_at([200.0, 0.0, 0.0], [0.0; 3], 70.0, 20, 10),
    ];
    let maps = render_depth_maps(&v, &faces, &cams, &RasterConfig::default());
    for (m, c) in maps.iter().zip(&cams) {
        let f = rasterize(&v, &faces, c, &RasterConfig::default());
        assert_eq!((m.width, m.height), (c.width, c.height));
        assert_eq!(m.depth, f.depth);
    }
}

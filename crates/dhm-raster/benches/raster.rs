//! Depth rasterizer benchmarks at training size: batch 32 x 6 views x
//! 256x256 of a closed 25,000-face mesh covering ~25% of each view.
//!
//! `cargo bench -p dhm-raster --bench raster -- --sample-count 10`

use std::sync::OnceLock;

use burn::tensor::{Device, Tensor, TensorData};
use dhm_raster::primitives::uv_sphere;
use dhm_raster::{
    Camera, Faces, IndexChunking, Intrinsics, RasterConfig, render_depth, render_depth_batch,
    render_depth_maps, render_depth_pixel_objective,
};

const B: usize = 32;
const C: usize = 6;
const W: u32 = 256;

struct Scene {
    verts: Vec<[f32; 3]>,
    faces: Faces,
    cameras: Vec<Vec<Camera>>,
    upstream: Vec<f32>,
}

fn scene() -> &'static Scene {
    static SCENE: OnceLock<Scene> = OnceLock::new();
    SCENE.get_or_init(|| {
        // 12,502 vertices, 25,000 faces; an ellipsoid roughly hand-sized (mm).
        let (unit, tris) = uv_sphere(101, 125);
        let nv = unit.len();
        let faces = Faces::new(tris, nv).unwrap();
        let mut verts = Vec::with_capacity(B * nv);
        for b in 0..B {
            let shift = [
                (b % 4) as f32 * 3.0,
                (b / 8) as f32 * 2.0,
                (b % 3) as f32 * 4.0,
            ];
            verts.extend(unit.iter().map(|p| {
                [
                    p[0] * 45.0 + shift[0],
                    p[1] * 90.0 + shift[1],
                    p[2] * 30.0 + shift[2],
                ]
            }));
        }
        let k = Intrinsics {
            fx: 560.0,
            fy: 560.0,
            cx: 128.0,
            cy: 128.0,
        };
        let cameras: Vec<Vec<Camera>> = (0..B)
            .map(|b| {
                (0..C)
                    .map(|c| {
                        let a = (c as f64 + 0.1 * b as f64) * std::f64::consts::TAU / C as f64;
                        let campos = [450.0 * a.sin(), 60.0, -450.0 * a.cos()];
                        Camera::look_at(k, campos, [0.0; 3], [0.0, 1.0, 0.0], W, W).unwrap()
                    })
                    .collect()
            })
            .collect();
        let n = B * C * (W * W) as usize;
        let upstream = (0..n)
            .map(|i| ((i * 7919) % 1000) as f32 / 1000.0 - 0.5)
            .collect();
        let s = Scene {
            verts,
            faces,
            cameras,
            upstream,
        };
        let depth = render_depth_batch(&s.verts, &s.faces, &s.cameras, &RasterConfig::default());
        let covered = depth.iter().filter(|&&d| d > 0.0).count();
        eprintln!(
            "scene: {} verts, {} faces, {} views, coverage {:.1}% of pixels",
            nv,
            s.faces.len(),
            B * C,
            100.0 * covered as f64 / depth.len() as f64
        );
        s
    })
}

fn main() {
    scene();
    divan::main();
}

/// One 256x256 view on the calling thread.
#[divan::bench(sample_count = 20, sample_size = 5)]
fn single_view_forward(bencher: divan::Bencher) {
    let s = scene();
    let nv = s.faces.num_verts();
    let cam = std::slice::from_ref(&s.cameras[0][0]);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    bencher.bench(|| {
        pool.install(|| render_depth_maps(&s.verts[..nv], &s.faces, cam, &RasterConfig::default()))
    });
}

/// 192 views, host only, one thread (for the parallel speed-up).
#[divan::bench(sample_count = 5, sample_size = 1)]
fn batch_forward_host_1_thread(bencher: divan::Bencher) {
    let s = scene();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    bencher.bench(|| {
        pool.install(|| {
            render_depth_batch(&s.verts, &s.faces, &s.cameras, &RasterConfig::default())
        })
    });
}

/// 192 views, host only, all cores.
#[divan::bench(sample_count = 10, sample_size = 1)]
fn batch_forward_host(bencher: divan::Bencher) {
    let s = scene();
    bencher.bench(|| render_depth_batch(&s.verts, &s.faces, &s.cameras, &RasterConfig::default()));
}

fn verts_tensor(s: &Scene, device: &Device) -> Tensor<3> {
    let flat: Vec<f32> = s.verts.iter().flatten().copied().collect();
    Tensor::<3>::from_data(TensorData::new(flat, [B, s.faces.num_verts(), 3]), device)
}

/// 192 views through the Burn op on flex without autodiff (download + raster + upload).
#[divan::bench(sample_count = 10, sample_size = 1)]
fn batch_forward_op_flex(bencher: divan::Bencher) {
    let s = scene();
    let device = Device::flex();
    let x = verts_tensor(s, &device);
    bencher.bench(|| {
        let out = render_depth(x.clone(), &s.faces, &s.cameras, &RasterConfig::default());
        out.into_data()
    });
}

/// 192 views forward + backward through the Burn op on flex autodiff,
/// upstream gradient fixed, gradient read back to the host.
#[divan::bench(sample_count = 10, sample_size = 1)]
fn batch_forward_backward_op_flex(bencher: divan::Bencher) {
    let s = scene();
    let device = Device::flex().autodiff();
    let base = verts_tensor(s, &device);
    let n = s.upstream.len();
    let r = Tensor::<4>::from_data(
        TensorData::new(s.upstream.clone(), [B, C, W as usize, W as usize]),
        &device,
    );
    assert_eq!(n, B * C * (W * W) as usize);
    bencher.bench(|| {
        let x = base.clone().detach().require_grad();
        let out = render_depth(x.clone(), &s.faces, &s.cameras, &RasterConfig::default());
        let grads = (out * r.clone()).sum().backward();
        x.grad(&grads).unwrap().into_data()
    });
}

/// As `batch_forward_backward_op_flex` with `IndexChunking::Whole` (one
/// gather / scatter each: fastest on flex, wrong on wgpu).
#[divan::bench(sample_count = 10, sample_size = 1)]
fn batch_forward_backward_op_flex_whole(bencher: divan::Bencher) {
    let s = scene();
    let device = Device::flex().autodiff();
    let base = verts_tensor(s, &device);
    let r = Tensor::<4>::from_data(
        TensorData::new(s.upstream.clone(), [B, C, W as usize, W as usize]),
        &device,
    );
    let config = RasterConfig {
        index_chunking: IndexChunking::Whole,
        ..RasterConfig::default()
    };
    bencher.bench(|| {
        let x = base.clone().detach().require_grad();
        let out = render_depth(x.clone(), &s.faces, &s.cameras, &config);
        let grads = (out * r.clone()).sum().backward();
        x.grad(&grads).unwrap().into_data()
    });
}

/// The same 192 views and the same objective `Σ_p r_p D_p` as
/// `batch_forward_backward_op_flex`, through `render_depth_pixel_objective`
/// (value and vertex gradient from the host pass), gradient read back.
#[divan::bench(sample_count = 10, sample_size = 1)]
fn batch_forward_backward_pixel_objective_flex(bencher: divan::Bencher) {
    let s = scene();
    let device = Device::flex().autodiff();
    let base = verts_tensor(s, &device);
    let phi = |p: usize, d: f32| Some((s.upstream[p] as f64 * d as f64, s.upstream[p] as f64));
    bencher.bench(|| {
        let x = base.clone().detach().require_grad();
        let out = render_depth_pixel_objective(
            x.clone(),
            &s.faces,
            &s.cameras,
            &RasterConfig::default(),
            &phi,
        );
        let grads = out.sum.backward();
        x.grad(&grads).unwrap().into_data()
    });
}

//! Loss benchmarks at DeepHandMesh size: B = 32, V = 12,502 vertices,
//! 25,000 triangles, 22 joints, on the flex CPU backend with autodiff.
//!
//! The mesh is a latitude-longitude ellipsoid (100 x 125 grid plus two poles,
//! semi-axes 50 x 90 x 25 mm) with a plausible hand skeleton inside it and a
//! segmentation by nearest bone.
//!
//! Run: `cargo bench -p dhm-losses --bench losses -- --sample-count 10`

use burn::tensor::{DType, Device, Tensor, TensorData};
use dhm_losses::nearest::{PointBvh, nearest_point_brute_force};
use dhm_losses::skeleton::dhm_parents;
use dhm_losses::{
    LaplacianLayout, LaplacianNorm, PenetrationLoss, PenetrationLossConfig, UniformLaplacian,
    laplacian_loss,
};
use glam::DVec3;

fn main() {
    divan::main();
}

const BATCH: usize = 32;
const N_LAT: usize = 100;
const N_LON: usize = 125;

struct Hand {
    verts: Vec<[f64; 3]>,
    faces: Vec<[u32; 3]>,
    rest_joints: Vec<[f64; 3]>,
    posed_joints: Vec<[f64; 3]>,
    segmentation: Vec<usize>,
}

fn hand() -> Hand {
    let (a, b, c) = (50.0, 90.0, 25.0);
    let mut verts = vec![[0.0, b, 0.0]];
    for i in 1..=N_LAT {
        let theta = std::f64::consts::PI * i as f64 / (N_LAT + 1) as f64;
        for j in 0..N_LON {
            let phi = 2.0 * std::f64::consts::PI * j as f64 / N_LON as f64;
            verts.push([
                a * theta.sin() * phi.cos(),
                b * theta.cos(),
                c * theta.sin() * phi.sin(),
            ]);
        }
    }
    verts.push([0.0, -b, 0.0]);
    let south = (verts.len() - 1) as u32;
    let ring = |i: usize, j: usize| (1 + (i - 1) * N_LON + j % N_LON) as u32;
    let mut faces = Vec::new();
    for j in 0..N_LON {
        faces.push([0, ring(1, j + 1), ring(1, j)]);
        faces.push([south, ring(N_LAT, j), ring(N_LAT, j + 1)]);
    }
    for i in 1..N_LAT {
        for j in 0..N_LON {
            faces.push([ring(i, j), ring(i, j + 1), ring(i + 1, j + 1)]);
            faces.push([ring(i, j), ring(i + 1, j + 1), ring(i + 1, j)]);
        }
    }
    // Skeleton in the z = 0 plane: wrist at the bottom, four fingers fanning
    // up, the thumb to the side.
    let mut rest_joints = vec![[0.0; 3]; 22];
    rest_joints[21] = [0.0, -50.0, 0.0];
    for (f, x) in [-30.0, -10.0, 10.0, 30.0].into_iter().enumerate() {
        let tip = 5 + 4 * f;
        for (k, y) in [64.0, 46.0, 28.0, 10.0].into_iter().enumerate() {
            rest_joints[tip + k] = [x, y, 0.0];
        }
    }
    for (k, p) in [
        [-44.0, 22.0],
        [-42.0, 12.0],
        [-38.0, 0.0],
        [-30.0, -15.0],
        [-20.0, -30.0],
    ]
    .into_iter()
    .enumerate()
    {
        rest_joints[k] = [p[0], p[1], 0.0];
    }
    // Posed: fingertips and distal joints curled down through the palm.
    let mut posed_joints = rest_joints.clone();
    for f in 0..4 {
        posed_joints[5 + 4 * f] = [rest_joints[5 + 4 * f][0], 5.0, -30.0];
        posed_joints[6 + 4 * f][2] = -15.0;
    }
    let parents = dhm_parents();
    let segmentation = verts
        .iter()
        .map(|v| {
            let p = DVec3::from_array(*v);
            let mut best = (f64::INFINITY, 21);
            for (child, parent) in parents.iter().enumerate() {
                let Some(parent) = *parent else { continue };
                let s = DVec3::from_array(rest_joints[parent]);
                let e = DVec3::from_array(rest_joints[child]);
                let t = ((p - s).dot(e - s) / (e - s).length_squared()).clamp(0.0, 1.0);
                let d = p.distance(s + t * (e - s));
                if d < best.0 {
                    best = (d, parent);
                }
            }
            best.1
        })
        .collect();
    Hand {
        verts,
        faces,
        rest_joints,
        posed_joints,
        segmentation,
    }
}

fn device() -> Device {
    Device::flex().autodiff()
}

fn batched(points: &[[f64; 3]], device: &Device) -> Tensor<3> {
    let n = points.len();
    let mut data = Vec::with_capacity(BATCH * n * 3);
    for b in 0..BATCH {
        // Small per-sample offsets so that samples differ.
        let o = 0.01 * b as f64;
        data.extend(points.iter().flat_map(|p| [p[0] + o, p[1] - o, p[2] + o]));
    }
    Tensor::from_data(TensorData::new(data, [BATCH, n, 3]), (device, DType::F32))
}

#[divan::bench(sample_count = 10)]
fn penetration_forward_backward(bencher: divan::Bencher) {
    let h = hand();
    let dev = device();
    let loss = PenetrationLoss::new(
        &dhm_parents(),
        &h.segmentation,
        &PenetrationLossConfig::default(),
    )
    .unwrap();
    let rest_j = batched(&h.rest_joints, &dev);
    let rest_v = batched(&h.verts, &dev);
    bencher.bench_local(|| {
        let pj = batched(&h.posed_joints, &dev).require_grad();
        let pv = rest_v.clone().require_grad();
        let terms = loss.forward(&rest_j, &rest_v, pj.clone(), pv.clone());
        let grads = terms.total.backward();
        let g = pj.grad(&grads).unwrap().sum().into_scalar::<f32>();
        let gv = pv.grad(&grads).unwrap().sum().into_scalar::<f32>();
        divan::black_box((g, gv))
    });
}

#[divan::bench(sample_count = 10)]
fn penetration_rigid_only_forward_backward(bencher: divan::Bencher) {
    let h = hand();
    let dev = device();
    let loss = PenetrationLoss::new(
        &dhm_parents(),
        &h.segmentation,
        &PenetrationLossConfig::default(),
    )
    .unwrap();
    let rest_j = batched(&h.rest_joints, &dev);
    let rest_v = batched(&h.verts, &dev);
    let radii = loss.sphere_radii(&rest_j, &rest_v);
    bencher.bench_local(|| {
        let pj = batched(&h.posed_joints, &dev).require_grad();
        let rigid = loss.rigid(pj.clone(), &radii);
        let grads = rigid.backward();
        divan::black_box(pj.grad(&grads).unwrap().sum().into_scalar::<f32>())
    });
}

#[divan::bench(sample_count = 10)]
fn sphere_radii_batch(bencher: divan::Bencher) {
    let h = hand();
    let dev = device();
    let loss = PenetrationLoss::new(
        &dhm_parents(),
        &h.segmentation,
        &PenetrationLossConfig::default(),
    )
    .unwrap();
    let rest_j = batched(&h.rest_joints, &dev);
    let rest_v = batched(&h.verts, &dev);
    bencher.bench_local(|| divan::black_box(loss.sphere_radii(&rest_j, &rest_v)));
}

#[divan::bench(sample_count = 10)]
fn laplacian_forward_backward(bencher: divan::Bencher) {
    let h = hand();
    let dev = device();
    // The UV-sphere poles have degree 125, so the automatic layout is CSR.
    let lap = UniformLaplacian::new(h.verts.len(), &h.faces).unwrap();
    assert_eq!(lap.layout(), LaplacianLayout::Csr);
    let verts = batched(&h.verts, &dev);
    bencher.bench_local(|| {
        let x = verts.clone().require_grad();
        let l = laplacian_loss(&lap, x.clone(), LaplacianNorm::Squared);
        let grads = l.backward();
        divan::black_box(x.grad(&grads).unwrap().sum().into_scalar::<f32>())
    });
}

/// An LBS-shaped workload for scale (not dhm-skin's code): per-vertex blend
/// of 22 joint transforms, `[V, J] x [B, J, 12]`, then applied to `[B, V, 4]`.
#[divan::bench(sample_count = 10)]
fn lbs_like_forward_backward(bencher: divan::Bencher) {
    let h = hand();
    let dev = device();
    let v = h.verts.len();
    let mut w = vec![0.0f32; v * 22];
    for (i, &s) in h.segmentation.iter().enumerate() {
        w[i * 22 + s] = 0.7;
        w[i * 22 + 21] += 0.3;
    }
    let weights = Tensor::<2>::from_data(TensorData::new(w, [v, 22]), &dev);
    let verts = batched(&h.verts, &dev);
    let ones = Tensor::<3>::ones([BATCH, v, 1], &dev);
    bencher.bench_local(|| {
        let g = Tensor::<3>::ones([BATCH, 22, 12], &dev).require_grad();
        let blended = weights.clone().unsqueeze_dim::<3>(0).matmul(g.clone()); // [B, V, 12]
        let t = blended.reshape([BATCH * v, 3, 4]);
        let xh = Tensor::cat(vec![verts.clone(), ones.clone()], 2).reshape([BATCH * v, 4, 1]);
        let out = t.matmul(xh).reshape([BATCH, v, 3]);
        let grads = out.sum().backward();
        divan::black_box(g.grad(&grads).unwrap().sum().into_scalar::<f32>())
    });
}

/// BVH queries of one sample: build over the 12.5k rest vertices, then the
/// 210 sphere-centre queries.
#[divan::bench(sample_count = 50)]
fn radii_queries_one_sample(bencher: divan::Bencher) {
    let h = hand();
    let centres = sphere_centres(&h.rest_joints);
    bencher.bench_local(|| {
        let bvh = PointBvh::new(&h.verts);
        let s: f64 = centres
            .iter()
            .map(|c| bvh.nearest(*c).unwrap().distance_squared)
            .sum();
        divan::black_box(s)
    });
}

/// Only the 210 queries (tree prebuilt).
#[divan::bench(sample_count = 50)]
fn radii_queries_one_sample_prebuilt(bencher: divan::Bencher) {
    let h = hand();
    let centres = sphere_centres(&h.rest_joints);
    let bvh = PointBvh::new(&h.verts);
    bencher.bench_local(|| {
        let s: f64 = centres
            .iter()
            .map(|c| bvh.nearest(*c).unwrap().distance_squared)
            .sum();
        divan::black_box(s)
    });
}

/// Brute force for comparison (210 x 12.5k).
#[divan::bench(sample_count = 10)]
fn radii_brute_force_one_sample(bencher: divan::Bencher) {
    let h = hand();
    let centres = sphere_centres(&h.rest_joints);
    bencher.bench_local(|| {
        let s: f64 = centres
            .iter()
            .map(|c| {
                nearest_point_brute_force(&h.verts, *c)
                    .unwrap()
                    .distance_squared
            })
            .sum();
        divan::black_box(s)
    });
}

/// Palm queries of one sample: build over each palm skin (thumb1, wrist
/// vertices), 40 distal-bone centres against each.
#[divan::bench(sample_count = 50)]
fn palm_queries_one_sample(bencher: divan::Bencher) {
    let h = hand();
    let centres = sphere_centres(&h.posed_joints);
    let skins: Vec<Vec<[f64; 3]>> = [3usize, 21]
        .iter()
        .map(|&j| {
            (0..h.verts.len())
                .filter(|&v| h.segmentation[v] == j)
                .map(|v| h.verts[v])
                .collect()
        })
        .collect();
    // Bones are ordered by child id and every joint but the wrist is a child,
    // so the bone index is the child id: spheres 10 * child + k.
    let distal: Vec<[f64; 3]> = [5usize, 9, 13, 17]
        .iter()
        .flat_map(|&child| (0..10).map(move |k| child * 10 + k))
        .map(|s| centres[s])
        .collect();
    bencher.bench_local(|| {
        let mut s = 0.0;
        for skin in &skins {
            let bvh = PointBvh::new(skin);
            s += distal
                .iter()
                .map(|c| bvh.nearest(*c).unwrap().distance_squared)
                .sum::<f64>();
        }
        divan::black_box(s)
    });
}

fn sphere_centres(joints: &[[f64; 3]]) -> Vec<[f64; 3]> {
    let parents = dhm_parents();
    let mut out = Vec::new();
    for (child, parent) in parents.iter().enumerate() {
        let Some(parent) = *parent else { continue };
        let s = DVec3::from_array(joints[parent]);
        let e = DVec3::from_array(joints[child]);
        for k in 0..10 {
            out.push((s + (e - s) * (k as f64 / 10.0)).to_array());
        }
    }
    out
}

/// The padded layout on the same mesh without the two pole fans (max degree
/// 6, as on a regular hand mesh).
#[divan::bench(sample_count = 10)]
fn laplacian_forward_backward_padded_no_poles(bencher: divan::Bencher) {
    let h = hand();
    let dev = device();
    let faces: Vec<[u32; 3]> = h.faces[2 * N_LON..].to_vec();
    let lap = UniformLaplacian::new(h.verts.len(), &faces).unwrap();
    assert_eq!(lap.layout(), LaplacianLayout::Padded);
    let verts = batched(&h.verts, &dev);
    bencher.bench_local(|| {
        let x = verts.clone().require_grad();
        let l = laplacian_loss(&lap, x.clone(), LaplacianNorm::Squared);
        let grads = l.backward();
        divan::black_box(x.grad(&grads).unwrap().sum().into_scalar::<f32>())
    });
}

/// One sample as the loss runs it after sample 0: refit the template tree to
/// this sample's vertices, then the 210 queries.
#[divan::bench(sample_count = 50)]
fn radii_queries_one_sample_refit(bencher: divan::Bencher) {
    let h = hand();
    let centres = sphere_centres(&h.rest_joints);
    let mut bvh = PointBvh::new(&h.verts);
    let moved: Vec<[f64; 3]> = h
        .verts
        .iter()
        .map(|p| [p[0] + 0.3, p[1] - 0.2, p[2] * 1.01])
        .collect();
    bencher.bench_local(|| {
        bvh.refit(&moved);
        let s: f64 = centres
            .iter()
            .map(|c| bvh.nearest(*c).unwrap().distance_squared)
            .sum();
        divan::black_box(s)
    });
}

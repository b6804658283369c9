//! FK + LBS at training size (B = 32, V = 12,553) and batch 1, forward and
//! forward + backward on the CPU (flex) backend, against a plain-Rust f32
//! loop over the same math (sparse weights) as the floor.
//!
//! Run: `cargo bench -p dhm-skin --bench skin`

use burn::tensor::{DType, Device, Tensor, TensorData};
use dhm_skin::host_lbs::{SparseSkinningWeights, skin_vertices_host, skin_vertices_host_vjp};
use dhm_skin::mat64::{Mat4, mul4, rigid4};
use dhm_skin::rng::SplitMix64;
use dhm_skin::rotation_from_euler_f64;
use dhm_skin::synthetic::random_reference_rig;
use dhm_skin::topological_order;
use dhm_skin::{Kernels, PoseInput, PosedHand, Rig, RigData, RootMode, StagedBackward, pose_hand};

const V: usize = 12_553;

fn main() {
    divan::main();
}

fn inputs(b: usize, device: &Device) -> (Tensor<3>, Tensor<3>, Tensor<3>) {
    let mut rng = SplitMix64::new(1);
    let mut rand =
        |n: usize, s: f64| -> Vec<f32> { (0..n).map(|_| rng.uniform(-s, s) as f32).collect() };
    let euler = Tensor::from_data(TensorData::new(rand(b * 66, 0.8), [b, 22, 3]), device);
    let ds = Tensor::from_data(TensorData::new(rand(b * 66, 2.0), [b, 22, 3]), device);
    let off = Tensor::from_data(TensorData::new(rand(b * V * 3, 1.0), [b, V, 3]), device);
    (euler, ds, off)
}

fn run(rig: &Rig, euler: Tensor<3>, ds: Tensor<3>, off: Tensor<3>) -> Tensor<3> {
    run_with(rig, euler, ds, off, Kernels::Tensor).vertices
}

fn run_with(
    rig: &Rig,
    euler: Tensor<3>,
    ds: Tensor<3>,
    off: Tensor<3>,
    skinning: Kernels,
) -> PosedHand {
    pose_hand(
        rig,
        PoseInput {
            euler,
            skeleton_corrective: Some(ds),
            vertex_offset: Some(off),
            skinning_weights: None,
            root: RootMode::Rest,
            skinning,
        },
    )
}

#[divan::bench(args = [1, 32], sample_count = 20)]
fn fk_lbs_forward(bencher: divan::Bencher, b: usize) {
    let device = Device::flex();
    let rig = Rig::new(&random_reference_rig(3, V), &device, DType::F32).unwrap();
    let (e, d, o) = inputs(b, &device);
    bencher.bench_local(|| {
        let v = run(&rig, e.clone(), d.clone(), o.clone());
        let _ = divan::black_box(v.into_data());
    });
}

#[divan::bench(args = [1, 32], sample_count = 20)]
fn fk_lbs_forward_backward(bencher: divan::Bencher, b: usize) {
    let device = Device::flex().autodiff();
    let rig = Rig::new(&random_reference_rig(3, V), &device, DType::F32).unwrap();
    let (e, d, o) = inputs(b, &device);
    let up = Tensor::<3>::ones([b, V, 3], &device);
    bencher.bench_local(|| {
        let (e, d, o) = (
            e.clone().require_grad(),
            d.clone().require_grad(),
            o.clone().require_grad(),
        );
        let v = run(&rig, e.clone(), d.clone(), o.clone());
        let grads = (v * up.clone()).sum().backward();
        let _ = divan::black_box(o.grad(&grads).unwrap().into_data());
        let _ = divan::black_box(e.grad(&grads).unwrap().into_data());
    });
}

/// [`fk_lbs_forward`] with the sparse host LBS kernel (`Kernels::Host`).
#[divan::bench(args = [1, 32], sample_count = 20)]
fn fk_lbs_forward_host(bencher: divan::Bencher, b: usize) {
    let device = Device::flex();
    let rig = Rig::new(&random_reference_rig(3, V), &device, DType::F32).unwrap();
    let (e, d, o) = inputs(b, &device);
    bencher.bench_local(|| {
        let v = run_with(&rig, e.clone(), d.clone(), o.clone(), Kernels::Host).vertices;
        let _ = divan::black_box(v.into_data());
    });
}

/// [`fk_lbs_forward_backward`] with the host kernel and its VJP through
/// `StagedBackward` (what training does).
#[divan::bench(args = [1, 32], sample_count = 20)]
fn fk_lbs_forward_backward_host(bencher: divan::Bencher, b: usize) {
    let device = Device::flex().autodiff();
    let rig = Rig::new(&random_reference_rig(3, V), &device, DType::F32).unwrap();
    let (e, d, o) = inputs(b, &device);
    let up = Tensor::<3>::ones([b, V, 3], &device);
    bencher.bench_local(|| {
        let (e, d, o) = (
            e.clone().require_grad(),
            d.clone().require_grad(),
            o.clone().require_grad(),
        );
        let hand = run_with(&rig, e.clone(), d.clone(), o.clone(), Kernels::Host);
        let mut stage = StagedBackward::new();
        let v = stage.cut_vertices(&hand);
        let grads = stage.backward(&(v * up.clone()).sum());
        let _ = divan::black_box(o.grad(&grads).unwrap().into_data());
        let _ = divan::black_box(e.grad(&grads).unwrap().into_data());
    });
}

/// The host kernels alone (no tensors), B = 32: forward and VJP.
#[divan::bench(args = ["forward", "vjp"], sample_count = 20)]
fn host_lbs_kernel_b32(bencher: divan::Bencher, which: &str) {
    let data = random_reference_rig(3, V);
    let weights = SparseSkinningWeights::from_dense(&data.skinning_weights, V, 22);
    let b = 32;
    let mut rng = SplitMix64::new(2);
    let skin: Vec<f32> = (0..b * 22 * 12)
        .map(|_| rng.uniform(-1.0, 1.0) as f32)
        .collect();
    let rest: Vec<f32> = (0..b * V * 3)
        .map(|_| rng.uniform(-50.0, 50.0) as f32)
        .collect();
    let g: Vec<f32> = (0..b * V * 3)
        .map(|_| rng.uniform(-1.0, 1.0) as f32)
        .collect();
    bencher.bench_local(|| match which {
        "forward" => {
            divan::black_box(skin_vertices_host(&weights, &skin, &rest, b));
        }
        _ => {
            divan::black_box(skin_vertices_host_vjp(&weights, &skin, &rest, &g, b));
        }
    });
}

/// Sparse rows of the dense weights.
fn sparse(rig: &RigData) -> Vec<Vec<(usize, f32)>> {
    let nj = rig.parents.len();
    (0..rig.template_vertices.len())
        .map(|v| {
            (0..nj)
                .filter_map(|j| {
                    let w = rig.skinning_weights[v * nj + j];
                    (w != 0.0).then_some((j, w as f32))
                })
                .collect()
        })
        .collect()
}

/// The floor: FK on 22 joints and sparse LBS as plain f32 loops, forward only.
#[divan::bench(args = [1, 32], sample_count = 20)]
fn plain_rust_f32_forward(bencher: divan::Bencher, b: usize) {
    let data = random_reference_rig(3, V);
    let weights = sparse(&data);
    let order = topological_order(&data.parents);
    let mut rng = SplitMix64::new(1);
    let euler: Vec<[f64; 3]> = (0..b * 22)
        .map(|_| {
            [
                rng.uniform(-0.8, 0.8),
                rng.uniform(-0.8, 0.8),
                rng.uniform(-0.8, 0.8),
            ]
        })
        .collect();
    let verts: Vec<[f32; 3]> = (0..b * V)
        .map(|k| {
            let t = data.template_vertices[k % V];
            [t[0] as f32, t[1] as f32, t[2] as f32]
        })
        .collect();
    let mut out = vec![[0.0f32; 3]; b * V];
    bencher.bench_local(|| {
        for s in 0..b {
            let mut g: Vec<Mat4> = vec![[[0.0; 4]; 4]; 22];
            for &j in &order {
                let l = mul4(
                    &data.local_pose[j],
                    &rigid4(&rotation_from_euler_f64(euler[s * 22 + j]), [0.0; 3]),
                );
                g[j] = match data.parents[j] {
                    None => mul4(&data.global_pose[j], &l),
                    Some(p) => mul4(&g[p], &l),
                };
            }
            let t: Vec<[f32; 12]> = (0..22)
                .map(|j| {
                    let m = mul4(&g[j], &data.global_pose_inv[j]);
                    let mut r = [0.0f32; 12];
                    for i in 0..3 {
                        for k in 0..4 {
                            r[i * 4 + k] = m[i][k] as f32;
                        }
                    }
                    r
                })
                .collect();
            for v in 0..V {
                let x = verts[s * V + v];
                let mut m = [0.0f32; 12];
                for &(j, w) in &weights[v] {
                    for k in 0..12 {
                        m[k] += w * t[j][k];
                    }
                }
                out[s * V + v] = [
                    m[0] * x[0] + m[1] * x[1] + m[2] * x[2] + m[3],
                    m[4] * x[0] + m[5] * x[1] + m[6] * x[2] + m[7],
                    m[8] * x[0] + m[9] * x[1] + m[10] * x[2] + m[11],
                ];
            }
        }
        divan::black_box(&out);
    });
}

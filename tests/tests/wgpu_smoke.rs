//! wgpu correctness smoke test (feature `wgpu`; on a machine without a GPU it
//! runs on Mesa's lavapipe software Vulkan driver): the same pose on wgpu and
//! on flex, forward and gradients.
#![cfg(feature = "wgpu")]

use burn::tensor::{DType, Device, DeviceKind, Tensor, TensorData};
use dhm_model::{HandModel, bundled_low_res_hand_model_dir};
use dhm_skin::{Kernels, PoseInput, RootMode, euler_from_theta, pose_hand};

fn pose(device: &Device, model: &HandModel) -> (Vec<f32>, Vec<f32>) {
    let rig = model.rig(device, DType::F32);
    let theta: Vec<f32> = (0..28).map(|k| 0.04 * (k as f32 - 14.0)).collect();
    let theta = Tensor::<2>::from_data(TensorData::new(theta, [1, 28]), device).require_grad();
    let out = pose_hand(
        &rig,
        PoseInput {
            euler: euler_from_theta(theta.clone()),
            skeleton_corrective: None,
            vertex_offset: None,
            skinning_weights: None,
            root: RootMode::Rest,
            skinning: Kernels::Tensor,
        },
    );
    let v = out.vertices.clone().try_into_vec_as::<f32>().unwrap();
    let g = out.vertices.sum().backward();
    (v, theta.grad(&g).unwrap().try_into_vec_as::<f32>().unwrap())
}

#[test]
fn wgpu_pose_matches_flex() {
    let model = HandModel::load(&bundled_low_res_hand_model_dir()).unwrap();
    let (v_cpu, g_cpu) = pose(&Device::flex().autodiff(), &model);
    let (v_gpu, g_gpu) = pose(&Device::wgpu(DeviceKind::DefaultDevice).autodiff(), &model);
    let dv = v_cpu
        .iter()
        .zip(&v_gpu)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(
        dv < 1e-2,
        "vertices differ by {dv} mm between flex and wgpu"
    );
    for (a, b) in g_cpu.iter().zip(&g_gpu) {
        assert!(
            (a - b).abs() <= 1e-2 * (1.0 + a.abs()),
            "theta gradient {a} (flex) vs {b} (wgpu)"
        );
    }
}

/// Named outputs of the Laplacian and of the tensor primitives it is built
/// from, on one device; compared between flex and wgpu below so that a
/// mismatch names the primitive at fault.
fn laplacian_probe(device: &Device, model: &HandModel, batch: usize) -> Vec<(String, Vec<f32>)> {
    use burn::tensor::{IndexingUpdateOp, Int};
    use dhm_losses::LaplacianNorm;
    use dhm_losses::{LaplacianLayout, UniformLaplacian, laplacian_loss};
    let v = model.num_vertices();
    let rest = &model.files().vertices;
    // Rest mesh, each sample shifted and scaled a little (mm).
    let mut x = Vec::with_capacity(batch * v * 3);
    for s in 0..batch {
        for p in rest {
            for (k, c) in p.iter().enumerate() {
                x.push((*c * (1.0 + 0.05 * s as f64) + 3.0 * k as f64) as f32);
            }
        }
    }
    let verts = || Tensor::<3>::from_data(TensorData::new(x.clone(), [batch, v, 3]), device);
    let vec = |t: Tensor<2>| t.try_into_vec_as::<f32>().unwrap();
    let mut out = Vec::new();
    let rows = verts().swap_dims(0, 1).reshape([v, batch * 3]);
    out.push(("swap_dims+reshape".to_string(), vec(rows.clone())));
    let n = v.min(5000);
    let idx: Vec<i64> = (0..3 * n).map(|i| ((i * 7919) % v) as i64).collect();
    let idx = || Tensor::<1, Int>::from_data(TensorData::new(idx.clone(), [3 * n]), device);
    out.push(("select dim 0".into(), vec(rows.clone().select(0, idx()))));
    let vals = Tensor::<2>::ones([3 * n, batch * 3], device);
    out.push((
        "select_assign Add (duplicates)".into(),
        vec(rows
            .zeros_like()
            .select_assign(0, idx(), vals, IndexingUpdateOp::Add)),
    ));
    // Scatter-add with heavy contention, as a row segment sum over sorted
    // edges (every vertex hit ~6 times by neighbouring rows). Kept below
    // 65,536 indices: Burn 0.22's wgpu `select_assign` drops the indices past
    // 65,535 (seen on lavapipe: rows from index 65,536 on stay 0), which is
    // why the CSR Laplacian scatters in chunks.
    let e = (6 * v).min(65_535);
    let sorted: Vec<i64> = (0..e).map(|i| (i / 6 % v) as i64).collect();
    let sorted = Tensor::<1, Int>::from_data(TensorData::new(sorted, [e]), device);
    let ones = Tensor::<2>::ones([e, batch * 3], device);
    out.push((
        "select_assign Add (sorted, 6 per row)".into(),
        vec(rows
            .zeros_like()
            .select_assign(0, sorted, ones, IndexingUpdateOp::Add)),
    ));
    let lap = UniformLaplacian::new(v, model.faces()).unwrap();
    for layout in [LaplacianLayout::Padded, LaplacianLayout::Csr] {
        let lap = lap.clone().with_layout(layout);
        let lx = lap.apply(verts()).reshape([batch * v, 3]);
        out.push((format!("Laplacian {layout:?}"), vec(lx)));
        let input = verts().require_grad();
        let loss = laplacian_loss(&lap, input.clone(), LaplacianNorm::Squared);
        out.push((
            format!("laplacian_loss {layout:?}"),
            loss.clone().try_into_vec_as::<f32>().unwrap(),
        ));
        let grads = loss.backward();
        let g = input.grad(&grads).unwrap().reshape([batch * v, 3]);
        out.push((format!("laplacian_loss gradient {layout:?}"), vec(g)));
    }
    out
}

#[test]
fn wgpu_laplacian_matches_flex() {
    let mut failures = Vec::new();
    for (name, dir) in [
        ("low-res", bundled_low_res_hand_model_dir()),
        ("high-res", dhm_model::bundled_hand_model_dir()),
    ] {
        let model = HandModel::load(&dir).unwrap();
        for batch in [1, 2] {
            let cpu = laplacian_probe(&Device::flex().autodiff(), &model, batch);
            let gpu = laplacian_probe(
                &Device::wgpu(DeviceKind::DefaultDevice).autodiff(),
                &model,
                batch,
            );
            for ((what, a), (_, b)) in cpu.iter().zip(&gpu) {
                let scale = a.iter().fold(0.0f32, |m, x| m.max(x.abs())).max(1e-6);
                let worst = a
                    .iter()
                    .zip(b)
                    .enumerate()
                    .map(|(i, (x, y))| (i, (x - y).abs()))
                    .fold((0, 0.0f32), |m, e| if e.1 > m.1 { e } else { m });
                if a.len() != b.len() || worst.1 > 1e-4 * scale {
                    failures.push(format!(
                        "{name} B={batch} {what}: max |flex - wgpu| {} at {} (flex {}, wgpu {}; scale {scale})",
                        worst.1,
                        worst.0,
                        a.get(worst.0).copied().unwrap_or(f32::NAN),
                        b.get(worst.0).copied().unwrap_or(f32::NAN),
                    ));
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "flex and wgpu disagree:\n{}",
        failures.join("\n")
    );
}

/// Every training loss term of a posed hand batch on one device, with the
/// depth loss through the renderer's host pass (what training uses):
/// `(name, values)` of the term values and of the gradient w.r.t. theta.
fn training_losses_probe(device: &Device, model: &HandModel) -> Vec<(String, Vec<f32>)> {
    use dhm_losses::{DeepHandMeshLoss, LossConfig, LossInputs, PoseTarget};
    use dhm_raster::RasterConfig;
    use dhm_raster::{Faces, render_depth_batch};
    use dhm_train::mesh_view::look_at_camera;
    use dhm_train::step::depth_pixel_sum;
    let (b, c, w, h) = (2usize, 3usize, 64u32, 56u32);
    let rig = model.rig(device, DType::F32);
    let nv = model.num_vertices();
    let theta: Vec<f32> = (0..b * 28)
        .map(|k| 0.05 * ((k % 28) as f32 - 14.0) * if k < 28 { 1.0 } else { -0.6 })
        .collect();
    let theta = Tensor::<2>::from_data(TensorData::new(theta, [b, 28]), device).require_grad();
    let posed = pose_hand(
        &rig,
        PoseInput {
            euler: euler_from_theta(theta.clone()),
            skeleton_corrective: None,
            vertex_offset: None,
            skinning_weights: None,
            root: RootMode::Rest,
            skinning: Kernels::Tensor,
        },
    );
    let faces = Faces::new(model.faces().to_vec(), nv).unwrap();
    let verts_host: Vec<[f32; 3]> = posed
        .vertices
        .clone()
        .detach()
        .into_data()
        .try_into_vec_as::<f32>()
        .unwrap()
        .chunks_exact(3)
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    let centre = verts_host[..nv].iter().fold([0.0f64; 3], |a, p| {
        [0, 1, 2].map(|d| a[d] + p[d] as f64 / nv as f64)
    });
    let cameras: Vec<Vec<_>> = (0..b)
        .map(|_| {
            (0..c)
                .map(|k| look_at_camera(centre, 420.0, 120.0 * k as f64, 15.0, w, h, 40.0).unwrap())
                .collect()
        })
        .collect();
    // Target: the same meshes 3 mm farther along +z.
    let shifted: Vec<[f32; 3]> = verts_host
        .iter()
        .map(|p| [p[0], p[1], p[2] + 3.0])
        .collect();
    let target = render_depth_batch(&shifted, &faces, &cameras, &RasterConfig::default());
    let losses = DeepHandMeshLoss::new(
        model.parents(),
        model.segmentation(),
        model.faces(),
        &LossConfig::default(),
    )
    .unwrap();
    let joints_target = posed.joints.clone().detach().add_scalar(2.0);
    let terms = losses
        .forward(LossInputs {
            joints: posed.joints.clone(),
            verts: posed.vertices.clone(),
            rest_joints: posed.rest_joints(),
            rest_verts: posed.rest_pose_vertices(&rig),
            pose: Some(PoseTarget {
                joints: joints_target,
                valid: Tensor::ones([b, 22], (device, DType::F32)),
            }),
            depth: Some(depth_pixel_sum(
                posed.vertices.clone(),
                &faces,
                &cameras,
                &RasterConfig::default(),
                &target,
                1.0,
            )),
            vertex_corrective: None,
            correctives: None,
        })
        .unwrap();
    let v = terms.values();
    let mut out = vec![
        ("pose loss".to_string(), vec![v.pose.unwrap() as f32]),
        (
            "depth loss (host pass)".to_string(),
            vec![v.depth.unwrap() as f32],
        ),
        (
            "penetration loss".to_string(),
            vec![v.penetration.unwrap() as f32],
        ),
        (
            "laplacian loss".to_string(),
            vec![v.laplacian.unwrap() as f32],
        ),
    ];
    let g = terms.total.backward();
    out.push((
        "total loss gradient w.r.t. theta".to_string(),
        theta.grad(&g).unwrap().try_into_vec_as::<f32>().unwrap(),
    ));
    out
}

#[test]
fn wgpu_training_losses_match_flex() {
    let model = HandModel::load(&dhm_model::bundled_hand_model_dir()).unwrap();
    let cpu = training_losses_probe(&Device::flex().autodiff(), &model);
    let gpu = training_losses_probe(&Device::wgpu(DeviceKind::DefaultDevice).autodiff(), &model);
    let mut failures = Vec::new();
    for ((what, a), (_, b)) in cpu.iter().zip(&gpu) {
        let scale = a.iter().fold(0.0f32, |m, x| m.max(x.abs())).max(1e-6);
        assert!(scale > 1e-5, "{what}: trivial probe on flex");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            // Tolerance: f32 on both devices, different reduction orders.
            if (x - y).abs() > 1e-3 * scale {
                failures.push(format!("{what}[{i}]: flex {x} vs wgpu {y} (scale {scale})"));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "flex and wgpu disagree:\n{}",
        failures.join("\n")
    );
}

/// The generic renderer op (`render_depth`, tensor gathers and scatters in
/// its graph) on wgpu against flex: 4 hands x 6 views of 128 x 128, i.e.
/// 300k face-corner gathers and ~54k covered pixels, past the 65,535-index
/// limit of the upstream scatter bug.
#[test]
fn wgpu_render_depth_matches_flex() {
    use dhm_raster::RasterConfig;
    use dhm_raster::{Faces, render_depth};
    use dhm_train::mesh_view::look_at_camera;
    let model = HandModel::load(&dhm_model::bundled_hand_model_dir()).unwrap();
    let nv = model.num_vertices();
    let faces = Faces::new(model.faces().to_vec(), nv).unwrap();
    let rest = &model.files().vertices;
    let centre = rest.iter().fold([0.0f64; 3], |a, p| {
        [0, 1, 2].map(|d| a[d] + p[d] / nv as f64)
    });
    let b = 4;
    let cameras: Vec<Vec<_>> = (0..b)
        .map(|s| {
            (0..6)
                .map(|k| {
                    look_at_camera(
                        centre,
                        400.0,
                        60.0 * k as f64 + 5.0 * s as f64,
                        10.0,
                        128,
                        128,
                        40.0,
                    )
                    .unwrap()
                })
                .collect()
        })
        .collect();
    let run = |device: &Device| {
        let flat: Vec<f32> = (0..b)
            .flat_map(|s| {
                rest.iter()
                    .flat_map(move |p| p.map(|x| x as f32 + s as f32))
            })
            .collect();
        let x = Tensor::<3>::from_data(TensorData::new(flat, [b, nv, 3]), device).require_grad();
        let out = render_depth(x.clone(), &faces, &cameras, &RasterConfig::default());
        let depth = out.clone().try_into_vec_as::<f32>().unwrap();
        // Upstream gradient varying over pixels: 1 + 0.001 * depth.
        let g = (out.clone() * (out.detach() * 0.001 + 1.0))
            .sum()
            .backward();
        (depth, x.grad(&g).unwrap().try_into_vec_as::<f32>().unwrap())
    };
    let (d_cpu, g_cpu) = run(&Device::flex().autodiff());
    let (d_gpu, g_gpu) = run(&Device::wgpu(DeviceKind::DefaultDevice).autodiff());
    let covered = d_cpu.iter().filter(|&&d| d > 0.0).count();
    assert!(covered > 40_000, "covered pixels: {covered}");
    assert_eq!(d_cpu, d_gpu, "depth: the host render uploaded as is");
    let scale = g_cpu.iter().fold(0.0f32, |m, x| m.max(x.abs()));
    let bad: Vec<String> = g_cpu
        .iter()
        .zip(&g_gpu)
        .enumerate()
        .filter(|(_, (a, b))| (*a - *b).abs() > 1e-3 * scale)
        .take(5)
        .map(|(i, (a, b))| format!("vertex {} coord {}: flex {a} vs wgpu {b}", i / 3, i % 3))
        .collect();
    assert!(
        bad.is_empty(),
        "render_depth gradient differs (scale {scale}):\n{}",
        bad.join("\n")
    );
}

/// The trainer's decoder step on one device: `step_losses` + `StepBackward`
/// with the backend's LBS path (host kernel on flex, tensor ops on wgpu),
/// theta given (no encoder): the loss terms and the gradients of the
/// decoder's parameters (visit order).
fn decoder_step_probe(
    device: &Device,
    model: &HandModel,
    skinning: Kernels,
) -> Vec<(String, Vec<f32>)> {
    use burn::module::{Module, ModuleVisitor, Param};
    use burn::optim::GradientsParams;
    use dhm_losses::{DeepHandMeshLoss, LossConfig, Term};
    use dhm_train::run_config::{DataConfig, ModelVariant, RunConfig, TrainPreset};
    use dhm_train::step::{StepInputs, StepTimes, TrainedPart, step_losses};
    let b = 2;
    let nv = model.num_vertices();
    let data = DataConfig {
        root: "unused".into(),
        subject: 1,
        split_file: None,
        krt: dhm_data::krt::KrtReadConfig::default(),
    };
    let mut config = RunConfig::preset(
        TrainPreset::Default,
        ModelVariant::Full,
        data,
        dhm_model::bundled_low_res_hand_model_dir(),
        nv,
    );
    config.network.decoder.init_std = 0.05;
    let weights = dhm_train::run_setup::template_weights(model);
    // The same initial weights on both devices: initialised on flex, moved.
    // Burn initialises parameters lazily, on the device they are on at first
    // use, so `fork` alone would sample them again on wgpu's RNG:
    // materialise them on flex first.
    struct Materialise;
    impl ModuleVisitor for Materialise {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            let _ = p.val();
        }
    }
    let flex = Device::flex().autodiff();
    flex.seed(5);
    let net = config.network.init(&weights, &flex);
    net.visit(&mut Materialise);
    let net = net.fork(device);
    let rig = model.rig(device, DType::F32);
    let mut lc = LossConfig::default();
    lc.depth.term = Term::Disabled;
    let losses =
        DeepHandMeshLoss::new(model.parents(), model.segmentation(), model.faces(), &lc).unwrap();
    let theta: Vec<f32> = (0..b * 28)
        .map(|k| 0.05 * ((k % 28) as f32 - 14.0) * if k < 28 { 1.0 } else { -0.6 })
        .collect();
    let theta = Tensor::<2>::from_data(TensorData::new(theta, [b, 28]), device);
    let rest = model.rig_data().rest_joint_positions();
    let joints: Vec<f32> = (0..b)
        .flat_map(|_| {
            rest.iter()
                .flat_map(|p| [p[0] as f32 + 20.0, p[1] as f32, p[2] as f32])
        })
        .collect();
    let inputs = StepInputs {
        rig: &rig,
        losses: &losses,
        joints: Tensor::from_data(TensorData::new(joints, [b, 22, 3]), device),
        valid: Tensor::ones([b, 22], (device, DType::F32)),
        depth: None,
        skinning,
    };
    let (terms, backward) = step_losses(&net, theta, &inputs, &mut StepTimes::default()).unwrap();
    let v = terms.values();
    let mut out = vec![
        ("pose loss".to_string(), vec![v.pose.unwrap() as f32]),
        (
            "penetration loss".to_string(),
            vec![v.penetration.unwrap() as f32],
        ),
        (
            "laplacian loss".to_string(),
            vec![v.laplacian.unwrap() as f32],
        ),
    ];
    let split = backward.gradients(&terms.total, &net, TrainedPart::Whole);
    // The skeleton corrective's gradients come apart from the rest of the
    // decoder's (its own learning rate); compare both.
    let grads = [
        split.decoder.expect("the decoder trains"),
        split.skeleton.expect("the skeleton corrective trains"),
    ];
    struct Collect<'a>(&'a [GradientsParams], Vec<(String, Vec<f32>)>);
    impl ModuleVisitor for Collect<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            if let Some(g) = self.0.iter().find_map(|set| set.get::<D>(p.id)) {
                let n = self.1.len();
                self.1.push((
                    format!("decoder parameter gradient #{n}"),
                    g.try_into_vec_as::<f32>().unwrap(),
                ));
            }
        }
    }
    let mut collect = Collect(&grads, Vec::new());
    net.decoder.visit(&mut collect);
    assert!(collect.1.len() >= 12, "three correctives x 4 tensors");
    out.extend(collect.1);
    out
}

#[test]
fn wgpu_decoder_step_matches_flex() {
    let model = HandModel::load(&bundled_low_res_hand_model_dir()).unwrap();
    let cpu = decoder_step_probe(&Device::flex().autodiff(), &model, Kernels::Host);
    let gpu = decoder_step_probe(
        &Device::wgpu(DeviceKind::DefaultDevice).autodiff(),
        &model,
        Kernels::Tensor,
    );
    assert_eq!(cpu.len(), gpu.len());
    let mut failures = Vec::new();
    for ((what, a), (_, b)) in cpu.iter().zip(&gpu) {
        let scale = a.iter().fold(0.0f32, |m, x| m.max(x.abs())).max(1e-6);
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            if (x - y).abs() > 2e-3 * scale {
                failures.push(format!("{what}[{i}]: flex {x} vs wgpu {y} (scale {scale})"));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "flex and wgpu disagree:\n{}",
        failures
            .iter()
            .take(20)
            .cloned()
            .collect::<Vec<_>>()
            .join("\n")
    );
}

/// Recursive copy of a run directory.
fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// The whole training loop on wgpu (data, encoder, decoder, tensor LBS,
/// renderer, losses, backward, Burn's Adam, checkpoints): a run started on
/// the CPU and resumed from its checkpoint on wgpu gives the CPU's own
/// resumed losses (same weights, same Adam state, same batches and views).
#[test]
fn wgpu_resumes_a_cpu_run_with_its_losses() {
    use dhm_tests::{tiny_capture, tiny_config};
    use dhm_train::backend::BackendKind;
    use dhm_train::run_config::ModelVariant;
    use dhm_train::train_cmd::{TrainOptions, read_metrics, train};

    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_capture(&data);
    let mut config = tiny_config(&data, ModelVariant::Full, 1);
    // The decoder trains from the first step, so the checkpoint carries
    // (fused) Adam state for every parameter.
    config.optim.decoder_warmup_epochs = 0;
    config.checkpoint_every = 1;
    let options = |backend, resume, stop_after| TrainOptions {
        backend,
        resume,
        stop_after: Some(stop_after),
        progress: false,
    };
    let cpu = dir.path().join("cpu");
    train(&config, &cpu, &options(BackendKind::Cpu, false, 2)).unwrap();
    let gpu = dir.path().join("wgpu");
    copy_dir(&cpu, &gpu);
    train(&config, &cpu, &options(BackendKind::Cpu, true, 4)).unwrap();
    train(&config, &gpu, &options(BackendKind::Wgpu, true, 4)).unwrap();
    let (a, b) = (read_metrics(&cpu).unwrap(), read_metrics(&gpu).unwrap());
    assert_eq!((a.len(), b.len()), (4, 4));
    // The first two steps are the same records (copied).
    assert_eq!(
        a[..2].iter().map(|r| &r.loss).collect::<Vec<_>>(),
        b[..2].iter().map(|r| &r.loss).collect::<Vec<_>>()
    );
    for (x, y) in a[2..].iter().zip(&b[2..]) {
        let (p, q) = (&x.loss, &y.loss);
        assert!(q.total.is_finite() && !y.skipped, "step {}: {q:?}", y.step);
        let close = |u: f64, v: f64| (u - v).abs() <= 1e-3 * u.abs().max(1e-2);
        assert!(
            close(p.total, q.total),
            "step {}: total flex {} vs wgpu {}",
            x.step,
            p.total,
            q.total
        );
        for (name, u, v) in [
            ("pose", p.pose, q.pose),
            ("depth", p.depth, q.depth),
            ("laplacian", p.laplacian, q.laplacian),
        ] {
            let (u, v) = (u.unwrap(), v.unwrap());
            assert!(close(u, v), "step {}: {name} flex {u} vs wgpu {v}", x.step);
        }
    }
}

//! Stage timings of decoder inference and of the decoder-path training step
//! on the bundled 12.5k-vertex template, flex backend (development aid; the
//! numbers in docs/benchmarks.md come from the `train_step` bench).
//!
//! `cargo run -p dhm-train --example profile_decode`

use std::time::Instant;

use burn::optim::ModuleOptimizer;
use burn::tensor::{DType, Device, Tensor, TensorData};
use dhm_losses::{DeepHandMeshLoss, LossConfig, Term};
use dhm_model::{HandModel, bundled_hand_model_dir};
use dhm_skin::rng::SplitMix64;
use dhm_skin::{Kernels, PoseInput, RootMode, euler_from_theta, pose_hand};
use dhm_train::fused_adam::FusedAdam;
use dhm_train::run_config::{ModelVariant, RunConfig, TrainPreset};
use dhm_train::step::{StepInputs, StepTimes, TrainedPart, step_losses};

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn sync<const D: usize>(t: &Tensor<D>) {
    let ranges: [std::ops::Range<usize>; D] = std::array::from_fn(|_| 0..1);
    let _ = t.clone().slice(ranges).into_data();
}

fn main() {
    dhm_train::alloc::tune_allocator_for_tensors();
    let hm = HandModel::load(&bundled_hand_model_dir()).unwrap();
    let nv = hm.num_vertices();
    let config = RunConfig::preset_without_data(TrainPreset::Default, ModelVariant::Full, nv);
    let weights = dhm_train::run_setup::template_weights(&hm);
    for b in [1usize, 32] {
        let device = Device::flex();
        device.seed(1);
        let model = config.network.init(&weights, &device);
        let rig = hm.rig(&device, DType::F32);
        let mut rng = SplitMix64::new(5);
        let th: Vec<f32> = (0..b * 28).map(|_| rng.uniform(-0.5, 0.5) as f32).collect();
        let theta = Tensor::<2>::from_data(TensorData::new(th, [b, 28]), (&device, DType::F32));
        // Inference caches the beta-only correctives (as `dhm infer`).
        let identity = model.decoder.identity_correctives();
        for rep in 0..4 {
            let t0 = Instant::now();
            let euler = euler_from_theta(theta.clone());
            sync(&euler);
            let t_euler = ms(t0);
            let t1 = Instant::now();
            let c = model
                .decoder
                .forward_with(theta.clone(), euler.clone(), &identity);
            if let Some(p) = &c.pose_vertex {
                sync(p);
            }
            if let Some(p) = &c.identity_vertex {
                sync(p);
            }
            let t_dec = ms(t1);
            let t2 = Instant::now();
            let off = match (c.identity_vertex, c.pose_vertex) {
                (Some(a), Some(b)) => Some(a + b),
                (a, b) => a.or(b),
            };
            let hand = pose_hand(
                &rig,
                PoseInput {
                    euler,
                    skeleton_corrective: c.skeleton,
                    vertex_offset: off,
                    skinning_weights: None,
                    root: RootMode::Identity,
                    skinning: Kernels::Host,
                },
            );
            sync(&hand.joints);
            let t_fk = ms(t2);
            let t3 = Instant::now();
            let _ = hand.vertices.into_data();
            let t_lbs = ms(t3);
            if rep > 0 {
                println!(
                    "inference B={b}: euler {t_euler:.2} ms, decoder {t_dec:.2} ms, FK {t_fk:.2} ms, LBS+read {t_lbs:.2} ms, total {:.2} ms",
                    ms(t0)
                );
            }
        }
    }
    probe_backward(&hm, &config, &weights);
    for (name, pose, pen, lap) in [
        ("all losses", true, true, true),
        ("pose only", true, false, false),
        ("pose + penetration", true, true, false),
        ("pose + Laplacian", true, false, true),
    ] {
        let mut lc = LossConfig::default();
        lc.depth.term = Term::Disabled;
        let off = |on: bool| if on { Term::Enabled } else { Term::Disabled };
        lc.pose.term = off(pose);
        lc.penetration.term = off(pen);
        lc.laplacian.term = off(lap);
        train_path(&hm, &config, &weights, &lc, name);
    }
}

fn train_path(hm: &HandModel, config: &RunConfig, weights: &[f32], lc: &LossConfig, name: &str) {
    // Training decoder path, B = 32.
    let b = 32;
    let device = Device::flex().autodiff();
    device.seed(1);
    let model = config.network.init(weights, &device);
    let rig = hm.rig(&device, DType::F32);
    let losses = DeepHandMeshLoss::new(hm.parents(), hm.segmentation(), hm.faces(), lc).unwrap();
    let rest = hm.rig_data().rest_joint_positions();
    let t: Vec<f32> = (0..b)
        .flat_map(|_| {
            rest.iter()
                .flat_map(|p| [p[0] as f32 + 100.0, p[1] as f32, p[2] as f32])
        })
        .collect();
    let target = Tensor::<3>::from_data(TensorData::new(t, [b, 22, 3]), (&device, DType::F32));
    let valid = Tensor::<2>::ones([b, 22], (&device, DType::F32));
    let mut rng = SplitMix64::new(5);
    let th: Vec<f32> = (0..b * 28).map(|_| rng.uniform(-0.5, 0.5) as f32).collect();
    let theta = Tensor::<2>::from_data(TensorData::new(th, [b, 28]), (&device, DType::F32));
    let mut optim: ModuleOptimizer = FusedAdam::default().init();
    let mut decoder = Some(model.decoder.clone());
    for rep in 0..4 {
        let m = dhm_model::DeepHandMesh {
            encoder: model.encoder.clone(),
            decoder: decoder.take().expect("decoder"),
        };
        let t0 = Instant::now();
        // The trainer's forward (host LBS behind a graph cut).
        let inputs = StepInputs {
            rig: &rig,
            losses: &losses,
            joints: target.clone(),
            valid: valid.clone(),
            depth: None,
            skinning: Kernels::Host,
        };
        let mut times = StepTimes::default();
        let (terms, step_backward) = step_losses(&m, theta.clone(), &inputs, &mut times).unwrap();
        let (t_dec, t_loss) = (times.decoder_ms, times.losses_ms);
        let t3 = Instant::now();
        let grads = step_backward
            .gradients(&terms.total, &m, TrainedPart::Whole)
            .decoder
            .expect("the decoder trains");
        let t_bwd = ms(t3);
        let t4 = Instant::now();

        decoder = Some(optim.step(1e-4, m.decoder, grads));
        let t_adam = ms(t4);
        if rep > 0 {
            println!(
                "{name}: decode {t_dec:.1} ms, losses (rest-pose LBS included) {t_loss:.1} ms, backward {t_bwd:.1} ms, Adam {t_adam:.1} ms, total {:.1} ms",
                ms(t0)
            );
        }
    }
}

/// Backward of single outputs of one decode (what each part of the graph costs).
fn probe_backward(hm: &HandModel, config: &RunConfig, weights: &[f32]) {
    let b = 32;
    let device = Device::flex().autodiff();
    device.seed(1);
    let model = config.network.init(weights, &device);
    let rig = hm.rig(&device, DType::F32);
    let mut rng = SplitMix64::new(5);
    let th: Vec<f32> = (0..b * 28).map(|_| rng.uniform(-0.5, 0.5) as f32).collect();
    let theta = Tensor::<2>::from_data(TensorData::new(th, [b, 28]), (&device, DType::F32));
    for rep in 0..3 {
        for what in [
            "joints",
            "vertices",
            "pose corrective",
            "identity corrective",
        ] {
            let pred = model.decode(
                &rig,
                theta.clone(),
                RootMode::Identity,
                Kernels::Tensor,
                None,
            );
            let out = match what {
                "joints" => pred.hand.joints.sum(),
                "vertices" => pred.hand.vertices.sum(),
                "pose corrective" => pred.correctives.pose_vertex.unwrap().sum(),
                _ => pred.correctives.identity_vertex.unwrap().sum(),
            };
            let t = Instant::now();
            let g = out.backward();
            let t_b = ms(t);
            let t = Instant::now();
            drop(g);
            if rep > 0 {
                println!(
                    "backward of {what}.sum(): {t_b:.1} ms (drop {:.1} ms)",
                    ms(t)
                );
            }
        }
    }
}

//! Phase timings of the whole default-preset training step at B = 8 (the
//! `train_step` bench's `default_preset_step`): encoder forward, decoder,
//! render, losses, the graph's backward, the host backbone's backward and
//! the Adam step, as medians over `STEPS` steps (development aid; the
//! numbers in docs/benchmarks.md come from the bench).
//!
//! `cargo run --profile dev -p dhm-train --example profile_step [STEPS]`

use std::time::Instant;

use burn::optim::ModuleOptimizer;
use burn::tensor::{DType, Device, Tensor, TensorData};
use dhm_data::crop::ImageSize;
use dhm_losses::DeepHandMeshLoss;
use dhm_model::{HandModel, bundled_hand_model_dir};
use dhm_raster::{Faces, RasterConfig};
use dhm_skin::Kernels;
use dhm_skin::rng::SplitMix64;
use dhm_train::fused_adam::FusedAdam;
use dhm_train::mesh_view::look_at_camera;
use dhm_train::run_config::{ModelVariant, RunConfig, TrainPreset};
use dhm_train::step::{DepthInputs, StepInputs, StepTimes, TrainedPart, apply_step, step_losses};

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    dhm_train::alloc::tune_allocator_for_tensors();
    let steps: usize = std::env::args()
        .nth(1)
        .map_or(20, |s| s.parse().expect("STEPS is a count"));
    let b = 8;
    let device = Device::flex().autodiff();
    let hm = HandModel::load(&bundled_hand_model_dir()).unwrap();
    let nv = hm.num_vertices();
    let config = RunConfig::preset_without_data(TrainPreset::Default, ModelVariant::Full, nv);
    let rig = hm.rig(&device, DType::F32);
    let faces = Faces::new(hm.faces().to_vec(), nv).unwrap();
    let losses =
        DeepHandMeshLoss::new(hm.parents(), hm.segmentation(), hm.faces(), &config.losses).unwrap();
    let weights = dhm_train::run_setup::template_weights(&hm);
    device.seed(1);
    let model = config.network.init(&weights, &device);
    let rest = hm.rig_data().rest_joint_positions();
    let t: Vec<f32> = (0..b)
        .flat_map(|_| {
            rest.iter()
                .flat_map(|p| [p[0] as f32 + 100.0, p[1] as f32, p[2] as f32])
        })
        .collect();
    let target = Tensor::<3>::from_data(TensorData::new(t, [b, 22, 3]), (&device, DType::F32));
    let valid = Tensor::<2>::ones([b, 22], (&device, DType::F32));
    let ImageSize { width, height } = config.examples.input;
    let r = config.examples.render;
    let views = config.examples.views;
    let mut rng = SplitMix64::new(9);
    let pixels: Vec<f32> = (0..b * 3 * (width * height) as usize)
        .map(|_| rng.uniform(0.0, 1.0) as f32)
        .collect();
    let images = Tensor::<4>::from_data(
        TensorData::new(pixels, [b, 3, height as usize, width as usize]),
        (&device, DType::F32),
    );
    let centre = [rest[0][0] + 100.0, rest[0][1], rest[0][2]];
    let cameras: Vec<Vec<_>> = (0..b)
        .map(|_| {
            (0..views)
                .map(|k| {
                    look_at_camera(
                        centre,
                        500.0,
                        90.0 * k as f64,
                        20.0,
                        r.width,
                        r.height,
                        30.0,
                    )
                    .unwrap()
                })
                .collect()
        })
        .collect();
    let gt_depth = vec![500.0f32; b * views * (r.height * r.width) as usize];
    let raster = RasterConfig::default();
    let mut optim: ModuleOptimizer = FusedAdam::default().init();
    let mut model = Some(model);
    let names = [
        "encoder forward",
        "decoder",
        "render",
        "losses",
        "graph backward + backbone backward",
        "Adam",
        "whole step",
    ];
    let mut rows: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    for step in 0..steps + 2 {
        let m = model.take().expect("model");
        let t0 = Instant::now();
        let t = Instant::now();
        let (theta, backbone) = m.encoder.forward_with(images.clone(), Kernels::Host);
        let _ = theta.clone().into_data();
        let t_enc = ms(t);
        let inputs = StepInputs {
            rig: &rig,
            losses: &losses,
            joints: target.clone(),
            valid: valid.clone(),
            depth: Some(DepthInputs {
                faces: &faces,
                cameras: &cameras,
                raster: &raster,
                target: &gt_depth,
                beta_mm: 1.0,
            }),
            skinning: Kernels::Host,
        };
        let mut times = StepTimes::default();
        let (terms, step_backward) = step_losses(&m, theta, &inputs, &mut times).unwrap();
        let t = Instant::now();
        let grads =
            step_backward
                .with_backbone(backbone)
                .gradients(&terms.total, &m, TrainedPart::Whole);
        let t_bwd = ms(t);
        let t = Instant::now();
        model = Some(apply_step(
            &mut optim,
            m,
            grads,
            config.optim.learning_rates_at(0),
        ));
        let t_adam = ms(t);
        let total = ms(t0);
        if step >= 2 {
            for (row, v) in rows.iter_mut().zip([
                t_enc,
                times.decoder_ms,
                times.render_ms,
                times.losses_ms,
                t_bwd,
                t_adam,
                total,
            ]) {
                row.push(v);
            }
        }
    }
    for (name, row) in names.iter().zip(rows) {
        println!("{name:>36}: {:7.1} ms (median of {steps})", median(row));
    }
}

//! Training and inference hot paths on the bundled 12.5k-vertex template,
//! CPU (flex) backend:
//! - `decoder_path` (B = 8, 32): decoder + Kabsch + FK + LBS + pose,
//!   penetration and Laplacian losses; forward, backward and Adam step
//!   (140 ms at most for B = 32); its first step's loss terms are printed
//!   once, for comparison with `xtask/torch/decoder_bench.py`;
//! - `decode_inference` (B = 1, 32): decoder + FK + LBS forward, no autodiff,
//!   beta-only correctives computed once (`_uncached`: every call; `_host`:
//!   `dhm_model::HostDecoder`, the whole decode on host buffers);
//! - `encoder_inference` (B = 1): the default preset's encoder;
//! - `default_preset_step` (B = 8): one whole training step of the default
//!   preset (encoder with its backbone on the host kernels, decoder, FK,
//!   LBS, 4 views of 96 x 96 rendered, all losses, backward, Adam) on
//!   random images with a posed target; the medians of its phases go to
//!   stderr.
//!
//! Adam is the fused host Adam the trainer uses on CPU backends.
//!
//! Run: `cargo bench -p dhm-train --bench train_step`

use std::time::Instant;

use burn::optim::ModuleOptimizer;
use burn::tensor::{DType, Device, Tensor, TensorData};
use dhm_data::crop::ImageSize;
use dhm_losses::{DeepHandMeshLoss, LossConfig, Term};
use dhm_model::{DeepHandMesh, HandModel, HostDecoder, bundled_hand_model_dir};
use dhm_raster::RasterConfig;
use dhm_raster::{Camera, Faces};
use dhm_skin::rng::SplitMix64;
use dhm_skin::{HostRoot, Kernels, Rig, RootMode};
use dhm_train::fused_adam::FusedAdam;
use dhm_train::mesh_view::look_at_camera;
use dhm_train::run_config::{ModelVariant, RunConfig, TrainPreset};
use dhm_train::step::{DepthInputs, StepInputs, StepTimes, TrainedPart, apply_step, step_losses};

fn main() {
    if std::env::var_os("DHM_DEFAULT_MALLOC").is_none() {
        dhm_train::alloc::tune_allocator_for_tensors();
    }
    divan::main();
}

struct Fixture {
    rig: Rig,
    faces: Faces,
    losses: DeepHandMeshLoss,
    model: DeepHandMesh,
    config: RunConfig,
    target: Tensor<3>,
    valid: Tensor<2>,
}

fn fixture(device: &Device, b: usize, depth: bool) -> Fixture {
    let hm = HandModel::load(&bundled_hand_model_dir()).unwrap();
    let nv = hm.rig_data().template_vertices.len();
    let config = RunConfig::preset_without_data(TrainPreset::Default, ModelVariant::Full, nv);
    let rig = hm.rig(device, DType::F32);
    let faces = Faces::new(hm.faces().to_vec(), nv).unwrap();
    // The whole default-preset step uses the preset's losses; the decoder
    // path keeps the reference losses (the "same math"), no depth.
    let loss_config = if depth {
        config.losses.clone()
    } else {
        let mut c = LossConfig::default();
        c.depth.term = Term::Disabled;
        c
    };
    let losses =
        DeepHandMeshLoss::new(hm.parents(), hm.segmentation(), hm.faces(), &loss_config).unwrap();
    let weights = dhm_train::run_setup::template_weights(&hm);
    device.seed(1);
    let model = config.network.init(&weights, device);
    // Targets: the rest joints moved by 100 mm.
    let rest = hm.rig_data().rest_joint_positions();
    let t: Vec<f32> = (0..b)
        .flat_map(|_| {
            rest.iter()
                .flat_map(|p| [p[0] as f32 + 100.0, p[1] as f32, p[2] as f32])
        })
        .collect();
    let target = Tensor::from_data(TensorData::new(t, [b, 22, 3]), (device, DType::F32));
    let valid = Tensor::ones([b, 22], (device, DType::F32));
    Fixture {
        rig,
        faces,
        losses,
        model,
        config,
        target,
        valid,
    }
}

fn random_theta(b: usize, device: &Device) -> Tensor<2> {
    let mut rng = SplitMix64::new(5);
    let v: Vec<f32> = (0..b * 28).map(|_| rng.uniform(-0.5, 0.5) as f32).collect();
    Tensor::from_data(TensorData::new(v, [b, 28]), (device, DType::F32))
}

#[divan::bench(args = [8, 32], sample_count = 10)]
fn decoder_path(bencher: divan::Bencher, b: usize) {
    decoder_path_with(bencher, b, Kernels::Host);
}

/// [`decoder_path`] with LBS in Burn tensor ops (what wgpu runs).
#[divan::bench(sample_count = 10)]
fn decoder_path_tensor_lbs(bencher: divan::Bencher) {
    decoder_path_with(bencher, 32, Kernels::Tensor);
}

fn decoder_path_with(bencher: divan::Bencher, b: usize, skinning: Kernels) {
    let device = Device::flex().autodiff();
    let f = fixture(&device, b, false);
    let theta = random_theta(b, &device);
    let mut optim: ModuleOptimizer = FusedAdam::default().init();
    // The decoder moves through the step (no second owner of its
    // parameters, so the host Adam updates them in place as in training).
    let mut decoder = Some(f.model.decoder.clone());
    let model = f.model;
    let mut first = true;
    bencher.bench_local(|| {
        let m = DeepHandMesh {
            encoder: model.encoder.clone(),
            decoder: decoder.take().expect("decoder"),
        };
        let inputs = StepInputs {
            rig: &f.rig,
            losses: &f.losses,
            joints: f.target.clone(),
            valid: f.valid.clone(),
            depth: None,
            skinning,
        };
        let (terms, step_backward) =
            step_losses(&m, theta.clone(), &inputs, &mut StepTimes::default()).unwrap();
        if std::mem::take(&mut first) {
            let v = terms.values();
            eprintln!(
                "decoder_path B={b} step 0: pose {:.6}, rigid {:.6}, non_rigid {:.6}, laplacian {:.6}",
                v.pose.unwrap_or(f64::NAN),
                v.penetration_rigid.unwrap_or(f64::NAN),
                v.penetration_non_rigid.unwrap_or(f64::NAN),
                v.laplacian.unwrap_or(f64::NAN),
            );
        }
        // theta is a constant here: the gradients are the decoder's.
        let grads = step_backward.gradients(&terms.total, &m, TrainedPart::Whole);
        let (decoder_grads, skeleton) =
            (grads.decoder.expect("the decoder trains"), grads.skeleton);
        // The full Adam step: the decoder, then the skeleton corrective's
        // own parameter group.
        let mut stepped = optim.step(1e-4, m.decoder, decoder_grads);
        if let Some(skeleton) = skeleton {
            stepped = optim.step(1e-5, stepped, skeleton);
        }
        decoder = Some(stepped);
    });
}

#[divan::bench(args = [1, 32], sample_count = 20)]
fn decode_inference(bencher: divan::Bencher, b: usize) {
    decode_inference_with(bencher, b, Kernels::Host);
}

/// [`decode_inference`] with LBS in Burn tensor ops.
#[divan::bench(args = [1, 32], sample_count = 20)]
fn decode_inference_tensor_lbs(bencher: divan::Bencher, b: usize) {
    decode_inference_with(bencher, b, Kernels::Tensor);
}

fn decode_inference_with(bencher: divan::Bencher, b: usize, skinning: Kernels) {
    let device = Device::flex();
    let f = fixture(&device, b, false);
    let theta = random_theta(b, &device);
    // The beta-only correctives are computed once, as `dhm infer` does.
    let identity = f.model.decoder.identity_correctives();
    bencher.bench_local(|| {
        let pred = f.model.decode(
            &f.rig,
            theta.clone(),
            RootMode::Identity,
            skinning,
            Some(&identity),
        );
        divan::black_box(pred.hand.vertices.into_data());
    });
}

/// [`decode_inference`] recomputing the beta-only correctives every call.
#[divan::bench(args = [1, 32], sample_count = 20)]
fn decode_inference_uncached(bencher: divan::Bencher, b: usize) {
    let device = Device::flex();
    let f = fixture(&device, b, false);
    let theta = random_theta(b, &device);
    bencher.bench_local(|| {
        let pred = f.model.decode(
            &f.rig,
            theta.clone(),
            RootMode::Identity,
            Kernels::Tensor,
            None,
        );
        divan::black_box(pred.hand.vertices.into_data());
    });
}

/// [`decode_inference`] through [`HostDecoder`]: the pose corrective, FK
/// and LBS on host buffers (identity correctives folded in once).
#[divan::bench(args = [1, 32], sample_count = 20)]
fn decode_inference_host(bencher: divan::Bencher, b: usize) {
    let device = Device::flex();
    let f = fixture(&device, b, false);
    let theta = random_theta(b, &device).try_into_vec_as::<f32>().unwrap();
    let hm = HandModel::load(&bundled_hand_model_dir()).unwrap();
    let host = HostDecoder::new(&f.model.decoder, hm.rig_data());
    bencher.bench_local(|| divan::black_box(host.decode(&theta, b, HostRoot::Identity)));
}

#[divan::bench(sample_count = 20)]
fn encoder_inference(bencher: divan::Bencher) {
    let device = Device::flex();
    let f = fixture(&device, 1, false);
    let s = f.config.examples.input;
    let img = Tensor::<4>::ones(
        [1, 3, s.height as usize, s.width as usize],
        (&device, DType::F32),
    )
    .mul_scalar(0.5);
    bencher.bench_local(|| divan::black_box(f.model.encoder.forward(img.clone()).into_data()));
}

#[divan::bench(sample_count = 5)]
fn default_preset_step(bencher: divan::Bencher) {
    let device = Device::flex().autodiff();
    let b = 8;
    let f = fixture(&device, b, true);
    let ImageSize { width, height } = f.config.examples.input;
    let r = f.config.examples.render;
    let views = f.config.examples.views;
    let mut rng = SplitMix64::new(9);
    let pixels: Vec<f32> = (0..b * 3 * (width * height) as usize)
        .map(|_| rng.uniform(0.0, 1.0) as f32)
        .collect();
    let images = Tensor::<4>::from_data(
        TensorData::new(pixels, [b, 3, height as usize, width as usize]),
        (&device, DType::F32),
    );
    // Views around the translated hand at 500 mm, 256-mm-wide field.
    let hm = HandModel::load(&bundled_hand_model_dir()).unwrap();
    let rest = hm.rig_data().rest_joint_positions();
    let centre = [rest[0][0] + 100.0, rest[0][1], rest[0][2]];
    let cameras: Vec<Vec<Camera>> = (0..b)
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
    // The model moves through the step (no second owner of its parameters,
    // so the host Adam updates them in place, as in training; a clone kept
    // here made every step copy the decoder's 77 MB of weights).
    let mut model = Some(f.model.clone());
    // Each step's phases, printed as medians once the bench is done.
    let mut phases: Vec<[f64; 7]> = Vec::new();
    bencher.bench_local(|| {
        let m = model.take().expect("model");
        let t0 = Instant::now();
        // The backbone on the host kernels, as `dhm train` runs it on the CPU.
        let (theta, backbone) = m.encoder.forward_with(images.clone(), Kernels::Host);
        let encoder_ms = ms(t0);
        let inputs = StepInputs {
            rig: &f.rig,
            losses: &f.losses,
            joints: f.target.clone(),
            valid: f.valid.clone(),
            depth: Some(DepthInputs {
                faces: &f.faces,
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
        let backward_ms = ms(t);
        let t = Instant::now();
        model = Some(apply_step(
            &mut optim,
            m,
            grads,
            f.config.optim.learning_rates_at(0),
        ));
        phases.push([
            encoder_ms,
            times.decoder_ms,
            times.render_ms,
            times.losses_ms,
            backward_ms,
            ms(t),
            ms(t0),
        ]);
    });
    let names = [
        "encoder forward",
        "decoder",
        "render",
        "losses",
        "backward (graph and backbone)",
        "Adam",
        "whole step",
    ];
    for (k, name) in names.iter().enumerate() {
        let mut v: Vec<f64> = phases.iter().map(|p| p[k]).collect();
        v.sort_by(f64::total_cmp);
        if let Some(m) = v.get(v.len() / 2) {
            eprintln!(
                "default_preset_step {name}: {m:.1} ms (median of {})",
                v.len()
            );
        }
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

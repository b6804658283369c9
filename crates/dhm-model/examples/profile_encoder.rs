//! Times the encoder's training forward + backward on the host kernels, per
//! call, for profiling (`perf record`): `cargo run --profile dev -p
//! dhm-model --example profile_encoder -- [R18|R50] [width] [side] [B] [iterations]`.

use std::time::Instant;

use burn::optim::GradientsParams;
use burn::tensor::{Device, Distribution, Tensor};
use dhm_model::nn::{EncoderHead, Kernels, PoseEncoderConfig, ResNetConfig, ResNetDepth};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg =
        |i: usize, default: usize| args.get(i).and_then(|a| a.parse().ok()).unwrap_or(default);
    let depth = match args.first().map(String::as_str) {
        Some("R50") => ResNetDepth::R50,
        _ => ResNetDepth::R18,
    };
    let (width, side, b, iterations) = (arg(1, 16), arg(2, 128), arg(3, 8), arg(4, 20));
    let kernels = if std::env::var("DHM_KERNELS").as_deref() == Ok("tensor") {
        Kernels::Tensor
    } else {
        Kernels::Host
    };
    let device = Device::flex().autodiff();
    let model = PoseEncoderConfig::new(
        ResNetConfig::new(depth).with_base_width(width),
        EncoderHead::Reference,
    )
    .init(&device);
    let x = Tensor::<4>::random([b, 3, side, side], Distribution::Uniform(0.0, 1.0), &device);
    let up = Tensor::<2>::random([b, dhm_skin::NUM_DOF], Distribution::Default, &device);
    if std::env::var("DHM_COMPARE").is_ok() {
        compare(&model, x.clone());
    }
    for i in 0..iterations {
        let t = Instant::now();
        let (theta, tape) = model.forward_with(x.clone(), kernels);
        let mut grads = (theta * up.clone()).sum().backward();
        let mut params = GradientsParams::from_module(&mut grads, &model);
        tape.register_grads(&grads, &mut params);
        println!(
            "{i}: {:.1} ms ({} gradients)",
            t.elapsed().as_secs_f64() * 1e3,
            params.len()
        );
    }
}

/// Largest relative difference of host and tensor features (a check, not a timing).
#[allow(dead_code)]
fn compare(model: &dhm_model::nn::PoseEncoder, x: Tensor<4>) {
    let (b, _) = model.backbone().forward_with(x.clone(), Kernels::Host);
    let b = b.into_data().try_into_vec::<f32>().unwrap();
    let a = model
        .backbone()
        .forward(x)
        .into_data()
        .try_into_vec::<f32>()
        .unwrap();
    let scale = a.iter().fold(0f32, |m, v| m.max(v.abs()));
    let err = a
        .iter()
        .zip(&b)
        .map(|(p, q)| (p - q).abs())
        .fold(0f32, f32::max);
    println!("features: max |diff| {err:e}, scale {scale:e}");
}

//! Times the encoder's training forward + backward on the host kernels, per
//! call, for profiling (`perf record`): `cargo run --profile dev -p
//! dhm-model --example profile_encoder -- [R18|R50] [width] [side] [B] [iterations]`;
//! `DHM_KERNELS=tensor` times Burn's convolutions instead. The host and
//! tensor paths are compared in `nn::host_backbone`'s tests.

use std::time::Instant;

use burn::optim::GradientsParams;
use burn::tensor::{Device, Distribution, Tensor};
use dhm_model::nn::{EncoderHead, PoseEncoderConfig, ResNetConfig, ResNetDepth};
use dhm_skin::Kernels;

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

//! The DeepHandMesh networks on the CPU (flex) backend, at the sizes that
//! pick the training preset:
//! - encoder inference, B = 1, 256 x 256: ResNet-18 and ResNet-50 at
//!   torchvision width (the paper reports 100 fps for the encoder on a
//!   Titan V);
//! - encoder inference on the host kernels, the same sizes;
//! - encoder forward + backward with every gradient collected, on Burn's
//!   tensor convolutions and on the host kernels: ResNet-18 width 16 at
//!   128 px, B = 8 and 16 (the default preset), ResNet-50 at 256 px,
//!   B = 4 (the paper's encoder);
//! - decoder (paper layout, V = 12,553) forward and forward + backward at
//!   B = 32.
//!
//! Every timed closure reads its result back to the host, which waits for
//! the device.
//!
//! Run: `cargo bench -p dhm-model --bench networks`

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Distribution, Tensor};
use dhm_model::nn::{
    CorrectiveSwitches, DecoderLayout, EncoderHead, HandDecoderConfig, PoseEncoder,
    PoseEncoderConfig, ResNetConfig, ResNetDepth,
};
use dhm_skin::Kernels;
use dhm_skin::NUM_DOF;

const V: usize = 12_553;
const J: usize = 22;

fn main() {
    divan::main();
}

fn encoder(depth: ResNetDepth, width: usize, device: &Device) -> PoseEncoder {
    PoseEncoderConfig::new(
        ResNetConfig::new(depth).with_base_width(width),
        EncoderHead::Reference,
    )
    .init(device)
}

fn images(b: usize, side: usize, device: &Device) -> Tensor<4> {
    Tensor::random([b, 3, side, side], Distribution::Uniform(0.0, 1.0), device)
}

/// Inference rate: one 256 x 256 image, running batch-norm statistics.
fn encoder_inference(bencher: divan::Bencher, net: &str, kernels: Kernels) {
    let depth = match net {
        "R18/w64" => ResNetDepth::R18,
        _ => ResNetDepth::R50,
    };
    let device = Device::flex();
    let model = encoder(depth, 64, &device);
    let x = images(1, 256, &device);
    bencher.bench_local(|| {
        let (theta, _) = model.forward_with(x.clone(), kernels);
        divan::black_box(theta.into_data());
    });
}

/// [`encoder_inference`] on Burn's tensor convolutions.
#[divan::bench(args = ["R18/w64", "R50/w64"], sample_count = 5, sample_size = 1)]
fn encoder_forward_b1_256px(bencher: divan::Bencher, net: &str) {
    encoder_inference(bencher, net, Kernels::Tensor);
}

/// [`encoder_inference`] on the host kernels.
#[divan::bench(args = ["R18/w64", "R50/w64"], sample_count = 10, sample_size = 1)]
fn encoder_forward_b1_256px_host(bencher: divan::Bencher, net: &str) {
    encoder_inference(bencher, net, Kernels::Host);
}

/// The encoder workloads of a training step: `(depth, width, side, B)`.
fn workload(name: &str) -> (ResNetDepth, usize, usize, usize) {
    match name {
        // The default preset's encoder.
        "R18/w16/128px/B8" => (ResNetDepth::R18, 16, 128, 8),
        "R18/w16/128px/B16" => (ResNetDepth::R18, 16, 128, 16),
        // The paper's encoder.
        "R50/w64/256px/B4" => (ResNetDepth::R50, 64, 256, 4),
        other => panic!("unknown workload {other}"),
    }
}

/// One training step's network work: forward, backward to every weight
/// (batch statistics), every gradient collected as the optimizer gets it.
fn encoder_train(bencher: divan::Bencher, name: &str, kernels: Kernels) {
    let (depth, width, side, b) = workload(name);
    let device = Device::flex().autodiff();
    let model = encoder(depth, width, &device);
    let x = images(b, side, &device);
    let up = Tensor::<2>::random([b, NUM_DOF], Distribution::Default, &device);
    bencher.bench_local(|| {
        let (theta, tape) = model.forward_with(x.clone(), kernels);
        let mut grads = (theta * up.clone()).sum().backward();
        let mut params = GradientsParams::from_module(&mut grads, &model);
        tape.register_grads(&grads, &mut params);
        divan::black_box(params.len());
    });
}

/// Burn's tensor convolutions (the wgpu/CUDA path; the CPU reference).
#[divan::bench(args = ["R18/w16/128px/B8", "R18/w16/128px/B16", "R50/w64/256px/B4"], sample_count = 3, sample_size = 1)]
fn encoder_forward_backward_tensor(bencher: divan::Bencher, name: &str) {
    encoder_train(bencher, name, Kernels::Tensor);
}

/// The host backbone kernels (the CPU training path).
#[divan::bench(args = ["R18/w16/128px/B8", "R18/w16/128px/B16", "R50/w64/256px/B4"], sample_count = 10, sample_size = 1)]
fn encoder_forward_backward_host(bencher: divan::Bencher, name: &str) {
    encoder_train(bencher, name, Kernels::Host);
}

fn decoder_inputs(b: usize, device: &Device) -> (Tensor<2>, Tensor<3>) {
    (
        Tensor::random([b, NUM_DOF], Distribution::Uniform(-1.0, 1.0), device),
        Tensor::random([b, J, 3], Distribution::Uniform(-1.0, 1.0), device),
    )
}

fn uniform_template() -> Vec<f32> {
    // Four joints per vertex, as a hand template has at most.
    let mut w = vec![0.0f32; V * J];
    for v in 0..V {
        for k in 0..4 {
            w[v * J + (v + k) % J] = 0.25;
        }
    }
    w
}

#[divan::bench(sample_count = 10)]
fn decoder_forward_b32(bencher: divan::Bencher) {
    let device = Device::flex();
    let decoder =
        HandDecoderConfig::new(DecoderLayout::Paper, V, 0).init(&uniform_template(), &device);
    let (theta, euler) = decoder_inputs(32, &device);
    bencher.bench_local(|| {
        let out = decoder.forward(theta.clone(), euler.clone());
        divan::black_box(out.pose_vertex.unwrap().into_data());
        divan::black_box(out.identity_vertex.unwrap().into_data());
    });
}

#[divan::bench(args = [false, true], sample_count = 10)]
fn decoder_forward_backward_b32(bencher: divan::Bencher, skinning_weight: bool) {
    let device = Device::flex().autodiff();
    let switches = CorrectiveSwitches {
        skinning_weight,
        ..CorrectiveSwitches::paper()
    };
    let decoder = HandDecoderConfig::new(DecoderLayout::Paper, V, 0)
        .with_correctives(switches)
        .init(&uniform_template(), &device);
    let (theta, euler) = decoder_inputs(32, &device);
    let up = Tensor::<3>::random([32, V, 3], Distribution::Default, &device);
    bencher.bench_local(|| {
        let out = decoder.forward(theta.clone(), euler.clone());
        let mut loss = (out.pose_vertex.unwrap() + out.identity_vertex.unwrap()) * up.clone();
        loss = loss + out.skeleton.unwrap().sum().reshape([1, 1, 1]);
        let mut total = loss.sum();
        if let Some(w) = out.skinning_weights {
            total = total + w.powi_scalar(2).sum();
        }
        let grads = total.backward();
        divan::black_box(grad_probe(&decoder, &grads));
    });
}

/// Reads the first parameter gradient back to the host (the backward pass
/// has then finished); returns its length.
fn grad_probe<M: Module>(module: &M, grads: &burn::tensor::Gradients) -> usize {
    struct Probe<'a>(&'a burn::tensor::Gradients, usize);
    impl burn::module::ModuleVisitor for Probe<'_> {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            if self.1 == 0
                && let Some(g) = param.val().grad(self.0)
            {
                self.1 = g.into_data().num_elements();
            }
        }
    }
    let mut probe = Probe(grads, 0);
    module.visit(&mut probe);
    assert!(probe.1 > 0, "no parameter gradient");
    probe.1
}

/// The vertex correctives' output-layer weight gradient in training,
/// `dW = h^T g` with `h: [N, 256]` (half zeros, as after the ReLU) and
/// `g: [N, 3V]`, on the host kernel (`dhm_model::nn::wide_linear`) and as a
/// flex tensor matmul (what the tensor path runs). N = 32 is the pose
/// corrective at B = 32, N = 1 the identity corrective.
mod wide_linear {
    use super::V;
    use burn::tensor::{Device, Tensor, TensorData};
    use dhm_model::nn::wide_linear::{recycle, weight_gradient};
    use dhm_skin::rng::SplitMix64;

    const K: usize = 256;
    const M: usize = 3 * V;

    fn random(len: usize, seed: u64, relu: bool) -> Vec<f32> {
        let mut rng = SplitMix64::new(seed);
        (0..len)
            .map(|_| {
                let x = rng.uniform(-1.0, 1.0) as f32;
                if relu { x.max(0.0) } else { x }
            })
            .collect()
    }

    #[divan::bench(args = [1, 32], sample_count = 20)]
    fn host_weight_gradient(bencher: divan::Bencher, n: usize) {
        let (h, g) = (random(n * K, 1, true), random(n * M, 2, false));
        bencher.bench_local(|| divan::black_box(weight_gradient(&h, &g, n, K, M)));
    }

    /// As in training: each output goes back to the pool after use (the
    /// optimizer does this), so no call pays fresh page faults.
    #[divan::bench(args = [1, 32], sample_count = 20)]
    fn host_weight_gradient_recycled(bencher: divan::Bencher, n: usize) {
        let (h, g) = (random(n * K, 1, true), random(n * M, 2, false));
        bencher.bench_local(|| recycle(divan::black_box(weight_gradient(&h, &g, n, K, M))));
    }

    #[divan::bench(args = [1, 32], sample_count = 20)]
    fn tensor_weight_gradient(bencher: divan::Bencher, n: usize) {
        let device = Device::flex();
        let tensor = |v: Vec<f32>, shape: [usize; 2]| {
            Tensor::<2>::from_data(TensorData::new(v, shape), &device)
        };
        let h = tensor(random(n * K, 1, true), [n, K]);
        let g = tensor(random(n * M, 2, false), [n, M]);
        bencher
            .bench_local(|| divan::black_box(h.clone().transpose().matmul(g.clone()).into_data()));
    }
}

//! The ResNet backbone on the host kernels of [`super::host_conv`]: every
//! convolution, batch norm, ReLU, pool and residual sum of
//! [`ResNet::forward`], channels-last, forward and backward.
//!
//! In training the backbone runs outside the autodiff graph: its pooled
//! features enter the graph as a leaf (the head stays on the graph), and
//! after the backward [`BackboneTape::register_grads`] turns the leaf's
//! gradient into the gradients of every convolution weight and batch-norm
//! scale and shift, by a hand-written backward through the recorded
//! activations (the way [`super::VertexCorrectiveTape`] handles the
//! decoder's widest layers). Batch norm follows Burn's rule: batch
//! statistics (and a running-statistics update with the layer's momentum)
//! on an autodiff device when the layer trains, running statistics
//! otherwise.
//!
//! `tests` compares values, features and every parameter gradient with
//! Burn's tensor ops (f32, ResNet-18 and ResNet-50 layer shapes) and with
//! central differences in f64.

use std::sync::Arc;

use burn::module::{ParamId, RunningState};
use burn::nn::conv::Conv2d;
use burn::nn::{BatchNorm, PaddingConfig2d};
use burn::optim::GradientsParams;
use burn::tensor::{DType, Device, Gradients, Tensor, TensorData};

use dhm_skin::host_lbs::HostFloat;

use super::host_conv::{
    ConvGeometry, PoolGeometry, Real, average_pool, average_pool_backward, channel_mean_var,
    conv_backward_of_input, conv_forward_of_input, inverse_std, max_pool, max_pool_backward,
    normalize, normalize_backward, relu_backward_in_place,
};
use super::resnet::{ResNet, ResidualBlock};

/// A float type the host backbone reads Burn tensors in.
pub(crate) trait HostElement: Real + burn::tensor::Element {
    /// Burn's dtype of this type.
    const DTYPE: DType;
    /// The values of `t` (of dtype [`Self::DTYPE`]).
    fn values_of<const D: usize>(t: Tensor<D>) -> Vec<Self>;
}

impl HostElement for f32 {
    const DTYPE: DType = DType::F32;
    fn values_of<const D: usize>(t: Tensor<D>) -> Vec<Self> {
        t.into_data()
            .try_into_vec::<f32>()
            .expect("an f32 tensor holds f32 values")
    }
}

impl HostElement for f64 {
    const DTYPE: DType = DType::F64;
    fn values_of<const D: usize>(t: Tensor<D>) -> Vec<Self> {
        t.into_data()
            .try_into_vec::<f64>()
            .expect("an f64 tensor holds f64 values")
    }
}

/// One parameter's gradient from the host backward.
pub(crate) struct HostGradient<T> {
    pub id: ParamId,
    pub values: Vec<T>,
    pub shape: Vec<usize>,
}

/// A convolution + batch norm (+ ReLU) as recorded for the backward.
struct StageRecord<T> {
    geometry: ConvGeometry,
    /// The input's patches `P(X)` when they were built whole; `None` for a
    /// 1x1 stride-1 convolution, whose patches are its input, and for
    /// patch matrices too large to keep (the backward rebuilds them a chunk
    /// of images at a time).
    patches: Option<Vec<T>>,
    input: Arc<Vec<T>>,
    /// Weights `[C_out, C_in kh kw]`.
    w: Vec<T>,
    weight: Option<ParamId>,
    /// The convolution's output (batch norm's input).
    z: Vec<T>,
    mean: Vec<f64>,
    inv_std: Vec<f64>,
    gamma_values: Vec<T>,
    batch_statistics: bool,
    gamma: Option<ParamId>,
    beta: Option<ParamId>,
    /// The output after the ReLU, when the stage has one.
    relu_out: Option<Arc<Vec<T>>>,
}

struct BlockRecord<T> {
    stages: Vec<StageRecord<T>>,
    downsample: Option<StageRecord<T>>,
    out: Arc<Vec<T>>,
}

/// Everything the backward of one host forward needs.
pub(crate) struct BackboneRecord<T> {
    stem: StageRecord<T>,
    pool: PoolGeometry,
    argmax: Vec<u32>,
    blocks: Vec<BlockRecord<T>>,
    batch: usize,
    /// `H W` of the last stage.
    final_pixels: usize,
    channels: usize,
}

/// What a stage's forward needs besides its modules.
#[derive(Clone, Copy)]
struct StageInput {
    batch: usize,
    size: [usize; 2],
    relu: bool,
    /// Record for a backward (an autodiff device).
    record: bool,
}

fn param_id<const D: usize>(p: &burn::module::Param<Tensor<D>>) -> Option<ParamId> {
    p.val().is_require_grad().then_some(p.id)
}

fn running_values<T: HostElement>(state: &RunningState<Tensor<1>>) -> Vec<f64> {
    T::values_of(state.value())
        .into_iter()
        .map(HostFloat::to_f64)
        .collect()
}

/// `running = (1 - momentum) running + momentum batch`, as Burn's batch norm.
///
/// Burn keeps a running state's pending update per thread and folds in
/// only the calling thread's before reading; these kernels run on rayon's
/// threads, a different one from step to step, so every pending update is
/// folded in first (`valid` does so for all threads). There is thus never
/// more than one pending value, and the statistics are exact and the same
/// on every run and resume.
fn update_running<T: HostElement>(state: &RunningState<Tensor<1>>, batch: &[f64], momentum: f64) {
    let _ = burn::module::Module::valid(state);
    let current = state.value();
    let device = current.device();
    let old = T::values_of(current);
    let new: Vec<T> = old
        .iter()
        .zip(batch)
        .map(|(&o, &b)| T::from_f64(o.to_f64() * (1.0 - momentum) + b * momentum))
        .collect();
    let n = new.len();
    state.update(Tensor::from_data(
        TensorData::new(new, [n]),
        (&device, T::DTYPE),
    ));
}

/// `bn(conv(x))`, ReLU'd when `input.relu`: the output `[B Ho Wo, C_out]`,
/// its spatial size and, when recording, the stage's record.
fn stage_forward<T: HostElement>(
    conv: &Conv2d,
    bn: &BatchNorm,
    x: Arc<Vec<T>>,
    input: StageInput,
) -> (Arc<Vec<T>>, [usize; 2], Option<StageRecord<T>>) {
    let [c_out, c_in, kh, kw] = conv.weight.dims();
    assert_eq!(conv.groups, 1, "host backbone: grouped convolution");
    assert_eq!(conv.dilation, [1, 1], "host backbone: dilated convolution");
    assert!(
        conv.bias.is_none(),
        "host backbone: convolution with a bias"
    );
    let PaddingConfig2d::Explicit(top, left, bottom, right) = conv.padding else {
        panic!("host backbone: explicit padding expected");
    };
    let g = ConvGeometry::new(
        input.batch,
        input.size,
        [c_in, c_out],
        [kh, kw],
        conv.stride,
        [top, left, bottom, right],
    );
    let w = T::values_of(conv.weight.val());
    let (z, p) = conv_forward_of_input(&x, &g, &w);
    let batch_statistics = input.record && bn.training.is_enabled();
    let (mean, inv_std) = if batch_statistics {
        let (mean, var) = channel_mean_var(&z, c_out);
        update_running::<T>(&bn.running_mean, &mean, bn.momentum);
        update_running::<T>(&bn.running_var, &var, bn.momentum);
        (mean, inverse_std(&var, bn.epsilon))
    } else {
        let var = running_values::<T>(&bn.running_var);
        (
            running_values::<T>(&bn.running_mean),
            inverse_std(&var, bn.epsilon),
        )
    };
    let gamma = T::values_of(bn.gamma.val());
    let beta = T::values_of(bn.beta.val());
    let y = Arc::new(normalize(&z, &mean, &inv_std, &gamma, &beta, input.relu));
    let size = [g.out_height, g.out_width];
    let record = input.record.then(|| StageRecord {
        geometry: g,
        patches: p,
        input: x,
        w,
        weight: param_id(&conv.weight),
        z,
        mean,
        inv_std,
        gamma_values: gamma,
        batch_statistics,
        gamma: param_id(&bn.gamma),
        beta: param_id(&bn.beta),
        relu_out: input.relu.then(|| y.clone()),
    });
    (y, size, record)
}

/// The gradient w.r.t. a stage's input (when `input_gradient`) from the
/// gradient `d` w.r.t. its output; its parameter gradients go to `grads`.
fn stage_backward<T: Real>(
    stage: &StageRecord<T>,
    mut d: Vec<T>,
    input_gradient: bool,
    grads: &mut Vec<HostGradient<T>>,
) -> Option<Vec<T>> {
    if let Some(out) = &stage.relu_out {
        relu_backward_in_place(&mut d, out);
    }
    let (dz, dgamma, dbeta) = normalize_backward(
        &stage.z,
        &stage.mean,
        &stage.inv_std,
        &stage.gamma_values,
        &d,
        stage.batch_statistics,
    );
    drop(d);
    let c = stage.geometry.c_out;
    for (id, values) in [(stage.gamma, dgamma), (stage.beta, dbeta)] {
        if let Some(id) = id {
            grads.push(HostGradient {
                id,
                values,
                shape: vec![c],
            });
        }
    }
    let (dw, dx) = conv_backward_of_input(
        &stage.input,
        stage.patches.as_deref(),
        &stage.geometry,
        &stage.w,
        &dz,
        input_gradient,
    );
    if let Some(id) = stage.weight {
        let g = &stage.geometry;
        grads.push(HostGradient {
            id,
            values: dw,
            shape: vec![g.c_out, g.c_in, g.kernel[0], g.kernel[1]],
        });
    }
    dx
}

fn block_forward<T: HostElement>(
    block: &ResidualBlock,
    x: Arc<Vec<T>>,
    batch: usize,
    size: [usize; 2],
    record: bool,
) -> (Arc<Vec<T>>, [usize; 2], Option<BlockRecord<T>>) {
    let mut pairs = vec![(&block.conv1, &block.bn1), (&block.conv2, &block.bn2)];
    if let (Some(c), Some(b)) = (&block.conv3, &block.bn3) {
        pairs.push((c, b));
    }
    let last = pairs.len() - 1;
    // The shortcut first, as `ResidualBlock::forward` (a lazily initialised
    // module then draws its weights in the same order on either path).
    let mut shortcut_size = None;
    let (shortcut, downsample) = match &block.downsample {
        Some((conv, bn)) => {
            let input = StageInput {
                batch,
                size,
                relu: false,
                record,
            };
            let (out, out_size, rec) = stage_forward(conv, bn, x.clone(), input);
            shortcut_size = Some(out_size);
            (out, rec)
        }
        None => (x.clone(), None),
    };
    let (mut y, mut s) = (x, size);
    let mut stages = Vec::with_capacity(pairs.len());
    for (i, (conv, bn)) in pairs.into_iter().enumerate() {
        let input = StageInput {
            batch,
            size: s,
            relu: i < last,
            record,
        };
        let (out, out_size, rec) = stage_forward(conv, bn, y, input);
        (y, s) = (out, out_size);
        stages.extend(rec);
    }
    assert!(
        shortcut_size.is_none_or(|size| size == s),
        "host backbone: shortcut size"
    );
    assert_eq!(y.len(), shortcut.len(), "host backbone: residual sizes");
    let mut out = Arc::try_unwrap(y).unwrap_or_else(|shared| (*shared).clone());
    for (o, &v) in out.iter_mut().zip(shortcut.iter()) {
        let sum = *o + v;
        *o = if sum > T::ZERO { sum } else { T::ZERO };
    }
    let out = Arc::new(out);
    let rec = record.then(|| BlockRecord {
        stages,
        downsample,
        out: out.clone(),
    });
    (out, s, rec)
}

fn block_backward<T: Real>(
    block: &BlockRecord<T>,
    mut d: Vec<T>,
    grads: &mut Vec<HostGradient<T>>,
) -> Vec<T> {
    relu_backward_in_place(&mut d, &block.out);
    let shortcut = match &block.downsample {
        Some(stage) => {
            stage_backward(stage, d.clone(), true, grads).expect("an input gradient was asked for")
        }
        None => d.clone(),
    };
    for stage in block.stages.iter().rev() {
        d = stage_backward(stage, d, true, grads).expect("an input gradient was asked for");
    }
    for (a, b) in d.iter_mut().zip(shortcut) {
        *a += b;
    }
    d
}

/// NCHW tensor values as channel-major `[C, B, H, W]`.
fn channel_major<T: Real>(x: &[T], [b, c, h, w]: [usize; 4]) -> Vec<T> {
    let plane = h * w;
    let mut out = Vec::with_capacity(x.len());
    for ci in 0..c {
        for bi in 0..b {
            out.extend_from_slice(&x[(bi * c + ci) * plane..][..plane]);
        }
    }
    out
}

/// The pooled features `[B, C]` of `images` (`[B, 3, H, W]`) on the host
/// and, when `record`, what their backward needs.
pub(crate) fn backbone_forward<T: HostElement>(
    net: &ResNet,
    images: Tensor<4>,
    record: bool,
) -> (Vec<T>, Option<BackboneRecord<T>>) {
    let [batch, c, h, w] = images.dims();
    let x = Arc::new(channel_major(&T::values_of(images), [batch, c, h, w]));
    let stem_input = StageInput {
        batch,
        size: [h, w],
        relu: true,
        record,
    };
    let (y, size, stem) = stage_forward(&net.conv1, &net.bn1, x, stem_input);
    let mp = &net.maxpool;
    let PaddingConfig2d::Explicit(top, left, bottom, right) = mp.padding else {
        panic!("host backbone: explicit max-pool padding expected");
    };
    assert!(
        top == bottom && left == right && mp.dilation == [1, 1] && !mp.ceil_mode,
        "host backbone: symmetric floor-mode max pool expected"
    );
    let channels0 = net.conv1.weight.dims()[0];
    let pool = PoolGeometry::new(
        batch,
        size,
        channels0,
        mp.kernel_size,
        mp.stride,
        [top, left],
    );
    let (pooled, argmax) = max_pool(&y, &pool);
    drop(y);
    let (mut x, mut size) = (Arc::new(pooled), [pool.out_height, pool.out_width]);
    let mut blocks = Vec::new();
    for block in net.blocks() {
        let (out, s, rec) = block_forward(block, x, batch, size, record);
        (x, size) = (out, s);
        blocks.extend(rec);
    }
    let channels = x.len() / (batch * size[0] * size[1]);
    let features = average_pool(&x, batch, channels);
    let record = stem.map(|stem| BackboneRecord {
        stem,
        pool,
        argmax,
        blocks,
        batch,
        final_pixels: size[0] * size[1],
        channels,
    });
    (features, record)
}

/// The parameter gradients of a loss whose gradient w.r.t. the features of
/// [`backbone_forward`] is `df` (`[B, C]`).
pub(crate) fn backbone_backward<T: Real>(
    record: &BackboneRecord<T>,
    df: &[T],
) -> Vec<HostGradient<T>> {
    let mut grads = Vec::new();
    let mut d = average_pool_backward(df, record.batch, record.final_pixels, record.channels);
    for block in record.blocks.iter().rev() {
        d = block_backward(block, d, &mut grads);
    }
    let d = max_pool_backward(&d, &record.argmax, &record.pool);
    // The images need no gradient.
    stage_backward(&record.stem, d, false, &mut grads);
    grads
}

/// The host backbone's part of a training step's backward (see the
/// [module docs](self)); empty when the backbone ran as tensor ops.
#[derive(Default)]
#[must_use = "without register_grads the backbone gets no gradients"]
pub struct BackboneTape {
    host: Option<(Tensor<2>, BackboneRecord<f32>)>,
}

impl std::fmt::Debug for BackboneTape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BackboneTape")
            .field("host", &self.host.is_some())
            .finish()
    }
}

impl BackboneTape {
    /// Whether the backbone ran on the host and its gradients come from
    /// [`Self::register_grads`].
    pub fn is_host(&self) -> bool {
        self.host.is_some()
    }

    /// Registers in `params` the gradients of the backbone's parameters
    /// from the gradient of its feature leaf in `grads` (nothing when the
    /// tape is empty or the loss did not reach the features).
    pub fn register_grads(&self, grads: &Gradients, params: &mut GradientsParams) {
        let Some((leaf, record)) = &self.host else {
            return;
        };
        let Some(g) = leaf.grad(grads) else {
            return;
        };
        let device: Device = g.device();
        let df = f32::values_of(g);
        for grad in rayon::scope(|_| backbone_backward(record, &df)) {
            let data = TensorData::new(grad.values, grad.shape.clone());
            match grad.shape.len() {
                1 => params.register(grad.id, Tensor::<1>::from_data(data, (&device, DType::F32))),
                4 => params.register(grad.id, Tensor::<4>::from_data(data, (&device, DType::F32))),
                n => unreachable!("backbone parameters have rank 1 or 4, not {n}"),
            }
        }
    }
}

impl ResNet {
    /// The backbone on the host kernels: on an autodiff device the
    /// features are a leaf of the graph whose backbone gradients come from
    /// the returned tape; elsewhere plain features with running
    /// statistics. `None` when the host kernels do not cover the input
    /// (not f32, or images that need a gradient).
    ///
    /// # Shapes
    /// - `images`: `[B, 3, H, W]` -> `[B, feature_dim]`
    pub(crate) fn forward_host(&self, images: &Tensor<4>) -> Option<(Tensor<2>, BackboneTape)> {
        if images.dtype() != DType::F32 || self.float_dtype() != DType::F32 {
            return None;
        }
        if images.is_require_grad() {
            return None;
        }
        let device = images.device();
        let training = device.is_autodiff();
        let [b, _, _, _] = images.dims();
        // Inside the pool, the kernels' parallel loops start on a worker
        // instead of each waking the pool from outside.
        let (features, record) =
            rayon::scope(|_| backbone_forward::<f32>(self, images.clone(), training));
        let n = features.len() / b.max(1);
        let t = Tensor::<2>::from_data(TensorData::new(features, [b, n]), (&device, DType::F32));
        Some(match record {
            Some(record) => {
                let leaf = t.require_grad();
                (
                    leaf.clone(),
                    BackboneTape {
                        host: Some((leaf, record)),
                    },
                )
            }
            None => (t, BackboneTape::default()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::resnet::{ResNetConfig, ResNetDepth};
    use crate::nn::test_util::{ToF64, float_paths, param_grad, values};
    use burn::module::{Module, ModuleMapper, Param};
    use burn::tensor::Distribution;

    /// Random batch-norm scales and shifts (init has 1 and 0, which hide
    /// mistakes), and non-trivial running statistics.
    struct Perturb(dhm_skin::rng::SplitMix64);

    impl ModuleMapper for Perturb {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let rng = &mut self.0;
            param.map(|t| {
                let (grad, device, shape) = (t.is_require_grad(), t.device(), t.shape());
                // Every value comes from the test's own generator (He-uniform
                // bounds for weights, offsets for the norms' vectors), so the
                // network does not depend on draws other tests make from the
                // backend's global generator at the same time.
                let dims = shape.clone().dims::<D>();
                let fan_in: usize = match D {
                    1 => 1,
                    2 => dims[0],
                    _ => dims[1..].iter().product(),
                };
                let bound = (6.0f64 / fan_in as f64).sqrt();
                let v: Vec<f32> = values(t)
                    .iter()
                    .map(|&v| match D {
                        1 => (v + rng.uniform(0.2, 0.8)) as f32,
                        _ => rng.uniform(-bound, bound) as f32,
                    })
                    .collect();
                Tensor::from_data(TensorData::new(v, shape), (&device, DType::F32))
                    .set_require_grad(grad)
            })
        }
    }

    fn net(depth: ResNetDepth, width: usize, device: &Device, seed: u64) -> ResNet {
        device.seed(seed);
        ResNetConfig::new(depth)
            .with_base_width(width)
            .init(device)
            .map(&mut Perturb(dhm_skin::rng::SplitMix64::new(seed)))
    }

    fn max_abs(v: &[f64]) -> f64 {
        v.iter().fold(1e-12, |m, x| m.max(x.abs()))
    }

    /// Host and tensor backbones on the same weights and images: features,
    /// every parameter gradient and the running statistics after one
    /// training forward, for ResNet-18 and ResNet-50 (every block shape,
    /// strides and downsamples), and features with running statistics.
    #[test]
    fn host_backbone_equals_tensor_ops() {
        for (depth, width, side, b) in [(ResNetDepth::R18, 4, 40, 2), (ResNetDepth::R50, 2, 36, 3)]
        {
            let device = Device::flex().autodiff();
            let a = net(depth, width, &device, 11);
            let h = a.clone();
            let images = Tensor::<4>::random(
                [b, 3, side, side - 3],
                Distribution::Uniform(0.0, 1.0),
                &device,
            );
            let up = Tensor::<2>::random(
                [b, a.feature_dim()],
                Distribution::Uniform(-1.0, 1.0),
                &device,
            );

            let tensor_features = a.forward(images.clone());
            let ga = (tensor_features.clone() * up.clone()).sum().backward();
            let (host_features, tape) = h.forward_host(&images).expect("f32 images");
            assert!(tape.is_host());
            let gh = (host_features.clone() * up.clone()).sum().backward();
            let mut params = GradientsParams::new();
            tape.register_grads(&gh, &mut params);

            let (ft, fh) = (values(tensor_features), values(host_features));
            let scale = max_abs(&ft);
            for (p, q) in ft.iter().zip(&fh) {
                assert!(
                    (p - q).abs() <= 2e-5 * scale,
                    "{depth:?} features: {p} vs {q}"
                );
            }
            let mut checked = 0;
            for (path, _) in float_paths(&a) {
                if path.contains("running") {
                    continue;
                }
                let want =
                    param_grad(&a, &path, &ga).unwrap_or_else(|| panic!("{path}: tensor gradient"));
                let got = host_param_grad(&h, &path, &params)
                    .unwrap_or_else(|| panic!("{path}: host gradient"));
                let scale = max_abs(&want);
                for (i, (p, q)) in want.iter().zip(&got).enumerate() {
                    assert!(
                        (p - q).abs() <= 1e-3 * scale,
                        "{depth:?} {path}[{i}]: tensor {p} vs host {q} (scale {scale})"
                    );
                }
                checked += 1;
            }
            assert!(checked > 20, "{checked} gradients checked");
            // Running statistics moved identically.
            let stats = |n: &ResNet| -> Vec<f64> {
                [
                    &n.bn1.running_mean,
                    &n.bn1.running_var,
                    &n.layer4.last().unwrap().bn2.running_var,
                ]
                .iter()
                .flat_map(|s| values(s.value_sync()))
                .collect()
            };
            let (sa, sh) = (stats(&a), stats(&h));
            for (p, q) in sa.iter().zip(&sh) {
                assert!(
                    (p - q).abs() <= 1e-4 * (1.0 + p.abs()),
                    "{depth:?} running statistics: {p} vs {q}"
                );
            }
            // Inference: running statistics on a plain device.
            let (va, vh) = (a.valid(), h.valid());
            let plain_images = images.inner();
            let want = values(va.forward(plain_images.clone()));
            let (got, tape) = vh.forward_host(&plain_images).expect("f32 images");
            assert!(!tape.is_host());
            let got = values(got);
            let scale = max_abs(&want);
            for (p, q) in want.iter().zip(&got) {
                assert!(
                    (p - q).abs() <= 2e-5 * scale,
                    "{depth:?} inference features: {p} vs {q}"
                );
            }
        }
    }

    /// Burn initialises parameters lazily, on first use: the host path
    /// touches the weights in the tensor path's order, so a fresh model
    /// gets the same weights whichever path runs it first.
    #[test]
    fn lazy_initialisation_does_not_depend_on_the_kernels() {
        let fresh = || {
            let device = Device::flex().autodiff();
            device.seed(21);
            ResNetConfig::new(ResNetDepth::R18)
                .with_base_width(2)
                .init(&device)
        };
        let device = Device::flex().autodiff();
        let images = Tensor::<4>::ones([1, 3, 24, 24], &device);
        let w = |n: &ResNet| values(n.layer3[0].downsample.as_ref().unwrap().0.weight.val());
        // The seeded generator is global to the backend and other tests of
        // this process draw from it concurrently: an attempt in which a
        // second tensor-path model (`c`) differs from the first was
        // disturbed and is repeated. A host path that touched the weights
        // in another order would fail every attempt.
        for _ in 0..8 {
            let a = fresh();
            let tensor_first = values(a.forward(images.clone()));
            let b = fresh();
            let (host_first, _tape) = b.forward_host(&images).expect("f32 images");
            let host_first = values(host_first);
            let c = fresh();
            let _ = c.forward(images.clone());
            if w(&a) != w(&c) {
                continue;
            }
            assert_eq!(w(&a), w(&b));
            for (p, q) in tensor_first.iter().zip(&host_first) {
                assert!((p - q).abs() <= 1e-5 * (1.0 + p.abs()), "{p} vs {q}");
            }
            return;
        }
        panic!("every attempt was disturbed by concurrent draws from the generator");
    }

    /// The gradient registered for the parameter at `path`.
    fn host_param_grad(net: &ResNet, path: &str, params: &GradientsParams) -> Option<Vec<f64>> {
        let id = float_paths_with_ids(net)
            .into_iter()
            .find(|(p, _)| p == path)
            .map(|(_, id)| id)?;
        // Convolution weights are the rank-4 parameters.
        let conv =
            path.ends_with(".weight") && (path.contains("conv") || path.contains("downsample.0"));
        if conv {
            params.get::<4>(id).map(values)
        } else {
            params.get::<1>(id).map(values)
        }
    }

    fn float_paths_with_ids(net: &ResNet) -> Vec<(String, ParamId)> {
        struct Ids(Vec<String>, Vec<(String, ParamId)>);
        impl burn::module::ModuleVisitor for Ids {
            fn enter_module(&mut self, name: &str, _: &str) {
                self.0.push(name.to_string());
            }
            fn exit_module(&mut self, _: &str, _: &str) {
                self.0.pop();
            }
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                self.1.push((self.0.join("."), param.id));
            }
        }
        let mut ids = Ids(Vec::new(), Vec::new());
        net.visit(&mut ids);
        ids.1
    }

    /// The f64 host backward against central differences of the f64 host
    /// forward (batch statistics), for entries of every parameter kind.
    #[test]
    fn host_backbone_gradients_match_central_differences_f64() {
        for depth in [ResNetDepth::R18, ResNetDepth::R50] {
            let device = Device::flex().autodiff();
            let n = net(depth, 2, &device, 13).map(&mut ToF64);
            let mut rng = dhm_skin::rng::SplitMix64::new(17);
            let (b, side) = (2, 20);
            let image: Vec<f64> = (0..b * 3 * side * side)
                .map(|_| rng.uniform(0.0, 1.0))
                .collect();
            let images = Tensor::<4>::from_data(
                TensorData::new(image, [b, 3, side, side]),
                (&device, DType::F64),
            );
            let up: Vec<f64> = (0..b * n.feature_dim())
                .map(|_| rng.uniform(-1.0, 1.0))
                .collect();
            let loss = |net: &ResNet| -> f64 {
                let (f, _) = backbone_forward::<f64>(net, images.clone(), true);
                f.iter().zip(&up).map(|(a, b)| a * b).sum()
            };
            let (_, record) = backbone_forward::<f64>(&n, images.clone(), true);
            let grads = backbone_backward(&record.expect("recorded"), &up);
            let ids = float_paths_with_ids(&n);
            let mut checked = 0;
            for (path, count) in float_paths(&n) {
                if path.contains("running")
                    || !(path.starts_with("conv1")
                        || path.starts_with("bn1")
                        || path.starts_with("layer2.0")
                        || path.starts_with("layer4.1"))
                {
                    continue;
                }
                let id = ids.iter().find(|(p, _)| *p == path).unwrap().1;
                let analytic = &grads
                    .iter()
                    .find(|g| g.id == id)
                    .unwrap_or_else(|| panic!("{path}: no gradient"))
                    .values;
                for k in 0..3 {
                    let index = (k * 7919 + 5) % count;
                    let eval = |delta: f64| loss(&nudged(&n, &path, index, delta));
                    // Richardson-extrapolated central difference: batch
                    // normalisation over two images makes the deep ResNet-50
                    // strongly curved in the stem's weights, and a plain
                    // central difference at h = 1e-6 is off by ~1e-5
                    // relative from its h^2 term alone.
                    let central = |h: f64| (eval(h) - eval(-h)) / (2.0 * h);
                    let h = 2e-6;
                    let numeric = (4.0 * central(h / 2.0) - central(h)) / 3.0;
                    let a = analytic[index];
                    assert!(
                        (a - numeric).abs() <= 1e-5 * (1.0 + numeric.abs()),
                        "{depth:?} {path}[{index}]: host {a}, central difference {numeric}"
                    );
                    checked += 1;
                }
            }
            assert!(checked >= 30, "{depth:?}: {checked} entries checked");
        }
    }

    /// A copy of `net` with entry `index` of the parameter at `path` moved
    /// by `delta`.
    fn nudged(net: &ResNet, path: &str, index: usize, delta: f64) -> ResNet {
        struct Nudge<'a>(Vec<String>, &'a str, usize, f64);
        impl ModuleMapper for Nudge<'_> {
            fn enter_module(&mut self, name: &str, _: &str) {
                self.0.push(name.to_string());
            }
            fn exit_module(&mut self, _: &str, _: &str) {
                self.0.pop();
            }
            fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
                if self.0.join(".") != self.1 {
                    return param;
                }
                let (index, delta) = (self.2, self.3);
                param.map(|t| {
                    let (shape, device) = (t.shape(), t.device());
                    let mut data = values(t);
                    data[index] += delta;
                    Tensor::from_data(TensorData::new(data, shape), (&device, DType::F64))
                })
            }
        }
        net.clone().map(&mut Nudge(Vec::new(), path, index, delta))
    }

    #[test]
    fn running_statistics_are_exact_when_each_update_runs_on_another_thread() {
        let device = burn::tensor::Device::default();
        let state = RunningState::new(Tensor::<1>::from_data(
            TensorData::new(vec![1.0f64, 2.0], [2]),
            (&device, DType::F64),
        ));
        let mut expected = [1.0f64, 2.0];
        for batch in [[3.0, 5.0], [7.0, -1.0], [0.5, 0.25]] {
            // Each update from a fresh thread, as rayon's workers differ per
            // step, with nothing reading the state in between.
            std::thread::scope(|scope| {
                scope.spawn(|| update_running::<f64>(&state, &batch, 0.1));
            });
            for i in 0..2 {
                expected[i] = 0.9 * expected[i] + 0.1 * batch[i];
            }
        }
        let got = f64::values_of(state.valid().value());
        for i in 0..2 {
            assert!(
                (got[i] - expected[i]).abs() < 1e-12,
                "{got:?} vs {expected:?}"
            );
        }
    }
}

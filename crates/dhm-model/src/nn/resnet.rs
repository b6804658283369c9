//! ResNet-18/34/50 backbones with the module layout and parameter names of
//! torchvision (`conv1`, `bn1`, `layer1.0.conv1`, `layer2.0.downsample.0`,
//! ...), so ImageNet weights load by name ([`crate::nn::pretrained`]).
//!
//! The classifier (`fc`) is not part of the backbone: [`ResNet::forward`]
//! ends at the global average pool. ResNet-50 uses the "v1.5" bottleneck
//! (the stride sits on the 3x3 convolution, as in torchvision).
//! `base_width` scales the channels of every stage (64 is torchvision's
//! network; 16 or 32 give small CPU presets with the same topology).

use std::f64::consts::SQRT_2;

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Initializer, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, assert_shape};

use super::host_backbone::BackboneTape;
use dhm_skin::Kernels;

/// Which ResNet: the number of blocks per stage and the block type.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum ResNetDepth {
    /// ResNet-18: basic blocks, `[2, 2, 2, 2]`.
    R18,
    /// ResNet-34: basic blocks, `[3, 4, 6, 3]`.
    R34,
    /// ResNet-50: bottleneck blocks (expansion 4), `[3, 4, 6, 3]`.
    R50,
}

impl ResNetDepth {
    /// Residual blocks in `layer1..layer4`.
    pub fn blocks_per_stage(self) -> [usize; 4] {
        match self {
            Self::R18 => [2, 2, 2, 2],
            Self::R34 | Self::R50 => [3, 4, 6, 3],
        }
    }

    /// Whether the blocks are bottlenecks (1x1, 3x3, 1x1) rather than basic
    /// blocks (3x3, 3x3).
    pub fn is_bottleneck(self) -> bool {
        matches!(self, Self::R50)
    }

    /// Output channels of a block relative to its `planes` (1 or 4).
    pub fn expansion(self) -> usize {
        if self.is_bottleneck() { 4 } else { 1 }
    }
}

/// Configuration of a [`ResNet`] backbone.
#[derive(Config, Debug)]
pub struct ResNetConfig {
    /// Depth and block type.
    pub depth: ResNetDepth,
    /// Channels of the stem and of `layer1`'s planes; stage `k` has
    /// `base_width * 2^k` planes. 64 is torchvision's network.
    #[config(default = 64)]
    pub base_width: usize,
}

impl ResNetConfig {
    /// Length of the pooled feature vector: `8 * base_width * expansion`
    /// (512 for ResNet-18/34, 2048 for ResNet-50 at width 64).
    pub fn feature_dim(&self) -> usize {
        8 * self.base_width * self.depth.expansion()
    }

    /// Builds the backbone with torchvision's initialisation: convolutions
    /// Kaiming-normal in fan-out mode (gain sqrt 2), batch norms weight 1
    /// and bias 0.
    ///
    /// # Panics
    /// If `base_width` is zero (a configuration bug).
    pub fn init(&self, device: &Device) -> ResNet {
        assert!(self.base_width > 0, "ResNetConfig: base_width must be > 0");
        let w = self.base_width;
        let expansion = self.depth.expansion();
        let mut in_channels = w;
        let mut stages: Vec<Vec<ResidualBlock>> = Vec::with_capacity(4);
        for (stage, &blocks) in self.depth.blocks_per_stage().iter().enumerate() {
            let planes = w << stage;
            let stride = if stage == 0 { 1 } else { 2 };
            let mut layer = Vec::with_capacity(blocks);
            for b in 0..blocks {
                let block_stride = if b == 0 { stride } else { 1 };
                layer.push(ResidualBlock::new(
                    in_channels,
                    planes,
                    block_stride,
                    self.depth.is_bottleneck(),
                    device,
                ));
                in_channels = planes * expansion;
            }
            stages.push(layer);
        }
        let mut stages = stages.into_iter();
        let mut next = || stages.next().expect("four stages");
        ResNet {
            conv1: conv(3, w, 7, 2, 3, device),
            bn1: batch_norm(w, device),
            maxpool: MaxPool2dConfig::new([3, 3])
                .with_strides([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(),
            layer1: next(),
            layer2: next(),
            layer3: next(),
            layer4: next(),
            feature_dim: self.feature_dim(),
        }
    }
}

/// A convolution without bias, torchvision style.
fn conv(
    c_in: usize,
    c_out: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
    device: &Device,
) -> Conv2d {
    Conv2dConfig::new([c_in, c_out], [kernel, kernel])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(
            padding, padding, padding, padding,
        ))
        .with_bias(false)
        .with_initializer(Initializer::KaimingNormal {
            gain: SQRT_2,
            fan_out_only: true,
        })
        .init(device)
}

fn batch_norm(channels: usize, device: &Device) -> BatchNorm {
    // torchvision's defaults: eps 1e-5, momentum 0.1 (also Burn's).
    BatchNormConfig::new(channels).init(device)
}

/// One residual block, basic (`conv3`/`bn3` absent) or bottleneck.
///
/// A single struct for both so the parameter paths are exactly torchvision's
/// (`layerN.M.conv1.weight`, `layerN.M.downsample.0.weight`, ...); an enum
/// would put its variant name into every path.
#[derive(Module, Debug)]
pub struct ResidualBlock {
    pub(crate) conv1: Conv2d,
    pub(crate) bn1: BatchNorm,
    pub(crate) conv2: Conv2d,
    pub(crate) bn2: BatchNorm,
    pub(crate) conv3: Option<Conv2d>,
    pub(crate) bn3: Option<BatchNorm>,
    /// 1x1 convolution + batch norm on the shortcut when the block changes
    /// resolution or width; paths `downsample.0.*` and `downsample.1.*`.
    pub(crate) downsample: Option<(Conv2d, BatchNorm)>,
}

impl ResidualBlock {
    fn new(
        in_channels: usize,
        planes: usize,
        stride: usize,
        bottleneck: bool,
        device: &Device,
    ) -> Self {
        let expansion = if bottleneck { 4 } else { 1 };
        let out_channels = planes * expansion;
        let downsample = (stride != 1 || in_channels != out_channels).then(|| {
            (
                conv(in_channels, out_channels, 1, stride, 0, device),
                batch_norm(out_channels, device),
            )
        });
        if bottleneck {
            Self {
                conv1: conv(in_channels, planes, 1, 1, 0, device),
                bn1: batch_norm(planes, device),
                conv2: conv(planes, planes, 3, stride, 1, device),
                bn2: batch_norm(planes, device),
                conv3: Some(conv(planes, out_channels, 1, 1, 0, device)),
                bn3: Some(batch_norm(out_channels, device)),
                downsample,
            }
        } else {
            Self {
                conv1: conv(in_channels, planes, 3, stride, 1, device),
                bn1: batch_norm(planes, device),
                conv2: conv(planes, planes, 3, 1, 1, device),
                bn2: batch_norm(planes, device),
                conv3: None,
                bn3: None,
                downsample,
            }
        }
    }

    /// `relu(F(x) + shortcut(x))`.
    ///
    /// # Shapes
    /// - `x`: `[B, C_in, H, W]` -> `[B, C_out, H / stride, W / stride]`
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let shortcut = match &self.downsample {
            Some((conv, bn)) => bn.forward(conv.forward(x.clone())),
            None => x.clone(),
        };
        let mut y = relu(self.bn1.forward(self.conv1.forward(x)));
        y = self.bn2.forward(self.conv2.forward(y));
        if let (Some(conv3), Some(bn3)) = (&self.conv3, &self.bn3) {
            y = bn3.forward(conv3.forward(relu(y)));
        }
        relu(y + shortcut)
    }
}

/// A ResNet backbone without its classifier: stem (7x7/2 convolution,
/// batch norm, ReLU, 3x3/2 max pool), four residual stages, global average
/// pool.
#[derive(Module, Debug)]
pub struct ResNet {
    pub(crate) conv1: Conv2d,
    pub(crate) bn1: BatchNorm,
    pub(crate) maxpool: MaxPool2d,
    pub(crate) layer1: Vec<ResidualBlock>,
    pub(crate) layer2: Vec<ResidualBlock>,
    pub(crate) layer3: Vec<ResidualBlock>,
    pub(crate) layer4: Vec<ResidualBlock>,
    feature_dim: usize,
}

impl ResNet {
    /// Pooled features of a batch of images.
    ///
    /// Batch norm uses batch statistics (and updates its running
    /// statistics) on an autodiff device, running statistics on a plain
    /// device (Burn's rule; `Module::valid` or `freeze` also select them).
    ///
    /// # Shapes
    /// - `images`: `[B, 3, H, W]`, `H, W >= 1`
    /// - returns `[B, feature_dim]`
    pub fn forward(&self, images: Tensor<4>) -> Tensor<2> {
        assert_shape!(images, [_, 3, _, _]);
        self.forward_tensor(images)
    }

    /// [`Self::forward`] on `kernels`: Burn's tensor ops, or the host
    /// kernels of [`crate::nn::host_backbone`] for f32 images that need no
    /// gradient (other inputs take the tensor ops). The same values up to
    /// f32 rounding. On an autodiff device with host kernels the features
    /// are a leaf: the backbone's parameter gradients come from the
    /// returned tape's [`BackboneTape::register_grads`]; otherwise the tape
    /// is empty and the gradients flow through the graph.
    ///
    /// # Shapes
    /// - `images`: `[B, 3, H, W]`, `H, W >= 1`
    /// - returns `[B, feature_dim]`
    pub fn forward_with(&self, images: Tensor<4>, kernels: Kernels) -> (Tensor<2>, BackboneTape) {
        assert_shape!(images, [_, 3, _, _]);
        if kernels == Kernels::Host
            && let Some(out) = self.forward_host(&images)
        {
            return out;
        }
        (self.forward_tensor(images), BackboneTape::default())
    }

    fn forward_tensor(&self, images: Tensor<4>) -> Tensor<2> {
        let mut x = relu(self.bn1.forward(self.conv1.forward(images)));
        x = self.maxpool.forward(x);
        for block in self.blocks() {
            x = block.forward(x);
        }
        let [b, c, h, w] = x.dims();
        x.reshape([b, c, h * w]).mean_dim(2).reshape([b, c])
    }

    /// The residual blocks of `layer1..layer4`, in order.
    pub(crate) fn blocks(&self) -> impl Iterator<Item = &ResidualBlock> {
        self.layer1
            .iter()
            .chain(&self.layer2)
            .chain(&self.layer3)
            .chain(&self.layer4)
    }

    /// Length of the feature vector [`forward`](Self::forward) returns.
    pub fn feature_dim(&self) -> usize {
        self.feature_dim
    }

    /// The float dtype of the weights (that of `conv1.weight`).
    pub(crate) fn float_dtype(&self) -> burn::tensor::DType {
        self.conv1.weight.val().dtype()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::{ModuleVisitor, Param};
    use burn::tensor::{Distribution, TensorData};

    /// Counts the trainable float parameters (not the batch-norm running
    /// statistics, which are buffers in torchvision's count too).
    struct TrainableCounter(usize);

    impl ModuleVisitor for TrainableCounter {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if param.val().is_require_grad() {
                self.0 += param.lazy_shape().num_elements();
            }
        }
    }

    fn trainable_params(module: &ResNet) -> usize {
        let mut counter = TrainableCounter(0);
        module.visit(&mut counter);
        counter.0
    }

    #[test]
    fn parameter_counts_equal_torchvision_without_fc() {
        // torchvision's resnet{18,34,50} parameter counts minus fc
        // (512*1000+1000, 512*1000+1000, 2048*1000+1000).
        let device = Device::flex().autodiff();
        for (depth, expected) in [
            (ResNetDepth::R18, 11_176_512),
            (ResNetDepth::R34, 21_284_672),
            (ResNetDepth::R50, 23_508_032),
        ] {
            let net = ResNetConfig::new(depth).init(&device);
            assert_eq!(trainable_params(&net), expected, "{depth:?}");
        }
    }

    #[test]
    fn output_shapes_for_depths_and_widths() {
        let device = Device::flex();
        for depth in [ResNetDepth::R18, ResNetDepth::R34, ResNetDepth::R50] {
            for width in [8, 16] {
                let config = ResNetConfig::new(depth).with_base_width(width);
                let net = config.init(&device);
                // 40 x 33: odd sizes exercise the floor of every stride.
                let images = Tensor::<4>::random([2, 3, 40, 33], Distribution::Default, &device);
                let features = net.forward(images);
                assert_eq!(
                    features.dims(),
                    [2, config.feature_dim()],
                    "{depth:?} w{width}"
                );
                assert_eq!(net.feature_dim(), config.feature_dim());
            }
        }
        assert_eq!(ResNetConfig::new(ResNetDepth::R50).feature_dim(), 2048);
        assert_eq!(ResNetConfig::new(ResNetDepth::R34).feature_dim(), 512);
    }

    #[test]
    fn torchvision_parameter_paths() {
        let device = Device::flex();
        let net = ResNetConfig::new(ResNetDepth::R50)
            .with_base_width(8)
            .init(&device);
        let mut names = Vec::new();
        struct Names<'a>(&'a mut Vec<String>, Vec<String>);
        impl ModuleVisitor for Names<'_> {
            fn enter_module(&mut self, name: &str, _: &str) {
                self.1.push(name.to_string());
            }
            fn exit_module(&mut self, _: &str, _: &str) {
                self.1.pop();
            }
            fn visit_float<const D: usize>(&mut self, _: &Param<Tensor<D>>) {
                self.0.push(self.1.join("."));
            }
        }
        net.visit(&mut Names(&mut names, Vec::new()));
        for expected in [
            "conv1.weight",
            "bn1.gamma",
            "bn1.running_var",
            "layer1.0.downsample.0.weight",
            "layer1.0.downsample.1.running_mean",
            "layer3.5.conv3.weight",
            "layer4.2.bn3.beta",
        ] {
            assert!(names.iter().any(|n| n == expected), "missing {expected}");
        }
        assert!(!names.iter().any(|n| n.contains("conv1.bias")));
    }

    /// The spatial pipeline matches torchvision's sizes: 256 -> 128 (conv1)
    /// -> 64 (maxpool) -> 64, 32, 16, 8.
    #[test]
    fn stem_and_stage_resolutions() {
        let device = Device::flex();
        let net = ResNetConfig::new(ResNetDepth::R18)
            .with_base_width(4)
            .init(&device);
        let x = Tensor::<4>::zeros([1, 3, 256, 256], &device);
        let x = net.conv1.forward(x);
        assert_eq!(x.dims(), [1, 4, 128, 128]);
        let mut x = net.maxpool.forward(x);
        assert_eq!(x.dims(), [1, 4, 64, 64]);
        for (layer, side) in [
            (&net.layer1, 64),
            (&net.layer2, 32),
            (&net.layer3, 16),
            (&net.layer4, 8),
        ] {
            for block in layer {
                x = block.forward(x);
            }
            assert_eq!(x.dims()[2..], [side, side]);
        }
    }

    /// Batch norm normalises with the batch on an autodiff device (so a
    /// sample's output depends on its batch-mates and the running statistics
    /// move) and with the running statistics on a plain device.
    #[test]
    fn batch_norm_statistics_follow_the_device() {
        let config = ResNetConfig::new(ResNetDepth::R18).with_base_width(4);
        let sample = |seed: u64| {
            let mut rng = dhm_skin::rng::SplitMix64::new(seed);
            (0..3 * 24 * 24)
                .map(|_| rng.uniform(0.0, 1.0) as f32)
                .collect::<Vec<_>>()
        };
        let (a, b, c) = (sample(1), sample(2), sample(3));
        let batch = |first: &[f32], second: &[f32], device: &Device| {
            let data = [first, second].concat();
            Tensor::<4>::from_data(TensorData::new(data, [2, 3, 24, 24]), device)
        };
        let row0 = |t: Tensor<2>| t.narrow(0, 0, 1).into_data().try_into_vec::<f32>().unwrap();
        let max_diff = |x: &[f32], y: &[f32]| {
            x.iter()
                .zip(y)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0f32, f32::max)
        };

        let plain = Device::flex();
        let net = config.init(&plain);
        let (p1, p2) = (
            row0(net.forward(batch(&a, &b, &plain))),
            row0(net.forward(batch(&a, &c, &plain))),
        );
        assert!(
            max_diff(&p1, &p2) < 1e-6,
            "plain device must use running stats"
        );
        let running = net
            .bn1
            .running_mean
            .value()
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        assert!(
            running.iter().all(|&m| m == 0.0),
            "plain forward moved running stats"
        );

        let autodiff = Device::flex().autodiff();
        let net = config.init(&autodiff);
        let (t1, t2) = (
            row0(net.forward(batch(&a, &b, &autodiff))),
            row0(net.forward(batch(&a, &c, &autodiff))),
        );
        assert!(
            max_diff(&t1, &t2) > 1e-4,
            "autodiff device must use batch stats"
        );
        // `value_sync` folds this thread's pending update into the value.
        let running = net
            .bn1
            .running_mean
            .value_sync()
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        assert!(
            running.iter().any(|&m| m != 0.0),
            "training forward must update running stats"
        );
        // And `valid()` switches an autodiff module to running statistics.
        let valid = net.valid();
        let (v1, v2) = (
            row0(valid.forward(batch(&a, &b, &plain))),
            row0(valid.forward(batch(&a, &c, &plain))),
        );
        assert!(max_diff(&v1, &v2) < 1e-6);
    }
}

//! The pose encoder: image -> pose vector `theta` (28 DOF, radians).
//!
//! ResNet backbone -> global average pool -> FC `feature_dim -> 512` ReLU
//! -> (reference code only: FC `512 -> 512` ReLU) -> FC `512 -> 28` ->
//! `pi * tanh`. The input is RGB / 255 in `[0, 1]` with no mean/std
//! normalisation (the reference convention).

use std::f64::consts::PI;
use std::path::Path;

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, assert_shape};
use dhm_skin::NUM_DOF;

use super::host_backbone::BackboneTape;
use super::pretrained::{NetworkError, PretrainedReport};
use super::resnet::{ResNet, ResNetConfig};
use dhm_skin::Kernels;

/// Width of the encoder's hidden FC layers.
pub const ENCODER_HIDDEN: usize = 512;

/// The largest `|theta|` the encoder returns: the f32 just below pi.
///
/// `pi * tanh(x)` reaches `pi` (or the f32 rounding of pi, which is above
/// pi) once `tanh` saturates in floating point; the clamp keeps every
/// output strictly inside `(-pi, pi)` as documented. Only saturated
/// outputs, whose gradient through `tanh` is already ~0, are affected.
pub const THETA_LIMIT: f64 = 3.141_592_5;

/// Which FC head follows the backbone.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum EncoderHead {
    /// The paper: FC `feature_dim -> 512` ReLU, FC `512 -> 28`.
    Paper,
    /// The reference code: FC `feature_dim -> 512` ReLU, FC `512 -> 512`
    /// ReLU, FC `512 -> 28`.
    Reference,
}

/// Configuration of a [`PoseEncoder`].
#[derive(Config, Debug)]
pub struct PoseEncoderConfig {
    /// The ResNet backbone.
    pub backbone: ResNetConfig,
    /// The FC head.
    pub head: EncoderHead,
}

impl PoseEncoderConfig {
    /// Builds the encoder. The backbone gets torchvision's initialisation
    /// ([`ResNetConfig::init`]); the FC layers PyTorch's `nn.Linear` default
    /// (uniform in `+-1/sqrt(fan_in)` for weights and biases), which is also
    /// Burn's `LinearConfig` default.
    pub fn init(&self, device: &Device) -> PoseEncoder {
        let hidden_layers = match self.head {
            EncoderHead::Paper => 1,
            EncoderHead::Reference => 2,
        };
        let mut d_in = self.backbone.feature_dim();
        let mut hidden = Vec::with_capacity(hidden_layers);
        for _ in 0..hidden_layers {
            hidden.push(LinearConfig::new(d_in, ENCODER_HIDDEN).init(device));
            d_in = ENCODER_HIDDEN;
        }
        PoseEncoder {
            backbone: self.backbone.init(device),
            hidden,
            output: LinearConfig::new(d_in, NUM_DOF).init(device),
        }
    }
}

/// Image -> `theta`. See the [module docs](self).
#[derive(Module, Debug)]
pub struct PoseEncoder {
    backbone: ResNet,
    /// FC + ReLU layers (one for [`EncoderHead::Paper`], two for
    /// [`EncoderHead::Reference`]).
    pub(crate) hidden: Vec<Linear>,
    pub(crate) output: Linear,
}

impl PoseEncoder {
    /// Pose vectors of a batch of images.
    ///
    /// Batch norm in the backbone follows the device: batch statistics on an
    /// autodiff device, running statistics on a plain device (see
    /// [`ResNet::forward`]).
    ///
    /// # Shapes
    /// - `images`: `[B, 3, H, W]`, RGB / 255 in `[0, 1]`
    /// - returns `theta`: `[B, 28]`, each entry strictly inside `(-pi, pi)`
    pub fn forward(&self, images: Tensor<4>) -> Tensor<2> {
        assert_shape!(images, [_, 3, _, _]);
        self.head(self.backbone.forward(images))
    }

    /// [`Self::forward`] with the backbone on `kernels`
    /// ([`ResNet::forward_with`]). On an autodiff device with host kernels
    /// the backbone's gradients come from the returned tape's
    /// [`BackboneTape::register_grads`]; the head's flow through the graph.
    ///
    /// # Shapes
    /// - `images`: `[B, 3, H, W]` -> `theta`: `[B, 28]`
    pub fn forward_with(&self, images: Tensor<4>, kernels: Kernels) -> (Tensor<2>, BackboneTape) {
        assert_shape!(images, [_, 3, _, _]);
        let (features, tape) = self.backbone.forward_with(images, kernels);
        (self.head(features), tape)
    }

    /// FC layers and `pi * tanh` on the pooled features.
    fn head(&self, mut x: Tensor<2>) -> Tensor<2> {
        for layer in &self.hidden {
            x = relu(layer.forward(x));
        }
        self.output
            .forward(x)
            .tanh()
            .mul_scalar(PI)
            .clamp(-THETA_LIMIT, THETA_LIMIT)
    }

    /// The backbone.
    pub fn backbone(&self) -> &ResNet {
        &self.backbone
    }

    /// Loads torchvision ImageNet ResNet weights into the backbone.
    ///
    /// The file is a torchvision `state_dict` (`conv1.*`, `bn1.*`,
    /// `layerN.M.{conv,bn}K.*`, `layerN.M.downsample.{0,1}.*`), either a
    /// PyTorch checkpoint (`.pth` / `.pt`, read without PyTorch) or a
    /// `.safetensors` file. `fc.*` and `*.num_batches_tracked` are skipped
    /// (listed in the report); every backbone tensor must be present with
    /// its shape, and any other tensor is an error (usually a file for
    /// another depth). The FC head is left as initialised.
    ///
    /// # Errors
    /// [`NetworkError`] naming the file and, where it applies, the tensor
    /// (torchvision key, expected and found shape).
    pub fn load_torchvision_backbone(
        self,
        path: &Path,
    ) -> Result<(Self, PretrainedReport), NetworkError> {
        let (backbone, report) = self.backbone.load_torchvision(path)?;
        Ok((
            Self {
                backbone,
                hidden: self.hidden,
                output: self.output,
            },
            report,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::resnet::ResNetDepth;
    use burn::module::Param;
    use burn::tensor::{Distribution, TensorData};

    #[test]
    fn theta_limit_is_the_f32_below_pi() {
        let below = f32::from_bits(std::f32::consts::PI.to_bits() - 1);
        assert_eq!(THETA_LIMIT as f32, below);
        assert!(THETA_LIMIT < PI && (below as f64) < PI);
    }

    #[test]
    fn output_shape_and_range_for_both_heads() {
        let device = Device::flex();
        for head in [EncoderHead::Paper, EncoderHead::Reference] {
            let config = PoseEncoderConfig::new(
                ResNetConfig::new(ResNetDepth::R18).with_base_width(8),
                head,
            );
            let encoder = config.init(&device);
            assert_eq!(
                encoder.hidden.len(),
                if head == EncoderHead::Paper { 1 } else { 2 }
            );
            let images = Tensor::<4>::random([3, 3, 32, 32], Distribution::Default, &device);
            let theta = encoder.forward(images);
            assert_eq!(theta.dims(), [3, NUM_DOF]);
            let v = theta.into_data().try_into_vec::<f32>().unwrap();
            assert!(
                v.iter()
                    .all(|t| t.is_finite() && t.abs() < std::f32::consts::PI)
            );
        }
    }

    /// Even with a saturating head (output weights x 1e4) every entry stays
    /// strictly inside (-pi, pi), and both signs reach the limit.
    #[test]
    fn saturated_output_stays_strictly_inside_pi() {
        let device = Device::flex();
        let config = PoseEncoderConfig::new(
            ResNetConfig::new(ResNetDepth::R18).with_base_width(4),
            EncoderHead::Paper,
        );
        let mut encoder = config.init(&device);
        let w = encoder.output.weight.val().mul_scalar(1e4);
        encoder.output.weight = Param::from_tensor(w);
        let mut rng = dhm_skin::rng::SplitMix64::new(7);
        let data: Vec<f32> = (0..4 * 3 * 32 * 32)
            .map(|_| rng.uniform(0.0, 1.0) as f32)
            .collect();
        let images = Tensor::<4>::from_data(TensorData::new(data, [4, 3, 32, 32]), &device);
        let v = encoder
            .forward(images)
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        let pi = std::f32::consts::PI;
        assert!(v.iter().all(|t| t.abs() < pi && (*t as f64).abs() < PI));
        assert!(v.contains(&(THETA_LIMIT as f32)));
        assert!(v.iter().any(|&t| t == -(THETA_LIMIT as f32)));
    }

    /// Gradients reach the first conv through the whole encoder (training
    /// path, batch statistics).
    #[test]
    fn gradients_reach_the_backbone() {
        let device = Device::flex().autodiff();
        let config = PoseEncoderConfig::new(
            ResNetConfig::new(ResNetDepth::R18).with_base_width(4),
            EncoderHead::Reference,
        );
        let encoder = config.init(&device);
        let images = Tensor::<4>::random([2, 3, 32, 32], Distribution::Default, &device);
        let grads = encoder.forward(images).sum().backward();
        let g = encoder
            .backbone
            .conv1
            .weight
            .val()
            .grad(&grads)
            .expect("conv1 has a gradient")
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        assert!(g.iter().all(|x| x.is_finite()) && g.iter().any(|&x| x != 0.0));
    }

    /// Central differences (f64) of `<r, theta>` w.r.t. entries of the stem
    /// convolution, a batch norm, a last-stage convolution and the head, on
    /// the training path (batch statistics, evaluated on the autodiff
    /// device).
    #[test]
    fn gradients_match_central_differences_f64() {
        use crate::nn::test_util::{ToF64, check_central_differences, values};
        use burn::tensor::DType;
        let device = Device::flex().autodiff();
        let config = PoseEncoderConfig::new(
            ResNetConfig::new(ResNetDepth::R18).with_base_width(2),
            EncoderHead::Reference,
        );
        let encoder = config.init(&device).map(&mut ToF64);
        let mut rng = dhm_skin::rng::SplitMix64::new(5);
        let images: Vec<f64> = (0..2 * 3 * 48 * 48)
            .map(|_| rng.uniform(0.0, 1.0))
            .collect();
        let images = Tensor::<4>::from_data(
            TensorData::new(images, [2, 3, 48, 48]),
            (&device, DType::F64),
        );
        let r: Vec<f64> = (0..2 * NUM_DOF).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let r = Tensor::<2>::from_data(TensorData::new(r, [2, NUM_DOF]), (&device, DType::F64));
        let loss = |e: &PoseEncoder| (e.forward(images.clone()) * r.clone()).sum();
        let grads = loss(&encoder).backward();
        let paths: Vec<(String, usize)> = [
            ("backbone.conv1.weight", 2 * 3 * 49),
            ("backbone.bn1.gamma", 2),
            ("backbone.layer2.0.downsample.1.beta", 4),
            ("backbone.layer4.1.conv2.weight", 16 * 16 * 9),
            ("hidden.1.weight", 512 * 512),
            ("output.weight", 512 * NUM_DOF),
            ("output.bias", NUM_DOF),
        ]
        .into_iter()
        .map(|(p, n)| (p.to_string(), n))
        .collect();
        let checked = check_central_differences(
            &encoder,
            &grads,
            &encoder,
            &paths,
            2,
            |e| values(loss(e))[0],
            1e-6,
            1e-6,
        );
        assert_eq!(checked, 2 * paths.len());
    }
}

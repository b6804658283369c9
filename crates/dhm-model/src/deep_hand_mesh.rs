//! The whole DeepHandMesh network: image -> pose (encoder) -> correctives
//! (decoder) -> the posed hand (`dhm_skin::pose_hand`), as numbered steps.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::{Device, Tensor};
use dhm_skin::{Kernels, PoseInput, PosedHand, Rig, RootMode, euler_from_theta, pose_hand};

use crate::nn::{
    Correctives, HandDecoder, HandDecoderConfig, IdentityCorrectives, PoseEncoder,
    PoseEncoderConfig, SkeletonCorrectiveForm, VertexCorrectiveTape,
};

fn check_theta(theta: &Tensor<2>) {
    let [_, dof] = theta.dims();
    assert_eq!(
        dof,
        dhm_skin::NUM_DOF,
        "theta: expected [B, 28], got {:?}",
        theta.dims()
    );
}

/// Configuration of a [`DeepHandMesh`].
#[derive(Config, Debug)]
pub struct DeepHandMeshConfig {
    /// The image -> theta encoder.
    pub encoder: PoseEncoderConfig,
    /// The identity + pose -> correctives decoder.
    pub decoder: HandDecoderConfig,
}

impl DeepHandMeshConfig {
    /// Builds both networks; `template_weights` are the rig's skinning
    /// weights `[V * J]` (see [`HandDecoderConfig::init`]).
    pub fn init(&self, template_weights: &[f32], device: &Device) -> DeepHandMesh {
        DeepHandMesh {
            encoder: self.encoder.init(device),
            decoder: self.decoder.init(template_weights, device),
        }
    }
}

/// Encoder and decoder of one subject.
#[derive(Module, Debug)]
pub struct DeepHandMesh {
    /// Image -> theta.
    pub encoder: PoseEncoder,
    /// Correctives.
    pub decoder: HandDecoder,
}

/// Everything one forward pass produced.
#[derive(Debug, Clone)]
pub struct HandPrediction {
    /// `[B, 28]` pose vector (radians).
    pub theta: Tensor<2>,
    /// `[B, J, 3]` Euler angles from theta.
    pub euler: Tensor<3>,
    /// The decoder's outputs.
    pub correctives: Correctives,
    /// The posed hand (joints, vertices, rest quantities).
    pub hand: PosedHand,
}

impl DeepHandMesh {
    /// Poses the hand for given pose vectors (the decoder half), for
    /// inference and evaluation.
    ///
    /// Steps: theta to Euler angles; the decoder's correctives; the refined
    /// skeleton, root placement, forward kinematics and LBS. `identity` is
    /// the decoder's beta-only correctives computed beforehand
    /// ([`HandDecoder::identity_correctives`], what inference does for every
    /// batch after the first); `None` computes them. With
    /// [`Kernels::Host`] on an autodiff device, backpropagate through
    /// [`dhm_skin::StagedBackward`] (the vertices are a leaf).
    ///
    /// # Shapes
    /// - theta: `[B, 28]`; identity: as [`IdentityCorrectives`]
    /// - returns: joints `[B, J, 3]`, vertices `[B, V, 3]` (mm)
    pub fn decode(
        &self,
        rig: &Rig,
        theta: Tensor<2>,
        root: RootMode,
        kernels: Kernels,
        identity: Option<&IdentityCorrectives>,
    ) -> HandPrediction {
        check_theta(&theta);
        // 1. Euler angles.
        let euler = euler_from_theta(theta.clone());
        // 2. Correctives.
        let computed;
        let identity = match identity {
            Some(i) => i,
            None => {
                computed = self.decoder.identity_correctives();
                &computed
            }
        };
        let correctives = self
            .decoder
            .forward_with(theta.clone(), euler.clone(), identity);
        // 3. Skeleton, root, FK, LBS.
        let form = self.decoder.skeleton_form();
        Self::pose_with(rig, theta, euler, correctives, form, root, kernels)
    }

    /// [`DeepHandMesh::decode`] for training: the vertex correctives take
    /// the decoder's hand-written backward
    /// ([`crate::nn::HandDecoder::forward_with_tape`]); after the backward,
    /// call [`VertexCorrectiveTape::register_grads`] to add their parameter
    /// gradients. With [`Kernels::Host`] (the CPU backends) the vertex
    /// correctives' products also run on the host.
    ///
    /// # Shapes
    /// - theta: `[B, 28]`
    /// - returns: joints `[B, J, 3]`, vertices `[B, V, 3]` (mm)
    pub fn decode_for_training(
        &self,
        rig: &Rig,
        theta: Tensor<2>,
        root: RootMode,
        kernels: Kernels,
    ) -> (HandPrediction, VertexCorrectiveTape) {
        check_theta(&theta);
        let euler = euler_from_theta(theta.clone());
        let (correctives, tape) =
            self.decoder
                .forward_with_tape(theta.clone(), euler.clone(), kernels);
        (
            Self::pose_with(
                rig,
                theta,
                euler,
                correctives,
                self.decoder.skeleton_form(),
                root,
                kernels,
            ),
            tape,
        )
    }

    /// Step 3 of decoding: the correctives applied and the hand posed.
    ///
    /// # Shapes
    /// - theta: `[B, 28]`, euler: `[B, J, 3]`; correctives as [`Correctives`]
    pub(crate) fn pose_with(
        rig: &Rig,
        theta: Tensor<2>,
        euler: Tensor<3>,
        mut correctives: Correctives,
        form: SkeletonCorrectiveForm,
        root: RootMode,
        skinning: Kernels,
    ) -> HandPrediction {
        correctives.skeleton = correctives
            .skeleton
            .map(|y| form.apply(y, rig.skeleton().parents(), rig.local_translations()));
        let vertex_offset = match (
            correctives.identity_vertex.clone(),
            correctives.pose_vertex.clone(),
        ) {
            (Some(a), Some(b)) => Some(a + b),
            (a, b) => a.or(b),
        };
        let hand = pose_hand(
            rig,
            PoseInput {
                euler: euler.clone(),
                skeleton_corrective: correctives.skeleton.clone(),
                vertex_offset,
                skinning_weights: correctives.skinning_weights.clone(),
                root,
                skinning,
            },
        );
        HandPrediction {
            theta,
            euler,
            correctives,
            hand,
        }
    }

    /// Image to posed hand: the encoder, then [`DeepHandMesh::decode`].
    ///
    /// # Shapes
    /// - images: `[B, 3, H, W]` RGB / 255
    /// - returns: as [`DeepHandMesh::decode`]
    pub fn forward(&self, rig: &Rig, images: Tensor<4>, root: RootMode) -> HandPrediction {
        let theta = self.encoder.forward(images);
        self.decode(rig, theta, root, Kernels::Tensor, None)
    }
}

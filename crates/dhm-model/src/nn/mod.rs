//! The DeepHandMesh networks: the pose encoder (image -> theta, on a
//! torchvision-layout ResNet that loads ImageNet weights) and the hand
//! decoder (the corrective MLPs driven by a fixed identity code).
//!
//! Both are plain Burn modules: build them from their configs with
//! `init(&device)`, save and restore them with `Module::save_file` /
//! `load_file`. What they feed (forward kinematics, skinning) is
//! `dhm-skin`; the losses and the training loop live elsewhere.

pub mod decoder;
pub mod encoder;
pub mod pretrained;
pub mod resnet;

pub use decoder::{
    CorrectiveSwitches, Correctives, DECODER_HIDDEN, DecoderLayout, HandDecoder, HandDecoderConfig,
    REFERENCE_SKELETON_HIDDEN, identity_code_from_seed,
};
pub use encoder::{ENCODER_HIDDEN, EncoderHead, PoseEncoder, PoseEncoderConfig, THETA_LIMIT};
pub use pretrained::{NetworkError, PretrainedReport};
pub use resnet::{ResNet, ResNetConfig, ResNetDepth, ResidualBlock};

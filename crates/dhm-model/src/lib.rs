//! dhm-model: the template hand model — the reference on-disk format
//! ([`files`], validated once at load), the [`HandModel`] that turns it into a
//! `dhm_skin::Rig`, the bundled templates embedded in the binary
//! ([`bundled`]), and atomic output ([`atomic`]). [`nn`] holds the networks:
//! the ResNet pose encoder and the corrective decoder;
//! [`DeepHandMesh`] chains them with `dhm_skin::pose_hand`.
//!
//! It is not the kinematics (that is `dhm-skin`) and does no rendering.

pub mod atomic;
mod bundled;
mod deep_hand_mesh;
mod error;
pub mod files;
pub mod glb;
mod hand_model;
mod host_decoder;
pub mod nn;
mod personalised;

pub use bundled::BundledHandModel;
pub use deep_hand_mesh::{DeepHandMesh, DeepHandMeshConfig, HandPrediction};
pub use error::HandModelError;
pub use hand_model::{
    HandModel, bundled_hand_model_dir, bundled_low_res_hand_model_dir, obj_mm_text, write_obj_mm,
};
pub use host_decoder::{HostDecoder, HostHand};
pub use personalised::{
    POSE_CORRECTIVE_FILE, PersonalisedHandModel, PoseCorrectiveInput, PoseCorrectiveWeights,
    personalised_hand_model, write_personalised_hand_model,
};

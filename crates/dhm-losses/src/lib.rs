//! The training losses of DeepHandMesh (Moon et al., ECCV 2020) on Burn
//! tensors: pose, depth-map, penetration (rigid + non-rigid) and Laplacian,
//! all differentiable and batched, plus the closest-point queries
//! ([`nearest`]) they and the mesh-error metric need.
//!
//! Reductions default to the authors' reference code; the paper's variants
//! are selectable in a typed, serde-able [`LossConfig`]. The crate takes
//! plain tensors and host-side index data (joint parents, per-vertex
//! segmentation, faces): it knows nothing of skinning, rasterisation, the
//! network or files, and does not depend on `dhm-skin`, `dhm-raster` or
//! `dhm-model`. Units are millimetres.
//!
//! Code map:
//! - [`pose_loss`], [`depth_loss`]: pure tensor functions.
//! - [`PenetrationLoss`]: spheres along bones, radii from BVH queries
//!   (detached), rigid sphere-overlap and non-rigid fingertip-palm terms.
//! - [`UniformLaplacian`], [`laplacian_loss`]: sparse umbrella operator.
//! - [`texture`]: the supplement's texture consistency loss on UV textures
//!   (blur, per-patch normalisation, masked L1), value and texel gradient.
//! - [`corrective_l2`]: the supplement's L2 regulariser of the correctives
//!   (its low-resolution model), off by default.
//! - [`DeepHandMeshLoss`]: the weighted total and a host summary of the
//!   non-image terms.
//! - [`nearest`]: point and triangle BVHs (over `obvhs`) with exact
//!   brute-force references.
//! - [`metrics`]: host evaluation metrics (`P_err`, `M_err` both ways,
//!   per-vertex error) and their accumulation over a test set.

mod config;
mod corrective_l2;
mod depth;
mod error;
mod laplacian;
pub mod metrics;
pub mod nearest;
mod ops;
mod penetration;
mod pose;
pub mod self_penetration;
pub mod skeleton;
pub mod texture;
mod total;

#[cfg(test)]
mod test_util;

pub use config::{
    CorrectiveL2Config, DepthLossConfig, DepthReduction, LaplacianLossConfig, LaplacianNorm,
    LaplacianTarget, LossConfig, NonRigidReduction, PalmSkin, PenetrationLossConfig,
    PoseLossConfig, PoseReduction, SpherePlacement, Term,
};
pub use corrective_l2::{CorrectiveInputs, corrective_l2, mean_squared_norm};
pub use depth::{depth_loss, depth_loss_from_pixel_sum, smooth_l1_and_derivative};
pub use error::LossError;
pub use laplacian::{HostFloat, LaplacianLayout, UniformLaplacian, laplacian_loss};
pub use penetration::{
    FingertipContact, PenetrationLoss, PenetrationTerms, SphereRadii, SphereSet,
};
pub use pose::pose_loss;
pub use total::{
    DeepHandMeshLoss, DepthTarget, LossInputs, LossTerms, LossValues, NonImageLossValues,
    PoseTarget,
};

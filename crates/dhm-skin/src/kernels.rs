//! The one choice every hot path of the workspace makes: host kernels or
//! Burn tensor ops.

/// Where a hot path runs: as Burn tensor ops on the module's device (any
/// backend, any float dtype, gradients through a plain `backward()`), or in
/// host kernels for the f32 CPU backends, with the same math up to f32
/// rounding. The CPU backends take [`Kernels::Host`], GPUs
/// [`Kernels::Tensor`] (no round trip through host memory).
///
/// - Skinning in [`crate::pose_hand`]: the sparse kernel of
///   [`crate::host_lbs`] (~10x faster on the CPU); on an autodiff device the
///   posed vertices are then a fresh leaf whose gradient reaches the
///   skinning inputs only through [`crate::StagedBackward`]. Used only with
///   the rig's own weights (a skinning-weight corrective falls back to the
///   tensor ops).
/// - In `dhm-model`: the vertex correctives' weight gradients in training,
///   and the encoder's whole backbone (every convolution, batch norm and
///   pool, forward and backward). Inputs the host kernels do not cover
///   (other dtypes, an image that needs a gradient) take the tensor ops.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Kernels {
    /// Burn tensor ops.
    #[default]
    Tensor,
    /// Host kernels (CPU backends).
    Host,
}

//! Run-time choice among the Burn backends compiled into this binary.

use burn::tensor::{DType, Device};
use serde::{Deserialize, Serialize};

/// A Burn backend, chosen on the command line (`--backend`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    /// Pure-Rust CPU backend (`flex`, the default feature).
    Cpu,
    /// GPU through wgpu (Vulkan, Metal, DX12); feature `wgpu`.
    Wgpu,
    /// NVIDIA GPUs through CUDA (first device); feature `cuda`.
    Cuda,
    /// The deprecated ndarray CPU backend; feature `ndarray`.
    Ndarray,
}

/// The requested backend was not compiled in.
#[derive(Debug, thiserror::Error)]
#[error("backend `{0:?}` is not compiled into this binary; rebuild with `--features {1}`")]
pub struct BackendUnavailable(pub BackendKind, pub &'static str);

impl BackendKind {
    /// The device of this backend (without autodiff).
    pub fn device(self) -> Result<Device, BackendUnavailable> {
        match self {
            #[cfg(feature = "flex")]
            BackendKind::Cpu => Ok(Device::flex()),
            #[cfg(feature = "wgpu")]
            BackendKind::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
            #[cfg(feature = "cuda")]
            BackendKind::Cuda => Ok(Device::cuda(0)),
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            BackendKind::Ndarray => Ok(Device::ndarray()),
            #[allow(unreachable_patterns)]
            other => Err(BackendUnavailable(other, other.feature())),
        }
    }

    /// The Cargo feature that compiles this backend in.
    pub fn feature(self) -> &'static str {
        match self {
            BackendKind::Cpu => "flex",
            BackendKind::Wgpu => "wgpu",
            BackendKind::Cuda => "cuda",
            BackendKind::Ndarray => "ndarray",
        }
    }

    /// The kernels of this backend's hot paths: host kernels on the CPU
    /// backends (skinning with [`dhm_skin::StagedBackward`] in training),
    /// tensor ops on GPUs (no round trip through host memory).
    pub fn kernels(self) -> dhm_skin::Kernels {
        match self {
            BackendKind::Wgpu | BackendKind::Cuda => dhm_skin::Kernels::Tensor,
            BackendKind::Cpu | BackendKind::Ndarray => dhm_skin::Kernels::Host,
        }
    }

    /// The most precise float dtype this backend computes in: f64 on the
    /// CPU backends, f32 on GPUs (wgpu has no portable f64; CUDA runs
    /// the same code paths as wgpu).
    pub fn precise_dtype(self) -> DType {
        match self {
            BackendKind::Wgpu | BackendKind::Cuda => DType::F32,
            BackendKind::Cpu | BackendKind::Ndarray => DType::F64,
        }
    }
}

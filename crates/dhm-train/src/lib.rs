//! dhm-train: the `dhm` command line — posing, rendering, synthetic data,
//! training and evaluation. The only crate that picks Burn backends (Cargo
//! features `flex` (default), `wgpu`, `ndarray`; `--backend` at run time).

pub mod backend;
pub mod pose_cmd;
pub mod render_cmd;
pub mod synth_cmd;

pub use backend::BackendKind;

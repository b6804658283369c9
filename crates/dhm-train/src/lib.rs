//! dhm-train: the `dhm` command line — posing, rendering, synthetic data,
//! training and evaluation. The only crate that picks Burn backends (Cargo
//! features `flex` (default), `wgpu`, `ndarray`; `--backend` at run time).

pub mod alloc;
pub mod backend;
pub mod checkpoint;
pub mod cross_identity;
pub mod eval_cmd;
pub mod export_cmd;
pub mod fused_adam;
pub mod general;
pub mod general_eval;
pub mod infer_cmd;
pub mod inspect_cmd;
pub mod loaded_run;
pub mod mesh_view;
pub mod plot;
pub mod pose_cmd;
pub mod pose_coverage;
pub mod pose_request;
pub mod render_cmd;
pub mod report;
pub mod run_config;
pub mod run_setup;
pub mod staged;
pub mod step;
pub mod synth_cmd;
pub mod texture_stage;
pub mod train_cmd;

//! The `dhm` command line.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};
use dhm_train::BackendKind;

/// DeepHandMesh in Rust.
#[derive(Debug, Parser)]
#[command(name = "dhm", version, about)]
struct Cli {
    /// Burn backend to run on.
    #[arg(long, value_enum, global = true, default_value = "cpu")]
    backend: BackendKind,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Pose a hand model from a JSON file (theta or euler, optional
    /// correctives and target joints) and write joints, vertices and losses.
    ///
    /// Computes in f64 on CPU backends (f32 on wgpu).
    Pose {
        /// Directory in the reference hand-model format.
        #[arg(long, default_value_os_t = dhm_model::bundled_hand_model_dir())]
        hand_model: PathBuf,
        /// Input JSON: `theta` [28] or `euler` [22][3]; optional
        /// `skeleton_corrective` [22][3], `vertex_offset` [V][3],
        /// `target_joints` [22][3], `joint_valid` [22]. mm and radians.
        #[arg(long)]
        input: PathBuf,
        /// Output JSON: `joints`, `vertices`, `losses`.
        #[arg(long)]
        output: PathBuf,
        /// Also write the posed mesh as OBJ (mm).
        #[arg(long)]
        obj: Option<PathBuf>,
    },
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    let device = cli.backend.device()?;
    match cli.command {
        Command::Pose { hand_model, input, output, obj } => {
            dhm_train::pose_cmd::run_pose(&hand_model, &input, &output, obj.as_deref(), &device, cli.backend.precise_dtype())
        }
    }
}

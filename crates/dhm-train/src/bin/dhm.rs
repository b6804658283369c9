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
    /// Render the posed hand (same input JSON as `pose`; with `target_joints`
    /// the mesh sits in world space) from every colour camera of a reference
    /// `KRT_512` file, writing `depthmap<camera>.pkl` (pickled 2-D float32
    /// numpy array [height, width], camera z in mm, 0 = background) and a
    /// `depth<camera>.png` preview per camera.
    ///
    /// Pixel (i, j) (column i, row j) is sampled at image coordinates
    /// (u, v) = (i, j): integer pixel centres, the OpenCV convention of the
    /// reference calibrations and crops.
    Render {
        /// Directory in the reference hand-model format.
        #[arg(long, default_value_os_t = dhm_model::bundled_hand_model_dir())]
        hand_model: PathBuf,
        /// Input JSON (as for `dhm pose`).
        #[arg(long)]
        input: PathBuf,
        /// Camera file in the reference `KRT_512` format.
        #[arg(long)]
        cameras: PathBuf,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Image width (pixels).
        #[arg(long, default_value_t = 334)]
        width: u32,
        /// Image height (pixels).
        #[arg(long, default_value_t = 512)]
        height: u32,
    },
    /// Synthetic capture studio: render a random ground-truth subject
    /// (bone lengths, skin thickness, palm width, pose-dependent bulge) in
    /// the bundled poses and gestures from a sphere of colour cameras, into a
    /// dataset in the reference layout (images, KRT_512, keypoints, depth
    /// maps, PLY scans) plus `synth_subject_N.json`,
    /// `synth_ground_truth_N.json` and `splits.json`. Deterministic for a
    /// seed.
    Synth {
        /// Directory in the reference hand-model format.
        #[arg(long, default_value_os_t = dhm_model::bundled_hand_model_dir())]
        hand_model: PathBuf,
        /// Output dataset root.
        #[arg(long)]
        out: PathBuf,
        /// Subject number N (`subject_N`).
        #[arg(long, default_value_t = 1)]
        subject: u32,
        /// Seed of every random choice.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Size preset.
        #[arg(long, value_enum, default_value = "default")]
        preset: dhm_train::synth_cmd::SynthPresetArg,
    },
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    let device = cli.backend.device()?;
    match cli.command {
        Command::Pose {
            hand_model,
            input,
            output,
            obj,
        } => dhm_train::pose_cmd::run_pose(
            &hand_model,
            &input,
            &output,
            obj.as_deref(),
            &device,
            cli.backend.precise_dtype(),
        ),
        Command::Render {
            hand_model,
            input,
            cameras,
            out,
            width,
            height,
        } => {
            let views = dhm_train::render_cmd::run_render(
                &hand_model,
                &input,
                &cameras,
                &out,
                (width, height),
                &device,
                cli.backend.precise_dtype(),
            )?;
            for v in &views {
                match v.depth_range {
                    Some((lo, hi)) => println!(
                        "camera {}: {} pixels, depth {lo:.1}..{hi:.1} mm",
                        v.camera, v.covered_pixels
                    ),
                    None => println!("camera {}: hand not visible", v.camera),
                }
            }
            println!("wrote {} depth maps to {}", views.len(), out.display());
            Ok(())
        }
        Command::Synth {
            hand_model,
            out,
            subject,
            seed,
            preset,
        } => {
            let s = dhm_train::synth_cmd::run_synth(&hand_model, &out, subject, seed, preset)?;
            println!(
                "wrote {} frames x {} cameras ({} images; train {:?}, test {:?}) to {}",
                s.frames,
                s.cameras.len(),
                s.images,
                s.split.train_sequences,
                s.split.test_sequences,
                out.display()
            );
            Ok(())
        }
    }
}

//! The `dhm` command line.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::{Parser, Subcommand};
use dhm_train::backend::BackendKind;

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
        /// Directory in the reference hand-model format [default: the bundled
        /// hand model, `assets/hand_model`].
        #[arg(long)]
        hand_model: Option<PathBuf>,
        /// Input JSON: `theta` (28 numbers) or `euler` (22 x 3); optional
        /// `skeleton_corrective` (22 x 3), `vertex_offset` (V x 3),
        /// `target_joints` (22 x 3), `joint_valid` (22). mm and radians.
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
        /// Directory in the reference hand-model format [default: the bundled
        /// hand model, `assets/hand_model`].
        #[arg(long)]
        hand_model: Option<PathBuf>,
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
        /// Directory in the reference hand-model format [default: the bundled
        /// hand model, `assets/hand_model`].
        #[arg(long)]
        hand_model: Option<PathBuf>,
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
        /// Frames of every training sequence [default: the preset's; 20 for
        /// `default`, whose three sequences give 60 frames].
        #[arg(long)]
        train_frames: Option<usize>,
        /// Which training poses: the preset's, or all 40 of the supplement
        /// (chained four to a sequence, 6 frames each by default).
        #[arg(long, value_enum, default_value = "preset")]
        train_poses: dhm_train::synth_cmd::TrainPosesArg,
        /// The skin: one flat colour, or a procedural texture seen through a
        /// gain and colour bias per camera (writes `synth_texture_N.png` and
        /// `synth_cameras_N.json` too).
        #[arg(long, value_enum, default_value = "flat")]
        skin: dhm_train::synth_cmd::SkinArg,
        /// Subjects to capture into the root: `--subject` with `--seed`,
        /// then the next subject number with the next seed, and so on (other
        /// people in the same poses and cameras).
        #[arg(long, default_value_t = 1)]
        subjects: u32,
        /// How each subject's bone lengths and skin thicknesses are drawn:
        /// each on its own, or from a few factors shared by the whole hand
        /// (size, finger length, slenderness) plus a small residual.
        #[arg(long, value_enum, default_value = "independent")]
        population: dhm_train::synth_cmd::PopulationArg,
        /// Output layout: a capture in the reference layout, or general
        /// images (single views of several people's hands) in the RHD
        /// layout.
        #[arg(long, value_enum, default_value = "reference")]
        format: dhm_train::synth_cmd::SynthFormatArg,
        /// RHD layout: training and evaluation samples (`TRAIN,EVAL`).
        #[arg(long, value_delimiter = ',', default_values_t = [1200, 200])]
        rhd_samples: Vec<usize>,
        /// RHD layout: render the subject of the capture of this seed (as
        /// `dhm synth --seed N` draws it) instead of random people: general
        /// images of the person a model was trained on.
        #[arg(long)]
        rhd_capture_subject: Option<u64>,
        /// RHD layout: distinct people.
        #[arg(long, default_value_t = 6)]
        rhd_subjects: usize,
    },
    /// The supplement's texture stage: fine-tune a staged run's subject
    /// model (decoder and per-frame poses) with the texture consistency loss
    /// added (views unwrapped into the hand model's UV space against the
    /// texture of the first training frame), on a capture with texture
    /// (`dhm synth --skin textured`). Writes a run in OUT (the source's
    /// encoder, the new decoder; `dhm eval --run OUT` works) and
    /// `OUT/texture_report.{json,md}`: texel spread over the frames and
    /// tangential vertex drift, before and after.
    TrainTexture {
        /// The staged run to fine-tune.
        #[arg(long)]
        from: PathBuf,
        /// Output run directory.
        #[arg(long)]
        out: PathBuf,
        /// Size preset: CPU-sized, or the supplement's schedule.
        #[arg(long, value_enum, default_value = "default")]
        preset: dhm_train::texture_stage::TextureStagePreset,
        /// Steps [default: the preset's].
        #[arg(long)]
        steps: Option<u64>,
        /// `w_tex` [default: 1].
        #[arg(long)]
        texture_weight: Option<f64>,
        /// Continue an interrupted stage in OUT.
        #[arg(long)]
        resume: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Train a new encoder on general images (the paper's RHD experiment):
    /// the decoder of a trained run frozen (or the bare template, for the
    /// comparison), a fresh encoder of the same architecture, the pose loss
    /// on the dataset's camera-frame 3D joints. Writes `RUN/general.json`,
    /// `RUN/config.json` (the decoder run's), checkpoints and metrics.
    TrainGeneral {
        /// The trained run whose decoder is used.
        #[arg(long)]
        decoder_from: PathBuf,
        /// Dataset root (RHD: holding `training/` and `evaluation/`).
        #[arg(long)]
        data: PathBuf,
        /// Dataset format.
        #[arg(long, value_enum, default_value = "rhd")]
        data_format: dhm_train::general::GeneralDataFormat,
        /// Run directory.
        #[arg(long)]
        out: PathBuf,
        /// The trained decoder, or the template with every corrective
        /// removed.
        #[arg(long, value_enum, default_value = "trained")]
        decoder: dhm_train::general::GeneralDecoder,
        /// Epochs (learning rate x0.1 for the last fifth).
        #[arg(long, default_value_t = 10)]
        epochs: u64,
        /// Batch size [default: the decoder run's].
        #[arg(long)]
        batch_size: Option<usize>,
        /// Learning rate [default: the decoder run's].
        #[arg(long)]
        lr: Option<f64>,
        /// Train on the first N samples only.
        #[arg(long)]
        max_samples: Option<usize>,
        /// Seed of the encoder's initialisation and the batches [default:
        /// the decoder run's].
        #[arg(long)]
        train_seed: Option<u64>,
        /// Weight of the penalty on pose angles past --theta-limit-deg (0 =
        /// the paper's pose loss alone) [default: 100].
        #[arg(long)]
        theta_limit_weight: Option<f64>,
        /// The limit on every pose angle (degrees) [default: 120].
        #[arg(long)]
        theta_limit_deg: Option<f64>,
        /// Continue the run in `--out` (its saved `general.json` is used).
        #[arg(long)]
        resume: bool,
        /// Stop after this many steps (with a checkpoint); resume later.
        #[arg(long)]
        stop_after: Option<u64>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Evaluate a `train-general` run on its dataset's evaluation split: 3D
    /// joint error (root-aligned, and after the ground-truth bone-length
    /// adjustment), PCK 20-50 mm and AUC, 2-D keypoint error, a contact
    /// sheet. Writes `RUN/general_report.{json,md}`, `RUN/general_sheet.png`.
    EvalGeneral {
        /// The run.
        #[arg(long)]
        run: PathBuf,
        /// Dataset root [default: the run's].
        #[arg(long)]
        data: Option<PathBuf>,
        /// Evaluate the first N samples only.
        #[arg(long)]
        max_samples: Option<usize>,
        /// Samples per forward pass.
        #[arg(long, default_value_t = 16)]
        batch_size: usize,
        /// Samples on the contact sheet (0 = none).
        #[arg(long, default_value_t = 24)]
        sheet: usize,
    },
    /// Train DeepHandMesh (or the LBS-only baseline) on a capture in the
    /// reference layout: encoder, decoder, Kabsch-aligned FK + LBS, depth
    /// rendering, pose/depth/penetration/Laplacian losses, Adam. Writes
    /// `RUN/config.json`, checkpoints, `metrics.jsonl`/`.csv` and
    /// `loss_curves.png`.
    Train {
        /// Dataset root (`images/`, `annotations/`, `splits.json`).
        #[arg(long)]
        data: PathBuf,
        /// Subject number N.
        #[arg(long, default_value_t = 1)]
        subject: u32,
        /// Run directory.
        #[arg(long)]
        out: PathBuf,
        /// Preset.
        #[arg(long, value_enum, default_value = "default")]
        preset: dhm_train::run_config::TrainPreset,
        /// Full model or LBS-only baseline.
        #[arg(long, value_enum, default_value = "full")]
        variant: dhm_train::run_config::ModelVariant,
        /// Continue the run in `--out` from its latest checkpoint (its saved
        /// config is used).
        #[arg(long)]
        resume: bool,
        /// Stop after this many steps (with a checkpoint); resume later.
        #[arg(long)]
        stop_after: Option<u64>,
        /// Override the number of epochs of the preset.
        #[arg(long)]
        epochs: Option<u64>,
        /// Override the batch size of the preset.
        #[arg(long)]
        batch_size: Option<usize>,
        /// Override the learning rate of the preset (the decoder's is this times
        /// the decoder factor).
        #[arg(long)]
        lr: Option<f64>,
        /// Override the epochs at which the learning rate is multiplied by
        /// the preset's gamma (comma-separated, e.g. `9` or `30,32`).
        #[arg(long, value_delimiter = ',')]
        lr_milestones: Option<Vec<u64>>,
        /// Override the number of first epochs that train only the encoder.
        #[arg(long)]
        decoder_warmup_epochs: Option<u64>,
        /// Override the training seed (initialisation, batches, views).
        #[arg(long)]
        train_seed: Option<u64>,
        /// Override the decoder's learning rate relative to the encoder's
        /// (presets: 1).
        #[arg(long)]
        decoder_lr_factor: Option<f64>,
        /// Override the skeleton corrective's learning rate relative to the
        /// rest of the decoder's (presets: 1).
        #[arg(long)]
        skeleton_lr_factor: Option<f64>,
        /// Override the steps between checkpoints.
        #[arg(long)]
        checkpoint_every: Option<u64>,
        /// How many of the newest checkpoints to keep (older ones are
        /// deleted; 0 keeps all) [default: 2].
        #[arg(long)]
        keep_checkpoints: Option<usize>,
        /// Where the encoder's backbone runs on the CPU backends: `host`
        /// kernels or Burn's `tensor` convolutions (same math, different
        /// f32 rounding) [default: host].
        #[arg(long, value_enum, alias = "stem-kernels")]
        encoder_kernels: Option<dhm_train::run_config::KernelsArg>,
        /// Augmentation of the training input crops (rotation, zoom, shift,
        /// colour; labels unchanged) [default: the preset's].
        #[arg(long, value_enum)]
        augmentation: Option<dhm_train::run_config::AugmentationArg>,
        /// The encoder backbone's base width (channels of its stem and first
        /// stage; each later stage doubles them) [default: the preset's; 16
        /// for `default`, 64 for `paper`].
        #[arg(long)]
        encoder_width: Option<usize>,
        /// The length of the decoder's identity code [default: 32, as the
        /// paper]. With `--subjects`, each subject's code has this length.
        #[arg(long)]
        identity_dim: Option<usize>,
        /// How the skeleton corrective is applied: free offsets (the paper)
        /// or finger-bone lengths only [default: the schedule's; bone
        /// lengths for `staged`, free offsets for `end-to-end`].
        #[arg(long, value_enum)]
        skeleton_corrective: Option<dhm_train::run_config::SkeletonFormArg>,
        /// How the full model is trained: `staged` (the `default` preset's:
        /// the subject's model built from the 3D joints and depth maps with
        /// per-frame poses first, then the encoder against the frozen
        /// decoder) or `end-to-end` (the paper's, the `paper` preset's)
        /// [default: the preset's].
        #[arg(long, value_enum)]
        schedule: Option<dhm_train::run_config::ScheduleArg>,
        /// Losses of a staged run's encoder phase: `pose` (the pose loss, no
        /// rendering) or `all` (every configured loss through the frozen
        /// decoder) [default: pose].
        #[arg(long, value_enum)]
        encoder_losses: Option<dhm_train::run_config::EncoderStageLosses>,
        /// Weight of a staged run's L1 loss towards the fitted poses
        /// (radians; 0 = off) [default: 30].
        #[arg(long)]
        theta_weight: Option<f64>,
        /// Turn on the supplement's L2 regulariser of the correctives (dS,
        /// dM_beta, dM_theta; its low-resolution model) with this weight
        /// per mm^2 [default: off].
        #[arg(long)]
        corrective_l2: Option<f64>,
        /// Split file (default DATA/splits.json).
        #[arg(long)]
        splits: Option<PathBuf>,
        /// torchvision ImageNet ResNet weights (`.pth` or `.safetensors`).
        #[arg(long)]
        pretrained: Option<PathBuf>,
        /// Directory in the reference hand-model format [default: the bundled
        /// hand model, `assets/hand_model`].
        #[arg(long)]
        hand_model: Option<PathBuf>,
        #[command(flatten)]
        ablations: dhm_train::run_config::Ablations,
        /// Cross-identity: one decoder for these subjects of the capture
        /// (comma-separated), with an identity code per subject learned
        /// jointly; the model-building phase only (no encoder). Writes
        /// `RUN/identity_codes.json` and `RUN/identity_report.{json,md}`
        /// (ground-truth-pose errors per subject) besides the usual files.
        #[arg(long, value_delimiter = ',', num_args = 1..)]
        subjects: Vec<u32>,
        /// With `--subjects`: joint-optimisation steps per subject.
        #[arg(long, default_value_t = 300)]
        steps_per_subject: u64,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Fit a new subject's identity code to a cross-identity run (`dhm
    /// train --subjects`): the decoder frozen, the code and one pose vector
    /// per frame fitted to F of the subject's training frames (inverse
    /// kinematics, then pose, depth, penetration and Laplacian losses).
    /// Writes a run in OUT with the code in its decoder (`dhm export --run
    /// OUT` works) and `OUT/identity_report.{json,md}` (template, mean code
    /// and fitted code on the ground-truth pose of the test frames).
    FitIdentity {
        /// The cross-identity run.
        #[arg(long)]
        run: PathBuf,
        /// Capture holding the subject [default: the run's].
        #[arg(long)]
        data: Option<PathBuf>,
        /// The subject.
        #[arg(long)]
        subject: u32,
        /// Training frames to fit on (spread evenly over the split).
        #[arg(long, default_value_t = 5)]
        frames: usize,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Fitting steps after the inverse kinematics [default: 300].
        #[arg(long)]
        steps: Option<u64>,
        /// Continue an interrupted fit in OUT.
        #[arg(long)]
        resume: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Evaluate a trained run on the test split: P_err, M_err (both
    /// directions), V_err where the ground-truth mesh shares our topology;
    /// writes `RUN/report.json`, `RUN/report.md` and comparison PNGs. A
    /// baseline run in `RUN/baseline` is evaluated too.
    Eval {
        /// Run directory.
        #[arg(long)]
        run: PathBuf,
        /// Dataset root (default: the run's).
        #[arg(long)]
        data: Option<PathBuf>,
        /// Subject (default: the run's).
        #[arg(long)]
        subject: Option<u32>,
        /// Comparison PNGs per model.
        #[arg(long, default_value_t = 4)]
        renders: usize,
        /// Also write every output mesh as OBJ (error-coloured) here.
        #[arg(long)]
        obj_dir: Option<PathBuf>,
        /// Samples per forward pass.
        #[arg(long, default_value_t = 8)]
        batch_size: usize,
        /// Also evaluate the full model with these correctives removed at
        /// test time (repeatable; one report row each, e.g.
        /// `full_without_pose_corrective`).
        #[arg(long = "without", value_enum)]
        without: Vec<dhm_train::eval_cmd::TestTimeAblation>,
        /// Which split: the held-out test gestures, or the training frames
        /// (written to `RUN/report_train.json` / `.md`).
        #[arg(long, value_enum, default_value = "test")]
        split: dhm_train::eval_cmd::EvalSplit,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Images to meshes with a trained run: one image or a folder, in
    /// batches. The crop follows the run's training rule (the hand's box
    /// from --bbox or --keypoints-2d, x1.5; without either the whole image
    /// is the crop). Writes the mesh (OBJ, mm), NAME.json (theta, joints,
    /// crop, placement) and NAME.png (the mesh over the image, or beside
    /// the crop). With 2-D keypoints the hand is placed in the camera
    /// (through --intrinsics, else f = max(W, H) at the image centre) and
    /// the OBJ is in the camera frame; otherwise in the wrist frame.
    Infer {
        /// Run directory.
        #[arg(long)]
        run: PathBuf,
        /// Input image (PNG or JPEG), or a folder of them.
        #[arg(long)]
        image: PathBuf,
        /// Output OBJ for one image (NAME.json, NAME.png beside it); a
        /// folder for a folder of images.
        #[arg(long)]
        out: PathBuf,
        /// The hand's box `x,y,w,h` (pixels), the same for every image.
        #[arg(long, conflicts_with = "keypoints_2d")]
        bbox: Option<String>,
        /// 21 2-D keypoints in RHD's order (JSON list of [u, v] or null);
        /// for a folder of images, a folder of NAME.json.
        #[arg(long)]
        keypoints_2d: Option<PathBuf>,
        /// Intrinsics `fx,fy,cx,cy`, or a JSON file with the 3x3 K.
        #[arg(long)]
        intrinsics: Option<String>,
        /// Which hand the images show (left hands are mirrored in and out).
        #[arg(long, value_enum, default_value = "right")]
        hand: HandArg,
        /// Images per network call.
        #[arg(long, default_value_t = 32)]
        batch_size: usize,
        /// Skip the PNG pictures.
        #[arg(long)]
        no_picture: bool,
    },
    /// Write a trained run's subject as a hand model in the reference
    /// format (refined rest skeleton, rest mesh with the identity
    /// corrective, skinning weights with dW_beta where trained):
    /// `dhm pose --hand-model DIR` then poses it like the run's decoder with
    /// the pose corrective off.
    Export {
        /// Run directory.
        #[arg(long)]
        run: PathBuf,
        /// Output hand-model directory.
        #[arg(long)]
        out: PathBuf,
        /// Also write the rest mesh as `DIR/rest_mesh.obj` (mm).
        #[arg(long)]
        obj: bool,
        /// Also write the rest mesh as `DIR/rest_mesh.glb` (binary glTF, in
        /// metres as the format prescribes).
        #[arg(long)]
        glb: bool,
        /// Also write the pose corrective's weights
        /// (`DIR/pose_corrective.safetensors`); `dhm pose --hand-model DIR`
        /// applies them.
        #[arg(long)]
        with_pose_corrective: bool,
    },
    /// Dataset tools.
    Data {
        #[command(subcommand)]
        command: DataCommand,
    },
}

/// Which hand an image shows.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum HandArg {
    /// A right hand (as trained).
    Right,
    /// A left hand: mirrored in and out.
    Left,
}

#[derive(Debug, Subcommand)]
enum DataCommand {
    /// Print what a dataset holds (sequences, frames, cameras, samples per
    /// split, invalid joints, missing depth maps, depth range) and write a
    /// contact-sheet PNG of crops with depth maps and projected joints.
    Inspect(dhm_train::inspect_cmd::DataInspectArgs),
}

/// The `--hand-model` argument, or the bundled hand model.
fn hand_model_dir(arg: Option<PathBuf>) -> PathBuf {
    arg.unwrap_or_else(dhm_model::bundled_hand_model_dir)
}

fn main() -> Result<()> {
    dhm_train::alloc::tune_allocator_for_tensors();
    let cli = Cli::parse();
    match cli.command {
        Command::Pose {
            hand_model,
            input,
            output,
            obj,
        } => dhm_train::pose_cmd::run_pose(
            &hand_model_dir(hand_model),
            &input,
            &output,
            obj.as_deref(),
            &cli.backend.device()?,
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
                &hand_model_dir(hand_model),
                &input,
                &cameras,
                &out,
                (width, height),
                &cli.backend.device()?,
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
            train_frames,
            train_poses,
            skin,
            subjects,
            population,
            format,
            rhd_samples,
            rhd_subjects,
            rhd_capture_subject,
        } => {
            let hand_model = hand_model_dir(hand_model);
            if format == dhm_train::synth_cmd::SynthFormatArg::Rhd {
                if rhd_samples.len() != 2 {
                    anyhow::bail!(
                        "--rhd-samples: expected TRAIN,EVAL (two counts), got {rhd_samples:?}"
                    );
                }
                let mut config = dhm_data::synth::RhdSynthConfig::new(&hand_model, seed);
                config.training_samples = rhd_samples[0];
                config.evaluation_samples = rhd_samples[1];
                config.subjects = rhd_subjects;
                config.capture_subject_seed = rhd_capture_subject;
                let library = dhm_data::synth::PoseLibrary::bundled()?;
                let (train, eval) = dhm_data::synth::synthesize_rhd(&config, &library, &out, true)?;
                let people = match rhd_capture_subject {
                    Some(s) => format!("the subject of capture seed {s}"),
                    None => format!("{rhd_subjects} people"),
                };
                println!(
                    "wrote {train} training and {eval} evaluation samples of {people} (RHD layout) to {}",
                    out.display()
                );
                return Ok(());
            }
            let s = dhm_train::synth_cmd::run_synth(
                &hand_model,
                &out,
                subject,
                seed,
                &dhm_train::synth_cmd::CaptureOptions {
                    preset,
                    train_frames,
                    train_poses,
                    skin,
                    subjects,
                    population,
                },
            )?;
            for (k, s) in s.iter().enumerate() {
                println!(
                    "subject {} (seed {}): wrote {} frames x {} cameras ({} images; train {:?}, test {:?}) to {}",
                    subject + k as u32,
                    seed + k as u64,
                    s.frames,
                    s.cameras.len(),
                    s.images,
                    s.split.train_sequences,
                    s.split.test_sequences,
                    out.display()
                );
            }
            Ok(())
        }
        Command::Train {
            data,
            subject,
            out,
            preset,
            variant,
            resume,
            stop_after,
            epochs,
            batch_size,
            lr,
            lr_milestones,
            decoder_warmup_epochs,
            train_seed,
            decoder_lr_factor,
            skeleton_lr_factor,
            checkpoint_every,
            keep_checkpoints,
            encoder_kernels,
            augmentation,
            encoder_width,
            identity_dim,
            skeleton_corrective,
            schedule,
            encoder_losses,
            theta_weight,
            corrective_l2,
            splits,
            pretrained,
            hand_model,
            ablations,
            subjects,
            steps_per_subject,
            quiet,
        } => {
            use dhm_train::run_config::{DataConfig, RunConfig};
            anyhow::ensure!(
                encoder_width != Some(0),
                "--encoder-width must be at least 1"
            );
            let hand_model = hand_model_dir(hand_model);
            let nv = dhm_model::HandModel::load(&hand_model)?
                .rig_data()
                .template_vertices
                .len();
            let data = DataConfig {
                root: data,
                subject,
                split_file: splits,
                krt: dhm_data::krt::KrtReadConfig::default(),
            };
            let mut config =
                RunConfig::preset(preset, variant, data, hand_model, nv).with_ablations(&ablations);
            config.pretrained_backbone = pretrained;
            let config = config.with_overrides(&dhm_train::run_config::TrainOverrides {
                epochs,
                batch_size,
                learning_rate: lr,
                lr_milestones,
                decoder_warmup_epochs,
                decoder_lr_factor,
                skeleton_lr_factor,
                checkpoint_every,
                keep_checkpoints,
                encoder_kernels: encoder_kernels.map(Into::into),
                augmentation: augmentation.map(Into::into),
                encoder_width,
                identity_dim,
                skeleton_form: skeleton_corrective.map(Into::into),
                seed: train_seed,
                schedule,
                encoder_losses,
                theta_weight,
                corrective_l2,
            });
            if !subjects.is_empty() {
                let summary = dhm_train::cross_identity::train_identities(
                    &config,
                    &subjects,
                    steps_per_subject,
                    &out,
                    &dhm_train::cross_identity::IdentityRunOptions {
                        backend: cli.backend,
                        resume,
                        progress: !quiet,
                        stop_after,
                    },
                )?;
                print_identity_summary(&summary, &out);
                return Ok(());
            }
            let summary = dhm_train::train_cmd::train(
                &config,
                &out,
                &dhm_train::train_cmd::TrainOptions {
                    backend: cli.backend,
                    resume,
                    stop_after,
                    progress: !quiet,
                },
            )?;
            print_summary(&summary);
            Ok(())
        }
        Command::TrainGeneral {
            decoder_from,
            data,
            data_format,
            out,
            decoder,
            epochs,
            batch_size,
            lr,
            max_samples,
            train_seed,
            theta_limit_weight,
            theta_limit_deg,
            resume,
            stop_after,
            quiet,
        } => {
            use dhm_train::general::{GeneralConfig, train_general};
            anyhow::ensure!(epochs > 0, "--epochs must be at least 1");
            let source = dhm_train::run_config::RunConfig::read(&decoder_from.join("config.json"))?;
            let mut config =
                GeneralConfig::for_run(&source, &decoder_from, &data, data_format, epochs);
            config.decoder = decoder;
            config.max_samples = max_samples;
            if let Some(b) = batch_size {
                config.optim.batch_size = b;
            }
            if let Some(lr) = lr {
                config.optim.learning_rate = lr;
            }
            if let Some(seed) = train_seed {
                config.seed = seed;
            }
            if let Some(w) = theta_limit_weight {
                config.theta_limit_weight = w;
            }
            if let Some(d) = theta_limit_deg {
                config.theta_limit_deg = d;
            }
            let summary = train_general(
                &config,
                &out,
                &dhm_train::train_cmd::TrainOptions {
                    backend: cli.backend,
                    resume,
                    stop_after,
                    progress: !quiet,
                },
            )?;
            print_summary(&summary);
            Ok(())
        }
        Command::FitIdentity {
            run,
            data,
            subject,
            frames,
            out,
            steps,
            resume,
            quiet,
        } => {
            let summary = dhm_train::cross_identity::fit_identity(
                &dhm_train::cross_identity::FitIdentityOptions {
                    run,
                    data,
                    subject,
                    frames,
                    out: out.clone(),
                    steps,
                    run_options: dhm_train::cross_identity::IdentityRunOptions {
                        backend: cli.backend,
                        resume,
                        progress: !quiet,
                        stop_after: None,
                    },
                },
            )?;
            print_identity_summary(&summary, &out);
            Ok(())
        }
        Command::TrainTexture {
            from,
            out,
            preset,
            steps,
            texture_weight,
            resume,
            quiet,
        } => {
            use dhm_train::texture_stage::{TextureStageConfig, TextureStageOptions};
            let fitted = dhm_train::staged::FittedPoses::read(
                &from
                    .join(dhm_train::staged::FIT_DIR)
                    .join(dhm_train::staged::FITTED_POSES),
            )?;
            let mut config = TextureStageConfig::preset(preset, fitted.frames.len());
            if let Some(n) = steps {
                // Milestones keep their share of the schedule.
                let scale = n as f64 / config.steps as f64;
                config.lr_milestones = config
                    .lr_milestones
                    .iter()
                    .map(|&m| (m as f64 * scale).round() as u64)
                    .collect();
                config.steps = n;
            }
            if let Some(w) = texture_weight {
                config.texture_weight = w;
            }
            let report = dhm_train::texture_stage::train_texture(&TextureStageOptions {
                from,
                out,
                config,
                backend: cli.backend,
                resume,
                progress: !quiet,
            })?;
            println!("{}", dhm_train::texture_stage::report_markdown(&report));
            Ok(())
        }
        Command::EvalGeneral {
            run,
            data,
            max_samples,
            batch_size,
            sheet,
        } => {
            let report = dhm_train::general_eval::run_general_eval(
                &run,
                &dhm_train::general_eval::GeneralEvalOptions {
                    backend: cli.backend,
                    data,
                    split: dhm_data::rhd::RhdSplit::Evaluation,
                    max_samples,
                    batch_size,
                    sheet,
                },
            )?;
            println!("{}", report.to_markdown());
            Ok(())
        }
        Command::Eval {
            run,
            data,
            subject,
            renders,
            obj_dir,
            batch_size,
            without,
            split,
            quiet,
        } => {
            let report = dhm_train::eval_cmd::run_eval(
                &run,
                &dhm_train::eval_cmd::EvalOptions {
                    backend: cli.backend,
                    data,
                    subject,
                    renders,
                    obj_dir,
                    batch_size,
                    progress: !quiet,
                    test_time_ablations: without,
                    split,
                },
            )?;
            print!("{}", report.to_markdown());
            println!("wrote {}", run.join(split.report_files().0).display());
            Ok(())
        }
        Command::Infer {
            run,
            image,
            out,
            bbox,
            keypoints_2d,
            intrinsics,
            hand,
            batch_size,
            no_picture,
        } => {
            use dhm_train::infer_cmd::{InferOptions, LocationRequest};
            let location = match (bbox, keypoints_2d) {
                (Some(b), _) => LocationRequest::Box(
                    dhm_data::hand_input::parse_bbox(&b)
                        .map_err(|e| anyhow::anyhow!("--bbox {e}"))?,
                ),
                (None, Some(k)) => LocationRequest::Keypoints(k),
                (None, None) => LocationRequest::WholeImage,
            };
            let intrinsics = intrinsics
                .map(|k| -> anyhow::Result<_> {
                    let path = PathBuf::from(&k);
                    if path.is_file() {
                        Ok(dhm_data::hand_input::read_intrinsics(&path)?)
                    } else {
                        dhm_data::hand_input::parse_intrinsics(&k)
                            .map_err(|e| anyhow::anyhow!("--intrinsics {e}"))
                    }
                })
                .transpose()?;
            let options = InferOptions {
                location,
                intrinsics,
                hand: match hand {
                    HandArg::Right => dhm_data::keypoints::Hand::Right,
                    HandArg::Left => dhm_data::keypoints::Hand::Left,
                },
                batch_size,
                picture: !no_picture,
            };
            let s = dhm_train::infer_cmd::run_infer(&run, &image, &out, &options, cli.backend)?;
            let placed = s.outputs.iter().filter(|o| o.placement.is_some()).count();
            println!(
                "wrote {} mesh(es) to {} ({placed} placed in the camera); {:.1} images/s (read {:.2} s, networks {:.2} s, write {:.2} s)",
                s.outputs.len(),
                out.display(),
                s.images_per_s,
                s.read_s,
                s.network_s,
                s.write_s
            );
            Ok(())
        }
        Command::Export {
            run,
            out,
            obj,
            glb,
            with_pose_corrective,
        } => {
            let e = dhm_train::export_cmd::run_export(
                &run,
                &out,
                obj,
                glb,
                with_pose_corrective,
                cli.backend,
            )?;
            println!(
                "wrote {} from {} (largest joint displacement {:.3} mm, largest vertex offset {:.3} mm{})",
                e.out.display(),
                e.checkpoint.display(),
                e.bind_offset_mm,
                e.max_vertex_offset_mm,
                e.obj
                    .as_ref()
                    .map(|p| format!("; rest mesh {}", p.display()))
                    .unwrap_or_default()
            );
            Ok(())
        }
        Command::Data {
            command: DataCommand::Inspect(args),
        } => dhm_train::inspect_cmd::run_data_inspect(&args),
    }
}

/// The last line of `dhm train` and `dhm train-general`.
fn print_identity_summary(summary: &dhm_train::cross_identity::IdentitySummary, out: &Path) {
    if !summary.finished {
        println!(
            "stopped after {} steps; continue with --resume",
            summary.steps
        );
        return;
    }
    println!(
        "{} steps; codes of subjects {:?} in {}",
        summary.steps,
        summary.codes.subjects,
        out.join(dhm_train::cross_identity::CODES_JSON).display()
    );
    if let Some(r) = &summary.report {
        print!("{}", r.markdown());
    }
}

fn print_summary(summary: &dhm_train::train_cmd::TrainSummary) {
    println!(
        "trained {}/{} steps ({} skipped) on {} samples, {:.0} ms/step; checkpoint {}",
        summary.steps_done,
        summary.total_steps,
        summary.skipped_steps,
        summary.samples,
        summary.mean_step_ms,
        summary.checkpoint.display()
    );
}

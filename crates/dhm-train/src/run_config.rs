//! The typed configuration of one training run, saved as `RUN/config.json`.

use std::path::{Path, PathBuf};

use dhm_data::augment::Augmentation;
use dhm_data::batch::{ExampleConfig, PrefetchConfig};
use dhm_data::{crop::ImageSize, krt::KrtReadConfig};
use dhm_losses::{LaplacianTarget, LossConfig, Term};
use dhm_model::DeepHandMeshConfig;
use dhm_model::nn::{
    CorrectiveSwitches, DecoderLayout, EncoderHead, HandDecoderConfig, PoseEncoderConfig,
    ResNetConfig, ResNetDepth, SkeletonCorrectiveForm,
};
use dhm_skin::Kernels;
use serde::{Deserialize, Serialize};

/// Named training presets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum TrainPreset {
    /// CPU-sized (the embedded `cargo xtask train`): ResNet-18 at 1/4 width
    /// on 128 x 128 crops, 4 views of 96 x 96, batch 8, Adam 1e-3 for 7
    /// epochs, x0.1 at epoch 6, everything trained from the first step (as
    /// in the paper).
    #[default]
    Default,
    /// The paper: ResNet-50 on 256 x 256, 6 views of 256 x 256, batch 32,
    /// Adam 1e-4 for 35 epochs, x0.1 at epochs 30 and 32.
    Paper,
}

/// Which model is trained.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ModelVariant {
    /// The paper's model (skeleton, identity and pose correctives).
    #[default]
    Full,
    /// The template with LBS only: no correctives (the comparison baseline).
    Baseline,
}

/// How the full model is trained.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// The paper's procedure: encoder and decoder trained together from the
    /// first step, on the images (the `paper` preset; configs saved before
    /// the field existed read as this).
    #[default]
    EndToEnd,
    /// The model built first, the encoder second (see [`StagedSchedule`]).
    Staged(StagedSchedule),
}

/// The staged schedule of a full model, in three phases:
///
/// 1. **Inverse kinematics**: one free pose vector per training frame,
///    fitted to that frame's 3D joints through the untrained decoder
///    (template skeleton), all frames in every step, pose loss only.
/// 2. **Model building**: those pose vectors and the decoder's correctives
///    optimised together on the pose, depth, penetration and Laplacian
///    losses (no images, no encoder), so the identity correctives cannot
///    absorb an encoder's pose error.
/// 3. **Encoder**: a fresh encoder trained on the images against the frozen
///    decoder with the [`OptimConfig`] schedule, on the pose loss (and
///    optionally all losses) plus an L1 loss towards the frame's fitted pose
///    vector (`theta_weight`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StagedSchedule {
    /// Inverse-kinematics steps (phase 1).
    pub ik_steps: u64,
    /// Adam learning rate of the pose vectors in phase 1 (radians).
    pub ik_lr: f64,
    /// Model-building steps (phase 2).
    pub fit_steps: u64,
    /// Frames per model-building step (one random input camera each; its
    /// depth views are drawn as in training).
    pub fit_batch_frames: usize,
    /// Depth views per frame in phase 2.
    pub fit_views: usize,
    /// The decoder's Adam learning rate in phase 2 (the skeleton
    /// corrective's is this times [`OptimConfig::skeleton_lr_factor`]).
    pub fit_lr: f64,
    /// The pose vectors' Adam learning rate in phase 2 (radians).
    pub fit_pose_lr: f64,
    /// Phase-2 steps at which both phase-2 learning rates are multiplied by
    /// [`OptimConfig::lr_gamma`].
    pub fit_lr_milestones: Vec<u64>,
    /// Losses of phase 3.
    pub encoder_losses: EncoderStageLosses,
    /// Weight of phase 3's L1 loss `mean |theta - theta_fit|` (radians)
    /// towards the fitted pose vectors; 0 = off.
    pub theta_weight: f64,
}

/// The losses of the encoder phase of a [`StagedSchedule`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum EncoderStageLosses {
    /// The pose (joint) loss only: no rendering, no mesh losses.
    Pose,
    /// Every configured loss, as in end-to-end training.
    All,
}

impl StagedSchedule {
    /// The CPU-sized schedule of the `default` preset.
    pub fn default_preset() -> Self {
        Self {
            ik_steps: 150,
            ik_lr: 0.03,
            fit_steps: 700,
            fit_batch_frames: 8,
            fit_views: 4,
            fit_lr: 1e-3,
            fit_pose_lr: 3e-3,
            fit_lr_milestones: vec![500],
            encoder_losses: EncoderStageLosses::Pose,
            theta_weight: 30.0,
        }
    }

    /// The learning rates of phase-2 step `step`: decoder (the skeleton
    /// corrective apart) and pose vectors.
    pub fn fit_rates_at(&self, step: u64, gamma: f64) -> (f64, f64) {
        let drops = self
            .fit_lr_milestones
            .iter()
            .filter(|&&m| step >= m)
            .count();
        let f = gamma.powi(drops as i32);
        (self.fit_lr * f, self.fit_pose_lr * f)
    }

    fn validate(&self) -> anyhow::Result<()> {
        let positive = |name: &str, v: f64| {
            anyhow::ensure!(
                v.is_finite() && v > 0.0,
                "field `schedule.staged.{name}` must be finite and > 0, got {v}"
            );
            Ok(())
        };
        positive("ik_lr", self.ik_lr)?;
        positive("fit_lr", self.fit_lr)?;
        positive("fit_pose_lr", self.fit_pose_lr)?;
        anyhow::ensure!(
            self.theta_weight.is_finite() && self.theta_weight >= 0.0,
            "field `schedule.staged.theta_weight` must be finite and >= 0, got {}",
            self.theta_weight
        );
        anyhow::ensure!(
            self.fit_batch_frames > 0,
            "field `schedule.staged.fit_batch_frames` must be > 0"
        );
        anyhow::ensure!(
            self.fit_views > 0,
            "field `schedule.staged.fit_views` must be > 0"
        );
        Ok(())
    }
}

/// Command-line spelling of the [`Schedule`] kinds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ScheduleArg {
    /// The paper's end-to-end training (with the paper's free skeleton
    /// offsets unless `--skeleton-corrective` says otherwise).
    EndToEnd,
    /// Model building first, then the encoder against the frozen decoder.
    Staged,
}

/// Where the capture is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DataConfig {
    /// Dataset root (holding `images/` and `annotations/`).
    pub root: PathBuf,
    /// Subject number.
    pub subject: u32,
    /// Split file (JSON [`dhm_data::layout::SplitConfig`]); default
    /// `ROOT/splits.json`, or the authors' sequence selection where there
    /// is none ([`dhm_data::layout::DatasetLayout::split`]).
    pub split_file: Option<PathBuf>,
    /// How `annotations/KRT_512` is read.
    pub krt: KrtReadConfig,
}

/// Overrides of a preset's values (`dhm train` flags); `None` keeps the
/// preset's value.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrainOverrides {
    /// [`OptimConfig::epochs`].
    pub epochs: Option<u64>,
    /// [`OptimConfig::batch_size`].
    pub batch_size: Option<usize>,
    /// [`OptimConfig::learning_rate`].
    pub learning_rate: Option<f64>,
    /// [`OptimConfig::lr_milestones`].
    pub lr_milestones: Option<Vec<u64>>,
    /// [`OptimConfig::decoder_warmup_epochs`].
    pub decoder_warmup_epochs: Option<u64>,
    /// [`OptimConfig::decoder_lr_factor`].
    pub decoder_lr_factor: Option<f64>,
    /// [`OptimConfig::skeleton_lr_factor`].
    pub skeleton_lr_factor: Option<f64>,
    /// [`RunConfig::checkpoint_every`].
    pub checkpoint_every: Option<u64>,
    /// [`RunConfig::keep_checkpoints`].
    pub keep_checkpoints: Option<usize>,
    /// [`RunConfig::encoder_kernels`].
    pub encoder_kernels: Option<Kernels>,
    /// [`ExampleConfig::augmentation`].
    pub augmentation: Option<Augmentation>,
    /// The encoder backbone's `base_width` (channels of its stem and first
    /// stage; 16 in the default preset, 64 in torchvision's networks).
    pub encoder_width: Option<usize>,
    /// The length of the decoder's identity code
    /// (`HandDecoderConfig::identity_dim`, 32 in both presets, as the paper).
    pub identity_dim: Option<usize>,
    /// The decoder's skeleton-corrective form
    /// (`HandDecoderConfig::skeleton_form`).
    pub skeleton_form: Option<SkeletonCorrectiveForm>,
    /// [`RunConfig::seed`].
    pub seed: Option<u64>,
    /// [`RunConfig::schedule`]: `EndToEnd` also restores the paper's free
    /// skeleton offsets unless `skeleton_form` is given.
    pub schedule: Option<ScheduleArg>,
    /// [`StagedSchedule::encoder_losses`] (staged runs only).
    pub encoder_losses: Option<EncoderStageLosses>,
    /// [`StagedSchedule::theta_weight`] (staged runs only).
    pub theta_weight: Option<f64>,
    /// Turns on the L2 regulariser of the correctives with this weight
    /// (per mm^2; [`dhm_losses::CorrectiveL2Config`]).
    pub corrective_l2: Option<f64>,
}

/// Optimiser and schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OptimConfig {
    /// Samples per step.
    pub batch_size: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Epochs (passes over the training samples).
    pub epochs: u64,
    /// Epochs at which the learning rate is multiplied by `lr_gamma`.
    pub lr_milestones: Vec<u64>,
    /// Learning-rate factor at each milestone.
    pub lr_gamma: f64,
    /// Epochs at the start during which only the encoder is updated (the
    /// decoder's correctives stay at their initial values), so that the
    /// correctives then fit what the pose cannot explain instead of
    /// absorbing the untrained encoder's systematic errors. 0 = none (the
    /// paper and the reference train everything from the start).
    #[serde(default)]
    pub decoder_warmup_epochs: u64,
    /// The decoder's learning rate relative to the encoder's (1 = one
    /// learning rate for everything, as the paper and the reference).
    #[serde(default = "one")]
    pub decoder_lr_factor: f64,
    /// The skeleton corrective's learning rate relative to the rest of the
    /// decoder's (1 = the decoder's; the paper and the reference have one
    /// learning rate). `dS` is a single `[J, 3]` offset shared by every
    /// frame, so it moves far faster than the encoder can learn poses and
    /// can absorb the encoder's systematic pose error; a factor < 1 slows
    /// it down (0.1 over five seeds: a better ground-truth-pose
    /// skeleton on three, worse test P_err; see the README).
    #[serde(default = "one")]
    pub skeleton_lr_factor: f64,
}

/// The learning rates of one step, per parameter group.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LearningRates {
    /// The encoder's.
    pub encoder: f64,
    /// The decoder's, the skeleton corrective apart.
    pub decoder: f64,
    /// The skeleton corrective's.
    pub skeleton: f64,
}

fn one() -> f64 {
    1.0
}

impl OptimConfig {
    /// The learning rate during `epoch`.
    pub fn learning_rate_at(&self, epoch: u64) -> f64 {
        let drops = self.lr_milestones.iter().filter(|&&m| epoch >= m).count();
        self.learning_rate * self.lr_gamma.powi(drops as i32)
    }

    /// The learning rate of each parameter group during `epoch`.
    pub fn learning_rates_at(&self, epoch: u64) -> LearningRates {
        let encoder = self.learning_rate_at(epoch);
        let decoder = encoder * self.decoder_lr_factor;
        LearningRates {
            encoder,
            decoder,
            skeleton: decoder * self.skeleton_lr_factor,
        }
    }
}

/// Skipping steps whose loss is not finite.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct NanGuardConfig {
    /// Abort after this many consecutive skipped steps.
    pub max_consecutive_skips: u64,
}

/// [`RunConfig::keep_checkpoints`] of the presets (and of configs saved
/// before the field existed).
fn default_keep_checkpoints() -> usize {
    2
}

/// Everything a run needs, saved as `RUN/config.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunConfig {
    /// Preset it was made from.
    pub preset: TrainPreset,
    /// Full model or LBS-only baseline.
    pub variant: ModelVariant,
    /// The capture.
    pub data: DataConfig,
    /// Hand-model directory (reference format).
    pub hand_model_dir: PathBuf,
    /// Networks (the decoder's `num_vertices` is the hand model's).
    pub network: DeepHandMeshConfig,
    /// Optional torchvision ImageNet weights for the backbone (`.pth` or
    /// `.safetensors`).
    pub pretrained_backbone: Option<PathBuf>,
    /// Crops and views.
    pub examples: ExampleConfig,
    /// Optimiser (of the encoder phase in a staged schedule).
    pub optim: OptimConfig,
    /// End-to-end or staged (full model only; the baseline always trains
    /// end to end).
    #[serde(default)]
    pub schedule: Schedule,
    /// Loss terms and weights.
    pub losses: LossConfig,
    /// Steps between checkpoints (and one at the end).
    pub checkpoint_every: u64,
    /// How many of the newest checkpoints are kept: older ones are deleted
    /// after each save (0 keeps every checkpoint). A checkpoint of the
    /// default preset is ~230 MB.
    #[serde(default = "default_keep_checkpoints")]
    pub keep_checkpoints: usize,
    /// Where the encoder's backbone runs on the CPU backends (wgpu and
    /// CUDA always use Burn's tensor convolutions): `host`, the presets'
    /// choice, runs every convolution, batch norm and pool on the host
    /// kernels (several times faster in training, the same math up to f32
    /// rounding); `tensor` on Burn's ops. A config without the field (or
    /// with its older name `stem_kernels`) reads as `tensor`, so older runs
    /// resume unchanged.
    #[serde(default, alias = "stem_kernels")]
    pub encoder_kernels: Kernels,
    /// Seed of the batches and view draws.
    pub seed: u64,
    /// Data worker threads.
    pub prefetch: PrefetchConfig,
    /// NaN/inf guard.
    pub nan_guard: NanGuardConfig,
}

/// Ablation switches (the paper's "without ..." rows).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::Args)]
pub struct Ablations {
    /// Train without the pose (joint) loss.
    #[arg(long)]
    pub no_pose_loss: bool,
    /// Train without the depth loss.
    #[arg(long)]
    pub no_depth_loss: bool,
    /// Train without the penetration loss.
    #[arg(long)]
    pub no_penetration_loss: bool,
    /// Train without the Laplacian regulariser.
    #[arg(long)]
    pub no_laplacian_loss: bool,
    /// Without the skeleton corrective.
    #[arg(long)]
    pub no_skeleton_corrective: bool,
    /// Without the identity vertex corrective.
    #[arg(long)]
    pub no_identity_corrective: bool,
    /// Without the pose vertex corrective.
    #[arg(long)]
    pub no_pose_corrective: bool,
    /// With the supplement's skinning-weight corrective.
    #[arg(long)]
    pub skinning_weight_corrective: bool,
    /// Which mesh the Laplacian smooths; default: the preset's.
    #[arg(long, value_enum)]
    pub laplacian_target: Option<LaplacianTargetArg>,
    /// The corrective networks' layout: the paper's (the presets') or the
    /// reference code's (skeleton corrective hidden 64, pose corrective from
    /// the Euler angles).
    #[arg(long, value_enum)]
    #[serde(default)]
    pub decoder_layout: Option<DecoderLayoutArg>,
}

/// Command-line spelling of [`Kernels`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum KernelsArg {
    /// Burn's tensor convolutions.
    Tensor,
    /// The host backbone kernels (CPU backends; the presets' choice).
    Host,
}

impl From<KernelsArg> for Kernels {
    fn from(a: KernelsArg) -> Self {
        match a {
            KernelsArg::Tensor => Kernels::Tensor,
            KernelsArg::Host => Kernels::Host,
        }
    }
}

/// Command-line spelling of the input augmentation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum AugmentationArg {
    /// No augmentation.
    None,
    /// Rotation +-30 degrees, zoom 0.85-1.15,
    /// shift +-8 %, colour gains 0.8-1.2.
    Standard,
}

impl From<AugmentationArg> for Augmentation {
    fn from(a: AugmentationArg) -> Self {
        match a {
            AugmentationArg::None => Augmentation::none(),
            AugmentationArg::Standard => Augmentation::standard(),
        }
    }
}

/// Command-line spelling of [`SkeletonCorrectiveForm`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SkeletonFormArg {
    /// A free offset per joint (the paper).
    Free,
    /// Finger bones change their lengths only; the palm's joints keep free
    /// offsets.
    BoneLength,
}

impl From<SkeletonFormArg> for SkeletonCorrectiveForm {
    fn from(a: SkeletonFormArg) -> Self {
        match a {
            SkeletonFormArg::Free => SkeletonCorrectiveForm::Free,
            SkeletonFormArg::BoneLength => SkeletonCorrectiveForm::BoneLength,
        }
    }
}

/// Command-line spelling of [`DecoderLayout`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
pub enum DecoderLayoutArg {
    /// [`DecoderLayout::Paper`].
    Paper,
    /// [`DecoderLayout::Reference`].
    Reference,
}

impl From<DecoderLayoutArg> for DecoderLayout {
    fn from(a: DecoderLayoutArg) -> Self {
        match a {
            DecoderLayoutArg::Paper => DecoderLayout::Paper,
            DecoderLayoutArg::Reference => DecoderLayout::Reference,
        }
    }
}

/// Command-line spelling of [`LaplacianTarget`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
pub enum LaplacianTargetArg {
    /// The output mesh (reference code and paper).
    PosedMesh,
    /// The per-vertex correctives `dM` (rest pose): keeps the template's detail.
    VertexCorrective,
}

impl From<LaplacianTargetArg> for LaplacianTarget {
    fn from(a: LaplacianTargetArg) -> Self {
        match a {
            LaplacianTargetArg::PosedMesh => LaplacianTarget::PosedMesh,
            LaplacianTargetArg::VertexCorrective => LaplacianTarget::VertexCorrective,
        }
    }
}

fn term(disabled: bool) -> Term {
    if disabled {
        Term::Disabled
    } else {
        Term::Enabled
    }
}

impl RunConfig {
    /// The configuration of `preset` on the bundled hand model with no
    /// dataset (`data.root` is `unused`): the training step that
    /// benchmarks, examples and tests build without reading a capture.
    pub fn preset_without_data(
        preset: TrainPreset,
        variant: ModelVariant,
        num_vertices: usize,
    ) -> Self {
        let data = DataConfig {
            root: "unused".into(),
            subject: 1,
            split_file: None,
            krt: dhm_data::krt::KrtReadConfig::default(),
        };
        Self::preset(
            preset,
            variant,
            data,
            dhm_model::bundled_hand_model_dir(),
            num_vertices,
        )
    }

    /// The configuration of `preset` for a dataset and hand model with
    /// `num_vertices` vertices.
    pub fn preset(
        preset: TrainPreset,
        variant: ModelVariant,
        data: DataConfig,
        hand_model_dir: PathBuf,
        num_vertices: usize,
    ) -> Self {
        let correctives = match variant {
            ModelVariant::Full => CorrectiveSwitches::paper(),
            ModelVariant::Baseline => CorrectiveSwitches::none(),
        };
        let decoder = HandDecoderConfig::new(
            DecoderLayout::Paper,
            num_vertices,
            1000 + data.subject as u64,
        )
        .with_correctives(correctives);
        // The default preset builds the full model in stages (model first,
        // encoder second) with bone-length skeleton offsets, the form of the
        // subjects this studio and real hands differ by; `--schedule
        // end-to-end` restores the paper's procedure and free offsets.
        let default_schedule = match variant {
            ModelVariant::Full => Schedule::Staged(StagedSchedule::default_preset()),
            ModelVariant::Baseline => Schedule::EndToEnd,
        };
        let default_decoder = match default_schedule {
            Schedule::Staged(_) => decoder
                .clone()
                .with_skeleton_form(Some(SkeletonCorrectiveForm::BoneLength)),
            Schedule::EndToEnd => decoder.clone(),
        };
        let size = |s: u32| ImageSize {
            width: s,
            height: s,
        };
        match preset {
            TrainPreset::Default => RunConfig {
                preset,
                variant,
                data,
                hand_model_dir,
                network: DeepHandMeshConfig::new(
                    PoseEncoderConfig::new(
                        ResNetConfig::new(ResNetDepth::R18).with_base_width(16),
                        EncoderHead::Paper,
                    ),
                    // The paper's free skeleton offsets. Bone lengths only
                    // (`--skeleton-corrective bone-length`) give
                    // a far better subject skeleton on the ground-truth pose
                    // (five seeds: P_err 3.33 vs 5.23 mm) but slightly worse
                    // test errors on 6 of 7 runs over two subjects (means
                    // 16.21 / 5.85 vs 16.07 / 5.74 mm; README).
                    default_decoder,
                ),
                pretrained_backbone: None,
                examples: ExampleConfig {
                    input: size(128),
                    render: size(96),
                    views: 4,
                    ..ExampleConfig::default()
                },
                optim: OptimConfig {
                    batch_size: 8,
                    learning_rate: 1e-3,
                    epochs: 7,
                    lr_milestones: vec![6],
                    lr_gamma: 0.1,
                    // 2 (the encoder alone first) was the default until
                    // measured against 0: training everything from the start, as the
                    // paper does, gave better P_err, V_err and shape on
                    // both seeds (README).
                    decoder_warmup_epochs: 0,
                    // 0.1 and 0.3 were tried: better shape
                    // with the ground-truth pose, no better test margins.
                    decoder_lr_factor: 1.0,
                    skeleton_lr_factor: 1.0,
                },
                schedule: default_schedule,
                losses: LossConfig::default(),
                checkpoint_every: 100,
                keep_checkpoints: default_keep_checkpoints(),
                encoder_kernels: Kernels::Host,
                seed: 7,
                prefetch: PrefetchConfig::default(),
                nan_guard: NanGuardConfig {
                    max_consecutive_skips: 20,
                },
            },
            TrainPreset::Paper => RunConfig {
                preset,
                variant,
                data,
                hand_model_dir,
                network: DeepHandMeshConfig::new(
                    PoseEncoderConfig::new(ResNetConfig::new(ResNetDepth::R50), EncoderHead::Paper),
                    decoder,
                ),
                pretrained_backbone: None,
                examples: ExampleConfig::default(),
                optim: OptimConfig {
                    batch_size: 32,
                    learning_rate: 1e-4,
                    epochs: 35,
                    lr_milestones: vec![30, 32],
                    lr_gamma: 0.1,
                    decoder_warmup_epochs: 0,
                    decoder_lr_factor: 1.0,
                    skeleton_lr_factor: 1.0,
                },
                schedule: Schedule::EndToEnd,
                losses: LossConfig::default(),
                checkpoint_every: 1000,
                keep_checkpoints: default_keep_checkpoints(),
                encoder_kernels: Kernels::Host,
                seed: 7,
                prefetch: PrefetchConfig {
                    workers: 4,
                    prefetch: 4,
                },
                nan_guard: NanGuardConfig {
                    max_consecutive_skips: 20,
                },
            },
        }
    }

    /// Replaces the values `o` sets and keeps the others.
    pub fn with_overrides(mut self, o: &TrainOverrides) -> Self {
        let optim = &mut self.optim;
        if let Some(e) = o.epochs {
            optim.epochs = e;
        }
        if let Some(b) = o.batch_size {
            optim.batch_size = b;
        }
        if let Some(lr) = o.learning_rate {
            optim.learning_rate = lr;
        }
        if let Some(m) = &o.lr_milestones {
            optim.lr_milestones = m.clone();
        }
        if let Some(w) = o.decoder_warmup_epochs {
            optim.decoder_warmup_epochs = w;
        }
        if let Some(f) = o.decoder_lr_factor {
            optim.decoder_lr_factor = f;
        }
        if let Some(f) = o.skeleton_lr_factor {
            optim.skeleton_lr_factor = f;
        }
        if let Some(c) = o.checkpoint_every {
            self.checkpoint_every = c;
        }
        if let Some(k) = o.keep_checkpoints {
            self.keep_checkpoints = k;
        }
        if let Some(k) = o.encoder_kernels {
            self.encoder_kernels = k;
        }
        if let Some(a) = o.augmentation {
            self.examples.augmentation = a;
        }
        match o.schedule {
            None => {}
            Some(ScheduleArg::EndToEnd) => {
                self.schedule = Schedule::EndToEnd;
                self.network.decoder.skeleton_form = None;
            }
            Some(ScheduleArg::Staged) => {
                if !matches!(self.schedule, Schedule::Staged(_)) {
                    self.schedule = Schedule::Staged(StagedSchedule::default_preset());
                    self.network.decoder.skeleton_form = Some(SkeletonCorrectiveForm::BoneLength);
                }
            }
        }
        if let Some(f) = o.skeleton_form {
            self.network.decoder.skeleton_form = Some(f);
        }
        if let Schedule::Staged(st) = &mut self.schedule {
            if let Some(l) = o.encoder_losses {
                st.encoder_losses = l;
            }
            if let Some(w) = o.theta_weight {
                st.theta_weight = w;
            }
        }
        if let Some(w) = o.encoder_width {
            self.network.encoder.backbone.base_width = w;
        }
        if let Some(d) = o.identity_dim {
            self.network.decoder.identity_dim = d;
        }
        if let Some(w) = o.corrective_l2 {
            self.losses.corrective_l2.term = dhm_losses::Term::Enabled;
            self.losses.corrective_l2.weight = w;
        }
        if let Some(seed) = o.seed {
            self.seed = seed;
        }
        self
    }

    /// Applies ablation switches.
    pub fn with_ablations(mut self, a: &Ablations) -> Self {
        self.losses.pose.term = term(a.no_pose_loss);
        self.losses.depth.term = term(a.no_depth_loss);
        self.losses.penetration.term = term(a.no_penetration_loss);
        self.losses.laplacian.term = term(a.no_laplacian_loss);
        if let Some(t) = a.laplacian_target {
            self.losses.laplacian.target = t.into();
        }
        if let Some(l) = a.decoder_layout {
            self.network.decoder.layout = l.into();
        }
        let c = &mut self.network.decoder.correctives;
        if self.variant == ModelVariant::Full {
            c.skeleton = !a.no_skeleton_corrective;
            c.identity_vertex = !a.no_identity_corrective;
            c.pose_vertex = !a.no_pose_corrective;
            c.skinning_weight = a.skinning_weight_corrective;
        }
        self
    }

    /// The encoder's kernels on a backend whose hot paths take `backend`:
    /// the configured ones where the backend takes host kernels (the CPU),
    /// the tensor ops elsewhere. Training, evaluation and inference all use
    /// this.
    pub fn encoder_kernels_on(&self, backend: Kernels) -> Kernels {
        match backend {
            Kernels::Host => self.encoder_kernels,
            Kernels::Tensor => Kernels::Tensor,
        }
    }

    /// Reads `config.json`; errors name the file, line and column.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let config: Self = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}:{}:{}: {e}", path.display(), e.line(), e.column()))?;
        config
            .validate()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(config)
    }

    /// Checks every value a run relies on; the error names the field.
    pub fn validate(&self) -> anyhow::Result<()> {
        fn positive(field: &str, v: f64) -> anyhow::Result<()> {
            anyhow::ensure!(
                v.is_finite() && v > 0.0,
                "field `{field}` must be finite and > 0, got {v}"
            );
            Ok(())
        }
        fn within(field: &str, v: usize, lo: usize, hi: usize) -> anyhow::Result<()> {
            anyhow::ensure!(
                (lo..=hi).contains(&v),
                "field `{field}` must be in {lo}..={hi}, got {v}"
            );
            Ok(())
        }
        let o = &self.optim;
        within("optim.batch_size", o.batch_size, 1, 1 << 16)?;
        positive("optim.learning_rate", o.learning_rate)?;
        anyhow::ensure!(o.epochs > 0, "field `optim.epochs` must be > 0");
        positive("optim.lr_gamma", o.lr_gamma)?;
        positive("optim.decoder_lr_factor", o.decoder_lr_factor)?;
        positive("optim.skeleton_lr_factor", o.skeleton_lr_factor)?;
        anyhow::ensure!(
            self.checkpoint_every > 0,
            "field `checkpoint_every` must be > 0"
        );
        let e = &self.examples;
        // The ResNet halves its input five times: below 32 pixels a stage
        // would have no pixel left.
        within("examples.input.width", e.input.width as usize, 32, 4096)?;
        within("examples.input.height", e.input.height as usize, 32, 4096)?;
        within("examples.render.width", e.render.width as usize, 1, 4096)?;
        within("examples.render.height", e.render.height as usize, 1, 4096)?;
        within("examples.views", e.views, 1, 1024)?;
        positive("examples.box_scale", e.box_scale)?;
        e.augmentation
            .validate()
            .map_err(|m| anyhow::anyhow!("field `examples.augmentation`: {m}"))?;
        let k = &self.data.krt;
        within("data.krt.image_width", k.image_width as usize, 1, 1 << 16)?;
        within("data.krt.image_height", k.image_height as usize, 1, 1 << 16)?;
        positive("data.krt.intrinsics_scale", k.intrinsics_scale)?;
        let d = &self.network.decoder;
        within("network.decoder.num_vertices", d.num_vertices, 1, 1 << 24)?;
        within("network.decoder.identity_dim", d.identity_dim, 1, 1 << 16)?;
        anyhow::ensure!(
            d.num_joints == dhm_skin::NUM_JOINTS,
            "field `network.decoder.num_joints` must be {}, got {}",
            dhm_skin::NUM_JOINTS,
            d.num_joints
        );
        anyhow::ensure!(
            d.init_std.is_finite() && d.init_std >= 0.0,
            "field `network.decoder.init_std` must be finite and >= 0, got {}",
            d.init_std
        );
        within(
            "network.encoder.backbone.base_width",
            self.network.encoder.backbone.base_width,
            1,
            4096,
        )?;
        within("prefetch.workers", self.prefetch.workers, 1, 1024)?;
        if let Schedule::Staged(staged) = &self.schedule {
            staged.validate()?;
        }
        self.losses
            .validate()
            .map_err(|e| anyhow::anyhow!("field `losses`: {e}"))?;
        Ok(())
    }

    /// The hand-model folder to load: `hand_model_dir`, or, when that
    /// names a bundled template that is not there (a run made from another
    /// checkout or machine, or by a binary whose source is gone), the
    /// bundled template embedded in this binary.
    pub fn hand_model_path(&self) -> PathBuf {
        if self.hand_model_dir.exists() {
            return self.hand_model_dir.clone();
        }
        dhm_model::BundledHandModel::of_path(&self.hand_model_dir)
            .map_or_else(|| self.hand_model_dir.clone(), |b| b.dir())
    }

    /// Its paths made absolute (against the working directory), so that
    /// the saved `config.json` works from any working directory.
    pub fn with_absolute_paths(mut self) -> std::io::Result<Self> {
        self.data.root = std::path::absolute(&self.data.root)?;
        self.hand_model_dir = std::path::absolute(&self.hand_model_dir)?;
        if let Some(p) = &self.data.split_file {
            self.data.split_file = Some(std::path::absolute(p)?);
        }
        if let Some(p) = &self.pretrained_backbone {
            self.pretrained_backbone = Some(std::path::absolute(p)?);
        }
        Ok(self)
    }

    /// Checks the run against the hand model it names (`dir`, with
    /// `num_vertices` vertices).
    pub fn check_hand_model(&self, dir: &Path, num_vertices: usize) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.network.decoder.num_vertices == num_vertices,
            "field `network.decoder.num_vertices` is {}, but the hand model {} has {num_vertices} vertices",
            self.network.decoder.num_vertices,
            dir.display()
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data() -> DataConfig {
        DataConfig {
            root: PathBuf::from("data"),
            subject: 1,
            split_file: None,
            krt: KrtReadConfig::default(),
        }
    }

    #[test]
    fn paths_resolve_from_anywhere_and_bundled_templates_travel() {
        let c = RunConfig::preset(
            TrainPreset::Default,
            ModelVariant::Full,
            data(),
            PathBuf::from("hand"),
            10,
        )
        .with_absolute_paths()
        .unwrap();
        assert!(c.data.root.is_absolute() && c.hand_model_dir.is_absolute());
        // A run made in another checkout (or by a binary whose source is
        // gone) names a bundled folder that is not here: this binary's copy.
        for (name, b) in [
            ("hand_model", dhm_model::BundledHandModel::HandModel),
            ("hand_model_low", dhm_model::BundledHandModel::HandModelLow),
        ] {
            let moved = RunConfig {
                hand_model_dir: PathBuf::from("/gone/checkout/crates/dhm-model/../../assets")
                    .join(name),
                ..c.clone()
            };
            assert_eq!(moved.hand_model_path(), b.dir());
            assert!(moved.hand_model_path().join("hand.obj").is_file());
        }
        // A user's own folder is never replaced.
        let own = RunConfig {
            hand_model_dir: PathBuf::from("/gone/my_scan_model"),
            ..c.clone()
        };
        assert_eq!(own.hand_model_path(), PathBuf::from("/gone/my_scan_model"));
    }

    #[test]
    fn overrides_replace_only_what_they_set() {
        let preset = || {
            RunConfig::preset(
                TrainPreset::Default,
                ModelVariant::Full,
                data(),
                PathBuf::from("hand"),
                10,
            )
        };
        let json = |c: &RunConfig| serde_json::to_value(c).unwrap();
        assert_eq!(
            json(&preset().with_overrides(&TrainOverrides::default())),
            json(&preset())
        );
        let o = TrainOverrides {
            epochs: Some(11),
            batch_size: Some(4),
            learning_rate: Some(5e-4),
            lr_milestones: Some(vec![9, 10]),
            decoder_warmup_epochs: Some(3),
            decoder_lr_factor: Some(0.3),
            skeleton_lr_factor: Some(0.1),
            checkpoint_every: Some(50),
            keep_checkpoints: Some(0),
            encoder_kernels: Some(Kernels::Tensor),
            augmentation: Some(Augmentation::standard()),
            encoder_width: Some(32),
            identity_dim: Some(12),
            skeleton_form: Some(SkeletonCorrectiveForm::Free),
            seed: Some(2),
            schedule: None,
            encoder_losses: Some(EncoderStageLosses::All),
            theta_weight: Some(3.0),
            corrective_l2: Some(0.02),
        };
        let c = preset().with_overrides(&o);
        let mut expected = preset();
        expected.optim.epochs = 11;
        expected.optim.batch_size = 4;
        expected.optim.learning_rate = 5e-4;
        expected.optim.lr_milestones = vec![9, 10];
        expected.optim.decoder_warmup_epochs = 3;
        expected.optim.decoder_lr_factor = 0.3;
        expected.optim.skeleton_lr_factor = 0.1;
        expected.checkpoint_every = 50;
        expected.keep_checkpoints = 0;
        expected.encoder_kernels = Kernels::Tensor;
        expected.examples.augmentation = Augmentation::standard();
        expected.network.encoder.backbone.base_width = 32;
        expected.network.decoder.identity_dim = 12;
        expected.network.decoder.skeleton_form = Some(SkeletonCorrectiveForm::Free);
        expected.seed = 2;
        expected.losses.corrective_l2.term = dhm_losses::Term::Enabled;
        expected.losses.corrective_l2.weight = 0.02;
        if let Schedule::Staged(st) = &mut expected.schedule {
            st.encoder_losses = EncoderStageLosses::All;
            st.theta_weight = 3.0;
        }
        assert_eq!(json(&c), json(&expected));
        assert_ne!(json(&c), json(&preset()));
        // The host kernels only where the backend skins on the host.
        assert_eq!(c.encoder_kernels_on(Kernels::Host), Kernels::Tensor);
        assert_eq!(preset().encoder_kernels_on(Kernels::Host), Kernels::Host);
        assert_eq!(
            preset().encoder_kernels_on(Kernels::Tensor),
            Kernels::Tensor
        );
        assert_eq!(c.optim.learning_rate_at(8), 5e-4);
        assert!((c.optim.learning_rate_at(9) - 5e-5).abs() < 1e-12);
        let r = c.optim.learning_rates_at(9);
        assert!((r.encoder - 5e-5).abs() < 1e-12);
        assert!((r.decoder - 1.5e-5).abs() < 1e-12);
        assert!((r.skeleton - 1.5e-6).abs() < 1e-12);
    }

    #[test]
    fn schedules_of_the_presets_and_their_skeleton_forms() {
        let full = |p| RunConfig::preset(p, ModelVariant::Full, data(), "hm".into(), 10);
        // The paper: end to end, free offsets.
        let paper = full(TrainPreset::Paper);
        assert_eq!(paper.schedule, Schedule::EndToEnd);
        assert_eq!(paper.network.decoder.skeleton_form, None);
        // The default: staged, bone lengths.
        let default = full(TrainPreset::Default);
        assert!(matches!(default.schedule, Schedule::Staged(_)));
        assert_eq!(
            default.network.decoder.skeleton_form,
            Some(SkeletonCorrectiveForm::BoneLength)
        );
        // `--schedule end-to-end` on the default is its earlier procedure
        // exactly: end to end with the paper's free offsets.
        let e2e = |form| {
            full(TrainPreset::Default).with_overrides(&TrainOverrides {
                schedule: Some(ScheduleArg::EndToEnd),
                skeleton_form: form,
                ..TrainOverrides::default()
            })
        };
        assert_eq!(e2e(None).schedule, Schedule::EndToEnd);
        assert_eq!(e2e(None).network.decoder.skeleton_form, None);
        assert_eq!(
            e2e(Some(SkeletonCorrectiveForm::BoneLength))
                .network
                .decoder
                .skeleton_form,
            Some(SkeletonCorrectiveForm::BoneLength)
        );
        // `--schedule staged` on the paper preset.
        let staged = full(TrainPreset::Paper).with_overrides(&TrainOverrides {
            schedule: Some(ScheduleArg::Staged),
            ..TrainOverrides::default()
        });
        assert!(matches!(staged.schedule, Schedule::Staged(_)));
        // The baseline always trains end to end.
        let b = RunConfig::preset(
            TrainPreset::Default,
            ModelVariant::Baseline,
            data(),
            "hm".into(),
            10,
        );
        assert_eq!(b.schedule, Schedule::EndToEnd);
        // A config saved before schedules existed reads as end to end.
        let mut v = serde_json::to_value(&paper).unwrap();
        v.as_object_mut().unwrap().remove("schedule");
        let old: RunConfig = serde_json::from_value(v).unwrap();
        assert_eq!(old.schedule, Schedule::EndToEnd);
        // Staged values are validated.
        let mut bad = full(TrainPreset::Default);
        if let Schedule::Staged(st) = &mut bad.schedule {
            st.fit_pose_lr = f64::NAN;
        }
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("schedule.staged.fit_pose_lr"), "{e}");
    }

    #[test]
    fn learning_rate_drops_at_the_milestones() {
        let c = RunConfig::preset(
            TrainPreset::Paper,
            ModelVariant::Full,
            data(),
            "hm".into(),
            10,
        );
        assert_eq!(c.optim.learning_rate_at(0), 1e-4);
        assert_eq!(c.optim.learning_rate_at(29), 1e-4);
        assert!((c.optim.learning_rate_at(30) - 1e-5).abs() < 1e-18);
        assert!((c.optim.learning_rate_at(34) - 1e-6).abs() < 1e-18);
    }

    #[test]
    fn baseline_has_no_correctives_and_ablations_apply() {
        let b = RunConfig::preset(
            TrainPreset::Default,
            ModelVariant::Baseline,
            data(),
            "hm".into(),
            10,
        );
        assert_eq!(b.network.decoder.correctives, CorrectiveSwitches::none());
        let a = Ablations {
            no_depth_loss: true,
            no_pose_corrective: true,
            decoder_layout: Some(DecoderLayoutArg::Reference),
            ..Ablations::default()
        };
        let f = RunConfig::preset(
            TrainPreset::Default,
            ModelVariant::Full,
            data(),
            "hm".into(),
            10,
        )
        .with_ablations(&a);
        assert_eq!(f.losses.depth.term, Term::Disabled);
        assert_eq!(f.losses.pose.term, Term::Enabled);
        assert_eq!(f.network.decoder.layout, DecoderLayout::Reference);
        assert_eq!(
            RunConfig::preset(
                TrainPreset::Default,
                ModelVariant::Full,
                data(),
                "hm".into(),
                10
            )
            .network
            .decoder
            .layout,
            DecoderLayout::Paper
        );
        assert!(
            f.network.decoder.correctives.skeleton && !f.network.decoder.correctives.pose_vertex
        );
        // Serde round trip.
        let text = serde_json::to_string(&f).unwrap();
        let back: RunConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(serde_json::to_string(&back).unwrap(), text);
    }
}

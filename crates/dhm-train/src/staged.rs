//! The staged schedule of a full model ([`StagedSchedule`]): the subject's
//! model is built from the capture's 3D joints and depth maps with one free
//! pose vector per training frame (inverse kinematics first, then poses and
//! correctives together; no images, no encoder), and only then is an encoder
//! trained on the images against the frozen decoder. The identity
//! correctives thus fit the subject, never an encoder's pose error.
//!
//! Files: `RUN/fit/` holds the model-building phases like a run of its own
//! (`checkpoints/` with the decoder and the pose vectors, `metrics.jsonl`,
//! `loss_curves.png`) and, once they are done, `RUN/fit/fitted_poses.json`
//! (every frame's fitted pose vector); the encoder phase then writes the
//! run's usual `checkpoints/` and metrics. Both resume exactly.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::module::{Module, Param};
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::tensor::{DType, Device, Int, Tensor, TensorData};
use dhm_data::batch::{BatchPlan, ExampleConfig, ExampleLoader, PrefetchLoader};
use dhm_data::layout::Sample;
use dhm_losses::{DeepHandMeshLoss, LossConfig, LossValues, Term};
use dhm_model::atomic::write_atomic;
use dhm_model::{DeepHandMesh, nn::HandDecoder};
use dhm_raster::RasterConfig;
use dhm_skin::NUM_DOF;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use crate::backend::BackendKind;
use crate::checkpoint::{
    TrainState, latest_checkpoint, load_module, load_optimizer, prune_checkpoints, read_state,
    save_checkpoint,
};
use crate::run_config::{EncoderStageLosses, LearningRates, RunConfig, StagedSchedule};
use crate::run_setup::{Setup, template_weights};
use crate::step::{BatchShape, StepInputs, StepTimes, apply_step, batch_tensors, ms, step_losses};
use crate::train_cmd::{MetricsRow, NanGuard, plot_metrics, read_metrics, write_metrics};

/// `RUN/fit`: the model-building phases of a staged run.
pub const FIT_DIR: &str = "fit";
/// `RUN/fit/fitted_poses.json`: written when model building is done.
pub const FITTED_POSES: &str = "fitted_poses.json";

/// What the model-building phases optimise: the decoder (inside a whole
/// [`DeepHandMesh`], whose encoder stays at its initialisation) and one pose
/// vector per training frame.
#[derive(Module, Debug)]
pub struct FitModel {
    /// The model; only its decoder is trained here.
    pub model: DeepHandMesh,
    /// `[F, 28]` pose vectors, one per frame (radians).
    pub poses: Param<Tensor<2>>,
}

impl FitModel {
    /// The pose vectors as `fitted_poses.json` holds them, one per frame of
    /// `frames` (the order of the rows).
    pub(crate) fn fitted_poses(
        &self,
        frames: &Frames,
        ik_pose_loss: f64,
        fit_losses: Option<LossValues>,
    ) -> Result<FittedPoses> {
        let thetas = self
            .poses
            .val()
            .try_into_vec_as::<f64>()
            .map_err(|e| anyhow::anyhow!("pose vectors: {e:?}"))?;
        Ok(FittedPoses {
            frames: frames
                .keys
                .iter()
                .enumerate()
                .map(|(i, (sequence, frame))| FittedFrame {
                    sequence: sequence.clone(),
                    frame: *frame,
                    theta: thetas[i * NUM_DOF..(i + 1) * NUM_DOF].to_vec(),
                })
                .collect(),
            ik_pose_loss,
            fit_losses,
        })
    }
}

/// One frame's fitted pose vector.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FittedFrame {
    /// Sequence name.
    pub sequence: String,
    /// Frame number.
    pub frame: u32,
    /// The 28 pose parameters (radians).
    pub theta: Vec<f64>,
}

/// `RUN/fit/fitted_poses.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FittedPoses {
    /// Every training frame, in the order of first appearance among the
    /// training samples.
    pub frames: Vec<FittedFrame>,
    /// The pose loss (reference reduction, mm) over all frames after the
    /// inverse kinematics (template skeleton).
    pub ik_pose_loss: f64,
    /// The losses of the last model-building step.
    pub fit_losses: Option<LossValues>,
}

impl FittedPoses {
    /// Reads the file; errors name it.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
        serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}:{}:{}: {e}", path.display(), e.line(), e.column()))
    }

    /// The pose vector of each frame key.
    fn by_frame(&self) -> HashMap<(String, u32), Vec<f64>> {
        self.frames
            .iter()
            .map(|f| ((f.sequence.clone(), f.frame), f.theta.clone()))
            .collect()
    }

    /// The `[B * 28]` pose vectors of `samples` (row-major), or an error
    /// naming a sample whose frame was not fitted.
    pub fn thetas_of(&self, samples: &[&Sample], path: &Path) -> Result<Vec<f32>> {
        let by = self.by_frame();
        let mut out = Vec::with_capacity(samples.len() * NUM_DOF);
        for s in samples {
            let theta = by.get(&(s.sequence.clone(), s.frame)).with_context(|| {
                format!(
                    "{}: no fitted pose for sequence `{}` frame {}",
                    path.display(),
                    s.sequence,
                    s.frame
                )
            })?;
            anyhow::ensure!(
                theta.len() == NUM_DOF,
                "{}: sequence `{}` frame {}: theta has {} values, expected {NUM_DOF}",
                path.display(),
                s.sequence,
                s.frame,
                theta.len()
            );
            out.extend(theta.iter().map(|&t| t as f32));
        }
        Ok(out)
    }
}

/// The training frames of a sample list: frame keys in order of first
/// appearance and, per frame, its first sample.
pub(crate) struct Frames {
    pub keys: Vec<(String, u32)>,
    pub first_sample: Vec<usize>,
}

impl Frames {
    /// `[F, J, 3]` annotated joints (world mm) and `[F, J]` validity of
    /// every frame, from its first sample.
    pub fn joint_targets(&self, samples: &[Sample], device: &Device) -> (Tensor<3>, Tensor<2>) {
        let (nf, nj) = (self.keys.len(), dhm_skin::NUM_JOINTS);
        let joints: Vec<f32> = self
            .first_sample
            .iter()
            .flat_map(|&i| samples[i].joints.joints.iter().flatten().map(|&x| x as f32))
            .collect();
        let valid: Vec<f32> = self
            .first_sample
            .iter()
            .flat_map(|&i| {
                samples[i]
                    .joints
                    .valid
                    .iter()
                    .map(|&v| f32::from(u8::from(v)))
            })
            .collect();
        let opts = (device, DType::F32);
        (
            Tensor::from_data(TensorData::new(joints, [nf, nj, 3]), opts),
            Tensor::from_data(TensorData::new(valid, [nf, nj]), opts),
        )
    }

    pub fn new(samples: &[Sample]) -> Self {
        let mut index = HashMap::new();
        let (mut keys, mut first_sample) = (Vec::new(), Vec::new());
        for (i, s) in samples.iter().enumerate() {
            let key = (s.sequence.clone(), s.frame);
            if !index.contains_key(&key) {
                index.insert(key.clone(), keys.len());
                keys.push(key);
                first_sample.push(i);
            }
        }
        Self { keys, first_sample }
    }
}

/// The inverse kinematics' rate at its step `step` of `steps`: `base`
/// with a cosine decay to a tenth.
pub(crate) fn ik_rate(base: f64, step: u64, steps: u64) -> f64 {
    let progress = step as f64 / steps.max(1) as f64;
    base * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos()))
}

/// `config` with the examples of model building: `views` depth views per
/// frame, no augmentation (the frames' poses are free variables; an
/// augmented crop would not change them).
pub(crate) fn model_building_config(config: &RunConfig, views: usize) -> RunConfig {
    RunConfig {
        examples: ExampleConfig {
            views,
            augmentation: dhm_data::augment::Augmentation::none(),
            ..config.examples.clone()
        },
        ..config.clone()
    }
}

/// The loss configuration with only the pose term kept.
pub fn pose_only(config: &LossConfig) -> LossConfig {
    let mut c = config.clone();
    c.depth.term = Term::Disabled;
    c.penetration.term = Term::Disabled;
    c.laplacian.term = Term::Disabled;
    c.corrective_l2.term = Term::Disabled;
    c
}

/// The losses of the encoder phase of `staged`.
pub(crate) fn encoder_stage_losses(
    setup: &Setup,
    config: &RunConfig,
    staged: &StagedSchedule,
) -> Result<DeepHandMeshLoss> {
    let cfg = match staged.encoder_losses {
        EncoderStageLosses::Pose => pose_only(&config.losses),
        EncoderStageLosses::All => config.losses.clone(),
    };
    Ok(DeepHandMeshLoss::new(
        setup.hand.hand_model.parents(),
        setup.hand.hand_model.segmentation(),
        setup.hand.hand_model.faces(),
        &cfg,
    )?)
}

/// The Adam a backend trains with: the fused host pass on the CPU
/// backends, Burn's tensor-op Adam on GPUs (same numbers and checkpoint
/// format).
pub(crate) fn optimizer_for(backend: BackendKind) -> ModuleOptimizer {
    match backend {
        BackendKind::Cpu | BackendKind::Ndarray => crate::fused_adam::FusedAdam::default().init(),
        BackendKind::Wgpu | BackendKind::Cuda => AdamConfig::new().init(),
    }
}

pub(crate) fn progress(total: u64, position: u64, prefix: &str, enabled: bool) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {wide_bar} {pos}/{len} steps {per_sec} ETA {eta} {msg}",
        )
        .expect("valid template"),
    );
    bar.set_prefix(prefix.to_string());
    bar.set_position(position);
    bar.reset_eta();
    bar
}

/// What [`build_subject_model`] ended with.
pub(crate) enum Built {
    /// Done: the trained model (its decoder is the subject's model) and the
    /// fitted poses.
    Done(DeepHandMesh, FittedPoses),
    /// Stopped (with a checkpoint) after this many of its steps.
    Stopped(u64),
}

/// Steps of the model-building phases.
pub fn model_building_steps(staged: &StagedSchedule) -> u64 {
    staged.ik_steps + staged.fit_steps
}

/// Runs (or resumes, or, when already done, loads) the inverse-kinematics
/// and model-building phases of a staged run into `RUN/fit`, stopping after
/// `stop_after` of their steps when given.
#[allow(clippy::too_many_lines)]
pub(crate) fn build_subject_model(
    config: &RunConfig,
    staged: &StagedSchedule,
    run: &Path,
    s: &Setup,
    samples: &[Sample],
    backend: BackendKind,
    show_progress: bool,
    stop_after: Option<u64>,
    device: &Device,
) -> Result<Built> {
    let fit_run = run.join(FIT_DIR);
    std::fs::create_dir_all(&fit_run).with_context(|| format!("{}", fit_run.display()))?;
    let frames = Frames::new(samples);
    let nf = frames.keys.len();
    device.seed(config.seed);
    let model = config
        .network
        .init(&template_weights(&s.hand.hand_model), device);
    let poses = Param::from_tensor(Tensor::<2>::zeros([nf, NUM_DOF], (device, DType::F32)));
    let mut fit = FitModel { model, poses };
    let poses_path = fit_run.join(FITTED_POSES);
    let total_steps = model_building_steps(staged);
    let newest = latest_checkpoint(&fit_run)?;
    // The fitted poses are those of the final checkpoint; when that one is
    // not intact, model building resumes from the newest that is and writes
    // them again (bit-identical: the phases resume exactly).
    let finished = match &newest {
        Some(dir) if poses_path.is_file() => read_state(dir)?.step == total_steps,
        _ => false,
    };
    if let (true, Some(dir)) = (finished, &newest) {
        fit = load_module(dir, fit)?;
        let fitted = FittedPoses::read(&poses_path)?;
        anyhow::ensure!(
            fitted.frames.len() == nf,
            "{}: {} frames, but the training split has {nf}",
            poses_path.display(),
            fitted.frames.len()
        );
        eprintln!("model building: done before ({})", poses_path.display());
        return Ok(Built::Done(fit.model, fitted));
    }
    let mut optimizer = optimizer_for(backend);
    let end = stop_after.map_or(total_steps, |s| s.min(total_steps));
    let mut state = TrainState {
        step: 0,
        total_steps,
        skipped_steps: 0,
    };
    let mut rows = Vec::new();
    if let Some(dir) = newest {
        fit = load_module(&dir, fit)?;
        optimizer = load_optimizer(&dir, optimizer)?;
        state = read_state(&dir)?;
        rows = read_metrics(&fit_run)?;
        rows.retain(|r| r.step < state.step);
        eprintln!(
            "model building: resuming {} at step {}/{total_steps}",
            fit_run.display(),
            state.step
        );
    }
    let skinning = backend.kernels();
    let raster = RasterConfig::default();
    // Phase 1: every frame in every step, pose loss only.
    let ik_losses = DeepHandMeshLoss::new(
        s.hand.hand_model.parents(),
        s.hand.hand_model.segmentation(),
        s.hand.hand_model.faces(),
        &pose_only(&config.losses),
    )?;
    let (all_joints, all_valid) = frames.joint_targets(samples, device);
    // Phase 2: frame batches through the training loader (one sample per
    // frame; its depth views drawn per step as in training).
    let frame_samples: Vec<Sample> = frames
        .first_sample
        .iter()
        .map(|&i| samples[i].clone())
        .collect();
    let fit_config = model_building_config(config, staged.fit_views);
    let examples = fit_config.examples.clone();
    let loader = Arc::new(ExampleLoader::new(
        s.capture.layout.clone(),
        config.data.subject,
        &s.capture.cameras,
        frame_samples,
        examples,
        config.seed,
    )?);
    let plan = BatchPlan {
        samples: nf,
        batch_size: staged.fit_batch_frames.min(nf),
        seed: config.seed,
    };
    let fit_start = state.step.saturating_sub(staged.ik_steps);
    let mut prefetch = PrefetchLoader::start(
        loader,
        plan,
        fit_start,
        end.saturating_sub(staged.ik_steps),
        config.prefetch,
    );
    let bar = progress(total_steps, state.step, "build model", show_progress);
    let mut guard = NanGuard::new(config.nan_guard.max_consecutive_skips, state.skipped_steps);
    let mut ik_pose_loss = f64::NAN;
    let mut last_checkpoint = PathBuf::new();
    while state.step < end {
        let t0 = Instant::now();
        let step = state.step;
        let in_ik = step < staged.ik_steps;
        let mut times = StepTimes::default();
        let (terms, backward, pose_lr, decoder_lr) = if in_ik {
            let theta = fit.poses.val();
            let inputs = StepInputs {
                rig: &s.hand.rig,
                losses: &ik_losses,
                joints: all_joints.clone(),
                valid: all_valid.clone(),
                depth: None,
                skinning,
            };
            let (terms, backward) = step_losses(&fit.model, theta, &inputs, &mut times)?;
            let lr = ik_rate(staged.ik_lr, step, staged.ik_steps);
            (terms, backward, lr, 0.0)
        } else {
            let batch = prefetch
                .next_batch()
                .context("data workers stopped early")??;
            times.data_ms = ms(t0);
            let bt = batch_tensors(&batch, BatchShape::of(&fit_config), device);
            let rows: Vec<i64> = batch.examples.iter().map(|e| e.sample as i64).collect();
            let index =
                Tensor::<1, Int>::from_data(TensorData::new(rows.clone(), [rows.len()]), device);
            let theta = fit.poses.val().select(0, index);
            let inputs = StepInputs::of_batch(
                &s.hand.rig,
                &s.hand.faces,
                &s.hand.losses,
                &bt,
                &raster,
                skinning,
            );
            let (terms, backward) = step_losses(&fit.model, theta, &inputs, &mut times)?;
            let (decoder_lr, pose_lr) =
                staged.fit_rates_at(step - staged.ik_steps, config.optim.lr_gamma);
            (terms, backward, pose_lr, decoder_lr)
        };
        let values = terms.values();
        if in_ik {
            ik_pose_loss = values.pose.unwrap_or(f64::NAN);
        }
        let finite = guard.check(values.total)?;
        state.skipped_steps = guard.skipped;
        if finite {
            let t = Instant::now();
            let decoder = (!in_ik).then_some(&fit.model.decoder);
            let grads = backward.gradients_for(&terms.total, &fit.poses, decoder);
            times.backward_ms = ms(t);
            let t = Instant::now();
            fit = apply_step(
                &mut optimizer,
                fit,
                grads,
                LearningRates {
                    encoder: pose_lr,
                    decoder: decoder_lr,
                    skeleton: decoder_lr * config.optim.skeleton_lr_factor,
                },
            );
            times.optimizer_ms = ms(t);
        }
        times.total_ms = ms(t0);
        rows.push(MetricsRow::new(
            step,
            u64::from(!in_ik),
            if in_ik { pose_lr } else { decoder_lr },
            values.clone(),
            !finite,
            times,
        ));
        state.step += 1;
        bar.set_position(state.step);
        bar.set_message(format!(
            "{} loss {:.3} (pose {:.2} depth {:.3} pen {:.3} lap {:.4})",
            if in_ik { "ik" } else { "fit" },
            values.total,
            values.pose.unwrap_or(0.0),
            values.depth.unwrap_or(0.0),
            values.penetration.unwrap_or(0.0),
            values.laplacian.unwrap_or(0.0)
        ));
        if state.step.is_multiple_of(config.checkpoint_every)
            || state.step == end
            || state.step == staged.ik_steps
        {
            write_metrics(&fit_run, &rows)?;
            last_checkpoint = save_checkpoint(&fit_run, &fit, &optimizer, &state)?;
            prune_checkpoints(&fit_run, config.keep_checkpoints.max(1))?;
        }
    }
    bar.finish();
    drop(prefetch);
    write_metrics(&fit_run, &rows)?;
    if state.step < total_steps {
        return Ok(Built::Stopped(state.step));
    }
    if !rows.is_empty() {
        plot_metrics(
            &fit_run,
            &rows,
            "model building (IK, then poses + correctives)",
        )?;
    }
    if ik_pose_loss.is_nan() {
        ik_pose_loss = rows
            .iter()
            .filter(|r| r.step < staged.ik_steps)
            .filter_map(|r| r.loss.pose)
            .next_back()
            .unwrap_or(f64::NAN);
    }
    let fitted = fit.fitted_poses(
        &frames,
        ik_pose_loss,
        rows.last()
            .filter(|r| r.step >= staged.ik_steps)
            .map(|r| r.loss.clone()),
    )?;
    write_atomic(
        &poses_path,
        serde_json::to_string_pretty(&fitted)?.as_bytes(),
    )
    .with_context(|| format!("{}", poses_path.display()))?;
    eprintln!(
        "model building: {} frames; pose loss after IK {:.3} mm, last step {:?} ({})",
        nf,
        ik_pose_loss,
        fitted.fit_losses.as_ref().and_then(|l| l.pose),
        last_checkpoint.display()
    );
    Ok(Built::Done(fit.model, fitted))
}

/// The decoder of a staged run's encoder phase: frozen (no gradients).
pub fn frozen(decoder: HandDecoder) -> HandDecoder {
    decoder.no_grad()
}

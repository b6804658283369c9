//! Cross-identity hand models: one decoder for many subjects, each with an
//! identity code learned jointly with it (auto-decoder style, an L2 prior
//! on the codes), and a new subject's code fitted from a few of its frames
//! with the decoder frozen.
//!
//! Training (`dhm train --subjects 1,2,...`) is the staged schedule's model
//! building over every subject at once: one free pose vector per training
//! frame of every subject (inverse kinematics on the frame's 3D joints
//! first, subject by subject), then the shared decoder, the codes and the
//! poses optimised together on the pose, depth, penetration and Laplacian
//! losses, one subject per step in turn. No images and no encoder: the
//! model is judged on the ground-truth pose, where the encoder plays no
//! part. Fitting (`dhm fit-identity`) runs the same loop with the decoder
//! frozen, one subject, `F` of its frames, the code starting at the mean
//! of the training codes.
//!
//! Files of a training run `RUN`: `config.json` (the base run config; its
//! subject is the first one), `identities.json` ([`IdentitiesFile`]: the
//! subjects and the schedule), `identities/` (checkpoints of the decoder,
//! codes and poses, `metrics.jsonl`, `loss_curves.png`; resumes exactly),
//! `identity_codes.json` ([`IdentityCodes`]), `checkpoints/` (the whole
//! model with the first subject's code in the decoder, which `dhm eval` and
//! `dhm export` read) and `identity_report.{json,md}` (ground-truth-pose
//! errors per subject, [`evaluate_identities`]); [`identity_space_png`] draws the rest
//! hand at each code. A fitted identity `OUT` has the same
//! files for its one subject, so `dhm export --run OUT` writes it in the
//! reference hand-model format.

mod evaluate;
mod fitting;
mod picture;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::module::Param;
use burn::tensor::{DType, Device, Tensor, TensorData};
use dhm_data::layout::Sample;
use dhm_losses::LossValues;
use dhm_model::atomic::write_atomic;
use dhm_model::nn::identity_code_from_seed;
use dhm_skin::NUM_DOF;
use serde::{Deserialize, Serialize};

use crate::backend::BackendKind;
use crate::checkpoint::{
    TrainState, latest_checkpoint, load_model, prune_checkpoints, save_checkpoint,
};
use crate::run_config::{DataConfig, RunConfig, Schedule, StagedSchedule};
use crate::run_setup::{Capture, capture, hand_setup, template_weights};
use crate::staged::Frames;

pub use evaluate::{
    IDENTITY_REPORT, IdentityReport, IdentityRow, MEAN_CODE_ROW, OWN_CODE_ROW, TEMPLATE_ROW,
    evaluate_identities,
};
pub use fitting::{IdentityFit, Latents};
pub use picture::identity_space_png;

/// `RUN/identities.json`: what the run was started with.
pub const IDENTITIES_JSON: &str = "identities.json";
/// `RUN/identities/`: the loop's checkpoints and metrics.
pub const IDENTITIES_DIR: &str = "identities";
/// `RUN/identity_codes.json`: the learned (or fitted) codes.
pub const CODES_JSON: &str = "identity_codes.json";

/// The schedule of the identity loop (training and fitting alike).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IdentitySchedule {
    /// Inverse-kinematics steps per subject (all its frames in each).
    pub ik_steps_per_subject: u64,
    /// Adam rate of the pose vectors during the inverse kinematics
    /// (radians; cosine decay to a tenth).
    pub ik_lr: f64,
    /// Steps of the joint optimisation, over all subjects (one subject per
    /// step, in turn).
    pub fit_steps: u64,
    /// Frames per step (one random input camera each).
    pub fit_batch_frames: usize,
    /// Depth views per frame.
    pub fit_views: usize,
    /// The decoder's Adam rate (the skeleton corrective's is this times the
    /// run's `skeleton_lr_factor`); `None`: the decoder is frozen.
    pub decoder_lr: Option<f64>,
    /// The pose vectors' Adam rate (radians).
    pub pose_lr: f64,
    /// The codes' Adam rate.
    pub code_lr: f64,
    /// Weight of the codes' prior `mean(z^2)` (a Gaussian prior N(0, 1) up
    /// to a constant), added to the loss of every step.
    pub code_prior: f64,
    /// Steps of the joint optimisation at which all its rates are
    /// multiplied by the run's `lr_gamma`.
    pub lr_milestones: Vec<u64>,
}

impl IdentitySchedule {
    /// Training on `subjects` subjects after a staged schedule: its
    /// inverse kinematics per subject, its model-building steps per subject
    /// scaled by `steps_per_subject / fit_steps` (the same decoder rates),
    /// the rate drop at the same fraction of the steps.
    pub fn training(staged: &StagedSchedule, subjects: usize, steps_per_subject: u64) -> Self {
        let total = steps_per_subject * subjects as u64;
        let scale = total as f64 / staged.fit_steps.max(1) as f64;
        Self {
            ik_steps_per_subject: staged.ik_steps,
            ik_lr: staged.ik_lr,
            fit_steps: total,
            fit_batch_frames: staged.fit_batch_frames,
            fit_views: staged.fit_views,
            decoder_lr: Some(staged.fit_lr),
            pose_lr: staged.fit_pose_lr,
            code_lr: 1e-2,
            code_prior: 1e-3,
            lr_milestones: staged
                .fit_lr_milestones
                .iter()
                .map(|&m| (m as f64 * scale).round() as u64)
                .collect(),
        }
    }

    /// Fitting one new subject's code with the decoder frozen.
    pub fn fitting(staged: &StagedSchedule) -> Self {
        Self {
            ik_steps_per_subject: staged.ik_steps,
            ik_lr: staged.ik_lr,
            fit_steps: 300,
            fit_batch_frames: staged.fit_batch_frames,
            fit_views: staged.fit_views,
            decoder_lr: None,
            pose_lr: staged.fit_pose_lr,
            code_lr: 2e-2,
            code_prior: 1e-3,
            lr_milestones: vec![200],
        }
    }

    /// Checks the values; errors name the field.
    pub fn validate(&self) -> Result<()> {
        let positive = |name: &str, v: f64| {
            anyhow::ensure!(
                v.is_finite() && v > 0.0,
                "field `{name}` must be finite and > 0, got {v}"
            );
            Ok(())
        };
        positive("ik_lr", self.ik_lr)?;
        positive("pose_lr", self.pose_lr)?;
        positive("code_lr", self.code_lr)?;
        if let Some(lr) = self.decoder_lr {
            positive("decoder_lr", lr)?;
        }
        anyhow::ensure!(
            self.code_prior.is_finite() && self.code_prior >= 0.0,
            "field `code_prior` must be finite and >= 0, got {}",
            self.code_prior
        );
        anyhow::ensure!(
            self.fit_batch_frames > 0,
            "field `fit_batch_frames` must be > 0"
        );
        anyhow::ensure!(self.fit_views > 0, "field `fit_views` must be > 0");
        Ok(())
    }

    /// All steps of `subjects` subjects.
    pub fn total_steps(&self, subjects: usize) -> u64 {
        self.ik_steps_per_subject * subjects as u64 + self.fit_steps
    }

    /// The rates of joint-optimisation step `step`: decoder (0 when
    /// frozen), pose vectors, codes.
    pub fn rates_at(&self, step: u64, gamma: f64) -> (f64, f64, f64) {
        let drops = self.lr_milestones.iter().filter(|&&m| step >= m).count();
        let f = gamma.powi(drops as i32);
        (
            self.decoder_lr.unwrap_or(0.0) * f,
            self.pose_lr * f,
            self.code_lr * f,
        )
    }
}

/// `RUN/identities.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IdentitiesFile {
    /// The subjects, in the order of the codes.
    pub subjects: Vec<u32>,
    /// The loop's schedule.
    pub schedule: IdentitySchedule,
    /// A fitted identity: the cross-identity run it came from and the
    /// frames it used (`None` for a training run).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fitted_from: Option<FittedFrom>,
}

/// Where a fitted identity came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FittedFrom {
    /// The cross-identity run (its decoder, frozen).
    pub run: PathBuf,
    /// Frames asked for.
    pub frames: usize,
}

/// `RUN/identity_codes.json`: one code per subject.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IdentityCodes {
    /// Subjects.
    pub subjects: Vec<u32>,
    /// `[S][identity_dim]` codes, in the order of `subjects`.
    pub codes: Vec<Vec<f64>>,
    /// The losses of the loop's last step.
    pub final_losses: Option<LossValues>,
}

impl IdentityCodes {
    /// Reads the file; errors name it, the line and the field.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
        let codes: Self = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}:{}:{}: {e}", path.display(), e.line(), e.column()))?;
        anyhow::ensure!(
            !codes.codes.is_empty() && codes.codes.len() == codes.subjects.len(),
            "{}: field `codes`: {} codes for {} subjects",
            path.display(),
            codes.codes.len(),
            codes.subjects.len()
        );
        let d = codes.codes[0].len();
        for (i, c) in codes.codes.iter().enumerate() {
            anyhow::ensure!(
                c.len() == d && d > 0,
                "{}: field `codes[{i}]`: {} values, expected {d}",
                path.display(),
                c.len()
            );
            anyhow::ensure!(
                c.iter().all(|x| x.is_finite()),
                "{}: field `codes[{i}]`: not finite",
                path.display()
            );
        }
        Ok(codes)
    }

    /// The code of `subject`.
    pub fn code_of(&self, subject: u32) -> Option<&[f64]> {
        self.subjects
            .iter()
            .position(|&s| s == subject)
            .map(|i| self.codes[i].as_slice())
    }

    /// The mean of the codes (where a new subject's fit starts).
    pub fn mean(&self) -> Vec<f64> {
        let d = self.codes[0].len();
        let mut m = vec![0.0; d];
        for c in &self.codes {
            for (a, b) in m.iter_mut().zip(c) {
                *a += b / self.codes.len() as f64;
            }
        }
        m
    }
}

/// Options shared by training and fitting.
#[derive(Clone, Debug)]
pub struct IdentityRunOptions {
    /// Backend.
    pub backend: BackendKind,
    /// Continue from the loop's latest checkpoint.
    pub resume: bool,
    /// Draw a progress bar.
    pub progress: bool,
    /// Stop (with a checkpoint) once this many steps are done.
    pub stop_after: Option<u64>,
}

/// Checks the run folder against `resume` and writes (or, resuming,
/// compares) `identities.json` and `config.json`.
fn start_run(out: &Path, config: &RunConfig, file: &IdentitiesFile, resume: bool) -> Result<()> {
    std::fs::create_dir_all(out.join(IDENTITIES_DIR))
        .with_context(|| format!("{}", out.display()))?;
    let path = out.join(IDENTITIES_JSON);
    if resume {
        let text = std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?;
        let saved: IdentitiesFile = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}:{}:{}: {e}", path.display(), e.line(), e.column()))?;
        anyhow::ensure!(
            &saved == file,
            "{}: the run was started with other subjects or settings",
            path.display()
        );
    } else {
        anyhow::ensure!(
            latest_checkpoint(&out.join(IDENTITIES_DIR))?.is_none(),
            "{} already holds a run; pass --resume to continue it or choose another --out",
            out.display()
        );
        write_atomic(&path, serde_json::to_string_pretty(file)?.as_bytes())?;
        write_atomic(
            &out.join("config.json"),
            serde_json::to_string_pretty(config)?.as_bytes(),
        )?;
    }
    for p in crate::checkpoint::remove_stale_temporaries(&out.join(IDENTITIES_DIR))? {
        eprintln!("removed {} (left by an interrupted run)", p.display());
    }
    Ok(())
}

/// The staged schedule a cross-identity run takes its rates from.
fn staged_of(config: &RunConfig) -> StagedSchedule {
    match &config.schedule {
        Schedule::Staged(s) => s.clone(),
        Schedule::EndToEnd => StagedSchedule::default_preset(),
    }
}

/// `config` on `subject`.
fn on_subject(config: &RunConfig, subject: u32) -> RunConfig {
    RunConfig {
        data: DataConfig {
            subject,
            ..config.data.clone()
        },
        ..config.clone()
    }
}

/// The capture of `subject` and its training frames (one sample per
/// frame), all of them or `limit` spread evenly over them (frame
/// `i * n / limit`).
fn subject_frames(
    config: &RunConfig,
    subject: u32,
    limit: Option<usize>,
) -> Result<(Capture, Vec<Sample>)> {
    let c = on_subject(config, subject);
    let cap = capture(&c)?;
    let (samples, _) = cap.training_samples(subject)?;
    anyhow::ensure!(
        !samples.is_empty(),
        "{}: subject {subject} has no training samples",
        config.data.root.display()
    );
    let frames = Frames::new(&samples);
    let n = frames.keys.len();
    let picked: Vec<usize> = match limit {
        None => (0..n).collect(),
        Some(f) => {
            anyhow::ensure!(f > 0, "--frames must be at least 1");
            anyhow::ensure!(
                f <= n,
                "subject {subject} has {n} training frames, fewer than the {f} asked for"
            );
            (0..f).map(|i| i * n / f).collect()
        }
    };
    let picked = picked
        .into_iter()
        .map(|i| samples[frames.first_sample[i]].clone())
        .collect();
    Ok((cap, picked))
}

/// What `dhm train --subjects` and `dhm fit-identity` report.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct IdentitySummary {
    /// Steps done.
    pub steps: u64,
    /// Whether the loop ran to its end (else it stopped with a checkpoint
    /// at [`IdentityRunOptions::stop_after`]; resume it).
    pub finished: bool,
    /// The codes.
    pub codes: IdentityCodes,
    /// Ground-truth-pose errors (`None` without ground truth).
    pub report: Option<IdentityReport>,
}

/// Trains one decoder and a code per subject on `subjects` of the capture
/// of `config` into `out` (see the [module docs](self)), then evaluates
/// every subject on the ground-truth pose of its test frames.
/// `steps_per_subject` are the joint-optimisation steps per subject.
pub fn train_identities(
    config: &RunConfig,
    subjects: &[u32],
    steps_per_subject: u64,
    out: &Path,
    options: &IdentityRunOptions,
) -> Result<IdentitySummary> {
    anyhow::ensure!(!subjects.is_empty(), "--subjects: none given");
    anyhow::ensure!(
        config.variant == crate::run_config::ModelVariant::Full,
        "--subjects trains the full model's decoder; the baseline has none"
    );
    let mut sorted = subjects.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    anyhow::ensure!(
        sorted.len() == subjects.len(),
        "--subjects: a subject is named twice"
    );
    let config = if options.resume {
        RunConfig::read(&out.join("config.json"))?
    } else {
        on_subject(config, subjects[0])
            .with_absolute_paths()
            .context("making the config's paths absolute")?
    };
    config.validate()?;
    let schedule =
        IdentitySchedule::training(&staged_of(&config), subjects.len(), steps_per_subject);
    schedule.validate()?;
    let file = IdentitiesFile {
        subjects: subjects.to_vec(),
        schedule: schedule.clone(),
        fitted_from: None,
    };
    start_run(out, &config, &file, options.resume)?;
    let device = options.backend.device()?.autodiff();
    let hand = hand_setup(&config, &config.losses, &device)?;
    let mut frames = Vec::new();
    for &s in subjects {
        frames.push(subject_frames(&config, s, None)?);
    }
    device.seed(config.seed);
    let model = config
        .network
        .init(&template_weights(&hand.hand_model), &device);
    let d = config.network.decoder.identity_dim;
    let seed = config.network.decoder.identity_seed;
    let codes: Vec<Vec<f64>> = (0..subjects.len())
        .map(|i| identity_code_from_seed(seed + i as u64, d))
        .collect();
    let init = IdentityFit::new(
        model,
        frames.iter().map(|(_, f)| f.len()).sum(),
        &codes,
        &device,
    );
    let problem = fitting::Problem::new(&config, &hand, subjects, frames, &schedule)?;
    let (fit, state, losses) = problem.run(
        init,
        &out.join(IDENTITIES_DIR),
        options,
        "cross-identity model",
        &device,
    )?;
    finish(
        out,
        &config,
        subjects,
        &fit,
        &state,
        losses,
        None,
        options.backend,
    )
}

/// Writes the codes and the whole-model checkpoint of a finished loop and
/// evaluates its subjects; a loop stopped early only reports where it is.
#[allow(clippy::too_many_arguments)]
fn finish(
    out: &Path,
    config: &RunConfig,
    subjects: &[u32],
    fit: &IdentityFit,
    state: &TrainState,
    losses: Option<LossValues>,
    mean: Option<&[f64]>,
    backend: BackendKind,
) -> Result<IdentitySummary> {
    let codes = IdentityCodes {
        subjects: subjects.to_vec(),
        codes: fit.latents.codes_f64()?,
        final_losses: losses,
    };
    if state.step < state.total_steps {
        return Ok(IdentitySummary {
            steps: state.step,
            finished: false,
            codes,
            report: None,
        });
    }
    write_atomic(
        &out.join(CODES_JSON),
        serde_json::to_string_pretty(&codes)?.as_bytes(),
    )?;
    let device = fit.latents.codes.val().device();
    let mut model = fit.model.clone();
    model.decoder = model
        .decoder
        .with_identity_code(code_tensor(&codes.codes[0], &device));
    save_checkpoint(out, &model, &crate::staged::optimizer_for(backend), state)?;
    prune_checkpoints(out, 1)?;
    let mean = mean.map_or_else(|| codes.mean(), <[f64]>::to_vec);
    let report = evaluate::evaluate_identities(out, &config.data.root, &codes, &mean, backend)?;
    Ok(IdentitySummary {
        steps: state.step,
        finished: true,
        codes,
        report,
    })
}

/// A code as a `[d]` tensor (not tracked).
fn code_tensor(code: &[f64], device: &Device) -> Tensor<1> {
    Tensor::from_data(
        TensorData::new(code.to_vec(), [code.len()]),
        (device, DType::F32),
    )
}

/// What `dhm fit-identity` is asked.
#[derive(Clone, Debug)]
pub struct FitIdentityOptions {
    /// The cross-identity run (`dhm train --subjects`).
    pub run: PathBuf,
    /// The capture holding the new subject (default: the run's).
    pub data: Option<PathBuf>,
    /// The new subject.
    pub subject: u32,
    /// Frames of its training split to fit on.
    pub frames: usize,
    /// Output folder.
    pub out: PathBuf,
    /// Fitting steps (default [`IdentitySchedule::fitting`]'s).
    pub steps: Option<u64>,
    /// Backend, resume, progress.
    pub run_options: IdentityRunOptions,
}

/// Fits a new subject's identity code (decoder frozen) from `frames` of its
/// frames into `out`, then evaluates it on the ground-truth pose (see the
/// [module docs](self)).
pub fn fit_identity(options: &FitIdentityOptions) -> Result<IdentitySummary> {
    let run = &options.run;
    let source_codes = IdentityCodes::read(&run.join(CODES_JSON)).with_context(|| {
        format!(
            "{}: not a cross-identity run (train one with dhm train --subjects)",
            run.display()
        )
    })?;
    let base = RunConfig::read(&run.join("config.json"))?;
    let mut config = on_subject(&base, options.subject);
    if let Some(d) = &options.data {
        config.data.root = d.clone();
    }
    let config = config
        .with_absolute_paths()
        .context("making the config's paths absolute")?;
    let mut schedule = IdentitySchedule::fitting(&staged_of(&config));
    if let Some(s) = options.steps {
        schedule.fit_steps = s;
        schedule.lr_milestones = vec![s * 2 / 3];
    }
    schedule.validate()?;
    let file = IdentitiesFile {
        subjects: vec![options.subject],
        schedule: schedule.clone(),
        fitted_from: Some(FittedFrom {
            run: std::fs::canonicalize(run).with_context(|| format!("{}", run.display()))?,
            frames: options.frames,
        }),
    };
    let frames = subject_frames(&config, options.subject, Some(options.frames))?;
    let out = &options.out;
    start_run(out, &config, &file, options.run_options.resume)?;
    let device = options.run_options.backend.device()?.autodiff();
    let hand = hand_setup(&config, &config.losses, &device)?;
    let checkpoint =
        latest_checkpoint(run)?.with_context(|| format!("{}: no checkpoint", run.display()))?;
    let mut model = load_model(
        &checkpoint,
        config
            .network
            .init(&template_weights(&hand.hand_model), &device),
    )?;
    model.decoder = crate::staged::frozen(model.decoder);
    let start = source_codes.mean();
    let init = IdentityFit::new(model, frames.1.len(), std::slice::from_ref(&start), &device);
    let problem =
        fitting::Problem::new(&config, &hand, &[options.subject], vec![frames], &schedule)?;
    let (fit, state, losses) = problem.run(
        init,
        &out.join(IDENTITIES_DIR),
        &options.run_options,
        "fit identity",
        &device,
    )?;
    finish(
        out,
        &config,
        &[options.subject],
        &fit,
        &state,
        losses,
        Some(&start),
        options.run_options.backend,
    )
}

impl IdentityFit {
    /// A loop's start: `model`, `frames` zero pose vectors, `codes`.
    pub fn new(
        model: dhm_model::DeepHandMesh,
        frames: usize,
        codes: &[Vec<f64>],
        device: &Device,
    ) -> Self {
        Self {
            model,
            latents: Latents {
                poses: Param::from_tensor(Tensor::<2>::zeros(
                    [frames, NUM_DOF],
                    (device, DType::F32),
                )),
                codes: Param::from_tensor(fitting::codes_tensor(codes, device)),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedules_validate_and_scale_with_the_subjects() {
        let staged = StagedSchedule::default_preset();
        let t = IdentitySchedule::training(&staged, 4, 350);
        t.validate().unwrap();
        assert_eq!(t.fit_steps, 1400);
        assert_eq!(t.total_steps(4), 4 * staged.ik_steps + 1400);
        assert_eq!(t.lr_milestones, vec![1000]);
        let f = IdentitySchedule::fitting(&staged);
        f.validate().unwrap();
        assert_eq!(f.decoder_lr, None);
        assert_eq!(f.rates_at(0, 0.1).0, 0.0);
        let (_, p, c) = f.rates_at(250, 0.1);
        assert!((p - staged.fit_pose_lr * 0.1).abs() < 1e-15 && (c - 2e-3).abs() < 1e-15);
        let mut bad = f.clone();
        bad.code_prior = -1.0;
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("code_prior"), "{e}");
    }

    #[test]
    fn codes_file_errors_name_the_field_and_the_mean_is_the_mean() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(CODES_JSON);
        let good = IdentityCodes {
            subjects: vec![1, 2],
            codes: vec![vec![1.0, 2.0], vec![3.0, -2.0]],
            final_losses: None,
        };
        std::fs::write(&path, serde_json::to_string(&good).unwrap()).unwrap();
        let read = IdentityCodes::read(&path).unwrap();
        assert_eq!(read, good);
        assert_eq!(read.mean(), vec![2.0, 0.0]);
        assert_eq!(read.code_of(2), Some(&[3.0, -2.0][..]));
        assert_eq!(read.code_of(5), None);
        let bad = r#"{"subjects":[1,2],"codes":[[1.0,2.0],[3.0]],"final_losses":null}"#;
        std::fs::write(&path, bad).unwrap();
        let e = IdentityCodes::read(&path).unwrap_err().to_string();
        assert!(e.contains("codes[1]") && e.contains(CODES_JSON), "{e}");
        std::fs::write(&path, "{\"subjects\": [1],\n \"codes\": 3}").unwrap();
        let e = format!("{:#}", IdentityCodes::read(&path).unwrap_err());
        assert!(e.contains(":2:"), "{e}");
    }
}

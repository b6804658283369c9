//! `dhm train`: the weakly supervised training loop.
//!
//! Per step: encoder -> theta; decoder correctives; FK with the Kabsch root
//! alignment onto the ground-truth joints; LBS; render `C` views; pose,
//! depth, penetration and Laplacian losses; backward; Adam step. Batches come
//! from [`dhm_data::batch::PrefetchLoader`] (worker threads), are a pure
//! function of `(seed, step)`, and the checkpoint holds the weights, the
//! identity code and the Adam state, so `--resume` continues exactly.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::optim::ModuleOptimizer;
use burn::tensor::{DType, Device, Tensor, TensorData};
use dhm_data::batch::{BatchPlan, BatchSource, ExampleLoader, PrefetchConfig, PrefetchLoader};
use dhm_losses::{DeepHandMeshLoss, LossValues};
use dhm_model::DeepHandMesh;
use dhm_model::atomic::write_atomic;
use dhm_raster::Faces;
use dhm_raster::RasterConfig;
use dhm_skin::{Kernels, Rig};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use crate::backend::BackendKind;
use crate::checkpoint::{
    TrainState, has_checkpoints, latest_checkpoint, load_model, load_optimizer, prune_checkpoints,
    read_state, save_checkpoint,
};
use crate::plot::{PlotConfig, Series, plot_loss_curves};
use crate::run_config::{NanGuardConfig, OptimConfig, RunConfig, Schedule};
use crate::run_setup::{setup, template_weights};
use crate::staged::{
    Built, FIT_DIR, FITTED_POSES, build_subject_model, encoder_stage_losses, frozen,
    model_building_steps,
};
use crate::step::{
    BatchShape, StepInputs, StepTimes, TrainedPart, apply_step, batch_tensors, ms, step_losses,
};

/// How a run is driven (not part of the saved config).
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Backend.
    pub backend: BackendKind,
    /// Continue from the run's latest checkpoint.
    pub resume: bool,
    /// Stop (with a checkpoint) once this many steps are done, before the
    /// end of the schedule; `None` = run to the end.
    pub stop_after: Option<u64>,
    /// Draw a progress bar.
    pub progress: bool,
}

/// One row of `RUN/metrics.jsonl` (and `metrics.csv`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MetricsRow {
    /// Step index (0-based).
    pub step: u64,
    /// Epoch.
    pub epoch: u64,
    /// Learning rate used.
    pub lr: f64,
    /// Loss terms (unweighted) and weighted total.
    pub loss: LossValues,
    /// Whether the NaN guard skipped the update.
    pub skipped: bool,
    /// Timings.
    pub times: StepTimes,
    /// The encoder phase's L1 loss towards the fitted pose vectors of a
    /// staged run (radians, unweighted; `None` elsewhere).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta_loss: Option<f64>,
    /// The general stage's angle-limit penalty `mean relu(|theta| -
    /// limit)` (radians, unweighted; `None` elsewhere).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta_limit_loss: Option<f64>,
}

impl MetricsRow {
    /// A row without the stage-specific losses.
    pub fn new(
        step: u64,
        epoch: u64,
        lr: f64,
        loss: LossValues,
        skipped: bool,
        times: StepTimes,
    ) -> Self {
        Self {
            step,
            epoch,
            lr,
            loss,
            skipped,
            times,
            theta_loss: None,
            theta_limit_loss: None,
        }
    }
}

/// What a finished (or stopped) run reports.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainSummary {
    /// Steps done.
    pub steps_done: u64,
    /// Steps of the full schedule.
    pub total_steps: u64,
    /// Steps skipped by the NaN guard.
    pub skipped_steps: u64,
    /// Mean step time over the steps of this invocation (ms).
    pub mean_step_ms: f64,
    /// Training samples.
    pub samples: usize,
    /// Last checkpoint directory.
    pub checkpoint: PathBuf,
}

/// Skips updates whose loss is not finite and stops a run that keeps
/// producing them.
#[derive(Clone, Debug)]
pub struct NanGuard {
    max_consecutive: u64,
    consecutive: u64,
    /// Steps skipped so far.
    pub skipped: u64,
}

impl NanGuard {
    /// A guard stopping after `max_consecutive` bad steps in a row.
    pub fn new(max_consecutive: u64, skipped: u64) -> Self {
        Self {
            max_consecutive,
            consecutive: 0,
            skipped,
        }
    }

    /// `Ok(true)`: apply the update; `Ok(false)`: skip it; `Err`: too many
    /// non-finite steps in a row.
    pub fn check(&mut self, loss: f64) -> Result<bool> {
        if loss.is_finite() {
            self.consecutive = 0;
            return Ok(true);
        }
        self.skipped += 1;
        self.consecutive += 1;
        anyhow::ensure!(
            self.consecutive < self.max_consecutive,
            "{} consecutive non-finite losses: stopping (the last checkpoint is kept)",
            self.consecutive
        );
        Ok(false)
    }

    /// Bad steps in a row right now.
    pub fn consecutive(&self) -> u64 {
        self.consecutive
    }
}

pub(crate) fn write_metrics(run: &Path, rows: &[MetricsRow]) -> Result<()> {
    let mut jsonl = String::new();
    let mut csv = String::from(
        "step,epoch,lr,total,pose,depth,penetration,penetration_rigid,penetration_non_rigid,laplacian,skipped,step_ms\n",
    );
    let opt = |v: Option<f64>| v.map(|x| format!("{x:.6e}")).unwrap_or_default();
    for r in rows {
        jsonl.push_str(&serde_json::to_string(r)?);
        jsonl.push('\n');
        csv.push_str(&format!(
            "{},{},{:e},{:.6e},{},{},{},{},{},{},{},{:.1}\n",
            r.step,
            r.epoch,
            r.lr,
            r.loss.total,
            opt(r.loss.pose),
            opt(r.loss.depth),
            opt(r.loss.penetration),
            opt(r.loss.penetration_rigid),
            opt(r.loss.penetration_non_rigid),
            opt(r.loss.laplacian),
            r.skipped as u8,
            r.times.total_ms
        ));
    }
    write_atomic(&run.join("metrics.jsonl"), jsonl.as_bytes())
        .with_context(|| format!("{}", run.join("metrics.jsonl").display()))?;
    write_atomic(&run.join("metrics.csv"), csv.as_bytes())
        .with_context(|| format!("{}", run.join("metrics.csv").display()))?;
    Ok(())
}

/// Reads `RUN/metrics.jsonl` (rows of earlier invocations).
pub fn read_metrics(run: &Path) -> Result<Vec<MetricsRow>> {
    let path = run.join("metrics.jsonl");
    if !path.is_file() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .map_err(|e| anyhow::anyhow!("{}:{}: {e}", path.display(), i + 1))
        })
        .collect()
}

/// Draws `RUN/loss_curves.png` from the metrics.
pub fn plot_metrics(run: &Path, rows: &[MetricsRow], title: &str) -> Result<PathBuf> {
    let series = |name: &str, f: &dyn Fn(&LossValues) -> Option<f64>| Series {
        name: name.to_string(),
        points: rows
            .iter()
            .filter(|r| !r.skipped)
            .filter_map(|r| f(&r.loss).map(|v| (r.step as f64, v)))
            .collect(),
    };
    let all = [
        series("total", &|l| Some(l.total)),
        series("pose", &|l| l.pose),
        series("depth", &|l| l.depth),
        series("penetration", &|l| l.penetration),
        series("laplacian", &|l| l.laplacian),
    ];
    let kept: Vec<Series> = all.into_iter().filter(|s| !s.points.is_empty()).collect();
    let path = run.join("loss_curves.png");
    plot_loss_curves(&path, title, &kept, &PlotConfig::default())
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(path)
}

/// Whether `run` holds a started run: a checkpoint, or a staged run's
/// model-building directory.
pub fn has_progress(run: &Path) -> Result<bool> {
    Ok(has_checkpoints(run)? || run.join(FIT_DIR).join("checkpoints").is_dir())
}

/// Runs (or resumes) training into `run`. A staged full model
/// ([`Schedule::Staged`]) first builds the subject's model in `RUN/fit`
/// ([`crate::staged`]), then trains the encoder; `stop_after` counts the
/// steps of the whole schedule (model building first).
pub fn train(config: &RunConfig, run: &Path, options: &TrainOptions) -> Result<TrainSummary> {
    let config_path = run.join("config.json");
    let config = if options.resume {
        RunConfig::read(&config_path)?
    } else {
        anyhow::ensure!(
            !has_progress(run)?,
            "{} already holds a run; pass --resume to continue it or choose another --out",
            run.display()
        );
        config
            .clone()
            .with_absolute_paths()
            .context("making the config's paths absolute")?
    };
    config.validate()?;
    std::fs::create_dir_all(run).with_context(|| format!("{}", run.display()))?;
    for d in [run.to_path_buf(), run.join(FIT_DIR)] {
        for p in crate::checkpoint::remove_stale_temporaries(&d)? {
            eprintln!("removed {} (left by an interrupted run)", p.display());
        }
    }
    if !options.resume {
        write_atomic(
            &config_path,
            serde_json::to_string_pretty(&config)?.as_bytes(),
        )
        .with_context(|| format!("{}", config_path.display()))?;
    }
    let device = options.backend.device()?.autodiff();
    let s = setup(&config, &device)?;
    config
        .check_hand_model(&config.hand_model_path(), s.hand.rig.num_vertices())
        .map_err(|e| anyhow::anyhow!("{}: {e}", config_path.display()))?;
    // Data.
    let (samples, report) = s.capture.training_samples(config.data.subject)?;
    anyhow::ensure!(
        !samples.is_empty(),
        "no training samples in {} (split: {})",
        config.data.root.display(),
        s.capture.split_source
    );
    if s.capture.split_source == dhm_data::layout::SplitSource::Reference {
        eprintln!("split: {}", s.capture.split_source);
    }
    eprintln!(
        "data: {} training samples ({} candidates; skipped: {} no keypoints, {} too few joints, {} no depth{})",
        report.kept_samples,
        report.candidate_samples,
        report.skipped_missing_keypoints,
        report.skipped_too_few_valid_joints,
        report.skipped_missing_depth,
        if report.skipped_other_camera_folders > 0 {
            format!(
                "; {} camera folders that are not colour cameras of KRT_512 ignored",
                report.skipped_other_camera_folders
            )
        } else {
            String::new()
        }
    );
    let n_samples = samples.len();
    // A staged run builds the subject's model first (or finds it built).
    let mut stop_after = options.stop_after;
    let mut building_steps = 0;
    let staged = match (config.variant, &config.schedule) {
        (crate::run_config::ModelVariant::Full, Schedule::Staged(st)) => {
            building_steps = model_building_steps(st);
            match build_subject_model(
                &config,
                st,
                run,
                &s,
                &samples,
                options.backend,
                options.progress,
                stop_after,
                &device,
            )? {
                Built::Done(built, fitted) => {
                    stop_after = stop_after.map(|n| n.saturating_sub(building_steps));
                    Some((st.clone(), built.decoder, fitted))
                }
                Built::Stopped(done) => {
                    let plan = BatchPlan {
                        samples: n_samples,
                        batch_size: config.optim.batch_size,
                        seed: config.seed,
                    };
                    let summary = TrainSummary {
                        steps_done: done,
                        total_steps: building_steps + plan.steps_per_epoch() * config.optim.epochs,
                        skipped_steps: 0,
                        mean_step_ms: 0.0,
                        samples: n_samples,
                        checkpoint: latest_checkpoint(&run.join(FIT_DIR))?.unwrap_or_default(),
                    };
                    write_atomic(
                        &run.join("train_summary.json"),
                        serde_json::to_string_pretty(&summary)?.as_bytes(),
                    )?;
                    return Ok(summary);
                }
            }
        }
        _ => None,
    };
    let loader = Arc::new(ExampleLoader::new(
        s.capture.layout.clone(),
        config.data.subject,
        &s.capture.cameras,
        samples,
        config.examples.clone(),
        config.seed,
    )?);
    let plan = BatchPlan {
        samples: n_samples,
        batch_size: config.optim.batch_size,
        seed: config.seed,
    };
    let total_steps = plan.steps_per_epoch() * config.optim.epochs;
    // Model and optimizer: a seeded initialisation (the seed may be global
    // to the backend), so two fresh runs of one config start identically.
    device.seed(config.seed);
    let mut model = config
        .network
        .init(&template_weights(&s.hand.hand_model), &device);
    // The encoder phase of a staged run trains against the built decoder,
    // frozen, on its own losses (and optionally towards the fitted poses).
    let mut encoder_phase = None;
    if let Some((st, decoder, fitted)) = staged {
        model.decoder = frozen(decoder);
        let losses = encoder_stage_losses(&s, &config, &st)?;
        // Every training sample's fitted pose, `[N * 28]`, looked up once.
        let all: Vec<&dhm_data::layout::Sample> = loader.samples().iter().collect();
        let sample_thetas = fitted.thetas_of(&all, &run.join(FIT_DIR).join(FITTED_POSES))?;
        encoder_phase = Some((st, losses, sample_thetas));
    }
    if let Some(path) = &config.pretrained_backbone {
        let (encoder, rep) = model.encoder.load_torchvision_backbone(path)?;
        model.encoder = encoder;
        eprintln!(
            "pretrained backbone: {} tensors loaded from {}",
            rep.loaded,
            path.display()
        );
    }
    // The same Adam update either way; fused on the host for the CPU
    // backends, Burn's tensor-op Adam on GPUs (same checkpoint format).
    let skinning = options.backend.kernels();
    // The host backbone is a CPU kernel; wgpu keeps the tensor ops.
    let encoder_kernels = config.encoder_kernels_on(skinning);
    let mut optimizer = crate::staged::optimizer_for(options.backend);
    let mut state = TrainState {
        step: 0,
        total_steps,
        skipped_steps: 0,
    };
    let mut rows = Vec::new();
    // A staged run resumed right after its model building has no encoder
    // checkpoint yet: its encoder phase starts fresh.
    let resume_from = match (options.resume, latest_checkpoint(run)?) {
        (false, _) => None,
        (true, Some(dir)) => Some(dir),
        (true, None) if encoder_phase.is_some() => None,
        (true, None) => anyhow::bail!("{}: no checkpoint to resume from", run.display()),
    };
    if let Some(dir) = resume_from {
        (model, optimizer, state, rows) =
            resume_at(&dir, run, model, optimizer, encoder_phase.is_some())?;
    }
    let end = stop_after.map_or(total_steps, |s| s.min(total_steps));
    let label = if encoder_phase.is_some() {
        "train encoder".to_string()
    } else {
        format!("train {:?}", config.variant).to_lowercase()
    };
    let steps = StepLoop {
        run,
        rig: &s.hand.rig,
        faces: &s.hand.faces,
        losses: encoder_phase.as_ref().map_or(&s.hand.losses, |(_, l, _)| l),
        source: loader.clone(),
        plan,
        shape: BatchShape::of(&config),
        optim: &config.optim,
        encoder_only: encoder_phase.is_some(),
        theta_pull: encoder_phase
            .as_ref()
            .filter(|(st, _, _)| st.theta_weight > 0.0)
            .map(|(st, _, fitted)| (st.theta_weight, fitted.as_slice())),
        theta_limit: None,
        encoder_kernels,
        skinning,
        device: &device,
        checkpoint_every: config.checkpoint_every,
        keep_checkpoints: config.keep_checkpoints,
        prefetch: config.prefetch,
        nan_guard: config.nan_guard,
        label,
        progress: options.progress,
    };
    let first_step = state.step;
    let started = Instant::now();
    let (_model, state, rows, last_checkpoint) =
        run_steps(&steps, model, optimizer, state, rows, end)?;
    write_metrics(run, &rows)?;
    if state.step == total_steps && !rows.is_empty() {
        let png = plot_metrics(run, &rows, &format!("{:?} training loss", config.variant))?;
        eprintln!("loss curves: {}", png.display());
    }
    let done = state.step - first_step;
    let summary = TrainSummary {
        steps_done: building_steps + state.step,
        total_steps: building_steps + total_steps,
        skipped_steps: state.skipped_steps,
        mean_step_ms: if done > 0 {
            started.elapsed().as_secs_f64() * 1000.0 / done as f64
        } else {
            0.0
        },
        samples: n_samples,
        checkpoint: last_checkpoint,
    };
    write_atomic(
        &run.join("train_summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    Ok(summary)
}

/// What the step loop runs on: a capture's full model or baseline, a
/// staged run's encoder phase, the general-images stage.
pub(crate) struct StepLoop<'a> {
    /// Run folder (checkpoints, metrics).
    pub run: &'a Path,
    /// The rig.
    pub rig: &'a Rig,
    /// Mesh triangles (depth term).
    pub faces: &'a Faces,
    /// The losses of every step.
    pub losses: &'a DeepHandMeshLoss,
    /// Where batches come from.
    pub source: Arc<dyn BatchSource>,
    /// The batch plan.
    pub plan: BatchPlan,
    /// Image sizes and views of the batches.
    pub shape: BatchShape,
    /// Learning rates per epoch (and the decoder warm-up).
    pub optim: &'a OptimConfig,
    /// Only the encoder trains (a frozen decoder); else the decoder joins
    /// after [`OptimConfig::decoder_warmup_epochs`].
    pub encoder_only: bool,
    /// An L1 loss towards per-sample pose vectors: its weight and the
    /// `[N * 28]` targets (a staged run's fitted poses).
    pub theta_pull: Option<(f64, &'a [f32])>,
    /// A penalty on pose angles past a limit: its weight and the limit
    /// (radians), `weight * mean relu(|theta| - limit)` over every entry.
    pub theta_limit: Option<(f64, f64)>,
    /// Where the encoder's backbone runs.
    pub encoder_kernels: Kernels,
    /// LBS implementation.
    pub skinning: Kernels,
    /// The autodiff device.
    pub device: &'a Device,
    /// Steps between checkpoints.
    pub checkpoint_every: u64,
    /// Newest checkpoints kept (0 = all).
    pub keep_checkpoints: usize,
    /// Data workers.
    pub prefetch: PrefetchConfig,
    /// NaN guard.
    pub nan_guard: NanGuardConfig,
    /// Progress bar prefix.
    pub label: String,
    /// Draw a progress bar.
    pub progress: bool,
}

/// Runs steps `state.step..end` of `l`: per step the batch, the encoder,
/// [`step_losses`], the optional pull towards per-sample poses, the NaN
/// guard, the backward and the Adam update; metrics every 10 steps and at
/// checkpoints. Returns the model, the state, all metrics rows and the last
/// checkpoint written (or the latest found).
/// A run's state at checkpoint `dir`: the weights (the decoder frozen again
/// when `freeze_decoder`), the optimizer, the step and the metrics before
/// it.
pub(crate) fn resume_at(
    dir: &Path,
    run: &Path,
    model: DeepHandMesh,
    optimizer: ModuleOptimizer,
    freeze_decoder: bool,
) -> Result<(DeepHandMesh, ModuleOptimizer, TrainState, Vec<MetricsRow>)> {
    let mut model = load_model(dir, model)?;
    if freeze_decoder {
        model.decoder = frozen(model.decoder);
    }
    let optimizer = load_optimizer(dir, optimizer)?;
    let state = read_state(dir)?;
    let mut rows = read_metrics(run)?;
    rows.retain(|r| r.step < state.step);
    eprintln!(
        "resuming {} at step {}/{}",
        run.display(),
        state.step,
        state.total_steps
    );
    Ok((model, optimizer, state, rows))
}

/// `mean relu(|theta| - limit)` over every entry of `[B, 28]` pose vectors
/// (radians): zero inside the limit, growing linearly past it.
///
/// # Shapes
/// - theta: `[B, 28]`; returns `[1]`.
pub fn theta_limit_penalty(theta: Tensor<2>, limit: f64) -> Tensor<1> {
    let [_, nd] = theta.dims();
    assert_eq!(
        nd,
        dhm_skin::NUM_DOF,
        "theta_limit_penalty: theta must be [B, 28]"
    );
    (theta.abs() - limit).clamp_min(0.0).mean()
}

pub(crate) fn run_steps(
    l: &StepLoop,
    mut model: DeepHandMesh,
    mut optimizer: ModuleOptimizer,
    mut state: TrainState,
    mut rows: Vec<MetricsRow>,
    end: u64,
) -> Result<(DeepHandMesh, TrainState, Vec<MetricsRow>, PathBuf)> {
    let run = l.run;
    let raster = RasterConfig::default();
    let total_steps = state.total_steps;
    let bar = if l.progress {
        let bar = ProgressBar::new(total_steps);
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix} [{elapsed_precise}] {wide_bar} {pos}/{len} steps {per_sec} ETA {eta} {msg}",
            )
            .expect("valid template"),
        );
        bar.set_prefix(l.label.clone());
        bar.set_position(state.step);
        bar.reset_eta();
        bar
    } else {
        ProgressBar::hidden()
    };
    let mut prefetch = PrefetchLoader::start(l.source.clone(), l.plan, state.step, end, l.prefetch);
    let mut guard = NanGuard::new(l.nan_guard.max_consecutive_skips, state.skipped_steps);
    let mut last_checkpoint = PathBuf::new();
    let device = l.device;
    while state.step < end {
        let t0 = Instant::now();
        let batch = prefetch
            .next_batch()
            .context("data workers stopped early")??;
        let mut times = StepTimes {
            data_ms: ms(t0),
            ..StepTimes::default()
        };
        let step = state.step;
        let epoch = l.plan.epoch_of(step);
        let rates = l.optim.learning_rates_at(epoch);
        let bt = batch_tensors(&batch, l.shape, device);
        let t = Instant::now();
        let (theta, backbone) = model
            .encoder
            .forward_with(bt.images.clone(), l.encoder_kernels);
        times.encoder_ms = ms(t);
        let step_inputs = StepInputs::of_batch(l.rig, l.faces, l.losses, &bt, &raster, l.skinning);
        let (mut terms, step_backward) =
            step_losses(&model, theta.clone(), &step_inputs, &mut times)?;
        let mut step_backward = step_backward.with_backbone(backbone);
        let mut values = terms.values();
        let mut theta_loss = None;
        let mut theta_limit_loss = None;
        let b = batch.examples.len();
        let nd = dhm_skin::NUM_DOF;
        // Terms on theta itself go through one cut of the staged backward.
        let leaf = (l.theta_pull.is_some() || l.theta_limit.is_some()).then(|| {
            step_backward
                .cut(theta.clone().reshape([b, nd, 1]))
                .reshape([b, nd])
        });
        let scalar = |t: &Tensor<1>| {
            t.clone()
                .into_data()
                .convert::<f64>()
                .as_slice::<f64>()
                .map_or(f64::NAN, |v| v[0])
        };
        if let (Some((weight, fitted)), Some(leaf)) = (l.theta_pull, &leaf) {
            let rows: Vec<f32> = batch
                .examples
                .iter()
                .flat_map(|e| fitted[e.sample * nd..(e.sample + 1) * nd].iter().copied())
                .collect();
            let target =
                Tensor::<2>::from_data(TensorData::new(rows, [b, nd]), (device, DType::F32));
            let loss = (leaf.clone() - target).abs().mean();
            let lv = scalar(&loss);
            terms.total = terms.total + loss.mul_scalar(weight);
            values.total += weight * lv;
            theta_loss = Some(lv);
        }
        if let (Some((weight, limit)), Some(leaf)) = (l.theta_limit, &leaf) {
            let loss = theta_limit_penalty(leaf.clone(), limit);
            let lv = scalar(&loss);
            terms.total = terms.total + loss.mul_scalar(weight);
            values.total += weight * lv;
            theta_limit_loss = Some(lv);
        }
        let finite = guard.check(values.total)?;
        state.skipped_steps = guard.skipped;
        if finite {
            let t = Instant::now();
            let part = if epoch < l.optim.decoder_warmup_epochs || l.encoder_only {
                // Warm-up or a frozen decoder: only the encoder's parameters
                // get an update.
                TrainedPart::Encoder
            } else {
                TrainedPart::Whole
            };
            let grads = step_backward.gradients(&terms.total, &model, part);
            times.backward_ms = ms(t);
            let t = Instant::now();
            model = apply_step(&mut optimizer, model, grads, rates);
            times.optimizer_ms = ms(t);
        } else {
            bar.println(format!(
                "step {step}: non-finite loss ({values:?}); update skipped ({} in a row)",
                guard.consecutive()
            ));
        }
        times.total_ms = ms(t0);
        rows.push(MetricsRow {
            step,
            epoch,
            lr: rates.encoder,
            loss: values,
            skipped: !finite,
            times,
            theta_loss,
            theta_limit_loss,
        });
        state.step += 1;
        bar.set_position(state.step);
        bar.set_message(format!(
            "loss {:.3} (pose {:.2} depth {:.3} pen {:.3} lap {:.4})",
            values.total,
            values.pose.unwrap_or(0.0),
            values.depth.unwrap_or(0.0),
            values.penetration.unwrap_or(0.0),
            values.laplacian.unwrap_or(0.0)
        ));
        if state.step.is_multiple_of(l.checkpoint_every) || state.step == end {
            // Metrics first: a kill between the two leaves rows past the
            // checkpoint, which a resume drops, never a gap before it.
            write_metrics(run, &rows)?;
            last_checkpoint = save_checkpoint(run, &model, &optimizer, &state)?;
            prune_checkpoints(run, l.keep_checkpoints)?;
        } else if state.step.is_multiple_of(10) {
            write_metrics(run, &rows)?;
        }
    }
    bar.finish();
    drop(prefetch);
    if last_checkpoint.as_os_str().is_empty() {
        last_checkpoint = latest_checkpoint(run)?.unwrap_or_default();
    }
    Ok((model, state, rows, last_checkpoint))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn theta_limit_penalty_golden_and_gradient() {
        use burn::tensor::{DType, Device, Tensor, TensorData};
        let device = Device::flex().autodiff();
        let mut v = vec![0.0f64; 2 * dhm_skin::NUM_DOF];
        v[0] = 2.5; // 0.5 past a limit of 2
        v[1] = -3.0; // 1.0 past
        v[2] = 1.9; // inside
        v[30] = -2.0; // on the limit
        let theta = Tensor::<2>::from_data(
            TensorData::new(v, [2, dhm_skin::NUM_DOF]),
            (&device, DType::F64),
        )
        .require_grad();
        let loss = theta_limit_penalty(theta.clone(), 2.0);
        let value = loss
            .clone()
            .into_data()
            .convert::<f64>()
            .try_to_vec::<f64>()
            .unwrap()[0];
        assert!((value - 1.5 / 56.0).abs() < 1e-12, "{value}");
        let grads = loss.backward();
        let g = theta
            .grad(&grads)
            .unwrap()
            .into_data()
            .convert::<f64>()
            .try_to_vec::<f64>()
            .unwrap();
        let n = 1.0 / 56.0;
        assert!(
            (g[0] - n).abs() < 1e-12 && (g[1] + n).abs() < 1e-12,
            "{:?}",
            &g[..3]
        );
        assert!(g[2] == 0.0 && g[3] == 0.0);
    }

    #[test]
    fn nan_guard_skips_bad_steps_and_stops_after_too_many() {
        let mut g = NanGuard::new(3, 0);
        assert!(g.check(1.0).unwrap());
        assert!(!g.check(f64::NAN).unwrap());
        assert!(!g.check(f64::INFINITY).unwrap());
        assert!(
            g.check(0.5).unwrap(),
            "a finite loss resets the run of bad steps"
        );
        assert_eq!(g.skipped, 2);
        assert!(!g.check(f64::NAN).unwrap());
        assert!(!g.check(f64::NAN).unwrap());
        let err = g.check(f64::NEG_INFINITY).unwrap_err();
        assert!(err.to_string().contains("3 consecutive"), "{err}");
    }
}

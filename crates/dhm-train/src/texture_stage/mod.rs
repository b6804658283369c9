//! The texture stage (the supplement's fine-tuning with the texture
//! consistency loss `L_tex`) of a staged run: the subject model of its
//! model building (decoder and per-frame poses) is trained further on
//! `L + w_tex L_tex`, where `L_tex` compares the texture unwrapped from
//! `C_out` random views of each frame against a reference texture `T*`
//! unwrapped from every view of one frame (the first training frame, the
//! capture's neutral pose), so that vertices stop sliding over the skin.
//!
//! `T*` is the visibility-weighted mean of that frame's unwrapped views
//! (the supplement uses a Poisson reconstruction; the mean is simpler and
//! needs no solver). The encoder is not trained here: the output run `OUT`
//! holds the source run's encoder with the new decoder, so `dhm eval --run
//! OUT` measures the same networks as before but for the decoder.
//!
//! Files: `OUT/texture/` (checkpoints of the decoder and poses,
//! `metrics.jsonl`, `loss_curves.png`; resumes exactly), `OUT/config.json`
//! (the source run's), `OUT/texture_stage.json` (this stage's settings),
//! `OUT/fit/fitted_poses.json`, `OUT/checkpoints/` (the whole model), and
//! `OUT/texture_report.{json,md}` with `texture_spread_{before,after,truth}.png`:
//! the per-texel standard deviation over the training frames in UV space,
//! and each vertex's sliding and drift over the skin against the studio's
//! exact meshes, before and after (and the spread of the exact meshes
//! themselves, the floor shading and resampling leave).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::module::{Module, Param};
use burn::tensor::{DType, Device, Int, Tensor, TensorData};
use dhm_data::batch::{Batch, BatchPlan, ExampleConfig, ExampleLoader};
use dhm_data::layout::Sample;
use dhm_data::ply::read_ply;
use dhm_data::synth::SynthRng;
use dhm_losses::texture::TextureLossConfig;
use dhm_model::atomic::write_atomic;
use dhm_raster::texture::{
    ColorImage, ImageView, TexelMap, UnwrapConfig, UnwrappedTexture, mean_texture, texel_spread,
    unwrap_texture,
};
use dhm_raster::{Camera, RasterConfig};
use dhm_skin::{NUM_DOF, RootMode};
use serde::{Deserialize, Serialize};

use crate::backend::BackendKind;
use crate::checkpoint::{
    TrainState, latest_checkpoint, load_model, load_module, load_optimizer, prune_checkpoints,
    read_state, save_checkpoint,
};
use crate::run_config::{LearningRates, RunConfig, Schedule};
use crate::run_setup::{Setup, setup, template_weights};
use crate::staged::{FIT_DIR, FITTED_POSES, FitModel, FittedPoses, Frames};
use crate::step::{
    BatchShape, StepInputs, StepTimes, TextureInputs, apply_step, batch_tensors, ms,
    step_losses_with,
};
use crate::train_cmd::{MetricsRow, NanGuard, plot_metrics, read_metrics, write_metrics};

/// `OUT/texture`: the stage's checkpoints and metrics.
pub const TEXTURE_DIR: &str = "texture";
/// `OUT/texture_stage.json`.
pub const TEXTURE_STAGE_JSON: &str = "texture_stage.json";
/// `OUT/texture_report.json`.
pub const TEXTURE_REPORT_JSON: &str = "texture_report.json";

/// The texture stage's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TextureStageConfig {
    /// Optimisation steps.
    pub steps: u64,
    /// Frames per step.
    pub batch_frames: usize,
    /// `C_out`: views unwrapped per frame and step.
    pub views: usize,
    /// Side of the square hand crops the textures are unwrapped from (px).
    pub view_size: u32,
    /// Side `S` of the texture `T` and of `T*` (texels).
    pub texture_size: u32,
    /// Adam's learning rate (decoder and poses; the skeleton corrective at
    /// the run's `skeleton_lr_factor` of it).
    pub learning_rate: f64,
    /// Steps after which the rate is multiplied by 0.1 (each).
    pub lr_milestones: Vec<u64>,
    /// `lambda_lap` during the stage (the supplement: 1).
    pub laplacian_weight: f64,
    /// `w_tex`.
    pub texture_weight: f64,
    /// Blur, patches and normalisation of `L_tex`.
    pub loss: TextureLossConfig,
    /// Visibility: depth tolerance against the view's z-buffer (mm).
    pub depth_tolerance_mm: f64,
    /// Visibility: least cosine between a texel's face normal and the
    /// direction to the camera.
    pub min_facing_cos: f64,
    /// Checkpoint every this many steps.
    pub checkpoint_every: u64,
    /// Seed of the batches and view draws.
    pub seed: u64,
}

/// Size presets of the stage.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum TextureStagePreset {
    /// CPU-sized: 240 steps of 8 frames x 4 views, 256 px crops, T = 256.
    #[default]
    Default,
    /// The supplement's schedule: 15 epochs over the training frames, rate
    /// 1e-4, x0.1 after epochs 10 and 12, `lambda_lap = 1`, `C_out = 4`,
    /// T = 256.
    Paper,
}

impl TextureStageConfig {
    /// The preset for a capture of `frames` training frames.
    pub fn preset(preset: TextureStagePreset, frames: usize) -> Self {
        let base = Self {
            steps: 240,
            batch_frames: 8,
            views: 4,
            view_size: 256,
            texture_size: 256,
            learning_rate: 1e-4,
            lr_milestones: vec![160, 192],
            laplacian_weight: 1.0,
            texture_weight: 1.0,
            loss: TextureLossConfig::default(),
            depth_tolerance_mm: 1.5,
            min_facing_cos: 0.2,
            checkpoint_every: 50,
            seed: 0,
        };
        match preset {
            TextureStagePreset::Default => base,
            TextureStagePreset::Paper => {
                let per_epoch = frames.div_ceil(base.batch_frames).max(1) as u64;
                Self {
                    steps: 15 * per_epoch,
                    lr_milestones: vec![10 * per_epoch, 12 * per_epoch],
                    ..base
                }
            }
        }
    }

    /// Checks value ranges; errors name the field.
    pub fn validate(&self) -> Result<()> {
        anyhow::ensure!(self.steps > 0, "field `steps` must be > 0");
        anyhow::ensure!(self.batch_frames > 0, "field `batch_frames` must be > 0");
        anyhow::ensure!(self.views > 0, "field `views` must be > 0");
        anyhow::ensure!(
            (32..=4096).contains(&self.view_size),
            "field `view_size` must be in 32..=4096, got {}",
            self.view_size
        );
        anyhow::ensure!(
            (16..=4096).contains(&self.texture_size),
            "field `texture_size` must be in 16..=4096, got {}",
            self.texture_size
        );
        for (field, v) in [
            ("learning_rate", self.learning_rate),
            ("laplacian_weight", self.laplacian_weight),
            ("texture_weight", self.texture_weight),
            ("depth_tolerance_mm", self.depth_tolerance_mm),
        ] {
            anyhow::ensure!(
                v.is_finite() && v >= 0.0,
                "field `{field}` must be finite and >= 0, got {v}"
            );
        }
        anyhow::ensure!(
            self.checkpoint_every > 0,
            "field `checkpoint_every` must be > 0"
        );
        self.loss
            .validate()
            .map_err(|e| anyhow::anyhow!("field `loss`: {e}"))?;
        Ok(())
    }

    /// The learning rate of `step`.
    pub fn learning_rate_at(&self, step: u64) -> f64 {
        let drops = self.lr_milestones.iter().filter(|&&m| step >= m).count();
        self.learning_rate * 0.1f64.powi(drops as i32)
    }

    fn unwrap(&self) -> UnwrapConfig {
        UnwrapConfig {
            raster: RasterConfig::default(),
            depth_tolerance_mm: self.depth_tolerance_mm,
            min_facing_cos: self.min_facing_cos,
            visibility_scale: 1,
        }
    }
}

/// What `dhm train-texture` was asked for.
#[derive(Clone, Debug)]
pub struct TextureStageOptions {
    /// The staged run whose subject model is fine-tuned.
    pub from: PathBuf,
    /// Output run directory.
    pub out: PathBuf,
    /// The stage's settings.
    pub config: TextureStageConfig,
    /// Backend.
    pub backend: BackendKind,
    /// Continue an interrupted stage in `out`.
    pub resume: bool,
    /// Progress bar.
    pub progress: bool,
}

mod measure;
mod views;

pub use measure::{SurfaceSliding, TextureReport, report_markdown};
use measure::{TrueFrame, measure_sliding, spread_png, texture_png, true_frames};
use views::{FrameViews, PosedFrames, frame_texture, posed_frames};

/// The hand model's texture coordinates as a texel map of `size`; errors
/// when the model has none.
fn texel_map(s: &Setup, size: u32) -> Result<TexelMap> {
    let files = s.hand.hand_model.files();
    anyhow::ensure!(
        files.face_uvs.len() == files.faces.len(),
        "{}: the texture loss needs texture coordinates (`vt`, `f v/vt`) on every face of hand.obj",
        s.hand
            .hand_model
            .source()
            .map_or_else(|| "the hand model".to_string(), |p| p.display().to_string())
    );
    let uvs: Vec<[f32; 2]> = files.uvs.iter().map(|p| p.map(|x| x as f32)).collect();
    Ok(TexelMap::new(&uvs, &files.face_uvs, size)?)
}

/// Runs (or resumes) the texture stage; returns its report.
#[allow(clippy::too_many_lines)]
pub fn train_texture(options: &TextureStageOptions) -> Result<TextureReport> {
    let st = &options.config;
    st.validate()
        .map_err(|e| anyhow::anyhow!("texture stage: {e}"))?;
    let from = &options.from;
    let config = RunConfig::read(&from.join("config.json"))?;
    anyhow::ensure!(
        matches!(config.schedule, Schedule::Staged(_)),
        "{}: the texture stage fine-tunes a staged run's subject model; this run is end-to-end",
        from.display()
    );
    let fitted_path = from.join(FIT_DIR).join(FITTED_POSES);
    anyhow::ensure!(
        fitted_path.is_file(),
        "{}: no fitted poses (train the run first)",
        fitted_path.display()
    );
    let out = &options.out;
    let stage_dir = out.join(TEXTURE_DIR);
    std::fs::create_dir_all(&stage_dir).with_context(|| format!("{}", stage_dir.display()))?;
    let stage_json = out.join(TEXTURE_STAGE_JSON);
    if options.resume {
        let saved: TextureStageConfig = serde_json::from_str(
            &std::fs::read_to_string(&stage_json)
                .with_context(|| format!("{}", stage_json.display()))?,
        )
        .with_context(|| format!("{}", stage_json.display()))?;
        anyhow::ensure!(
            &saved == st,
            "{}: the stage was started with other settings",
            stage_json.display()
        );
    } else {
        anyhow::ensure!(
            latest_checkpoint(&stage_dir)?.is_none(),
            "{}: a texture stage is there already (use --resume)",
            stage_dir.display()
        );
        write_atomic(&stage_json, serde_json::to_string_pretty(st)?.as_bytes())?;
    }
    let device = options.backend.device()?.autodiff();
    let mut stage_losses = config.losses.clone();
    stage_losses.laplacian.weight = st.laplacian_weight;
    let stage_config = RunConfig {
        losses: stage_losses,
        ..config.clone()
    };
    let s = setup(&stage_config, &device)?;
    let map = texel_map(&s, st.texture_size)?;
    let (samples, _) = s.capture.training_samples(config.data.subject)?;
    let frames = Frames::new(&samples);
    let nf = frames.keys.len();
    let fitted = FittedPoses::read(&fitted_path)?;
    anyhow::ensure!(
        fitted.frames.len() == nf,
        "{}: {} frames, but the training split has {nf}",
        fitted_path.display(),
        fitted.frames.len()
    );
    // The source's subject model.
    let fresh = || FitModel {
        model: config
            .network
            .init(&template_weights(&s.hand.hand_model), &device),
        poses: Param::from_tensor(Tensor::<2>::zeros([nf, NUM_DOF], (&device, DType::F32))),
    };
    let source_fit = from.join(FIT_DIR);
    let source_checkpoint = latest_checkpoint(&source_fit)?
        .with_context(|| format!("{}: no checkpoint", source_fit.display()))?;
    let before = load_module(&source_checkpoint, fresh())?;
    if options.progress {
        eprintln!("texture stage: loading {nf} frames' views");
    }
    let views = FrameViews::load(&s, &config, &samples, &frames, st.view_size)?;
    let unwrap = st.unwrap();
    // T*: every view of the first training frame, at its fitted pose.
    let (before_verts, _) = posed_frames(&before, &s, &samples, &frames, &device);
    let reference = frame_texture(&before_verts[0], &s, &map, &views.views[0], &unwrap);
    let target: Vec<[f64; 3]> = reference.rgb.iter().map(|c| c.map(f64::from)).collect();
    write_atomic(
        &out.join("texture_reference.png"),
        &texture_png(&reference)?,
    )?;

    // The loop (resumes from OUT/texture).
    let mut fit = before.clone();
    let mut optimizer = crate::staged::optimizer_for(options.backend);
    let mut state = TrainState {
        step: 0,
        total_steps: st.steps,
        skipped_steps: 0,
    };
    let mut rows = Vec::new();
    if let Some(dir) = latest_checkpoint(&stage_dir)? {
        fit = load_module(&dir, fit)?;
        optimizer = load_optimizer(&dir, optimizer)?;
        state = read_state(&dir)?;
        rows = read_metrics(&stage_dir)?;
        rows.retain(|r| r.step < state.step);
        eprintln!(
            "texture stage: resuming {} at step {}/{}",
            stage_dir.display(),
            state.step,
            st.steps
        );
    }
    let frame_samples: Vec<Sample> = frames
        .first_sample
        .iter()
        .map(|&i| samples[i].clone())
        .collect();
    let staged = match &config.schedule {
        Schedule::Staged(st) => st.clone(),
        Schedule::EndToEnd => unreachable!("checked above"),
    };
    let fit_config = crate::staged::model_building_config(&config, staged.fit_views);
    let examples = fit_config.examples.clone();
    let loader = Arc::new(ExampleLoader::new(
        s.capture.layout.clone(),
        config.data.subject,
        &s.capture.cameras,
        frame_samples,
        examples,
        st.seed,
    )?);
    let plan = BatchPlan {
        samples: nf,
        batch_size: st.batch_frames.min(nf),
        seed: st.seed,
    };
    let raster = RasterConfig::default();
    let bar = crate::staged::progress(st.steps, state.step, "texture", options.progress);
    let mut guard = NanGuard::new(config.nan_guard.max_consecutive_skips, state.skipped_steps);
    while state.step < st.steps {
        let t0 = Instant::now();
        let step = state.step;
        let mut times = StepTimes::default();
        let frame_ids = plan.batch(step);
        let batch = Batch {
            step,
            examples: frame_ids
                .iter()
                .map(|&f| loader.example(f, step))
                .collect::<Result<_, _>>()?,
        };
        times.data_ms = ms(t0);
        let bt = batch_tensors(&batch, BatchShape::of(&fit_config), &device);
        let rows_idx: Vec<i64> = frame_ids.iter().map(|&f| f as i64).collect();
        let index = Tensor::<1, Int>::from_data(
            TensorData::new(rows_idx.clone(), [rows_idx.len()]),
            &device,
        );
        let theta = fit.poses.val().select(0, index);
        // C_out random views of each frame.
        let texture_views: Vec<Vec<ImageView>> = frame_ids
            .iter()
            .enumerate()
            .map(|(b, &f)| {
                let all = &views.views[f];
                let mut rng = SynthRng::new(st.seed, 0x7e47_0000 ^ (step << 8) ^ b as u64);
                let mut order: Vec<usize> = (0..all.len()).collect();
                for i in (1..order.len()).rev() {
                    let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                    order.swap(i, j);
                }
                order
                    .iter()
                    .take(st.views)
                    .map(|&k| ImageView {
                        camera: &all[k].0,
                        image: &all[k].1,
                    })
                    .collect()
            })
            .collect();
        let inputs = StepInputs::of_batch(
            &s.hand.rig,
            &s.hand.faces,
            &s.hand.losses,
            &bt,
            &raster,
            options.backend.kernels(),
        );
        let texture = TextureInputs {
            faces: &s.hand.faces,
            map: &map,
            views: &texture_views,
            target: &target,
            target_valid: &reference.visible,
            loss: &st.loss,
            unwrap: &unwrap,
            weight: st.texture_weight,
        };
        let (terms, backward) =
            step_losses_with(&fit.model, theta, &inputs, Some(&texture), &mut times)?;
        let values = terms.values();
        let finite = guard.check(values.total)?;
        state.skipped_steps = guard.skipped;
        let lr = st.learning_rate_at(step);
        if finite {
            let t = Instant::now();
            let grads = backward.gradients_for(&terms.total, &fit.poses, Some(&fit.model.decoder));
            times.backward_ms = ms(t);
            let t = Instant::now();
            fit = apply_step(
                &mut optimizer,
                fit,
                grads,
                LearningRates {
                    encoder: lr,
                    decoder: lr,
                    skeleton: lr * config.optim.skeleton_lr_factor,
                },
            );
            times.optimizer_ms = ms(t);
        }
        times.total_ms = ms(t0);
        rows.push(MetricsRow::new(
            step,
            step / plan.steps_per_epoch().max(1),
            lr,
            values.clone(),
            !finite,
            times,
        ));
        state.step += 1;
        bar.set_position(state.step);
        bar.set_message(format!(
            "loss {:.3} (tex {:.4} depth {:.3} pose {:.2})",
            values.total,
            values.texture.unwrap_or(0.0),
            values.depth.unwrap_or(0.0),
            values.pose.unwrap_or(0.0)
        ));
        if state.step.is_multiple_of(st.checkpoint_every) || state.step == st.steps {
            write_metrics(&stage_dir, &rows)?;
            save_checkpoint(&stage_dir, &fit, &optimizer, &state)?;
            prune_checkpoints(&stage_dir, config.keep_checkpoints.max(1))?;
        }
    }
    bar.finish();
    write_metrics(&stage_dir, &rows)?;
    if !rows.is_empty() {
        plot_metrics(&stage_dir, &rows, "texture stage (L + L_tex)")?;
    }
    write_outputs(options, &config, &fit, &frames, &device)?;

    // Before and after.
    if options.progress {
        eprintln!("texture stage: measuring the surface over {nf} frames, before and after");
    }
    let truth = true_frames(&s, &config, &samples, &frames)?;
    let measure = |posed: &PosedFrames| {
        measure_sliding(posed, &s, &samples, &frames, &views, &map, &unwrap, &truth)
    };
    let (b, b_spread) = measure(&posed_frames(&before, &s, &samples, &frames, &device));
    let (a, a_spread) = measure(&posed_frames(&fit, &s, &samples, &frames, &device));
    let (t, t_spread) = measure(&TrueFrame::posed(&truth));
    write_atomic(
        &out.join("texture_spread_truth.png"),
        &spread_png(&t_spread, st.texture_size)?,
    )?;
    write_atomic(
        &out.join("texture_spread_before.png"),
        &spread_png(&b_spread, st.texture_size)?,
    )?;
    write_atomic(
        &out.join("texture_spread_after.png"),
        &spread_png(&a_spread, st.texture_size)?,
    )?;
    let report = TextureReport {
        from: from.clone(),
        frames: nf,
        before: b,
        after: a,
        truth: t,
    };
    write_atomic(
        &out.join(TEXTURE_REPORT_JSON),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    write_atomic(
        &out.join("texture_report.md"),
        report_markdown(&report).as_bytes(),
    )?;
    Ok(report)
}

/// The run folder `OUT` beside the stage: the source's config, the new
/// fitted poses, and a whole-model checkpoint (the source's encoder, the
/// new decoder) that `dhm eval` reads.
fn write_outputs(
    options: &TextureStageOptions,
    config: &RunConfig,
    fit: &FitModel,
    frames: &Frames,
    device: &Device,
) -> Result<()> {
    let out = &options.out;
    write_atomic(
        &out.join("config.json"),
        serde_json::to_string_pretty(config)?.as_bytes(),
    )?;
    let poses = fit.fitted_poses(frames, f64::NAN, None)?;
    let fit_dir = out.join(FIT_DIR);
    std::fs::create_dir_all(&fit_dir).with_context(|| format!("{}", fit_dir.display()))?;
    write_atomic(
        &fit_dir.join(FITTED_POSES),
        serde_json::to_string_pretty(&poses)?.as_bytes(),
    )?;
    let source = latest_checkpoint(&options.from)?
        .with_context(|| format!("{}: no checkpoint", options.from.display()))?;
    let hand = dhm_model::HandModel::load(&config.hand_model_path())?;
    let mut model = load_model(
        &source,
        config.network.init(&template_weights(&hand), device),
    )?;
    model.decoder = fit.model.decoder.clone();
    let state = read_state(&source)?;
    save_checkpoint(
        out,
        &model,
        &crate::staged::optimizer_for(options.backend),
        &state,
    )?;
    prune_checkpoints(out, 1)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_the_paper_one_follows_the_supplement() {
        let d = TextureStageConfig::preset(TextureStagePreset::Default, 60);
        d.validate().unwrap();
        let p = TextureStageConfig::preset(TextureStagePreset::Paper, 60);
        p.validate().unwrap();
        // 60 frames in batches of 8: 8 steps an epoch; 15 epochs, x0.1
        // after 10 and 12.
        assert_eq!(p.steps, 120);
        assert_eq!(p.lr_milestones, vec![80, 96]);
        assert_eq!(p.learning_rate, 1e-4);
        assert_eq!(p.laplacian_weight, 1.0);
        assert_eq!(p.views, 4);
        assert_eq!(p.texture_size, 256);
        assert!((p.learning_rate_at(79) - 1e-4).abs() < 1e-18);
        assert!((p.learning_rate_at(80) - 1e-5).abs() < 1e-18);
        assert!((p.learning_rate_at(96) - 1e-6).abs() < 1e-18);
        let bad = TextureStageConfig {
            views: 0,
            ..d.clone()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("views"));
        let json = serde_json::to_string(&d).unwrap();
        assert_eq!(
            serde_json::from_str::<TextureStageConfig>(&json).unwrap(),
            d
        );
    }

    #[test]
    fn report_markdown_has_both_rows() {
        let m = SurfaceSliding {
            texel_spread: 0.05,
            texels: 10,
            tangential_drift_mm: 1.0,
            sliding_mm: 0.25,
            normal_error_mm: 0.5,
            v_err_mm: 1.2,
            p_err_mm: 0.7,
        };
        let r = TextureReport {
            from: "runs/x".into(),
            frames: 3,
            before: m.clone(),
            after: m.clone(),
            truth: m,
        };
        let md = report_markdown(&r);
        assert!(
            md.contains("| before | 0.0500 | 10 | 0.250 | 1.000 |"),
            "{md}"
        );
        assert!(
            md.contains("| after |") && md.contains("| ground truth |"),
            "{md}"
        );
    }
}

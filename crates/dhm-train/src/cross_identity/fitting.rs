//! The identity loop shared by cross-identity training and identity
//! fitting: inverse kinematics subject by subject, then the decoder (unless
//! frozen), the codes and the pose vectors together, one subject per step
//! in turn. Resumes exactly from its checkpoints.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::module::{Module, Param};
use burn::optim::GradientsParams;
use burn::tensor::{DType, Device, Int, Tensor, TensorData};
use dhm_data::batch::{BatchPlan, ExampleLoader, PrefetchLoader};
use dhm_data::layout::Sample;
use dhm_losses::{DeepHandMeshLoss, LossValues};
use dhm_model::DeepHandMesh;
use dhm_raster::RasterConfig;

use super::{IdentityRunOptions, IdentitySchedule};
use crate::checkpoint::{
    TrainState, latest_checkpoint, load_module, load_optimizer, prune_checkpoints, read_state,
    save_checkpoint,
};
use crate::run_config::{LearningRates, RunConfig};
use crate::run_setup::{Capture, HandSetup};
use crate::staged::{Frames, ik_rate, model_building_config, optimizer_for, pose_only, progress};
use crate::step::{BatchShape, StepInputs, StepTimes, apply_step, batch_tensors, ms, step_losses};
use crate::train_cmd::{MetricsRow, NanGuard, plot_metrics, read_metrics, write_metrics};

/// The loop's free variables besides the decoder.
#[derive(Module, Debug)]
pub struct Latents {
    /// `[F, 28]` pose vectors of every frame of every subject, subject
    /// after subject (radians).
    pub poses: Param<Tensor<2>>,
    /// `[S, identity_dim]` identity codes.
    pub codes: Param<Tensor<2>>,
}

impl Latents {
    /// The codes as host rows.
    pub fn codes_f64(&self) -> Result<Vec<Vec<f64>>> {
        let [_, d] = self.codes.val().dims();
        let flat = self
            .codes
            .val()
            .into_data()
            .try_into_vec_as::<f64>()
            .map_err(|e| anyhow::anyhow!("codes: {e:?}"))?;
        Ok(flat.chunks_exact(d).map(<[f64]>::to_vec).collect())
    }
}

/// What the loop optimises: the model (only its decoder is used) and the
/// latents.
#[derive(Module, Debug)]
pub struct IdentityFit {
    /// The model.
    pub model: DeepHandMesh,
    /// Poses and codes.
    pub latents: Latents,
}

/// One subject's frames in the loop.
pub(crate) struct SubjectFrames {
    /// Subject number.
    pub subject: u32,
    /// One sample per frame.
    pub samples: Vec<Sample>,
    /// Row of its first frame in [`Latents::poses`].
    pub offset: usize,
    /// `[F_s, J, 3]` annotated joints and `[F_s, J]` validity.
    joints: (Tensor<3>, Tensor<2>),
    loader: Arc<ExampleLoader>,
}

/// The loop's fixed inputs.
pub(crate) struct Problem<'a> {
    config: RunConfig,
    hand: &'a HandSetup,
    subjects: Vec<SubjectFrames>,
    schedule: IdentitySchedule,
    ik_losses: DeepHandMeshLoss,
}

impl<'a> Problem<'a> {
    /// The loop over `frames[i]` (the capture and one sample per frame) of
    /// `subjects[i]`.
    pub fn new(
        config: &RunConfig,
        hand: &'a HandSetup,
        subjects: &[u32],
        frames: Vec<(Capture, Vec<Sample>)>,
        schedule: &IdentitySchedule,
    ) -> Result<Self> {
        let config = model_building_config(config, schedule.fit_views);
        let examples = config.examples.clone();
        let device = hand.rig.template_vertices().device();
        let mut out = Vec::new();
        let mut offset = 0;
        for (&subject, (cap, samples)) in subjects.iter().zip(frames) {
            let joints = Frames::new(&samples).joint_targets(&samples, &device);
            let loader = Arc::new(ExampleLoader::new(
                cap.layout.clone(),
                subject,
                &cap.cameras,
                samples.clone(),
                examples.clone(),
                config.seed + u64::from(subject),
            )?);
            let n = samples.len();
            out.push(SubjectFrames {
                subject,
                samples,
                offset,
                joints,
                loader,
            });
            offset += n;
        }
        let ik_losses = DeepHandMeshLoss::new(
            hand.hand_model.parents(),
            hand.hand_model.segmentation(),
            hand.hand_model.faces(),
            &pose_only(&config.losses),
        )?;
        Ok(Self {
            config,
            hand,
            subjects: out,
            schedule: schedule.clone(),
            ik_losses,
        })
    }

    /// Frames of all subjects.
    fn frames(&self) -> usize {
        self.subjects.iter().map(|s| s.samples.len()).sum()
    }

    /// Runs (or resumes) the loop from `init` with checkpoints and metrics
    /// in `dir`; returns the final state and the last step's losses.
    #[allow(clippy::too_many_lines)]
    pub fn run(
        &self,
        init: IdentityFit,
        dir: &Path,
        options: &IdentityRunOptions,
        title: &str,
        device: &Device,
    ) -> Result<(IdentityFit, TrainState, Option<LossValues>)> {
        let st = &self.schedule;
        let ns = self.subjects.len();
        let [rows_f, _] = init.latents.poses.val().dims();
        let [rows_s, d] = init.latents.codes.val().dims();
        anyhow::ensure!(
            rows_f == self.frames() && rows_s == ns,
            "identity loop: {rows_f} pose rows and {rows_s} codes for {} frames of {ns} subjects",
            self.frames()
        );
        let total_steps = st.total_steps(ns);
        let ik_total = st.ik_steps_per_subject * ns as u64;
        let mut fit = init;
        let mut optimizer = optimizer_for(options.backend);
        let mut state = TrainState {
            step: 0,
            total_steps,
            skipped_steps: 0,
        };
        let mut rows = Vec::new();
        if let Some(checkpoint) = latest_checkpoint(dir)? {
            fit = load_module(&checkpoint, fit)?;
            optimizer = load_optimizer(&checkpoint, optimizer)?;
            state = read_state(&checkpoint)?;
            rows = read_metrics(dir)?;
            rows.retain(|r| r.step < state.step);
            eprintln!(
                "{title}: resuming {} at step {}/{total_steps}",
                dir.display(),
                state.step
            );
        }
        let fit_done = state.step.saturating_sub(ik_total);
        let mut loaders: Vec<PrefetchLoader> = self
            .subjects
            .iter()
            .enumerate()
            .map(|(s, sub)| {
                let n = sub.samples.len();
                PrefetchLoader::start(
                    sub.loader.clone(),
                    BatchPlan {
                        samples: n,
                        batch_size: st.fit_batch_frames.min(n),
                        seed: self.config.seed + u64::from(sub.subject),
                    },
                    local_steps(ns, s, fit_done),
                    local_steps(ns, s, st.fit_steps),
                    self.config.prefetch,
                )
            })
            .collect();
        let shape = BatchShape::of(&self.config);
        let raster = RasterConfig::default();
        let skinning = options.backend.kernels();
        let bar = progress(total_steps, state.step, title, options.progress);
        let mut guard = NanGuard::new(
            self.config.nan_guard.max_consecutive_skips,
            state.skipped_steps,
        );
        let gamma = self.config.optim.lr_gamma;
        let learn_decoder = st.decoder_lr.is_some();
        let end = options
            .stop_after
            .map_or(total_steps, |s| s.min(total_steps));
        while state.step < end {
            let t0 = Instant::now();
            let step = state.step;
            let in_ik = step < ik_total;
            let s = if in_ik {
                (step / st.ik_steps_per_subject) as usize
            } else {
                ((step - ik_total) % ns as u64) as usize
            };
            let sub = &self.subjects[s];
            let mut times = StepTimes::default();
            let code_row = fit.latents.codes.val().slice([s..s + 1, 0..d]);
            let (decoder_lr, pose_lr, code_lr) = if in_ik {
                let k = step % st.ik_steps_per_subject;
                (0.0, ik_rate(st.ik_lr, k, st.ik_steps_per_subject), 0.0)
            } else {
                st.rates_at(step - ik_total, gamma)
            };
            // The code is learned after the inverse kinematics only.
            let code = if in_ik {
                code_row.clone().detach()
            } else {
                code_row.clone()
            };
            let model = DeepHandMesh {
                encoder: fit.model.encoder.clone(),
                decoder: fit.model.decoder.with_identity_code(code.reshape([d])),
            };
            let n = sub.samples.len();
            let (mut terms, mut backward) = if in_ik {
                let theta = fit
                    .latents
                    .poses
                    .val()
                    .slice([sub.offset..sub.offset + n, 0..dhm_skin::NUM_DOF]);
                let inputs = StepInputs {
                    rig: &self.hand.rig,
                    losses: &self.ik_losses,
                    joints: sub.joints.0.clone(),
                    valid: sub.joints.1.clone(),
                    depth: None,
                    skinning,
                };
                step_losses(&model, theta, &inputs, &mut times)?
            } else {
                let batch = loaders[s]
                    .next_batch()
                    .context("data workers stopped early")??;
                times.data_ms = ms(t0);
                let bt = batch_tensors(&batch, shape, device);
                let index: Vec<i64> = batch
                    .examples
                    .iter()
                    .map(|e| (sub.offset + e.sample) as i64)
                    .collect();
                let index = Tensor::<1, Int>::from_data(
                    TensorData::new(index.clone(), [index.len()]),
                    device,
                );
                let theta = fit.latents.poses.val().select(0, index);
                let inputs = StepInputs::of_batch(
                    &self.hand.rig,
                    &self.hand.faces,
                    &self.hand.losses,
                    &bt,
                    &raster,
                    skinning,
                );
                step_losses(&model, theta, &inputs, &mut times)?
            };
            if !in_ik && st.code_prior > 0.0 {
                let leaf = backward.cut(code_row.clone().reshape([1, 1, d]));
                let prior = leaf.square().mean().mul_scalar(st.code_prior);
                terms.total = terms.total + prior;
            }
            let values = terms.values();
            let finite = guard.check(values.total)?;
            state.skipped_steps = guard.skipped;
            if finite {
                let t = Instant::now();
                let decoder = (!in_ik && learn_decoder).then_some(&model.decoder);
                let mut grads = backward.gradients_for(&terms.total, &fit.latents, decoder);
                // The step's copy of the networks shares their parameter
                // buffers: without it the fused Adam updates them in place
                // instead of copying them.
                drop(model);
                times.backward_ms = ms(t);
                let t = Instant::now();
                let code_grad = grads.encoder.remove::<2>(fit.latents.codes.id);
                if let (Some(g), false) = (code_grad, in_ik) {
                    let mut p = GradientsParams::new();
                    p.register(fit.latents.codes.id, g);
                    fit = optimizer.step(code_lr, fit, p);
                }
                fit = apply_step(
                    &mut optimizer,
                    fit,
                    grads,
                    LearningRates {
                        encoder: pose_lr,
                        decoder: decoder_lr,
                        skeleton: decoder_lr * self.config.optim.skeleton_lr_factor,
                    },
                );
                times.optimizer_ms = ms(t);
            }
            times.total_ms = ms(t0);
            rows.push(MetricsRow::new(
                step,
                u64::from(!in_ik),
                if in_ik { pose_lr } else { code_lr },
                values.clone(),
                !finite,
                times,
            ));
            state.step += 1;
            bar.set_position(state.step);
            bar.set_message(format!(
                "{} subject {} loss {:.3} (pose {:.2} depth {:.3})",
                if in_ik { "ik" } else { "fit" },
                sub.subject,
                values.total,
                values.pose.unwrap_or(0.0),
                values.depth.unwrap_or(0.0),
            ));
            if state.step.is_multiple_of(self.config.checkpoint_every)
                || state.step == end
                || state.step == ik_total
            {
                write_metrics(dir, &rows)?;
                save_checkpoint(dir, &fit, &optimizer, &state)?;
                prune_checkpoints(dir, self.config.keep_checkpoints.max(1))?;
            }
        }
        bar.finish();
        loaders.clear();
        write_metrics(dir, &rows)?;
        if !rows.is_empty() {
            plot_metrics(dir, &rows, title)?;
        }
        let last = rows
            .iter()
            .rev()
            .find(|r| r.step >= ik_total)
            .map(|r| r.loss.clone());
        Ok((fit, state, last))
    }
}

/// Joint-optimisation steps of subject `s` of `n` among the first `f`
/// steps (step `k` is subject `k mod n`'s).
fn local_steps(n: usize, s: usize, f: u64) -> u64 {
    let n = n as u64;
    (f + n - 1 - s as u64) / n
}

/// `[S, d]` f32 codes on `device`.
pub(crate) fn codes_tensor(codes: &[Vec<f64>], device: &Device) -> Tensor<2> {
    let d = codes[0].len();
    let flat: Vec<f32> = codes.iter().flatten().map(|&x| x as f32).collect();
    Tensor::from_data(
        TensorData::new(flat, [codes.len(), d]),
        (device, DType::F32),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every step belongs to exactly one subject, in turn.
    #[test]
    fn local_steps_count_each_subjects_turns() {
        for n in 1..5usize {
            for f in 0..20u64 {
                let mut want = vec![0u64; n];
                for k in 0..f {
                    want[(k % n as u64) as usize] += 1;
                }
                let got: Vec<u64> = (0..n).map(|s| local_steps(n, s, f)).collect();
                assert_eq!(got, want, "n {n} f {f}");
            }
        }
    }
}

//! One training step, shared by the trainer, the staged schedule, the
//! benchmarks and the gradient tests: the batch as tensors, the forward
//! after the encoder ([`step_losses`]: decoder, Kabsch root, FK, LBS, all
//! losses behind a graph cut), its backward ([`StepBackward`]) and the Adam
//! update ([`apply_step`]).

use std::time::Instant;

use anyhow::Result;
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{DType, Device, Tensor, TensorData};
use dhm_data::batch::Batch;
use dhm_data::crop::ImageSize;
use dhm_losses::texture::{TextureLossConfig, texture_consistency_loss};
use dhm_losses::{
    CorrectiveInputs, DeepHandMeshLoss, DepthTarget, LaplacianLossConfig, LaplacianTarget,
    LossError, LossInputs, LossTerms, PoseTarget, smooth_l1_and_derivative,
};
use dhm_model::{
    DeepHandMesh,
    nn::{BackboneTape, HandDecoder, VertexCorrectiveTape},
};
use dhm_raster::RasterConfig;
use dhm_raster::texture::{
    ImageView, TexelMap, UnwrapConfig, UnwrappedTexture, unwrap_texture_objective,
};
use dhm_raster::{Camera, Faces, render_depth_pixel_objective};
use dhm_skin::{Kernels, PosedHand, Rig, RootMode, StagedBackward};
use serde::{Deserialize, Serialize};

use crate::run_config::{LearningRates, RunConfig};

/// Milliseconds spent in each part of a step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StepTimes {
    /// Waiting for the batch (data workers behind).
    pub data_ms: f64,
    /// Encoder forward.
    pub encoder_ms: f64,
    /// Decoder + Kabsch + FK + LBS forward.
    pub decoder_ms: f64,
    /// Depth rendering forward.
    pub render_ms: f64,
    /// Loss forward.
    pub losses_ms: f64,
    /// Backward.
    pub backward_ms: f64,
    /// Adam step.
    pub optimizer_ms: f64,
    /// Whole step.
    pub total_ms: f64,
}

/// Batch tensors on `device`.
pub(crate) struct BatchTensors {
    /// `[B, 3, H, W]`.
    pub images: Tensor<4>,
    /// `[B, J, 3]`.
    pub joints: Tensor<3>,
    /// `[B, J]`.
    pub valid: Tensor<2>,
    /// `[B][C]`.
    pub cameras: Vec<Vec<Camera>>,
    /// `[B * C * H * W]` ground-truth depth (mm, 0 = no depth), on the
    /// host: the depth loss is formed in the renderer's host pass.
    pub depth: Vec<f32>,
}

/// The Laplacian's input when it smooths the vertex correctives:
/// `dM = M* - M` (rest pose), else `None`.
///
/// # Shapes
/// - hand.rest_vertices: `[B, V, 3]`; returns `[B, V, 3]`.
pub fn vertex_corrective_input(
    hand: &PosedHand,
    rig: &Rig,
    config: &LaplacianLossConfig,
) -> Option<Tensor<3>> {
    match config.target {
        LaplacianTarget::PosedMesh => None,
        LaplacianTarget::VertexCorrective => {
            Some(hand.rest_vertices.clone() - rig.template_vertices().unsqueeze_dim::<3>(0))
        }
    }
}

/// The depth term's inputs of one batch.
pub struct DepthInputs<'a> {
    /// Mesh triangles.
    pub faces: &'a Faces,
    /// `[B][C]` cameras, all `W x H`.
    pub cameras: &'a [Vec<Camera>],
    /// Rasterizer settings.
    pub raster: &'a RasterConfig,
    /// `[B * C * H * W]` target depth (mm, 0 = none).
    pub target: &'a [f32],
    /// Smooth-L1 beta (mm).
    pub beta_mm: f64,
}

/// Everything but the networks that one training step's losses need.
pub struct StepInputs<'a> {
    /// The rig (template, skeleton, weights).
    pub rig: &'a Rig,
    /// The configured losses.
    pub losses: &'a DeepHandMeshLoss,
    /// `[B, J, 3]` target joints (world, mm): pose loss and Kabsch root.
    pub joints: Tensor<3>,
    /// `[B, J]` joint validity (1 or 0).
    pub valid: Tensor<2>,
    /// The depth term's inputs, `None` when it is disabled.
    pub depth: Option<DepthInputs<'a>>,
    /// LBS implementation.
    pub skinning: Kernels,
}

impl<'a> StepInputs<'a> {
    /// The inputs of one loaded batch: its joints and, when `losses` has
    /// the depth term, its depth targets and cameras.
    pub(crate) fn of_batch(
        rig: &'a Rig,
        faces: &'a Faces,
        losses: &'a DeepHandMeshLoss,
        bt: &'a BatchTensors,
        raster: &'a RasterConfig,
        skinning: Kernels,
    ) -> Self {
        let depth = &losses.config().depth;
        StepInputs {
            rig,
            losses,
            joints: bt.joints.clone(),
            valid: bt.valid.clone(),
            depth: depth.term.is_enabled().then_some(DepthInputs {
                faces,
                cameras: &bt.cameras,
                raster,
                target: &bt.depth,
                beta_mm: depth.beta_mm,
            }),
            skinning,
        }
    }
}

/// The texture consistency term's inputs of one batch: per sample its
/// `C_out` views and images, and the reference texture.
pub struct TextureInputs<'a> {
    /// Mesh triangles.
    pub faces: &'a Faces,
    /// Where each texel lies on the mesh.
    pub map: &'a TexelMap,
    /// `[B][C_out]` cameras and their images.
    pub views: &'a [Vec<ImageView<'a>>],
    /// `[S * S]` the reference texture `T*` and where it is known.
    pub target: &'a [[f64; 3]],
    /// `[S * S]`.
    pub target_valid: &'a [bool],
    /// Blur, patch and normalisation settings.
    pub loss: &'a TextureLossConfig,
    /// Visibility settings of the unwrapping.
    pub unwrap: &'a UnwrapConfig,
    /// `w_tex`.
    pub weight: f64,
}

/// `L_tex` of one batch: the mean over the counted views of the texture
/// consistency loss of each view's unwrapped texture against `T*`,
/// differentiable w.r.t. the vertices (`None` when no view counted).
///
/// # Shapes
/// - verts: `[B, V, 3]` world (mm); returns `[1]`
pub fn texture_term(verts: Tensor<3>, t: &TextureInputs) -> Option<Tensor<1>> {
    let size = t.map.size as usize;
    let objective = |_: usize, _: usize, tex: &UnwrappedTexture| {
        let rgb: Vec<[f64; 3]> = tex.rgb.iter().map(|c| c.map(f64::from)).collect();
        texture_consistency_loss(&rgb, &tex.visible, t.target, t.target_valid, size, t.loss)
    };
    let out = unwrap_texture_objective(verts, t.faces, t.map, t.views, t.unwrap, &objective);
    (out.counted > 0).then(|| out.sum.div_scalar(out.counted as f64))
}

/// The forward half of a training step after the encoder: decoder, Kabsch
/// root, FK and LBS, then all losses on the hand behind a graph cut
/// ([`StagedBackward`]: host LBS in the middle). Backpropagate with
/// [`StepBackward::gradients`]. Fills the decoder, render and loss times.
///
/// # Shapes
/// - theta: `[B, 28]`; inputs as documented on [`StepInputs`]
pub fn step_losses(
    model: &DeepHandMesh,
    theta: Tensor<2>,
    inputs: &StepInputs,
    times: &mut StepTimes,
) -> Result<(LossTerms, StepBackward), LossError> {
    step_losses_with(model, theta, inputs, None, times)
}

/// [`step_losses`] plus, when `texture` is given, the texture consistency
/// term `w_tex L_tex` ([`texture_term`]) on the same posed vertices.
///
/// # Shapes
/// - theta: `[B, 28]`; inputs as documented on [`StepInputs`] and
///   [`TextureInputs`]
pub fn step_losses_with(
    model: &DeepHandMesh,
    theta: Tensor<2>,
    inputs: &StepInputs,
    texture: Option<&TextureInputs>,
    times: &mut StepTimes,
) -> Result<(LossTerms, StepBackward), LossError> {
    let t = Instant::now();
    let (pred, tape) = model.decode_for_training(
        inputs.rig,
        theta,
        RootMode::Aligned {
            target_joints: inputs.joints.clone(),
            joint_weights: Some(inputs.valid.clone()),
        },
        inputs.skinning,
    );
    let mut stage = StagedBackward::new();
    let joints = stage.cut(pred.hand.joints.clone());
    let verts = stage.cut_vertices(&pred.hand);
    let vertex_corrective =
        vertex_corrective_input(&pred.hand, inputs.rig, &inputs.losses.config().laplacian)
            .map(|t| stage.cut(t));
    let correctives = inputs
        .losses
        .config()
        .corrective_l2
        .term
        .is_enabled()
        .then(|| {
            let c = &pred.correctives;
            let mut cut = |t: &Option<Tensor<3>>| t.clone().map(|t| stage.cut(t));
            CorrectiveInputs {
                skeleton: cut(&c.skeleton),
                identity_vertex: cut(&c.identity_vertex),
                pose_vertex: cut(&c.pose_vertex),
            }
        });
    times.decoder_ms = ms(t);
    let t = Instant::now();
    let depth = inputs.depth.as_ref().map(|d| {
        depth_pixel_sum(
            verts.clone(),
            d.faces,
            d.cameras,
            d.raster,
            d.target,
            d.beta_mm,
        )
    });
    // The texture term unwraps images: counted with the rendering.
    let texture = texture.and_then(|tex| texture_term(verts.clone(), tex).map(|l| (l, tex.weight)));
    times.render_ms = ms(t);
    let t = Instant::now();
    // The sphere radii only read the rest quantities (detached).
    let mut terms = inputs.losses.forward(LossInputs {
        joints,
        verts,
        rest_joints: pred.hand.rest_joints().detach(),
        rest_verts: pred.hand.rest_pose_vertices_detached(inputs.rig),
        pose: Some(PoseTarget {
            joints: inputs.joints.clone(),
            valid: inputs.valid.clone(),
        }),
        depth,
        vertex_corrective,
        correctives,
    })?;
    if let Some((l, w)) = texture {
        terms.total = terms.total + l.clone().mul_scalar(w);
        terms.texture = Some(l);
    }
    times.losses_ms = ms(t);
    Ok((
        terms,
        StepBackward {
            stage,
            tape,
            backbone: BackboneTape::default(),
        },
    ))
}

/// Which parameters a step trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrainedPart {
    /// Only the encoder (the decoder warm-up epochs).
    Encoder,
    /// Encoder and decoder.
    Whole,
}

/// The backward half of [`step_losses`]: the two-stage backward across the
/// graph cut plus the decoder's hand-written vertex-corrective gradients.
pub struct StepBackward {
    stage: StagedBackward,
    tape: VertexCorrectiveTape,
    backbone: BackboneTape,
}

/// The parameter gradients of one step, per network (see
/// [`StepBackward::gradients`]).
pub struct StepGradients {
    /// The encoder's.
    pub encoder: GradientsParams,
    /// The decoder's, the skeleton corrective apart (`None` when only the
    /// encoder trains).
    pub decoder: Option<GradientsParams>,
    /// The skeleton corrective's (`None` when only the encoder trains or
    /// the decoder has no skeleton corrective).
    pub skeleton: Option<GradientsParams>,
}

impl StepBackward {
    /// Parameter gradients of `loss` (the step's total) for `part` of
    /// `model` (the model [`step_losses`] ran), per network so that each can
    /// take its own learning rate.
    ///
    /// # Shapes
    /// - loss: `[1]`
    pub fn gradients(
        self,
        loss: &Tensor<1>,
        model: &DeepHandMesh,
        part: TrainedPart,
    ) -> StepGradients {
        let decoder = match part {
            TrainedPart::Encoder => None,
            TrainedPart::Whole => Some(&model.decoder),
        };
        self.gradients_for(loss, &model.encoder, decoder)
    }

    /// [`StepBackward::gradients`] with any source of theta (the encoder,
    /// or a staged run's per-frame pose vectors): its gradients go to
    /// [`StepGradients::encoder`]; the decoder's are collected when
    /// `decoder` is given (the decoder the step ran).
    pub fn gradients_for<M: Module>(
        self,
        loss: &Tensor<1>,
        theta_source: &M,
        decoder: Option<&HandDecoder>,
    ) -> StepGradients {
        let mut grads = self.stage.backward(loss);
        let mut encoder = GradientsParams::from_module(&mut grads, theta_source);
        self.backbone.register_grads(&grads, &mut encoder);
        let (decoder, skeleton) = match decoder {
            None => (None, None),
            Some(decoder) => {
                let skeleton = decoder.take_skeleton_gradients(&mut grads);
                let mut params = GradientsParams::from_module(&mut grads, decoder);
                self.tape.register_grads(decoder, &grads, &mut params);
                (Some(params), skeleton)
            }
        };
        StepGradients {
            encoder,
            decoder,
            skeleton,
        }
    }

    /// This step's theta came from an encoder whose backbone ran on the
    /// host: its gradients are collected with the encoder's
    /// ([`dhm_model::nn::BackboneTape::register_grads`]).
    pub fn with_backbone(self, backbone: BackboneTape) -> Self {
        Self { backbone, ..self }
    }

    /// A fresh leaf with the value of `t` for a loss of its own beside the
    /// step's (e.g. on the encoder's theta): its gradient reaches `t`'s
    /// graph through the same two-stage backward.
    ///
    /// # Shapes
    /// - t: any `[A, B, C]`; returns the same shape
    pub fn cut(&mut self, t: Tensor<3>) -> Tensor<3> {
        self.stage.cut(t)
    }
}

/// One Adam update of `model` (a [`DeepHandMesh`], or any module holding
/// the networks the step ran and its source of theta) from a step's
/// gradients, each parameter group at its own learning rate (the source of
/// theta at [`LearningRates::encoder`]).
pub fn apply_step<M: Module>(
    optimizer: &mut ModuleOptimizer,
    model: M,
    grads: StepGradients,
    lr: LearningRates,
) -> M {
    let mut model = optimizer.step(lr.encoder, model, grads.encoder);
    if let Some(decoder) = grads.decoder {
        model = optimizer.step(lr.decoder, model, decoder);
    }
    if let Some(skeleton) = grads.skeleton {
        model = optimizer.step(lr.skeleton, model, skeleton);
    }
    model
}

/// The depth-loss input of one batch through the renderer's host pass:
/// `Σ smooth_l1(D - D*)` over the pixels covered in both maps, value and
/// vertex gradient from one pass (`dhm_raster::render_depth_pixel_objective`),
/// so the backward has no per-pixel tensor op.
///
/// # Shapes
/// - verts: `[B, V, 3]` world (mm); cameras: `[B][C]`, all `W x H`;
/// - target: `[B * C * H * W]` (mm, 0 = no depth).
pub fn depth_pixel_sum(
    verts: Tensor<3>,
    faces: &Faces,
    cameras: &[Vec<Camera>],
    raster: &RasterConfig,
    target: &[f32],
    beta_mm: f64,
) -> DepthTarget {
    let views: usize = cameras.iter().map(Vec::len).sum();
    let pixels = cameras
        .first()
        .and_then(|row| row.first())
        .map_or(0, |cam| views * (cam.width * cam.height) as usize);
    assert_eq!(
        target.len(),
        pixels,
        "target: expected [B * C * H * W] = {pixels} depth values"
    );
    let phi = |p: usize, d: f32| {
        let t = target[p];
        (t != 0.0).then(|| smooth_l1_and_derivative(d as f64 - t as f64, beta_mm))
    };
    let r = render_depth_pixel_objective(verts, faces, cameras, raster, &phi);
    DepthTarget::PixelSum {
        sum: r.sum,
        masked: r.counted,
        pixels,
    }
}

/// The image sizes and view count of a run's batches.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct BatchShape {
    /// Input crop.
    pub input: ImageSize,
    /// Depth views.
    pub render: ImageSize,
    /// Depth views per example.
    pub views: usize,
}

impl BatchShape {
    /// The shape of `config`'s batches.
    pub fn of(config: &RunConfig) -> Self {
        Self {
            input: config.examples.input,
            render: config.examples.render,
            views: config.examples.views,
        }
    }
}

pub(crate) fn batch_tensors(batch: &Batch, shape: BatchShape, device: &Device) -> BatchTensors {
    let b = batch.examples.len();
    let (iw, ih) = (shape.input.width as usize, shape.input.height as usize);
    let (rw, rh) = (shape.render.width as usize, shape.render.height as usize);
    let c = shape.views;
    let f32t = |v: Vec<f32>, shape: Vec<usize>| TensorData::new(v, shape);
    let images: Vec<f32> = batch
        .examples
        .iter()
        .flat_map(|e| e.image.iter().copied())
        .collect();
    let joints: Vec<f32> = batch
        .examples
        .iter()
        .flat_map(|e| e.joints.iter().flatten().map(|&x| x as f32))
        .collect();
    let valid: Vec<f32> = batch
        .examples
        .iter()
        .flat_map(|e| e.valid.iter().map(|&v| if v { 1.0 } else { 0.0 }))
        .collect();
    let depth: Vec<f32> = batch
        .examples
        .iter()
        .flat_map(|e| e.views.iter().flat_map(|v| v.depth.iter().copied()))
        .collect();
    let nj = dhm_skin::NUM_JOINTS;
    let opts = (device, DType::F32);
    BatchTensors {
        images: Tensor::from_data(f32t(images, vec![b, 3, ih, iw]), opts),
        joints: Tensor::from_data(f32t(joints, vec![b, nj, 3]), opts),
        valid: Tensor::from_data(f32t(valid, vec![b, nj]), opts),
        cameras: batch
            .examples
            .iter()
            .map(|e| e.views.iter().map(|v| v.camera.clone()).collect())
            .collect(),
        depth: {
            assert_eq!(
                depth.len(),
                b * c * rh * rw,
                "depth: expected [B * C * H * W]"
            );
            depth
        },
    }
}

pub(crate) fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1000.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run_config::LearningRates;
    use burn::optim::GradientsParams;
    /// Largest `|after - before|` over the float parameters of a module.
    fn largest_change<M: burn::module::Module>(before: &M, after: &M) -> f64 {
        fn values<M: burn::module::Module>(m: &M) -> Vec<f64> {
            struct Collect(Vec<f64>);
            impl burn::module::ModuleVisitor for Collect {
                fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<D>>) {
                    let v = p.val().into_data().try_into_vec_as::<f64>().unwrap();
                    self.0.extend(v);
                }
            }
            let mut c = Collect(Vec::new());
            m.visit(&mut c);
            c.0
        }
        let (a, b) = (values(before), values(after));
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn each_parameter_group_steps_at_its_own_learning_rate() {
        use crate::run_config::{DataConfig, ModelVariant, TrainPreset};
        use dhm_model::nn::CorrectiveSwitches;
        const V: usize = 12;
        let j = dhm_skin::NUM_JOINTS;
        let device = Device::flex().autodiff();
        device.seed(5);
        let config = RunConfig::preset(
            TrainPreset::Default,
            ModelVariant::Full,
            DataConfig {
                root: "unused".into(),
                subject: 1,
                split_file: None,
                krt: dhm_data::krt::KrtReadConfig::default(),
            },
            "unused".into(),
            V,
        );
        let weights = vec![1.0 / j as f32; V * j];
        let model = config.network.init(&weights, &device);
        let images = Tensor::<4>::ones([2, 3, 32, 32], &device).mul_scalar(0.5);
        let theta = model.encoder.forward(images);
        let euler = Tensor::<3>::zeros([2, j, 3], &device);
        let out = model.decoder.forward(theta.clone(), euler);
        let loss = theta.sum()
            + out.skeleton.unwrap().sum()
            + out.identity_vertex.unwrap().sum()
            + out.pose_vertex.unwrap().sum();
        let mut grads = loss.backward();
        let encoder = GradientsParams::from_module(&mut grads, &model.encoder);
        let skeleton = model.decoder.take_skeleton_gradients(&mut grads);
        let decoder = GradientsParams::from_module(&mut grads, &model.decoder);
        assert!(skeleton.as_ref().is_some_and(|s| !s.is_empty()));
        let rates = LearningRates {
            encoder: 1e-3,
            decoder: 4e-4,
            skeleton: 5e-5,
        };
        let before = model.clone();
        let mut optimizer = crate::fused_adam::FusedAdam::default().init();
        let after = apply_step(
            &mut optimizer,
            model,
            StepGradients {
                encoder,
                decoder: Some(decoder),
                skeleton,
            },
            rates,
        );
        // Adam's first step moves a parameter by lr g / (|g| + eps'), so
        // the largest move of each group is its learning rate.
        let close = |got: f64, lr: f64| (got - lr).abs() <= 0.01 * lr;
        let enc = largest_change(&before.encoder, &after.encoder);
        // The decoder split into its skeleton corrective and the rest.
        let others = CorrectiveSwitches {
            skeleton: false,
            ..CorrectiveSwitches::all()
        };
        let only_skeleton = CorrectiveSwitches {
            skeleton: true,
            ..CorrectiveSwitches::none()
        };
        let part = |m: &DeepHandMesh, off| m.decoder.clone().without_correctives(off);
        let skel = largest_change(&part(&before, others), &part(&after, others));
        let rest = largest_change(&part(&before, only_skeleton), &part(&after, only_skeleton));
        assert!(close(enc, rates.encoder), "encoder moved {enc}");
        assert!(close(skel, rates.skeleton), "skeleton moved {skel}");
        assert!(close(rest, rates.decoder), "decoder moved {rest}");
        // The identity code is a buffer: never stepped.
        let code = |m: &DeepHandMesh| {
            m.decoder
                .identity_code()
                .into_data()
                .try_into_vec_as::<f64>()
                .unwrap()
        };
        assert_eq!(code(&before), code(&after));
    }
}

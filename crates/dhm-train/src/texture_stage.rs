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
//! `OUT/texture_report.{json,md}` with `texture_spread_{before,after}.png`:
//! the per-texel standard deviation over the training frames in UV space
//! and each vertex's tangential drift over the skin against the studio's
//! exact meshes, before and after.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::module::{Module, Param};
use burn::tensor::{DType, Device, Int, Tensor, TensorData};
use dhm_data::batch::{Batch, BatchPlan, ExampleConfig, ExampleLoader};
use dhm_data::layout::{Sample, SplitPart};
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
use crate::run_config::{RunConfig, Schedule};
use crate::run_setup::{Setup, setup, template_weights};
use crate::staged::{FIT_DIR, FITTED_POSES, FitModel, FittedFrame, FittedPoses, Frames};
use crate::step::{
    BatchShape, StepInputs, StepTimes, TextureInputs, batch_tensors, ms, step_losses_with,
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

/// Before and after of the stage, over every training frame at its fitted
/// pose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TextureReport {
    /// The source run.
    pub from: PathBuf,
    /// Training frames measured.
    pub frames: usize,
    /// The subject model of the source run.
    pub before: SurfaceSliding,
    /// The fine-tuned one.
    pub after: SurfaceSliding,
    /// The studio's exact meshes: the texel spread that shading, camera
    /// responses and image resampling leave when nothing slides.
    pub truth: SurfaceSliding,
}

/// How much the surface slides between frames.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SurfaceSliding {
    /// Mean over texels seen in at least 3 frames of the per-texel
    /// standard deviation of the frames' textures (0-1 colour units).
    pub texel_spread: f64,
    /// Texels counted in `texel_spread`.
    pub texels: usize,
    /// Mean length of the part of each vertex's error tangent to the true
    /// surface (mm): sliding over the skin.
    pub tangential_drift_mm: f64,
    /// How much that tangential error changes from frame to frame (mm):
    /// per vertex the standard deviation over the frames of its tangential
    /// error in a frame that moves with the true skin, mean over vertices.
    /// The supplement's "sliding"; a constant offset does not count.
    pub sliding_mm: f64,
    /// Mean length of the part along the true normal (mm): off the skin.
    pub normal_error_mm: f64,
    /// Mean vertex error (mm), the fitted pose's `V_err`.
    pub v_err_mm: f64,
    /// Mean joint error (mm), the fitted pose's `P_err`.
    pub p_err_mm: f64,
}

/// The training frames' hand crops of every camera, as unwrapping views.
struct FrameViews {
    /// Per frame: (camera, image) of every camera with a crop.
    views: Vec<Vec<(Camera, ColorImage)>>,
}

impl FrameViews {
    fn load(
        s: &Setup,
        config: &RunConfig,
        samples: &[Sample],
        frames: &Frames,
        size: u32,
    ) -> Result<Self> {
        let examples = ExampleConfig {
            input: dhm_data::crop::ImageSize {
                width: size,
                height: size,
            },
            views: 1,
            augmentation: dhm_data::augment::Augmentation::none(),
            ..config.examples.clone()
        };
        let loader = ExampleLoader::new(
            s.capture.layout.clone(),
            config.data.subject,
            &s.capture.cameras,
            samples.to_vec(),
            examples,
            config.seed,
        )?;
        let mut views: Vec<Vec<(Camera, ColorImage)>> = vec![Vec::new(); frames.keys.len()];
        let index: std::collections::HashMap<(String, u32), usize> = frames
            .keys
            .iter()
            .enumerate()
            .map(|(i, k)| (k.clone(), i))
            .collect();
        for (i, sample) in samples.iter().enumerate() {
            let Some(&f) = index.get(&(sample.sequence.clone(), sample.frame)) else {
                continue;
            };
            let (chw, camera) = loader.input_image(i)?;
            views[f].push((camera, chw_to_color(&chw, size)));
        }
        Ok(Self { views })
    }
}

fn chw_to_color(chw: &[f32], size: u32) -> ColorImage {
    let n = (size * size) as usize;
    ColorImage {
        width: size,
        height: size,
        rgb: (0..n)
            .map(|p| [chw[p], chw[n + p], chw[2 * n + p]])
            .collect(),
    }
}

/// The posed meshes (world, mm) and joints of `model` at the fitted poses
/// of `frames`, root-aligned to each frame's annotated joints.
fn posed_frames(
    fit: &FitModel,
    s: &Setup,
    samples: &[Sample],
    frames: &Frames,
    device: &Device,
) -> PosedFrames {
    let nf = frames.keys.len();
    let nj = dhm_skin::NUM_JOINTS;
    let joints: Vec<f32> = frames
        .first_sample
        .iter()
        .flat_map(|&i| samples[i].joints.joints.iter().flatten().map(|&x| x as f32))
        .collect();
    let valid: Vec<f32> = frames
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
    let model = fit.model.clone().no_grad();
    let theta = fit.poses.val().detach();
    let pred = model.decode(
        &s.hand.rig,
        theta,
        RootMode::Aligned {
            target_joints: Tensor::from_data(TensorData::new(joints, [nf, nj, 3]), opts),
            joint_weights: Some(Tensor::from_data(TensorData::new(valid, [nf, nj]), opts)),
        },
        dhm_skin::Kernels::Tensor,
        None,
    );
    let verts = pred
        .hand
        .vertices
        .into_data()
        .try_into_vec_as::<f32>()
        .expect("float data");
    let nv = s.hand.rig.num_vertices();
    let joints = pred
        .hand
        .joints
        .into_data()
        .try_into_vec_as::<f64>()
        .expect("float data");
    (
        verts
            .chunks_exact(3 * nv)
            .map(|c| c.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect())
            .collect(),
        joints
            .chunks_exact(3 * nj)
            .map(|c| c.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect())
            .collect(),
    )
}

/// The mean of the textures of every view of one frame.
fn frame_texture(
    verts: &[[f32; 3]],
    s: &Setup,
    map: &TexelMap,
    views: &[(Camera, ColorImage)],
    unwrap: &UnwrapConfig,
) -> UnwrappedTexture {
    let textures: Vec<UnwrappedTexture> = views
        .iter()
        .map(|(camera, image)| {
            unwrap_texture(
                verts,
                &s.hand.faces,
                map,
                ImageView { camera, image },
                unwrap,
            )
        })
        .collect();
    mean_texture(&textures)
}

/// Texel spread, tangential drift and errors of posed meshes (`[F][V]`
/// world mm) and joints (`[F][J]`) of every training frame against the
/// studio's exact ones.
#[allow(clippy::too_many_arguments)]
fn measure_sliding(
    posed: &PosedFrames,
    s: &Setup,
    samples: &[Sample],
    frames: &Frames,
    views: &FrameViews,
    map: &TexelMap,
    unwrap: &UnwrapConfig,
    truth: &[TrueFrame],
) -> (SurfaceSliding, Vec<Option<f64>>) {
    let (verts, joints) = posed;
    let textures: Vec<UnwrappedTexture> = verts
        .iter()
        .zip(&views.views)
        .map(|(v, vs)| frame_texture(v, s, map, vs, unwrap))
        .collect();
    let spread = texel_spread(&textures, 3);
    let seen: Vec<f64> = spread.iter().flatten().copied().collect();
    let (mut tangential, mut normal, mut verr, mut perr) = (0.0, 0.0, 0.0, 0.0);
    let (mut nvert, mut njoint) = (0usize, 0usize);
    // Per vertex, its tangential error in a frame that moves with the true
    // skin (the normal and the direction to a fixed neighbour): sums of the
    // two coordinates and of their squares over the frames.
    let nv = truth.first().map_or(0, |t| t.vertices.len());
    let anchor = neighbour_of_each_vertex(s.hand.hand_model.faces(), nv);
    let mut moments = vec![[0.0f64; 4]; nv];
    for (f, t) in truth.iter().enumerate() {
        for (k, (tv, n)) in t.vertices.iter().zip(&t.normals).enumerate() {
            let p = verts[f][k].map(f64::from);
            let d = sub(p, *tv);
            let along = dot(d, *n);
            let tang = sub(d, scale(*n, along));
            tangential += dot(tang, tang).sqrt();
            normal += along.abs();
            verr += dot(d, d).sqrt();
            nvert += 1;
            let e = sub(t.vertices[anchor[k]], *tv);
            let t1 = unit(sub(e, scale(*n, dot(e, *n))));
            let t2 = cross(*n, t1);
            let (a, b) = (dot(tang, t1), dot(tang, t2));
            let m = &mut moments[k];
            m[0] += a;
            m[1] += b;
            m[2] += a * a;
            m[3] += b * b;
        }
        let valid = &samples[frames.first_sample[f]].joints.valid;
        for (j, tj) in t.joints.iter().enumerate() {
            if !valid[j] {
                continue;
            }
            let d = sub(joints[f][j], *tj);
            perr += dot(d, d).sqrt();
            njoint += 1;
        }
    }
    let nf = truth.len().max(1) as f64;
    let sliding = moments
        .iter()
        .map(|m| {
            let (ma, mb) = (m[0] / nf, m[1] / nf);
            ((m[2] / nf - ma * ma).max(0.0) + (m[3] / nf - mb * mb).max(0.0)).sqrt()
        })
        .sum::<f64>()
        / nv.max(1) as f64;
    let n = nvert.max(1) as f64;
    (
        SurfaceSliding {
            texel_spread: seen.iter().sum::<f64>() / seen.len().max(1) as f64,
            texels: seen.len(),
            tangential_drift_mm: tangential / n,
            sliding_mm: sliding,
            normal_error_mm: normal / n,
            v_err_mm: verr / n,
            p_err_mm: perr / njoint.max(1) as f64,
        },
        spread,
    )
}

/// For each vertex, another vertex of the first face that holds it (the
/// vertex itself when none does).
fn neighbour_of_each_vertex(faces: &[[u32; 3]], nv: usize) -> Vec<usize> {
    let mut out: Vec<usize> = (0..nv).collect();
    let mut set = vec![false; nv];
    for f in faces {
        for k in 0..3 {
            let v = f[k] as usize;
            if v < nv && !set[v] {
                out[v] = f[(k + 1) % 3] as usize;
                set[v] = true;
            }
        }
    }
    out
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    a.map(|x| x * s)
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn unit(a: [f64; 3]) -> [f64; 3] {
    let l = dot(a, a).sqrt();
    if l > 0.0 { scale(a, 1.0 / l) } else { a }
}

/// Posed meshes `[F][V]` (world mm) and joints `[F][J]` of the training
/// frames.
type PosedFrames = (Vec<Vec<[f32; 3]>>, Vec<Vec<[f64; 3]>>);

/// One training frame of the studio: its exact mesh (world mm), the mesh's
/// vertex normals and the annotated joints.
struct TrueFrame {
    vertices: Vec<[f64; 3]>,
    normals: Vec<[f64; 3]>,
    joints: Vec<[f64; 3]>,
}

impl TrueFrame {
    /// The truth as posed meshes and joints, for [`measure_sliding`].
    fn posed(truth: &[TrueFrame]) -> PosedFrames {
        (
            truth
                .iter()
                .map(|t| t.vertices.iter().map(|p| p.map(|x| x as f32)).collect())
                .collect(),
            truth.iter().map(|t| t.joints.clone()).collect(),
        )
    }
}

/// The studio's exact mesh of every training frame (world mm), its vertex
/// normals and the exact joints (the annotations when noise-free).
fn true_frames(
    s: &Setup,
    config: &RunConfig,
    samples: &[Sample],
    frames: &Frames,
) -> Result<Vec<TrueFrame>> {
    let nv = s.hand.rig.num_vertices();
    frames
        .keys
        .iter()
        .zip(&frames.first_sample)
        .map(|((_, frame), &i)| {
            let path = s.capture.layout.scan_path(config.data.subject, *frame);
            let mesh = read_ply(&path)?;
            anyhow::ensure!(
                mesh.positions.len() == nv,
                "{}: {} vertices, but the hand model has {nv}: the tangential drift needs the studio's scans (same topology)",
                path.display(),
                mesh.positions.len()
            );
            let mut normals = vec![[0.0f64; 3]; nv];
            for t in &mesh.triangles {
                let p = t.map(|k| mesh.positions[k as usize]);
                let e1 = [p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]];
                let e2 = [p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]];
                let n = [
                    e1[1] * e2[2] - e1[2] * e2[1],
                    e1[2] * e2[0] - e1[0] * e2[2],
                    e1[0] * e2[1] - e1[1] * e2[0],
                ];
                for &k in t {
                    for d in 0..3 {
                        normals[k as usize][d] += n[d];
                    }
                }
            }
            for n in &mut normals {
                let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-12);
                *n = n.map(|x| x / l);
            }
            Ok(TrueFrame {
                vertices: mesh.positions,
                normals,
                joints: samples[i].joints.joints.to_vec(),
            })
        })
        .collect()
}

/// A grey PNG of a texel spread map (0 black ... 0.1 and above white;
/// texels seen too rarely dark blue).
fn spread_png(spread: &[Option<f64>], size: u32) -> Result<Vec<u8>> {
    let mut img = image::RgbImage::new(size, size);
    for (t, v) in spread.iter().enumerate() {
        let p = match v {
            Some(x) => {
                let g = (x / 0.1).clamp(0.0, 1.0) * 255.0;
                [g as u8; 3]
            }
            None => [10, 20, 60],
        };
        img.put_pixel(t as u32 % size, t as u32 / size, image::Rgb(p));
    }
    Ok(dhm_raster::rgb_png(&img)?)
}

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
    let index = s.capture.layout.index_subject(config.data.subject)?;
    let (samples, _) = s.capture.layout.build_samples(
        &index,
        &s.capture.split,
        SplitPart::Train,
        &s.capture.sample_requirements(),
    )?;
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
    let examples = ExampleConfig {
        views: staged.fit_views,
        augmentation: dhm_data::augment::Augmentation::none(),
        ..config.examples.clone()
    };
    let fit_config = RunConfig {
        examples: examples.clone(),
        ..config.clone()
    };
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
            fit = optimizer.step(lr, fit, grads.encoder);
            if let Some(g) = grads.decoder {
                fit = optimizer.step(lr, fit, g);
            }
            if let Some(g) = grads.skeleton {
                fit = optimizer.step(lr * config.optim.skeleton_lr_factor, fit, g);
            }
            times.optimizer_ms = ms(t);
        }
        times.total_ms = ms(t0);
        rows.push(MetricsRow {
            step,
            epoch: step / plan.steps_per_epoch().max(1),
            lr,
            loss: values.clone(),
            skipped: !finite,
            times,
            theta_loss: None,
            theta_limit_loss: None,
        });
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
    let thetas = fit
        .poses
        .val()
        .try_into_vec_as::<f64>()
        .map_err(|e| anyhow::anyhow!("pose vectors: {e:?}"))?;
    let poses = FittedPoses {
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
        ik_pose_loss: f64::NAN,
        fit_losses: None,
    };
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

fn texture_png(t: &UnwrappedTexture) -> Result<Vec<u8>> {
    let rgb: Vec<u8> = t
        .rgb
        .iter()
        .zip(&t.visible)
        .flat_map(|(c, &v)| {
            if v {
                c.map(|x| (x * 255.0).round().clamp(0.0, 255.0) as u8)
            } else {
                [10, 20, 60]
            }
        })
        .collect();
    let img = image::RgbImage::from_raw(t.size, t.size, rgb).expect("size matches");
    Ok(dhm_raster::rgb_png(&img)?)
}

/// The report as a Markdown table.
pub fn report_markdown(r: &TextureReport) -> String {
    let row = |name: &str, m: &SurfaceSliding| {
        format!(
            "| {name} | {:.4} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |\n",
            m.texel_spread,
            m.texels,
            m.sliding_mm,
            m.tangential_drift_mm,
            m.normal_error_mm,
            m.v_err_mm,
            m.p_err_mm
        )
    };
    format!(
        "# Texture stage\n\nThe subject model of `{}` at the fitted poses of its {} training frames, before and after the texture stage. Texel spread: the per-texel standard deviation of the frames' textures in UV space (0-1 colour), mean over texels seen in at least 3 frames; sliding: per vertex the standard deviation over the frames of its error tangent to the true skin (in a frame moving with the skin), mean over vertices (mm); tangential drift and normal error: the mean length of that error's part tangent to the true surface and along its normal (mm).\n\n| model | texel spread | texels | sliding (mm) | tangential drift (mm) | normal error (mm) | V_err (mm) | P_err (mm) |\n|---|---:|---:|---:|---:|---:|---:|---:|\n{}{}{}",
        r.from.display(),
        r.frames,
        row("before", &r.before),
        row("after", &r.after),
        row("ground truth", &r.truth)
    )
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

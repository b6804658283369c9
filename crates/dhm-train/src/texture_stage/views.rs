//! The training frames' hand crops as unwrapping views, and the subject
//! model posed at every frame's fitted pose.

use super::*;

/// The training frames' hand crops of every camera, as unwrapping views.
pub(super) struct FrameViews {
    /// Per frame: (camera, image) of every camera with a crop.
    pub(super) views: Vec<Vec<(Camera, ColorImage)>>,
}

impl FrameViews {
    pub(super) fn load(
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

pub(super) fn chw_to_color(chw: &[f32], size: u32) -> ColorImage {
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
pub(super) fn posed_frames(
    fit: &FitModel,
    s: &Setup,
    samples: &[Sample],
    frames: &Frames,
    device: &Device,
) -> PosedFrames {
    let (target_joints, valid) = frames.joint_targets(samples, device);
    let model = fit.model.clone().no_grad();
    let theta = fit.poses.val().detach();
    let pred = model.decode(
        &s.hand.rig,
        theta,
        RootMode::Aligned {
            target_joints,
            joint_weights: Some(valid),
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
            .chunks_exact(3 * dhm_skin::NUM_JOINTS)
            .map(|c| c.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect())
            .collect(),
    )
}

/// The mean of the textures of every view of one frame.
pub(super) fn frame_texture(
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

/// Posed meshes `[F][V]` (world mm) and joints `[F][J]` of the training
/// frames.
pub(super) type PosedFrames = (Vec<Vec<[f32; 3]>>, Vec<Vec<[f64; 3]>>);

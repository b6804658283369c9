//! What a run sets up once from its config, shared by `dhm train`,
//! `dhm eval` and `dhm infer`: the hand model and its rig, the losses, the
//! split, the dataset layout and the colour cameras.

use anyhow::{Context, Result};
use burn::tensor::{DType, Device};
use dhm_data::krt::read_krt;
use dhm_data::layout::SplitConfig;
use dhm_data::layout::{DatasetLayout, SampleRequirements};
use dhm_losses::DeepHandMeshLoss;
use dhm_model::HandModel;
use dhm_raster::Faces;
use dhm_skin::Rig;

use crate::run_config::RunConfig;

/// Everything set up once per run on a capture.
pub(crate) struct Setup {
    pub hand: HandSetup,
    pub capture: Capture,
}

/// The capture half of a [`Setup`].
pub(crate) struct Capture {
    pub split: SplitConfig,
    pub split_source: dhm_data::layout::SplitSource,
    pub layout: DatasetLayout,
    pub cameras: Vec<dhm_data::krt::CameraCalibration>,
}

impl Capture {
    /// The training samples of `subject` (every colour camera of every
    /// training frame with its depth maps) and what was skipped.
    pub fn training_samples(
        &self,
        subject: u32,
    ) -> Result<(
        Vec<dhm_data::layout::Sample>,
        dhm_data::layout::DatasetReport,
    )> {
        let index = self.layout.index_subject(subject)?;
        Ok(self.layout.build_samples(
            &index,
            &self.split,
            dhm_data::layout::SplitPart::Train,
            &self.sample_requirements(),
        )?)
    }

    /// What a sample needs: [`SampleRequirements::default`], with the
    /// input cameras limited to the colour cameras of `KRT_512`.
    pub fn sample_requirements(&self) -> SampleRequirements {
        SampleRequirements {
            cameras: Some(self.cameras.iter().map(|c| c.name.clone()).collect()),
            ..SampleRequirements::default()
        }
    }
}

/// The model half of a [`Setup`]: what needs no capture.
pub(crate) struct HandSetup {
    pub hand_model: HandModel,
    pub rig: Rig,
    pub faces: Faces,
    pub losses: DeepHandMeshLoss,
}

/// The hand model of `config`, its rig and faces, and `losses`.
pub(crate) fn hand_setup(
    config: &RunConfig,
    losses: &dhm_losses::LossConfig,
    device: &Device,
) -> Result<HandSetup> {
    let hand_model_dir = config.hand_model_path();
    let hand_model = HandModel::load(&hand_model_dir)
        .with_context(|| format!("hand model {}", hand_model_dir.display()))?;
    let rig = hand_model.rig(device, DType::F32);
    let faces = Faces::new(hand_model.faces().to_vec(), rig.num_vertices())?;
    let losses = DeepHandMeshLoss::new(
        hand_model.parents(),
        hand_model.segmentation(),
        hand_model.faces(),
        losses,
    )?;
    Ok(HandSetup {
        hand_model,
        rig,
        faces,
        losses,
    })
}

pub(crate) fn setup(config: &RunConfig, device: &Device) -> Result<Setup> {
    Ok(Setup {
        hand: hand_setup(config, &config.losses, device)?,
        capture: capture(config)?,
    })
}

/// The capture of `config`: its split, layout and colour cameras.
pub(crate) fn capture(config: &RunConfig) -> Result<Capture> {
    let layout = DatasetLayout::new(&config.data.root);
    let (split, split_source) =
        layout.split(config.data.subject, config.data.split_file.as_deref())?;
    let cameras = read_krt(&layout.krt_path(), &config.data.krt)?.cameras;
    Ok(Capture {
        split,
        split_source,
        layout,
        cameras,
    })
}

/// The rig's skinning weights as `[V * J]` f32 (decoder input).
pub fn template_weights(hand_model: &HandModel) -> Vec<f32> {
    hand_model
        .rig_data()
        .skinning_weights
        .iter()
        .map(|&w| w as f32)
        .collect()
}

//! A trained run loaded for evaluation and inference: its config and setup,
//! the networks in inference mode, the identity correctives computed once.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::tensor::{Device, Tensor};
use dhm_model::{
    DeepHandMesh,
    nn::{HandDecoder, IdentityCorrectives},
};
use dhm_skin::RootMode;

use crate::backend::BackendKind;
use crate::checkpoint::{latest_checkpoint, load_model};
use crate::run_config::RunConfig;
use crate::run_setup::{Capture, HandSetup, capture, hand_setup, template_weights};

/// Per-sample rows of points (`[B][N]`, mm).
pub type MeshRows = Vec<Vec<[f64; 3]>>;

/// A trained run loaded for inference on a plain (non-autodiff) device.
pub struct LoadedRun {
    /// The run's configuration.
    pub config: RunConfig,
    /// Hand model, rig, faces, losses.
    pub(crate) hand: HandSetup,
    /// The run's capture (split, layout, cameras); `None` when loaded
    /// without it ([`LoadedRun::load_networks`]).
    pub(crate) capture: Option<Capture>,
    /// The networks, BatchNorm in inference mode.
    pub model: DeepHandMesh,
    /// The decoder's beta-only correctives, computed once at load.
    pub identity: IdentityCorrectives,
    /// The checkpoint loaded.
    pub checkpoint: PathBuf,
    /// The device.
    pub device: Device,
    /// The LBS implementation for this backend.
    pub skinning: dhm_skin::Kernels,
}

impl LoadedRun {
    /// Loads `run`'s latest checkpoint and its capture (or the capture at
    /// `data`, subject `subject`).
    pub fn load(
        run: &Path,
        backend: BackendKind,
        data: Option<PathBuf>,
        subject: Option<u32>,
    ) -> Result<Self> {
        Self::load_with(run, backend, data, subject, true)
    }

    /// Loads `run`'s latest checkpoint without its capture (which need not
    /// exist): for inference and for evaluation on other datasets.
    pub fn load_networks(run: &Path, backend: BackendKind) -> Result<Self> {
        Self::load_with(run, backend, None, None, false)
    }

    fn load_with(
        run: &Path,
        backend: BackendKind,
        data: Option<PathBuf>,
        subject: Option<u32>,
        with_capture: bool,
    ) -> Result<Self> {
        let mut config = RunConfig::read(&run.join("config.json"))?;
        if let Some(d) = data {
            // The other root's own split (its splits.json, else the
            // authors' selection) unless the run named a split file.
            config.data.root = d;
        }
        if let Some(s) = subject {
            config.data.subject = s;
        }
        let device = backend.device()?;
        let hand = hand_setup(&config, &config.losses, &device)?;
        let capture = if with_capture {
            Some(capture(&config)?)
        } else {
            None
        };
        config
            .check_hand_model(&config.hand_model_path(), hand.rig.num_vertices())
            .map_err(|e| anyhow::anyhow!("{}: {e}", run.join("config.json").display()))?;
        let checkpoint = latest_checkpoint(run)?
            .with_context(|| format!("{}: no checkpoint (train first)", run.display()))?;
        let model = config
            .network
            .init(&template_weights(&hand.hand_model), &device);
        let model = load_model(&checkpoint, model)?;
        let identity = model.decoder.identity_correctives();
        Ok(Self {
            config,
            hand,
            capture,
            model,
            identity,
            checkpoint,
            device,
            skinning: backend.kernels(),
        })
    }

    /// Replaces the decoder (e.g. the trained one with correctives removed,
    /// [`dhm_model::nn::HandDecoder::without_correctives`]) and recomputes its
    /// beta-only correctives.
    pub fn set_decoder(&mut self, decoder: HandDecoder) {
        self.model.decoder = decoder;
        self.identity = self.model.decoder.identity_correctives();
    }

    /// Points the run at another subject of its capture root (its split
    /// and cameras), keeping the loaded networks.
    pub fn set_subject(&mut self, subject: u32) -> Result<()> {
        self.config.data.subject = subject;
        self.capture = Some(capture(&self.config)?);
        Ok(())
    }

    /// The run's capture.
    pub(crate) fn capture(&self) -> Result<&Capture> {
        self.capture
            .as_ref()
            .context("the run was loaded without its capture")
    }

    /// Vertex count of the template.
    pub fn num_vertices(&self) -> usize {
        self.hand.rig.num_vertices()
    }

    /// The template's triangles.
    pub fn faces(&self) -> &[[u32; 3]] {
        self.hand.hand_model.faces()
    }

    /// Runs the networks on `[B, 3, H, W]` images; returns per-sample joints
    /// and vertices (mm) as host f64.
    ///
    /// # Shapes
    /// - images: `[B, 3, H, W]`; target: `[B, J, 3]` + `[B, J]` or `None`
    ///   (wrist frame, `G_root = I`).
    pub fn predict(
        &self,
        images: Tensor<4>,
        target: Option<(Tensor<3>, Tensor<2>)>,
    ) -> (MeshRows, MeshRows, Vec<Vec<f64>>) {
        let [b, _, _, _] = images.dims();
        let root = match target {
            Some((joints, valid)) => RootMode::Aligned {
                target_joints: joints,
                joint_weights: Some(valid),
            },
            None => RootMode::Identity,
        };
        let encoder_kernels = self.config.encoder_kernels_on(self.skinning);
        let theta = self.model.encoder.forward_with(images, encoder_kernels).0;
        let pred = self.model.decode(
            &self.hand.rig,
            theta,
            root,
            self.skinning,
            Some(&self.identity),
        );
        let rows = |t: Tensor<3>| -> Vec<Vec<[f64; 3]>> {
            let [_, n, _] = t.dims();
            let v = t.into_data().try_into_vec_as::<f64>().expect("float data");
            v.chunks_exact(3 * n)
                .map(|c| c.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect())
                .collect()
        };
        let theta = pred
            .theta
            .into_data()
            .try_into_vec_as::<f64>()
            .expect("float data");
        let thetas = theta
            .chunks_exact(dhm_skin::NUM_DOF)
            .map(|c| c.to_vec())
            .collect();
        assert_eq!(b, theta.len() / dhm_skin::NUM_DOF);
        (rows(pred.hand.joints), rows(pred.hand.vertices), thetas)
    }
}

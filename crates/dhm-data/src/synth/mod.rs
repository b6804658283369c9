//! The synthetic capture studio: renders a ground-truth hand subject from a
//! ring of cameras into a dataset in exactly the reference layout (see
//! [`crate::layout`]), so the whole pipeline can be run and checked without
//! the real data.
//!
//! What one run writes under `out`:
//! - `annotations/KRT_512`: colour cameras `400001, 400002, ...` on a sphere
//!   around the world origin, looking at it ([`crate::krt::write_krt`]);
//! - per frame `f` (numbered globally across sequences, from 0):
//!   `annotations/keypoints/subject_N/keypoints<f:04>.pts` (the 21 annotated
//!   joints, thumb0 omitted, optional Gaussian annotation noise),
//!   `annotations/depthmaps/subject_N/<f:06>/depthmap<cam>.pkl` (camera z in
//!   mm, 0 = background), `annotations/3D_scans_decimated/subject_N/<f:06>.ply`
//!   (the exact posed ground-truth mesh, world mm) and
//!   `images/subject_N/<sequence>/cam<cam>/image<f:04>.jpg` (Lambert
//!   head-light shading of a flat per-subject skin colour, or with
//!   [`SkinLook::Textured`] of a procedural skin texture seen through a
//!   per-camera gain and colour bias, over a vertical gradient background);
//! - `synth_subject_N.json`: the ground-truth subject ([`SubjectShape`]);
//! - `synth_ground_truth_N.json`: per frame the exact Euler angles, world
//!   transform and noise-free joints ([`GroundTruth`]);
//! - `splits.json`: a [`SplitConfig`] naming the train and test sequences;
//! - with [`SkinLook::Textured`]: `synth_texture_N.png`, the skin's albedo
//!   in the hand model's UV space, and `synth_cameras_N.json`, each
//!   camera's [`CameraResponse`].
//!
//! The subject differs from the template by per-bone length scales, a
//! per-joint skin thickness change along the vertex normals (blended with the
//! skinning weights), a palm width scale, and a pose-dependent bulge on the
//! palm side of flexed joints. In every frame the palm skin is then pushed
//! out of the fingertips' volume (contact deformation: a fingertip dents the
//! palm instead of passing through it; see `ContactModel`).
//!
//! [`synthesize_subjects`] writes several subjects into one root (subject
//! `N + k` drawn with seed `seed + k`, the same cameras and poses), as the
//! authors' data holds several.
//!
//! Everything is deterministic for a seed: every frame draws from its own
//! generator seeded by `(seed, frame)`, and the cameras of a frame are
//! rendered in parallel with rayon without any randomness.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use dhm_model::{HandModel, HandModelError};
use dhm_raster::{
    Albedo, Camera, Faces, Intrinsics, RasterConfig, ShadeConfig, ShadingNormals, UvTexture,
};
use dhm_skin::RigData;
use dhm_skin::joint;
use dhm_skin::reference::{RootF64, pose_hand_f64};

use crate::error::DataError;
use crate::keypoints::{JOINT_COUNT, JointAnnotation, THUMB0, write_keypoints};
use crate::krt::{CameraCalibration, write_krt};
use crate::layout::{DatasetLayout, SplitConfig};
use dhm_raster::DepthMap;

use crate::pickle::{PickleProtocol, write_depth_map};
use crate::ply::{PlyFormat, TriangleMesh, write_ply};

mod cameras;
mod capture;
mod config;
mod contact;
mod poses;
mod rhd;
mod rng;
mod skin_texture;
mod subject;

pub use cameras::*;
pub use capture::*;
pub use config::*;
use contact::*;
pub use poses::*;
pub use rhd::*;
pub use rng::*;
pub use skin_texture::*;
pub use subject::*;

/// The bundled pose asset (`crates/dhm-data/data/poses.json`).
pub const BUNDLED_POSES_JSON: &str = include_str!("../../data/poses.json");

/// Errors of the studio.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// Writing a dataset file failed.
    #[error(transparent)]
    Data(#[from] DataError),
    /// Loading the hand model failed.
    #[error(transparent)]
    Model(#[from] HandModelError),
    /// A camera or the mesh was rejected by the renderer.
    #[error("renderer: {0}")]
    Raster(#[from] dhm_raster::RasterError),
    /// A JSON file could not be parsed or written.
    #[error("{path}: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// Encoding a JPEG failed.
    #[error("{path}: jpeg encoding: {message}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// The configuration is inconsistent (unknown pose name, no cameras, ...).
    #[error("synth config: {field}: {message}")]
    Config {
        /// The offending field.
        field: String,
        /// What is wrong with it.
        message: String,
    },
}

fn config_error(field: impl Into<String>, message: impl Into<String>) -> SynthError {
    SynthError::Config {
        field: field.into(),
        message: message.into(),
    }
}

#[cfg(test)]
mod tests;

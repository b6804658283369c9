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
//!   head-light shading of a flat per-subject skin colour over a vertical
//!   gradient background);
//! - `synth_subject_N.json`: the ground-truth subject ([`SubjectShape`]);
//! - `synth_ground_truth_N.json`: per frame the exact Euler angles, world
//!   transform and noise-free joints ([`GroundTruth`]);
//! - `splits.json`: a [`SplitConfig`] naming the train and test sequences.
//!
//! The subject differs from the template by per-bone length scales, a
//! per-joint skin thickness change along the vertex normals (blended with the
//! skinning weights), a palm width scale, and a pose-dependent bulge on the
//! palm side of flexed joints. In every frame the palm skin is then pushed
//! out of the fingertips' volume (contact deformation: a fingertip dents the
//! palm instead of passing through it; see `ContactModel`).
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
use dhm_raster::{Albedo, Camera, Faces, Intrinsics, RasterConfig, ShadeConfig, ShadingNormals};
use dhm_skin::reference::{RootF64, pose_hand_f64};
use dhm_skin::rig::RigData;
use dhm_skin::skeleton::joint;

use crate::error::DataError;
use crate::keypoints::{JOINT_COUNT, JointAnnotation, THUMB0, write_keypoints};
use crate::krt::{CameraCalibration, write_krt};
use crate::layout::{DatasetLayout, SplitConfig};
use crate::pickle::{DepthMap, PickleProtocol, write_depth_map};
use crate::ply::{PlyFormat, TriangleMesh, write_ply};

/// The bundled pose asset (`crates/dhm-data/data/poses.json`).
pub const BUNDLED_POSES_JSON: &str = include_str!("../data/poses.json");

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

// ---------------------------------------------------------------------------
// Random numbers.

/// SplitMix64: a small, fast, fully deterministic generator.
#[derive(Clone, Debug)]
pub struct SynthRng(dhm_skin::rng::SplitMix64);

impl SynthRng {
    /// A generator for `(seed, stream)`.
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut r = SynthRng(dhm_skin::rng::SplitMix64::new(
            seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03),
        ));
        r.next_u64();
        r
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in `[0, 1)`.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `[-a, a]`.
    pub fn symmetric(&mut self, a: f64) -> f64 {
        (2.0 * self.uniform() - 1.0) * a
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

// ---------------------------------------------------------------------------
// Poses.

/// One named pose of the asset, in degrees (see `data/poses.json`).
///
/// Fingers: `[mcp_flex, pip_flex, dip_flex, abduct]`; thumb:
/// `[cmc_abduct, cmc_flex, mcp_flex, ip_flex]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FingerPose {
    /// Thumb angles.
    pub thumb: [f64; 4],
    /// Index angles.
    pub index: [f64; 4],
    /// Middle angles.
    pub middle: [f64; 4],
    /// Ring angles.
    pub ring: [f64; 4],
    /// Pinky angles.
    pub pinky: [f64; 4],
}

impl FingerPose {
    /// Per-joint Euler angles `[22][3]` (radians, x-y-z as
    /// [`dhm_skin::reference::rotation_from_euler_f64`]).
    pub fn euler(&self) -> [[f64; 3]; JOINT_COUNT] {
        let r = f64::to_radians;
        let mut e = [[0.0; 3]; JOINT_COUNT];
        let t = self.thumb;
        e[joint::THUMB1] = [0.0, r(t[0]), r(t[1])];
        e[joint::THUMB2] = [0.0, 0.0, r(t[2])];
        e[joint::THUMB3] = [0.0, 0.0, r(t[3])];
        for (a, [j1, j2, j3]) in [
            (self.index, [joint::INDEX1, joint::INDEX2, joint::INDEX3]),
            (
                self.middle,
                [joint::MIDDLE1, joint::MIDDLE2, joint::MIDDLE3],
            ),
            (self.ring, [joint::RING1, joint::RING2, joint::RING3]),
            (self.pinky, [joint::PINKY1, joint::PINKY2, joint::PINKY3]),
        ] {
            e[j1] = [0.0, r(a[3]), r(a[0])];
            e[j2] = [0.0, 0.0, r(a[1])];
            e[j3] = [0.0, 0.0, r(a[2])];
        }
        e
    }
}

/// The pose asset: named poses, the training pose names and the test
/// gestures (keyframe name lists).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseLibrary {
    /// What the file is.
    #[serde(default)]
    pub about: String,
    /// Named poses.
    pub poses: BTreeMap<String, FingerPose>,
    /// Names of the training poses.
    pub training_poses: Vec<String>,
    /// Test gestures: name -> keyframe pose names.
    pub test_gestures: BTreeMap<String, Vec<String>>,
}

impl PoseLibrary {
    /// Parses an asset; `path` is only used in errors. Every referenced name
    /// must exist.
    pub fn parse(path: &Path, text: &str) -> Result<Self, SynthError> {
        let lib: PoseLibrary = serde_json::from_str(text).map_err(|e| SynthError::Json {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let names = lib
            .training_poses
            .iter()
            .chain(lib.test_gestures.values().flatten());
        for name in names {
            lib.pose(name)?;
        }
        Ok(lib)
    }

    /// The bundled asset.
    pub fn bundled() -> Result<Self, SynthError> {
        Self::parse(Path::new("data/poses.json"), BUNDLED_POSES_JSON)
    }

    /// A pose by name.
    pub fn pose(&self, name: &str) -> Result<&FingerPose, SynthError> {
        self.poses
            .get(name)
            .ok_or_else(|| config_error("pose", format!("unknown pose name `{name}`")))
    }
}

// ---------------------------------------------------------------------------
// Configuration.

/// How far the subject may differ from the template.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubjectVariationConfig {
    /// Largest relative change of a finger bone length (default 0.15 = +-15%,
    /// the spread of adult hands around a generic template);
    /// metacarpals (children of the wrist) get half.
    pub bone_length: f64,
    /// Largest skin thickness change per joint along the normal (mm).
    pub thickness_mm: f64,
    /// Largest relative change of the palm width (along the wrist's local z).
    pub palm_width: f64,
    /// Palm-side bulge per radian of flexion, drawn in `[0.5, 1] x` this (mm).
    pub bulge_mm_per_rad: f64,
}

impl Default for SubjectVariationConfig {
    fn default() -> Self {
        Self {
            bone_length: 0.15,
            thickness_mm: 2.5,
            palm_width: 0.12,
            bulge_mm_per_rad: 2.0,
        }
    }
}

/// Cameras on a sphere around the world origin.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraRigConfig {
    /// Number of colour cameras.
    pub count: usize,
    /// Sphere radius (mm).
    pub radius_mm: f64,
    /// Focal length (pixels) of every camera.
    pub focal_px: f64,
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Lowest camera elevation above the world x-z plane (degrees).
    pub min_elevation_deg: f64,
    /// Highest camera elevation (degrees; below 90, the world y is "up").
    pub max_elevation_deg: f64,
}

impl Default for CameraRigConfig {
    fn default() -> Self {
        Self {
            count: 12,
            radius_mm: 1000.0,
            focal_px: 1400.0,
            width: 334,
            height: 512,
            min_elevation_deg: -30.0,
            max_elevation_deg: 75.0,
        }
    }
}

/// Random rigid wrist motion drawn independently per frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WristMotionConfig {
    /// Largest rotation angle about a random axis (degrees).
    pub max_rotation_deg: f64,
    /// Largest translation per axis (mm).
    pub max_translation_mm: f64,
}

impl Default for WristMotionConfig {
    fn default() -> Self {
        Self {
            max_rotation_deg: 25.0,
            max_translation_mm: 20.0,
        }
    }
}

/// One sequence: keyframe pose names, interpolated linearly over `frames`
/// frames (the first frame is the first keyframe, the last the last).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SequenceSpec {
    /// Directory name of the sequence.
    pub name: String,
    /// Keyframe pose names (at least one).
    pub keyframes: Vec<String>,
    /// Number of frames (at least one).
    pub frames: usize,
}

impl SequenceSpec {
    /// A sequence through `keyframes` over `frames` frames.
    pub fn new(name: &str, keyframes: &[&str], frames: usize) -> Self {
        Self {
            name: name.to_string(),
            keyframes: keyframes.iter().map(|k| k.to_string()).collect(),
            frames,
        }
    }
}

/// Whether a progress bar is drawn.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum ProgressDisplay {
    /// An indicatif bar on stderr (frames, rate, ETA).
    #[default]
    Bar,
    /// Nothing (tests).
    Hidden,
}

/// Named presets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum SynthPreset {
    /// Small (the embedded `cargo xtask train`): 16 cameras, 60 training
    /// frames through all 11 training poses (each DOF jittered by up to
    /// 12 degrees), 8 test frames (two gestures).
    #[default]
    Default,
    /// Larger: 32 cameras, every training pose as its own sequence (rest to
    /// pose, 6 frames each), every test gesture (12 frames each), 2.8 mm
    /// annotation noise.
    Paper,
}

/// Everything one run needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SynthConfig {
    /// Hand-model directory (reference format).
    pub hand_model_dir: PathBuf,
    /// Subject number `N` of `subject_N`.
    pub subject: u32,
    /// Seed of every random choice.
    pub seed: u64,
    /// Cameras.
    pub cameras: CameraRigConfig,
    /// Subject variation ranges.
    pub variation: SubjectVariationConfig,
    /// Wrist motion.
    pub wrist_motion: WristMotionConfig,
    /// Training sequences.
    pub train_sequences: Vec<SequenceSpec>,
    /// Test sequences.
    pub test_sequences: Vec<SequenceSpec>,
    /// Standard deviation of the Gaussian noise on the written keypoints
    /// (mm per axis); the ground-truth JSON keeps the exact joints.
    pub annotation_noise_mm: f64,
    /// Largest random change of every pose DOF of each training frame
    /// (degrees, uniform in `+-` this): natural variation around the
    /// keyframes, so training covers more than the named poses. Test frames
    /// are never jittered.
    #[serde(default)]
    pub train_pose_jitter_deg: f64,
    /// JPEG quality (1-100).
    pub jpeg_quality: u8,
    /// Progress bar.
    pub progress: ProgressDisplay,
}

impl SynthConfig {
    /// A preset for `subject` and `seed` using the poses of `library`.
    pub fn preset(
        preset: SynthPreset,
        hand_model_dir: PathBuf,
        subject: u32,
        seed: u64,
        library: &PoseLibrary,
    ) -> Self {
        let seq = |name: &str, keys: &[&str], frames| SequenceSpec {
            name: name.to_string(),
            keyframes: keys.iter().map(|s| s.to_string()).collect(),
            frames,
        };
        let gesture = |name: &str, frames| SequenceSpec {
            name: name.to_string(),
            keyframes: library.test_gestures.get(name).cloned().unwrap_or_default(),
            frames,
        };
        let base = SynthConfig {
            hand_model_dir,
            subject,
            seed,
            cameras: CameraRigConfig::default(),
            variation: SubjectVariationConfig::default(),
            wrist_motion: WristMotionConfig::default(),
            train_sequences: Vec::new(),
            test_sequences: Vec::new(),
            annotation_noise_mm: 0.0,
            train_pose_jitter_deg: 0.0,
            jpeg_quality: 90,
            progress: ProgressDisplay::Bar,
        };
        match preset {
            SynthPreset::Default => SynthConfig {
                cameras: CameraRigConfig {
                    count: 16,
                    ..CameraRigConfig::default()
                },
                // Every training pose, chained so the in-between frames
                // cover the transitions.
                train_sequences: vec![
                    seq(
                        "train_fist",
                        &["neutral_relaxed", "fist", "thumb_up", "aokay"],
                        20,
                    ),
                    seq(
                        "train_signs",
                        &["rocker", "pinkytip", "index_point", "peace"],
                        20,
                    ),
                    seq(
                        "train_count",
                        &["three", "four", "five_spread", "neutral_relaxed"],
                        20,
                    ),
                ],
                test_sequences: vec![gesture("five_count", 4), gesture("finger_wave", 4)],
                train_pose_jitter_deg: 12.0,
                ..base
            },
            SynthPreset::Paper => SynthConfig {
                cameras: CameraRigConfig {
                    count: 32,
                    ..CameraRigConfig::default()
                },
                train_sequences: library
                    .training_poses
                    .iter()
                    .map(|p| seq(p, &["neutral_relaxed", p], 6))
                    .collect(),
                test_sequences: library
                    .test_gestures
                    .keys()
                    .map(|g| gesture(g, 12))
                    .collect(),
                annotation_noise_mm: 2.8,
                train_pose_jitter_deg: 12.0,
                ..base
            },
        }
    }

    /// A small capture for tests and quick experiments: the bundled
    /// low-resolution hand, `cameras` cameras of 167 x 256 pixels (focal
    /// 700 px), the given sequences, no annotation noise, no pose jitter, no
    /// progress bar.
    pub fn small(
        subject: u32,
        seed: u64,
        cameras: usize,
        train_sequences: Vec<SequenceSpec>,
        test_sequences: Vec<SequenceSpec>,
    ) -> Self {
        let library = PoseLibrary::bundled().expect("the bundled pose asset parses");
        SynthConfig {
            cameras: CameraRigConfig {
                count: cameras,
                focal_px: 700.0,
                width: 167,
                height: 256,
                ..CameraRigConfig::default()
            },
            train_sequences,
            test_sequences,
            annotation_noise_mm: 0.0,
            train_pose_jitter_deg: 0.0,
            progress: ProgressDisplay::Hidden,
            ..SynthConfig::preset(
                SynthPreset::Default,
                dhm_model::bundled_low_res_hand_model_dir(),
                subject,
                seed,
                &library,
            )
        }
    }

    fn validate(&self, library: &PoseLibrary) -> Result<(), SynthError> {
        if self.cameras.count == 0 || self.cameras.count > 99_999 {
            return Err(config_error("cameras.count", "must be in 1..=99999"));
        }
        if self.cameras.width == 0 || self.cameras.height == 0 {
            return Err(config_error("cameras.width/height", "must be positive"));
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err(config_error("jpeg_quality", "must be in 1..=100"));
        }
        if !(self.annotation_noise_mm >= 0.0 && self.annotation_noise_mm.is_finite()) {
            return Err(config_error("annotation_noise_mm", "must be >= 0"));
        }
        let mut names = std::collections::BTreeSet::new();
        for s in self.train_sequences.iter().chain(&self.test_sequences) {
            if s.name.is_empty() || s.name.contains(['/', '\\']) {
                return Err(config_error(
                    "sequence.name",
                    format!("bad name `{}`", s.name),
                ));
            }
            if !names.insert(s.name.as_str()) {
                return Err(config_error("sequence.name", format!("`{}` twice", s.name)));
            }
            if s.keyframes.is_empty() || s.frames == 0 {
                return Err(config_error(
                    format!("sequence {}", s.name),
                    "needs at least one keyframe and one frame",
                ));
            }
            for k in &s.keyframes {
                library.pose(k)?;
            }
        }
        if names.is_empty() {
            return Err(config_error("sequences", "no sequence to render"));
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------
// The ground-truth subject.

/// The drawn subject, saved as `synth_subject_N.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubjectShape {
    /// Scale of the bone ending at each joint (its rest offset from its
    /// parent), 1 for the root. `[22]`
    pub bone_length_scale: Vec<f64>,
    /// Skin thickness change (mm, along the rest vertex normal) per joint,
    /// blended over the vertices with the skinning weights. `[22]`
    pub thickness_mm: Vec<f64>,
    /// Scale of the palm width along the wrist's local z (the thumb side),
    /// applied to the wrist-weighted vertices about their weighted centroid
    /// and to the lateral rest offsets of the wrist's children.
    pub palm_width_scale: f64,
    /// Palm-side bulge (mm per radian of flexion about local z): a vertex
    /// moves along its normal by `b * angle_j * 4 w (1 - w) * max(0, n . y_j)`
    /// for each flexed joint `j`, `w` its skinning weight of `j`, `y_j` the
    /// joint's volar axis.
    pub bulge_mm_per_rad: f64,
    /// Skin colour (RGB8) of the renders.
    pub skin_rgb: [u8; 3],
    /// Background gradient colours (top, bottom; RGB8).
    pub background_rgb: [[u8; 3]; 2],
    /// The resulting skeleton corrective `dS` `[22][3]` (mm, parent frame)
    /// that [`pose_hand_f64`] takes.
    pub skeleton_corrective: Vec<[f64; 3]>,
    /// Whether contact deformation is modelled (the palm skin pushed out of
    /// the fingertips; always on in this studio, recorded so that a reader
    /// of the file knows what the scans contain).
    pub contact_deformation: bool,
}

impl SubjectShape {
    /// Draws a subject.
    pub fn sample(rig: &RigData, variation: &SubjectVariationConfig, rng: &mut SynthRng) -> Self {
        let nj = rig.parents.len();
        let bone_length_scale: Vec<f64> = (0..nj)
            .map(|j| match rig.parents[j] {
                None => 1.0,
                Some(p) if rig.parents[p].is_none() => {
                    1.0 + rng.symmetric(0.5 * variation.bone_length)
                }
                Some(_) => 1.0 + rng.symmetric(variation.bone_length),
            })
            .collect();
        let thickness_mm = (0..nj)
            .map(|_| rng.symmetric(variation.thickness_mm))
            .collect();
        let palm_width_scale = 1.0 + rng.symmetric(variation.palm_width);
        let bulge_mm_per_rad = variation.bulge_mm_per_rad * (0.5 + 0.5 * rng.uniform());
        let jitter =
            |rng: &mut SynthRng, c: f64, a: f64| (c + rng.symmetric(a)).clamp(0.0, 255.0) as u8;
        let skin_rgb = [
            jitter(rng, 215.0, 30.0),
            jitter(rng, 165.0, 30.0),
            jitter(rng, 140.0, 30.0),
        ];
        let grey_top = rng.uniform() * 80.0 + 40.0;
        let grey_bottom = rng.uniform() * 60.0 + 10.0;
        let background_rgb = [
            [grey_top as u8, grey_top as u8, (grey_top + 20.0) as u8],
            [grey_bottom as u8; 3],
        ];
        let mut skeleton_corrective = vec![[0.0; 3]; nj];
        for j in 0..nj {
            let Some(p) = rig.parents[j] else { continue };
            let t = [
                rig.local_pose[j][0][3],
                rig.local_pose[j][1][3],
                rig.local_pose[j][2][3],
            ];
            for i in 0..3 {
                skeleton_corrective[j][i] = (bone_length_scale[j] - 1.0) * t[i];
            }
            if rig.parents[p].is_none() {
                // Lateral offset in the wrist frame: local z.
                skeleton_corrective[j][2] += (palm_width_scale - 1.0) * t[2] * bone_length_scale[j];
            }
        }
        SubjectShape {
            bone_length_scale,
            thickness_mm,
            palm_width_scale,
            bulge_mm_per_rad,
            skin_rgb,
            background_rgb,
            skeleton_corrective,
            contact_deformation: true,
        }
    }
}

/// Rest-space quantities of the subject shared by every frame.
struct SubjectRest {
    /// Pose-independent vertex offsets (thickness + palm width). `[V][3]`
    static_offset: Vec<[f64; 3]>,
    /// Rest vertex normals. `[V][3]`
    normals: Vec<[f64; 3]>,
    /// `max(0, n_v . y_j)` row-major `[V * J]`.
    volar: Vec<f64>,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalized(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    if n > 0.0 { a.map(|x| x / n) } else { a }
}

/// Area-weighted vertex normals of a counter-clockwise mesh.
fn vertex_normals(verts: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<[f64; 3]> {
    let mut n = vec![[0.0; 3]; verts.len()];
    for f in faces {
        let [a, b, c] = f.map(|i| verts[i as usize]);
        let fn_ = cross(sub(b, a), sub(c, a));
        for &i in f {
            for k in 0..3 {
                n[i as usize][k] += fn_[k];
            }
        }
    }
    n.into_iter().map(normalized).collect()
}

fn column(m: &[[f64; 4]; 4], c: usize) -> [f64; 3] {
    [m[0][c], m[1][c], m[2][c]]
}

impl SubjectRest {
    fn new(rig: &RigData, faces: &[[u32; 3]], shape: &SubjectShape) -> Self {
        let nj = rig.parents.len();
        let nv = rig.template_vertices.len();
        let normals = vertex_normals(&rig.template_vertices, faces);
        let root = rig.parents.iter().position(Option::is_none).unwrap_or(0);
        let lateral = normalized(column(&rig.global_pose[root], 2));
        // Wrist-weighted centroid.
        let (mut centre, mut wsum) = ([0.0; 3], 0.0);
        for (v, x) in rig.template_vertices.iter().enumerate() {
            let w = rig.skinning_weights[v * nj + root];
            wsum += w;
            for k in 0..3 {
                centre[k] += w * x[k];
            }
        }
        if wsum > 0.0 {
            centre = centre.map(|c| c / wsum);
        }
        let mut static_offset = vec![[0.0; 3]; nv];
        let mut volar = vec![0.0; nv * nj];
        let volar_axes: Vec<[f64; 3]> = rig
            .global_pose
            .iter()
            .map(|g| normalized(column(g, 1)))
            .collect();
        for v in 0..nv {
            let weights = &rig.skinning_weights[v * nj..(v + 1) * nj];
            let thick: f64 = weights
                .iter()
                .zip(&shape.thickness_mm)
                .map(|(w, t)| w * t)
                .sum();
            let palm = weights[root]
                * (shape.palm_width_scale - 1.0)
                * dot(sub(rig.template_vertices[v], centre), lateral);
            for k in 0..3 {
                static_offset[v][k] = thick * normals[v][k] + palm * lateral[k];
            }
            for j in 0..nj {
                volar[v * nj + j] = dot(normals[v], volar_axes[j]).max(0.0);
            }
        }
        SubjectRest {
            static_offset,
            normals,
            volar,
        }
    }

    /// Static offsets plus the pose-dependent bulge for `euler`.
    fn offsets(&self, rig: &RigData, shape: &SubjectShape, euler: &[[f64; 3]]) -> Vec<[f64; 3]> {
        let nj = rig.parents.len();
        let flex: Vec<f64> = euler.iter().map(|e| e[2].max(0.0)).collect();
        (0..self.static_offset.len())
            .map(|v| {
                let mut b = 0.0;
                for j in 0..nj {
                    if flex[j] > 0.0 {
                        let w = rig.skinning_weights[v * nj + j];
                        b += flex[j] * 4.0 * w * (1.0 - w) * self.volar[v * nj + j];
                    }
                }
                b *= shape.bulge_mm_per_rad;
                let mut o = self.static_offset[v];
                for k in 0..3 {
                    o[k] += b * self.normals[v][k];
                }
                o
            })
            .collect()
    }
}

// ---------------------------------------------------------------------------
// Cameras.

/// The distal bones (distal joint, fingertip) of the four fingers whose tips
/// can press into the palm.
const DISTAL_BONES: [(usize, usize); 4] = [
    (joint::INDEX3, joint::INDEX_NULL),
    (joint::MIDDLE3, joint::MIDDLE_NULL),
    (joint::RING3, joint::RING_NULL),
    (joint::PINKY3, joint::PINKY_NULL),
];

/// Spheres per distal bone, at `0, 0.1, ..., 0.9` along it (as the
/// penetration loss places them).
const CONTACT_SPHERES: usize = 10;

/// Contact deformation of the ground-truth subject: the palm skin (vertices
/// whose dominant joint is the wrist or thumb1, the penetration loss's skin)
/// is pushed out of the fingertip volume, modelled as spheres along each
/// distal bone with the radius of the subject's rest-pose finger there.
/// A palm vertex inside a sphere moves radially onto its surface, so the
/// "scan" shows the palm dented by the fingertip and no interpenetration.
#[derive(Clone, Debug)]
struct ContactModel {
    palm: Vec<usize>,
    radii: Vec<[f64; CONTACT_SPHERES]>,
}

fn lerp3(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    std::array::from_fn(|k| a[k] + t * (b[k] - a[k]))
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = sub(a, b);
    dot(d, d).sqrt()
}

impl ContactModel {
    /// Radii from the subject's rest pose (`rest_verts`, `rest_joints`).
    fn new(rest_verts: &[[f64; 3]], rest_joints: &[[f64; 3]], segmentation: &[usize]) -> Self {
        let palm = (0..rest_verts.len())
            .filter(|&v| segmentation[v] == joint::WRIST || segmentation[v] == joint::THUMB1)
            .collect();
        let radii = DISTAL_BONES
            .iter()
            .map(|&(a, b)| {
                std::array::from_fn(|k| {
                    let c = lerp3(
                        rest_joints[a],
                        rest_joints[b],
                        k as f64 / CONTACT_SPHERES as f64,
                    );
                    rest_verts
                        .iter()
                        .map(|&p| distance(p, c))
                        .fold(f64::INFINITY, f64::min)
                })
            })
            .collect();
        Self { palm, radii }
    }

    /// Pushes the palm vertices of a posed mesh out of every fingertip
    /// sphere (two passes, as leaving one sphere can enter a neighbour);
    /// returns how many vertices moved.
    fn apply(&self, verts: &mut [[f64; 3]], joints: &[[f64; 3]]) -> usize {
        let mut moved = std::collections::BTreeSet::new();
        for _ in 0..2 {
            for &v in &self.palm {
                for (bone, &(a, b)) in DISTAL_BONES.iter().enumerate() {
                    for k in 0..CONTACT_SPHERES {
                        let c = lerp3(joints[a], joints[b], k as f64 / CONTACT_SPHERES as f64);
                        let r = self.radii[bone][k];
                        let d = distance(verts[v], c);
                        if d < r && d > 1e-9 {
                            let dir = sub(verts[v], c);
                            verts[v] = std::array::from_fn(|i| c[i] + dir[i] * r / d);
                            moved.insert(v);
                        }
                    }
                }
            }
        }
        moved.len()
    }

    /// The deepest remaining penetration of a palm vertex into a sphere
    /// (mm; <= 0 when none).
    #[cfg(test)]
    fn max_penetration(&self, verts: &[[f64; 3]], joints: &[[f64; 3]]) -> f64 {
        let mut worst = f64::NEG_INFINITY;
        for &v in &self.palm {
            for (bone, &(a, b)) in DISTAL_BONES.iter().enumerate() {
                for k in 0..CONTACT_SPHERES {
                    let c = lerp3(joints[a], joints[b], k as f64 / CONTACT_SPHERES as f64);
                    worst = worst.max(self.radii[bone][k] - distance(verts[v], c));
                }
            }
        }
        worst
    }
}

/// The colour cameras of a rig: a Fibonacci spiral over the elevation band,
/// every camera looking at the world origin with world +y up on screen.
pub fn camera_rig(config: &CameraRigConfig) -> Result<Vec<CameraCalibration>, SynthError> {
    let n = config.count;
    let (lo, hi) = (
        config.min_elevation_deg.to_radians().sin(),
        config.max_elevation_deg.to_radians().sin(),
    );
    if !(lo < hi && hi < 1.0 && lo > -1.0) {
        return Err(config_error(
            "cameras.elevation",
            "need -90 < min < max < 90",
        ));
    }
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let y = lo + (hi - lo) * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - y * y).sqrt();
            let phi = golden * i as f64;
            let dir = [r * phi.cos(), y, r * phi.sin()];
            let campos = dir.map(|d| d * config.radius_mm);
            let intr = Intrinsics {
                fx: config.focal_px,
                fy: config.focal_px,
                cx: (config.width as f64 - 1.0) / 2.0,
                cy: (config.height as f64 - 1.0) / 2.0,
            };
            let cam = Camera::look_at(
                intr,
                campos,
                [0.0; 3],
                [0.0, 1.0, 0.0],
                config.width,
                config.height,
            )?;
            Ok(CameraCalibration {
                name: format!("{}", 400_001 + i),
                fx: intr.fx,
                fy: intr.fy,
                cx: intr.cx,
                cy: intr.cy,
                rotation: cam.rotation,
                position: cam.campos,
                width: config.width,
                height: config.height,
            })
        })
        .collect()
}

/// A dataset calibration as a renderer camera (full image, no crop).
pub fn camera_from_calibration(c: &CameraCalibration) -> Camera {
    Camera {
        intrinsics: Intrinsics {
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
        },
        rotation: c.rotation,
        campos: c.position,
        image_affine: None,
        width: c.width,
        height: c.height,
    }
}

// ---------------------------------------------------------------------------
// Frames and ground truth.

/// The exact ground truth of one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// Global frame number.
    pub frame: u32,
    /// Sequence name.
    pub sequence: String,
    /// Whether the sequence is a test sequence.
    pub test: bool,
    /// Keyframe interpolation: `(from, to, t)`: `euler = (1-t) from + t to`.
    pub keyframes: (String, String, f64),
    /// Euler angles `[22][3]` (radians) given to [`pose_hand_f64`] with
    /// [`RootF64::Rest`] and the subject's skeleton corrective.
    pub euler: Vec<[f64; 3]>,
    /// `world_from_model` rotation `R` (row-major):
    /// `x_world = R (x_model - model_centre) + translation`.
    pub world_rotation: [[f64; 3]; 3],
    /// World translation (mm).
    pub world_translation: [f64; 3],
    /// Noise-free world joints `[22][3]` (mm).
    pub joints_world: Vec<[f64; 3]>,
    /// Palm vertices moved by the contact deformation (fingertips pressing
    /// into the palm).
    #[serde(default)]
    pub contact_vertices: usize,
}

/// `synth_ground_truth_N.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Subject number.
    pub subject: u32,
    /// Seed.
    pub seed: u64,
    /// The model-space point mapped near the world origin (template vertex
    /// mean, mm).
    pub model_centre: [f64; 3],
    /// Standard deviation of the keypoint file noise (mm).
    pub annotation_noise_mm: f64,
    /// Every frame.
    pub frames: Vec<FrameTruth>,
}

/// What a run wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthSummary {
    /// Number of frames.
    pub frames: usize,
    /// Camera names.
    pub cameras: Vec<String>,
    /// Number of images (= depth maps).
    pub images: usize,
    /// Split written to `splits.json`.
    pub split: SplitConfig,
}

/// Path of `synth_subject_N.json`.
pub fn subject_path(out: &Path, subject: u32) -> PathBuf {
    out.join(format!("synth_subject_{subject}.json"))
}

/// Path of `synth_ground_truth_N.json`.
pub fn ground_truth_path(out: &Path, subject: u32) -> PathBuf {
    out.join(format!("synth_ground_truth_{subject}.json"))
}

/// Path of `splits.json`.
pub fn splits_path(out: &Path) -> PathBuf {
    out.join("splits.json")
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), SynthError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| SynthError::Json {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    dhm_model::atomic::write_atomic(path, text.as_bytes())
        .map_err(|e| SynthError::Data(DataError::io(path, e)))
}

/// Rotation matrix of `angle` about unit `axis` (Rodrigues).
fn axis_angle(axis: [f64; 3], angle: f64) -> [[f64; 3]; 3] {
    let [x, y, z] = axis;
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

struct PlannedFrame {
    frame: u32,
    sequence: String,
    test: bool,
    from: String,
    to: String,
    t: f64,
}

fn plan_frames(config: &SynthConfig) -> Vec<PlannedFrame> {
    let mut out = Vec::new();
    let seqs = config
        .train_sequences
        .iter()
        .map(|s| (s, false))
        .chain(config.test_sequences.iter().map(|s| (s, true)));
    for (s, test) in seqs {
        let k = s.keyframes.len();
        for f in 0..s.frames {
            let pos = if s.frames == 1 || k == 1 {
                0.0
            } else {
                f as f64 * (k - 1) as f64 / (s.frames - 1) as f64
            };
            let i = (pos.floor() as usize).min(k - 1);
            let j = (i + 1).min(k - 1);
            out.push(PlannedFrame {
                frame: out.len() as u32,
                sequence: s.name.clone(),
                test,
                from: s.keyframes[i].clone(),
                to: s.keyframes[j].clone(),
                t: if i == j { 0.0 } else { pos - i as f64 },
            });
        }
    }
    out
}

fn gradient_background(w: u32, h: u32, colours: [[u8; 3]; 2]) -> image::RgbImage {
    image::RgbImage::from_fn(w, h, |_, y| {
        let t = y as f64 / (h.max(2) - 1) as f64;
        image::Rgb(std::array::from_fn(|k| {
            ((1.0 - t) * colours[0][k] as f64 + t * colours[1][k] as f64).round() as u8
        }))
    })
}

/// Runs the studio: writes the whole dataset under `out` (see the module
/// docs) and returns what it wrote. The pose names come from `library`.
pub fn synthesize(
    config: &SynthConfig,
    library: &PoseLibrary,
    out: &Path,
) -> Result<SynthSummary, SynthError> {
    config.validate(library)?;
    let model = HandModel::load(&config.hand_model_dir)?;
    let rig = model.rig_data();
    let faces_idx = model.faces().to_vec();
    let nv = rig.template_vertices.len();
    let faces = Faces::new(faces_idx.clone(), nv)?;
    let layout = DatasetLayout::new(out);
    let subject = config.subject;

    let mut subject_rng = SynthRng::new(config.seed, u64::MAX);
    let shape = SubjectShape::sample(rig, &config.variation, &mut subject_rng);
    let rest = SubjectRest::new(rig, &faces_idx, &shape);
    let zero_pose = vec![[0.0; 3]; JOINT_COUNT];
    let rest_posed = pose_hand_f64(
        rig,
        &zero_pose,
        &shape.skeleton_corrective,
        Some(&rest.offsets(rig, &shape, &zero_pose)),
        &RootF64::Rest,
    );
    let contact = ContactModel::new(
        &rest_posed.vertices,
        &rest_posed.joints,
        model.segmentation(),
    );
    write_json(&subject_path(out, subject), &shape)?;

    let calibrations = camera_rig(&config.cameras)?;
    write_krt(&layout.krt_path(), &calibrations)?;
    let cameras: Vec<Camera> = calibrations.iter().map(camera_from_calibration).collect();
    let background = gradient_background(
        config.cameras.width,
        config.cameras.height,
        shape.background_rgb,
    );
    let shade_config = ShadeConfig {
        albedo: Albedo::Flat(shape.skin_rgb),
        ambient: 0.25,
        normals: ShadingNormals::Smooth,
    };
    let raster_config = RasterConfig::default();

    let mut centre = [0.0; 3];
    for x in &rig.template_vertices {
        for k in 0..3 {
            centre[k] += x[k] / nv as f64;
        }
    }

    let split = SplitConfig {
        train_sequences: config
            .train_sequences
            .iter()
            .map(|s| s.name.clone())
            .collect(),
        test_sequences: config
            .test_sequences
            .iter()
            .map(|s| s.name.clone())
            .collect(),
    };
    write_json(&splits_path(out), &split)?;

    let plan = plan_frames(config);
    let bar = match config.progress {
        ProgressDisplay::Bar => ProgressBar::new(plan.len() as u64),
        ProgressDisplay::Hidden => ProgressBar::hidden(),
    };
    if let Ok(style) =
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames  {per_sec}  ETA {eta}  {msg}")
    {
        bar.set_style(style);
    }

    let mut truths = Vec::with_capacity(plan.len());
    for pf in &plan {
        bar.set_message(pf.sequence.clone());
        let mut rng = SynthRng::new(config.seed, pf.frame as u64);
        let e0 = library.pose(&pf.from)?.euler();
        let e1 = library.pose(&pf.to)?.euler();
        let mut euler: Vec<[f64; 3]> = (0..JOINT_COUNT)
            .map(|j| std::array::from_fn(|k| (1.0 - pf.t) * e0[j][k] + pf.t * e1[j][k]))
            .collect();
        if !pf.test && config.train_pose_jitter_deg > 0.0 {
            // Its own stream, so the wrist motion and noise draws stay put.
            let mut jitter = SynthRng::new(config.seed, 0x6a17_0000 + pf.frame as u64);
            for (j, a) in dhm_skin::skeleton::dof_entries() {
                euler[j][a] += jitter.symmetric(config.train_pose_jitter_deg).to_radians();
            }
        }
        let offsets = rest.offsets(rig, &shape, &euler);
        let mut posed = pose_hand_f64(
            rig,
            &euler,
            &shape.skeleton_corrective,
            Some(&offsets),
            &RootF64::Rest,
        );
        let contact_vertices = contact.apply(&mut posed.vertices, &posed.joints);
        let axis = normalized([rng.normal(), rng.normal(), rng.normal()]);
        let angle = rng
            .symmetric(config.wrist_motion.max_rotation_deg)
            .to_radians();
        let world_rotation = axis_angle(axis, angle);
        let world_translation: [f64; 3] =
            std::array::from_fn(|_| rng.symmetric(config.wrist_motion.max_translation_mm));
        let to_world = |p: [f64; 3]| {
            let r = mat_vec(&world_rotation, sub(p, centre));
            [
                r[0] + world_translation[0],
                r[1] + world_translation[1],
                r[2] + world_translation[2],
            ]
        };
        let verts_world: Vec<[f64; 3]> = posed.vertices.iter().map(|&p| to_world(p)).collect();
        let joints_world: Vec<[f64; 3]> = posed.joints.iter().map(|&p| to_world(p)).collect();

        // Keypoints (noisy if configured), thumb0 never annotated.
        let mut annotation = JointAnnotation {
            joints: [[0.0; 3]; JOINT_COUNT],
            valid: [true; JOINT_COUNT],
        };
        annotation.valid[THUMB0] = false;
        for j in 0..JOINT_COUNT {
            let noise: [f64; 3] =
                std::array::from_fn(|_| config.annotation_noise_mm * rng.normal());
            if j != THUMB0 {
                annotation.joints[j] = std::array::from_fn(|k| joints_world[j][k] + noise[k]);
            }
        }
        write_keypoints(&layout.keypoints_path(subject, pf.frame), &annotation)?;
        write_ply(
            &layout.scan_path(subject, pf.frame),
            &TriangleMesh {
                positions: verts_world.clone(),
                triangles: faces_idx.clone(),
            },
            PlyFormat::BinaryLittleEndian,
        )?;

        let verts_f32: Vec<[f32; 3]> = verts_world.iter().map(|p| p.map(|x| x as f32)).collect();
        cameras.par_iter().zip(&calibrations).try_for_each(
            |(cam, calib)| -> Result<(), SynthError> {
                let frags = dhm_raster::rasterize(&verts_f32, &faces, cam, &raster_config);
                let img = dhm_raster::shade(
                    &verts_f32,
                    &faces,
                    cam,
                    &frags,
                    &shade_config,
                    Some(&background),
                )?;
                let depth = DepthMap {
                    width: frags.width as usize,
                    height: frags.height as usize,
                    depth_mm: frags.depth,
                };
                write_depth_map(
                    &layout.depth_path(subject, pf.frame, &calib.name),
                    &depth,
                    PickleProtocol::V2,
                )?;
                let path = layout.image_path(subject, &pf.sequence, &calib.name, pf.frame);
                let mut jpeg = Vec::new();
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, config.jpeg_quality)
                    .encode_image(&img)
                    .map_err(|e| SynthError::Image {
                        path: path.clone(),
                        message: e.to_string(),
                    })?;
                dhm_model::atomic::write_atomic(&path, &jpeg)
                    .map_err(|e| SynthError::Data(DataError::io(&path, e)))?;
                Ok(())
            },
        )?;

        truths.push(FrameTruth {
            frame: pf.frame,
            sequence: pf.sequence.clone(),
            test: pf.test,
            keyframes: (pf.from.clone(), pf.to.clone(), pf.t),
            euler,
            world_rotation,
            world_translation,
            joints_world,
            contact_vertices,
        });
        bar.inc(1);
    }
    bar.finish_and_clear();

    write_json(
        &ground_truth_path(out, subject),
        &GroundTruth {
            subject,
            seed: config.seed,
            model_centre: centre,
            annotation_noise_mm: config.annotation_noise_mm,
            frames: truths,
        },
    )?;
    Ok(SynthSummary {
        frames: plan.len(),
        cameras: calibrations.iter().map(|c| c.name.clone()).collect(),
        images: plan.len() * calibrations.len(),
        split,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundled_poses_parse_and_cover_the_paper_names() {
        let lib = PoseLibrary::bundled().unwrap();
        // The supplement: 40 pre-defined training poses, 14 test gestures.
        assert_eq!(lib.training_poses.len(), 40);
        assert_eq!(lib.test_gestures.len(), 14);
        for name in ["good_luck", "star_trek", "middle_finger", "neutral_rigid"] {
            assert!(lib.training_poses.iter().any(|p| p == name), "{name}");
        }
        for g in ["five_countdown", "snap_all", "cash_money", "finger_walk"] {
            assert!(lib.test_gestures.contains_key(g), "{g}");
        }
        let train: std::collections::BTreeSet<_> = lib.training_poses.iter().collect();
        assert_eq!(train.len(), 40, "no duplicate training poses");
        // A fist flexes every finger's mcp by 85 degrees about local z.
        let e = lib.pose("fist").unwrap().euler();
        for j in [joint::INDEX1, joint::MIDDLE1, joint::RING1, joint::PINKY1] {
            assert!((e[j][2] - 85f64.to_radians()).abs() < 1e-12);
        }
        assert_eq!(e[joint::WRIST], [0.0; 3]);
    }

    #[test]
    fn unknown_pose_name_is_an_error() {
        let text = r#"{"poses": {}, "training_poses": ["nope"], "test_gestures": {}}"#;
        let err = PoseLibrary::parse(Path::new("p.json"), text).unwrap_err();
        assert!(err.to_string().contains("nope"), "{err}");
    }

    #[test]
    fn plan_interpolates_keyframes_and_numbers_globally() {
        let lib = PoseLibrary::bundled().unwrap();
        let c = SynthConfig::preset(SynthPreset::Default, PathBuf::new(), 1, 0, &lib);
        let plan = plan_frames(&c);
        assert_eq!(plan.len(), 68);
        for (i, p) in plan.iter().enumerate() {
            assert_eq!(p.frame as usize, i);
        }
        // train_fist: 20 frames over 4 keyframes (19 steps of 3/19): frame 0
        // is the first keyframe, frame 19 the last, frame 1 3/19 of the way
        // from the first to the second.
        assert_eq!((plan[0].from.as_str(), plan[0].t), ("neutral_relaxed", 0.0));
        assert_eq!((plan[19].from.as_str(), plan[19].t), ("aokay", 0.0));
        assert_eq!(plan[1].to, "fist");
        assert!((plan[1].t - 3.0 / 19.0).abs() < 1e-12);
        assert!(plan[..60].iter().all(|p| !p.test));
        assert!(plan[60..].iter().all(|p| p.test));
    }

    #[test]
    fn camera_rig_looks_at_origin() {
        let cams = camera_rig(&CameraRigConfig::default()).unwrap();
        assert_eq!(cams.len(), 12);
        assert_eq!(cams[0].name, "400001");
        for c in &cams {
            let p = c.project([0.0; 3]).unwrap();
            // The origin lands on the principal point (tolerance 1e-9 px) at
            // the sphere radius (1e-9 mm).
            assert!((p[0] - c.cx).abs() < 1e-9 && (p[1] - c.cy).abs() < 1e-9);
            assert!((p[2] - 1000.0).abs() < 1e-9);
        }
    }

    fn low_res() -> HandModel {
        HandModel::load(&dhm_model::bundled_low_res_hand_model_dir()).unwrap()
    }

    #[test]
    fn zero_variation_subject_is_the_template() {
        let model = low_res();
        let rig = model.rig_data();
        let none = SubjectVariationConfig {
            bone_length: 0.0,
            thickness_mm: 0.0,
            palm_width: 0.0,
            bulge_mm_per_rad: 0.0,
        };
        let shape = SubjectShape::sample(rig, &none, &mut SynthRng::new(1, 2));
        assert!(
            shape
                .skeleton_corrective
                .iter()
                .flatten()
                .all(|&x| x == 0.0)
        );
        let rest = SubjectRest::new(rig, model.faces(), &shape);
        let fist = PoseLibrary::bundled()
            .unwrap()
            .pose("fist")
            .unwrap()
            .euler();
        let off = rest.offsets(rig, &shape, &fist);
        assert!(off.iter().flatten().all(|&x| x == 0.0));
    }

    #[test]
    fn bone_scales_change_rest_bone_lengths_exactly() {
        let model = low_res();
        let rig = model.rig_data();
        let var = SubjectVariationConfig {
            palm_width: 0.0,
            ..SubjectVariationConfig::default()
        };
        let shape = SubjectShape::sample(rig, &var, &mut SynthRng::new(3, 4));
        let zero = vec![[0.0; 3]; JOINT_COUNT];
        let template = pose_hand_f64(rig, &zero, &zero, None, &RootF64::Rest);
        let subject = pose_hand_f64(rig, &zero, &shape.skeleton_corrective, None, &RootF64::Rest);
        let len = |p: &[[f64; 3]], a: usize, b: usize| dot(sub(p[a], p[b]), sub(p[a], p[b])).sqrt();
        for j in 0..JOINT_COUNT {
            let Some(p) = rig.parents[j] else { continue };
            let (l0, l1) = (len(&template.joints, j, p), len(&subject.joints, j, p));
            // Tolerance 1e-9 mm on lengths of ~10-90 mm.
            assert!(
                (l1 - shape.bone_length_scale[j] * l0).abs() < 1e-9,
                "joint {j}: {l0} -> {l1}"
            );
        }
        assert!(
            shape
                .bone_length_scale
                .iter()
                .any(|s| (s - 1.0).abs() > 0.01)
        );
    }

    #[test]
    fn bulge_is_zero_unflexed_and_pushes_out_along_normals_when_flexed() {
        let model = low_res();
        let rig = model.rig_data();
        let shape = SubjectShape::sample(
            rig,
            &SubjectVariationConfig::default(),
            &mut SynthRng::new(5, 6),
        );
        let rest = SubjectRest::new(rig, model.faces(), &shape);
        let zero = [[0.0; 3]; JOINT_COUNT];
        assert_eq!(rest.offsets(rig, &shape, &zero), rest.static_offset);
        let fist = PoseLibrary::bundled()
            .unwrap()
            .pose("fist")
            .unwrap()
            .euler();
        let flexed = rest.offsets(rig, &shape, &fist);
        let mut largest: f64 = 0.0;
        for v in 0..flexed.len() {
            let d = sub(flexed[v], rest.static_offset[v]);
            let along = dot(d, rest.normals[v]);
            // Outward only, and parallel to the normal (1e-12 mm).
            assert!(along >= -1e-12);
            let perp = sub(d, rest.normals[v].map(|n| n * along));
            assert!(dot(perp, perp).sqrt() < 1e-12);
            largest = largest.max(along);
        }
        // Up to b * 1.75 rad * 1 (w = 1/2, normal on the volar axis): > 0.1 mm
        // somewhere, below 2 b * 1.75 rad everywhere (two joints can overlap).
        assert!(largest > 0.1, "{largest}");
        assert!(largest < 2.0 * shape.bulge_mm_per_rad * 1.75, "{largest}");
    }

    #[test]
    fn contact_pushes_palm_skin_out_of_the_fingertips() {
        let model = low_res();
        let rig = model.rig_data();
        let zeros = vec![[0.0; 3]; JOINT_COUNT];
        let rest = pose_hand_f64(
            rig,
            &zeros,
            &vec![[0.0; 3]; JOINT_COUNT],
            None,
            &RootF64::Rest,
        );
        let contact = ContactModel::new(&rest.vertices, &rest.joints, model.segmentation());
        assert!(!contact.palm.is_empty());
        assert!(
            contact.radii.iter().flatten().all(|&r| r > 1.0 && r < 20.0),
            "{:?}",
            contact.radii
        );
        // Golden: a palm vertex 1 mm from the centre of the index tip's first
        // sphere lands on that sphere's surface, along the same direction.
        let mut verts = rest.vertices.clone();
        let v = contact.palm[0];
        let c = rest.joints[joint::INDEX3];
        verts[v] = [c[0] + 1.0, c[1], c[2]];
        contact.apply(&mut verts, &rest.joints);
        let d = distance(verts[v], c);
        assert!(d >= contact.radii[0][0] - 1e-9, "{d}");
        assert!((verts[v][1] - c[1]).abs() < 1e-9 || d > contact.radii[0][0]);
        // A fist: after the deformation no palm vertex is inside a fingertip sphere.
        let lib = PoseLibrary::bundled().unwrap();
        let fist = lib.pose("fist").unwrap().euler().to_vec();
        let mut posed = pose_hand_f64(
            rig,
            &fist,
            &vec![[0.0; 3]; JOINT_COUNT],
            None,
            &RootF64::Rest,
        );
        let before = contact.max_penetration(&posed.vertices, &posed.joints);
        let moved = contact.apply(&mut posed.vertices, &posed.joints);
        let after = contact.max_penetration(&posed.vertices, &posed.joints);
        assert!(
            after <= 1e-6,
            "still {after} mm inside (before {before}, moved {moved})"
        );
        assert_eq!(moved > 0, before > 0.0);
    }

    #[test]
    fn rng_is_deterministic_and_roughly_uniform() {
        let mut a = SynthRng::new(7, 3);
        let mut b = SynthRng::new(7, 3);
        let xs: Vec<f64> = (0..1000).map(|_| a.uniform()).collect();
        let ys: Vec<f64> = (0..1000).map(|_| b.uniform()).collect();
        assert_eq!(xs, ys);
        let mean = xs.iter().sum::<f64>() / 1000.0;
        // Mean of 1000 U(0,1): sd 0.009; tolerance 0.05.
        assert!((mean - 0.5).abs() < 0.05, "{mean}");
    }
}

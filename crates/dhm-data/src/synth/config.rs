//! What a capture holds: subject variation, cameras, wrist motion,
//! sequences, presets.

#[allow(unused_imports)]
use super::*;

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
    /// How the per-bone lengths and per-joint thicknesses of one subject
    /// relate to each other (absent in older files: independent).
    #[serde(default)]
    pub population: Population,
}

/// How a subject's bone lengths and skin thicknesses are drawn.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Population {
    /// Every bone length and every joint's thickness on its own, uniform
    /// within the configured range: about 40 independent numbers per
    /// subject.
    #[default]
    Independent,
    /// A few factors shared by the whole hand, as real hands vary (overall
    /// size; finger length against the palm; slenderness) plus a small
    /// residual per bone and joint: a bone's relative change is
    /// `r (0.6 size + 0.4 fingers [finger bones only] + 0.1 u_bone)` (half
    /// for the metacarpals), a joint's thickness `t (0.8 slender + 0.2
    /// u_joint)`, with `r`, `t` the configured ranges and every factor and
    /// `u` uniform in `[-1, 1]`; palm width and bulge as for
    /// [`Population::Independent`].
    Factored,
}

impl Default for SubjectVariationConfig {
    fn default() -> Self {
        Self {
            bone_length: 0.15,
            thickness_mm: 2.5,
            palm_width: 0.12,
            bulge_mm_per_rad: 2.0,
            population: Population::Independent,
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
    /// The skin: a flat colour, or a texture with per-camera responses.
    #[serde(default)]
    pub skin: SkinLook,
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
            skin: SkinLook::Flat,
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

    pub(super) fn validate(&self, library: &PoseLibrary) -> Result<(), SynthError> {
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

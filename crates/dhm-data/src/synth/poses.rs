//! The named poses and gestures of the bundled asset (`data/poses.json`).

#[allow(unused_imports)]
use super::*;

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
    /// [`dhm_skin::rotation_from_euler_f64`]).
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

//! What training rejects, checked once for every sample before the first
//! step (by [`crate::batch::ExampleLoader::new`]) and reported sample by
//! sample by [`crate::inspect::inspect`], which runs the same checks:
//!
//! - the input camera is a colour camera of `KRT_512`;
//! - at least two valid joints project in front of the input camera to
//!   distinct pixels inside the image (otherwise no crop box exists: joints
//!   behind every camera, or collapsed to one point);
//! - the alignment joints (index1, middle1, ring1, pinky1, wrist) fix a
//!   rotation: at least three valid and not all on one line
//!   ([`dhm_skin::alignment_degeneracy`]).
//!
//! And for depth maps, what a reader of a map reports: a map whose shape is
//! the transpose of its image's, and depths outside `0..=10 m` (negative,
//! beyond [`MAX_DEPTH_MM`], or not finite).

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::crop::{ImageSize, hand_crop_box, project_valid_joints};
use crate::krt::CameraCalibration;
use crate::layout::Sample;
use dhm_raster::DepthMap;

/// Largest plausible depth (mm): 10 m, far beyond any capture studio.
pub const MAX_DEPTH_MM: f32 = 10_000.0;

/// Why training cannot use a sample, or `None` when it can.
pub fn sample_problem(
    sample: &Sample,
    camera: Option<&CameraCalibration>,
    box_scale: f64,
) -> Option<String> {
    let Some(camera) = camera else {
        return Some(format!(
            "camera `{}` is not a colour camera of the KRT file",
            sample.camera
        ));
    };
    let image = ImageSize {
        width: camera.width,
        height: camera.height,
    };
    if hand_crop_box(
        &project_valid_joints(camera, &sample.joints),
        image,
        box_scale,
    )
    .is_none()
    {
        let in_front = (0..sample.joints.joints.len())
            .filter(|&j| sample.joints.valid[j])
            .filter(|&j| camera.project(sample.joints.joints[j]).is_some())
            .count();
        return Some(if in_front == 0 {
            format!(
                "no valid joint is in front of camera `{}` (keypoints behind it)",
                sample.camera
            )
        } else {
            format!(
                "the valid joints give no crop box in camera `{}` (collapsed to a point, \
                 or outside the image)",
                sample.camera
            )
        });
    }
    let points: Vec<[f64; 3]> = dhm_skin::ALIGNMENT_JOINTS
        .iter()
        .map(|&j| sample.joints.joints[j])
        .collect();
    let weights: Vec<f64> = dhm_skin::ALIGNMENT_JOINTS
        .iter()
        .map(|&j| f64::from(u8::from(sample.joints.valid[j])))
        .collect();
    dhm_skin::alignment_degeneracy(&points, &weights)
        .map(|why| format!("the root cannot be aligned: {why}"))
}

/// A sample training rejects.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RejectedSample {
    /// Sequence name.
    pub sequence: String,
    /// Frame number.
    pub frame: u32,
    /// Input camera.
    pub camera: String,
    /// Its image.
    pub image: PathBuf,
    /// Why.
    pub reason: String,
}

/// Every sample of `samples` that training rejects, with the reason.
pub fn rejected_samples(
    samples: &[Sample],
    cameras: &BTreeMap<String, CameraCalibration>,
    box_scale: f64,
) -> Vec<RejectedSample> {
    samples
        .iter()
        .filter_map(|s| {
            sample_problem(s, cameras.get(&s.camera), box_scale).map(|reason| RejectedSample {
                sequence: s.sequence.clone(),
                frame: s.frame,
                camera: s.camera.clone(),
                image: s.image.clone(),
                reason,
            })
        })
        .collect()
}

/// Whether a stored map of `map` pixels is the transpose of an image of
/// `image` pixels: its width and height swapped (up to proportional
/// scaling, 2 %), where the image is not square.
pub fn is_transposed(map: ImageSize, image: ImageSize) -> bool {
    let aspect = |s: ImageSize| s.width as f64 / s.height.max(1) as f64;
    let (m, i) = (aspect(map), aspect(image));
    let close = |a: f64, b: f64| (a / b - 1.0).abs() < 0.02;
    !close(i, 1.0) && close(m, 1.0 / i) && !close(m, i)
}

/// The pixels of a depth map outside the plausible range.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImplausibleDepth {
    /// Negative depths.
    pub negative: usize,
    /// Depths beyond [`MAX_DEPTH_MM`].
    pub too_far: usize,
    /// NaN or infinite depths.
    pub not_finite: usize,
}

impl ImplausibleDepth {
    /// Counts the implausible pixels of a map.
    pub fn of(map: &DepthMap) -> Self {
        let mut c = Self::default();
        for &d in &map.depth {
            if !d.is_finite() {
                c.not_finite += 1;
            } else if d < 0.0 {
                c.negative += 1;
            } else if d > MAX_DEPTH_MM {
                c.too_far += 1;
            }
        }
        c
    }

    /// Every implausible pixel.
    pub fn total(&self) -> usize {
        self.negative + self.too_far + self.not_finite
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keypoints::{JOINT_COUNT, JointAnnotation};

    fn camera() -> CameraCalibration {
        // At the origin looking down +z, 334 x 512.
        CameraCalibration {
            name: "400001".into(),
            fx: 500.0,
            fy: 500.0,
            cx: 167.0,
            cy: 256.0,
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            position: [0.0, 0.0, 0.0],
            width: 334,
            height: 512,
        }
    }

    fn sample(joints: impl Fn(usize) -> [f64; 3]) -> Sample {
        let mut a = JointAnnotation {
            joints: [[0.0; 3]; JOINT_COUNT],
            valid: [true; JOINT_COUNT],
        };
        for j in 0..JOINT_COUNT {
            a.joints[j] = joints(j);
        }
        Sample {
            sequence: "s".into(),
            frame: 3,
            camera: "400001".into(),
            image: PathBuf::from("s/cam400001/image0003.jpg"),
            joints: a,
        }
    }

    #[test]
    fn good_behind_collapsed_and_degenerate_samples() {
        let c = camera();
        // A spread hand 500 mm in front.
        let good = sample(|j| {
            [
                (j % 5) as f64 * 10.0,
                (j / 5) as f64 * 12.0,
                500.0 + j as f64,
            ]
        });
        assert_eq!(sample_problem(&good, Some(&c), 1.5), None);
        assert!(
            sample_problem(&good, None, 1.5)
                .unwrap()
                .contains("not a colour camera")
        );
        let behind = sample(|j| [j as f64, 2.0 * j as f64, -500.0]);
        let why = sample_problem(&behind, Some(&c), 1.5).unwrap();
        assert!(why.contains("behind"), "{why}");
        let collapsed = sample(|_| [1.0, 2.0, 500.0]);
        let why = sample_problem(&collapsed, Some(&c), 1.5).unwrap();
        assert!(why.contains("collapsed"), "{why}");
        // The alignment joints on one line, the rest spread.
        let line = sample(|j| {
            if dhm_skin::ALIGNMENT_JOINTS.contains(&j) {
                [j as f64, j as f64, 500.0 + j as f64]
            } else {
                [(j % 5) as f64 * 10.0, (j / 5) as f64 * 12.0, 500.0]
            }
        });
        let why = sample_problem(&line, Some(&c), 1.5).unwrap();
        assert!(why.contains("one line"), "{why}");
        let cams = BTreeMap::from([(c.name.clone(), c.clone())]);
        let rejected = rejected_samples(&[good, behind, line], &cams, 1.5);
        assert_eq!(rejected.len(), 2);
        assert_eq!(rejected[0].frame, 3);
    }

    #[test]
    fn transposed_maps_and_implausible_depths() {
        let image = ImageSize {
            width: 334,
            height: 512,
        };
        let size = |width, height| ImageSize { width, height };
        assert!(is_transposed(size(512, 334), image));
        assert!(is_transposed(size(256, 167), image));
        assert!(!is_transposed(size(334, 512), image));
        assert!(!is_transposed(size(167, 256), image));
        assert!(!is_transposed(size(100, 100), size(100, 100)));
        let map = DepthMap {
            width: 5,
            height: 1,
            depth: vec![0.0, 700.0, -1.0, 20_000.0, f32::NAN],
        };
        let c = ImplausibleDepth::of(&map);
        assert_eq!(
            (c.negative, c.too_far, c.not_finite, c.total()),
            (1, 1, 1, 3)
        );
    }
}

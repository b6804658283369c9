//! What an inspection found: the configuration and the serialisable summary.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::*;
use crate::crop::ImageSize;
use crate::krt::{CameraCalibration, KrtReadConfig};
use crate::layout::{DatasetReport, Sample, SampleRequirements, SplitPart};

// ---------------------------------------------------------------------------
// Configuration.

/// How a dataset is inspected.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InspectConfig {
    /// How `KRT_512` is read: the image size its intrinsics refer to, and
    /// (`colour_only`) whether non-colour cameras are dropped; dropped
    /// cameras are listed by name. Default: [`KrtReadConfig::default`].
    pub krt: KrtReadConfig,
    /// Which samples each split part keeps. Default: the reference's
    /// ([`SampleRequirements::default`]).
    pub requirements: SampleRequirements,
    /// How many depth maps (chosen with `seed` among those present) are read
    /// for the depth range. Default 16.
    pub depth_maps_to_read: usize,
    /// Longest list of examples kept per kind (missing files, warnings of
    /// one kind). Default 10.
    pub max_listed: usize,
    /// Seed of the depth maps read (and, in the command, of the sheet's
    /// samples). Default 0.
    pub seed: u64,
    /// The contact sheet.
    pub sheet: SheetConfig,
    /// How many images (chosen with `seed`) are decoded in full to find
    /// truncated or corrupt files; `None` (the default) decodes every one.
    pub images_to_decode: Option<usize>,
}

impl Default for InspectConfig {
    fn default() -> Self {
        Self {
            krt: KrtReadConfig::default(),
            requirements: SampleRequirements::default(),
            images_to_decode: None,
            depth_maps_to_read: 16,
            max_listed: 10,
            seed: 0,
            sheet: SheetConfig::default(),
        }
    }
}

// ---------------------------------------------------------------------------
// Summary.

/// Everything [`inspect_dataset`] found, serialisable as the `--json` output.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetSummary {
    /// Dataset root.
    pub root: PathBuf,
    /// Subject number `N` of `subject_N`.
    pub subject: u32,
    /// The cameras of `KRT_512` and of the image folders.
    pub cameras: CameraSummary,
    /// Every sequence of the images folder, by name.
    pub sequences: Vec<SequenceSummary>,
    /// Distinct frame numbers over all sequences.
    pub total_frames: usize,
    /// Images over all sequences and cameras.
    pub total_images: usize,
    /// Keypoint files of the frames (`annotations/keypoints/...`); paths in
    /// the examples are relative to the root.
    pub keypoints: FileCount,
    /// Per joint of our 22-joint skeleton, in how many of the keypoint files
    /// present it is not annotated.
    pub invalid_joints: Vec<JointInvalidity>,
    /// Depth maps of the images (one per frame and camera with an image).
    pub depth_maps: FileCount,
    /// Depth statistics of the depth maps read.
    pub depth: DepthStats,
    /// Scans of the frames (`annotations/3D_scans_decimated/...`).
    pub scans: FileCount,
    /// Samples of each split part, with what was skipped and why.
    pub samples: SplitSamples,
    /// Samples of either part that training rejects, and why (at most
    /// `max_listed` listed; `rejected_count` counts them all).
    #[serde(default)]
    pub rejected_samples: Vec<crate::validate::RejectedSample>,
    /// How many samples training rejects.
    #[serde(default)]
    pub rejected_count: usize,
    /// Images decoded in full (`present`) and those truncated or corrupt
    /// (`missing`, named in `missing_examples`).
    #[serde(default)]
    pub images_decoded: FileCount,
    /// Inconsistencies that are not errors, one line each.
    pub warnings: Vec<String>,
}

/// Cameras of the calibration file and of the image folders.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraSummary {
    /// The calibration file read.
    pub krt_file: PathBuf,
    /// The image size its intrinsics are read for.
    pub intrinsics_image_size: ImageSize,
    /// Cameras kept (colour cameras, or all with `colour_only = false`), in
    /// file order.
    pub kept: Vec<String>,
    /// Non-colour cameras dropped, in file order.
    pub dropped_non_colour: Vec<String>,
    /// Cameras with an image folder in some sequence but no kept
    /// calibration; their samples cannot be cropped.
    pub with_images_but_not_calibrated: Vec<String>,
    /// Kept cameras without an image folder in any sequence.
    pub calibrated_but_without_images: Vec<String>,
    /// Sizes of the images (the first image of each camera folder read),
    /// with how many camera folders have that size.
    pub image_sizes: Vec<SizeCount>,
}

/// An image size and how often it occurs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SizeCount {
    /// Width and height, pixels.
    pub size: ImageSize,
    /// Number of occurrences.
    pub count: usize,
}

/// One sequence of the images folder.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SequenceSummary {
    /// Folder name.
    pub name: String,
    /// Split part; `None` when the sequence is in neither list.
    pub part: Option<SplitPart>,
    /// Distinct frames over its cameras.
    pub frames: usize,
    /// Smallest and largest frame number, if any.
    pub frame_range: Option<(u32, u32)>,
    /// Camera folders.
    pub cameras: usize,
    /// Images (frame, camera).
    pub images: usize,
    /// Images whose depth map exists.
    pub depth_maps_present: usize,
    /// Images whose depth map is missing.
    pub depth_maps_missing: usize,
    /// Frames without a keypoint file.
    pub keypoints_missing: usize,
}

/// Files present and missing.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileCount {
    /// Files found.
    pub present: usize,
    /// Files expected but not found.
    pub missing: usize,
    /// The first missing files (at most `max_listed`), relative to the root.
    pub missing_examples: Vec<PathBuf>,
}

/// How often one joint is not annotated.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct JointInvalidity {
    /// Joint index in our skeleton.
    pub joint: usize,
    /// Joint name (without the `b_r_` prefix).
    pub name: String,
    /// Keypoint files in which the joint is invalid.
    pub invalid_frames: usize,
    /// Keypoint files read.
    pub frames_read: usize,
    /// Why the joint is invalid by construction, if it is.
    pub note: Option<String>,
}

/// Depth statistics over the depth maps read.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DepthStats {
    /// Depth maps read (a seeded subset of those present).
    pub maps_read: usize,
    /// Maps read without a single covered (non-zero) pixel.
    pub empty_maps: usize,
    /// Covered pixels over the maps read.
    pub covered_pixels: usize,
    /// Range of the covered pixels, if any.
    pub range_mm: Option<DepthRange>,
    /// Sizes of the maps read, with how many maps have each size.
    pub map_sizes: Vec<SizeCount>,
    /// Maps read whose shape is the transpose of the images' (the loader
    /// refuses them).
    #[serde(default)]
    pub transposed_maps: usize,
    /// Maps read with pixels outside `0..=10 m`.
    #[serde(default)]
    pub implausible_maps: usize,
    /// Their implausible pixels by kind (left out of the range).
    #[serde(default)]
    pub implausible_pixels: crate::validate::ImplausibleDepth,
}

/// Minimum, maximum and mean of the non-zero depths, mm.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DepthRange {
    /// Smallest depth, mm.
    pub min: f64,
    /// Largest depth, mm.
    pub max: f64,
    /// Mean depth, mm.
    pub mean: f64,
}

/// The skip reports of both split parts.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SplitSamples {
    /// Training part.
    pub train: DatasetReport,
    /// Test part.
    pub test: DatasetReport,
}

/// The summary and what the contact sheet needs.
#[derive(Clone, Debug, PartialEq)]
pub struct Inspection {
    /// What was found.
    pub summary: DatasetSummary,
    /// The kept samples, training part then test part.
    pub samples: Vec<Sample>,
    /// The kept cameras of `KRT_512`.
    pub cameras: Vec<CameraCalibration>,
}

//! `dhm data inspect`: what a user needs to trust a dataset before training
//! on it, and a contact sheet to look at.
//!
//! [`inspect`] walks one subject of a dataset in the reference layout (see
//! [`crate::layout`]) and counts: the cameras of `KRT_512` (colour cameras
//! kept, the others dropped, by name), the sequences with their frames,
//! cameras and images, the keypoint files, depth maps and scans present and
//! missing, how often each joint is not annotated, the depth range of a
//! seeded subset of depth maps, and the samples each split part keeps (with
//! the skip report of [`DatasetLayout::build_samples`]). Inconsistencies
//! that are not errors (a camera with images but no calibration, a sequence
//! in neither split list, images of another size than the intrinsics) become
//! warnings. Files that exist but are malformed (the `KRT_512`, a keypoint
//! file, a sampled depth map) are errors naming the file.
//!
//! [`contact_sheet`] draws a grid of samples, each cell the hand crop of the
//! input image with the projected joints (dots coloured per finger, bones as
//! lines) beside the same crop of the depth map in grey (near bright, far
//! dark, background black). [`pick_sheet_samples`] chooses the samples with
//! a seeded generator, spread over the sequences.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use dhm_model::files::JOINT_NAMES;
use dhm_skin::REFERENCE_PARENTS;
use dhm_skin::rng::SplitMix64;

use crate::crop::{
    Affine2, CropBox, CropConfig, DepthInterpolation, ImageSize, apply_affine, crop_affine,
    scale_crop_box, view_crop, warp_depth, warp_rgb,
};
use crate::error::DataError;
use crate::keypoints::{Hand, JOINT_COUNT, JointAnnotation, THUMB0, read_keypoints};
use crate::krt::{CameraCalibration, KrtReadConfig, read_krt};
use crate::layout::{
    DatasetLayout, DatasetReport, Sample, SampleRequirements, SplitConfig, SplitPart,
    read_rgb_image,
};
use crate::pickle::read_depth_map;
use dhm_raster::draw::{draw_disc, draw_line};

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

/// Layout of the contact sheet.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SheetConfig {
    /// The hand crop (default: the reference's 1.5 box scale, 256 x 256).
    pub crop: CropConfig,
    /// Resampling of the depth crop. Default
    /// [`DepthInterpolation::BilinearIfAllValid`].
    pub depth_interpolation: DepthInterpolation,
    /// Cells (image crop + depth crop) per row. Default 2.
    pub cells_per_row: usize,
    /// Gap between and around the cells, pixels. Default 4.
    pub gap_px: u32,
    /// Radius of the joint dots, pixels. Default 3.
    pub joint_radius_px: u32,
}

impl Default for SheetConfig {
    fn default() -> Self {
        Self {
            crop: CropConfig::default(),
            depth_interpolation: DepthInterpolation::default(),
            cells_per_row: 2,
            gap_px: 4,
            joint_radius_px: 3,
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

/// Inspects one subject: see the module docs. Returns only the summary; see
/// [`inspect`] for the samples and cameras as well.
pub fn inspect_dataset(
    layout: &DatasetLayout,
    subject: u32,
    split: &SplitConfig,
    config: &InspectConfig,
) -> Result<DatasetSummary, DataError> {
    inspect(layout, subject, split, config).map(|i| i.summary)
}

/// A list that keeps its first `max` entries and counts the rest.
struct Capped<T> {
    max: usize,
    items: Vec<T>,
    more: usize,
}

impl<T> Capped<T> {
    fn new(max: usize) -> Self {
        Self {
            max,
            items: Vec::new(),
            more: 0,
        }
    }
    fn push(&mut self, item: T) {
        if self.items.len() < self.max {
            self.items.push(item);
        } else {
            self.more += 1;
        }
    }
}

impl Capped<String> {
    /// Appends the kept lines and, if some were left out, a count line.
    fn drain_into(self, out: &mut Vec<String>, what: &str) {
        out.extend(self.items);
        if self.more > 0 {
            out.push(format!("... and {} more {what}", self.more));
        }
    }
}

fn relative(layout: &DatasetLayout, path: &Path) -> PathBuf {
    path.strip_prefix(&layout.root)
        .map(Path::to_path_buf)
        .unwrap_or_else(|_| path.to_path_buf())
}

fn count_sizes(sizes: impl IntoIterator<Item = ImageSize>) -> Vec<SizeCount> {
    let mut map: BTreeMap<(u32, u32), usize> = BTreeMap::new();
    for s in sizes {
        *map.entry((s.width, s.height)).or_default() += 1;
    }
    map.into_iter()
        .map(|((width, height), count)| SizeCount {
            size: ImageSize { width, height },
            count,
        })
        .collect()
}

/// Fisher-Yates shuffle with the crate's deterministic generator.
fn shuffle<T>(items: &mut [T], rng: &mut SplitMix64) {
    for i in (1..items.len()).rev() {
        let j = rng.index(i + 1);
        items.swap(i, j);
    }
}

/// Stream constants so that the depth subset and the sheet samples of one
/// seed are independent draws.
const DEPTH_STREAM: u64 = 0x6465_7074_6800_0001;
const SHEET_STREAM: u64 = 0x7368_6565_7400_0002;

/// Inspects one subject (see the module docs) and keeps the samples and
/// cameras for [`contact_sheet`].
///
/// Errors: the `KRT_512` or the subject's images folder cannot be read or
/// is malformed, a keypoint file or a sampled depth map is malformed, or the
/// split lists a sequence in both parts.
pub fn inspect(
    layout: &DatasetLayout,
    subject: u32,
    split: &SplitConfig,
    config: &InspectConfig,
) -> Result<Inspection, DataError> {
    let mut warnings = Vec::new();

    // 1. Cameras: read every block, then keep / drop by the colour rule.
    let krt_path = layout.krt_path();
    let all = read_krt(
        &krt_path,
        &KrtReadConfig {
            colour_only: false,
            ..config.krt.clone()
        },
    )?;
    let (kept, dropped): (Vec<CameraCalibration>, Vec<CameraCalibration>) = all
        .cameras
        .into_iter()
        .partition(|c| !config.krt.colour_only || c.is_colour());
    if kept.is_empty() {
        return Err(DataError::invalid(
            &krt_path,
            "cameras",
            format!(
                "none of its {} cameras is a colour camera (names starting with {}): nothing can train",
                dropped.len(),
                crate::krt::COLOUR_CAMERA_PREFIX
            ),
        ));
    }
    let kept_names: BTreeSet<&str> = kept.iter().map(|c| c.name.as_str()).collect();

    // 2. Images.
    let index = layout.index_subject(subject)?;
    let image_cameras: BTreeSet<&str> = index
        .sequences
        .iter()
        .flat_map(|s| s.cameras.iter().map(|c| c.camera.as_str()))
        .collect();
    let with_images_but_not_calibrated: Vec<String> = image_cameras
        .iter()
        .filter(|c| !kept_names.contains(*c))
        .map(|c| c.to_string())
        .collect();
    for c in &with_images_but_not_calibrated {
        let why = if dropped.iter().any(|d| d.name == *c) {
            "is dropped as a non-colour camera"
        } else {
            "is not in it"
        };
        warnings.push(format!(
            "camera {c} has images but {why} {}: its folders are ignored (training ignores them too)",
            krt_path.display()
        ));
    }
    let calibrated_but_without_images: Vec<String> = kept
        .iter()
        .filter(|c| !image_cameras.contains(c.name.as_str()))
        .map(|c| c.name.clone())
        .collect();
    if !calibrated_but_without_images.is_empty() {
        warnings.push(format!(
            "{} calibrated camera(s) have no images: {}",
            calibrated_but_without_images.len(),
            calibrated_but_without_images.join(" ")
        ));
    }
    let intrinsics_size = ImageSize {
        width: config.krt.image_width,
        height: config.krt.image_height,
    };
    let mut image_sizes = Vec::new();
    let mut size_warnings = Capped::new(config.max_listed);
    for seq in &index.sequences {
        for cam in &seq.cameras {
            let Some((_, first)) = cam.frames.first() else {
                continue;
            };
            match image::image_dimensions(first) {
                Ok((width, height)) => image_sizes.push(ImageSize { width, height }),
                Err(e) => size_warnings.push(format!(
                    "{}: cannot read the image size: {e}",
                    first.display()
                )),
            }
        }
    }
    let image_sizes = count_sizes(image_sizes);
    for s in &image_sizes {
        if s.size != intrinsics_size {
            size_warnings.push(format!(
                "{} camera folder(s) hold {} x {} images but the intrinsics are read for {} x {}: \
                 crops are scaled proportionally; check the image size given for {}",
                s.count,
                s.size.width,
                s.size.height,
                intrinsics_size.width,
                intrinsics_size.height,
                krt_path.display()
            ));
        }
    }
    size_warnings.drain_into(&mut warnings, "image size warnings");

    // 3. Sequences and the split.
    for name in split.train_sequences.iter().chain(&split.test_sequences) {
        if !index.sequences.iter().any(|s| &s.name == name) {
            warnings.push(format!(
                "split sequence `{name}` has no images folder under {}",
                relative(layout, &layout.images_dir(subject)).display()
            ));
        }
    }
    let mut frame_sequence: BTreeMap<u32, &str> = BTreeMap::new();
    let mut shared_frames = Capped::new(config.max_listed);
    let mut partial_cameras = Capped::new(config.max_listed);
    let mut missing_depth = Capped::new(config.max_listed);
    let mut depth_present_paths = Vec::new();
    let mut depth_counts = FileCount::default();
    let mut sequences = Vec::new();
    for seq in &index.sequences {
        let part = split.part_of(&seq.name);
        if part.is_none() {
            warnings.push(format!(
                "sequence `{}` is in neither split list: no sample uses it",
                seq.name
            ));
        }
        let frames: BTreeSet<u32> = seq
            .cameras
            .iter()
            .flat_map(|c| c.frames.iter().map(|f| f.0))
            .collect();
        for &f in &frames {
            match frame_sequence.get(&f) {
                Some(other) => shared_frames.push(format!(
                    "frame {f} has images in sequences `{other}` and `{}`: annotations are per \
                     frame, so both share them",
                    seq.name
                )),
                None => {
                    frame_sequence.insert(f, &seq.name);
                }
            }
        }
        let mut summary = SequenceSummary {
            name: seq.name.clone(),
            part,
            frames: frames.len(),
            frame_range: frames.first().zip(frames.last()).map(|(a, b)| (*a, *b)),
            cameras: seq.cameras.len(),
            images: 0,
            depth_maps_present: 0,
            depth_maps_missing: 0,
            keypoints_missing: frames
                .iter()
                .filter(|&&f| !layout.keypoints_path(subject, f).is_file())
                .count(),
        };
        for cam in &seq.cameras {
            if cam.frames.len() < frames.len() {
                partial_cameras.push(format!(
                    "sequence `{}`: camera {} has images of {} of its {} frames",
                    seq.name,
                    cam.camera,
                    cam.frames.len(),
                    frames.len()
                ));
            }
            for (frame, _) in &cam.frames {
                summary.images += 1;
                let path = layout.depth_path(subject, *frame, &cam.camera);
                if path.is_file() {
                    summary.depth_maps_present += 1;
                    depth_present_paths.push(path);
                } else {
                    summary.depth_maps_missing += 1;
                    missing_depth.push(relative(layout, &path));
                }
            }
        }
        depth_counts.present += summary.depth_maps_present;
        depth_counts.missing += summary.depth_maps_missing;
        sequences.push(summary);
    }
    shared_frames.drain_into(&mut warnings, "frames in several sequences");
    partial_cameras.drain_into(&mut warnings, "cameras with missing frames");
    depth_counts.missing_examples = missing_depth.items;
    let total_images = sequences.iter().map(|s| s.images).sum();

    // 4. Keypoints, joint validity and scans, per frame.
    let mut keypoints = FileCount::default();
    let mut scans = FileCount::default();
    let mut missing_keypoints = Capped::new(config.max_listed);
    let mut missing_scans = Capped::new(config.max_listed);
    let mut invalid = [0usize; JOINT_COUNT];
    for &frame in frame_sequence.keys() {
        let path = layout.keypoints_path(subject, frame);
        if path.is_file() {
            keypoints.present += 1;
            let a = read_keypoints(&path, Hand::Right, config.requirements.joint_validity)?;
            for (j, valid) in a.valid.iter().enumerate() {
                invalid[j] += usize::from(!valid);
            }
        } else {
            keypoints.missing += 1;
            missing_keypoints.push(relative(layout, &path));
        }
        let scan = layout.scan_path(subject, frame);
        if scan.is_file() {
            scans.present += 1;
        } else {
            scans.missing += 1;
            missing_scans.push(relative(layout, &scan));
        }
    }
    keypoints.missing_examples = missing_keypoints.items;
    scans.missing_examples = missing_scans.items;
    let invalid_joints = (0..JOINT_COUNT)
        .map(|j| JointInvalidity {
            joint: j,
            name: JOINT_NAMES[j].to_string(),
            invalid_frames: invalid[j],
            frames_read: keypoints.present,
            note: (j == THUMB0).then(|| "never annotated: no row in the .pts files".to_string()),
        })
        .collect();
    let orphans = orphan_keypoint_files(layout, subject, &frame_sequence)?;
    if orphans > 0 {
        warnings.push(format!(
            "{orphans} keypoint file(s) belong to frames without images"
        ));
    }

    // 5. Depth range over a seeded subset of the depth maps present.
    let mut rng = SplitMix64::new(config.seed ^ DEPTH_STREAM);
    shuffle(&mut depth_present_paths, &mut rng);
    depth_present_paths.truncate(config.depth_maps_to_read);
    depth_present_paths.sort();
    let depth = depth_stats(&depth_present_paths, intrinsics_size)?;
    if depth.empty_maps > 0 {
        warnings.push(format!(
            "{} of {} depth maps read have no covered pixel",
            depth.empty_maps, depth.maps_read
        ));
    }

    if depth.transposed_maps > 0 {
        warnings.push(format!(
            "{} of {} depth maps read are the transpose of the images' shape: training refuses them",
            depth.transposed_maps, depth.maps_read
        ));
    }
    if depth.implausible_maps > 0 {
        let p = depth.implausible_pixels;
        warnings.push(format!(
            "{} of {} depth maps read have depths outside 0..=10 m ({} negative, {} beyond 10 m, \
             {} not finite pixels)",
            depth.implausible_maps, depth.maps_read, p.negative, p.too_far, p.not_finite
        ));
    }

    // 6. Every image (or a seeded subset) decoded in full.
    let mut images: Vec<PathBuf> = index
        .sequences
        .iter()
        .flat_map(|s| {
            s.cameras
                .iter()
                .flat_map(|c| c.frames.iter().map(|f| f.1.clone()))
        })
        .collect();
    if let Some(n) = config.images_to_decode {
        shuffle(&mut images, &mut rng);
        images.truncate(n);
        images.sort();
    }
    let images_decoded = decode_images(layout, &images, config.max_listed);
    if images_decoded.missing > 0 {
        warnings.push(format!(
            "{} of {} images decoded are truncated or corrupt (listed under images_decoded)",
            images_decoded.missing,
            images.len()
        ));
    }

    // 7. Samples per split part, and those training rejects.
    let requirements = SampleRequirements {
        cameras: Some(kept.iter().map(|c| c.name.clone()).collect()),
        ..config.requirements.clone()
    };
    let (mut samples, train) =
        layout.build_samples(&index, split, SplitPart::Train, &requirements)?;
    let (test_samples, test) =
        layout.build_samples(&index, split, SplitPart::Test, &requirements)?;
    samples.extend(test_samples);
    let by_name: BTreeMap<String, CameraCalibration> =
        kept.iter().map(|c| (c.name.clone(), c.clone())).collect();
    let mut rejected_samples =
        crate::validate::rejected_samples(&samples, &by_name, config.sheet.crop.box_scale);
    let rejected_count = rejected_samples.len();
    if rejected_count > 0 {
        warnings.push(format!(
            "{rejected_count} samples cannot train (listed under rejected samples): `dhm train` refuses the data until they are fixed or left out of the split"
        ));
    }
    rejected_samples.truncate(config.max_listed);
    let summary = DatasetSummary {
        root: layout.root.clone(),
        subject,
        cameras: CameraSummary {
            krt_file: krt_path,
            intrinsics_image_size: intrinsics_size,
            kept: kept.iter().map(|c| c.name.clone()).collect(),
            dropped_non_colour: dropped.iter().map(|c| c.name.clone()).collect(),
            with_images_but_not_calibrated,
            calibrated_but_without_images,
            image_sizes,
        },
        sequences,
        total_frames: frame_sequence.len(),
        total_images,
        keypoints,
        invalid_joints,
        depth_maps: depth_counts,
        depth,
        scans,
        samples: SplitSamples { train, test },
        rejected_samples,
        rejected_count,
        images_decoded,
        warnings,
    };
    Ok(Inspection {
        summary,
        samples,
        cameras: kept,
    })
}

/// Keypoint files `keypoints<digits>.pts` of frames that have no image.
fn orphan_keypoint_files(
    layout: &DatasetLayout,
    subject: u32,
    frames: &BTreeMap<u32, &str>,
) -> Result<usize, DataError> {
    let dir = layout.keypoints_path(subject, 0);
    let Some(dir) = dir.parent() else {
        return Ok(0);
    };
    if !dir.is_dir() {
        return Ok(0);
    }
    let mut orphans = 0;
    for entry in std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))? {
        let name = entry.map_err(|e| DataError::io(dir, e))?.file_name();
        let frame = name
            .to_str()
            .and_then(|n| n.strip_prefix("keypoints"))
            .and_then(|n| n.strip_suffix(".pts"))
            .filter(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
            .and_then(|d| d.parse::<u32>().ok());
        if let Some(f) = frame
            && !frames.contains_key(&f)
        {
            orphans += 1;
        }
    }
    Ok(orphans)
}

/// Reads the depth maps and accumulates the statistics of their non-zero
/// pixels (in f64).
fn depth_stats(paths: &[PathBuf], image: ImageSize) -> Result<DepthStats, DataError> {
    let (mut lo, mut hi, mut sum, mut n) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64, 0usize);
    let mut empty = 0;
    let mut sizes = Vec::new();
    let (mut transposed, mut implausible_maps) = (0, 0);
    let mut implausible = crate::validate::ImplausibleDepth::default();
    for path in paths {
        let map = read_depth_map(path)?;
        let size = ImageSize {
            width: map.width as u32,
            height: map.height as u32,
        };
        sizes.push(size);
        transposed += usize::from(crate::validate::is_transposed(size, image));
        let bad = crate::validate::ImplausibleDepth::of(&map);
        if bad.total() > 0 {
            implausible_maps += 1;
            implausible.negative += bad.negative;
            implausible.too_far += bad.too_far;
            implausible.not_finite += bad.not_finite;
        }
        let before = n;
        for &d in &map.depth {
            if d > 0.0 && d <= crate::validate::MAX_DEPTH_MM {
                let d = d as f64;
                lo = lo.min(d);
                hi = hi.max(d);
                sum += d;
                n += 1;
            }
        }
        empty += usize::from(n == before);
    }
    Ok(DepthStats {
        maps_read: paths.len(),
        empty_maps: empty,
        covered_pixels: n,
        range_mm: (n > 0).then(|| DepthRange {
            min: lo,
            max: hi,
            mean: sum / n as f64,
        }),
        map_sizes: count_sizes(sizes),
        transposed_maps: transposed,
        implausible_maps,
        implausible_pixels: implausible,
    })
}

/// Decodes every image in full (in parallel); the corrupt or truncated ones
/// are counted and the first `max_listed` named with the decoder's error.
fn decode_images(layout: &DatasetLayout, images: &[PathBuf], max_listed: usize) -> FileCount {
    use rayon::prelude::*;
    // Hours on the full released data: show progress (drawn only on a
    // terminal).
    let bar = indicatif::ProgressBar::new(images.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "decode images [{elapsed_precise}] {wide_bar} {pos}/{len} ETA {eta}",
        )
        .expect("valid template"),
    );
    let failures: Vec<(PathBuf, String)> = images
        .par_iter()
        .filter_map(|p| {
            let failed = read_rgb_image(p)
                .err()
                .map(|e| (relative(layout, p), e.to_string()));
            bar.inc(1);
            failed
        })
        .collect();
    bar.finish_and_clear();
    FileCount {
        present: images.len(),
        missing: failures.len(),
        missing_examples: failures
            .iter()
            .take(max_listed)
            .map(|(p, _)| p.clone())
            .collect(),
    }
}

// ---------------------------------------------------------------------------
// Contact sheet.

/// Dot colour of each finger: thumb, index, middle, ring, pinky, wrist.
pub const FINGER_COLOURS: [[u8; 3]; 6] = [
    [235, 64, 52],
    [245, 180, 30],
    [70, 200, 70],
    [40, 150, 245],
    [200, 80, 225],
    [255, 255, 255],
];

/// Colour of the sheet's gaps.
pub const SHEET_BACKGROUND: [u8; 3] = [48, 48, 48];

/// Colour of a depth cell whose depth map is missing (the depth background
/// itself is black).
pub const MISSING_DEPTH_COLOUR: [u8; 3] = [96, 0, 0];

/// The finger (index into [`FINGER_COLOURS`]) of a joint of our skeleton:
/// joints 0-4 thumb, 5-8 index, 9-12 middle, 13-16 ring, 17-20 pinky, 21
/// wrist.
pub fn finger_of(joint: usize) -> usize {
    match joint {
        0..=4 => 0,
        21 => 5,
        j => (j - 5) / 4 + 1,
    }
}

/// Chooses up to `count` samples for the sheet with a generator seeded by
/// `seed`: samples whose camera is in `cameras`, shuffled within each
/// sequence, taken one sequence after the other (in a shuffled sequence
/// order) so that the picks spread over the sequences.
pub fn pick_sheet_samples(
    samples: &[Sample],
    cameras: &[CameraCalibration],
    count: usize,
    seed: u64,
) -> Vec<Sample> {
    let mut groups: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, s) in samples.iter().enumerate() {
        if cameras.iter().any(|c| c.name == s.camera) {
            groups.entry(&s.sequence).or_default().push(i);
        }
    }
    let mut rng = SplitMix64::new(seed ^ SHEET_STREAM);
    let mut groups: Vec<Vec<usize>> = groups.into_values().collect();
    for g in &mut groups {
        shuffle(g, &mut rng);
    }
    shuffle(&mut groups, &mut rng);
    let longest = groups.iter().map(Vec::len).max().unwrap_or(0);
    (0..longest)
        .flat_map(|round| groups.iter().filter_map(move |g| g.get(round)))
        .take(count)
        .map(|&i| samples[i].clone())
        .collect()
}

/// The crop of a sample's view, in the coordinates of the calibration
/// (`camera.width x camera.height`): [`view_crop`], or the whole image when
/// fewer than two distinct joints project into it (so the cell still shows
/// what the camera saw).
pub fn sample_crop(
    camera: &CameraCalibration,
    joints: &JointAnnotation,
    crop: &CropConfig,
) -> (CropBox, Affine2) {
    view_crop(camera, joints, crop).unwrap_or_else(|| {
        let b = CropBox {
            x_min: 0.0,
            y_min: 0.0,
            x_max: camera.width.max(2) as f64 - 1.0,
            y_max: camera.height.max(2) as f64 - 1.0,
        };
        (b, crop_affine(&b, crop.output))
    })
}

/// Top-left pixel of cell `index` of a sheet: its image crop starts there,
/// its depth crop `sheet.crop.output.width` pixels to the right.
pub fn cell_origin(index: usize, sheet: &SheetConfig) -> (u32, u32) {
    let cols = sheet.cells_per_row.max(1);
    let out = sheet.crop.output;
    let (col, row) = ((index % cols) as u32, (index / cols) as u32);
    (
        sheet.gap_px + col * (2 * out.width + sheet.gap_px),
        sheet.gap_px + row * (out.height + sheet.gap_px),
    )
}

/// Size of a sheet of `cells` cells.
fn sheet_size(cells: usize, sheet: &SheetConfig) -> (u32, u32) {
    let cols = sheet.cells_per_row.max(1).min(cells.max(1));
    let rows = cells.div_ceil(sheet.cells_per_row.max(1)).max(1);
    let out = sheet.crop.output;
    (
        sheet.gap_px + cols as u32 * (2 * out.width + sheet.gap_px),
        sheet.gap_px + rows as u32 * (out.height + sheet.gap_px),
    )
}

/// Draws the contact sheet of `samples` (each one cell, in order; see the
/// module docs). The crop box is computed in the calibration's image size
/// (`config.krt`) and scaled proportionally to the actual image and depth
/// map sizes, as the reference does for depth maps. A sample with no depth
/// map gets a [`MISSING_DEPTH_COLOUR`] depth cell.
///
/// Errors: a sample's camera is not in `cameras`, or its image or depth map
/// cannot be read.
pub fn contact_sheet(
    layout: &DatasetLayout,
    subject: u32,
    samples: &[Sample],
    cameras: &[CameraCalibration],
    config: &InspectConfig,
) -> Result<image::RgbImage, DataError> {
    let sheet = &config.sheet;
    let out = sheet.crop.output;
    let (w, h) = sheet_size(samples.len(), sheet);
    let mut canvas = image::RgbImage::from_pixel(w, h, image::Rgb(SHEET_BACKGROUND));
    for (index, sample) in samples.iter().enumerate() {
        let camera = cameras
            .iter()
            .find(|c| c.name == sample.camera)
            .ok_or_else(|| {
                DataError::invalid(
                    &sample.image,
                    "camera",
                    format!(
                        "camera {} is not in {}",
                        sample.camera,
                        layout.krt_path().display()
                    ),
                )
            })?;
        let calibrated = ImageSize {
            width: camera.width,
            height: camera.height,
        };
        let (box_calibrated, crop_from_calibrated) =
            sample_crop(camera, &sample.joints, &sheet.crop);

        // 1. The image crop with the skeleton on top.
        let img = read_rgb_image(&sample.image)?;
        let img_size = ImageSize {
            width: img.width(),
            height: img.height(),
        };
        let img_box = scale_crop_box(&box_calibrated, calibrated, img_size);
        let mut rgb = warp_rgb(&img, &crop_affine(&img_box, out), out);
        draw_skeleton(
            &mut rgb,
            camera,
            &sample.joints,
            &crop_from_calibrated,
            sheet.joint_radius_px,
        );

        // 2. The depth crop in grey.
        let depth_path = layout.depth_path(subject, sample.frame, &sample.camera);
        let depth_rgb = if depth_path.is_file() {
            let map = read_depth_map(&depth_path)?;
            let map_size = ImageSize {
                width: map.width as u32,
                height: map.height as u32,
            };
            let depth_box = scale_crop_box(&box_calibrated, calibrated, map_size);
            let warped = warp_depth(
                &map,
                &crop_affine(&depth_box, out),
                out,
                sheet.depth_interpolation,
            );
            let gray = dhm_raster::depth_to_gray(&dhm_raster::DepthMap {
                width: out.width,
                height: out.height,
                depth: warped.depth,
            });
            image::RgbImage::from_fn(out.width, out.height, |i, j| {
                let g = gray[(j * out.width + i) as usize];
                image::Rgb([g, g, g])
            })
        } else {
            image::RgbImage::from_pixel(out.width, out.height, image::Rgb(MISSING_DEPTH_COLOUR))
        };

        // 3. Paste both.
        let (x0, y0) = cell_origin(index, sheet);
        image::imageops::replace(&mut canvas, &rgb, x0 as i64, y0 as i64);
        image::imageops::replace(&mut canvas, &depth_rgb, (x0 + out.width) as i64, y0 as i64);
    }
    Ok(canvas)
}

/// Crop coordinates of each valid joint in front of the camera.
pub fn joints_in_crop(
    camera: &CameraCalibration,
    joints: &JointAnnotation,
    crop_from_calibrated: &Affine2,
) -> [Option<[f64; 2]>; JOINT_COUNT] {
    std::array::from_fn(|j| {
        if !joints.valid[j] {
            return None;
        }
        let [u, v, _] = camera.project(joints.joints[j])?;
        Some(apply_affine(crop_from_calibrated, [u, v]))
    })
}

/// Bones (to the nearest valid ancestor, so thumb1 links to the wrist when
/// thumb0 is not annotated) as lines, then the joints as dots with a dark
/// rim.
fn draw_skeleton(
    img: &mut image::RgbImage,
    camera: &CameraCalibration,
    joints: &JointAnnotation,
    crop_from_calibrated: &Affine2,
    radius: u32,
) {
    let p = joints_in_crop(camera, joints, crop_from_calibrated);
    for j in 0..JOINT_COUNT {
        let Some(a) = p[j] else { continue };
        let mut parent = REFERENCE_PARENTS[j];
        while let Some(k) = parent {
            if p[k].is_some() {
                break;
            }
            parent = REFERENCE_PARENTS[k];
        }
        if let Some(b) = parent.and_then(|k| p[k]) {
            draw_line(img, a, b, FINGER_COLOURS[finger_of(j)]);
        }
    }
    for j in 0..JOINT_COUNT {
        if let Some(a) = p[j] {
            draw_disc(img, a, radius as f64 + 1.0, [0, 0, 0]);
            draw_disc(img, a, radius as f64, FINGER_COLOURS[finger_of(j)]);
        }
    }
}

/// PNG bytes of an RGB image (for [`dhm_model::atomic::write_atomic`]).
pub fn encode_png(img: &image::RgbImage, path: &Path) -> Result<Vec<u8>, DataError> {
    dhm_raster::rgb_png(img).map_err(|e| DataError::invalid(path, "png", e.to_string()))
}

/// Writes an RGB image as PNG atomically (temporary file + rename).
pub fn write_png(path: &Path, img: &image::RgbImage) -> Result<(), DataError> {
    let bytes = encode_png(img, path)?;
    dhm_model::atomic::write_atomic(path, &bytes).map_err(|e| DataError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keypoints::JOINT_COUNT;
    use crate::krt::format_krt;
    use crate::synth::{PoseLibrary, SequenceSpec, SynthConfig, synthesize};

    const SUBJECT: u32 = 3;

    struct TempDir(PathBuf);
    impl TempDir {
        fn new(tag: &str) -> Self {
            let p = std::env::temp_dir().join(format!("dhm-inspect-{tag}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&p);
            std::fs::create_dir_all(&p).unwrap();
            Self(p)
        }
    }
    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    /// 3 cameras at 167 x 256 (focal 700 px), `train_open` with 2 frames
    /// (0, 1) and `test_wave` with 1 frame (2), no annotation noise, the
    /// bundled low-resolution hand.
    fn tiny_dataset(tag: &str) -> (TempDir, DatasetLayout, SplitConfig) {
        let lib = PoseLibrary::bundled().unwrap();
        let c = SynthConfig::small(
            SUBJECT,
            5,
            3,
            vec![SequenceSpec::new(
                "train_open",
                &["neutral_relaxed", "five_spread"],
                2,
            )],
            vec![SequenceSpec::new("test_wave", &["five_spread"], 1)],
        );
        let dir = TempDir::new(tag);
        let s = synthesize(&c, &lib, &dir.0).unwrap();
        let layout = DatasetLayout::new(&dir.0);
        (dir, layout, s.split)
    }

    fn small_config() -> InspectConfig {
        InspectConfig {
            krt: KrtReadConfig {
                image_width: 167,
                image_height: 256,
                ..KrtReadConfig::default()
            },
            ..InspectConfig::default()
        }
    }

    fn names(v: &[String]) -> Vec<&str> {
        v.iter().map(String::as_str).collect()
    }

    #[test]
    fn counts_are_exact_on_a_synthetic_dataset() {
        let (_dir, layout, split) = tiny_dataset("counts");
        // One non-colour camera more in the calibration file.
        let mut text = std::fs::read_to_string(layout.krt_path()).unwrap();
        let mut other = crate::krt::read_krt(&layout.krt_path(), &KrtReadConfig::default())
            .unwrap()
            .cameras[0]
            .clone();
        other.name = "500001".into();
        text.push_str(&format_krt(&[other]));
        std::fs::write(layout.krt_path(), text).unwrap();

        let s = inspect_dataset(&layout, SUBJECT, &split, &small_config()).unwrap();
        assert_eq!(names(&s.cameras.kept), ["400001", "400002", "400003"]);
        assert_eq!(names(&s.cameras.dropped_non_colour), ["500001"]);
        assert!(s.cameras.with_images_but_not_calibrated.is_empty());
        assert!(s.cameras.calibrated_but_without_images.is_empty());
        let size = ImageSize {
            width: 167,
            height: 256,
        };
        assert_eq!(s.cameras.image_sizes, [SizeCount { size, count: 6 }]);
        let expected = [
            SequenceSummary {
                name: "test_wave".into(),
                part: Some(SplitPart::Test),
                frames: 1,
                frame_range: Some((2, 2)),
                cameras: 3,
                images: 3,
                depth_maps_present: 3,
                depth_maps_missing: 0,
                keypoints_missing: 0,
            },
            SequenceSummary {
                name: "train_open".into(),
                part: Some(SplitPart::Train),
                frames: 2,
                frame_range: Some((0, 1)),
                cameras: 3,
                images: 6,
                depth_maps_present: 6,
                depth_maps_missing: 0,
                keypoints_missing: 0,
            },
        ];
        assert_eq!(s.sequences, expected);
        assert_eq!((s.total_frames, s.total_images), (3, 9));
        let all_there = |present| FileCount {
            present,
            missing: 0,
            missing_examples: vec![],
        };
        assert_eq!(s.keypoints, all_there(3));
        assert_eq!(s.depth_maps, all_there(9));
        assert_eq!(s.scans, all_there(3));
        assert_eq!(s.invalid_joints.len(), JOINT_COUNT);
        for j in &s.invalid_joints {
            assert_eq!(j.name, JOINT_NAMES[j.joint]);
            assert_eq!(j.frames_read, 3);
            if j.joint == THUMB0 {
                assert_eq!(j.invalid_frames, 3);
                assert!(j.note.as_deref().unwrap().contains("never annotated"));
            } else {
                assert_eq!((j.invalid_frames, j.note.as_deref()), (0, None), "{j:?}");
            }
        }
        // All 9 maps read (fewer than 16); the hand is about 1000 mm from
        // every camera (sphere radius), within the hand's extent (150 mm).
        assert_eq!((s.depth.maps_read, s.depth.empty_maps), (9, 0));
        assert_eq!(s.depth.map_sizes, [SizeCount { size, count: 9 }]);
        let r = s.depth.range_mm.unwrap();
        assert!(r.min > 850.0 && r.max < 1150.0, "{r:?}");
        assert!(r.min < r.mean && r.mean < r.max, "{r:?}");
        assert!(
            s.depth.covered_pixels > 9 * 500,
            "{}",
            s.depth.covered_pixels
        );
        assert_eq!(
            (
                s.samples.train.candidate_samples,
                s.samples.train.kept_samples
            ),
            (6, 6)
        );
        assert_eq!(
            (
                s.samples.test.candidate_samples,
                s.samples.test.kept_samples
            ),
            (3, 3)
        );
        assert!(s.warnings.is_empty(), "{:?}", s.warnings);
        let json = serde_json::to_string(&s).unwrap();
        let back: DatasetSummary = serde_json::from_str(&json).unwrap();
        assert_eq!(back.sequences, s.sequences);

        // The depth range over a seeded subset of 4 maps lies inside the full one.
        let sub = inspect_dataset(
            &layout,
            SUBJECT,
            &split,
            &InspectConfig {
                depth_maps_to_read: 4,
                ..small_config()
            },
        )
        .unwrap();
        let rs = sub.depth.range_mm.unwrap();
        assert_eq!(sub.depth.maps_read, 4);
        assert!(rs.min >= r.min && rs.max <= r.max);

        // Intrinsics read for another size than the images: a warning.
        let s = inspect_dataset(&layout, SUBJECT, &split, &InspectConfig::default()).unwrap();
        assert_eq!(s.warnings.len(), 1, "{:?}", s.warnings);
        assert!(
            s.warnings[0].contains("167 x 256") && s.warnings[0].contains("334 x 512"),
            "{}",
            s.warnings[0]
        );
    }

    #[test]
    fn missing_files_and_uncalibrated_cameras_show_up() {
        let (_dir, layout, split) = tiny_dataset("missing");
        std::fs::remove_file(layout.depth_path(SUBJECT, 1, "400002")).unwrap();
        std::fs::remove_file(layout.keypoints_path(SUBJECT, 2)).unwrap();
        std::fs::remove_file(layout.scan_path(SUBJECT, 0)).unwrap();
        let extra = layout.image_path(SUBJECT, "train_open", "400099", 0);
        std::fs::create_dir_all(extra.parent().unwrap()).unwrap();
        std::fs::copy(
            layout.image_path(SUBJECT, "train_open", "400001", 0),
            &extra,
        )
        .unwrap();
        let s = inspect_dataset(&layout, SUBJECT, &split, &small_config()).unwrap();

        let train = &s.sequences[1];
        assert_eq!(train.name, "train_open");
        assert_eq!(
            (
                train.cameras,
                train.images,
                train.depth_maps_present,
                train.depth_maps_missing
            ),
            (4, 7, 5, 2)
        );
        assert_eq!(
            s.depth_maps.missing_examples,
            [
                PathBuf::from("annotations/depthmaps/subject_3/000001/depthmap400002.pkl"),
                PathBuf::from("annotations/depthmaps/subject_3/000000/depthmap400099.pkl"),
            ]
        );
        assert_eq!((s.depth_maps.present, s.depth_maps.missing), (8, 2));
        assert_eq!((s.keypoints.present, s.keypoints.missing), (2, 1));
        assert_eq!(
            s.keypoints.missing_examples,
            [PathBuf::from(
                "annotations/keypoints/subject_3/keypoints0002.pts"
            )]
        );
        assert_eq!(s.sequences[0].keypoints_missing, 1);
        assert_eq!(train.keypoints_missing, 0);
        assert_eq!((s.scans.present, s.scans.missing), (2, 1));
        assert_eq!(s.invalid_joints[THUMB0].invalid_frames, 2);
        assert_eq!(names(&s.cameras.with_images_but_not_calibrated), ["400099"]);
        assert_eq!(
            (
                s.samples.train.candidate_samples,
                s.samples.train.kept_samples,
                s.samples.train.skipped_missing_depth
            ),
            (6, 5, 1)
        );
        // The uncalibrated camera's folder is passed over, as training does.
        assert_eq!(
            (
                s.samples.train.skipped_other_camera_folders,
                s.samples.train.skipped_other_camera_images
            ),
            (1, 1)
        );
        assert_eq!(
            (
                s.samples.test.kept_samples,
                s.samples.test.skipped_missing_keypoints
            ),
            (0, 3)
        );
        let warnings = s.warnings.join("\n");
        assert!(
            warnings.contains("camera 400099 has images but is not in"),
            "{warnings}"
        );
        assert!(warnings.contains("1 of its 2 frames"), "{warnings}");
        assert_eq!(s.warnings.len(), 2, "{warnings}");

        // A sequence in neither split list and a split name without images.
        let odd = SplitConfig {
            train_sequences: vec!["train_open".into(), "nowhere".into()],
            test_sequences: vec![],
        };
        let s = inspect_dataset(&layout, SUBJECT, &odd, &small_config()).unwrap();
        let warnings = s.warnings.join("\n");
        assert!(
            warnings.contains("`nowhere` has no images folder"),
            "{warnings}"
        );
        assert!(
            warnings.contains("`test_wave` is in neither split list"),
            "{warnings}"
        );
        assert_eq!(s.sequences[0].part, None);

        // Without the depth requirement the sample of the deleted map is kept
        // and its depth cell is drawn as missing.
        let config = InspectConfig {
            requirements: SampleRequirements {
                depth: crate::layout::DepthRequirement::NotRequired,
                ..SampleRequirements::default()
            },
            ..small_config()
        };
        let ins = inspect(&layout, SUBJECT, &split, &config).unwrap();
        let sample = ins
            .samples
            .iter()
            .find(|s| s.frame == 1 && s.camera == "400002")
            .unwrap()
            .clone();
        let sheet = contact_sheet(&layout, SUBJECT, &[sample], &ins.cameras, &config).unwrap();
        let (x0, y0) = cell_origin(0, &config.sheet);
        assert_eq!(
            sheet.get_pixel(x0 + 256 + 128, y0 + 128).0,
            MISSING_DEPTH_COLOUR
        );
    }

    #[test]
    fn malformed_files_are_errors_naming_them() {
        let (_dir, layout, split) = tiny_dataset("garbage");
        let kp = layout.keypoints_path(SUBJECT, 1);
        std::fs::write(&kp, "0 1 2 three 1 1\n").unwrap();
        let e = inspect_dataset(&layout, SUBJECT, &split, &small_config())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("keypoints0001.pts:1:") && e.contains("`z`"),
            "{e}"
        );

        std::fs::write(layout.krt_path(), "400001\n1 0 0\nnot a number\n").unwrap();
        let e = inspect_dataset(&layout, SUBJECT, &split, &small_config())
            .unwrap_err()
            .to_string();
        assert!(e.contains("KRT_512:3:"), "{e}");
        std::fs::remove_file(layout.krt_path()).unwrap();
        let e = inspect_dataset(&layout, SUBJECT, &split, &small_config())
            .unwrap_err()
            .to_string();
        assert!(e.contains("KRT_512"), "{e}");

        let e = inspect_dataset(&layout, 8, &split, &small_config())
            .unwrap_err()
            .to_string();
        assert!(e.contains("KRT_512") || e.contains("subject_8"), "{e}");
    }

    #[test]
    fn contact_sheet_joints_land_on_the_hand() {
        let (_dir, layout, split) = tiny_dataset("sheet");
        let config = small_config();
        let ins = inspect(&layout, SUBJECT, &split, &config).unwrap();
        assert_eq!(ins.samples.len(), 9);
        let picked = pick_sheet_samples(&ins.samples, &ins.cameras, 3, 1);
        let seqs: BTreeSet<&str> = picked.iter().map(|s| s.sequence.as_str()).collect();
        assert_eq!(seqs.len(), 2, "spread over both sequences");
        let sheet = contact_sheet(&layout, SUBJECT, &picked, &ins.cameras, &config).unwrap();
        // 2 cells per row, 2 rows: 4 + 2 (512 + 4) by 4 + 2 (256 + 4).
        assert_eq!(sheet.dimensions(), (1036, 524));
        // The unused fourth cell is background.
        let (x3, y3) = cell_origin(3, &config.sheet);
        assert_eq!(sheet.get_pixel(x3 + 100, y3 + 100).0, SHEET_BACKGROUND);

        let r = config.sheet.joint_radius_px as f64;
        let mut checked = 0;
        let mut gaps = Vec::new();
        for (index, sample) in picked.iter().enumerate() {
            let camera = ins
                .cameras
                .iter()
                .find(|c| c.name == sample.camera)
                .unwrap();
            let (_, crop_from_image) = sample_crop(camera, &sample.joints, &config.sheet.crop);
            let p = joints_in_crop(camera, &sample.joints, &crop_from_image);
            let depth =
                read_depth_map(&layout.depth_path(SUBJECT, sample.frame, &camera.name)).unwrap();
            let depth_crop = warp_depth(
                &depth,
                &crop_from_image,
                config.sheet.crop.output,
                DepthInterpolation::Nearest,
            );
            let (x0, y0) = cell_origin(index, &config.sheet);
            for j in 0..JOINT_COUNT {
                let Some([u, v]) = p[j] else {
                    assert_eq!(j, THUMB0);
                    continue;
                };
                let (i, k) = (u.round() as u32, v.round() as u32);
                assert!(i < 256 && k < 256, "joint {j} inside the crop: {u} {v}");
                // Depth cell: the ray through a joint hits the hand. The
                // joints of the bundled rig lie inside the mesh; the tips
                // may sit on the silhouette, so they may use a 2-pixel
                // neighbourhood.
                let reach: i64 = if [0, 5, 9, 13, 17].contains(&j) { 2 } else { 0 };
                let covered = (-reach..=reach).any(|dy| {
                    (-reach..=reach).any(|dx| {
                        let (x, y) = (i as i64 + dx, k as i64 + dy);
                        (0..256).contains(&x)
                            && (0..256).contains(&y)
                            && sheet.get_pixel(x0 + 256 + x as u32, y0 + y as u32).0[0] > 0
                    })
                });
                assert!(
                    covered,
                    "sample {index}, joint {j}: background under the joint"
                );
                if reach == 0 {
                    // The surface seen is in front of the joint (the joint
                    // is inside the hand); another finger may occlude it, so
                    // only the median gap is bounded (below).
                    let z = camera.project(sample.joints.joints[j]).unwrap()[2];
                    let d = depth_crop.at(i as usize, k as usize) as f64;
                    assert!(d > 0.0 && d <= z + 1.0, "joint {j}: {d} vs {z}");
                    gaps.push(z - d);
                }
                // Image cell: a dot of the joint's finger colour, unless a
                // later-drawn dot covers its centre.
                let covered_later = (j + 1..JOINT_COUNT)
                    .any(|k2| p[k2].is_some_and(|q| (q[0] - u).hypot(q[1] - v) <= r + 2.0));
                if !covered_later {
                    assert_eq!(
                        sheet.get_pixel(x0 + i, y0 + k).0,
                        FINGER_COLOURS[finger_of(j)],
                        "sample {index}, joint {j}"
                    );
                }
                checked += 1;
            }
        }
        assert_eq!(checked, 3 * 21);
        // Most joints are seen through their own finger or palm: the median
        // gap (13 mm with this seed) is below a palm half thickness (20 mm),
        // not the hand's extent a misaligned depth crop would give.
        gaps.sort_by(f64::total_cmp);
        let median = gaps[gaps.len() / 2];
        assert!(median < 20.0, "median gap {median} mm: {gaps:?}");
    }

    fn sample(sequence: &str, frame: u32, camera: &str) -> Sample {
        Sample {
            sequence: sequence.into(),
            frame,
            camera: camera.into(),
            image: PathBuf::from(format!("{sequence}/{frame}/{camera}.jpg")),
            joints: JointAnnotation {
                joints: [[0.0; 3]; JOINT_COUNT],
                valid: [false; JOINT_COUNT],
            },
        }
    }

    fn camera(name: &str) -> CameraCalibration {
        CameraCalibration {
            name: name.into(),
            fx: 100.0,
            fy: 100.0,
            cx: 50.0,
            cy: 50.0,
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            position: [0.0; 3],
            width: 100,
            height: 100,
        }
    }

    #[test]
    fn picks_spread_over_sequences_and_repeat_for_a_seed() {
        let mut samples: Vec<Sample> = (0..5).map(|f| sample("a", f, "400001")).collect();
        samples.push(sample("b", 5, "400001"));
        samples.push(sample("c", 6, "400001"));
        samples.push(sample("c", 7, "400002"));
        samples.push(sample("c", 8, "400009")); // not calibrated: never picked
        let cams = [camera("400001"), camera("400002")];
        let mut orders = BTreeSet::new();
        for seed in 0..20 {
            let three = pick_sheet_samples(&samples, &cams, 3, seed);
            let seqs: BTreeSet<&str> = three.iter().map(|s| s.sequence.as_str()).collect();
            assert_eq!(seqs.len(), 3, "seed {seed}: one per sequence");
            assert_eq!(three, pick_sheet_samples(&samples, &cams, 3, seed));
            let all = pick_sheet_samples(&samples, &cams, 100, seed);
            let frames: BTreeSet<u32> = all.iter().map(|s| s.frame).collect();
            assert_eq!(frames, (0..8).collect(), "each eligible sample once");
            assert_eq!(all.len(), 8);
            orders.insert(all.iter().map(|s| s.frame).collect::<Vec<_>>());
        }
        assert!(orders.len() > 5, "seeds change the choice: {orders:?}");
        assert!(pick_sheet_samples(&samples, &cams, 0, 0).is_empty());
        assert!(pick_sheet_samples(&[], &cams, 4, 0).is_empty());
    }

    #[test]
    fn finger_colours_and_sheet_geometry() {
        let fingers: Vec<usize> = (0..JOINT_COUNT).map(finger_of).collect();
        assert_eq!(
            fingers,
            [
                0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4, 4, 4, 5
            ]
        );
        let sheet = SheetConfig {
            cells_per_row: 3,
            gap_px: 2,
            crop: CropConfig {
                output: ImageSize {
                    width: 10,
                    height: 8,
                },
                ..CropConfig::default()
            },
            ..SheetConfig::default()
        };
        // Cell 4: column 1, row 1: x = 2 + 1 * (20 + 2), y = 2 + 1 * (8 + 2).
        assert_eq!(cell_origin(4, &sheet), (24, 12));
        assert_eq!(sheet_size(4, &sheet), (2 + 3 * 22, 2 + 2 * 10));
        assert_eq!(sheet_size(2, &sheet), (2 + 2 * 22, 2 + 10));
        assert_eq!(sheet_size(0, &sheet), (2 + 22, 2 + 10));
    }

    #[test]
    fn skeleton_drawing_links_thumb1_to_the_wrist_when_thumb0_is_missing() {
        // Camera at the origin looking down +z; joints on the plane z = 100.
        let cam = camera("400001");
        let mut joints = JointAnnotation {
            joints: [[0.0; 3]; JOINT_COUNT],
            valid: [false; JOINT_COUNT],
        };
        // thumb1 (3) at pixel (20, 50), wrist at pixel (80, 50).
        joints.joints[3] = [-30.0, 0.0, 100.0];
        joints.joints[21] = [30.0, 0.0, 100.0];
        joints.valid[3] = true;
        joints.valid[21] = true;
        let identity: Affine2 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let mut img = image::RgbImage::new(100, 100);
        draw_skeleton(&mut img, &cam, &joints, &identity, 3);
        assert_eq!(img.get_pixel(50, 50).0, FINGER_COLOURS[0], "bone");
        assert_eq!(img.get_pixel(20, 50).0, FINGER_COLOURS[0], "thumb dot");
        assert_eq!(img.get_pixel(80, 50).0, FINGER_COLOURS[5], "wrist dot");
        assert_eq!(img.get_pixel(84, 50).0, [0, 0, 0], "rim");
        assert_eq!(img.get_pixel(50, 40).0, [0, 0, 0], "nothing else");
        let drawn = img.pixels().filter(|p| p.0 != [0, 0, 0]).count();
        // Two discs of radius 3 (29 pixel centres each) and the bone between.
        assert!(drawn > 2 * 29 && drawn < 2 * 29 + 61, "{drawn}");
    }

    #[test]
    fn png_round_trip() {
        let dir = TempDir::new("png");
        let img = image::RgbImage::from_fn(5, 3, |i, j| image::Rgb([i as u8 * 40, j as u8, 7]));
        let path = dir.0.join("sheet.png");
        write_png(&path, &img).unwrap();
        assert_eq!(read_rgb_image(&path).unwrap(), img);
    }
}

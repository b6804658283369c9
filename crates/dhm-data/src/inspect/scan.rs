//! The walk over one subject's files that fills a [`DatasetSummary`].

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use dhm_model::files::JOINT_NAMES;
use dhm_skin::rng::SplitMix64;

use super::*;
use crate::crop::ImageSize;
use crate::error::DataError;
use crate::keypoints::{Hand, JOINT_COUNT, THUMB0, read_keypoints};
use crate::krt::{CameraCalibration, KrtReadConfig, read_krt};
use crate::layout::{DatasetLayout, SampleRequirements, SplitConfig, SplitPart, read_rgb_image};
use crate::pickle::read_depth_map;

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

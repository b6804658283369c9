//! The contact sheet: hand crops with their joints beside the depth crops.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use dhm_skin::REFERENCE_PARENTS;
use dhm_skin::rng::SplitMix64;

use super::*;
use crate::crop::{
    Affine2, CropBox, CropConfig, DepthInterpolation, ImageSize, apply_affine, crop_affine,
    scale_crop_box, view_crop, warp_depth, warp_rgb,
};
use crate::error::DataError;
use crate::keypoints::{JOINT_COUNT, JointAnnotation};
use crate::krt::CameraCalibration;
use crate::layout::{DatasetLayout, Sample, read_rgb_image};
use crate::pickle::read_depth_map;
use dhm_raster::draw::{draw_disc, draw_line};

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
pub(super) fn sheet_size(cells: usize, sheet: &SheetConfig) -> (u32, u32) {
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
pub(super) fn draw_skeleton(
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

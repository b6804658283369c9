//! `dhm render`: render a posed hand from every colour camera of a reference
//! `KRT_512` file into reference-format depth maps and preview PNGs.

use std::path::Path;

use anyhow::{Context, Result};
use burn::tensor::{DType, Device};
use dhm_data::krt::{KrtReadConfig, read_krt};
use dhm_data::pickle::{PickleProtocol, write_depth_map};
use dhm_model::HandModel;
use dhm_raster::{Camera, Faces, RasterConfig, depth_png, render_depth_maps};

use crate::pose_request::{PoseRequest, pose_request};

use dhm_data::synth::camera_from_calibration;

/// What one render wrote.
#[derive(Debug, Clone)]
pub struct RenderedView {
    /// Camera name.
    pub camera: String,
    /// Number of covered pixels.
    pub covered_pixels: usize,
    /// Depth range of covered pixels (mm), if any.
    pub depth_range: Option<(f32, f32)>,
}

/// The whole command. Pixel centres follow `dhm_raster::PIXEL_CENTER`
/// (integer coordinates, as OpenCV and the reference calibrations).
pub fn run_render(
    hand_model: &Path,
    input: &Path,
    cameras: &Path,
    out: &Path,
    size: (u32, u32),
    device: &Device,
    dtype: DType,
) -> Result<Vec<RenderedView>> {
    let model = HandModel::load(hand_model)?;
    let req = PoseRequest::read(input, model.num_vertices())?;
    let posed = pose_request(&model, &req, device, dtype);
    let verts: Vec<f32> = posed
        .vertices
        .try_into_vec_as::<f32>()
        .context("read back vertices")?;
    anyhow::ensure!(
        verts.iter().all(|v| v.is_finite()),
        "{}: the posed vertices are not finite (values too large?)",
        input.display()
    );
    let verts: Vec<[f32; 3]> = verts.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let config = KrtReadConfig {
        image_width: size.0,
        image_height: size.1,
        ..KrtReadConfig::default()
    };
    let set = read_krt(cameras, &config)?;
    if set.dropped_non_colour > 0 {
        eprintln!(
            "dhm render: {} non-colour cameras (names not starting with 40) skipped",
            set.dropped_non_colour
        );
    }
    let cams: Vec<Camera> = set.cameras.iter().map(camera_from_calibration).collect();
    for (cam, calib) in cams.iter().zip(&set.cameras) {
        cam.validate()
            .with_context(|| format!("{}: camera {}", cameras.display(), calib.name))?;
    }
    let faces = Faces::new(model.faces().to_vec(), model.num_vertices())?;
    let maps = render_depth_maps(&verts, &faces, &cams, &RasterConfig::default());
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let mut views = Vec::new();
    for (map, calib) in maps.iter().zip(&set.cameras) {
        let pkl = out.join(format!("depthmap{}.pkl", calib.name));
        write_depth_map(&pkl, map, PickleProtocol::V2)?;
        let png = out.join(format!("depth{}.png", calib.name));
        dhm_model::atomic::write_atomic(&png, &depth_png(map)?)
            .with_context(|| format!("{}: cannot write", png.display()))?;
        let covered: Vec<f32> = map.depth.iter().copied().filter(|&d| d > 0.0).collect();
        let depth_range = (!covered.is_empty()).then(|| {
            (
                covered.iter().copied().fold(f32::INFINITY, f32::min),
                covered.iter().copied().fold(0.0, f32::max),
            )
        });
        views.push(RenderedView {
            camera: calib.name.clone(),
            covered_pixels: covered.len(),
            depth_range,
        });
    }
    // `read_krt` refuses a file without a colour camera; this keeps the
    // promise that a successful render wrote something.
    anyhow::ensure!(
        !views.is_empty(),
        "{}: no depth map written",
        cameras.display()
    );
    Ok(views)
}

//! A picture of the identity space: the decoder's hand at the zero pose
//! (wrist frame) at each subject's code and at the mean code, each row
//! beside the template in the same pose and coloured by its offset from
//! it.

use std::path::Path;

use anyhow::{Context, Result};
use burn::tensor::{Tensor, TensorData};
use dhm_skin::{Kernels, NUM_DOF, RootMode};
use image::RgbImage;

use super::{CODES_JSON, IdentityCodes, code_tensor};
use crate::backend::BackendKind;
use crate::loaded_run::LoadedRun;
use crate::mesh_view::{
    ComparisonConfig, ErrorScale, FramingConfig, frame_mesh, render_comparison,
};

/// Offsets of the colour scale's top (mm).
const OFFSET_SCALE_MM: f64 = 8.0;

/// The hand at the zero pose in the wrist frame of `loaded`'s decoder at
/// `code` (`None`: the template, no correctives).
fn rest_hand(loaded: &LoadedRun, code: Option<&[f64]>) -> Vec<[f64; 3]> {
    let decoder = match code {
        Some(c) => loaded
            .model
            .decoder
            .with_identity_code(code_tensor(c, &loaded.device)),
        None => loaded
            .model
            .decoder
            .clone()
            .without_correctives(dhm_model::nn::CorrectiveSwitches::all()),
    };
    let theta = Tensor::<2>::from_data(
        TensorData::new(vec![0.0f32; NUM_DOF], [1, NUM_DOF]),
        &loaded.device,
    );
    let model = dhm_model::DeepHandMesh {
        encoder: loaded.model.encoder.clone(),
        decoder,
    };
    let pred = model.decode(
        &loaded.hand.rig,
        theta,
        RootMode::Identity,
        Kernels::Tensor,
        None,
    );
    let v = pred
        .hand
        .vertices
        .into_data()
        .try_into_vec_as::<f64>()
        .expect("float data");
    v.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect()
}

/// Writes `png`: one row per code of the run `run` (its subjects and their
/// mean), each the rest hand at that code, the template, and the hand
/// coloured by its distance from the template (0-8 mm).
pub fn identity_space_png(run: &Path, png: &Path, backend: BackendKind) -> Result<()> {
    let codes = IdentityCodes::read(&run.join(CODES_JSON))?;
    let loaded = LoadedRun::load_networks(run, backend)?;
    let template = rest_hand(&loaded, None);
    let faces = loaded.faces().to_vec();
    let camera = frame_mesh(
        &template,
        &FramingConfig {
            width: 220,
            height: 220,
            elevation_deg: 90.0,
            ..FramingConfig::default()
        },
    )
    .map_err(|e| anyhow::anyhow!("framing the template: {e}"))?;
    let mut rows: Vec<(String, Vec<f64>)> = codes
        .subjects
        .iter()
        .zip(&codes.codes)
        .map(|(s, c)| (format!("subject {s}"), c.clone()))
        .collect();
    if codes.codes.len() > 1 {
        rows.push(("mean code".to_string(), codes.mean()));
    }
    let mut images = Vec::new();
    for (title, code) in &rows {
        let verts = rest_hand(&loaded, Some(code));
        let offsets: Vec<f64> = verts
            .iter()
            .zip(&template)
            .map(|(a, b)| {
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
            })
            .collect();
        let config = ComparisonConfig {
            error_scale: ErrorScale::Fixed {
                max_mm: OFFSET_SCALE_MM,
            },
            titles: [title.clone(), "template".into(), "offset (mm)".into()],
            ..ComparisonConfig::default()
        };
        let (img, _) = render_comparison(
            &verts, &faces, &offsets, &template, &faces, &camera, &config,
        )
        .map_err(|e| anyhow::anyhow!("{title}: {e}"))?;
        images.push(img);
    }
    let width = images
        .iter()
        .map(RgbImage::width)
        .max()
        .context("no codes")?;
    let height: u32 = images.iter().map(RgbImage::height).sum();
    let mut sheet = RgbImage::from_pixel(width, height, image::Rgb([255, 255, 255]));
    let mut y = 0;
    for img in &images {
        image::imageops::replace(&mut sheet, img, 0, i64::from(y));
        y += img.height();
    }
    let bytes =
        dhm_raster::rgb_png(&sheet).map_err(|e| anyhow::anyhow!("{}: {e}", png.display()))?;
    dhm_model::atomic::write_atomic(png, &bytes)?;
    Ok(())
}

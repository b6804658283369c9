//! The texture consistency loss end to end: a textured surface seen by
//! three cameras of different gain and colour balance, its mesh slid over
//! the skin by a known in-plane shift, and gradient steps on `L_tex` alone
//! (unwrapping, blur, patch normalisation, the vertex gradient through the
//! bilinear samples and the projection) bring the shift back to zero.

use std::sync::Arc;

use burn::tensor::{Device, Tensor, TensorData};
use dhm_losses::texture::TextureLossConfig;
use dhm_raster::texture::{
    ColorImage, ImageView, TexelMap, UnwrapConfig, mean_texture, unwrap_texture,
};
use dhm_raster::{Albedo, Camera, Faces, Intrinsics, RasterConfig, ShadeConfig, UvTexture};
use dhm_train::step::{TextureInputs, texture_term};

const N: usize = 16;
const HALF: f32 = 20.0;
const Z: f32 = 200.0;

/// A gently bumped `N x N` grid over `[-HALF, HALF]^2` at depth `Z`,
/// facing `-z`, with UVs from its position.
fn grid() -> (Vec<[f32; 3]>, Faces, Vec<[f32; 2]>, Vec<[u32; 3]>) {
    let (mut verts, mut uvs) = (Vec::new(), Vec::new());
    for j in 0..=N {
        for i in 0..=N {
            let (s, t) = (i as f32 / N as f32, j as f32 / N as f32);
            let bump = 2.0 * (3.0 * s).sin() * (2.0 * t).cos();
            verts.push([-HALF + 2.0 * HALF * s, -HALF + 2.0 * HALF * t, Z - bump]);
            uvs.push([s, t]);
        }
    }
    let id = |i: usize, j: usize| (j * (N + 1) + i) as u32;
    let mut faces = Vec::new();
    for j in 0..N {
        for i in 0..N {
            faces.push([id(i, j), id(i, j + 1), id(i + 1, j)]);
            faces.push([id(i + 1, j), id(i, j + 1), id(i + 1, j + 1)]);
        }
    }
    let nv = verts.len();
    (verts, Faces::new(faces.clone(), nv).unwrap(), uvs, faces)
}

fn camera(campos: [f64; 3]) -> Camera {
    Camera::look_at(
        Intrinsics {
            fx: 500.0,
            fy: 500.0,
            cx: 80.0,
            cy: 80.0,
        },
        campos,
        [0.0, 0.0, Z as f64],
        [0.0, 1.0, 0.0],
        160,
        160,
    )
    .unwrap()
}

/// A skin-like pattern: blobs of a few millimetres (the texture spans
/// 40 mm).
fn pattern(size: u32) -> ColorImage {
    let rgb = (0..size * size)
        .map(|t| {
            let (x, y) = (
                (t % size) as f32 / size as f32 * 40.0,
                (t / size) as f32 / size as f32 * 40.0,
            );
            let v = 0.5
                + 0.2 * (0.9 * x + 0.3 * y).sin()
                + 0.15 * (0.4 * x - 1.1 * y).cos()
                + 0.1 * (1.7 * x + 1.3 * y).sin();
            [v, 0.8 * v + 0.1, 0.6 * v + 0.15]
        })
        .collect();
    ColorImage {
        width: size,
        height: size,
        rgb,
    }
}

#[test]
fn gradient_steps_on_the_texture_loss_undo_a_slide_over_the_skin() {
    let (verts, faces, uvs, face_uvs) = grid();
    let albedo = Albedo::Texture(Arc::new(UvTexture {
        uvs: uvs.clone(),
        face_uvs: face_uvs.clone(),
        image: pattern(256),
    }));
    let cameras = [
        camera([0.0, 0.0, 0.0]),
        camera([40.0, 10.0, 10.0]),
        camera([-30.0, -25.0, 15.0]),
    ];
    // Each camera its own gain and colour bias.
    let responses = [
        (1.0, [0.0, 0.0, 0.0]),
        (0.8, [0.05, 0.0, -0.03]),
        (1.15, [-0.04, 0.02, 0.0]),
    ];
    let images: Vec<ColorImage> = cameras
        .iter()
        .zip(responses)
        .map(|(cam, (gain, bias))| {
            let frag = dhm_raster::rasterize(&verts, &faces, cam, &RasterConfig::default());
            let shaded = dhm_raster::shade(
                &verts,
                &faces,
                cam,
                &frag,
                &ShadeConfig {
                    albedo: albedo.clone(),
                    ambient: 1.0,
                    ..ShadeConfig::default()
                },
                None,
            )
            .unwrap();
            let mut img = ColorImage::from_rgb8(&shaded);
            for c in &mut img.rgb {
                for k in 0..3 {
                    c[k] = (gain * c[k] + bias[k]).clamp(0.0, 1.0);
                }
            }
            img
        })
        .collect();
    let views: Vec<ImageView> = cameras
        .iter()
        .zip(&images)
        .map(|(camera, image)| ImageView { camera, image })
        .collect();
    let map = TexelMap::new(&uvs, &face_uvs, 96).unwrap();
    let unwrap = UnwrapConfig::default();
    // T*: every view of the true surface.
    let reference = mean_texture(
        &views
            .iter()
            .map(|&v| unwrap_texture(&verts, &faces, &map, v, &unwrap))
            .collect::<Vec<_>>(),
    );
    let target: Vec<[f64; 3]> = reference.rgb.iter().map(|c| c.map(f64::from)).collect();
    let loss = TextureLossConfig::default();
    let batch_views = vec![views.clone()];
    let inputs = TextureInputs {
        faces: &faces,
        map: &map,
        views: &batch_views,
        target: &target,
        target_valid: &reference.visible,
        loss: &loss,
        unwrap: &unwrap,
        weight: 1.0,
    };
    let device = Device::flex().autodiff();
    let flat: Vec<f32> = verts.iter().flatten().copied().collect();
    let base = Tensor::<3>::from_data(TensorData::new(flat, [1, verts.len(), 3]), &device);
    let value_and_grad = |shift: [f32; 2]| {
        let s = Tensor::<3>::from_data(
            TensorData::new(vec![shift[0], shift[1], 0.0], [1, 1, 3]),
            &device,
        )
        .require_grad();
        let l = texture_term(base.clone() + s.clone(), &inputs).expect("views count");
        let v = l.clone().into_data().try_into_vec_as::<f64>().unwrap()[0];
        let g = s
            .grad(&l.backward())
            .unwrap()
            .into_data()
            .try_into_vec_as::<f64>()
            .unwrap();
        (v, [g[0], g[1]])
    };
    let (at_truth, _) = value_and_grad([0.0, 0.0]);
    let mut shift = [1.5f32, -1.0];
    let (start, _) = value_and_grad(shift);
    assert!(
        start > at_truth + 0.05,
        "the slide shows in L_tex: {start} vs {at_truth}"
    );
    // Normalised gradient steps, 0.2 mm shrinking to ~0.02 mm.
    let mut step = 0.2f64;
    for _ in 0..40 {
        let (_, g) = value_and_grad(shift);
        let norm = (g[0] * g[0] + g[1] * g[1]).sqrt().max(1e-12);
        shift[0] -= (step * g[0] / norm) as f32;
        shift[1] -= (step * g[1] / norm) as f32;
        step *= 0.94;
    }
    let (end, _) = value_and_grad(shift);
    let left = ((shift[0] * shift[0] + shift[1] * shift[1]) as f64).sqrt();
    eprintln!(
        "L_tex {start:.4} -> {end:.4} (truth {at_truth:.4}); shift left {shift:?} ({left:.3} mm)"
    );
    assert!(left < 0.25, "shift left {shift:?} ({left:.3} mm of 1.80)");
    assert!(end < start, "{end} vs {start}");
}

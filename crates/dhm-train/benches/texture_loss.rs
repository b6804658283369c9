//! The texture consistency loss against the depth loss of the same batch,
//! on the bundled 12.5k-vertex template, CPU (flex) backend:
//! - `texture_loss` (B = 8, C_out = 4 views of 256 x 256, T = 256 x 256):
//!   unwrapping every view into the texture, the blurred per-patch
//!   normalised L1 against a reference texture, and the vertex gradient
//!   read back;
//! - `depth_loss` (B = 8, 4 views of 96 x 96, the default preset's): the
//!   training path of the depth loss (`render_depth_pixel_objective`,
//!   smooth L1 against a target map), gradient read back.
//!
//! Run: `cargo bench -p dhm-train --bench texture_loss`

use std::sync::{Arc, OnceLock};

use burn::tensor::{Device, Tensor, TensorData};
use dhm_data::synth::{SynthRng, skin_texture};
use dhm_losses::smooth_l1_and_derivative;
use dhm_losses::texture::{TextureLossConfig, texture_consistency_loss};
use dhm_model::{HandModel, bundled_hand_model_dir};
use dhm_raster::texture::{
    ColorImage, ImageView, TexelMap, UnwrapConfig, UnwrappedTexture, unwrap_texture,
    unwrap_texture_objective,
};
use dhm_raster::{
    Albedo, Camera, Faces, RasterConfig, ShadeConfig, UvTexture, render_depth_batch,
    render_depth_pixel_objective,
};
use dhm_train::mesh_view::look_at_camera;

const B: usize = 8;
const C: usize = 4;
const TEXTURE: u32 = 256;

fn main() {
    if std::env::var_os("DHM_DEFAULT_MALLOC").is_none() {
        dhm_train::alloc::tune_allocator_for_tensors();
    }
    fixture();
    divan::main();
}

struct Fixture {
    faces: Faces,
    /// `[B * V]` the batch's meshes.
    verts: Vec<[f32; 3]>,
    map: TexelMap,
    /// `[B][C]` 256 x 256 views and their images.
    cameras: Vec<Vec<Camera>>,
    images: Vec<Vec<ColorImage>>,
    /// The reference texture and where it is known.
    target: Vec<[f64; 3]>,
    target_valid: Vec<bool>,
    /// `[B][C]` 96 x 96 depth views and target depth.
    depth_cameras: Vec<Vec<Camera>>,
    depth_target: Vec<f32>,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let hm = HandModel::load(&bundled_hand_model_dir()).unwrap();
        let rig = hm.rig_data();
        let nv = rig.template_vertices.len();
        let faces = Faces::new(hm.faces().to_vec(), nv).unwrap();
        let files = hm.files();
        let uvs: Vec<[f32; 2]> = files.uvs.iter().map(|p| p.map(|x| x as f32)).collect();
        let image = skin_texture(
            rig,
            hm.faces(),
            &uvs,
            &files.face_uvs,
            [210, 160, 140],
            1024,
            &mut SynthRng::new(1, 1),
        )
        .unwrap();
        let albedo = Albedo::Texture(Arc::new(UvTexture {
            uvs: uvs.clone(),
            face_uvs: files.face_uvs.clone(),
            image,
        }));
        let map = TexelMap::new(&uvs, &files.face_uvs, TEXTURE).unwrap();
        let mut centre = [0.0; 3];
        for p in &rig.template_vertices {
            for d in 0..3 {
                centre[d] += p[d] / nv as f64;
            }
        }
        let mut verts = Vec::with_capacity(B * nv);
        for b in 0..B {
            let shift = [b as f64 * 1.5, -(b as f64), 0.5 * b as f64];
            verts.extend(
                rig.template_vertices
                    .iter()
                    .map(|p| std::array::from_fn(|d| (p[d] + shift[d]) as f32)),
            );
        }
        let view = |b: usize, c: usize, size: u32| {
            let azimuth = 90.0 * c as f64 + 10.0 * b as f64;
            look_at_camera(centre, 450.0, azimuth, 20.0, size, size, 32.0).unwrap()
        };
        let cameras: Vec<Vec<Camera>> = (0..B)
            .map(|b| (0..C).map(|c| view(b, c, 256)).collect())
            .collect();
        let shade = ShadeConfig {
            albedo,
            ambient: 0.3,
            ..ShadeConfig::default()
        };
        let images: Vec<Vec<ColorImage>> = (0..B)
            .map(|b| {
                let vb = &verts[b * nv..(b + 1) * nv];
                cameras[b]
                    .iter()
                    .map(|cam| {
                        let frag = dhm_raster::rasterize(vb, &faces, cam, &RasterConfig::default());
                        let img = dhm_raster::shade(vb, &faces, cam, &frag, &shade, None).unwrap();
                        ColorImage::from_rgb8(&img)
                    })
                    .collect()
            })
            .collect();
        // The reference: sample 0's first view, unwrapped.
        let reference: UnwrappedTexture = unwrap_texture(
            &verts[..nv],
            &faces,
            &map,
            ImageView {
                camera: &cameras[0][0],
                image: &images[0][0],
            },
            &UnwrapConfig::default(),
        );
        let target = reference.rgb.iter().map(|c| c.map(f64::from)).collect();
        let depth_cameras: Vec<Vec<Camera>> = (0..B)
            .map(|b| (0..C).map(|c| view(b, c, 96)).collect())
            .collect();
        let shifted: Vec<[f32; 3]> = verts.iter().map(|p| [p[0] + 2.0, p[1], p[2]]).collect();
        let depth_target =
            render_depth_batch(&shifted, &faces, &depth_cameras, &RasterConfig::default());
        Fixture {
            faces,
            verts,
            map,
            cameras,
            images,
            target,
            target_valid: reference.visible,
            depth_cameras,
            depth_target,
        }
    })
}

fn verts_tensor(f: &Fixture, device: &Device) -> Tensor<3> {
    let flat: Vec<f32> = f.verts.iter().flatten().copied().collect();
    let nv = f.verts.len() / B;
    Tensor::<3>::from_data(TensorData::new(flat, [B, nv, 3]), device)
}

/// L_tex of B = 8 meshes, 4 views each, T = 256: forward and backward.
#[divan::bench(sample_count = 10, sample_size = 1)]
fn texture_loss(bencher: divan::Bencher) {
    texture_loss_with(bencher, &UnwrapConfig::default());
}

fn texture_loss_with(bencher: divan::Bencher, unwrap: &UnwrapConfig) {
    let f = fixture();
    let device = Device::flex().autodiff();
    let base = verts_tensor(f, &device);
    let views: Vec<Vec<ImageView>> = f
        .cameras
        .iter()
        .zip(&f.images)
        .map(|(cams, imgs)| {
            cams.iter()
                .zip(imgs)
                .map(|(camera, image)| ImageView { camera, image })
                .collect()
        })
        .collect();
    let config = TextureLossConfig::default();
    let objective = |_: usize, _: usize, t: &UnwrappedTexture| {
        let rgb: Vec<[f64; 3]> = t.rgb.iter().map(|c| c.map(f64::from)).collect();
        texture_consistency_loss(
            &rgb,
            &t.visible,
            &f.target,
            &f.target_valid,
            TEXTURE as usize,
            &config,
        )
    };
    bencher.bench(|| {
        let x = base.clone().detach().require_grad();
        let out = unwrap_texture_objective(x.clone(), &f.faces, &f.map, &views, unwrap, &objective);
        let grads = out.sum.backward();
        x.grad(&grads).unwrap().into_data()
    });
}

/// The depth loss of the same batch (4 views of 96 x 96): forward and
/// backward, as training runs it.
#[divan::bench(sample_count = 10, sample_size = 1)]
fn depth_loss(bencher: divan::Bencher) {
    let f = fixture();
    let device = Device::flex().autodiff();
    let base = verts_tensor(f, &device);
    let phi = |p: usize, d: f32| {
        let t = f.depth_target[p];
        (t != 0.0).then(|| smooth_l1_and_derivative(d as f64 - t as f64, 1.0))
    };
    bencher.bench(|| {
        let x = base.clone().detach().require_grad();
        let out = render_depth_pixel_objective(
            x.clone(),
            &f.faces,
            &f.depth_cameras,
            &RasterConfig::default(),
            &phi,
        );
        let grads = out.sum.backward();
        x.grad(&grads).unwrap().into_data()
    });
}

/// `texture_loss` with the visibility z-buffer at half the image's size
/// (`UnwrapConfig::visibility_scale = 2`, depth tolerance 2 mm).
#[divan::bench(sample_count = 10, sample_size = 1)]
fn texture_loss_half_size_visibility(bencher: divan::Bencher) {
    texture_loss_with(
        bencher,
        &UnwrapConfig {
            visibility_scale: 2,
            depth_tolerance_mm: 2.0,
            ..UnwrapConfig::default()
        },
    );
}

/// The unwrapping alone (the same 32 views, no loss, no gradient): how
/// much of `texture_loss` the z-buffer and the texel samples take.
#[divan::bench(sample_count = 10, sample_size = 1)]
fn texture_unwrap_only(bencher: divan::Bencher) {
    let f = fixture();
    let nv = f.verts.len() / B;
    bencher.bench(|| {
        let mut seen = 0usize;
        for b in 0..B {
            for c in 0..C {
                let t = unwrap_texture(
                    &f.verts[b * nv..(b + 1) * nv],
                    &f.faces,
                    &f.map,
                    ImageView {
                        camera: &f.cameras[b][c],
                        image: &f.images[b][c],
                    },
                    &UnwrapConfig::default(),
                );
                seen += t.visible.iter().filter(|&&v| v).count();
            }
        }
        seen
    });
}

//! Where the texture consistency loss spends its time, per view, on one
//! thread: the z-buffer, the texel samples, and the loss with its texel
//! gradient. `cargo run --release -p dhm-train --example profile_texture`

use std::time::Instant;

use dhm_data::synth::{SynthRng, skin_texture};
use dhm_losses::texture::{TextureLossConfig, texture_consistency_loss};
use dhm_model::{HandModel, bundled_hand_model_dir};
use dhm_raster::texture::{ColorImage, ImageView, TexelMap, UnwrapConfig, unwrap_texture};
use dhm_raster::{Albedo, Faces, RasterConfig, ShadeConfig, UvTexture};
use dhm_train::mesh_view::look_at_camera;

fn main() {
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
    let albedo = Albedo::Texture(std::sync::Arc::new(UvTexture {
        uvs: uvs.clone(),
        face_uvs: files.face_uvs.clone(),
        image,
    }));
    let verts: Vec<[f32; 3]> = rig
        .template_vertices
        .iter()
        .map(|p| p.map(|x| x as f32))
        .collect();
    let mut centre = [0.0; 3];
    for p in &rig.template_vertices {
        for d in 0..3 {
            centre[d] += p[d] / nv as f64;
        }
    }
    let map = TexelMap::new(&uvs, &files.face_uvs, 256).unwrap();
    let n = 32;
    let cams: Vec<_> = (0..n)
        .map(|c| look_at_camera(centre, 450.0, 45.0 * c as f64, 20.0, 256, 256, 32.0).unwrap())
        .collect();
    let imgs: Vec<ColorImage> = cams
        .iter()
        .map(|cam| {
            let frag = dhm_raster::rasterize(&verts, &faces, cam, &RasterConfig::default());
            ColorImage::from_rgb8(
                &dhm_raster::shade(
                    &verts,
                    &faces,
                    cam,
                    &frag,
                    &ShadeConfig {
                        albedo: albedo.clone(),
                        ..Default::default()
                    },
                    None,
                )
                .unwrap(),
            )
        })
        .collect();
    let t = Instant::now();
    for cam in &cams {
        std::hint::black_box(dhm_raster::rasterize(
            &verts,
            &faces,
            cam,
            &RasterConfig::default(),
        ));
    }
    eprintln!(
        "rasterize 256^2: {:.3} ms/view",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
    let t = Instant::now();
    let mut texs = Vec::new();
    for (cam, img) in cams.iter().zip(&imgs) {
        texs.push(unwrap_texture(
            &verts,
            &faces,
            &map,
            ImageView {
                camera: cam,
                image: img,
            },
            &UnwrapConfig::default(),
        ));
    }
    eprintln!(
        "unwrap (z-buffer + texels): {:.3} ms/view; seen {} texels of {} covered",
        t.elapsed().as_secs_f64() * 1e3 / n as f64,
        texs[0].visible.iter().filter(|&&v| v).count(),
        map.covered()
    );
    let target: Vec<[f64; 3]> = texs[0].rgb.iter().map(|c| c.map(f64::from)).collect();
    let cfg = TextureLossConfig::default();
    let t = Instant::now();
    for tex in &texs {
        let rgb: Vec<[f64; 3]> = tex.rgb.iter().map(|c| c.map(f64::from)).collect();
        std::hint::black_box(texture_consistency_loss(
            &rgb,
            &tex.visible,
            &target,
            &texs[0].visible,
            256,
            &cfg,
        ));
    }
    eprintln!(
        "loss + texel gradient: {:.3} ms/view",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
}

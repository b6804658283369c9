//! Readers and crop warps at the sizes of one training sample: a 334 x 512
//! input image warped to 256 x 256, 512 x 334 depth maps (6 views per
//! sample), a 12.5k-vertex / 25k-triangle scan; the input augmentation at
//! the default (128) and paper (256) crop sizes.

use std::path::Path;

use dhm_data::augment::{Augmentation, augment_chw};
use dhm_data::crop::{CropBox, DepthInterpolation, ImageSize, crop_affine, warp_depth, warp_rgb};
use dhm_data::pickle::{PickleProtocol, numpy_pickle_f32, parse_numpy_pickle};
use dhm_data::ply::{PlyFormat, TriangleMesh, format_ply, parse_ply};
use dhm_raster::DepthMap;

fn main() {
    divan::main();
}

const OUT: ImageSize = ImageSize {
    width: 256,
    height: 256,
};
const BOX: CropBox = CropBox {
    x_min: 80.5,
    y_min: 150.25,
    x_max: 260.0,
    y_max: 390.0,
};

fn depth() -> DepthMap {
    let (w, h) = (334, 512);
    DepthMap {
        width: w,
        height: h,
        depth: (0..w * h)
            .map(|i| {
                if (i % w) > 100 && (i % w) < 250 {
                    800.0 + (i % 97) as f32
                } else {
                    0.0
                }
            })
            .collect(),
    }
}

#[divan::bench]
fn warp_rgb_334x512_to_256(bencher: divan::Bencher) {
    let img = image::RgbImage::from_fn(334, 512, |i, j| {
        image::Rgb([(i % 256) as u8, (j % 256) as u8, 9])
    });
    let a = crop_affine(&BOX, OUT);
    bencher.bench(|| warp_rgb(divan::black_box(&img), &a, OUT));
}

#[divan::bench(args = [128, 256])]
fn augment_input_crop(bencher: divan::Bencher, side: u32) {
    let size = ImageSize {
        width: side,
        height: side,
    };
    let n = (side * side) as usize;
    let img: Vec<f32> = (0..3 * n).map(|i| (i % 251) as f32 / 251.0).collect();
    let draw = Augmentation::standard().draw(3, 17, 5, size);
    bencher.bench(|| augment_chw(divan::black_box(&img), size, &draw));
}

#[divan::bench(args = [DepthInterpolation::BilinearIfAllValid, DepthInterpolation::Nearest])]
fn warp_depth_334x512_to_256(bencher: divan::Bencher, mode: DepthInterpolation) {
    let d = depth();
    let a = crop_affine(&BOX, OUT);
    bencher.bench(|| warp_depth(divan::black_box(&d), &a, OUT, mode));
}

#[divan::bench(args = [PickleProtocol::V2, PickleProtocol::V4])]
fn read_depth_pickle_512x334(bencher: divan::Bencher, protocol: PickleProtocol) {
    let d = depth();
    let bytes = numpy_pickle_f32(d.height as usize, d.width as usize, &d.depth, protocol);
    bencher.bench(|| parse_numpy_pickle(Path::new("bench.pkl"), divan::black_box(&bytes)).unwrap());
}

fn scan() -> TriangleMesh {
    // 112 x 112 grid: 12,544 vertices, 24,642 triangles
    let n = 112u32;
    let positions = (0..n * n)
        .map(|k| {
            [
                (k % n) as f64 * 1.5,
                (k / n) as f64 * 1.5,
                ((k % 13) as f64).sin(),
            ]
        })
        .collect();
    let mut triangles = Vec::new();
    for y in 0..n - 1 {
        for x in 0..n - 1 {
            let a = y * n + x;
            triangles.push([a, a + 1, a + n]);
            triangles.push([a + 1, a + n + 1, a + n]);
        }
    }
    TriangleMesh {
        positions,
        triangles,
    }
}

#[divan::bench(args = [PlyFormat::BinaryLittleEndian, PlyFormat::Ascii])]
fn read_ply_12k_vertices(bencher: divan::Bencher, format: PlyFormat) {
    let bytes = format_ply(&scan(), None, format);
    bencher.bench(|| parse_ply(Path::new("bench.ply"), divan::black_box(&bytes)).unwrap());
}

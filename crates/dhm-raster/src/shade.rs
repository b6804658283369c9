//! Preview shading from [`Fragments`] and PNG output.
//!
//! Lambert with a head light (a point light at the camera centre),
//! two-sided, plus an ambient term. Not differentiable; for previews only.

use image::{ImageEncoder, RgbImage};
use serde::{Deserialize, Serialize};

use crate::RasterError;
use crate::camera::Camera;
use crate::grad::{cross3, dot3, sub3};
use crate::mesh::Faces;
use crate::raster::{DepthMap, Fragments, NO_FACE};
use crate::texture::ColorImage;

/// Surface colour.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Albedo {
    /// One colour everywhere (RGB8).
    Flat([u8; 3]),
    /// Per-vertex RGB in `[0, 1]`, `[V]`, interpolated with the barycentrics.
    PerVertex(Vec<[f32; 3]>),
    /// A UV texture, sampled bilinearly at the interpolated texture
    /// coordinate (not serialised).
    #[serde(skip)]
    Texture(std::sync::Arc<UvTexture>),
}

/// A texture image with the mesh's texture coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct UvTexture {
    /// `[T]` texture coordinates (`v` up, as in OBJ).
    pub uvs: Vec<[f32; 2]>,
    /// `[F]` per face of the mesh, its corners' indices into `uvs`.
    pub face_uvs: Vec<[u32; 3]>,
    /// The texture (`[0, 1]` RGB; row 0 at `v = 1`).
    pub image: ColorImage,
}

impl UvTexture {
    /// The colour at texture coordinate `uv`: bilinear between texel
    /// centres (texel `(x, y)` at `((x + 0.5) / W, 1 - (y + 0.5) / H)`),
    /// clamped at the borders.
    pub fn sample(&self, uv: [f64; 2]) -> [f64; 3] {
        let img = &self.image;
        let (w, h) = (img.width as f64, img.height as f64);
        let x = (uv[0] * w - 0.5).clamp(0.0, w - 1.0);
        let y = ((1.0 - uv[1]) * h - 0.5).clamp(0.0, h - 1.0);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = (
            (x0 + 1).min(img.width as usize - 1),
            (y0 + 1).min(img.height as usize - 1),
        );
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let p = |x, y| img.at(x, y).map(f64::from);
        let (p00, p10, p01, p11) = (p(x0, y0), p(x1, y0), p(x0, y1), p(x1, y1));
        std::array::from_fn(|c| {
            let top = p00[c] + fx * (p10[c] - p00[c]);
            let bottom = p01[c] + fx * (p11[c] - p01[c]);
            top + fy * (bottom - top)
        })
    }
}

/// Which normal the light sees.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum ShadingNormals {
    /// The face normal (faceted look).
    Flat,
    /// Area-weighted vertex normals interpolated with the barycentrics.
    #[default]
    Smooth,
}

/// Preview shading settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShadeConfig {
    /// Surface colour; default a flat skin tone.
    pub albedo: Albedo,
    /// Ambient fraction in `[0, 1]`; default 0.2.
    pub ambient: f32,
    /// Normals; default smooth.
    pub normals: ShadingNormals,
}

/// A flat skin tone (RGB8).
pub const SKIN_COLOR: [u8; 3] = [224, 172, 150];

impl Default for ShadeConfig {
    fn default() -> Self {
        ShadeConfig {
            albedo: Albedo::Flat(SKIN_COLOR),
            ambient: 0.2,
            normals: ShadingNormals::Smooth,
        }
    }
}

fn f64v(p: [f32; 3]) -> [f64; 3] {
    [p[0] as f64, p[1] as f64, p[2] as f64]
}

fn normalize(a: [f64; 3]) -> [f64; 3] {
    let l = dot3(a, a).sqrt();
    if l > 0.0 { a.map(|x| x / l) } else { a }
}

/// Shades the fragments of one view into an RGB8 image; uncovered pixels
/// take the background image (or black).
///
/// # Shapes
/// - verts: `[V]` world (mm); fragments: `[H][W]` of `camera`;
/// - background: `W x H` if given; `Albedo::PerVertex`: `[V]`.
pub fn shade(
    verts: &[[f32; 3]],
    faces: &Faces,
    camera: &Camera,
    fragments: &Fragments,
    config: &ShadeConfig,
    background: Option<&RgbImage>,
) -> Result<RgbImage, RasterError> {
    assert_eq!(verts.len(), faces.num_verts(), "verts: expected [V]");
    let (w, h) = (fragments.width, fragments.height);
    assert!(
        camera.width == w && camera.height == h,
        "fragments: expected the camera's {}x{}",
        camera.width,
        camera.height
    );
    if let Albedo::PerVertex(c) = &config.albedo
        && c.len() != verts.len()
    {
        return Err(RasterError::BufferSize {
            what: "albedo per-vertex colours",
            expected: verts.len(),
            got: c.len(),
        });
    }
    if let Albedo::Texture(t) = &config.albedo {
        if t.face_uvs.len() != faces.len() {
            return Err(RasterError::BufferSize {
                what: "albedo texture face uvs",
                expected: faces.len(),
                got: t.face_uvs.len(),
            });
        }
        if let Some(k) = t
            .face_uvs
            .iter()
            .flatten()
            .find(|&&k| k as usize >= t.uvs.len())
        {
            return Err(RasterError::InvalidTexture {
                field: "face_uvs",
                reason: format!(
                    "index {k}, but there are {} texture coordinates",
                    t.uvs.len()
                ),
            });
        }
        if t.image.width == 0
            || t.image.height == 0
            || t.image.rgb.len() != (t.image.width * t.image.height) as usize
        {
            return Err(RasterError::BufferSize {
                what: "albedo texture pixels",
                expected: (t.image.width * t.image.height) as usize,
                got: t.image.rgb.len(),
            });
        }
    }
    let mut img = match background {
        Some(bg) => {
            if bg.width() != w || bg.height() != h {
                return Err(RasterError::BufferSize {
                    what: "background image pixels",
                    expected: (w * h) as usize,
                    got: (bg.width() * bg.height()) as usize,
                });
            }
            bg.clone()
        }
        None => RgbImage::new(w, h),
    };
    let vertex_normals = match config.normals {
        ShadingNormals::Smooth => {
            let mut vn = vec![[0.0f64; 3]; verts.len()];
            for tri in faces.indices() {
                let p = tri.map(|k| f64v(verts[k as usize]));
                let n = cross3(sub3(p[1], p[0]), sub3(p[2], p[0]));
                for &k in tri {
                    for d in 0..3 {
                        vn[k as usize][d] += n[d];
                    }
                }
            }
            vn.into_iter().map(normalize).collect()
        }
        ShadingNormals::Flat => Vec::new(),
    };
    let ambient = config.ambient.clamp(0.0, 1.0) as f64;
    for j in 0..h {
        for i in 0..w {
            let p = (j * w + i) as usize;
            let f = fragments.face[p];
            if f == NO_FACE {
                continue;
            }
            let tri = faces.indices()[f as usize];
            let bary = fragments.bary[p].map(|x| x as f64);
            let pos = tri.map(|k| f64v(verts[k as usize]));
            let mut x = [0.0; 3];
            for k in 0..3 {
                for d in 0..3 {
                    x[d] += bary[k] * pos[k][d];
                }
            }
            let n = match config.normals {
                ShadingNormals::Flat => {
                    normalize(cross3(sub3(pos[1], pos[0]), sub3(pos[2], pos[0])))
                }
                ShadingNormals::Smooth => {
                    let mut n = [0.0; 3];
                    for k in 0..3 {
                        for d in 0..3 {
                            n[d] += bary[k] * vertex_normals[tri[k] as usize][d];
                        }
                    }
                    normalize(n)
                }
            };
            let to_light = normalize(sub3(camera.campos, x));
            let lambert = dot3(n, to_light).abs();
            let intensity = ambient + (1.0 - ambient) * lambert;
            let albedo = match &config.albedo {
                Albedo::Flat(c) => c.map(|x| x as f64 / 255.0),
                Albedo::PerVertex(c) => {
                    let mut a = [0.0; 3];
                    for k in 0..3 {
                        for d in 0..3 {
                            a[d] += bary[k] * c[tri[k] as usize][d] as f64;
                        }
                    }
                    a
                }
                Albedo::Texture(t) => {
                    let corners = t.face_uvs[f as usize];
                    let mut uv = [0.0; 2];
                    for k in 0..3 {
                        let c = t.uvs[corners[k] as usize];
                        uv[0] += bary[k] * c[0] as f64;
                        uv[1] += bary[k] * c[1] as f64;
                    }
                    t.sample(uv)
                }
            };
            let rgb = albedo.map(|a| (a * intensity * 255.0).round().clamp(0.0, 255.0) as u8);
            img.put_pixel(i, j, image::Rgb(rgb));
        }
    }
    Ok(img)
}

/// Grey levels of a depth map: nearest covered pixel 255, farthest 55,
/// background 0.
///
/// # Shapes
/// - depth: `[H][W]`; returns `[H][W]`.
pub fn depth_to_gray(depth: &DepthMap) -> Vec<u8> {
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for &d in &depth.depth {
        if d > 0.0 {
            lo = lo.min(d);
            hi = hi.max(d);
        }
    }
    let range = (hi - lo).max(1e-6);
    depth
        .depth
        .iter()
        .map(|&d| {
            if d > 0.0 {
                (255.0 - 200.0 * (d - lo) / range).round() as u8
            } else {
                0
            }
        })
        .collect()
}

/// PNG bytes of raw pixels.
fn encode_png(
    pixels: &[u8],
    w: u32,
    h: u32,
    color: image::ExtendedColorType,
) -> Result<Vec<u8>, RasterError> {
    let mut bytes = Vec::new();
    image::codecs::png::PngEncoder::new(&mut bytes)
        .write_image(pixels, w, h, color)
        .map_err(|source| RasterError::Encode { source })?;
    Ok(bytes)
}

/// A depth map as the bytes of an 8-bit grey PNG (see [`depth_to_gray`]);
/// the caller writes them (this crate does no file I/O).
///
/// # Shapes
/// - depth: `[H][W]`.
pub fn depth_png(depth: &DepthMap) -> Result<Vec<u8>, RasterError> {
    let n = (depth.width * depth.height) as usize;
    if depth.depth.len() != n {
        return Err(RasterError::BufferSize {
            what: "depth map values",
            expected: n,
            got: depth.depth.len(),
        });
    }
    let gray = depth_to_gray(depth);
    encode_png(
        &gray,
        depth.width,
        depth.height,
        image::ExtendedColorType::L8,
    )
}

/// An RGB8 image as PNG bytes; the caller writes them.
pub fn rgb_png(img: &RgbImage) -> Result<Vec<u8>, RasterError> {
    encode_png(
        img.as_raw(),
        img.width(),
        img.height(),
        image::ExtendedColorType::Rgb8,
    )
}

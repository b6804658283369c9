//! UV textures of a mesh: where each texel lies on the surface
//! ([`TexelMap`]), and camera images unwrapped into that texture, with the
//! gradient of any texture objective w.r.t. the vertices
//! ([`unwrap_texture_objective`]): the supplement's texture consistency
//! loss reads its textures this way.
//!
//! Texel `(x, y)` of an `S x S` texture has its centre at
//! `uv = ((x + 0.5) / S, 1 - (y + 0.5) / S)` (row 0 at the top, `v` up as
//! in OBJ). A texel covered by face `f` with barycentrics `b` is the surface
//! point `X = Σ_k b_k v_{f,k}`; unwrapping a view samples the image
//! bilinearly at `π(X)` where `X` is visible: in front of the camera, on a
//! face turned towards it (at the face's centroid), inside the image, and
//! within a depth tolerance
//! of the view's z-buffer at the nearest pixel. Texel ownership and
//! visibility are held fixed in the backward (as the depth renderer holds
//! pixel ownership): the gradient is that of the bilinear sample through
//! the projection,
//!
//! `∂T_t/∂v_{f,k} = b_k (∂I/∂u ∂u/∂X + ∂I/∂v ∂v/∂X)`.

use burn::tensor::Tensor;
use rayon::prelude::*;

use crate::RasterError;
use crate::camera::Camera;
use crate::depth_op::{check_cameras, host_vertices, join_host_gradient};
use crate::mesh::Faces;
use crate::raster::{RasterConfig, SCRATCH, zbuffer_view};

/// An RGB image in linear `[0, 1]` floats, row-major `[H][W]`.
#[derive(Clone, Debug, PartialEq)]
pub struct ColorImage {
    /// Width `W`.
    pub width: u32,
    /// Height `H`.
    pub height: u32,
    /// `[H * W]` colours.
    pub rgb: Vec<[f32; 3]>,
}

impl ColorImage {
    /// An 8-bit image as `[0, 1]` floats.
    pub fn from_rgb8(image: &image::RgbImage) -> Self {
        Self {
            width: image.width(),
            height: image.height(),
            rgb: image
                .pixels()
                .map(|p| p.0.map(|c| c as f32 / 255.0))
                .collect(),
        }
    }

    /// The colour at column `x`, row `y`.
    pub fn at(&self, x: usize, y: usize) -> [f32; 3] {
        self.rgb[y * self.width as usize + x]
    }

    /// Bilinear sample at image point `(u, v)` (pixel centres at integer
    /// coordinates) and its derivatives `∂/∂u`, `∂/∂v`, or `None` when the
    /// four pixels around it are not all inside the image.
    pub fn bilinear(&self, u: f64, v: f64) -> Option<Bilinear> {
        let (x0, y0) = (u.floor(), v.floor());
        if !(x0 >= 0.0
            && y0 >= 0.0
            && x0 + 1.0 <= (self.width - 1) as f64
            && y0 + 1.0 <= (self.height - 1) as f64)
        {
            return None;
        }
        let (fx, fy) = (u - x0, v - y0);
        let (x, y) = (x0 as usize, y0 as usize);
        let [p00, p10, p01, p11] = [
            self.at(x, y),
            self.at(x + 1, y),
            self.at(x, y + 1),
            self.at(x + 1, y + 1),
        ]
        .map(|p| p.map(f64::from));
        let mut out = Bilinear::default();
        for c in 0..3 {
            let top = p00[c] + fx * (p10[c] - p00[c]);
            let bottom = p01[c] + fx * (p11[c] - p01[c]);
            out.value[c] = top + fy * (bottom - top);
            out.d_du[c] = (1.0 - fy) * (p10[c] - p00[c]) + fy * (p11[c] - p01[c]);
            out.d_dv[c] = bottom - top;
        }
        Some(out)
    }
}

/// A bilinear sample and its image-space derivatives (per channel).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Bilinear {
    /// The sampled colour.
    pub value: [f64; 3],
    /// `∂/∂u` of each channel.
    pub d_du: [f64; 3],
    /// `∂/∂v` of each channel.
    pub d_dv: [f64; 3],
}

/// Marks a texel no face covers.
pub const NO_TEXEL_FACE: u32 = u32::MAX;

/// Where each texel of an `S x S` UV texture lies on the mesh: its face
/// and barycentrics (the last face drawn wins where UV triangles overlap).
#[derive(Clone, Debug, PartialEq)]
pub struct TexelMap {
    /// Texture size `S`.
    pub size: u32,
    /// `[S * S]` face of each texel, [`NO_TEXEL_FACE`] where none.
    pub face: Vec<u32>,
    /// `[S * S]` barycentrics of the texel centre in its face.
    pub bary: Vec<[f32; 3]>,
}

impl TexelMap {
    /// Rasterizes the UV triangles of a mesh into an `size x size` map.
    ///
    /// - `uvs`: texture coordinates; `face_uvs`: per face of the mesh, its
    ///   corners' indices into `uvs` (one entry per face).
    pub fn new(uvs: &[[f32; 2]], face_uvs: &[[u32; 3]], size: u32) -> Result<Self, RasterError> {
        if size == 0 {
            return Err(RasterError::InvalidTexture {
                field: "texture size",
                reason: "must be > 0".into(),
            });
        }
        for (f, t) in face_uvs.iter().enumerate() {
            if let Some(&k) = t.iter().find(|&&k| k as usize >= uvs.len()) {
                return Err(RasterError::InvalidTexture {
                    field: "face_uvs",
                    reason: format!(
                        "face {f} refers to texture coordinate {k}, but there are {}",
                        uvs.len()
                    ),
                });
            }
        }
        let s = size as usize;
        let mut face = vec![NO_TEXEL_FACE; s * s];
        let mut bary = vec![[0.0f32; 3]; s * s];
        let sf = size as f64;
        for (f, t) in face_uvs.iter().enumerate() {
            // Texel-space corners: x = u S - 0.5, y = (1 - v) S - 0.5.
            let p = t.map(|k| {
                let [u, v] = uvs[k as usize];
                [u as f64 * sf - 0.5, (1.0 - v as f64) * sf - 0.5]
            });
            let area = (p[1][0] - p[0][0]) * (p[2][1] - p[0][1])
                - (p[2][0] - p[0][0]) * (p[1][1] - p[0][1]);
            if area == 0.0 || !area.is_finite() {
                continue;
            }
            let lo = |a: usize| p.iter().map(|q| q[a]).fold(f64::INFINITY, f64::min);
            let hi = |a: usize| p.iter().map(|q| q[a]).fold(f64::NEG_INFINITY, f64::max);
            let x0 = lo(0).ceil().max(0.0) as usize;
            let y0 = lo(1).ceil().max(0.0) as usize;
            let x1 = (hi(0).floor().min(sf - 1.0)).max(-1.0);
            let y1 = (hi(1).floor().min(sf - 1.0)).max(-1.0);
            if x1 < 0.0 || y1 < 0.0 {
                continue;
            }
            for y in y0..=y1 as usize {
                for x in x0..=x1 as usize {
                    let q = [x as f64, y as f64];
                    let edge = |a: [f64; 2], b: [f64; 2]| {
                        (b[0] - a[0]) * (q[1] - a[1]) - (q[0] - a[0]) * (b[1] - a[1])
                    };
                    let l = [
                        edge(p[1], p[2]) / area,
                        edge(p[2], p[0]) / area,
                        edge(p[0], p[1]) / area,
                    ];
                    if l.iter().all(|&w| w >= 0.0) {
                        face[y * s + x] = f as u32;
                        bary[y * s + x] = l.map(|w| w as f32);
                    }
                }
            }
        }
        Ok(Self { size, face, bary })
    }

    /// Number of texels some face covers.
    pub fn covered(&self) -> usize {
        self.face.iter().filter(|&&f| f != NO_TEXEL_FACE).count()
    }

    /// The surface point of every covered texel for one mesh (world, mm),
    /// `None` elsewhere.
    ///
    /// # Shapes
    /// - verts: `[V]`; returns `[S * S]`
    pub fn surface_points(&self, verts: &[[f32; 3]], faces: &Faces) -> Vec<Option<[f64; 3]>> {
        assert_eq!(verts.len(), faces.num_verts(), "verts: expected [V]");
        self.face
            .iter()
            .zip(&self.bary)
            .map(|(&f, b)| (f != NO_TEXEL_FACE).then(|| surface_point(verts, faces, f, b)))
            .collect()
    }
}

fn surface_point(verts: &[[f32; 3]], faces: &Faces, f: u32, b: &[f32; 3]) -> [f64; 3] {
    let tri = faces.indices()[f as usize];
    let mut x = [0.0f64; 3];
    for k in 0..3 {
        let v = verts[tri[k] as usize];
        for d in 0..3 {
            x[d] += b[k] as f64 * v[d] as f64;
        }
    }
    x
}

/// Unwrapping settings.
#[derive(Clone, Debug, PartialEq)]
pub struct UnwrapConfig {
    /// The z-buffer pass that decides visibility (near/far, culling).
    pub raster: RasterConfig,
    /// A texel is visible when its camera depth is within this of the
    /// z-buffer at its nearest pixel (mm). Default 1.5.
    pub depth_tolerance_mm: f64,
    /// A texel's face must turn towards the camera by at least this cosine
    /// (grazing views smear the texture). Default 0.2.
    pub min_facing_cos: f64,
    /// The visibility z-buffer is drawn at `1 / visibility_scale` of the
    /// image's size (1 = full size; 2 = a quarter of the pixels, for speed;
    /// widen the depth tolerance with it). Default 1.
    pub visibility_scale: u32,
}

impl Default for UnwrapConfig {
    fn default() -> Self {
        Self {
            raster: RasterConfig::default(),
            depth_tolerance_mm: 1.5,
            min_facing_cos: 0.2,
            visibility_scale: 1,
        }
    }
}

impl UnwrapConfig {
    /// The camera the visibility z-buffer is drawn with: `camera` itself,
    /// or at `1 / visibility_scale` of its size.
    fn visibility_camera(&self, camera: &Camera) -> Camera {
        let s = self.visibility_scale.max(1);
        if s == 1 {
            return camera.clone();
        }
        let k = 1.0 / s as f64;
        camera.with_crop(
            [[k, 0.0, 0.0], [0.0, k, 0.0]],
            camera.width.div_ceil(s),
            camera.height.div_ceil(s),
        )
    }
}

/// One view's unwrapped texture.
#[derive(Clone, Debug, PartialEq)]
pub struct UnwrappedTexture {
    /// Texture size `S`.
    pub size: u32,
    /// `[S * S]` sampled colours (0 where not visible).
    pub rgb: Vec<[f32; 3]>,
    /// `[S * S]` whether the texel was seen.
    pub visible: Vec<bool>,
}

/// A camera and the image it took.
#[derive(Clone, Copy, Debug)]
pub struct ImageView<'a> {
    /// The camera (its image size is the image's).
    pub camera: &'a Camera,
    /// The image.
    pub image: &'a ColorImage,
}

/// Per visible texel, what the backward needs: its face, barycentrics and
/// `∂T/∂X` (3 channels x 3 coordinates).
struct TexelJacobian {
    texel: u32,
    face: u32,
    bary: [f32; 3],
    d_dx: [[f64; 3]; 3],
}

/// Unwraps one view; with `with_jacobian` also each visible texel's
/// `∂T/∂X`. `zbuffer` is the view's depth (0 = background) and `cam_verts`
/// the mesh's vertices in its camera frame (both from the z-buffer pass).
fn unwrap_view(
    faces: &Faces,
    map: &TexelMap,
    view: ImageView,
    zbuffer: &[f32],
    cam_verts: &[[f64; 3]],
    config: &UnwrapConfig,
    with_jacobian: bool,
) -> (UnwrappedTexture, Vec<TexelJacobian>) {
    let cam = view.camera;
    let scale = config.visibility_scale.max(1);
    let (w, h) = (
        cam.width.div_ceil(scale) as usize,
        cam.height.div_ceil(scale) as usize,
    );
    let inv_scale = 1.0 / scale as f64;
    let n = map.face.len();
    let mut out = UnwrappedTexture {
        size: map.size,
        rgb: vec![[0.0; 3]; n],
        visible: vec![false; n],
    };
    let mut jac = Vec::new();
    let m = cam.image_from_normalized();
    // Per face, whether it turns towards the camera (decided once, at its
    // centroid; 0 = not yet, 1 = yes, 2 = no).
    let mut facing = vec![0u8; faces.len()];
    let near = config.raster.near as f64;
    for t in 0..n {
        let f = map.face[t];
        if f == NO_TEXEL_FACE {
            continue;
        }
        let tri = faces.indices()[f as usize];
        let q = tri.map(|k| cam_verts[k as usize]);
        let seen_face = &mut facing[f as usize];
        if *seen_face == 0 {
            *seen_face = if faces_camera(q, config.min_facing_cos) {
                1
            } else {
                2
            };
        }
        if *seen_face != 1 {
            continue;
        }
        // The camera transform is affine: the texel's camera-space point is
        // the barycentric mix of its face's camera-space vertices.
        let b = &map.bary[t];
        let p: [f64; 3] = std::array::from_fn(|d| {
            b[0] as f64 * q[0][d] + b[1] as f64 * q[1][d] + b[2] as f64 * q[2][d]
        });
        if p[2] <= near {
            continue;
        }
        let iz = 1.0 / p[2];
        let (xn, yn) = (p[0] * iz, p[1] * iz);
        let u = m[0][0] * xn + m[0][1] * yn + m[0][2];
        let v = m[1][0] * xn + m[1][1] * yn + m[1][2];
        let (pi, pj) = ((u * inv_scale).round(), (v * inv_scale).round());
        if !(pi >= 0.0 && pj >= 0.0 && pi < w as f64 && pj < h as f64) {
            continue;
        }
        let z = zbuffer[pj as usize * w + pi as usize] as f64;
        if !(z > 0.0 && (z - p[2]).abs() <= config.depth_tolerance_mm) {
            continue;
        }
        let Some(s) = view.image.bilinear(u, v) else {
            continue;
        };
        out.visible[t] = true;
        out.rgb[t] = s.value.map(|c| c as f32);
        if with_jacobian {
            // ∂(xn, yn)/∂p, then ∂(u, v)/∂p, then through R to world.
            let dxn = [iz, 0.0, -xn * iz];
            let dyn_ = [0.0, iz, -yn * iz];
            let du_dp: [f64; 3] = std::array::from_fn(|d| m[0][0] * dxn[d] + m[0][1] * dyn_[d]);
            let dv_dp: [f64; 3] = std::array::from_fn(|d| m[1][0] * dxn[d] + m[1][1] * dyn_[d]);
            let r = &cam.rotation;
            let du_dx: [f64; 3] = std::array::from_fn(|d| (0..3).map(|e| du_dp[e] * r[e][d]).sum());
            let dv_dx: [f64; 3] = std::array::from_fn(|d| (0..3).map(|e| dv_dp[e] * r[e][d]).sum());
            let d_dx = std::array::from_fn(|c| {
                std::array::from_fn(|d| s.d_du[c] * du_dx[d] + s.d_dv[c] * dv_dx[d])
            });
            jac.push(TexelJacobian {
                texel: t as u32,
                face: f,
                bary: *b,
                d_dx,
            });
        }
    }
    (out, jac)
}

/// Whether a face (camera-space corners) turns towards the camera at the
/// origin by at least `min_cos`, measured at its centroid.
fn faces_camera(q: [[f64; 3]; 3], min_cos: f64) -> bool {
    let e1 = [q[1][0] - q[0][0], q[1][1] - q[0][1], q[1][2] - q[0][2]];
    let e2 = [q[2][0] - q[0][0], q[2][1] - q[0][1], q[2][2] - q[0][2]];
    let nrm = [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ];
    let to_cam: [f64; 3] = std::array::from_fn(|d| -(q[0][d] + q[1][d] + q[2][d]) / 3.0);
    let dot = nrm[0] * to_cam[0] + nrm[1] * to_cam[1] + nrm[2] * to_cam[2];
    let norms =
        (nrm.iter().map(|a| a * a).sum::<f64>() * to_cam.iter().map(|a| a * a).sum::<f64>()).sqrt();
    norms > 0.0 && dot >= min_cos * norms
}

/// Unwraps one view of one mesh into the texture of `map` (no gradient).
///
/// # Shapes
/// - verts: `[V]` world (mm); the image is the camera's size.
pub fn unwrap_texture(
    verts: &[[f32; 3]],
    faces: &Faces,
    map: &TexelMap,
    view: ImageView,
    config: &UnwrapConfig,
) -> UnwrappedTexture {
    assert_eq!(verts.len(), faces.num_verts(), "verts: expected [V]");
    check_image(view);
    SCRATCH.with_borrow_mut(|scratch| {
        let vis = config.visibility_camera(view.camera);
        let mut depth = std::mem::take(&mut scratch.depth);
        depth.resize(vis.width as usize * vis.height as usize, 0.0);
        zbuffer_view(verts, faces, &vis, &config.raster, &mut depth, scratch);
        let (t, _) = unwrap_view(faces, map, view, &depth, &scratch.proj.cam, config, false);
        scratch.depth = depth;
        t
    })
}

fn check_image(view: ImageView) {
    assert!(
        view.image.width == view.camera.width
            && view.image.height == view.camera.height
            && view.image.rgb.len() == (view.image.width * view.image.height) as usize,
        "image: expected the camera's {}x{} pixels",
        view.camera.width,
        view.camera.height
    );
}

/// The visibility-weighted mean of several unwrapped textures (the
/// reference texture `T*` from all views of one frame) and where any of
/// them saw the texel.
///
/// # Shapes
/// - every texture of one size `S`; returns `[S * S]` colours and flags
pub fn mean_texture(textures: &[UnwrappedTexture]) -> UnwrappedTexture {
    let first = textures.first().expect("textures: expected at least one");
    let n = first.rgb.len();
    assert!(
        textures
            .iter()
            .all(|t| t.size == first.size && t.rgb.len() == n),
        "textures: expected one size"
    );
    let mut sum = vec![[0.0f64; 3]; n];
    let mut count = vec![0u32; n];
    for t in textures {
        for k in 0..n {
            if t.visible[k] {
                count[k] += 1;
                for c in 0..3 {
                    sum[k][c] += t.rgb[k][c] as f64;
                }
            }
        }
    }
    UnwrappedTexture {
        size: first.size,
        rgb: sum
            .iter()
            .zip(&count)
            .map(|(s, &m)| {
                if m == 0 {
                    [0.0; 3]
                } else {
                    s.map(|x| (x / m as f64) as f32)
                }
            })
            .collect(),
        visible: count.iter().map(|&m| m > 0).collect(),
    }
}

/// The per-texel standard deviation over textures (one per frame, say),
/// averaged over the three channels, where at least `min_seen` of them saw
/// the texel (`None` elsewhere): the supplement's measure of how much the
/// surface slides between frames.
///
/// # Shapes
/// - every texture of one size `S`; returns `[S * S]`
pub fn texel_spread(textures: &[UnwrappedTexture], min_seen: usize) -> Vec<Option<f64>> {
    let mean = mean_texture(textures);
    let n = mean.rgb.len();
    let mut var = vec![[0.0f64; 3]; n];
    let mut count = vec![0usize; n];
    for t in textures {
        for k in 0..n {
            if t.visible[k] {
                count[k] += 1;
                for c in 0..3 {
                    var[k][c] += (t.rgb[k][c] as f64 - mean.rgb[k][c] as f64).powi(2);
                }
            }
        }
    }
    (0..n)
        .map(|k| {
            (count[k] >= min_seen.max(1)).then(|| {
                var[k]
                    .iter()
                    .map(|v| (v / count[k] as f64).sqrt())
                    .sum::<f64>()
                    / 3.0
            })
        })
        .collect()
}

/// An objective of unwrapped textures, evaluated on the host: for the
/// texture of view `view` of sample `sample`, `Some((value, ∂value/∂T))`
/// (`[S * S]`, only visible texels are read), or `None` when the view does
/// not count. Closures `Fn(usize, usize, &UnwrappedTexture) -> Option<(f64,
/// Vec<[f64; 3]>)> + Sync` implement it.
pub trait TextureObjective: Sync {
    /// Value and texel gradient of one view's texture.
    fn value_and_gradient(
        &self,
        sample: usize,
        view: usize,
        texture: &UnwrappedTexture,
    ) -> Option<(f64, Vec<[f64; 3]>)>;
}

impl<F> TextureObjective for F
where
    F: Fn(usize, usize, &UnwrappedTexture) -> Option<(f64, Vec<[f64; 3]>)> + Sync + ?Sized,
{
    fn value_and_gradient(
        &self,
        sample: usize,
        view: usize,
        texture: &UnwrappedTexture,
    ) -> Option<(f64, Vec<[f64; 3]>)> {
        self(sample, view, texture)
    }
}

/// Result of [`unwrap_texture_objective`].
#[derive(Debug, Clone)]
pub struct TextureObjectiveSum {
    /// The summed objective, accumulated in f64.
    pub value: f64,
    /// `[1]`: `value` on the vertices' device, differentiable w.r.t. them
    /// when they are tracked.
    pub sum: Tensor<1>,
    /// Views the objective counted.
    pub counted: usize,
}

/// Host part of [`unwrap_texture_objective`]: value, count and (with
/// `with_grad`) the `[B * V]` vertex gradient.
pub(crate) fn texture_objective_host(
    verts: &[[f32; 3]],
    faces: &Faces,
    map: &TexelMap,
    views: &[Vec<ImageView>],
    config: &UnwrapConfig,
    objective: &(impl TextureObjective + ?Sized),
    with_grad: bool,
) -> (f64, usize, Vec<[f64; 3]>) {
    let nv = faces.num_verts();
    let batch = views.len();
    assert_eq!(verts.len(), batch * nv, "verts: expected [B * V]");
    let flat: Vec<(usize, usize)> = views
        .iter()
        .enumerate()
        .flat_map(|(b, row)| (0..row.len()).map(move |c| (b, c)))
        .collect();
    // Per view: value and the vertex-gradient contributions.
    let per_view: Vec<Option<(f64, Vec<(u32, [f64; 3])>)>> = flat
        .par_iter()
        .map(|&(b, c)| {
            let view = views[b][c];
            check_image(view);
            let vb = &verts[b * nv..(b + 1) * nv];
            let (texture, jac) = SCRATCH.with_borrow_mut(|scratch| {
                let vis = config.visibility_camera(view.camera);
                let mut depth = std::mem::take(&mut scratch.depth);
                depth.resize(vis.width as usize * vis.height as usize, 0.0);
                zbuffer_view(vb, faces, &vis, &config.raster, &mut depth, scratch);
                let r = unwrap_view(
                    faces,
                    map,
                    view,
                    &depth,
                    &scratch.proj.cam,
                    config,
                    with_grad,
                );
                scratch.depth = depth;
                r
            });
            let (value, g_tex) = objective.value_and_gradient(b, c, &texture)?;
            assert_eq!(
                g_tex.len(),
                texture.rgb.len(),
                "texel gradient: expected [S * S]"
            );
            let mut contrib = Vec::new();
            if with_grad {
                for j in &jac {
                    let g = g_tex[j.texel as usize];
                    if g == [0.0; 3] {
                        continue;
                    }
                    let gx: [f64; 3] =
                        std::array::from_fn(|d| (0..3).map(|ch| g[ch] * j.d_dx[ch][d]).sum());
                    let tri = faces.indices()[j.face as usize];
                    for k in 0..3 {
                        let bk = j.bary[k] as f64;
                        contrib.push((tri[k], gx.map(|x| bk * x)));
                    }
                }
            }
            Some((value, contrib))
        })
        .collect();
    let mut value = 0.0;
    let mut counted = 0;
    let mut grad = if with_grad {
        vec![[0.0f64; 3]; batch * nv]
    } else {
        Vec::new()
    };
    for (&(b, _), r) in flat.iter().zip(&per_view) {
        let Some((v, contrib)) = r else { continue };
        value += v;
        counted += 1;
        for (k, g) in contrib {
            let dst = &mut grad[b * nv + *k as usize];
            for d in 0..3 {
                dst[d] += g[d];
            }
        }
    }
    (value, counted, grad)
}

/// Unwraps `[B][C]` views of a batch of meshes into the texture of `map`
/// and reduces them with a host objective, differentiably: the value of
/// `Σ_views objective(texture)` and, through each visible texel's bilinear
/// sample and projection, its gradient w.r.t. the vertices. Texel
/// visibility and ownership are held fixed in the backward.
///
/// # Shapes
/// - verts: `[B, V, 3]` world (mm), `V = faces.num_verts()`;
/// - views: `[B][C]`, each image its camera's size; returns `sum: [1]`.
pub fn unwrap_texture_objective(
    verts: Tensor<3>,
    faces: &Faces,
    map: &TexelMap,
    views: &[Vec<ImageView>],
    config: &UnwrapConfig,
    objective: &(impl TextureObjective + ?Sized),
) -> TextureObjectiveSum {
    let (b, host_verts) = host_vertices(&verts, faces);
    let cameras: Vec<Vec<Camera>> = views
        .iter()
        .map(|row| row.iter().map(|iv| iv.camera.clone()).collect())
        .collect();
    if views.iter().any(|row| !row.is_empty()) {
        check_cameras(&cameras, b);
    } else {
        assert_eq!(views.len(), b, "views: expected [B][C]");
    }
    let tracked = verts.is_tracked();
    let (value, counted, grad) =
        texture_objective_host(&host_verts, faces, map, views, config, objective, tracked);
    let sum = join_host_gradient(&verts, value, &grad);
    TextureObjectiveSum {
        value,
        sum,
        counted,
    }
}

#[cfg(test)]
mod tests;

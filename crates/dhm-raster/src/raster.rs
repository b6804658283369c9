//! Hard z-buffer rasterization on the host.
//!
//! Per view: vertices are moved to camera space and projected in f64, screen
//! positions kept in f32. Per face: a conservative pixel bounding box, then
//! per pixel three edge functions evaluated in f32 *relative to the face's
//! first screen vertex* (small magnitudes, so no cancellation at 4k pixel
//! coordinates), and the depth of the pixel ray's intersection with the
//! triangle's plane, `1/D = n·r / n·p0`, whose coefficients are set up in f64.
//! `D` is the camera z (mm), the same as the perspective-correct
//! `1 / sum_k(w_k / z_k)`. Ties in depth go to the lower face id.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, PIXEL_CENTER};
use crate::mesh::Faces;

/// Face id of a pixel that no face covers.
pub const NO_FACE: i32 = -1;

/// Which faces are discarded before rasterization.
///
/// Orientation: a face `(a, b, c)` is front-facing when its normal
/// `(b - a) x (c - a)` points towards the camera, i.e. it is counter-clockwise
/// as seen on screen by the viewer (closed meshes with outward CCW faces show
/// their front faces).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum CullMode {
    /// Keep every face.
    None,
    /// Drop faces whose normal points away from the camera (the reference).
    #[default]
    Back,
    /// Drop faces whose normal points towards the camera.
    Front,
}

/// How the autodiff graph of [`crate::render_depth`] indexes the covered
/// pixels and face corners.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IndexChunking {
    /// Every gather and scatter in chunks of at most 32,768 indices: correct
    /// on every backend (Burn 0.22's wgpu `select_assign`, also `select`'s
    /// backward, drops the indices past 65,535), but each chunk's backward
    /// adds a full-size gradient (about 2x slower on flex at training size).
    #[default]
    Chunked,
    /// One gather or scatter each: fastest on flex; wrong gradients on wgpu
    /// beyond 65,535 indices.
    Whole,
}

/// Rasterizer settings. Defaults follow the reference renderer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RasterConfig {
    /// Face culling; default [`CullMode::Back`].
    pub cull: CullMode,
    /// Near plane (mm); faces with any vertex closer are dropped (no
    /// clipping). Default 1.
    pub near: f32,
    /// Far plane (mm); fragments farther are dropped. Default 99999.
    pub far: f32,
    /// Index chunking of `render_depth`'s graph; default
    /// [`IndexChunking::Chunked`] (correct on every backend).
    #[serde(default)]
    pub index_chunking: IndexChunking,
}

impl Default for RasterConfig {
    fn default() -> Self {
        RasterConfig {
            cull: CullMode::Back,
            near: 1.0,
            far: 99999.0,
            index_chunking: IndexChunking::Chunked,
        }
    }
}

/// Per-pixel rasterization result of one view.
///
/// # Shapes
/// All buffers are row-major `[H][W]` (index `j * W + i` for column `i`, row `j`).
/// - `face`: visible face id, or [`NO_FACE`];
/// - `bary`: perspective-correct barycentric weights `w_k` of the visible
///   face's vertices (3D barycentrics of the hit point; sum 1), zeros where no face;
/// - `depth`: camera z of the hit (mm), 0 where no face.
#[derive(Clone, Debug, PartialEq)]
pub struct Fragments {
    /// Image width `W`.
    pub width: u32,
    /// Image height `H`.
    pub height: u32,
    /// `[H][W]` face ids.
    pub face: Vec<i32>,
    /// `[H][W]` barycentrics.
    pub bary: Vec<[f32; 3]>,
    /// `[H][W]` depth (mm), 0 = background.
    pub depth: Vec<f32>,
}

/// One depth map, row-major `[H][W]`, camera z in mm, 0 = background (or
/// no measurement): what the renderer draws and what a capture's depth
/// pickles hold.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DepthMap {
    /// Width `W`.
    pub width: u32,
    /// Height `H`.
    pub height: u32,
    /// `[H][W]` depth values (mm).
    pub depth: Vec<f32>,
}

impl DepthMap {
    /// Depth at column `x`, row `y`.
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.depth[y * self.width as usize + x]
    }
}

/// Vertices of one view: camera space (f64) and output-image position (f32).
#[derive(Default)]
pub(crate) struct ProjectedVerts {
    pub cam: Vec<[f64; 3]>,
    /// `1 / z` of every camera-space vertex.
    pub inv_z: Vec<f64>,
    pub screen: Vec<[f32; 2]>,
}

/// The view-constant quantities of one camera.
pub(crate) struct ViewSetup {
    width: u32,
    height: u32,
    /// `normalized_from_image` linear part and offset.
    l: [[f64; 2]; 2],
    o: [f64; 2],
    near: f32,
    far: f32,
    cull: CullMode,
    /// Whether `image_from_normalized` flips orientation (det < 0).
    flip: bool,
}

impl ViewSetup {
    pub fn new(camera: &Camera, config: &RasterConfig) -> ViewSetup {
        let (l, o) = camera.normalized_from_image();
        let m = camera.image_from_normalized();
        ViewSetup {
            flip: m[0][0] * m[1][1] - m[0][1] * m[1][0] < 0.0,
            width: camera.width,
            height: camera.height,
            l,
            o,
            near: config.near,
            far: config.far,
            cull: config.cull,
        }
    }
}

pub(crate) fn project_verts(verts: &[[f32; 3]], camera: &Camera, out: &mut ProjectedVerts) {
    let m = camera.image_from_normalized();
    out.cam.clear();
    out.inv_z.clear();
    out.screen.clear();
    for p in verts {
        let c = camera.camera_from_world([p[0] as f64, p[1] as f64, p[2] as f64]);
        let xn = c[0] / c[2];
        let yn = c[1] / c[2];
        out.cam.push(c);
        out.inv_z.push(1.0 / c[2]);
        out.screen.push([
            (m[0][0] * xn + m[0][1] * yn + m[0][2]) as f32,
            (m[1][0] * xn + m[1][1] * yn + m[1][2]) as f32,
        ]);
    }
}

/// Inclusive pixel index range `[i0, i1] x [j0, j1]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct PixelBox {
    pub i0: u32,
    pub i1: u32,
    pub j0: u32,
    pub j1: u32,
}

/// Margin (pixels) that makes the box conservative w.r.t. f32 rounding of
/// the edge functions, so the box never changes which pixels are covered.
const BOX_MARGIN: f32 = 1e-3;

/// The screen-space part of one face: edge functions and barycentrics.
pub(crate) struct FaceEdges {
    s0: [f32; 2],
    /// Screen positions of vertices 1 and 2 relative to `s0`.
    s1: [f32; 2],
    s2: [f32; 2],
    /// Sign of the screen area (so "inside" is `sign * e_k >= 0`).
    sign: f32,
    inv_area: f32,
    off: f32,
}

/// The depth part of one face: `1/D = k0 + ku qx + kv qy` with `q` the
/// pixel centre relative to the face's first screen vertex, set up in f64.
pub(crate) struct DepthPlane {
    k0: f64,
    ku: f64,
    kv: f64,
    near: f32,
    far: f32,
}

/// A pixel centre inside a face: its position relative to the face's first
/// screen vertex and the screen-space barycentrics of vertices 0 and 1.
pub(crate) struct Inside {
    qx: f32,
    qy: f32,
    pub lambda: [f32; 2],
}

#[inline]
fn cross2(ax: f32, ay: f32, bx: f32, by: f32) -> f32 {
    ax * by - ay * bx
}

/// Conservative pixel box of a face with screen positions `a`, `b`, `c`,
/// or `None` when no pixel centre can be inside.
#[inline]
fn pixel_box(view: &ViewSetup, [a, b, c]: [[f32; 2]; 3]) -> Option<PixelBox> {
    let off = PIXEL_CENTER.offset() as f32;
    let min_x = a[0].min(b[0]).min(c[0]) - off - BOX_MARGIN;
    let max_x = a[0].max(b[0]).max(c[0]) - off + BOX_MARGIN;
    let min_y = a[1].min(b[1]).min(c[1]) - off - BOX_MARGIN;
    let max_y = a[1].max(b[1]).max(c[1]) - off + BOX_MARGIN;
    // NaN-safe: comparisons with NaN fail and reject the face.
    if !(max_x >= 0.0
        && max_y >= 0.0
        && min_x <= (view.width - 1) as f32
        && min_y <= (view.height - 1) as f32)
    {
        return None;
    }
    // ceil / floor of values clamped to >= 0 without libm calls
    // (`as u32` truncates, saturating at 0 and u32::MAX).
    let ceil_pos = |x: f32| {
        let t = x as u32;
        t + ((t as f32) < x) as u32
    };
    let i0 = ceil_pos(min_x);
    let j0 = ceil_pos(min_y);
    let i1 = (max_x as u32).min(view.width - 1);
    let j1 = (max_y as u32).min(view.height - 1);
    (i0 <= i1 && j0 <= j1).then_some(PixelBox { i0, i1, j0, j1 })
}

impl FaceEdges {
    /// Culling and near test; `None` for dropped or degenerate faces.
    ///
    /// Culling uses the sign of the screen-space area: with every vertex in
    /// front of the camera it equals the sign of `-n·p0` (normal towards the
    /// camera), up to the orientation of the image map, and it needs no f64
    /// work (the plane is set up only for faces that cover a pixel).
    #[cfg(test)]
    pub fn new(view: &ViewSetup, proj: &ProjectedVerts, tri: [u32; 3]) -> Option<FaceEdges> {
        let screen = tri.map(|k| proj.screen[k as usize]);
        let (s1, s2, area) = Self::kept_area(view, screen)?;
        Self::in_front(view, proj, tri).then(|| Self::of(screen[0], s1, s2, area))
    }

    /// [`FaceEdges::new`] and the face's [`PixelBox`], cheapest rejection
    /// first: culling (half the faces), the box (most small faces hold no
    /// pixel centre), then the near test and the setup. The same faces as
    /// `new` followed by the box.
    #[inline]
    pub fn with_box(
        view: &ViewSetup,
        proj: &ProjectedVerts,
        tri: [u32; 3],
    ) -> Option<(FaceEdges, PixelBox)> {
        let screen = tri.map(|k| proj.screen[k as usize]);
        let (s1, s2, area) = Self::kept_area(view, screen)?;
        let bb = pixel_box(view, screen)?;
        Self::in_front(view, proj, tri).then(|| (Self::of(screen[0], s1, s2, area), bb))
    }

    /// The edges relative to the first vertex and twice the signed screen
    /// area, when the face is not degenerate and survives culling.
    #[inline(always)]
    fn kept_area(
        view: &ViewSetup,
        [s0, sa, sb]: [[f32; 2]; 3],
    ) -> Option<([f32; 2], [f32; 2], f32)> {
        let s1 = [sa[0] - s0[0], sa[1] - s0[1]];
        let s2 = [sb[0] - s0[0], sb[1] - s0[1]];
        let area = cross2(s1[0], s1[1], s2[0], s2[1]);
        if area == 0.0 || !area.is_finite() {
            return None;
        }
        // Front-facing (normal towards the camera) <=> negative screen area
        // (x right, y down), unless the image map flips orientation.
        let front = (area < 0.0) != view.flip;
        let keep = match view.cull {
            CullMode::None => true,
            CullMode::Back => front,
            CullMode::Front => !front,
        };
        keep.then_some((s1, s2, area))
    }

    /// Every vertex at or beyond the near plane.
    #[inline(always)]
    fn in_front(view: &ViewSetup, proj: &ProjectedVerts, tri: [u32; 3]) -> bool {
        let near = view.near as f64;
        let z = tri.map(|k| proj.cam[k as usize][2]);
        z[0] >= near && z[1] >= near && z[2] >= near
    }

    #[inline(always)]
    fn of(s0: [f32; 2], s1: [f32; 2], s2: [f32; 2], area: f32) -> FaceEdges {
        FaceEdges {
            s0,
            s1,
            s2,
            sign: area.signum(),
            inv_area: 1.0 / area,
            off: PIXEL_CENTER.offset() as f32,
        }
    }

    /// Whether the centre of pixel `(i, j)` is inside (edges inclusive).
    #[inline(always)]
    pub fn inside(&self, i: u32, j: u32) -> Option<Inside> {
        let qx = (i as f32 + self.off) - self.s0[0];
        let qy = (j as f32 + self.off) - self.s0[1];
        let [s1x, s1y] = self.s1;
        let [s2x, s2y] = self.s2;
        // e_k: twice the signed area of the sub-triangle opposite vertex k.
        let e0 = cross2(s2x - s1x, s2y - s1y, qx - s1x, qy - s1y);
        let e1 = cross2(-s2x, -s2y, qx - s2x, qy - s2y);
        let e2 = cross2(s1x, s1y, qx, qy);
        if !(self.sign * e0 >= 0.0 && self.sign * e1 >= 0.0 && self.sign * e2 >= 0.0) {
            return None;
        }
        Some(Inside {
            qx,
            qy,
            lambda: [e0 * self.inv_area, e1 * self.inv_area],
        })
    }
}

impl DepthPlane {
    /// The face's plane in terms of the pixel position; `None` when the
    /// plane passes through the camera centre (edge-on: no pixel counts).
    #[inline]
    pub fn new(view: &ViewSetup, proj: &ProjectedVerts, tri: [u32; 3]) -> Option<DepthPlane> {
        let [p0, p1, p2] = tri.map(|k| proj.cam[k as usize]);
        let e1 = [p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]];
        let e2 = [p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2]];
        let n = [
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        ];
        let n_dot_p0 = n[0] * p0[0] + n[1] * p0[1] + n[2] * p0[2];
        if n_dot_p0 == 0.0 {
            return None;
        }
        // Ray through image point s: r = (L s + o, 1); n·r is affine in s.
        let s0 = proj.screen[tri[0] as usize];
        let (l, o) = (&view.l, &view.o);
        let (s0x, s0y) = (s0[0] as f64, s0[1] as f64);
        let r0 = [
            l[0][0] * s0x + l[0][1] * s0y + o[0],
            l[1][0] * s0x + l[1][1] * s0y + o[1],
        ];
        let n_dot_r0 = n[0] * r0[0] + n[1] * r0[1] + n[2];
        let inv = 1.0 / n_dot_p0;
        Some(DepthPlane {
            k0: n_dot_r0 * inv,
            ku: (n[0] * l[0][0] + n[1] * l[1][0]) * inv,
            kv: (n[0] * l[0][1] + n[1] * l[1][1]) * inv,
            near: view.near,
            far: view.far,
        })
    }

    /// Depth (mm) at an inside pixel, if within `[near, far]`.
    #[inline(always)]
    pub fn depth(&self, at: &Inside) -> Option<f32> {
        let inv_depth = self.k0 + self.ku * at.qx as f64 + self.kv * at.qy as f64;
        let depth = (1.0 / inv_depth) as f32;
        (depth >= self.near && depth <= self.far).then_some(depth)
    }
}

/// Scratch buffers of one view's z-buffer pass.
#[derive(Default)]
pub(crate) struct ViewScratch {
    pub proj: ProjectedVerts,
    /// A depth buffer for callers that do not keep the depth map.
    pub depth: Vec<f32>,
    pub face: Vec<i32>,
    pub lambda: Vec<[f32; 2]>,
}

thread_local! {
    /// Per-thread scratch reused across views: no page faults from fresh
    /// allocations in the parallel loops.
    pub(crate) static SCRATCH: std::cell::RefCell<ViewScratch> =
        std::cell::RefCell::new(ViewScratch::default());
}

/// Z-buffer pass of one view: fills `depth` (0 = background) and, in
/// `scratch`, face ids and screen-space barycentrics.
///
/// # Shapes
/// - verts: `[V]`; depth: `[H * W]`.
pub(crate) fn zbuffer_view(
    verts: &[[f32; 3]],
    faces: &Faces,
    camera: &Camera,
    config: &RasterConfig,
    depth: &mut [f32],
    scratch: &mut ViewScratch,
) {
    let npix = camera.width as usize * camera.height as usize;
    assert_eq!(depth.len(), npix, "depth buffer: expected H*W = {npix}");
    let view = ViewSetup::new(camera, config);
    project_verts(verts, camera, &mut scratch.proj);
    scratch.face.clear();
    scratch.face.resize(npix, NO_FACE);
    scratch.lambda.clear();
    scratch.lambda.resize(npix, [0.0; 2]);
    depth.fill(f32::INFINITY);
    let w = camera.width as usize;
    let proj = &scratch.proj;
    for (f, &tri) in faces.indices().iter().enumerate() {
        // Cheap rejections first (culling, box, near); the f64 plane only
        // once a pixel centre is inside (most faces cover 0-2 pixels).
        let Some((edges, bb)) = FaceEdges::with_box(&view, proj, tri) else {
            continue;
        };
        let mut plane: Option<Option<DepthPlane>> = None;
        'rows: for j in bb.j0..=bb.j1 {
            let row = j as usize * w;
            for i in bb.i0..=bb.i1 {
                let Some(at) = edges.inside(i, j) else {
                    continue;
                };
                let Some(pl) = plane.get_or_insert_with(|| DepthPlane::new(&view, proj, tri))
                else {
                    break 'rows;
                };
                let idx = row + i as usize;
                if let Some(d) = pl.depth(&at)
                    && d < depth[idx]
                {
                    depth[idx] = d;
                    scratch.face[idx] = f as i32;
                    scratch.lambda[idx] = at.lambda;
                }
            }
        }
    }
    for d in depth.iter_mut() {
        if *d == f32::INFINITY {
            *d = 0.0;
        }
    }
}

/// Perspective-correct barycentrics from screen-space ones: `w_k ∝ λ_k / z_k`.
#[inline]
pub(crate) fn perspective_bary(lambda: [f32; 2], z: [f64; 3]) -> [f64; 3] {
    let l = [
        lambda[0] as f64,
        lambda[1] as f64,
        1.0 - lambda[0] as f64 - lambda[1] as f64,
    ];
    let a = [l[0] / z[0], l[1] / z[1], l[2] / z[2]];
    let s = a[0] + a[1] + a[2];
    [a[0] / s, a[1] / s, a[2] / s]
}

fn assert_verts(verts: &[[f32; 3]], faces: &Faces) {
    assert_eq!(
        verts.len(),
        faces.num_verts(),
        "verts: expected [V = {}] (the vertex count faces were validated against)",
        faces.num_verts()
    );
}

/// Rasterizes one mesh into one camera.
///
/// # Shapes
/// - verts: `[V]` world positions (mm), `V = faces.num_verts()`;
/// - returns [`Fragments`] of `[H][W]` with `H x W` the camera's image size.
pub fn rasterize(
    verts: &[[f32; 3]],
    faces: &Faces,
    camera: &Camera,
    config: &RasterConfig,
) -> Fragments {
    assert_verts(verts, faces);
    let npix = camera.width as usize * camera.height as usize;
    let mut depth = vec![0.0f32; npix];
    let mut scratch = ViewScratch::default();
    zbuffer_view(verts, faces, camera, config, &mut depth, &mut scratch);
    let mut bary = vec![[0.0f32; 3]; npix];
    for p in 0..npix {
        let f = scratch.face[p];
        if f == NO_FACE {
            continue;
        }
        let tri = faces.indices()[f as usize];
        let z = tri.map(|k| scratch.proj.cam[k as usize][2]);
        bary[p] = perspective_bary(scratch.lambda[p], z).map(|x| x as f32);
    }
    Fragments {
        width: camera.width,
        height: camera.height,
        face: scratch.face,
        bary,
        depth,
    }
}

/// Rasterizes a batch of meshes into their cameras, in parallel over
/// (batch, view) images.
///
/// # Shapes
/// - verts: `[B * V]` world positions (mm), batch-major;
/// - cameras: `[B][C]`;
/// - returns `[B * C]` fragments, index `b * C + c`.
pub fn rasterize_batch(
    verts: &[[f32; 3]],
    faces: &Faces,
    cameras: &[Vec<Camera>],
    config: &RasterConfig,
) -> Vec<Fragments> {
    let nv = faces.num_verts();
    assert_eq!(
        verts.len(),
        cameras.len() * nv,
        "verts: expected [B * V] = [{} * {nv}]",
        cameras.len()
    );
    let jobs: Vec<(usize, &Camera)> = cameras
        .iter()
        .enumerate()
        .flat_map(|(b, cams)| cams.iter().map(move |c| (b, c)))
        .collect();
    jobs.par_iter()
        .map(|&(b, cam)| rasterize(&verts[b * nv..(b + 1) * nv], faces, cam, config))
        .collect()
}

/// Renders full-size depth maps of one mesh from several cameras (in
/// parallel), e.g. for the `dhm render` CLI.
///
/// # Shapes
/// - verts: `[V]` world positions (mm);
/// - returns `[C]` depth maps, each `[H_c][W_c]` (cameras may differ in size).
pub fn render_depth_maps(
    verts: &[[f32; 3]],
    faces: &Faces,
    cameras: &[Camera],
    config: &RasterConfig,
) -> Vec<DepthMap> {
    assert_verts(verts, faces);
    cameras
        .par_iter()
        .map(|cam| {
            let mut depth = vec![0.0f32; cam.width as usize * cam.height as usize];
            SCRATCH.with_borrow_mut(|scratch| {
                zbuffer_view(verts, faces, cam, config, &mut depth, scratch)
            });
            DepthMap {
                width: cam.width,
                height: cam.height,
                depth,
            }
        })
        .collect()
}

/// Naive reference: every face tested at every pixel, with the same
/// per-(face, pixel) arithmetic as the fast path. Tests only.
#[cfg(test)]
pub(crate) fn rasterize_naive(
    verts: &[[f32; 3]],
    faces: &Faces,
    camera: &Camera,
    config: &RasterConfig,
) -> (Vec<i32>, Vec<f32>) {
    let view = ViewSetup::new(camera, config);
    let mut proj = ProjectedVerts::default();
    project_verts(verts, camera, &mut proj);
    let setups: Vec<Option<(FaceEdges, DepthPlane)>> = faces
        .indices()
        .iter()
        .map(|&tri| {
            Some((
                FaceEdges::new(&view, &proj, tri)?,
                DepthPlane::new(&view, &proj, tri)?,
            ))
        })
        .collect();
    let (w, h) = (camera.width, camera.height);
    let mut face = vec![NO_FACE; (w * h) as usize];
    let mut depth = vec![0.0f32; (w * h) as usize];
    for j in 0..h {
        for i in 0..w {
            let mut best = f32::INFINITY;
            for (f, fs) in setups.iter().enumerate() {
                let Some((edges, plane)) = fs else { continue };
                if let Some(at) = edges.inside(i, j)
                    && let Some(d) = plane.depth(&at)
                    && d < best
                {
                    best = d;
                    face[(j * w + i) as usize] = f as i32;
                    depth[(j * w + i) as usize] = d;
                }
            }
        }
    }
    (face, depth)
}

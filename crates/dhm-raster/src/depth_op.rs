//! The differentiable depth render as a Burn op.
//!
//! Strategy (works on every backend, no backend extension): a detached host
//! pass rasterizes and precomputes, for every covered pixel `p` with face
//! `f`, the scales `s_pk` of [`crate::grad`] (`∂D_p/∂v_k = s_pk n̂_f`).
//! The depth is then re-expressed with ordinary tensor ops,
//!
//! `out = D_host + scatter_p( Σ_k s_pk · n̂_f · (v_{f,k} - detach(v_{f,k})) )`,
//!
//! whose value is exactly `D_host` (the added term is `0·s = 0`) and whose
//! autodiff gradient is exactly the analytic one. Per face, `a_fk = n̂_f ·
//! Δv_{f,k}` is formed once (`[B*F, 3]`), so the per-pixel work is one row
//! gather, a 3-term dot and a scatter (`select`/`select_assign`); with
//! [`IndexChunking::Chunked`] (the default) each in chunks of at most 32,768
//! indices (Burn 0.22's wgpu scatter drops indices past 65,535; `select`'s
//! backward is such a scatter).

use burn::tensor::{Device, IndexingUpdateOp, Int, Tensor, TensorData};
use rayon::prelude::*;

use crate::camera::Camera;
use crate::grad::{jacobian_scales, unit_normal};
use crate::mesh::Faces;
use crate::raster::{
    IndexChunking, NO_FACE, RasterConfig, SCRATCH, perspective_bary, zbuffer_view,
};

/// Host-side result of the batched render: depth plus, if requested, the
/// sparse per-pixel Jacobian data.
pub(crate) struct HostRender {
    /// `[B * C * H * W]` depth (mm), 0 = background.
    pub depth: Vec<f32>,
    /// Per covered pixel: flat index into `[B * C * H * W]`.
    pub pixel: Vec<i64>,
    /// Per covered pixel: row `b * F + f` of the per-face table.
    pub face_row: Vec<i64>,
    /// Per covered pixel: `s_p0, s_p1, s_p2`, `[N * 3]`.
    pub scale: Vec<f32>,
    /// `[B * F * 3]` unit world normals of every face.
    pub normal: Vec<f32>,
}

pub(crate) fn check_cameras(cameras: &[Vec<Camera>], batch: usize) -> (usize, u32, u32) {
    assert_eq!(
        cameras.len(),
        batch,
        "cameras: expected [B = {batch}][C], got {} rows",
        cameras.len()
    );
    let c = cameras[0].len();
    assert!(c > 0, "cameras: expected C > 0 views");
    let (w, h) = (cameras[0][0].width, cameras[0][0].height);
    for (b, row) in cameras.iter().enumerate() {
        assert_eq!(row.len(), c, "cameras[{b}]: expected C = {c} views");
        for (ci, cam) in row.iter().enumerate() {
            assert!(
                cam.width == w && cam.height == h,
                "cameras[{b}][{ci}]: expected image {w}x{h}, got {}x{}",
                cam.width,
                cam.height
            );
            if let Err(e) = cam.validate() {
                panic!("cameras[{b}][{ci}]: {e}");
            }
        }
    }
    (c, w, h)
}

/// Sizes of a host batch render, checked once.
pub(crate) struct HostBatch {
    /// Vertices `V` of one mesh.
    pub nv: usize,
    /// Faces `F` of one mesh.
    pub nf: usize,
    /// Samples `B`.
    pub batch: usize,
    /// Views per sample `C`.
    pub views: usize,
    /// Pixels of one view, `H * W`.
    pub npix: usize,
}

impl HostBatch {
    /// Asserts `verts: [B * V]` and `cameras: [B][C]` of one image size.
    pub fn new(verts: &[[f32; 3]], faces: &Faces, cameras: &[Vec<Camera>]) -> HostBatch {
        let nv = faces.num_verts();
        let batch = cameras.len();
        assert_eq!(verts.len(), batch * nv, "verts: expected [B * V]");
        let (views, w, h) = check_cameras(cameras, batch);
        HostBatch {
            nv,
            nf: faces.len(),
            batch,
            views,
            npix: (w * h) as usize,
        }
    }
}

/// Unit world normals of every face of every sample, in parallel over samples.
///
/// # Shapes
/// - verts: `[B * V]` world (mm); returns `[B * F * 3]`.
pub(crate) fn face_unit_normals(verts: &[[f32; 3]], faces: &Faces, batch: usize) -> Vec<f32> {
    let nv = faces.num_verts();
    let nf = faces.len();
    let mut normal = vec![0.0f32; batch * nf * 3];
    normal
        .par_chunks_mut(nf * 3)
        .enumerate()
        .for_each(|(b, out)| {
            let vb = &verts[b * nv..(b + 1) * nv];
            for (f, tri) in faces.indices().iter().enumerate() {
                let p = tri.map(|k| vb[k as usize].map(|x| x as f64));
                let n = unit_normal(p);
                out[f * 3..f * 3 + 3].copy_from_slice(&n.map(|x| x as f32));
            }
        });
    normal
}

/// Rasterizes `[B][C]` views on the host in parallel; with `with_jacobian`
/// also gathers the sparse Jacobian data.
///
/// # Shapes
/// - verts: `[B * V]` world (mm); cameras `[B][C]`, all `W x H`.
pub(crate) fn render_host(
    verts: &[[f32; 3]],
    faces: &Faces,
    cameras: &[Vec<Camera>],
    config: &RasterConfig,
    with_jacobian: bool,
) -> HostRender {
    let HostBatch {
        nv,
        nf,
        batch,
        views: c,
        npix,
    } = HostBatch::new(verts, faces, cameras);
    let mut depth = vec![0.0f32; batch * c * npix];

    let normal: Vec<f32> = if with_jacobian {
        face_unit_normals(verts, faces, batch)
    } else {
        Vec::new()
    };

    struct ViewSparse {
        pixel: Vec<i64>,
        face_row: Vec<i64>,
        scale: Vec<f32>,
    }
    let sparse: Vec<ViewSparse> = depth
        .par_chunks_mut(npix)
        .enumerate()
        .map(|(view, depth_view)| {
            SCRATCH.with_borrow_mut(|scratch| {
                let (b, ci) = (view / c, view % c);
                let cam = &cameras[b][ci];
                let vb = &verts[b * nv..(b + 1) * nv];
                zbuffer_view(vb, faces, cam, config, depth_view, scratch);
                if !with_jacobian {
                    return ViewSparse {
                        pixel: Vec::new(),
                        face_row: Vec::new(),
                        scale: Vec::new(),
                    };
                }
                let k = scratch.face.iter().filter(|&&f| f != NO_FACE).count();
                let mut out = ViewSparse {
                    pixel: Vec::with_capacity(k),
                    face_row: Vec::with_capacity(k),
                    scale: Vec::with_capacity(3 * k),
                };
                let base = (view * npix) as i64;
                for (p, &f) in scratch.face.iter().enumerate() {
                    if f == NO_FACE {
                        continue;
                    }
                    let tri = faces.indices()[f as usize];
                    let z = tri.map(|k| scratch.proj.cam[k as usize][2]);
                    let bary = perspective_bary(scratch.lambda[p], z);
                    let nrm = &normal[(b * nf + f as usize) * 3..][..3];
                    let nrm = [nrm[0] as f64, nrm[1] as f64, nrm[2] as f64];
                    let v0 = vb[tri[0] as usize].map(|x| x as f64);
                    let s = jacobian_scales(bary, depth_view[p] as f64, nrm, v0, cam.campos);
                    out.pixel.push(base + p as i64);
                    out.face_row.push((b * nf) as i64 + f as i64);
                    out.scale.extend(s.map(|x| x as f32));
                }
                out
            })
        })
        .collect();

    // Concatenate the per-view lists in parallel into preallocated buffers.
    let n: usize = sparse.iter().map(|s| s.pixel.len()).sum();
    let mut pixel = vec![0i64; n];
    let mut face_row = vec![0i64; n];
    let mut scale = vec![0.0f32; n * 3];
    {
        let mut jobs = Vec::with_capacity(sparse.len());
        let (mut px, mut fr, mut sc) = (&mut pixel[..], &mut face_row[..], &mut scale[..]);
        for s in &sparse {
            let k = s.pixel.len();
            let (a, rest_px) = px.split_at_mut(k);
            let (b, rest_fr) = fr.split_at_mut(k);
            let (c, rest_sc) = sc.split_at_mut(3 * k);
            jobs.push((s, a, b, c));
            (px, fr, sc) = (rest_px, rest_fr, rest_sc);
        }
        jobs.into_par_iter().for_each(|(s, a, b, c)| {
            a.copy_from_slice(&s.pixel);
            b.copy_from_slice(&s.face_row);
            c.copy_from_slice(&s.scale);
        });
    }
    HostRender {
        depth,
        pixel,
        face_row,
        scale,
        normal,
    }
}

/// Renders `[B][C]` depth maps on the host (no tensors), in parallel over
/// views: the forward of [`render_depth`] without the upload.
///
/// # Shapes
/// - verts: `[B * V]` world (mm); cameras: `[B][C]`, all `W x H`;
/// - returns `[B * C * H * W]` (row-major `[B][C][H][W]`), 0 = background.
pub fn render_depth_batch(
    verts: &[[f32; 3]],
    faces: &Faces,
    cameras: &[Vec<Camera>],
    config: &RasterConfig,
) -> Vec<f32> {
    render_host(verts, faces, cameras, config, false).depth
}

/// Reads a float tensor to host f32 values.
pub(crate) fn host_f32(t: Tensor<3>) -> Vec<f32> {
    t.into_data()
        .try_into_vec_as::<f32>()
        .expect("verts: float data convertible to f32")
}

/// The batch size `B` of `[B, V, 3]` vertices, `V = faces.num_verts()`
/// (panics otherwise), and their host copy `[B * V]`.
pub(crate) fn host_vertices(verts: &Tensor<3>, faces: &Faces) -> (usize, Vec<[f32; 3]>) {
    let [b, v, three] = verts.dims();
    assert!(
        three == 3 && v == faces.num_verts(),
        "verts: expected [B, V = {}, 3], got {:?}",
        faces.num_verts(),
        verts.dims()
    );
    let host = host_f32(verts.clone().detach());
    (
        b,
        host.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect(),
    )
}

/// A host pass's result joined to the graph: `[1]` holding `value` on
/// `verts`' device whose gradient w.r.t. `verts` is exactly `grad` (`[B *
/// V]`), as `value + Σ (v - detach(v)) · g`; no gradient when `verts` is
/// not tracked.
pub(crate) fn join_host_gradient(verts: &Tensor<3>, value: f64, grad: &[[f64; 3]]) -> Tensor<1> {
    let device = verts.device();
    let sum = Tensor::<1>::from_data(TensorData::new(vec![value as f32], [1]), &device);
    if !verts.is_tracked() {
        return sum;
    }
    let [b, v, _] = verts.dims();
    assert_eq!(grad.len(), b * v, "grad: expected [B * V]");
    let g: Vec<f32> = grad.iter().flatten().map(|&x| x as f32).collect();
    let g = Tensor::<3>::from_data(TensorData::new(g, [b, v, 3]), &device);
    sum + ((verts.clone() - verts.clone().detach()) * g).sum()
}

/// Renders depth maps of a batch of meshes, differentiably.
///
/// Forward: hard z-buffer, camera z (mm), 0 = background (see
/// [`crate::raster`]). Backward: for every covered pixel, the exact
/// derivative of its depth w.r.t. the world positions of the three
/// vertices of its visible face (pixel and face held fixed); no silhouette
/// gradient. Works on any backend: the vertices are read to the host,
/// rasterized there in parallel, and the result uploaded to `verts`' device.
///
/// # Shapes
/// - verts: `[B, V, 3]` world positions (mm), `V = faces.num_verts()`;
/// - cameras: `[B][C]`, every camera of image size `W x H`;
/// - returns `[B, C, H, W]`.
pub fn render_depth(
    verts: Tensor<3>,
    faces: &Faces,
    cameras: &[Vec<Camera>],
    config: &RasterConfig,
) -> Tensor<4> {
    let [b, v, three] = verts.dims();
    assert!(
        three == 3 && v == faces.num_verts(),
        "verts: expected [B, V = {}, 3], got {:?}",
        faces.num_verts(),
        verts.dims()
    );
    let (c, w, h) = check_cameras(cameras, b);
    let device = verts.device();
    let tracked = verts.is_tracked();
    let host: Vec<f32> = host_f32(verts.clone().detach());
    let host_verts: Vec<[f32; 3]> = host.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
    let r = render_host(&host_verts, faces, cameras, config, tracked);
    let shape = [b, c, h as usize, w as usize];
    let mut r = r;
    let depth_host = std::mem::take(&mut r.depth);
    let depth = Tensor::<1>::from_data(
        TensorData::new(depth_host, [b * c * (w * h) as usize]),
        &device,
    );
    if !tracked {
        return depth.reshape(shape);
    }
    let delta = verts.clone() - verts.detach();
    if r.pixel.is_empty() {
        // Keep the graph connected with an exactly zero gradient.
        let zero = (delta.sum() * 0.0).reshape([1, 1, 1, 1]);
        return depth.reshape(shape) + zero;
    }
    match config.index_chunking {
        IndexChunking::Chunked => {
            let (pixel, lin) = linear_term(delta, faces, r, INDEX_CHUNK, &device);
            let n = depth.dims()[0];
            (depth + scatter_sorted_chunked(n, &pixel, lin, &device)).reshape(shape)
        }
        IndexChunking::Whole => {
            let (pixel, lin) = linear_term(delta, faces, r, usize::MAX, &device);
            let n = pixel.len();
            let pixel = Tensor::<1, Int>::from_data(TensorData::new(pixel, [n]), &device);
            depth
                .select_assign(0, pixel, lin, IndexingUpdateOp::Add)
                .reshape(shape)
        }
    }
}

/// Largest index count of one gather or scatter: Burn 0.22's wgpu
/// `select_assign` drops the indices past 65,535, and `select`'s backward is
/// a `select_assign`, so every index op here works in chunks of this size.
const INDEX_CHUNK: usize = 32_768;

/// `t.select(0, idx)` in chunks of at most `chunk` indices (see
/// [`INDEX_CHUNK`]), concatenated.
///
/// # Shapes
/// - t: `[R, K]`; idx: `[N]` rows of `t`; returns `[N, K]`.
fn select_rows_chunked(t: Tensor<2>, idx: Vec<i64>, chunk: usize, device: &Device) -> Tensor<2> {
    let n = idx.len();
    if n <= chunk {
        // One chunk: the index list moves to the device without a copy.
        return t.select(
            0,
            Tensor::<1, Int>::from_data(TensorData::new(idx, [n]), device),
        );
    }
    let parts: Vec<Tensor<2>> = idx
        .chunks(chunk)
        .map(|c| {
            let ci = Tensor::<1, Int>::from_data(TensorData::new(c.to_vec(), [c.len()]), device);
            t.clone().select(0, ci)
        })
        .collect();
    let out = Tensor::cat(parts, 0);
    debug_assert_eq!(out.dims()[0], n);
    out
}

/// The dense `[len]` vector that is `values[i]` at `idx[i]` and 0 elsewhere,
/// for indices sorted ascending and distinct, built without one scatter over
/// the whole vector: each chunk of at most [`INDEX_CHUNK`] indices (see
/// there) is scattered into a zero segment spanning its own index range,
/// and segments and the zero gaps between them are concatenated once.
///
/// # Shapes
/// - idx: `[N]`, ascending, `< len`; values: `[N]`; returns `[len]`.
fn scatter_sorted_chunked(
    len: usize,
    idx: &[i64],
    values: Tensor<1>,
    device: &Device,
) -> Tensor<1> {
    debug_assert!(idx.windows(2).all(|w| w[0] < w[1]), "indices must ascend");
    let mut parts = Vec::new();
    let mut next = 0usize; // first index not yet covered by `parts`
    for (k, c) in idx.chunks(INDEX_CHUNK).enumerate() {
        let (lo, hi) = (c[0] as usize, c[c.len() - 1] as usize + 1);
        if lo > next {
            parts.push(Tensor::<1>::zeros([lo - next], device));
        }
        let local: Vec<i64> = c.iter().map(|&i| i - lo as i64).collect();
        let local = Tensor::<1, Int>::from_data(TensorData::new(local, [c.len()]), device);
        let v = values.clone().narrow(0, k * INDEX_CHUNK, c.len());
        parts.push(Tensor::<1>::zeros([hi - lo], device).select_assign(
            0,
            local,
            v,
            IndexingUpdateOp::Add,
        ));
        next = hi;
    }
    if len > next {
        parts.push(Tensor::<1>::zeros([len - next], device));
    }
    Tensor::cat(parts, 0)
}

/// `(pixel indices [N] on the host, Σ_k s_pk n̂_f·Δv_{f,k} [N] on `device`)`,
/// gathering in chunks of at most `chunk` indices.
fn linear_term(
    delta: Tensor<3>,
    faces: &Faces,
    r: HostRender,
    chunk: usize,
    device: &Device,
) -> (Vec<i64>, Tensor<1>) {
    let [b, v, _] = delta.dims();
    let nf = faces.len();
    let n = r.pixel.len();
    // Row b*V + vertex of every face corner, [B * F * 3].
    let mut corner = Vec::with_capacity(b * nf * 3);
    for bi in 0..b {
        let base = (bi * v) as i64;
        for tri in faces.indices() {
            corner.extend(tri.map(|k| base + k as i64));
        }
    }
    let normal = Tensor::<3>::from_data(TensorData::new(r.normal, [b * nf, 1, 3]), device);
    // a_fk = n̂_f · Δv_{f,k}: [B*F, 3]
    let a = (select_rows_chunked(delta.reshape([b * v, 3]), corner, chunk, device).reshape([
        b * nf,
        3,
        3,
    ]) * normal)
        .sum_dim(2)
        .reshape([b * nf, 3]);
    let scale = Tensor::<2>::from_data(TensorData::new(r.scale, [n, 3]), device);
    let lin = (select_rows_chunked(a, r.face_row, chunk, device) * scale)
        .sum_dim(1)
        .reshape([n]);
    (r.pixel, lin)
}

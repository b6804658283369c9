//! Depth maps reduced by a per-pixel objective on the host, differentiably.
//!
//! [`crate::render_depth`] returns the depth maps as a tensor, and its
//! backward re-expresses every covered pixel with tensor gathers and
//! scatters (arbitrary upstream gradients, but ~5 index ops over all covered
//! pixels). When the depth maps only feed a sum of per-pixel terms
//! `Σ_p φ_p(D_p)` (the depth loss is one), the upstream gradient `φ_p'(D_p)`
//! is known on the host right after rasterization. Then one host pass per
//! view gives the value and, through the analytic Jacobian of
//! [`crate::grad`], the vertex gradient
//!
//! `∂/∂v_k Σ_p φ_p(D_p) = Σ_{p: v_k ∈ f(p)} φ_p'(D_p) s_pk n̂_f`,
//!
//! which joins the graph as `value + Σ (v - detach(v)) · g` (value exactly
//! `value`, gradient exactly `g`). No per-pixel tensor op is left, so the
//! backward costs one elementwise product of `[B, V, 3]`, on any backend.

use burn::tensor::Tensor;
use rayon::prelude::*;

use crate::camera::Camera;
use crate::depth_op::{
    HostBatch, check_cameras, face_unit_normals, host_vertices, join_host_gradient,
};
use crate::grad::jacobian_scales_screen;
use crate::mesh::Faces;
use crate::raster::{NO_FACE, RasterConfig, SCRATCH, zbuffer_view};

/// A per-pixel objective `φ_p(D_p)` of rendered depth, evaluated on the host.
///
/// Called only on covered pixels (`D_p > 0`); background pixels contribute
/// nothing and have no gradient (no silhouette gradient), so an objective
/// must be zero on the background to be represented exactly. Closures
/// `Fn(usize, f32) -> Option<(f64, f64)> + Sync` implement it.
pub trait PixelObjective: Sync {
    /// `Some((φ_p(D_p), dφ_p/dD_p))` for covered pixel `pixel` (flat index
    /// into `[B * C * H * W]`) of depth `depth` (mm), or `None` when the
    /// pixel does not count (e.g. no ground-truth depth there).
    fn value_and_derivative(&self, pixel: usize, depth: f32) -> Option<(f64, f64)>;
}

impl<F> PixelObjective for F
where
    F: Fn(usize, f32) -> Option<(f64, f64)> + Sync + ?Sized,
{
    fn value_and_derivative(&self, pixel: usize, depth: f32) -> Option<(f64, f64)> {
        self(pixel, depth)
    }
}

/// Result of [`render_depth_pixel_objective`].
#[derive(Debug, Clone)]
pub struct PixelObjectiveSum {
    /// `Σ_p φ_p(D_p)` over the counted pixels, accumulated in f64.
    pub value: f64,
    /// `[1]`: `value` on the vertices' device, differentiable w.r.t. them
    /// when they are tracked.
    pub sum: Tensor<1>,
    /// Number of pixels where the objective returned `Some`.
    pub counted: usize,
}

/// Host result of one batch: value, count and (optionally) the vertex
/// gradient.
pub(crate) struct HostObjective {
    pub value: f64,
    pub counted: usize,
    /// `[B * V]` gradient, empty when not requested.
    pub grad: Vec<[f64; 3]>,
}

/// Per view: value, count and the per-pixel corner weights
/// `(face, φ' s_p0, φ' s_p1, φ' s_p2)`.
struct ViewObjective {
    value: f64,
    counted: usize,
    corners: Vec<(u32, [f32; 3])>,
}

/// Renders `[B][C]` views in parallel and reduces them with `objective`;
/// with `with_grad` also the gradient w.r.t. the world vertices (f64).
///
/// # Shapes
/// - verts: `[B * V]` world (mm); cameras: `[B][C]`, all `W x H`.
pub(crate) fn pixel_objective_host(
    verts: &[[f32; 3]],
    faces: &Faces,
    cameras: &[Vec<Camera>],
    config: &RasterConfig,
    objective: &(impl PixelObjective + ?Sized),
    with_grad: bool,
) -> HostObjective {
    let HostBatch {
        nv,
        nf,
        batch,
        views: c,
        npix,
    } = HostBatch::new(verts, faces, cameras);
    let normal = if with_grad {
        face_unit_normals(verts, faces, batch)
    } else {
        Vec::new()
    };
    // The depth maps are not kept: each view renders into a per-thread
    // buffer (no large fresh allocation per call).
    let views: Vec<ViewObjective> = (0..batch * c)
        .into_par_iter()
        .map(|view| {
            SCRATCH.with_borrow_mut(|scratch| {
                let (b, ci) = (view / c, view % c);
                let cam = &cameras[b][ci];
                let vb = &verts[b * nv..(b + 1) * nv];
                let mut depth_view = std::mem::take(&mut scratch.depth);
                depth_view.resize(npix, 0.0);
                zbuffer_view(vb, faces, cam, config, &mut depth_view, scratch);
                let covered = if with_grad {
                    scratch.face.iter().filter(|&&f| f != NO_FACE).count()
                } else {
                    0
                };
                let mut out = ViewObjective {
                    value: 0.0,
                    counted: 0,
                    corners: Vec::with_capacity(covered),
                };
                let base = view * npix;
                for (p, &f) in scratch.face.iter().enumerate() {
                    if f == NO_FACE {
                        continue;
                    }
                    let Some((value, slope)) =
                        objective.value_and_derivative(base + p, depth_view[p])
                    else {
                        continue;
                    };
                    out.value += value;
                    out.counted += 1;
                    if !with_grad || slope == 0.0 {
                        continue;
                    }
                    let tri = faces.indices()[f as usize];
                    let inv_z = tri.map(|k| scratch.proj.inv_z[k as usize]);
                    let nrm = &normal[(b * nf + f as usize) * 3..][..3];
                    let nrm = [nrm[0] as f64, nrm[1] as f64, nrm[2] as f64];
                    let v0 = vb[tri[0] as usize].map(|x| x as f64);
                    let s = jacobian_scales_screen(
                        scratch.lambda[p],
                        inv_z,
                        depth_view[p] as f64,
                        nrm,
                        v0,
                        cam.campos,
                    );
                    out.corners
                        .push((f as u32, s.map(|sk| (slope * sk) as f32)));
                }
                scratch.depth = depth_view;
                out
            })
        })
        .collect();

    let value = views.iter().map(|v| v.value).sum();
    let counted = views.iter().map(|v| v.counted).sum();
    let mut grad = Vec::new();
    if with_grad {
        // Per sample, its views in order: deterministic for any thread count.
        // Written, not calloc'd: zero pages read first and then written
        // fault twice (copy-on-write plus a TLB shootdown).
        grad.reserve_exact(batch * nv);
        grad.resize(batch * nv, [0.0f64; 3]);
        grad.par_chunks_mut(nv)
            .zip(views.par_chunks(c))
            .enumerate()
            .for_each(|(b, (gb, vs))| {
                for view in vs {
                    for &(f, weight) in &view.corners {
                        let tri = faces.indices()[f as usize];
                        let n = &normal[(b * nf + f as usize) * 3..][..3];
                        for k in 0..3 {
                            let g = &mut gb[tri[k] as usize];
                            let wk = weight[k] as f64;
                            for d in 0..3 {
                                g[d] += wk * n[d] as f64;
                            }
                        }
                    }
                }
            });
    }
    HostObjective {
        value,
        counted,
        grad,
    }
}

/// Renders depth maps of a batch of meshes and reduces them with a
/// per-pixel objective, differentiably: `Σ_p φ_p(D_p)`.
///
/// Forward: the same hard z-buffer as [`crate::render_depth`]. Backward:
/// `φ_p'(D_p)` times the exact derivative of each covered pixel's depth
/// w.r.t. its visible face's vertices (pixel and face held fixed), summed on
/// the host; no silhouette gradient. The value is accumulated in f64, the
/// gradient in f64 and uploaded as f32. Works on any backend and keeps no
/// per-pixel tensors.
///
/// # Shapes
/// - verts: `[B, V, 3]` world positions (mm), `V = faces.num_verts()`;
/// - cameras: `[B][C]`, every camera of image size `W x H`;
/// - pixel indices passed to `objective`: flat into `[B, C, H, W]`;
/// - returns `sum: [1]`.
pub fn render_depth_pixel_objective(
    verts: Tensor<3>,
    faces: &Faces,
    cameras: &[Vec<Camera>],
    config: &RasterConfig,
    objective: &(impl PixelObjective + ?Sized),
) -> PixelObjectiveSum {
    let (b, host_verts) = host_vertices(&verts, faces);
    check_cameras(cameras, b);
    let tracked = verts.is_tracked();
    let r = pixel_objective_host(&host_verts, faces, cameras, config, objective, tracked);
    let sum = join_host_gradient(&verts, r.value, &r.grad);
    PixelObjectiveSum {
        value: r.value,
        sum,
        counted: r.counted,
    }
}

//! The analytic depth gradient (what the reference renderer gave the depth loss).
//!
//! For a covered pixel `p` with visible face `f = (v0, v1, v2)`, pixel ray
//! and face held fixed, the depth is the ray's intersection with the face's
//! plane. Moving vertex `v_k` by `δ` moves the plane at the hit point by
//! `w_k (n̂ · δ)` along the unit normal `n̂`, so
//!
//! `∂D_p / ∂v_k = w_k · D_p / (n̂ · (v0 - campos)) · n̂`   (world space),
//!
//! with `w_k` the perspective-correct barycentrics. This holds in camera
//! space too (`n̂·(v0 - campos)` is rotation invariant) and does not depend on
//! the intrinsics or the crop affine except through which ray the pixel is.
//! Uncovered pixels have zero gradient; there is no silhouette gradient.

use crate::camera::Camera;
use crate::mesh::Faces;
use crate::raster::{Fragments, NO_FACE};

#[inline]
pub(crate) fn sub3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
pub(crate) fn cross3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline]
pub(crate) fn dot3(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Unit normal `(v1 - v0) x (v2 - v0) / |.|` of a world-space face (zero if degenerate).
#[inline]
pub(crate) fn unit_normal(p: [[f64; 3]; 3]) -> [f64; 3] {
    let n = cross3(sub3(p[1], p[0]), sub3(p[2], p[0]));
    let len = dot3(n, n).sqrt();
    if len > 0.0 {
        [n[0] / len, n[1] / len, n[2] / len]
    } else {
        [0.0; 3]
    }
}

/// `1 / (n̂ · (v0 - campos))`, the inverse distance of the face's plane from
/// the camera centre, or `None` when the plane passes (nearly) through it.
#[inline]
fn inverse_plane_distance(normal: [f64; 3], v0: [f64; 3], campos: [f64; 3]) -> Option<f64> {
    let d = sub3(v0, campos);
    let denom = dot3(normal, d);
    (denom * denom >= 1e-18 * dot3(d, d)).then(|| 1.0 / denom)
}

/// Scalar factors `s_k = w_k D / (n̂ · (v0 - campos))` so that
/// `∂D/∂v_k = s_k n̂`; zeros when the plane passes (nearly) through the camera.
#[inline]
pub(crate) fn jacobian_scales(
    bary: [f64; 3],
    depth: f64,
    normal: [f64; 3],
    v0: [f64; 3],
    campos: [f64; 3],
) -> [f64; 3] {
    let Some(inv) = inverse_plane_distance(normal, v0, campos) else {
        return [0.0; 3];
    };
    let c = depth * inv;
    [bary[0] * c, bary[1] * c, bary[2] * c]
}

/// [`jacobian_scales`] from the screen-space barycentrics `λ` (of vertices
/// 0 and 1) and the vertices' `1/z`, with one division: `w_k = (λ_k/z_k) D`
/// (perspective-correct barycentrics, `D = 1 / Σ_j λ_j/z_j`), so
/// `s_k = λ_k/z_k · D² / (n̂ · (v0 - campos))`. The hot path of the
/// renderer's host objective; equal to the general form up to rounding.
#[inline]
pub(crate) fn jacobian_scales_screen(
    lambda: [f32; 2],
    inv_z: [f64; 3],
    depth: f64,
    normal: [f64; 3],
    v0: [f64; 3],
    campos: [f64; 3],
) -> [f64; 3] {
    let Some(inv) = inverse_plane_distance(normal, v0, campos) else {
        return [0.0; 3];
    };
    let c = depth * depth * inv;
    let (l0, l1) = (lambda[0] as f64, lambda[1] as f64);
    [
        l0 * inv_z[0] * c,
        l1 * inv_z[1] * c,
        (1.0 - l0 - l1) * inv_z[2] * c,
    ]
}

fn f64v(p: [f32; 3]) -> [f64; 3] {
    [p[0] as f64, p[1] as f64, p[2] as f64]
}

/// Jacobian of one pixel's depth w.r.t. the world positions of its visible
/// face's vertices: `(face, [∂D/∂v0, ∂D/∂v1, ∂D/∂v2])`, or `None` if the
/// pixel is background.
///
/// # Shapes
/// - verts: `[V]` world (mm); fragments: `[H][W]` of `camera`; pixel: `j * W + i`.
pub fn depth_vertex_jacobian(
    verts: &[[f32; 3]],
    faces: &Faces,
    camera: &Camera,
    fragments: &Fragments,
    pixel: usize,
) -> Option<(u32, [[f64; 3]; 3])> {
    assert_eq!(verts.len(), faces.num_verts(), "verts: expected [V]");
    assert_eq!(
        fragments.face.len(),
        camera.width as usize * camera.height as usize,
        "fragments: expected [H][W] of the camera"
    );
    let f = fragments.face[pixel];
    if f == NO_FACE {
        return None;
    }
    let tri = faces.indices()[f as usize];
    let p = tri.map(|k| f64v(verts[k as usize]));
    let n = unit_normal(p);
    let s = jacobian_scales(
        fragments.bary[pixel].map(|x| x as f64),
        fragments.depth[pixel] as f64,
        n,
        p[0],
        camera.campos,
    );
    Some((f as u32, s.map(|sk| [sk * n[0], sk * n[1], sk * n[2]])))
}

/// Vector-Jacobian product of batched depth maps: `∂(Σ_p g_p D_p)/∂v`, in
/// f64, computed directly on the host (the reference the Burn op is tested
/// against; also usable for a host-only backward).
///
/// # Shapes
/// - verts: `[B * V]` world (mm); cameras: `[B][C]`;
/// - fragments: `[B * C]` (index `b * C + c`), each `[H][W]`;
/// - grad_depth: `[B * C * H * W]`;
/// - returns `[B * V]`.
pub fn depth_vjp(
    verts: &[[f32; 3]],
    faces: &Faces,
    cameras: &[Vec<Camera>],
    fragments: &[Fragments],
    grad_depth: &[f32],
) -> Vec<[f64; 3]> {
    let nv = faces.num_verts();
    let b = cameras.len();
    assert_eq!(verts.len(), b * nv, "verts: expected [B * V]");
    let views: usize = cameras.iter().map(Vec::len).sum();
    assert_eq!(fragments.len(), views, "fragments: expected [B * C]");
    let mut grad = vec![[0.0f64; 3]; b * nv];
    let mut offset = 0;
    let mut view = 0;
    for (bi, cams) in cameras.iter().enumerate() {
        let vb = &verts[bi * nv..(bi + 1) * nv];
        for cam in cams {
            let frag = &fragments[view];
            let npix = frag.face.len();
            assert!(
                grad_depth.len() >= offset + npix,
                "grad_depth: expected [B * C * H * W]"
            );
            for p in 0..npix {
                let g = grad_depth[offset + p] as f64;
                if g == 0.0 {
                    continue;
                }
                if let Some((f, jac)) = depth_vertex_jacobian(vb, faces, cam, frag, p) {
                    let tri = faces.indices()[f as usize];
                    for k in 0..3 {
                        let gv = &mut grad[bi * nv + tri[k] as usize];
                        for d in 0..3 {
                            gv[d] += g * jac[k][d];
                        }
                    }
                }
            }
            offset += npix;
            view += 1;
        }
    }
    assert_eq!(
        offset,
        grad_depth.len(),
        "grad_depth: expected [B * C * H * W]"
    );
    grad
}

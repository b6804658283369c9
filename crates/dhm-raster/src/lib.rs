//! dhm-raster: cameras, a fast differentiable hard z-buffer depth renderer
//! on Burn tensors, and preview shading.
//!
//! - [`camera`]: pinhole [`Camera`] with an optional crop affine; pixel
//!   centres at integer coordinates ([`PIXEL_CENTER`]).
//! - [`raster`]: host rasterizer producing [`Fragments`] (face id,
//!   barycentrics, depth per pixel); parallel over views with rayon.
//! - [`grad`]: the analytic depth gradient (inside covered pixels only, as in
//!   the reference Neural 3D Mesh Renderer); no silhouette gradient.
//! - [`render_depth`]: the differentiable Burn op `[B, V, 3] -> [B, C, H, W]`,
//!   on any backend (host rasterization, upload of the result).
//! - [`render_depth_pixel_objective`]: rendered depth reduced by a per-pixel
//!   host objective `Σ_p φ_p(D_p)` (the depth loss), value and vertex
//!   gradient from one host pass: no per-pixel tensor ops.
//! - [`shade`](mod@shade): Lambert head-light previews and PNG encoding
//!   (the bytes; callers write them).
//! - [`texture`]: UV texel maps of a mesh and camera images unwrapped into
//!   them, with the vertex gradient of a host texture objective (the
//!   texture consistency loss).
//! - [`draw`]: the one pixel-drawing kit of the preview images (pixels,
//!   rectangles, discs, lines, a bitmap font).
//!
//! It is not a general renderer: no clipping at the near plane (faces
//! crossing it are dropped), no anti-aliasing, no textured shading. It knows nothing
//! of hand models, losses or datasets.

mod camera;
mod depth_op;
pub mod draw;
mod error;
mod grad;
mod mesh;
mod objective;
pub mod primitives;
mod raster;
mod shade;
pub mod texture;

#[cfg(test)]
mod tests;

pub use camera::{Camera, ImageAffine, Intrinsics, PIXEL_CENTER, PixelCenter, crop_affine};
pub use depth_op::{render_depth, render_depth_batch};
pub use error::RasterError;
pub use grad::{depth_vertex_jacobian, depth_vjp};
pub use mesh::Faces;
pub use objective::{PixelObjective, PixelObjectiveSum, render_depth_pixel_objective};
pub use raster::{
    CullMode, DepthMap, Fragments, IndexChunking, NO_FACE, RasterConfig, rasterize,
    rasterize_batch, render_depth_maps,
};
pub use shade::{
    Albedo, SKIN_COLOR, ShadeConfig, ShadingNormals, UvTexture, depth_png, depth_to_gray, rgb_png,
    shade,
};

//! Host kernels of the encoder backbone on the CPU, channel-major: a
//! batch of feature maps is a row-major `[C, B H W]` matrix (channel
//! planes, the batch inside), so every GEMM runs along the pixels, its
//! long side, and batch norm reads each channel as one contiguous row.
//!
//! - Convolution: `Y = W P(X)`, where `P(X)` (`[C_in kh kw, B Ho Wo]`,
//!   zero padding) are the input's patches and `W` the weights in Burn's
//!   `[C_out, C_in kh kw]` layout. One GEMM forward; the weight gradient
//!   `dW = dY P(X)^T` is one GEMM; the input gradient is one GEMM, `dP =
//!   W^T dY`, then the patch gradients added back into the input's
//!   positions ([`add_patches_into`]). A 1x1 stride-1 convolution uses `X`
//!   itself as `P(X)`.
//! - Batch norm over each channel's `B H W` values, with batch or running
//!   statistics, its ReLU fused ([`normalize`], [`normalize_backward`]).
//! - Max pool with the index of each window's maximum, and its backward.
//! - Global average pool and its backward.
//!
//! The GEMMs are the `gemm` crate's (the one Burn's CPU backend uses for
//! its matmul), picked per instruction set at run time. Every kernel is
//! generic over [`Real`] (`f32` for training, `f64` for gradient checks).
//! `tests` compares them with direct loops; [`crate::nn::host_backbone`]'s
//! tests compare the whole backbone with Burn's tensor ops.

#[cfg(test)]
use std::borrow::Cow;
use std::ops::{Div, Sub};

use dhm_skin::host_lbs::HostFloat;

use rayon::prelude::*;

use super::row_dots::row_dots;

/// A float type the kernels run in: a [`HostFloat`] with the rest of the
/// arithmetic they need.
pub trait Real:
    HostFloat + PartialOrd + Sub<Output = Self> + Div<Output = Self> + std::fmt::Debug
{
    /// Zero.
    const ZERO: Self;
    /// One.
    const ONE: Self;
    /// `f32` (the type the vector kernels are compiled for).
    const IS_F32: bool;
    /// `self + a b`, as one fused multiply-add when `FUSED` (compile it
    /// where the CPU has one: elsewhere it is a slow library call).
    fn madd<const FUSED: bool>(self, a: Self, b: Self) -> Self;
    /// The values as f32, when they are.
    fn f32_slice(values: &[Self]) -> Option<&[f32]>;
    /// A tile of accumulators as f32, when they are.
    fn f32_tile<const L: usize, const R: usize>(
        tile: &mut [[[Self; L]; R]; R],
    ) -> Option<&mut [[[f32; L]; R]; R]>;
}

/// `Real` for a float type; `$as_f32` turns its slices and tiles into f32
/// ones where it is f32.
macro_rules! impl_real {
    ($t:ty, $is_f32:expr, |$v:ident| $as_f32:expr) => {
        impl Real for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const IS_F32: bool = $is_f32;
            #[inline(always)]
            fn f32_slice(values: &[Self]) -> Option<&[f32]> {
                let $v = values;
                $as_f32
            }
            #[inline(always)]
            fn f32_tile<const L: usize, const R: usize>(
                tile: &mut [[[Self; L]; R]; R],
            ) -> Option<&mut [[[f32; L]; R]; R]> {
                let $v = tile;
                $as_f32
            }
            #[inline(always)]
            fn madd<const FUSED: bool>(self, a: Self, b: Self) -> Self {
                if FUSED {
                    a.mul_add(b, self)
                } else {
                    self + a * b
                }
            }
        }
    };
}

impl_real!(f32, true, |v| Some(v));
impl_real!(f64, false, |v| {
    let _ = v;
    None
});

/// A strided row-major view of a `[rows, cols]` matrix in a slice:
/// entry `(r, c)` is `data[r * row_stride + c * col_stride]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MatRef<'a, T> {
    pub data: &'a [T],
    pub rows: usize,
    pub cols: usize,
    pub row_stride: usize,
    pub col_stride: usize,
}

impl<'a, T> MatRef<'a, T> {
    /// A contiguous row-major `[rows, cols]` matrix.
    pub fn rows(data: &'a [T], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            row_stride: cols,
            col_stride: 1,
        }
    }

    /// The transpose of a contiguous row-major `[cols, rows]` matrix.
    pub fn transposed(data: &'a [T], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            row_stride: 1,
            col_stride: rows,
        }
    }

    /// Every entry lies inside `data`.
    fn check(&self, what: &str) {
        if self.rows == 0 || self.cols == 0 {
            return;
        }
        let last = (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride;
        assert!(
            last < self.data.len(),
            "gemm: {what} [{}, {}] (strides {}, {}) needs {} values, has {}",
            self.rows,
            self.cols,
            self.row_stride,
            self.col_stride,
            last + 1,
            self.data.len()
        );
    }
}

/// Products at least this large (`m n k`) use every rayon thread.
const PARALLEL_GEMM_WORK: usize = 1 << 21;

/// How a contiguous `[m, n]` result is stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Layout {
    /// Entry `(r, c)` at `r n + c`.
    RowMajor,
    /// Entry `(r, c)` at `r + c m`.
    ColumnMajor,
}

/// `dst = a b` (or `dst += a b` with `accumulate`), `dst` a contiguous
/// `[a.rows, b.cols]` matrix in `layout`. The GEMM vectorises along the
/// columns of a column-major result (rows of a row-major one).
#[cfg(test)]
pub(crate) fn gemm<T: Real>(
    dst: &mut [T],
    accumulate: bool,
    layout: Layout,
    a: MatRef<'_, T>,
    b: MatRef<'_, T>,
) {
    assert_eq!(
        dst.len(),
        a.rows * b.cols,
        "gemm: dst has {} values, expected {} x {}",
        dst.len(),
        a.rows,
        b.cols
    );
    // SAFETY: `dst` holds the `m n` initialised values the product needs.
    #[allow(unsafe_code)]
    unsafe {
        gemm_raw(dst.as_mut_ptr(), accumulate, layout, a, b)
    };
}

/// `a b` in a new contiguous `[a.rows, b.cols]` matrix in `layout`,
/// written once by the GEMM (no zeroing pass first).
pub(crate) fn gemm_new<T: Real>(layout: Layout, a: MatRef<'_, T>, b: MatRef<'_, T>) -> Vec<T> {
    let len = a.rows * b.cols;
    let mut dst = Vec::<T>::with_capacity(len);
    // SAFETY: the buffer has room for `len` values; `gemm_raw` without
    // `accumulate` writes every one of them (zeros when the inner dimension
    // is 0) and reads none before, so all `len` are initialised when the
    // length is set.
    #[allow(unsafe_code)]
    unsafe {
        gemm_raw(dst.as_mut_ptr(), false, layout, a, b);
        dst.set_len(len);
    }
    dst
}

/// The product behind [`gemm`] and [`gemm_new`].
///
/// # Safety
/// `dst` must be valid for writes of `a.rows * b.cols` values, and for
/// reads of as many initialised values when `accumulate`.
#[allow(unsafe_code)]
unsafe fn gemm_raw<T: Real>(
    dst: *mut T,
    accumulate: bool,
    layout: Layout,
    a: MatRef<'_, T>,
    b: MatRef<'_, T>,
) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "gemm: inner dimensions {k} and {}", b.rows);
    a.check("lhs");
    b.check("rhs");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            // SAFETY: `dst` is valid for `m n` writes (the caller's contract).
            unsafe { std::ptr::write_bytes(dst, 0, m * n) };
        }
        return;
    }
    let (dst_cs, dst_rs) = match layout {
        Layout::RowMajor => (1, n as isize),
        Layout::ColumnMajor => (m as isize, 1),
    };
    let parallelism = if m * n * k >= PARALLEL_GEMM_WORK {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: `gemm::gemm` reads `lhs` at `r * lhs_rs + c * lhs_cs` for
    // r < m, c < k and `rhs` at `r * rhs_rs + c * rhs_cs` for r < k, c < n,
    // inside their slices by `MatRef::check`; it writes `dst` at
    // `r * dst_rs + c * dst_cs` for r < m, c < n, at most m n - 1 in
    // either layout, inside `dst` (valid for m n values, the caller's
    // contract), and reads it only when `accumulate`. `dst` is a distinct
    // allocation from the two borrowed inputs. `T` is f32 or f64 (the only
    // `Real`s), types `gemm` supports.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            dst_cs,
            dst_rs,
            accumulate,
            a.data.as_ptr(),
            a.col_stride as isize,
            a.row_stride as isize,
            b.data.as_ptr(),
            b.col_stride as isize,
            b.row_stride as isize,
            T::ONE,
            T::ONE,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// The geometry of one convolution on a channel-major batch (no
/// dilation, one group).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ConvGeometry {
    pub batch: usize,
    pub height: usize,
    pub width: usize,
    pub c_in: usize,
    pub c_out: usize,
    pub kernel: [usize; 2],
    pub stride: [usize; 2],
    /// Top, left, bottom, right.
    pub padding: [usize; 4],
    pub out_height: usize,
    pub out_width: usize,
}

impl ConvGeometry {
    /// # Panics
    /// If the padded input is smaller than the kernel or a stride is 0.
    pub fn new(
        batch: usize,
        [height, width]: [usize; 2],
        [c_in, c_out]: [usize; 2],
        kernel: [usize; 2],
        stride: [usize; 2],
        padding: [usize; 4],
    ) -> Self {
        assert!(stride[0] > 0 && stride[1] > 0, "conv: stride must be > 0");
        let (ph, pw) = (
            height + padding[0] + padding[2],
            width + padding[1] + padding[3],
        );
        assert!(
            ph >= kernel[0] && pw >= kernel[1],
            "conv: padded input {ph}x{pw} is smaller than the kernel {kernel:?}"
        );
        Self {
            batch,
            height,
            width,
            c_in,
            c_out,
            kernel,
            stride,
            padding,
            out_height: (ph - kernel[0]) / stride[0] + 1,
            out_width: (pw - kernel[1]) / stride[1] + 1,
        }
    }

    /// Images per chunk of the convolution: the whole batch when its patch
    /// matrix holds at most [`WHOLE_PATCH_VALUES`] values (or is the input
    /// itself), else as many images as fill [`CHUNK_PATCH_VALUES`] (at
    /// least one).
    pub fn images_per_chunk(&self) -> usize {
        let per_image = self.patch_len() * self.out_height * self.out_width;
        if self.is_pointwise() || per_image * self.batch <= WHOLE_PATCH_VALUES {
            self.batch
        } else {
            (CHUNK_PATCH_VALUES / per_image.max(1)).clamp(1, self.batch)
        }
    }

    /// The same convolution over `batch` images.
    fn with_batch(&self, batch: usize) -> Self {
        Self { batch, ..*self }
    }

    /// Output pixels of the batch, `B Ho Wo` (columns of `P(X)` and `Y`).
    pub fn out_pixels(&self) -> usize {
        self.batch * self.out_height * self.out_width
    }

    /// Input pixels of the batch, `B H W`.
    pub fn in_pixels(&self) -> usize {
        self.batch * self.height * self.width
    }

    /// Rows of `P(X)`, `C_in kh kw`.
    pub fn patch_len(&self) -> usize {
        self.c_in * self.kernel[0] * self.kernel[1]
    }

    /// `P(X) = X`: a 1x1 kernel, stride 1, no padding.
    pub fn is_pointwise(&self) -> bool {
        self.kernel == [1, 1] && self.stride == [1, 1] && self.padding == [0; 4]
    }

    /// The input row of kernel row `ky` at output row `oy`, `None` in the
    /// padding.
    #[inline(always)]
    fn input_row(&self, oy: usize, ky: usize) -> Option<usize> {
        (oy * self.stride[0] + ky)
            .checked_sub(self.padding[0])
            .filter(|&iy| iy < self.height)
    }

    /// The outputs `ox` of one row whose kernel column `kx` lies inside the
    /// image: `ox_first..ox_end`, reading input column `ox * sx + kx - pl`.
    #[inline(always)]
    fn inside_columns(&self, kx: usize) -> std::ops::Range<usize> {
        let (sx, pl) = (self.stride[1], self.padding[1]);
        // ox * sx + kx >= pl and ox * sx + kx - pl < W.
        let first = pl.saturating_sub(kx).div_ceil(sx);
        let end = if self.width + pl > kx {
            (self.width + pl - kx).div_ceil(sx).min(self.out_width)
        } else {
            0
        };
        first.min(end)..end
    }
}

/// `P(X)`: the patches of a channel-major input `[C_in, B H W]` as
/// `[C_in kh kw, B Ho Wo]` (rows in `(c, ky, kx)` order, the order of
/// Burn's `[C_out, C_in, kh, kw]` weights), zeros in the padding.
pub(crate) fn patches<T: Real>(x: &[T], g: &ConvGeometry) -> Vec<T> {
    assert_eq!(x.len(), g.c_in * g.in_pixels(), "patches: input length");
    let cols = g.out_pixels();
    if g.patch_len() * cols == 0 {
        return Vec::new();
    }
    let taps = g.kernel[0] * g.kernel[1];
    let out_plane = g.out_height * g.out_width;
    // With a column stride s, each input row is first split into its s
    // column phases (`x[.., j s + ph]` as row `ph`), so that every patch
    // row reads a contiguous run.
    let sx = g.stride[1];
    let phase_width = g.width.div_ceil(sx);
    let phased: Vec<T>;
    let (rows, row_len) = if sx == 1 {
        (x, g.width)
    } else {
        let mut ph = vec![T::ZERO; x.len() / g.width * sx * phase_width];
        ph.par_chunks_mut(sx * phase_width)
            .zip(x.par_chunks(g.width))
            .with_min_len(min_items(g.width))
            .for_each(|(dst, src)| {
                for (phase, part) in dst.chunks_exact_mut(phase_width).enumerate() {
                    for (d, &v) in part.iter_mut().zip(src.iter().skip(phase).step_by(sx)) {
                        *d = v;
                    }
                }
            });
        phased = ph;
        (&phased[..], sx * phase_width)
    };
    let plane = g.height * row_len;
    // Every value is written once (zeros in the padding), no zeroing pass.
    // SAFETY: the closure writes each of its row's `B Ho Wo` values: every
    // `(b, oy)` run of `Wo` values is zero-filled where its input row is in
    // the padding, else zero-filled outside `inside` and copied inside.
    #[allow(unsafe_code)]
    let (p, _) = unsafe {
        rows_written_once(g.patch_len(), cols, |row, dst| {
            let (c, t) = (row / taps, row % taps);
            let (ky, kx) = (t / g.kernel[1], t % g.kernel[1]);
            let inside = g.inside_columns(kx);
            let n = inside.len();
            // The first input column read, and where it lies in its row.
            let ix0 = (inside.start * sx + kx).wrapping_sub(g.padding[1]);
            let offset = if n == 0 {
                0
            } else {
                (ix0 % sx) * phase_width + ix0 / sx
            };
            for b in 0..g.batch {
                let src = &rows[(c * g.batch + b) * plane..][..plane];
                for oy in 0..g.out_height {
                    let out = &mut dst[b * out_plane + oy * g.out_width..][..g.out_width];
                    let zero = std::mem::MaybeUninit::new(T::ZERO);
                    let Some(iy) = g.input_row(oy, ky) else {
                        out.fill(zero);
                        continue;
                    };
                    let row_in = &src[iy * row_len..(iy + 1) * row_len];
                    let (before, rest) = out.split_at_mut(inside.start);
                    let (within, after) = rest.split_at_mut(n);
                    before.fill(zero);
                    after.fill(zero);
                    within.write_copy_of_slice(&row_in[offset..offset + n]);
                }
            }
        })
    };
    p
}

/// The adjoint of [`patches`]: every patch entry added back into its input
/// position, `[C_in, B H W]`.
///
/// Gathered an input row at a time: the row's sums start at zero and take
/// the taps in order, each input value at most one entry a tap, so the
/// values are those of scattering the taps one after another into a zeroed
/// input, with each input row written once.
pub(crate) fn add_patches_into<T: Real>(dp: &[T], g: &ConvGeometry) -> Vec<T> {
    let cols = g.out_pixels();
    assert_eq!(
        dp.len(),
        g.patch_len() * cols,
        "add_patches_into: patch length"
    );
    let plane = g.height * g.width;
    let mut dx = vec![T::ZERO; g.c_in * g.in_pixels()];
    if dx.is_empty() {
        return dx;
    }
    let taps = g.kernel[0] * g.kernel[1];
    let out_plane = g.out_height * g.out_width;
    let (sy, sx) = (g.stride[0], g.stride[1]);
    // Per tap: its kernel row and the outputs of a row whose column lies
    // inside, with the first input column they read.
    let tap_columns: Vec<_> = (0..taps)
        .map(|t| {
            let (ky, kx) = (t / g.kernel[1], t % g.kernel[1]);
            let inside = g.inside_columns(kx);
            let ix0 = (inside.start * sx + kx).wrapping_sub(g.padding[1]);
            (ky, inside, ix0)
        })
        .collect();
    // The output row that reads input row `iy` through kernel row `ky`.
    let output_row = |iy: usize, ky: usize| {
        (iy + g.padding[0])
            .checked_sub(ky)
            .filter(|d| d % sy == 0)
            .map(|d| d / sy)
            .filter(|&oy| oy < g.out_height)
    };
    // One input channel per work item: its taps write only its planes.
    dx.par_chunks_mut(g.in_pixels())
        .with_min_len(min_items(g.in_pixels() * taps))
        .enumerate()
        .for_each(|(c, channel)| {
            let rows = &dp[c * taps * cols..(c + 1) * taps * cols];
            for (b, image) in channel.chunks_exact_mut(plane).enumerate() {
                for (iy, row_in) in image.chunks_exact_mut(g.width).enumerate() {
                    for (t, (ky, inside, ix0)) in tap_columns.iter().enumerate() {
                        let Some(oy) = output_row(iy, *ky) else {
                            continue;
                        };
                        let from =
                            &rows[t * cols + b * out_plane + oy * g.out_width..][..g.out_width];
                        if sx == 1 {
                            let n = inside.len();
                            add(&mut row_in[*ix0..*ix0 + n], &from[inside.clone()]);
                        } else {
                            for (k, ox) in inside.clone().enumerate() {
                                row_in[ix0 + k * sx] += from[ox];
                            }
                        }
                    }
                }
            }
        });
    dx
}

/// Values per parallel work item of the elementwise and per-channel loops
/// (smaller ones cost more in scheduling than they save).
const ITEM_VALUES: usize = 1 << 14;

/// The least number of `len`-value items per parallel task.
fn min_items(len: usize) -> usize {
    ITEM_VALUES.div_ceil(len.max(1))
}

/// `dst += src`.
#[inline(always)]
fn add<T: Real>(dst: &mut [T], src: &[T]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d += s;
    }
}

/// `P(X)`, borrowed when it is `X`.
#[cfg(test)]
pub(crate) fn patches_of<'a, T: Real>(x: &'a [T], g: &ConvGeometry) -> Cow<'a, [T]> {
    if g.is_pointwise() {
        Cow::Borrowed(x)
    } else {
        Cow::Owned(patches(x, g))
    }
}

/// `Y = W P(X)` from the patches `p` of [`patches_of`].
///
/// # Shapes
/// - `p`: `[C_in kh kw, B Ho Wo]`; `w`: `[C_out, C_in kh kw]` (Burn's layout)
/// - returns `[C_out, B Ho Wo]`
pub(crate) fn conv_forward<T: Real>(p: &[T], g: &ConvGeometry, w: &[T]) -> Vec<T> {
    let (cols, k, co) = (g.out_pixels(), g.patch_len(), g.c_out);
    assert_eq!(w.len(), co * k, "conv_forward: weights");
    // As Y^T = P^T W^T: the pixels are the GEMM's long, vectorised side.
    gemm_new(
        Layout::ColumnMajor,
        MatRef::transposed(p, cols, k),
        MatRef::transposed(w, k, co),
    )
}

/// Weight gradients take [`row_dots`] when the pixels are at least this
/// many times `max(C_out, C_in kh kw)` (measured on the encoder's layers,
/// `docs/benchmarks.md`).
const ROW_DOTS_PIXELS_PER_ENTRY: usize = 4;

/// Gradients of [`conv_forward`]: `dW = dY P(X)^T` (`[C_out, C_in kh
/// kw]`) and, when `input_gradient`, `dX` (`[C_in, B H W]`).
///
/// # Shapes
/// - `p`, `w` as [`conv_forward`]; `dy`: `[C_out, B Ho Wo]`
pub(crate) fn conv_backward<T: Real>(
    p: &[T],
    g: &ConvGeometry,
    w: &[T],
    dy: &[T],
    input_gradient: bool,
) -> (Vec<T>, Option<Vec<T>>) {
    let (cols, k, co) = (g.out_pixels(), g.patch_len(), g.c_out);
    assert_eq!(dy.len(), co * cols, "conv_backward: output gradient");
    assert_eq!(w.len(), co * k, "conv_backward: weights");
    // dW[o, j] = Σ_p dY[o, p] P[j, p]. With many pixels per entry of dW,
    // as dot products along them; otherwise as a GEMM (which does better
    // when dW is large and the pixels few).
    let dw = if cols >= ROW_DOTS_PIXELS_PER_ENTRY * co.max(k) {
        row_dots(dy, co, p, k, cols)
    } else {
        gemm_new(
            Layout::RowMajor,
            MatRef::rows(dy, co, cols),
            MatRef::transposed(p, cols, k),
        )
    };
    let dx = input_gradient.then(|| {
        // dP = W^T dY, as dP^T = dY^T W.
        let dp = gemm_new(
            Layout::ColumnMajor,
            MatRef::transposed(dy, cols, co),
            MatRef::rows(w, co, k),
        );
        if g.is_pointwise() {
            dp
        } else {
            add_patches_into(&dp, g)
        }
    });
    (dw, dx)
}

/// Patch matrices of at most this many values (64 MB of f32) are built
/// for the whole batch at once (and the backbone keeps them for the
/// backward); larger ones a chunk of images at a time
/// ([`ConvGeometry::images_per_chunk`]).
const WHOLE_PATCH_VALUES: usize = 1 << 24;
/// About this many patch values a chunk (8 MB of f32: the chunk is still in
/// cache when the GEMM reads it).
const CHUNK_PATCH_VALUES: usize = 1 << 21;

/// Images `b0..b0 + n` of a channel-major `[C, B, plane]` batch, as
/// `[C, n, plane]`.
fn images_of<T: Real>(
    x: &[T],
    c: usize,
    plane: usize,
    batch: usize,
    b0: usize,
    n: usize,
) -> Vec<T> {
    assert_eq!(x.len(), c * batch * plane, "images_of: [C, B, plane]");
    let mut out = Vec::with_capacity(c * n * plane);
    for row in x.chunks_exact(batch * plane) {
        out.extend_from_slice(&row[b0 * plane..(b0 + n) * plane]);
    }
    out
}

/// Writes `[C, n, plane]` into images `b0..b0 + n` of `[C, B, plane]`.
fn put_images<T: Real>(dst: &mut [T], part: &[T], plane: usize, batch: usize, b0: usize) {
    let c = dst.len() / (batch * plane).max(1);
    let n = part.len() / (c * plane).max(1);
    assert_eq!(part.len(), c * n * plane, "put_images: [C, n, plane]");
    for (row, src) in dst
        .chunks_exact_mut(batch * plane)
        .zip(part.chunks_exact(n * plane))
    {
        row[b0 * plane..(b0 + n) * plane].copy_from_slice(src);
    }
}

/// `Y = W P(X)` from the input `x` (`[C_in, B H W]`), a chunk of
/// [`ConvGeometry::images_per_chunk`] images at a time, and the patches
/// when they were built whole and are not `x` itself (for the backward).
/// Every output depends on its own image alone, so chunks give the values
/// of the whole-batch product.
///
/// # Shapes
/// - `x`: `[C_in, B H W]`; `w`: `[C_out, C_in kh kw]`
/// - returns `([C_out, B Ho Wo], Option<[C_in kh kw, B Ho Wo]>)`
pub(crate) fn conv_forward_of_input<T: Real>(
    x: &[T],
    g: &ConvGeometry,
    w: &[T],
) -> (Vec<T>, Option<Vec<T>>) {
    conv_forward_in_chunks(x, g, w, g.images_per_chunk())
}

fn conv_forward_in_chunks<T: Real>(
    x: &[T],
    g: &ConvGeometry,
    w: &[T],
    images: usize,
) -> (Vec<T>, Option<Vec<T>>) {
    assert_eq!(
        x.len(),
        g.c_in * g.in_pixels(),
        "conv_forward: input length"
    );
    if g.is_pointwise() {
        return (conv_forward(x, g, w), None);
    }
    if images >= g.batch {
        let p = patches(x, g);
        return (conv_forward(&p, g, w), Some(p));
    }
    let (in_plane, out_plane) = (g.height * g.width, g.out_height * g.out_width);
    let mut z = vec![T::ZERO; g.c_out * g.out_pixels()];
    for b0 in (0..g.batch).step_by(images) {
        let n = images.min(g.batch - b0);
        let gc = g.with_batch(n);
        let p = patches(&images_of(x, g.c_in, in_plane, g.batch, b0, n), &gc);
        put_images(&mut z, &conv_forward(&p, &gc, w), out_plane, g.batch, b0);
    }
    (z, None)
}

/// [`conv_backward`] from the input `x` and the patches kept by
/// [`conv_forward_of_input`] (`None`: `x` is its own patch matrix, or the
/// patches are rebuilt a chunk of images at a time). Chunked, `dX` has the
/// whole batch's values; `dW` sums the chunks' products (other rounding).
///
/// # Shapes
/// - as [`conv_backward`]; `x`: `[C_in, B H W]`
pub(crate) fn conv_backward_of_input<T: Real>(
    x: &[T],
    kept: Option<&[T]>,
    g: &ConvGeometry,
    w: &[T],
    dy: &[T],
    input_gradient: bool,
) -> (Vec<T>, Option<Vec<T>>) {
    match kept {
        Some(p) => conv_backward(p, g, w, dy, input_gradient),
        None => conv_backward_in_chunks(x, g, w, dy, input_gradient, g.images_per_chunk()),
    }
}

fn conv_backward_in_chunks<T: Real>(
    x: &[T],
    g: &ConvGeometry,
    w: &[T],
    dy: &[T],
    input_gradient: bool,
    images: usize,
) -> (Vec<T>, Option<Vec<T>>) {
    if g.is_pointwise() {
        return conv_backward(x, g, w, dy, input_gradient);
    }
    if images >= g.batch {
        return conv_backward(&patches(x, g), g, w, dy, input_gradient);
    }
    assert_eq!(
        dy.len(),
        g.c_out * g.out_pixels(),
        "conv_backward: output gradient"
    );
    let (in_plane, out_plane) = (g.height * g.width, g.out_height * g.out_width);
    let mut dw = vec![T::ZERO; g.c_out * g.patch_len()];
    let mut dx = input_gradient.then(|| vec![T::ZERO; g.c_in * g.in_pixels()]);
    for b0 in (0..g.batch).step_by(images) {
        let n = images.min(g.batch - b0);
        let gc = g.with_batch(n);
        let p = patches(&images_of(x, g.c_in, in_plane, g.batch, b0, n), &gc);
        let dyc = images_of(dy, g.c_out, out_plane, g.batch, b0, n);
        let (dwc, dxc) = conv_backward(&p, &gc, w, &dyc, input_gradient);
        add(&mut dw, &dwc);
        if let (Some(dx), Some(dxc)) = (dx.as_mut(), dxc) {
            put_images(dx, &dxc, in_plane, g.batch, b0);
        }
    }
    (dw, dx)
}

/// Per-channel sums of `[C, N]`: `f(channel row, ...)` per channel, in
/// parallel over channels, f64.
fn per_channel<R: Send>(c: usize, n: usize, f: impl Fn(usize) -> R + Sync + Send) -> Vec<R> {
    (0..c)
        .into_par_iter()
        .with_min_len(min_items(n))
        .map(f)
        .collect()
}

/// A new row-major `[R, N]` matrix (channels of a feature map, rows of a
/// patch matrix) whose rows `write(r, row)` fills, in parallel over rows,
/// with what each call returns; no zeroing pass.
///
/// # Safety
/// `write` must initialise every value of the row it is given.
#[allow(unsafe_code)]
unsafe fn rows_written_once<T: Real, R: Send>(
    c: usize,
    n: usize,
    write: impl Fn(usize, &mut [std::mem::MaybeUninit<T>]) -> R + Sync + Send,
) -> (Vec<T>, Vec<R>) {
    let mut out = Vec::<T>::with_capacity(c * n);
    let results = if n == 0 {
        (0..c).map(|ch| write(ch, &mut [])).collect()
    } else {
        out.spare_capacity_mut()[..c * n]
            .par_chunks_mut(n)
            .with_min_len(min_items(n))
            .enumerate()
            .map(|(ch, row)| write(ch, row))
            .collect()
    };
    // SAFETY: every row was initialised by `write` (the caller's contract).
    unsafe { out.set_len(c * n) };
    (out, results)
}

/// `Σ f(v)` over a row, in blocks of f32 partial sums gathered in f64
/// ([`row_sum2`] with one row).
#[inline]
fn row_sum<T: Real>(row: &[T], f: impl Fn(T) -> T) -> f64 {
    row_sum2(row, row, |v, _| f(v))
}

/// `Σ f(a_i, b_i)` over two rows of equal length: per block of 256 values,
/// eight f32 lanes (lane `l` takes the values `8 k + l`), then the lanes
/// and the block's last `< 8` values added in f64. Written over fixed-size
/// chunks so that it vectorises (no index, no bounds check in the loop).
#[inline]
fn row_sum2<T: Real>(a: &[T], b: &[T], f: impl Fn(T, T) -> T) -> f64 {
    assert_eq!(a.len(), b.len(), "row_sum2: lengths");
    const BLOCK: usize = 256;
    let mut total = 0.0f64;
    for (ab, bb) in a.chunks(BLOCK).zip(b.chunks(BLOCK)) {
        let (a8, a_tail) = ab.as_chunks::<8>();
        let (b8, b_tail) = bb.as_chunks::<8>();
        let mut acc = [T::ZERO; 8];
        for (x, y) in a8.iter().zip(b8) {
            for l in 0..8 {
                acc[l] += f(x[l], y[l]);
            }
        }
        let mut s = acc.iter().fold(0.0f64, |t, &v| t + v.to_f64());
        for (&x, &y) in a_tail.iter().zip(b_tail) {
            s += f(x, y).to_f64();
        }
        total += s;
    }
    total
}

/// Batch statistics of `[C, N]` per channel: the mean and the biased
/// variance (two passes), as Burn's training batch norm.
pub(crate) fn channel_mean_var<T: Real>(z: &[T], c: usize) -> (Vec<f64>, Vec<f64>) {
    assert!(c > 0 && z.len() % c == 0, "channel_mean_var: [{c}, N]");
    let n = z.len() / c;
    let inv_n = 1.0 / n.max(1) as f64;
    per_channel(c, n, |ch| {
        let row = &z[ch * n..(ch + 1) * n];
        let mean = row_sum(row, |v| v) * inv_n;
        let m = T::from_f64(mean);
        let var = row_sum(row, |v| {
            let d = v - m;
            d * d
        }) * inv_n;
        (mean, var)
    })
    .into_iter()
    .unzip()
}

/// `1 / sqrt(var + eps)` per channel.
pub(crate) fn inverse_std(var: &[f64], eps: f64) -> Vec<f64> {
    var.iter().map(|v| 1.0 / (v + eps).sqrt()).collect()
}

/// `y = (z - mean) inv_std gamma + beta` per channel of `[C, N]`, then
/// `max(y, 0)` when `relu`.
pub(crate) fn normalize<T: Real>(
    z: &[T],
    mean: &[f64],
    inv_std: &[f64],
    gamma: &[T],
    beta: &[T],
    relu: bool,
) -> Vec<T> {
    let c = mean.len();
    assert!(c > 0 && z.len() % c == 0, "normalize: [{c}, N]");
    assert!(
        inv_std.len() == c && gamma.len() == c && beta.len() == c,
        "normalize: [C]"
    );
    let n = z.len() / c;
    // SAFETY: each channel's closure writes every value of its row once
    // (one zip over the row and its source, of equal lengths).
    #[allow(unsafe_code)]
    let (y, _) = unsafe {
        rows_written_once(c, n, |ch, out| {
            let src = &z[ch * n..(ch + 1) * n];
            let scale = T::from_f64(gamma[ch].to_f64() * inv_std[ch]);
            let (m, b) = (T::from_f64(mean[ch]), beta[ch]);
            for (o, &s) in out.iter_mut().zip(src) {
                let v = (s - m) * scale + b;
                o.write(if relu && !(v > T::ZERO) { T::ZERO } else { v });
            }
        })
    };
    y
}

/// Zeroes `d` where `out <= 0` (the gradient through a ReLU whose output
/// was `out`).
pub(crate) fn relu_backward_in_place<T: Real>(d: &mut [T], out: &[T]) {
    assert_eq!(d.len(), out.len(), "relu_backward: lengths");
    d.par_chunks_mut(ITEM_VALUES)
        .zip(out.par_chunks(ITEM_VALUES))
        .for_each(|(d, o)| {
            // A select rather than a branch, so that it vectorises.
            for (g, &y) in d.iter_mut().zip(o) {
                *g = if y > T::ZERO { *g } else { T::ZERO };
            }
        });
}

/// Gradients of [`normalize`] (without its ReLU: mask `dy` first) w.r.t.
/// `z`, `gamma` and `beta`. With `batch_statistics` the mean and variance
/// are those of `z` and their gradients are included; otherwise they are
/// constants (running statistics).
///
/// # Shapes
/// - `z`, `dy`: `[C, N]`; `mean`, `inv_std`, `gamma`: `[C]`
/// - returns `(dz [C, N], dgamma [C], dbeta [C])`
pub(crate) fn normalize_backward<T: Real>(
    z: &[T],
    mean: &[f64],
    inv_std: &[f64],
    gamma: &[T],
    dy: &[T],
    batch_statistics: bool,
) -> (Vec<T>, Vec<T>, Vec<T>) {
    let c = mean.len();
    assert!(c > 0 && z.len() % c == 0, "normalize_backward: [{c}, N]");
    assert_eq!(dy.len(), z.len(), "normalize_backward: dy");
    let n = z.len() / c;
    let inv_n = 1.0 / n.max(1) as f64;
    // SAFETY: each channel's closure writes every value of its row once
    // (one zip over the row and its sources, of equal lengths).
    #[allow(unsafe_code)]
    let (dz, sums) = unsafe {
        rows_written_once(c, n, |ch, out| {
            let (zr, dr) = (&z[ch * n..(ch + 1) * n], &dy[ch * n..(ch + 1) * n]);
            let m = T::from_f64(mean[ch]);
            let dbeta = row_sum(dr, |d| d);
            let dgamma = row_sum2(dr, zr, |d, z| d * (z - m)) * inv_std[ch];
            // dz = gamma inv_std (dy - [dbeta + xhat dgamma] / N) with
            // batch statistics, gamma inv_std dy with constant ones.
            let gs = gamma[ch].to_f64() * inv_std[ch];
            let a = T::from_f64(gs);
            let (b, k) = if batch_statistics {
                (
                    T::from_f64(-gs * dgamma * inv_n * inv_std[ch]),
                    T::from_f64(-gs * dbeta * inv_n),
                )
            } else {
                (T::ZERO, T::ZERO)
            };
            for ((o, &d), &zv) in out.iter_mut().zip(dr).zip(zr) {
                o.write(d * a + (zv - m) * b + k);
            }
            (dgamma, dbeta)
        })
    };
    let dgamma = sums.iter().map(|s| T::from_f64(s.0)).collect();
    let dbeta = sums.iter().map(|s| T::from_f64(s.1)).collect();
    (dz, dgamma, dbeta)
}

/// The geometry of a max pool on a channel-major batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct PoolGeometry {
    pub batch: usize,
    pub height: usize,
    pub width: usize,
    pub channels: usize,
    pub kernel: [usize; 2],
    pub stride: [usize; 2],
    /// Top, left (bottom and right are implied by the output size).
    pub padding: [usize; 2],
    pub out_height: usize,
    pub out_width: usize,
}

impl PoolGeometry {
    /// Floor-mode output size with symmetric padding, as Burn's.
    pub fn new(
        batch: usize,
        [height, width]: [usize; 2],
        channels: usize,
        kernel: [usize; 2],
        stride: [usize; 2],
        padding: [usize; 2],
    ) -> Self {
        let (ph, pw) = (height + 2 * padding[0], width + 2 * padding[1]);
        assert!(
            ph >= kernel[0] && pw >= kernel[1] && stride[0] > 0 && stride[1] > 0,
            "max pool: padded input {ph}x{pw}, kernel {kernel:?}, stride {stride:?}"
        );
        Self {
            batch,
            height,
            width,
            channels,
            kernel,
            stride,
            padding,
            out_height: (ph - kernel[0]) / stride[0] + 1,
            out_width: (pw - kernel[1]) / stride[1] + 1,
        }
    }

    fn plane(&self) -> usize {
        self.height * self.width
    }

    fn out_plane(&self) -> usize {
        self.out_height * self.out_width
    }

    /// The input rows (`axis` 0) or columns (1) under output position `o`'s
    /// window, the padding left out; never empty.
    fn window(&self, o: usize, axis: usize) -> std::ops::Range<usize> {
        let len = [self.height, self.width][axis];
        let start = (o * self.stride[axis]).saturating_sub(self.padding[axis]);
        let end = (o * self.stride[axis] + self.kernel[axis])
            .saturating_sub(self.padding[axis])
            .min(len);
        assert!(start < end, "every pooling window holds an input");
        start..end
    }
}

/// Max pool of `[C, B, H, W]`: the output `[C, B, Ho, Wo]` and, per
/// output, the index of its maximum within its plane (the first of ties).
pub(crate) fn max_pool<T: Real>(x: &[T], g: &PoolGeometry) -> (Vec<T>, Vec<u32>) {
    let planes = g.channels * g.batch;
    assert_eq!(x.len(), planes * g.plane(), "max_pool: input length");
    let mut y = vec![T::ZERO; planes * g.out_plane()];
    let mut arg = vec![0u32; planes * g.out_plane()];
    if y.is_empty() {
        return (y, arg);
    }
    // The windows' input rows and columns, the same for every plane.
    let row_windows: Vec<_> = (0..g.out_height).map(|oy| g.window(oy, 0)).collect();
    let col_windows: Vec<_> = (0..g.out_width).map(|ox| g.window(ox, 1)).collect();
    y.par_chunks_mut(g.out_plane())
        .zip(arg.par_chunks_mut(g.out_plane()))
        .zip(x.par_chunks(g.plane()))
        .with_min_len(min_items(g.plane()))
        .for_each(|((y, arg), image)| {
            for (oy, rows) in row_windows.iter().enumerate() {
                for (ox, cols) in col_windows.iter().enumerate() {
                    // Row-major over the window, the first of ties kept.
                    let mut best_i = rows.start * g.width + cols.start;
                    let mut best = image[best_i];
                    for iy in rows.clone() {
                        let row = &image[iy * g.width..(iy + 1) * g.width];
                        for ix in cols.clone() {
                            if row[ix] > best {
                                best = row[ix];
                                best_i = iy * g.width + ix;
                            }
                        }
                    }
                    y[oy * g.out_width + ox] = best;
                    arg[oy * g.out_width + ox] = best_i as u32;
                }
            }
        });
    (y, arg)
}

/// The gradient of [`max_pool`] w.r.t. its input, `[C, B, H, W]`.
pub(crate) fn max_pool_backward<T: Real>(dy: &[T], arg: &[u32], g: &PoolGeometry) -> Vec<T> {
    let planes = g.channels * g.batch;
    assert_eq!(dy.len(), planes * g.out_plane(), "max_pool_backward: dy");
    assert_eq!(arg.len(), dy.len(), "max_pool_backward: indices");
    let mut dx = vec![T::ZERO; planes * g.plane()];
    if dx.is_empty() || dy.is_empty() {
        return dx;
    }
    dx.par_chunks_mut(g.plane())
        .zip(
            dy.par_chunks(g.out_plane())
                .zip(arg.par_chunks(g.out_plane())),
        )
        .with_min_len(min_items(g.plane()))
        .for_each(|(dx, (dy, arg))| {
            for (&d, &i) in dy.iter().zip(arg) {
                dx[i as usize] += d;
            }
        });
    dx
}

/// Global average pool of `[C, B, HW]`: `[B, C]`.
pub(crate) fn average_pool<T: Real>(x: &[T], batch: usize, c: usize) -> Vec<T> {
    assert!(
        batch > 0 && c > 0 && x.len() % (batch * c) == 0,
        "average_pool: [C, B, HW]"
    );
    let hw = x.len() / (batch * c);
    let inv = 1.0 / hw as f64;
    let mut f = vec![T::ZERO; batch * c];
    for ch in 0..c {
        for b in 0..batch {
            let plane = &x[(ch * batch + b) * hw..][..hw];
            f[b * c + ch] = T::from_f64(row_sum(plane, |v| v) * inv);
        }
    }
    f
}

/// The gradient of [`average_pool`]: `[C, B, HW]` from `[B, C]`.
pub(crate) fn average_pool_backward<T: Real>(
    df: &[T],
    batch: usize,
    hw: usize,
    c: usize,
) -> Vec<T> {
    assert_eq!(df.len(), batch * c, "average_pool_backward: [B, C]");
    let inv = T::from_f64(1.0 / hw as f64);
    let mut dx = vec![T::ZERO; c * batch * hw];
    for ch in 0..c {
        for b in 0..batch {
            let v = df[b * c + ch] * inv;
            dx[(ch * batch + b) * hw..][..hw].fill(v);
        }
    }
    dx
}

#[cfg(test)]
mod tests {
    use super::*;
    use dhm_skin::rng::SplitMix64;

    fn random(n: usize, rng: &mut SplitMix64) -> Vec<f64> {
        (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect()
    }

    /// [`add_patches_into`] as a scatter: every tap in order over the
    /// whole zeroed input.
    fn add_patches_by_scatter(dp: &[f32], g: &ConvGeometry) -> Vec<f32> {
        let (cols, taps) = (g.out_pixels(), g.kernel[0] * g.kernel[1]);
        let mut dx = vec![0.0f32; g.c_in * g.in_pixels()];
        for c in 0..g.c_in {
            for t in 0..taps {
                let (ky, kx) = (t / g.kernel[1], t % g.kernel[1]);
                for b in 0..g.batch {
                    for oy in 0..g.out_height {
                        for ox in 0..g.out_width {
                            let iy = (oy * g.stride[0] + ky) as isize - g.padding[0] as isize;
                            let ix = (ox * g.stride[1] + kx) as isize - g.padding[1] as isize;
                            if iy < 0 || ix < 0 || iy >= g.height as isize || ix >= g.width as isize
                            {
                                continue;
                            }
                            let at = ((c * g.batch + b) * g.height + iy as usize) * g.width
                                + ix as usize;
                            let from =
                                (c * taps + t) * cols + (b * g.out_height + oy) * g.out_width + ox;
                            dx[at] += dp[from];
                        }
                    }
                }
            }
        }
        dx
    }

    /// The gathered patch gradients equal the tap-by-tap scatter bit for bit.
    #[test]
    fn patch_gradients_gather_in_the_scatter_order() {
        let mut rng = SplitMix64::new(41);
        let shapes = [
            (2, [9, 11], [3, 1], [7, 7], [2, 2], [3, 3, 3, 3]),
            (3, [8, 8], [4, 1], [3, 3], [1, 1], [1, 1, 1, 1]),
            (2, [7, 6], [2, 1], [3, 3], [2, 2], [1, 1, 1, 1]),
            (2, [5, 9], [3, 1], [1, 1], [2, 2], [0, 0, 0, 0]),
            (1, [6, 7], [2, 1], [3, 2], [1, 2], [2, 0, 1, 1]),
        ];
        for (batch, size, channels, kernel, stride, padding) in shapes {
            let g = ConvGeometry::new(batch, size, channels, kernel, stride, padding);
            let dp = random_f32(g.patch_len() * g.out_pixels(), &mut rng);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&add_patches_into(&dp, &g)),
                bits(&add_patches_by_scatter(&dp, &g)),
                "{g:?}"
            );
        }
    }

    fn random_f32(n: usize, rng: &mut SplitMix64) -> Vec<f32> {
        random(n, rng).iter().map(|&v| v as f32).collect()
    }

    /// Chunks of images give the whole batch's output and input gradient
    /// bit for bit, and its weight gradient up to rounding.
    #[test]
    fn chunked_convolution_equals_the_whole_batch() {
        let mut rng = SplitMix64::new(31);
        let shapes = [
            (5, [9, 11], [3, 4], [7, 7], [2, 2], [3, 3, 3, 3]),
            (4, [8, 8], [5, 6], [3, 3], [1, 1], [1, 1, 1, 1]),
            (3, [7, 6], [4, 3], [3, 3], [2, 2], [1, 1, 1, 1]),
            // Large enough for the parallel GEMM, whole and chunked.
            (3, [32, 32], [16, 16], [3, 3], [1, 1], [1, 1, 1, 1]),
        ];
        for (batch, size, channels, kernel, stride, padding) in shapes {
            let g = ConvGeometry::new(batch, size, channels, kernel, stride, padding);
            let x = random_f32(g.c_in * g.in_pixels(), &mut rng);
            let w = random_f32(g.c_out * g.patch_len(), &mut rng);
            let dy = random_f32(g.c_out * g.out_pixels(), &mut rng);
            let (z, kept) = conv_forward_in_chunks(&x, &g, &w, batch);
            let kept = kept.expect("whole-batch patches are kept");
            let (dw, dx) = conv_backward(&kept, &g, &w, &dy, true);
            let dx = dx.expect("input gradient");
            for images in [1, 2] {
                let (zc, none) = conv_forward_in_chunks(&x, &g, &w, images);
                assert!(none.is_none(), "chunked patches are not kept");
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&zc), bits(&z), "forward, {images} images a chunk");
                let (dwc, dxc) = conv_backward_in_chunks(&x, &g, &w, &dy, true, images);
                let dxc = dxc.expect("input gradient");
                assert_eq!(
                    bits(&dxc),
                    bits(&dx),
                    "input gradient, {images} images a chunk"
                );
                for (a, b) in dwc.iter().zip(&dw) {
                    assert!(
                        (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                        "weight gradient {a} vs {b}"
                    );
                }
            }
        }
    }

    /// The blocked sum by index, value by value: the order [`row_sum2`]
    /// promises.
    fn row_sum_by_index(n: usize, f: impl Fn(usize) -> f32) -> f64 {
        let mut total = 0.0f64;
        for start in (0..n).step_by(256) {
            let end = (start + 256).min(n);
            let mut lanes = [0.0f32; 8];
            let full = start + (end - start) / 8 * 8;
            for i in (start..full).step_by(8) {
                for (l, lane) in lanes.iter_mut().enumerate() {
                    *lane += f(i + l);
                }
            }
            let mut s = lanes.iter().fold(0.0f64, |t, &v| t + v as f64);
            for j in full..end {
                s += f(j) as f64;
            }
            total += s;
        }
        total
    }

    /// Bit for bit, at lengths with and without partial blocks and lanes.
    #[test]
    fn row_sums_keep_their_order() {
        let mut rng = SplitMix64::new(21);
        for n in [0, 1, 7, 8, 9, 255, 256, 257, 263, 1000, 4099] {
            let a: Vec<f32> = random(n, &mut rng).iter().map(|&v| v as f32).collect();
            let b: Vec<f32> = random(n, &mut rng).iter().map(|&v| v as f32).collect();
            let one = row_sum(&a, |v| v * v);
            assert_eq!(
                one.to_bits(),
                row_sum_by_index(n, |i| a[i] * a[i]).to_bits(),
                "n = {n}"
            );
            let two = row_sum2(&a, &b, |x, y| x * (y - 0.25));
            let want = row_sum_by_index(n, |i| a[i] * (b[i] - 0.25));
            assert_eq!(two.to_bits(), want.to_bits(), "n = {n}");
        }
    }

    /// `y[o, b, oy, ox] = sum w[o, c, ky, kx] x[c, b, iy, ix]`, directly.
    fn conv_direct(x: &[f64], g: &ConvGeometry, w: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; g.out_pixels() * g.c_out];
        let (h, wd) = (g.height as isize, g.width as isize);
        for o in 0..g.c_out {
            for b in 0..g.batch {
                for oy in 0..g.out_height {
                    for ox in 0..g.out_width {
                        let mut s = 0.0;
                        for c in 0..g.c_in {
                            for ky in 0..g.kernel[0] {
                                for kx in 0..g.kernel[1] {
                                    let iy =
                                        (oy * g.stride[0] + ky) as isize - g.padding[0] as isize;
                                    let ix =
                                        (ox * g.stride[1] + kx) as isize - g.padding[1] as isize;
                                    if iy < 0 || ix < 0 || iy >= h || ix >= wd {
                                        continue;
                                    }
                                    let xi = ((c * g.batch + b) * g.height + iy as usize) * g.width
                                        + ix as usize;
                                    let wi =
                                        ((o * g.c_in + c) * g.kernel[0] + ky) * g.kernel[1] + kx;
                                    s += w[wi] * x[xi];
                                }
                            }
                        }
                        y[((o * g.batch + b) * g.out_height + oy) * g.out_width + ox] = s;
                    }
                }
            }
        }
        y
    }

    fn close(what: &str, got: &[f64], want: &[f64], tol: f64) {
        assert_eq!(got.len(), want.len(), "{what}: length");
        for (i, (a, b)) in got.iter().zip(want).enumerate() {
            assert!(
                (a - b).abs() <= tol * (1.0 + b.abs()),
                "{what}[{i}]: {a} vs {b}"
            );
        }
    }

    fn geometries() -> Vec<ConvGeometry> {
        vec![
            ConvGeometry::new(2, [9, 7], [3, 5], [7, 7], [2, 2], [3, 3, 3, 3]),
            ConvGeometry::new(2, [6, 5], [4, 3], [3, 3], [1, 1], [1, 1, 1, 1]),
            ConvGeometry::new(3, [7, 6], [4, 6], [3, 3], [2, 2], [1, 1, 1, 1]),
            ConvGeometry::new(2, [5, 5], [6, 4], [1, 1], [1, 1], [0; 4]),
            ConvGeometry::new(2, [7, 5], [3, 8], [1, 1], [2, 2], [0; 4]),
            ConvGeometry::new(1, [4, 6], [2, 3], [3, 2], [1, 2], [2, 0, 1, 1]),
            ConvGeometry::new(2, [5, 8], [2, 3], [3, 3], [1, 3], [1, 2, 1, 0]),
        ]
    }

    /// Forward against the direct sum; both gradients against the adjoint
    /// identity `<dy, conv(x)> = <dW, w> = <dX, x>` (bilinearity), checked
    /// entrywise through central differences of the direct sum.
    #[test]
    fn convolution_equals_the_direct_sum_and_its_gradients() {
        let mut rng = SplitMix64::new(3);
        for g in geometries() {
            let x = random(g.c_in * g.in_pixels(), &mut rng);
            let w = random(g.c_out * g.patch_len(), &mut rng);
            let dy = random(g.out_pixels() * g.c_out, &mut rng);
            let p = patches_of(&x, &g);
            close(
                "forward",
                &conv_forward(&p, &g, &w),
                &conv_direct(&x, &g, &w),
                1e-12,
            );
            let (dw, dx) = conv_backward(&p, &g, &w, &dy, true);
            let dx = dx.unwrap();
            let loss = |x: &[f64], w: &[f64]| -> f64 {
                conv_direct(x, &g, w)
                    .iter()
                    .zip(&dy)
                    .map(|(a, b)| a * b)
                    .sum()
            };
            // The loss is linear in each argument: unit differences are exact.
            let mut numeric_dw = vec![0.0; w.len()];
            for i in 0..w.len() {
                let mut e = vec![0.0; w.len()];
                e[i] = 1.0;
                numeric_dw[i] = loss(&x, &e);
            }
            close("weight gradient", &dw, &numeric_dw, 1e-12);
            let mut numeric_dx = vec![0.0; x.len()];
            for i in 0..x.len() {
                let mut e = vec![0.0; x.len()];
                e[i] = 1.0;
                numeric_dx[i] = loss(&e, &w);
            }
            close("input gradient", &dx, &numeric_dx, 1e-12);
        }
    }

    #[test]
    fn gemm_strided_views_and_accumulation() {
        let mut rng = SplitMix64::new(4);
        for (m, k, n) in [(1, 1, 1), (5, 3, 7), (64, 33, 17), (70, 80, 90)] {
            let a = random(m * k, &mut rng);
            let bt = random(n * k, &mut rng);
            let base = random(m * n, &mut rng);
            for layout in [Layout::RowMajor, Layout::ColumnMajor] {
                let mut dst = base.clone();
                gemm(
                    &mut dst,
                    true,
                    layout,
                    MatRef::rows(&a, m, k),
                    MatRef::transposed(&bt, k, n),
                );
                let want: Vec<f64> = (0..m * n)
                    .map(|e| {
                        let (i, j) = match layout {
                            Layout::RowMajor => (e / n, e % n),
                            Layout::ColumnMajor => (e % m, e / m),
                        };
                        base[e] + (0..k).map(|l| a[i * k + l] * bt[j * k + l]).sum::<f64>()
                    })
                    .collect();
                close("gemm", &dst, &want, 1e-12);
            }
        }
    }

    /// Batch norm (both statistics modes, with and without ReLU) against
    /// central differences of a loss through it.
    #[test]
    fn normalize_gradients_match_central_differences() {
        let mut rng = SplitMix64::new(5);
        let (n, c) = (13, 3);
        let z = random(n * c, &mut rng);
        let gamma = random(c, &mut rng);
        let beta = random(c, &mut rng);
        let r = random(n * c, &mut rng);
        let running = (vec![0.1, -0.2, 0.3], inverse_std(&[0.5, 1.5, 0.7], 1e-5));
        for batch in [true, false] {
            let stats = |z: &[f64]| {
                if batch {
                    let (m, v) = channel_mean_var(z, c);
                    (m, inverse_std(&v, 1e-5))
                } else {
                    running.clone()
                }
            };
            let loss = |z: &[f64], gamma: &[f64], beta: &[f64]| -> f64 {
                let (m, s) = stats(z);
                normalize(z, &m, &s, gamma, beta, false)
                    .iter()
                    .zip(&r)
                    .map(|(a, b)| a * b)
                    .sum()
            };
            let (m, s) = stats(&z);
            let (dz, dg, db) = normalize_backward(&z, &m, &s, &gamma, &r, batch);
            let h = 1e-6;
            let fd = |v: &[f64], f: &dyn Fn(&[f64]) -> f64| -> Vec<f64> {
                (0..v.len())
                    .map(|i| {
                        let (mut p, mut q) = (v.to_vec(), v.to_vec());
                        p[i] += h;
                        q[i] -= h;
                        (f(&p) - f(&q)) / (2.0 * h)
                    })
                    .collect()
            };
            close("dz", &dz, &fd(&z, &|v| loss(v, &gamma, &beta)), 1e-6);
            close("dgamma", &dg, &fd(&gamma, &|v| loss(&z, v, &beta)), 1e-6);
            close("dbeta", &db, &fd(&beta, &|v| loss(&z, &gamma, v)), 1e-6);
        }
        // The fused ReLU clamps, and its backward masks by the output.
        let (m, v) = channel_mean_var(&z, c);
        let y = normalize(&z, &m, &inverse_std(&v, 1e-5), &gamma, &beta, true);
        assert!(y.iter().all(|&v| v >= 0.0) && y.iter().any(|&v| v == 0.0));
        let mut d = vec![1.0; y.len()];
        relu_backward_in_place(&mut d, &y);
        assert!(d.iter().zip(&y).all(|(&d, &y)| (d == 1.0) == (y > 0.0)));
    }

    #[test]
    fn pools_and_their_gradients() {
        let mut rng = SplitMix64::new(6);
        let g = PoolGeometry::new(2, [7, 6], 3, [3, 3], [2, 2], [1, 1]);
        assert_eq!((g.out_height, g.out_width), (4, 3));
        let x = random(3 * 2 * 7 * 6, &mut rng);
        let (y, arg) = max_pool(&x, &g);
        for plane in 0..6 {
            for oy in 0..4usize {
                for ox in 0..3usize {
                    let mut best = f64::NEG_INFINITY;
                    for iy in (2 * oy).saturating_sub(1)..(2 * oy + 2).min(7) {
                        for ix in (2 * ox).saturating_sub(1)..(2 * ox + 2).min(6) {
                            best = best.max(x[(plane * 7 + iy) * 6 + ix]);
                        }
                    }
                    assert_eq!(y[(plane * 4 + oy) * 3 + ox], best);
                }
            }
        }
        let dy = random(y.len(), &mut rng);
        let dx = max_pool_backward(&dy, &arg, &g);
        // The pool is piecewise linear: small central differences are exact.
        let h = 1e-7;
        for i in 0..x.len() {
            let (mut p, mut q) = (x.clone(), x.clone());
            p[i] += h;
            q[i] -= h;
            let l =
                |v: &[f64]| -> f64 { max_pool(v, &g).0.iter().zip(&dy).map(|(a, b)| a * b).sum() };
            let numeric = (l(&p) - l(&q)) / (2.0 * h);
            assert!(
                (dx[i] - numeric).abs() < 1e-6,
                "max pool dx[{i}]: {} vs {numeric}",
                dx[i]
            );
        }
        // Features [B, C] of [C, B, HW]: sample 1, channel 1 is plane 3.
        let f = average_pool(&x, 2, 3);
        assert!((f[4] - (0..42).map(|p| x[3 * 42 + p]).sum::<f64>() / 42.0).abs() < 1e-12);
        let df = random(6, &mut rng);
        let dx = average_pool_backward(&df, 2, 42, 3);
        assert_eq!(dx.len(), x.len());
        // Channel 2, sample 1 is plane 5; its gradient is df[1, 2] / 42.
        assert!((dx[5 * 42 + 7] - df[5] / 42.0).abs() < 1e-15);
    }
}

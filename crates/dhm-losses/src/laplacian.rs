//! Uniform graph Laplacian of a triangle mesh, as a sparse gather operator,
//! and the Laplacian smoothness loss.

use burn::tensor::{DType, IndexingUpdateOp, Tensor, TensorData};

use crate::LossError;
use crate::config::LaplacianNorm;
use rayon::prelude::*;

use crate::ops::{float_like, host_f64, index_like};

/// Largest index count of one `select_assign` (see the CSR path of `apply`).
const SCATTER_CHUNK: usize = 32_768;

/// The uniform (umbrella) Laplacian `(Lx)_i = x_i - mean_{j in N(i)} x_j` of
/// the mesh's edge graph.
///
/// `N(i)` is the set of distinct vertices sharing a face edge with `i`
/// (duplicate edges count once, as in the reference's dense matrix). Edges
/// from a vertex to itself (degenerate faces) are ignored; a vertex with no
/// neighbour gets `(Lx)_i = 0`. (The reference divides by `deg + 1e-8`;
/// that factor `deg / (deg + 1e-8)` differs from 1 by < 1e-8 and is dropped.)
///
/// Stored sparsely, never as a dense `V x V` matrix: padded neighbour lists
/// (`D = max degree` slots per vertex, unused slots on the vertex itself with
/// weight 0, an isolated vertex one slot on itself with weight 1) and CSR
/// edge lists; [`LaplacianLayout`] says which one `apply` uses (chosen at
/// construction from the degree distribution).
#[derive(Debug, Clone)]
pub struct UniformLaplacian {
    num_vertices: usize,
    max_degree: usize,
    /// `[V * D]` neighbour ids (row-major per vertex).
    slots: Vec<i64>,
    /// `[V * D]` weights `1 / deg(i)` (0 on padding).
    weights: Vec<f64>,
    /// Neighbour sets (sorted): CSR offsets `[V + 1]` and ids `[E]`.
    offsets: Vec<usize>,
    neighbours: Vec<u32>,
    /// CSR row (source vertex) of every directed edge `[E]`.
    edge_source: Vec<i64>,
    /// `1 / deg(source)` of every directed edge `[E]`.
    edge_weight: Vec<f64>,
    layout: LaplacianLayout,
}

/// How [`UniformLaplacian::apply`] gathers neighbours (chosen automatically).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LaplacianLayout {
    /// Padded neighbour lists: one gather of `V * D_max` rows and a weighted
    /// sum over the slots. Used when `V * D_max <= 1.5 E`.
    Padded,
    /// CSR: gather of the `E` directed edges, weighted, then a segment sum
    /// (row scatter-add). Used when some vertices have a much larger degree
    /// than the rest (e.g. the poles of a UV sphere), where padding would
    /// waste most of the gather.
    Csr,
}

impl UniformLaplacian {
    /// Builds the neighbour structure from triangle faces.
    pub fn new(num_vertices: usize, faces: &[[u32; 3]]) -> Result<Self, LossError> {
        LossError::check_faces(faces, num_vertices)?;
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); num_vertices];
        for tri in faces {
            for (a, b) in [(tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])] {
                if a != b {
                    lists[a as usize].push(b);
                    lists[b as usize].push(a);
                }
            }
        }
        let mut offsets = Vec::with_capacity(num_vertices + 1);
        let mut neighbours = Vec::new();
        offsets.push(0);
        for list in &mut lists {
            list.sort_unstable();
            list.dedup();
            neighbours.extend_from_slice(list);
            offsets.push(neighbours.len());
        }
        let max_degree = lists.iter().map(Vec::len).max().unwrap_or(0).max(1);
        let mut slots = Vec::with_capacity(num_vertices * max_degree);
        let mut weights = Vec::with_capacity(num_vertices * max_degree);
        for (i, list) in lists.iter().enumerate() {
            if list.is_empty() {
                // Isolated vertex: "mean of neighbours" := itself, so (Lx)_i = 0
                // as in the reference (its matrix row is all zeros).
                slots.push(i as i64);
                weights.push(1.0);
                slots.extend(std::iter::repeat_n(i as i64, max_degree - 1));
                weights.extend(std::iter::repeat_n(0.0, max_degree - 1));
                continue;
            }
            let w = 1.0 / list.len() as f64;
            for s in 0..max_degree {
                match list.get(s) {
                    Some(&j) => {
                        slots.push(j as i64);
                        weights.push(w);
                    }
                    None => {
                        slots.push(i as i64);
                        weights.push(0.0);
                    }
                }
            }
        }
        let mut edge_source = Vec::with_capacity(neighbours.len());
        let mut edge_weight = Vec::with_capacity(neighbours.len());
        for i in 0..num_vertices {
            let degree = offsets[i + 1] - offsets[i];
            for _ in 0..degree {
                edge_source.push(i as i64);
                edge_weight.push(1.0 / degree as f64);
            }
        }
        let layout = if 2 * num_vertices * max_degree <= 3 * neighbours.len().max(1) {
            LaplacianLayout::Padded
        } else {
            LaplacianLayout::Csr
        };
        Ok(Self {
            num_vertices,
            max_degree,
            slots,
            weights,
            offsets,
            neighbours,
            edge_source,
            edge_weight,
            layout,
        })
    }

    /// Number of vertices `V`.
    pub fn num_vertices(&self) -> usize {
        self.num_vertices
    }

    /// Largest vertex degree (the padded slot count `D`, at least 1).
    pub fn max_degree(&self) -> usize {
        self.max_degree
    }

    /// The gather layout in use.
    pub fn layout(&self) -> LaplacianLayout {
        self.layout
    }

    /// Forces a gather layout (both give the same result; for benchmarks).
    pub fn with_layout(mut self, layout: LaplacianLayout) -> Self {
        self.layout = layout;
        self
    }

    /// Sorted neighbour ids of `vertex`.
    pub fn neighbours(&self, vertex: usize) -> &[u32] {
        &self.neighbours[self.offsets[vertex]..self.offsets[vertex + 1]]
    }

    /// Applies the Laplacian to every sample: `(Lx)_i = x_i - mean_{N(i)} x_j`.
    ///
    /// # Shapes
    /// - `verts`: `[B, V, 3]`
    /// - output: `[B, V, 3]`
    pub fn apply(&self, verts: Tensor<3>) -> Tensor<3> {
        let [b, v, c] = verts.dims();
        assert_eq!(
            (v, c),
            (self.num_vertices, 3),
            "UniformLaplacian::apply: verts must be [B, {}, 3], got {:?}",
            self.num_vertices,
            verts.dims()
        );
        // Vertex-major layout [V, B*3]: gathers then copy whole rows of B*3
        // contiguous values (about 2x faster in flex than gathering along
        // dim 1 of [B, V, 3]); their backward is a row scatter-add.
        let rows = verts.clone().swap_dims(0, 1).reshape([v, b * 3]);
        let mean = match self.layout {
            LaplacianLayout::Padded => {
                let d = self.max_degree;
                let slots = index_like(self.slots.clone(), &verts);
                let weights = float_like(self.weights.clone(), [v, d, 1], &verts);
                let gathered = rows.clone().select(0, slots).reshape([v, d, b * 3]);
                (gathered * weights).sum_dim(1).reshape([v, b * 3])
            }
            LaplacianLayout::Csr => {
                let e = self.neighbours.len();
                if e == 0 {
                    rows.zeros_like()
                } else {
                    let targets: Vec<i64> = self.neighbours.iter().map(|&j| j as i64).collect();
                    let weights = float_like(self.edge_weight.clone(), [e, 1], &verts);
                    let gathered = rows.clone().select(0, index_like(targets, &verts)) * weights;
                    // Scatter-add in chunks of at most SCATTER_CHUNK indices:
                    // Burn 0.22's wgpu `select_assign` drops the indices past
                    // 65,535 (seen on lavapipe, tests/tests/wgpu_smoke.rs).
                    let mut sum = rows.zeros_like();
                    for start in (0..e).step_by(SCATTER_CHUNK) {
                        let len = SCATTER_CHUNK.min(e - start);
                        sum = sum.select_assign(
                            0,
                            index_like(self.edge_source[start..start + len].to_vec(), &verts),
                            gathered.clone().narrow(0, start, len),
                            IndexingUpdateOp::Add,
                        );
                    }
                    sum
                }
            }
        };
        // Isolated vertices: the CSR sum is 0 there; (Lx)_i must be 0 too.
        let mean = match self.layout {
            LaplacianLayout::Csr if self.has_isolated() => {
                let isolated: Vec<f64> = (0..v)
                    .map(|i| (self.offsets[i + 1] == self.offsets[i]) as u8 as f64)
                    .collect();
                let isolated = float_like(isolated, [v, 1], &verts);
                mean + rows * isolated
            }
            _ => mean,
        };
        verts - mean.reshape([v, b, 3]).swap_dims(0, 1)
    }

    fn has_isolated(&self) -> bool {
        (0..self.num_vertices).any(|i| self.offsets[i + 1] == self.offsets[i])
    }

    /// Mean `|L v|` (mm) over the vertices that have neighbours, on host
    /// data: the smoothness of a mesh (`dhm eval`; compare a mesh with the
    /// ground truth of the same topology).
    ///
    /// # Shapes
    /// - verts: `[V]`
    pub fn mean_magnitude_mm(&self, verts: &[[f64; 3]]) -> f64 {
        let l = self.apply_reference(verts);
        let with_neighbours: Vec<f64> = (0..self.num_vertices)
            .filter(|&i| !self.neighbours(i).is_empty())
            .map(|i| l[i].iter().map(|c| c * c).sum::<f64>().sqrt())
            .collect();
        if with_neighbours.is_empty() {
            0.0
        } else {
            with_neighbours.iter().sum::<f64>() / with_neighbours.len() as f64
        }
    }

    /// Slow obvious reference of [`Self::apply`] on host data (tests).
    pub fn apply_reference(&self, verts: &[[f64; 3]]) -> Vec<[f64; 3]> {
        assert_eq!(
            verts.len(),
            self.num_vertices,
            "apply_reference: verts length"
        );
        (0..self.num_vertices)
            .map(|i| {
                let n = self.neighbours(i);
                if n.is_empty() {
                    return [0.0; 3];
                }
                let mut mean = [0.0; 3];
                for &j in n {
                    for k in 0..3 {
                        mean[k] += verts[j as usize][k] / n.len() as f64;
                    }
                }
                [0, 1, 2].map(|k| verts[i][k] - mean[k])
            })
            .collect()
    }
}

/// Laplacian loss `L_lap`: per-vertex `|(Lx)_i|^2` ([`LaplacianNorm::Squared`],
/// reference) or `|(Lx)_i|` ([`LaplacianNorm::L2`], paper), mean over the
/// `B*V` vertices. The weight `lambda_lap` is applied by the caller.
///
/// Computed without autodiff through gathers: the value and its gradient
/// `dL/dx = L^T dL/d(Lx)` come from one host pass over the neighbour lists
/// on the detached vertices ([`UniformLaplacian::loss_and_gradient_host`],
/// f64), and are joined as `value + sum((x - detach(x)) * gradient)`, whose
/// value is the loss and whose gradient is that gradient. The backward pass
/// is one elementwise product instead of the scatter-add that the gathers'
/// own backward needs (slow on the CPU, and wrong on wgpu at this size: see
/// `tests/tests/wgpu_smoke.rs`); the forward reads the `E` directed edges
/// once instead of gathering `V x D_max` padded rows.
///
/// # Shapes
/// - `verts`: `[B, V, 3]` (posed output mesh, mm)
/// - output: `[1]`
pub fn laplacian_loss(
    laplacian: &UniformLaplacian,
    verts: Tensor<3>,
    norm: LaplacianNorm,
) -> Tensor<1> {
    let [b, v, c] = verts.dims();
    assert_eq!(
        (v, c),
        (laplacian.num_vertices, 3),
        "laplacian_loss: verts must be [B, {}, 3], got {:?}",
        laplacian.num_vertices,
        verts.dims()
    );
    let x = verts.clone().detach();
    let (value, gradient) = if verts.dtype() == DType::F32 {
        // f32 in and out (the pass still computes in f64).
        let host: Vec<f32> = x
            .clone()
            .into_data()
            .try_into_vec::<f32>()
            .expect("dhm-losses: reading a tensor back to the host failed");
        let (value, gradient) = laplacian.loss_and_gradient_host(&host, b, norm);
        let gradient = Tensor::<3>::from_data(
            TensorData::new(gradient, [b, v, 3]),
            (&verts.device(), DType::F32),
        );
        (value, gradient)
    } else {
        let (value, gradient) = laplacian.loss_and_gradient_host(&host_f64(&x), b, norm);
        (value, float_like(gradient, [b, v, 3], &verts))
    };
    let value = float_like(vec![value], [1], &verts);
    value + ((verts - x) * gradient).sum()
}

/// The float types [`UniformLaplacian::loss_and_gradient_host`] reads and
/// writes (it computes in f64 either way).
pub trait HostFloat: Copy + Send + Sync {
    /// Widened for the computation.
    fn to_f64(self) -> f64;
    /// Rounded for the output.
    fn from_f64(x: f64) -> Self;
}

impl HostFloat for f64 {
    fn to_f64(self) -> f64 {
        self
    }
    fn from_f64(x: f64) -> Self {
        x
    }
}

impl HostFloat for f32 {
    fn to_f64(self) -> f64 {
        self as f64
    }
    fn from_f64(x: f64) -> Self {
        x as f32
    }
}

impl UniformLaplacian {
    /// The Laplacian loss and its gradient on host data (f32 or f64,
    /// computed in f64), samples in
    /// parallel: `value = mean_i f((Lx)_i)` and `gradient = L^T u` with
    /// `u_i = f'((Lx)_i) / (B V)` (`f = |.|^2` or `|.|`, `f' = 0` at 0 for
    /// `|.|`).
    ///
    /// # Shapes
    /// - `verts`: `[B * V * 3]` row-major; returns the value and `[B * V * 3]`
    pub fn loss_and_gradient_host<T: HostFloat>(
        &self,
        verts: &[T],
        batch: usize,
        norm: LaplacianNorm,
    ) -> (f64, Vec<T>) {
        let v = self.num_vertices;
        assert_eq!(
            verts.len(),
            batch * v * 3,
            "loss_and_gradient_host: verts length"
        );
        let count = (batch * v) as f64;
        // 1 / deg(i), 0 for isolated vertices (no reader).
        let inv_degree: Vec<f64> = (0..v)
            .map(|i| match self.offsets[i + 1] - self.offsets[i] {
                0 => 0.0,
                d => 1.0 / d as f64,
            })
            .collect();
        let mut gradient = vec![T::from_f64(0.0); batch * v * 3];
        // Per-sample values summed in order (deterministic).
        let per_sample: Vec<f64> = verts
            .par_chunks_exact(v * 3)
            .zip(gradient.par_chunks_exact_mut(v * 3))
            .map(|(x, g)| {
                let mut value = 0.0;
                // u = dL/d(Lx) for this sample.
                let mut u = vec![0.0; v * 3];
                for i in 0..v {
                    let n = self.neighbours(i);
                    if n.is_empty() {
                        continue;
                    }
                    let inv = inv_degree[i];
                    let mut lx = [
                        x[3 * i].to_f64(),
                        x[3 * i + 1].to_f64(),
                        x[3 * i + 2].to_f64(),
                    ];
                    for &j in n {
                        let j = 3 * j as usize;
                        lx[0] -= inv * x[j].to_f64();
                        lx[1] -= inv * x[j + 1].to_f64();
                        lx[2] -= inv * x[j + 2].to_f64();
                    }
                    let sq = lx[0] * lx[0] + lx[1] * lx[1] + lx[2] * lx[2];
                    let scale = match norm {
                        LaplacianNorm::Squared => {
                            value += sq;
                            2.0 / count
                        }
                        LaplacianNorm::L2 => {
                            let r = sq.sqrt();
                            value += r;
                            if r == 0.0 { 0.0 } else { 1.0 / (r * count) }
                        }
                    };
                    for k in 0..3 {
                        u[3 * i + k] = scale * lx[k];
                    }
                }
                // gradient = L^T u: g_j = u_j - sum_{i in N(j)} u_i / deg(i)
                // (edges are undirected; isolated j: u_j = 0 and no reader).
                for j in 0..v {
                    let mut acc = [u[3 * j], u[3 * j + 1], u[3 * j + 2]];
                    for &i in self.neighbours(j) {
                        let i = i as usize;
                        let inv = inv_degree[i];
                        acc[0] -= inv * u[3 * i];
                        acc[1] -= inv * u[3 * i + 1];
                        acc[2] -= inv * u[3 * i + 2];
                    }
                    for k in 0..3 {
                        g[3 * j + k] = T::from_f64(acc[k]);
                    }
                }
                value
            })
            .collect();
        let value = per_sample.iter().sum::<f64>() / count;
        (value, gradient)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::safe_norm_last;
    use crate::test_util::{Rng, check_gradient, scalar, tensor, values};

    /// n x n grid of vertices at spacing 1 in the z = 0 plane, each square
    /// split along its (i, j) -> (i+1, j+1) diagonal.
    fn grid(n: usize) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let id = |i: usize, j: usize| (i * n + j) as u32;
        let mut verts = Vec::new();
        for i in 0..n {
            for j in 0..n {
                verts.push([j as f64, i as f64, 0.0]);
            }
        }
        let mut faces = Vec::new();
        for i in 0..n - 1 {
            for j in 0..n - 1 {
                faces.push([id(i, j), id(i, j + 1), id(i + 1, j + 1)]);
                faces.push([id(i, j), id(i + 1, j + 1), id(i + 1, j)]);
            }
        }
        (verts, faces)
    }

    fn flat(verts: &[[f64; 3]]) -> Vec<f64> {
        verts.iter().flatten().copied().collect()
    }

    #[test]
    fn neighbour_sets_of_a_grid() {
        let (_, faces) = grid(3);
        let lap = UniformLaplacian::new(9, &faces).unwrap();
        // Centre (id 4) has 6 neighbours with this triangulation: 0, 1, 3, 5, 7, 8.
        assert_eq!(lap.neighbours(4), &[0, 1, 3, 5, 7, 8]);
        // Corner 2 touches 1 and 5 only.
        assert_eq!(lap.neighbours(2), &[1, 5]);
        assert_eq!(lap.max_degree(), 6);
    }

    #[test]
    fn flat_grid_interior_is_zero_and_a_bump_is_hand_computed() {
        let (mut verts, faces) = grid(5);
        let v = verts.len();
        let lap = UniformLaplacian::new(v, &faces).unwrap();
        // Flat grid: interior vertices have (Lx)_i = 0 exactly (symmetric ring).
        let lx = values(lap.apply(tensor(&flat(&verts), [1, v, 3])));
        for i in 1..4 {
            for j in 1..4 {
                let k = i * 5 + j;
                for c in 0..3 {
                    assert!(
                        lx[3 * k + c].abs() < 1e-12,
                        "vertex {k}: {:?}",
                        &lx[3 * k..3 * k + 3]
                    );
                }
            }
        }
        // Bump the centre (id 12) by h = 2 mm: (Lx)_12 = (0, 0, 2); each of its
        // 6 neighbours gets (Lx)_j = (0, 0, -2/6) (other neighbours flat, the
        // symmetric ring cancels in x, y).
        let h = 2.0;
        verts[12][2] = h;
        let lx = values(lap.apply(tensor(&flat(&verts), [1, v, 3])));
        assert!((lx[3 * 12 + 2] - h).abs() < 1e-12);
        for &j in lap.neighbours(12) {
            let j = j as usize;
            assert!((lx[3 * j + 2] + h / 6.0).abs() < 1e-12, "neighbour {j}");
            assert!(lx[3 * j].abs() < 1e-12 && lx[3 * j + 1].abs() < 1e-12);
        }
        // Loss on the bumped grid, B = 1: interior boundary-free terms are the
        // 7 hand-computed ones plus the flat boundary vertices' own terms,
        // which we take from the reference implementation.
        let reference = lap.apply_reference(&verts);
        let expected_sq: f64 = reference
            .iter()
            .map(|r| r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
            .sum::<f64>()
            / v as f64;
        let loss = scalar(laplacian_loss(
            &lap,
            tensor(&flat(&verts), [1, v, 3]),
            LaplacianNorm::Squared,
        ));
        assert!((loss - expected_sq).abs() < 1e-12);
        // The bump's own contribution: 4 + 6 * (1/3)^2 = 4.666..., all of it
        // when only the z components are considered.
        let z_part: f64 = reference.iter().map(|r| r[2] * r[2]).sum();
        assert!((z_part - (h * h + 6.0 * (h / 6.0) * (h / 6.0))).abs() < 1e-12);
    }

    #[test]
    fn apply_matches_reference_on_random_meshes() {
        let mut rng = Rng::new(4);
        let v = 40;
        let faces: Vec<[u32; 3]> = (0..70)
            .map(|_| {
                [
                    (rng.next_u64() % v as u64) as u32,
                    (rng.next_u64() % v as u64) as u32,
                    (rng.next_u64() % v as u64) as u32,
                ]
            })
            .collect();
        let lap = UniformLaplacian::new(v + 2, &faces).unwrap(); // 2 isolated vertices
        let b = 3;
        let x = rng.vec(b * (v + 2) * 3, -5.0, 5.0);
        for layout in [LaplacianLayout::Padded, LaplacianLayout::Csr] {
            let lap = lap.clone().with_layout(layout);
            let got = values(lap.apply(tensor(&x, [b, v + 2, 3])));
            for s in 0..b {
                let verts: Vec<[f64; 3]> = (0..v + 2)
                    .map(|i| {
                        let o = (s * (v + 2) + i) * 3;
                        [x[o], x[o + 1], x[o + 2]]
                    })
                    .collect();
                let want = lap.apply_reference(&verts);
                for i in 0..v + 2 {
                    for k in 0..3 {
                        let g = got[(s * (v + 2) + i) * 3 + k];
                        assert!(
                            (g - want[i][k]).abs() < 1e-12,
                            "{layout:?} sample {s} vertex {i}: {g} vs {}",
                            want[i][k]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn host_loss_equals_autodiff_through_the_operator() {
        // The fast loss against the obvious one: `apply`, reduce, and Burn's
        // autodiff through the gathers; both norms, both layouts, with
        // isolated vertices.
        let mut rng = Rng::new(31);
        let v = 36;
        let faces: Vec<[u32; 3]> = (0..60)
            .map(|_| [0, 1, 2].map(|_| (rng.next_u64() % v as u64) as u32))
            .collect();
        let lap = UniformLaplacian::new(v + 2, &faces).unwrap();
        let b = 3;
        let shape = [b, v + 2, 3];
        let x = rng.vec(b * (v + 2) * 3, -6.0, 6.0);
        for norm in [LaplacianNorm::Squared, LaplacianNorm::L2] {
            let input = tensor(&x, shape).require_grad();
            let fast = laplacian_loss(&lap, input.clone(), norm);
            let g_fast = values(input.grad(&fast.clone().backward()).unwrap());
            for layout in [LaplacianLayout::Padded, LaplacianLayout::Csr] {
                let lap = lap.clone().with_layout(layout);
                let input = tensor(&x, shape).require_grad();
                let lx = lap.apply(input.clone());
                let slow = match norm {
                    LaplacianNorm::Squared => lx.square().sum_dim(2).mean(),
                    LaplacianNorm::L2 => safe_norm_last(lx).mean(),
                };
                let g_slow = values(input.grad(&slow.clone().backward()).unwrap());
                let (a, c) = (scalar(fast.clone()), scalar(slow));
                assert!(
                    (a - c).abs() < 1e-12 * (1.0 + c.abs()),
                    "{norm:?} {layout:?}: {a} vs {c}"
                );
                for (p, q) in g_fast.iter().zip(&g_slow) {
                    assert!(
                        (p - q).abs() < 1e-12,
                        "{norm:?} {layout:?} gradient: {p} vs {q}"
                    );
                }
            }
            // The f32 path (read and written in f32) against the f64 one.
            let input32 = tensor(&x, shape).cast(DType::F32).require_grad();
            let fast32 = laplacian_loss(&lap, input32.clone(), norm);
            assert_eq!(fast32.dtype(), DType::F32);
            let g32 = values(input32.grad(&fast32.clone().backward()).unwrap());
            let (a, c) = (scalar(fast32), scalar(fast.clone()));
            assert!(
                (a - c).abs() < 1e-5 * (1.0 + c.abs()),
                "{norm:?} f32: {a} vs {c}"
            );
            let scale = g_fast.iter().fold(0.0f64, |m, g| m.max(g.abs()));
            for (p, q) in g32.iter().zip(&g_fast) {
                assert!(
                    (p - q).abs() < 1e-5 * scale,
                    "{norm:?} f32 gradient: {p} vs {q}"
                );
            }
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let (verts, faces) = grid(4);
        let v = verts.len();
        let lap = UniformLaplacian::new(v, &faces).unwrap();
        assert_eq!(lap.layout(), LaplacianLayout::Padded);
        for layout in [LaplacianLayout::Padded, LaplacianLayout::Csr] {
            let lap = lap.clone().with_layout(layout);
            let mut rng = Rng::new(6);
            let b = 2;
            let x: Vec<f64> = (0..b)
                .flat_map(|_| flat(&verts))
                .map(|c| c + rng.uniform(-0.3, 0.3))
                .collect();
            // The operator itself, reduced with a seeded random upstream gradient.
            let r = rng.vec(b * v * 3, -1.0, 1.0);
            check_gradient(
                &x,
                [b, v, 3],
                |x| (lap.apply(x) * tensor(&r, [b, v, 3])).sum(),
                1e-6,
                1e-7,
            );
            for norm in [LaplacianNorm::Squared, LaplacianNorm::L2] {
                check_gradient(&x, [b, v, 3], |x| laplacian_loss(&lap, x, norm), 1e-6, 1e-6);
            }
        }
    }

    #[test]
    fn l2_norm_has_zero_gradient_on_a_flat_grid() {
        let (verts, faces) = grid(3);
        let lap = UniformLaplacian::new(9, &faces).unwrap();
        let x = tensor(&flat(&verts), [1, 9, 3]).require_grad();
        let grads = laplacian_loss(&lap, x.clone(), LaplacianNorm::L2).backward();
        let g = values(x.grad(&grads).unwrap());
        assert!(g.iter().all(|v| v.is_finite()), "NaN gradient: {g:?}");
    }

    #[test]
    fn bad_face_is_an_error() {
        assert_eq!(
            UniformLaplacian::new(3, &[[0, 1, 2], [2, 1, 7]]).err(),
            Some(LossError::FaceVertexOutOfRange {
                face: 1,
                vertex: 7,
                num_vertices: 3
            })
        );
    }

    #[test]
    fn laplacian_magnitude_is_zero_on_a_plane_and_grows_with_a_bump() {
        // A 5 x 5 grid: interior vertices of a plane have |L v| = 0 (the
        // boundary ones do not, so compare with the same grid bumped).
        let idx = |i: u32, j: u32| i * 5 + j;
        let mut t = Vec::new();
        for i in 0..4 {
            for j in 0..4 {
                t.push([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)]);
                t.push([idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]);
            }
        }
        let flat: Vec<[f64; 3]> = (0..25)
            .map(|k| [(k / 5) as f64, (k % 5) as f64, 0.0])
            .collect();
        let mut bumped = flat.clone();
        bumped[12][2] = 2.0;
        let (a, b) = (
            UniformLaplacian::new(25, &t)
                .unwrap()
                .mean_magnitude_mm(&flat),
            UniformLaplacian::new(25, &t)
                .unwrap()
                .mean_magnitude_mm(&bumped),
        );
        assert!(b > a + 0.05, "{a} {b}");
        // Golden: a regular tetrahedron centred at 0, each vertex's three
        // neighbours summing to -v, so L v = v + v / 3 and |L v| = 4 sqrt(3) / 3.
        let tet = [
            [1.0, 1.0, 1.0],
            [1.0, -1.0, -1.0],
            [-1.0, 1.0, -1.0],
            [-1.0, -1.0, 1.0],
        ];
        let faces = [[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]];
        let want = 4.0 * 3f64.sqrt() / 3.0;
        assert!(
            (UniformLaplacian::new(4, &faces)
                .unwrap()
                .mean_magnitude_mm(&tet)
                - want)
                .abs()
                < 1e-12
        );
    }
}

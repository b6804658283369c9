//! The hand decoder: the corrective networks that personalise the template.
//!
//! Every corrective is a two-layer MLP (`Linear`, ReLU, `Linear`):
//!
//! | part | input | paper | reference code |
//! |---|---|---|---|
//! | skeleton `dS` `[J,3]` (mm) | beta | hidden 256 | hidden 64 |
//! | identity vertex `dM_beta` `[V,3]` | beta | hidden 256 | hidden 256 |
//! | pose vertex `dM_theta` `[V,3]` | paper: theta `[28]`; reference: Euler `[J,3]` flattened | hidden 256 | hidden 256 |
//! | skinning weight `dW` (supplement, off by default) | beta | hidden 256, one value per non-zero template weight | absent |
//!
//! The identity code beta (`identity_dim`, 32) is drawn once from N(0, 1)
//! with a seeded generator ([`identity_code_from_seed`]), stored in the
//! module as a buffer (saved and restored by `save_file` / `load_file`),
//! and never trained. The pose corrective's input is detached: no gradient
//! flows from `dM_theta` into theta or the Euler angles. Decoder `Linear`
//! weights start as N(0, `init_std` = 0.01) and biases as 0.

use std::f64::consts::TAU;

use burn::config::Config;
use burn::module::{Module, RunningState};
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::optim::GradientsParams;
use burn::tensor::activation::relu;
use burn::tensor::{
    DType, Device, Gradients, IndexingUpdateOp, Int, Tensor, TensorData, assert_shape,
};
use dhm_skin::NUM_DOF;
use dhm_skin::rng::SplitMix64;
use serde::{Deserialize, Serialize};

use dhm_skin::Kernels;

use super::{SkeletonCorrectiveForm, wide_linear};

/// Hidden width of the decoder MLPs (all but the reference skeleton one).
pub const DECODER_HIDDEN: usize = 256;

/// Hidden width of the reference code's skeleton corrective.
pub const REFERENCE_SKELETON_HIDDEN: usize = 64;

/// A vertex whose corrected weights sum to less than this (all clamped to
/// 0) keeps its template weights rather than dividing by ~0.
const WEIGHT_SUM_FLOOR: f64 = 1e-12;

/// Which variant of the corrective networks to build (see the
/// [module docs](self) for the differences).
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum DecoderLayout {
    /// The paper: hidden 256 everywhere, pose corrective from theta.
    Paper,
    /// The reference code: skeleton hidden 64, pose corrective from the
    /// flattened `[J, 3]` Euler angles.
    Reference,
}

impl DecoderLayout {
    /// Hidden width of the skeleton corrective.
    pub fn skeleton_hidden(self) -> usize {
        match self {
            Self::Paper => DECODER_HIDDEN,
            Self::Reference => REFERENCE_SKELETON_HIDDEN,
        }
    }

    /// Input length of the pose vertex corrective: 28 (theta) or `3 J`.
    pub fn pose_input_dim(self, num_joints: usize) -> usize {
        match self {
            Self::Paper => NUM_DOF,
            Self::Reference => 3 * num_joints,
        }
    }
}

/// Which correctives the decoder builds. A disabled corrective has no
/// parameters and its output is `None`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CorrectiveSwitches {
    /// Skeleton corrective `dS`.
    pub skeleton: bool,
    /// Identity vertex corrective `dM_beta`.
    pub identity_vertex: bool,
    /// Pose vertex corrective `dM_theta`.
    pub pose_vertex: bool,
    /// Skinning-weight corrective `dW` (supplement).
    pub skinning_weight: bool,
}

impl CorrectiveSwitches {
    /// The paper's model: skeleton, identity and pose correctives; no
    /// skinning-weight corrective. The default.
    pub const fn paper() -> Self {
        Self {
            skeleton: true,
            identity_vertex: true,
            pose_vertex: true,
            skinning_weight: false,
        }
    }

    /// No corrective at all: the plain LBS template (the baseline).
    pub const fn none() -> Self {
        Self {
            skeleton: false,
            identity_vertex: false,
            pose_vertex: false,
            skinning_weight: false,
        }
    }

    /// All four, the skinning-weight corrective included.
    pub const fn all() -> Self {
        Self {
            skinning_weight: true,
            ..Self::paper()
        }
    }
}

impl Default for CorrectiveSwitches {
    fn default() -> Self {
        Self::paper()
    }
}

/// Configuration of a [`HandDecoder`].
#[derive(Config, Debug)]
pub struct HandDecoderConfig {
    /// Paper or reference-code networks.
    pub layout: DecoderLayout,
    /// Length of the identity code beta.
    #[config(default = 32)]
    pub identity_dim: usize,
    /// Template vertices `V`.
    pub num_vertices: usize,
    /// Skeleton joints `J`.
    #[config(default = "dhm_skin::NUM_JOINTS")]
    pub num_joints: usize,
    /// Which correctives to build.
    #[config(default = "CorrectiveSwitches::paper()")]
    pub correctives: CorrectiveSwitches,
    /// Standard deviation of the N(0, std) `Linear` weight initialisation
    /// (biases start at 0).
    #[config(default = 0.01)]
    pub init_std: f64,
    /// Seed of the identity code (one per subject).
    pub identity_seed: u64,
    /// How the skeleton corrective's output becomes `dS` (see
    /// [`SkeletonCorrectiveForm`]); `None` is the paper's free form. An
    /// option so that configs saved before the field existed still load.
    pub skeleton_form: Option<SkeletonCorrectiveForm>,
}

/// `dim` samples of N(0, 1) from `seed`: SplitMix64 uniforms turned into
/// normals by the Box-Muller transform, two per pair of uniforms
/// (`r = sqrt(-2 ln u1)`, `r cos(2 pi u2)`, `r sin(2 pi u2)`, with
/// `u1` in `(0, 1]`). The same seed always gives the same code.
pub fn identity_code_from_seed(seed: u64, dim: usize) -> Vec<f64> {
    let mut rng = SplitMix64::new(seed);
    let mut code = Vec::with_capacity(dim + 1);
    while code.len() < dim {
        let u1 = 1.0 - rng.uniform(0.0, 1.0);
        let u2 = rng.uniform(0.0, 1.0);
        let r = (-2.0 * u1.ln()).sqrt();
        code.push(r * (TAU * u2).cos());
        code.push(r * (TAU * u2).sin());
    }
    code.truncate(dim);
    code
}

impl HandDecoderConfig {
    /// Builds the decoder.
    ///
    /// `template_weights` are the rig's skinning weights, `[V * J]`
    /// row-major (vertex-major); they are used only by the skinning-weight
    /// corrective, which predicts one offset per non-zero entry.
    ///
    /// # Panics
    /// If a size is zero or `template_weights` is not `V * J` long, or (with
    /// the skinning-weight corrective on) a vertex has no positive weight:
    /// the template comes from a validated rig, so these are bugs.
    pub fn init(&self, template_weights: &[f32], device: &Device) -> HandDecoder {
        let (v, j, d) = (self.num_vertices, self.num_joints, self.identity_dim);
        assert!(
            v > 0 && j > 0 && d > 0,
            "HandDecoderConfig: num_vertices, num_joints and identity_dim must be > 0"
        );
        assert_eq!(
            template_weights.len(),
            v * j,
            "template_weights: expected V * J = {v} * {j} values"
        );
        let std = self.init_std;
        let mlp = |d_in: usize, hidden: usize, d_out: usize| {
            TwoLayerMlp::new(d_in, hidden, d_out, std, device)
        };
        let code = identity_code_from_seed(self.identity_seed, d);
        let switches = self.correctives;
        HandDecoder {
            identity_code: RunningState::new(Tensor::from_data(TensorData::new(code, [d]), device)),
            skeleton: switches
                .skeleton
                .then(|| mlp(d, self.layout.skeleton_hidden(), 3 * j)),
            identity_vertex: switches
                .identity_vertex
                .then(|| mlp(d, DECODER_HIDDEN, 3 * v)),
            pose_vertex: switches
                .pose_vertex
                .then(|| mlp(self.layout.pose_input_dim(j), DECODER_HIDDEN, 3 * v)),
            skinning_weight: switches.skinning_weight.then(|| {
                SkinningWeightCorrective::new(template_weights, j, device, |nnz| {
                    mlp(d, DECODER_HIDDEN, nnz)
                })
            }),
            layout: self.layout,
            skeleton_form: self.skeleton_form.unwrap_or(SkeletonCorrectiveForm::Free),
            num_vertices: v,
            num_joints: j,
        }
    }
}

/// `Linear`, ReLU, `Linear`.
#[derive(Module, Debug)]
pub(crate) struct TwoLayerMlp {
    pub(crate) fc1: Linear,
    pub(crate) fc2: Linear,
}

impl TwoLayerMlp {
    fn new(d_in: usize, hidden: usize, d_out: usize, std: f64, device: &Device) -> Self {
        Self {
            fc1: normal_linear(d_in, hidden, std, device),
            fc2: normal_linear(hidden, d_out, std, device),
        }
    }

    /// # Shapes
    /// - `x`: `[N, d_in]` -> `[N, d_out]`
    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.fc2.forward(relu(self.fc1.forward(x)))
    }
}

/// What the hand-written backward of a [`TwoLayerMlp`] keeps from its
/// forward (all outside autodiff, on the inner backend or the host).
#[derive(Debug, Clone)]
enum MlpTape {
    Tensor {
        /// `[N, d_in]` input.
        input: Tensor<2>,
        /// `[N, hidden]` `fc1` output before the ReLU.
        pre: Tensor<2>,
        /// `[N, hidden]` after the ReLU.
        hidden: Tensor<2>,
    },
    Host(HostMlpTape),
}

/// [`MlpTape`] for the host weight gradients (f32, row-major).
#[derive(Debug, Clone)]
struct HostMlpTape {
    /// `[N, d_in]`.
    input: Vec<f32>,
    /// `[N, hidden]` after the ReLU (`> 0` exactly where `fc1`'s output is).
    hidden: Vec<f32>,
    n: usize,
    d_in: usize,
    width: usize,
    /// The inner device the gradients go to.
    device: Device,
}

/// Parameter gradients of a [`TwoLayerMlp`], `[d_in, hidden]`, `[hidden]`,
/// `[hidden, d_out]`, `[d_out]` (inner backend).
struct MlpGrads {
    fc1_weight: Tensor<2>,
    fc1_bias: Tensor<1>,
    fc2_weight: Tensor<2>,
    fc2_bias: Tensor<1>,
}

/// The value of a `Linear` computed on the inner backend (no graph).
fn linear_detached(linear: &Linear, x: Tensor<2>) -> Tensor<2> {
    let y = x.matmul(linear.weight.val().inner());
    match &linear.bias {
        Some(b) => y + b.val().inner().unsqueeze_dim::<2>(0),
        None => y,
    }
}

fn host_f32<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .try_into_vec::<f32>()
        .expect("an f32 tensor converts to f32")
}

fn f32_tensor<const D: usize>(values: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values, shape), (device, DType::F32))
}

impl TwoLayerMlp {
    /// [`TwoLayerMlp::forward`] outside autodiff, keeping what
    /// [`TwoLayerMlp::backward_by_hand`] needs.
    ///
    /// # Shapes
    /// - `x`: `[N, d_in]` -> `[N, d_out]` (inner backend)
    fn forward_taped(&self, x: Tensor<2>, kernels: Kernels) -> (Tensor<2>, MlpTape) {
        let input = x.detach().inner();
        let pre = linear_detached(&self.fc1, input.clone());
        let hidden = relu(pre.clone());
        let out = linear_detached(&self.fc2, hidden.clone());
        if kernels == Kernels::Host && input.dtype() == DType::F32 {
            let [n, d_in] = input.dims();
            let [_, width] = hidden.dims();
            let device = input.device();
            let tape = HostMlpTape {
                input: host_f32(input),
                hidden: host_f32(hidden),
                n,
                d_in,
                width,
                device,
            };
            return (out, MlpTape::Host(tape));
        }
        (out, MlpTape::Tensor { input, pre, hidden })
    }

    /// The parameter gradients for `g = dL/dy`:
    /// `dW2 = h^T g`, `db2 = sum_n g`, `dh = (W2 g^T)^T`,
    /// `da = dh [a > 0]`, `dW1 = x^T da`, `db1 = sum_n da`
    /// (`dh` as `W2 g^T`: a product whose operands flex's gemm packs
    /// cheaply, unlike autodiff's `g W2^T`).
    ///
    /// # Shapes
    /// - `g`: `[N, d_out]` (inner backend)
    fn backward_by_hand(&self, tape: &MlpTape, g: Tensor<2>) -> MlpGrads {
        let (input, pre, hidden) = match tape {
            MlpTape::Host(tape) => return self.backward_by_hand_host(tape, g),
            MlpTape::Tensor { input, pre, hidden } => (input, pre, hidden),
        };
        let [_, d_out] = g.dims();
        let [_, width] = hidden.dims();
        let fc2_weight = hidden.clone().transpose().matmul(g.clone());
        let fc2_bias = g.clone().sum_dim(0).reshape([d_out]);
        let w2 = self.fc2.weight.val().inner();
        let dh = w2.matmul(g.transpose()).transpose();
        let da = dh.mask_fill(pre.clone().lower_equal_elem(0.0), 0.0);
        let fc1_weight = input.clone().transpose().matmul(da.clone());
        let fc1_bias = da.sum_dim(0).reshape([width]);
        MlpGrads {
            fc1_weight,
            fc1_bias,
            fc2_weight,
            fc2_bias,
        }
    }

    /// [`Self::backward_by_hand`] with the two weight gradients on the host
    /// ([`wide_linear::weight_gradient`]); `dh` stays a tensor product, which
    /// reads `W2` where it lives (a host copy of a shared 38 MB parameter
    /// costs more than the product).
    fn backward_by_hand_host(&self, tape: &HostMlpTape, g: Tensor<2>) -> MlpGrads {
        let HostMlpTape {
            input,
            hidden,
            n,
            d_in,
            width,
            device,
        } = tape;
        let (n, d_in, width) = (*n, *d_in, *width);
        let [_, d_out] = g.dims();
        assert_shape!(g, [n, d_out]);
        let w2 = self.fc2.weight.val().inner();
        let dh = host_f32(w2.matmul(g.clone().transpose()).transpose());
        // `g` has no other owner now: its host copy is free.
        let g = host_f32(g);
        let fc2_weight = wide_linear::weight_gradient(hidden, &g, n, width, d_out);
        let mut fc2_bias = vec![0.0f32; d_out];
        for row in g.chunks_exact(d_out) {
            for (b, v) in fc2_bias.iter_mut().zip(row) {
                *b += v;
            }
        }
        let mut da = dh;
        for (d, h) in da.iter_mut().zip(hidden) {
            if *h <= 0.0 {
                *d = 0.0;
            }
        }
        let fc1_weight = wide_linear::weight_gradient(input, &da, n, d_in, width);
        let mut fc1_bias = vec![0.0f32; width];
        for row in da.chunks_exact(width) {
            for (b, v) in fc1_bias.iter_mut().zip(row) {
                *b += v;
            }
        }
        MlpGrads {
            fc1_weight: f32_tensor(fc1_weight, [d_in, width], device),
            fc1_bias: f32_tensor(fc1_bias, [width], device),
            fc2_weight: f32_tensor(fc2_weight, [width, d_out], device),
            fc2_bias: f32_tensor(fc2_bias, [d_out], device),
        }
    }
}

impl MlpGrads {
    fn register(self, mlp: &TwoLayerMlp, params: &mut GradientsParams) {
        params.register(mlp.fc1.weight.id, self.fc1_weight);
        params.register(mlp.fc2.weight.id, self.fc2_weight);
        if let Some(b) = &mlp.fc1.bias {
            params.register(b.id, self.fc1_bias);
        }
        if let Some(b) = &mlp.fc2.bias {
            params.register(b.id, self.fc2_bias);
        }
    }
}

/// A `Linear` with N(0, std) weights and zero bias.
fn normal_linear(d_in: usize, d_out: usize, std: f64, device: &Device) -> Linear {
    let mut linear = LinearConfig::new(d_in, d_out)
        .with_initializer(Initializer::Normal { mean: 0.0, std })
        .init(device);
    linear.bias = Some(Initializer::Zeros.init([d_out], device));
    linear
}

/// The supplement's skinning-weight corrective: an MLP from beta to one
/// offset per non-zero template weight; `w' = max(w + dW, 0)`, renormalised
/// per vertex. Entries where the template weight is 0 stay exactly 0. A
/// vertex whose corrected weights all clamp to 0 (possible only for large
/// `dW`) falls back to its template weights instead of a 0/0.
#[derive(Module, Debug)]
pub(crate) struct SkinningWeightCorrective {
    pub(crate) mlp: TwoLayerMlp,
    /// Flat (`v * J + j`) positions of the non-zero template weights,
    /// `[nnz]`; rebuilt from the template at init, not saved.
    nonzero: Tensor<1, Int>,
    /// The template weights at those positions, `[nnz]`.
    template_nonzero: Tensor<1>,
}

impl SkinningWeightCorrective {
    fn new(
        template_weights: &[f32],
        j: usize,
        device: &Device,
        mlp: impl FnOnce(usize) -> TwoLayerMlp,
    ) -> Self {
        let mut positions = Vec::new();
        let mut values = Vec::new();
        for (vertex, row) in template_weights.chunks_exact(j).enumerate() {
            assert!(
                row.iter().all(|&w| w >= 0.0) && row.iter().any(|&w| w > 0.0),
                "template_weights: vertex {vertex} needs non-negative weights, one positive"
            );
            for (joint, &w) in row.iter().enumerate() {
                if w != 0.0 {
                    positions.push((vertex * j + joint) as i64);
                    values.push(w);
                }
            }
        }
        let nnz = positions.len();
        Self {
            mlp: mlp(nnz),
            nonzero: Tensor::from_data(TensorData::new(positions, [nnz]), device),
            template_nonzero: Tensor::from_data(TensorData::new(values, [nnz]), device),
        }
    }

    /// Corrected, clamped and renormalised weights.
    ///
    /// # Shapes
    /// - `beta`: `[1, identity_dim]`
    /// - returns `[1, V, J]`
    fn forward(&self, beta: Tensor<2>, v: usize, j: usize) -> Tensor<3> {
        let [nnz] = self.nonzero.dims();
        let dw = self.mlp.forward(beta).reshape([nnz]);
        // The constant follows the parameters' dtype (an f64 copy of the
        // module for gradient checks; a no-op otherwise).
        let template_nz = self.template_nonzero.clone().cast(dw.dtype());
        let corrected = (template_nz.clone() + dw).clamp_min(0.0);
        let device = corrected.device();
        let dtype = corrected.dtype();
        let scatter = |values: Tensor<1>| {
            Tensor::<1>::zeros([v * j], (&device, dtype))
                .select_assign(0, self.nonzero.clone(), values, IndexingUpdateOp::Add)
                .reshape([v, j])
        };
        let dense = scatter(corrected);
        let sums = dense.clone().sum_dim(1);
        let dead = sums.clone().lower_elem(WEIGHT_SUM_FLOOR).expand([v, j]);
        let normalised = dense / sums.clamp_min(WEIGHT_SUM_FLOOR);
        normalised
            .mask_where(dead, scatter(template_nz))
            .reshape([1, v, j])
    }
}

/// The forward record of [`HandDecoder::forward_with_tape`]: per vertex
/// corrective, its MLP tape and its output leaf (`[1, V, 3]` identity,
/// `[B, V, 3]` pose).
#[derive(Debug, Clone, Default)]
pub struct VertexCorrectiveTape {
    identity: Option<(MlpTape, Tensor<3>)>,
    pose: Option<(MlpTape, Tensor<3>)>,
}

impl VertexCorrectiveTape {
    /// Registers in `params` the gradients of the vertex correctives'
    /// parameters of `decoder` (the one that recorded this tape), from the
    /// gradients of their output leaves in `grads`. A leaf the loss did not
    /// reach registers nothing.
    pub fn register_grads(
        &self,
        decoder: &HandDecoder,
        grads: &Gradients,
        params: &mut GradientsParams,
    ) {
        let parts = [
            (&self.identity, decoder.identity_vertex.as_ref()),
            (&self.pose, decoder.pose_vertex.as_ref()),
        ];
        for (part, mlp) in parts {
            let (Some((tape, leaf)), Some(mlp)) = (part, mlp) else {
                continue;
            };
            let Some(g) = leaf.grad(grads) else {
                continue;
            };
            let [n, v, _] = g.dims();
            mlp.backward_by_hand(tape, g.reshape([n, 3 * v]))
                .register(mlp, params);
        }
    }
}

/// The corrective networks of one subject. See the [module docs](self).
#[derive(Module, Debug)]
pub struct HandDecoder {
    /// beta, `[identity_dim]`: a buffer (saved, never trained).
    identity_code: RunningState<Tensor<1>>,
    pub(crate) skeleton: Option<TwoLayerMlp>,
    pub(crate) identity_vertex: Option<TwoLayerMlp>,
    pub(crate) pose_vertex: Option<TwoLayerMlp>,
    pub(crate) skinning_weight: Option<SkinningWeightCorrective>,
    #[module(skip)]
    layout: DecoderLayout,
    #[module(skip)]
    skeleton_form: SkeletonCorrectiveForm,
    num_vertices: usize,
    num_joints: usize,
}

/// The decoder's outputs; a disabled corrective is `None`.
#[derive(Clone, Debug)]
pub struct Correctives {
    /// Skeleton corrective, `[B, J, 3]` in mm (the same for every sample;
    /// added to the local joint translations). Out of the decoder this is
    /// the network's output, which is `dS` itself in the paper's
    /// [`SkeletonCorrectiveForm::Free`] form; in a
    /// [`crate::HandPrediction`] it is always the applied `dS`
    /// ([`HandDecoder::skeleton_form`]).
    pub skeleton: Option<Tensor<3>>,
    /// Identity vertex corrective `dM_beta`, `[B, V, 3]` in mm (the same for
    /// every sample).
    pub identity_vertex: Option<Tensor<3>>,
    /// Pose vertex corrective `dM_theta`, `[B, V, 3]` in mm.
    pub pose_vertex: Option<Tensor<3>>,
    /// Final skinning weights (template + `dW`, clamped at 0, renormalised
    /// to sum 1 per vertex), `[1, V, J]`.
    pub skinning_weights: Option<Tensor<3>>,
}

/// The beta-only outputs of a [`HandDecoder`] (skeleton, identity vertex
/// and skinning-weight correctives): they depend on the fixed identity code
/// alone, so inference computes them once ([`HandDecoder::identity_correctives`])
/// and reuses them for every batch ([`HandDecoder::forward_with`]).
///
/// Computed from a module on an autodiff device they carry the graph to the
/// decoder's parameters; reuse them within one training step only.
#[derive(Clone, Debug)]
pub struct IdentityCorrectives {
    /// The skeleton corrective's network output, `[1, J, 3]` (mm; see
    /// [`Correctives::skeleton`]).
    pub skeleton: Option<Tensor<3>>,
    /// `dM_beta`, `[1, V, 3]` (mm).
    pub identity_vertex: Option<Tensor<3>>,
    /// Corrected skinning weights, `[1, V, J]`.
    pub skinning_weights: Option<Tensor<3>>,
}

impl HandDecoder {
    /// Runs the enabled correctives.
    ///
    /// `theta` feeds the paper's pose corrective and `euler` the reference
    /// one; both are detached inside, so `dM_theta` sends no gradient back
    /// into the encoder. The beta-only outputs are expanded to the batch.
    ///
    /// # Shapes
    /// - `theta`: `[B, 28]`
    /// - `euler`: `[B, J, 3]`
    /// - returns [`Correctives`] (shapes there)
    pub fn forward(&self, theta: Tensor<2>, euler: Tensor<3>) -> Correctives {
        self.forward_with(theta, euler, &self.identity_correctives())
    }

    /// The trained decoder with the correctives that `off` switches on
    /// removed (test-time ablation: their outputs become `None`, the others
    /// keep their trained weights).
    pub fn without_correctives(mut self, off: CorrectiveSwitches) -> Self {
        if off.skeleton {
            self.skeleton = None;
        }
        if off.identity_vertex {
            self.identity_vertex = None;
        }
        if off.pose_vertex {
            self.pose_vertex = None;
        }
        if off.skinning_weight {
            self.skinning_weight = None;
        }
        self
    }

    /// The beta-only correctives (see [`IdentityCorrectives`]).
    ///
    /// # Shapes
    /// - returns [`IdentityCorrectives`] (shapes there)
    pub fn identity_correctives(&self) -> IdentityCorrectives {
        let (v, j) = (self.num_vertices, self.num_joints);
        let code = self.identity_code.value();
        let [d] = code.dims();
        let beta = code.reshape([1, d]);
        IdentityCorrectives {
            skeleton: self
                .skeleton
                .as_ref()
                .map(|mlp| mlp.forward(beta.clone()).reshape([1, j, 3])),
            identity_vertex: self
                .identity_vertex
                .as_ref()
                .map(|mlp| mlp.forward(beta.clone()).reshape([1, v, 3])),
            skinning_weights: self
                .skinning_weight
                .as_ref()
                .map(|corrective| corrective.forward(beta, v, j)),
        }
    }

    /// [`HandDecoder::forward`] with the beta-only correctives given
    /// (computed once by [`HandDecoder::identity_correctives`] of this
    /// decoder): only the pose corrective runs.
    ///
    /// # Shapes
    /// - `theta`: `[B, 28]`, `euler`: `[B, J, 3]`
    /// - `identity`: as [`IdentityCorrectives`]
    /// - returns [`Correctives`] (shapes there)
    pub fn forward_with(
        &self,
        theta: Tensor<2>,
        euler: Tensor<3>,
        identity: &IdentityCorrectives,
    ) -> Correctives {
        let [b, _] = theta.dims();
        let (v, j) = (self.num_vertices, self.num_joints);
        assert_shape!(theta, [b, NUM_DOF]);
        assert_shape!(euler, [b, j, 3]);
        let switches = self.correctives();
        assert!(
            identity.skeleton.is_some() == switches.skeleton
                && identity.identity_vertex.is_some() == switches.identity_vertex
                && identity.skinning_weights.is_some() == switches.skinning_weight,
            "forward_with: the identity correctives come from a decoder with other correctives"
        );
        if let Some(s) = &identity.skeleton {
            assert_shape!(s, [1, j, 3]);
        }
        if let Some(m) = &identity.identity_vertex {
            assert_shape!(m, [1, v, 3]);
        }
        if let Some(w) = &identity.skinning_weights {
            assert_shape!(w, [1, v, j]);
        }
        let pose_vertex = self.pose_vertex.as_ref().map(|mlp| {
            let input = match self.layout {
                DecoderLayout::Paper => theta.detach(),
                DecoderLayout::Reference => euler.detach().reshape([b, 3 * j]),
            };
            mlp.forward(input).reshape([b, v, 3])
        });
        Correctives {
            skeleton: identity.skeleton.clone().map(|s| s.expand([b, j, 3])),
            identity_vertex: identity
                .identity_vertex
                .clone()
                .map(|m| m.expand([b, v, 3])),
            pose_vertex,
            skinning_weights: identity.skinning_weights.clone(),
        }
    }

    /// [`HandDecoder::forward`] for training with a hand-written backward of
    /// the two vertex correctives (the decoder's largest layers): they are
    /// computed outside the autodiff graph and enter it as leaves; after
    /// the backward, [`VertexCorrectiveTape::register_grads`] turns the
    /// leaves' gradients into their parameter gradients. The skeleton and
    /// skinning-weight correctives stay on the graph. Off an autodiff
    /// device this is [`HandDecoder::forward`] with an empty tape.
    /// `kernels` says where their weight gradients are formed (the same
    /// values either way, up to f32 rounding).
    ///
    /// # Shapes
    /// - `theta`: `[B, 28]`, `euler`: `[B, J, 3]`
    /// - returns [`Correctives`] (shapes there)
    pub fn forward_with_tape(
        &self,
        theta: Tensor<2>,
        euler: Tensor<3>,
        kernels: Kernels,
    ) -> (Correctives, VertexCorrectiveTape) {
        let code = self.identity_code.value();
        if !code.is_autodiff() {
            return (self.forward(theta, euler), VertexCorrectiveTape::default());
        }
        let [b, _] = theta.dims();
        let (v, j) = (self.num_vertices, self.num_joints);
        assert_shape!(theta, [b, NUM_DOF]);
        assert_shape!(euler, [b, j, 3]);
        let [d] = code.dims();
        let beta = code.reshape([1, d]);
        let leaf = |y: Tensor<2>, n: usize| Tensor::from_inner(y.reshape([n, v, 3])).require_grad();
        // A learned (tracked) code needs the input gradient, which the
        // hand-written backward does not form: that corrective stays on
        // the graph.
        let code_learned = beta.is_tracked();
        let identity = self
            .identity_vertex
            .as_ref()
            .filter(|_| !code_learned)
            .map(|mlp| {
                let (y, tape) = mlp.forward_taped(beta.clone(), kernels);
                (tape, leaf(y, 1))
            });
        let identity_on_graph = self
            .identity_vertex
            .as_ref()
            .filter(|_| code_learned)
            .map(|mlp| mlp.forward(beta.clone()).reshape([1, v, 3]));
        let pose = self.pose_vertex.as_ref().map(|mlp| {
            let input = match self.layout {
                DecoderLayout::Paper => theta.clone(),
                DecoderLayout::Reference => euler.clone().reshape([b, 3 * j]),
            };
            let (y, tape) = mlp.forward_taped(input, kernels);
            (tape, leaf(y, b))
        });
        let correctives = Correctives {
            skeleton: self.skeleton.as_ref().map(|mlp| {
                mlp.forward(beta.clone())
                    .reshape([1, j, 3])
                    .expand([b, j, 3])
            }),
            identity_vertex: identity
                .as_ref()
                .map(|(_, l)| l.clone())
                .or(identity_on_graph)
                .map(|m| m.expand([b, v, 3])),
            pose_vertex: pose.as_ref().map(|(_, l)| l.clone()),
            skinning_weights: self
                .skinning_weight
                .as_ref()
                .map(|corrective| corrective.forward(beta, v, j)),
        };
        (correctives, VertexCorrectiveTape { identity, pose })
    }

    /// Takes the skeleton corrective's parameter gradients out of `grads`
    /// (`None` without that corrective), so that it can be stepped with its
    /// own learning rate; [`GradientsParams::from_module`] on the whole
    /// decoder afterwards collects the rest.
    pub fn take_skeleton_gradients(&self, grads: &mut Gradients) -> Option<GradientsParams> {
        self.skeleton
            .as_ref()
            .map(|mlp| GradientsParams::from_module(grads, mlp))
    }

    /// The identity code beta.
    ///
    /// # Shapes
    /// - returns `[identity_dim]`
    pub fn identity_code(&self) -> Tensor<1> {
        self.identity_code.value()
    }

    /// This decoder with another identity code: the same networks (their
    /// parameters keep their ids, so gradients collected on the result
    /// belong to `self`), a code buffer of its own. A tracked `code` (a row
    /// of learned codes, as cross-identity training has) makes the
    /// beta-only correctives differentiable w.r.t. it: the identity vertex
    /// corrective then stays on the autodiff graph in
    /// [`HandDecoder::forward_with_tape`].
    ///
    /// # Shapes
    /// - code: `[identity_dim]`
    pub fn with_identity_code(&self, code: Tensor<1>) -> Self {
        let [d] = self.identity_code.value().dims();
        assert_shape!(code, [d]);
        Self {
            identity_code: RunningState::new(code),
            ..self.clone()
        }
    }

    /// Which network variant this is.
    pub fn layout(&self) -> DecoderLayout {
        self.layout
    }

    /// How the skeleton corrective's output is applied: the decoder's
    /// `Correctives::skeleton` is the network output `y`;
    /// [`crate::DeepHandMesh`] and [`crate::HostDecoder`] turn it into `dS`
    /// with the rig's rest bones ([`SkeletonCorrectiveForm::apply`]).
    pub fn skeleton_form(&self) -> SkeletonCorrectiveForm {
        self.skeleton_form
    }

    /// Template vertices `V`.
    pub fn num_vertices(&self) -> usize {
        self.num_vertices
    }

    /// Skeleton joints `J`.
    pub fn num_joints(&self) -> usize {
        self.num_joints
    }

    /// Which correctives are present.
    pub fn correctives(&self) -> CorrectiveSwitches {
        CorrectiveSwitches {
            skeleton: self.skeleton.is_some(),
            identity_vertex: self.identity_vertex.is_some(),
            pose_vertex: self.pose_vertex.is_some(),
            skinning_weight: self.skinning_weight.is_some(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::test_util::{ToF64, check_central_differences, float_paths, values};
    use burn::module::Param;
    use burn::tensor::{DType, Distribution};

    const V: usize = 7;
    const J: usize = 4;

    /// A small template: every vertex on two or three joints, weights >= 0.1,
    /// rows summing to 1, the rest exactly 0.
    fn template(v: usize, j: usize) -> Vec<f32> {
        let mut rng = SplitMix64::new(11);
        let mut w = vec![0.0f32; v * j];
        for vertex in 0..v {
            let first = vertex % j;
            let second = (vertex + 1 + rng.index(j - 1)) % j;
            let a = rng.uniform(0.2, 0.8) as f32;
            w[vertex * j + first] = a;
            w[vertex * j + second] = 1.0 - a;
            if vertex % 3 == 0 {
                let third = (0..j).find(|&k| k != first && k != second).unwrap();
                // Move 0.1 of the larger weight onto a third joint.
                let big = if a > 0.5 { first } else { second };
                w[vertex * j + big] -= 0.1;
                w[vertex * j + third] = 0.1;
            }
        }
        w
    }

    fn config(layout: DecoderLayout, correctives: CorrectiveSwitches) -> HandDecoderConfig {
        HandDecoderConfig::new(layout, V, 5)
            .with_num_joints(J)
            .with_correctives(correctives)
    }

    /// A config saved before the skeleton form existed reads as the free
    /// form; the bone-length form survives a round trip.
    #[test]
    fn skeleton_form_defaults_to_free_in_old_configs() {
        let c = config(DecoderLayout::Paper, CorrectiveSwitches::paper())
            .with_skeleton_form(Some(SkeletonCorrectiveForm::BoneLength));
        let mut json: serde_json::Value = serde_json::to_value(&c).unwrap();
        let back: HandDecoderConfig = serde_json::from_value(json.clone()).unwrap();
        assert_eq!(back.skeleton_form, Some(SkeletonCorrectiveForm::BoneLength));
        json.as_object_mut().unwrap().remove("skeleton_form");
        let old: HandDecoderConfig = serde_json::from_value(json).unwrap();
        assert_eq!(old.skeleton_form, None);
        let device = Device::flex();
        let decoder = old.init(&template(V, J), &device);
        assert_eq!(decoder.skeleton_form(), SkeletonCorrectiveForm::Free);
    }

    fn inputs(b: usize, device: &Device) -> (Tensor<2>, Tensor<3>) {
        (
            Tensor::random([b, NUM_DOF], Distribution::Uniform(-1.0, 1.0), device),
            Tensor::random([b, J, 3], Distribution::Uniform(-1.0, 1.0), device),
        )
    }

    fn linears(decoder: &HandDecoder) -> Vec<&Linear> {
        let mlps = [
            decoder.skeleton.as_ref(),
            decoder.identity_vertex.as_ref(),
            decoder.pose_vertex.as_ref(),
            decoder.skinning_weight.as_ref().map(|s| &s.mlp),
        ];
        mlps.into_iter()
            .flatten()
            .flat_map(|m| [&m.fc1, &m.fc2])
            .collect()
    }

    #[test]
    fn switches_and_shapes() {
        let device = Device::flex();
        let w = template(V, J);
        assert_eq!(CorrectiveSwitches::default(), CorrectiveSwitches::paper());
        for layout in [DecoderLayout::Paper, DecoderLayout::Reference] {
            let decoder = config(layout, CorrectiveSwitches::all()).init(&w, &device);
            let (theta, euler) = inputs(3, &device);
            let out = decoder.forward(theta, euler);
            assert_eq!(out.skeleton.unwrap().dims(), [3, J, 3]);
            assert_eq!(out.identity_vertex.unwrap().dims(), [3, V, 3]);
            assert_eq!(out.pose_vertex.unwrap().dims(), [3, V, 3]);
            assert_eq!(out.skinning_weights.unwrap().dims(), [1, V, J]);
            let skeleton = decoder.skeleton.as_ref().unwrap();
            assert_eq!(skeleton.fc1.weight.dims(), [32, layout.skeleton_hidden()]);
            let pose = decoder.pose_vertex.as_ref().unwrap();
            assert_eq!(pose.fc1.weight.dims(), [layout.pose_input_dim(J), 256]);
            assert_eq!(decoder.correctives(), CorrectiveSwitches::all());

            let none = config(layout, CorrectiveSwitches::none()).init(&w, &device);
            let (theta, euler) = inputs(2, &device);
            let out = none.forward(theta, euler);
            assert!(out.skeleton.is_none() && out.identity_vertex.is_none());
            assert!(out.pose_vertex.is_none() && out.skinning_weights.is_none());

            let paper = config(layout, CorrectiveSwitches::paper()).init(&w, &device);
            let (theta, euler) = inputs(2, &device);
            let out = paper.forward(theta, euler);
            assert!(out.skeleton.is_some() && out.pose_vertex.is_some());
            assert!(out.skinning_weights.is_none());
        }
        // Reference sizes: Linear(32,64) ReLU Linear(64,66) for 22 joints.
        let reference = HandDecoderConfig::new(DecoderLayout::Reference, V, 1)
            .init(&vec![1.0 / 22.0; V * 22], &device);
        let skeleton = reference.skeleton.as_ref().unwrap();
        assert_eq!(skeleton.fc1.weight.dims(), [32, 64]);
        assert_eq!(skeleton.fc2.weight.dims(), [64, 66]);
        assert_eq!(
            reference.pose_vertex.as_ref().unwrap().fc1.weight.dims(),
            [66, 256]
        );
    }

    #[test]
    fn removed_correctives_vanish_and_the_rest_keep_their_outputs() {
        let device = Device::flex();
        let decoder =
            config(DecoderLayout::Paper, CorrectiveSwitches::all()).init(&template(V, J), &device);
        let (theta, euler) = inputs(2, &device);
        let before = decoder.forward(theta.clone(), euler.clone());
        let off = CorrectiveSwitches {
            pose_vertex: true,
            skinning_weight: true,
            ..CorrectiveSwitches::none()
        };
        let ablated = decoder.without_correctives(off);
        assert_eq!(
            ablated.correctives(),
            CorrectiveSwitches {
                skeleton: true,
                identity_vertex: true,
                pose_vertex: false,
                skinning_weight: false,
            }
        );
        let after = ablated.forward(theta.clone(), euler.clone());
        assert!(after.pose_vertex.is_none() && after.skinning_weights.is_none());
        assert_eq!(
            values(after.skeleton.unwrap()),
            values(before.skeleton.unwrap())
        );
        assert_eq!(
            values(after.identity_vertex.unwrap()),
            values(before.identity_vertex.unwrap())
        );
        let empty = ablated.without_correctives(CorrectiveSwitches::all());
        assert_eq!(empty.correctives(), CorrectiveSwitches::none());
    }

    /// The configs are saved next to every run: all fields survive JSON.
    #[test]
    fn configs_round_trip_through_json() {
        use crate::nn::{EncoderHead, PoseEncoderConfig, ResNetConfig, ResNetDepth};
        use burn::config::{Config, config_to_json};
        let decoder = HandDecoderConfig::new(DecoderLayout::Reference, 12_553, 42)
            .with_correctives(CorrectiveSwitches::all())
            .with_init_std(0.02);
        let json = config_to_json(&decoder);
        let back = HandDecoderConfig::load_binary(json.as_bytes()).unwrap();
        assert_eq!(config_to_json(&back), json);
        assert_eq!(back.correctives, CorrectiveSwitches::all());
        assert_eq!(
            (back.layout, back.num_joints, back.identity_dim),
            (DecoderLayout::Reference, 22, 32)
        );
        assert_eq!((back.identity_seed, back.init_std), (42, 0.02));

        let encoder = PoseEncoderConfig::new(
            ResNetConfig::new(ResNetDepth::R50).with_base_width(32),
            EncoderHead::Paper,
        );
        let back = PoseEncoderConfig::load_binary(config_to_json(&encoder).as_bytes()).unwrap();
        assert_eq!(back.backbone.depth, ResNetDepth::R50);
        assert_eq!(back.backbone.base_width, 32);
        assert_eq!(back.head, EncoderHead::Paper);
    }

    #[test]
    fn beta_only_outputs_are_the_same_for_every_sample() {
        let device = Device::flex();
        let decoder =
            config(DecoderLayout::Paper, CorrectiveSwitches::all()).init(&template(V, J), &device);
        let (theta, euler) = inputs(3, &device);
        let out = decoder.forward(theta, euler);
        for t in [out.skeleton.unwrap(), out.identity_vertex.unwrap()] {
            let first = values(t.clone().narrow(0, 0, 1));
            for b in 1..3 {
                assert_eq!(values(t.clone().narrow(0, b, 1)), first);
            }
            assert!(first.iter().any(|&x| x != 0.0));
        }
        // The pose corrective differs between samples.
        let pose = out.pose_vertex.unwrap();
        assert_ne!(
            values(pose.clone().narrow(0, 0, 1)),
            values(pose.narrow(0, 1, 1))
        );
    }

    #[test]
    fn linear_init_is_normal_0_01_with_zero_bias() {
        let device = Device::flex();
        // V = 400: the identity and pose output layers have 256 * 1200 weights.
        let decoder = HandDecoderConfig::new(DecoderLayout::Paper, 400, 3)
            .with_num_joints(J)
            .with_correctives(CorrectiveSwitches::all())
            .init(&template(400, J), &device);
        for linear in linears(&decoder) {
            let w = values(linear.weight.val());
            let n = w.len() as f64;
            let mean = w.iter().sum::<f64>() / n;
            let std = (w.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
            // Standard errors: mean 0.01/sqrt(n), std 0.01/sqrt(2n); 5 sigma + slack.
            assert!(
                mean.abs() < 5.0 * 0.01 / n.sqrt() + 1e-5,
                "mean {mean} (n {n})"
            );
            assert!(
                (std - 0.01).abs() < 5.0 * 0.01 / (2.0 * n).sqrt() + 2e-4,
                "std {std} (n {n})"
            );
            let bias = values(linear.bias.as_ref().unwrap().val());
            assert!(bias.iter().all(|&b| b == 0.0));
        }
    }

    #[test]
    fn identity_code_is_seeded_standard_normal() {
        assert_eq!(
            identity_code_from_seed(9, 31),
            identity_code_from_seed(9, 31)
        );
        assert_ne!(
            identity_code_from_seed(9, 32),
            identity_code_from_seed(10, 32)
        );
        // A prefix of a longer code is the shorter code.
        assert_eq!(
            identity_code_from_seed(4, 32)[..31],
            identity_code_from_seed(4, 31)[..]
        );
        let z = identity_code_from_seed(123, 40_000);
        let n = z.len() as f64;
        let mean = z.iter().sum::<f64>() / n;
        let var = z.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let kurtosis = z.iter().map(|x| (x - mean).powi(4)).sum::<f64>() / n / (var * var);
        assert!(mean.abs() < 0.025, "mean {mean}");
        assert!((var - 1.0).abs() < 0.04, "var {var}");
        assert!((kurtosis - 3.0).abs() < 0.15, "kurtosis {kurtosis}");
        assert!(z.iter().all(|x| x.is_finite()));

        let device = Device::flex();
        let w = template(V, J);
        let a = config(DecoderLayout::Paper, CorrectiveSwitches::paper()).init(&w, &device);
        let b = config(DecoderLayout::Paper, CorrectiveSwitches::paper()).init(&w, &device);
        assert_eq!(values(a.identity_code()), values(b.identity_code()));
        let expected: Vec<f64> = identity_code_from_seed(5, 32)
            .iter()
            .map(|&x| x as f32 as f64)
            .collect();
        assert_eq!(values(a.identity_code()), expected);
        let other = HandDecoderConfig::new(DecoderLayout::Paper, V, 6)
            .with_num_joints(J)
            .init(&w, &device);
        assert_ne!(values(other.identity_code()), expected);
    }

    /// `dM_theta` sends no gradient into theta or the Euler angles: with
    /// `L = sum(dM_theta) + sum(theta) + sum(euler)` both input gradients are
    /// exactly 1.
    #[test]
    fn cached_identity_correctives_give_the_same_outputs_for_any_pose() {
        let device = Device::flex();
        let decoder =
            config(DecoderLayout::Paper, CorrectiveSwitches::all()).init(&template(V, J), &device);
        let identity = decoder.identity_correctives();
        for b in [1, 3] {
            let (theta, euler) = inputs(b, &device);
            let fresh = decoder.forward(theta.clone(), euler.clone());
            let cached = decoder.forward_with(theta, euler, &identity);
            let pairs = [
                (fresh.skeleton, cached.skeleton),
                (fresh.identity_vertex, cached.identity_vertex),
                (fresh.pose_vertex, cached.pose_vertex),
                (fresh.skinning_weights, cached.skinning_weights),
            ];
            for (k, (a, c)) in pairs.into_iter().enumerate() {
                let (a, c) = (a.unwrap(), c.unwrap());
                assert_eq!(a.dims(), c.dims(), "output {k}, B = {b}");
                assert_eq!(values(a), values(c), "output {k}, B = {b}");
            }
        }
        // Correctives of a decoder with other switches are refused.
        let other = config(DecoderLayout::Paper, CorrectiveSwitches::paper())
            .init(&template(V, J), &device);
        let (theta, euler) = inputs(1, &device);
        let refused = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            other.forward_with(theta, euler, &identity)
        }));
        assert!(refused.is_err());
    }

    #[test]
    fn pose_corrective_input_is_detached() {
        let device = Device::flex().autodiff();
        for layout in [DecoderLayout::Paper, DecoderLayout::Reference] {
            let decoder =
                config(layout, CorrectiveSwitches::paper()).init(&template(V, J), &device);
            let (theta, euler) = inputs(2, &device);
            let (theta, euler) = (theta.require_grad(), euler.require_grad());
            let out = decoder.forward(theta.clone(), euler.clone());
            let pose = out.pose_vertex.unwrap();
            let loss = pose.clone().sum() + theta.clone().sum() + euler.clone().sum();
            let grads = loss.backward();
            let g_theta = values(theta.grad(&grads).unwrap());
            let g_euler = values(euler.grad(&grads).unwrap());
            assert!(
                g_theta.iter().chain(&g_euler).all(|&g| g == 1.0),
                "{layout:?}"
            );
            // While the MLP itself does get a gradient.
            let mlp = decoder.pose_vertex.as_ref().unwrap();
            let g = values(mlp.fc2.weight.val().grad(&grads).unwrap());
            assert!(g.iter().any(|&x| x != 0.0));
        }
    }

    /// Scales the last layer of the skinning corrective (`dW = fc2(.)`).
    fn set_dw_layer(decoder: &mut HandDecoder, scale: f64) {
        let fc2 = &mut decoder.skinning_weight.as_mut().unwrap().mlp.fc2;
        let w = fc2.weight.val().mul_scalar(scale);
        let b = fc2.bias.as_ref().unwrap().val().mul_scalar(scale);
        fc2.weight = Param::from_tensor(w);
        fc2.bias = Some(Param::from_tensor(b));
    }

    #[test]
    fn skinning_weights_are_clamped_renormalised_and_sparse() {
        let device = Device::flex();
        let t = template(V, J);
        let initial = config(DecoderLayout::Paper, CorrectiveSwitches::all()).init(&t, &device);

        // dW = 0: exactly the template (its rows already sum to 1).
        let mut decoder = initial.clone();
        set_dw_layer(&mut decoder, 0.0);
        let (theta, euler) = inputs(1, &device);
        let w = values(
            decoder
                .forward(theta.clone(), euler.clone())
                .skinning_weights
                .unwrap(),
        );
        for (got, want) in w.iter().zip(&t) {
            assert!((got - *want as f64).abs() < 1e-6, "{got} vs {want}");
        }

        // Large dW (3000 x the initial one): many weights clamp at 0; the rest must
        // still be a partition of unity on the template's support.
        let mut decoder = initial;
        set_dw_layer(&mut decoder, 3000.0);
        let w = values(
            decoder
                .forward(theta.clone(), euler.clone())
                .skinning_weights
                .unwrap(),
        );
        let (mut clamped, mut changed) = (0, 0);
        for v in 0..V {
            let row = &w[v * J..(v + 1) * J];
            let sum: f64 = row.iter().sum();
            assert!((sum - 1.0).abs() < 1e-5, "row {v} sums to {sum}");
            for k in 0..J {
                assert!(row[k] >= 0.0);
                if t[v * J + k] == 0.0 {
                    assert_eq!(row[k], 0.0, "vertex {v} joint {k} must stay 0");
                } else if row[k] == 0.0 {
                    clamped += 1;
                }
            }
            if row
                .iter()
                .zip(&t[v * J..])
                .any(|(a, b)| (a - *b as f64).abs() > 1e-3)
            {
                changed += 1;
            }
        }
        assert!(clamped > 0, "the test must exercise the clamp");
        assert!(changed > 0, "dW must change some vertex");

        // dW = -10 everywhere: every vertex clamps to all zeros and falls back
        // to the template.
        let mut dead = decoder.clone();
        set_dw_layer(&mut dead, 0.0);
        let fc2 = &mut dead.skinning_weight.as_mut().unwrap().mlp.fc2;
        let bias = fc2.bias.as_ref().unwrap().val().add_scalar(-10.0);
        fc2.bias = Some(Param::from_tensor(bias));
        let w = values(dead.forward(theta, euler).skinning_weights.unwrap());
        for (got, want) in w.iter().zip(&t) {
            assert!((got - *want as f64).abs() < 1e-6, "{got} vs {want}");
        }
    }

    /// `L = sum_k <r_k, out_k>` over all four outputs, seeded upstream
    /// weights `r_k`.
    fn weighted_loss(decoder: &HandDecoder, theta: &Tensor<2>, euler: &Tensor<3>) -> Tensor<1> {
        let out = decoder.forward(theta.clone(), euler.clone());
        let mut rng = SplitMix64::new(77);
        let mut total: Option<Tensor<1>> = None;
        let parts: [Option<Tensor<3>>; 4] = [
            out.skeleton,
            out.identity_vertex,
            out.pose_vertex,
            out.skinning_weights,
        ];
        for part in parts.into_iter().flatten() {
            let shape = part.shape();
            let n = shape.num_elements();
            let r: Vec<f64> = (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let r = Tensor::<3>::from_data(TensorData::new(r, shape), (&part.device(), DType::F64));
            let term = (part * r).sum();
            total = Some(match total {
                Some(t) => t + term,
                None => term,
            });
        }
        total.unwrap()
    }

    /// `sum(r * c) + 0.1 sum(c^2)` over all corrective outputs (seeded `r`).
    fn nonlinear_loss(out: Correctives) -> Tensor<1> {
        let mut rng = SplitMix64::new(78);
        let parts: [Option<Tensor<3>>; 4] = [
            out.skeleton,
            out.identity_vertex,
            out.pose_vertex,
            out.skinning_weights,
        ];
        parts
            .into_iter()
            .flatten()
            .map(|part| {
                let shape = part.shape();
                let r: Vec<f64> = (0..shape.num_elements())
                    .map(|_| rng.uniform(-1.0, 1.0))
                    .collect();
                let r = Tensor::<3>::from_data(
                    TensorData::new(r, shape),
                    (&part.device(), part.dtype()),
                );
                (part.clone() * r).sum() + part.square().sum().mul_scalar(0.1)
            })
            .reduce(|a, b| a + b)
            .unwrap()
    }

    /// An f64 decoder with every corrective and weights large enough for
    /// the ReLUs to split, and `b` random pose inputs.
    fn f64_problem(
        layout: DecoderLayout,
        seed: u64,
        b: usize,
        device: &Device,
    ) -> (HandDecoder, Tensor<2>, Tensor<3>) {
        let decoder = config(layout, CorrectiveSwitches::all())
            .with_init_std(0.3)
            .init(&template(V, J), device)
            .map(&mut ToF64);
        let mut rng = SplitMix64::new(seed);
        let mut rand = |n: usize| -> Vec<f64> { (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect() };
        let theta = Tensor::<2>::from_data(
            TensorData::new(rand(b * NUM_DOF), [b, NUM_DOF]),
            (device, DType::F64),
        );
        let euler = Tensor::<3>::from_data(
            TensorData::new(rand(b * J * 3), [b, J, 3]),
            (device, DType::F64),
        );
        (decoder, theta, euler)
    }

    /// A decoder in `dtype` with every corrective and weights large enough
    /// for the ReLUs to split, and `b` random pose inputs.
    fn problem(
        layout: DecoderLayout,
        seed: u64,
        b: usize,
        dtype: DType,
        device: &Device,
    ) -> (HandDecoder, Tensor<2>, Tensor<3>) {
        let (decoder, theta, euler) = f64_problem(layout, seed, b, device);
        if dtype == DType::F64 {
            return (decoder, theta, euler);
        }
        let decoder = config(layout, CorrectiveSwitches::all())
            .with_init_std(0.3)
            .init(&template(V, J), device);
        (decoder, theta.cast(dtype), euler.cast(dtype))
    }

    /// The hand-written backward of the vertex correctives gives the same
    /// parameter gradients (all four MLPs) as autodiff through `forward`,
    /// both layouts, with hidden units on both sides of the ReLU; the same
    /// outputs too. In f64 with either kernel choice (the host kernels are
    /// f32 only, so f64 takes the tensor ops: to 1e-10), and in f32 on the
    /// host kernels (to f32 rounding).
    #[test]
    fn hand_written_vertex_backward_equals_autodiff() {
        let device = Device::flex().autodiff();
        let cases = [
            (DType::F64, Kernels::Tensor, 1e-10),
            (DType::F64, Kernels::Host, 1e-10),
            (DType::F32, Kernels::Host, 2e-5),
        ];
        for (dtype, kernels, tolerance) in cases {
            for layout in [DecoderLayout::Paper, DecoderLayout::Reference] {
                let case = format!("{layout:?}, {dtype:?}, {kernels:?}");
                let (decoder, theta, euler) = problem(layout, 5, 6, dtype, &device);
                let plain = decoder.forward(theta.clone(), euler.clone());
                let want =
                    GradientsParams::from_grads(nonlinear_loss(plain.clone()).backward(), &decoder);
                let (taped, tape) =
                    decoder.forward_with_tape(theta.clone(), euler.clone(), kernels);
                for (a, b) in [
                    (plain.identity_vertex.clone(), taped.identity_vertex.clone()),
                    (plain.pose_vertex.clone(), taped.pose_vertex.clone()),
                ] {
                    let (a, b) = (values(a.unwrap()), values(b.unwrap()));
                    let scale = a.iter().fold(1.0f64, |m, x| m.max(x.abs()));
                    for (x, y) in a.iter().zip(&b) {
                        assert!(
                            (x - y).abs() < 0.1 * tolerance * scale,
                            "{case}: outputs {x} vs {y}"
                        );
                    }
                }
                let mut grads = nonlinear_loss(taped).backward();
                let mut got = GradientsParams::from_module(&mut grads, &decoder);
                tape.register_grads(&decoder, &grads, &mut got);
                let mut compared = 0;
                for linear in linears(&decoder) {
                    let mut ids = vec![(linear.weight.id, true)];
                    if let Some(b) = &linear.bias {
                        ids.push((b.id, false));
                    }
                    for (id, is_weight) in ids {
                        let host = |g: &GradientsParams| -> Vec<f64> {
                            if is_weight {
                                values(g.get::<2>(id).expect("weight gradient").reshape([-1]))
                            } else {
                                values(g.get::<1>(id).expect("bias gradient"))
                            }
                        };
                        let (w, g) = (host(&want), host(&got));
                        assert_eq!(w.len(), g.len());
                        let scale = w.iter().fold(1.0f64, |m, x| m.max(x.abs()));
                        for (x, y) in w.iter().zip(&g) {
                            assert!((x - y).abs() < tolerance * scale, "{case}: {x} vs {y}");
                        }
                        compared += 1;
                    }
                }
                assert_eq!(compared, 16, "four MLPs x (2 weights + 2 biases)");
            }
        }
    }

    /// Central differences (f64, h = 1e-6) against autodiff for three
    /// entries of every parameter tensor of every corrective, both layouts.
    #[test]
    fn gradients_match_central_differences_f64() {
        let device = Device::flex().autodiff();
        for layout in [DecoderLayout::Paper, DecoderLayout::Reference] {
            let (decoder, theta, euler) = f64_problem(layout, 3, 2, &device);
            let loss = weighted_loss(&decoder, &theta, &euler);
            assert_eq!(loss.dtype(), DType::F64);
            let grads = loss.backward();

            let paths: Vec<(String, usize)> = float_paths(&decoder)
                .into_iter()
                .filter(|(path, _)| path != "identity_code")
                .collect();
            let plain = decoder.valid();
            let (theta_p, euler_p) = (
                theta.clone().without_autodiff(),
                euler.clone().without_autodiff(),
            );
            // Evaluate on the plain copy (same weights), nudging one entry.
            let checked = check_central_differences(
                &decoder,
                &grads,
                &plain,
                &paths,
                3,
                |m| values(weighted_loss(m, &theta_p, &euler_p))[0],
                1e-6,
                1e-6,
            );
            assert_eq!(checked, 3 * 16, "four MLPs x (2 weights + 2 biases)");
        }
    }

    /// A learned code ([`HandDecoder::with_identity_code`] with a tracked
    /// tensor): through [`HandDecoder::forward_with_tape`] its gradient
    /// matches f64 central differences of the plain forward, the outputs
    /// match the plain forward with that code, and the networks' parameter
    /// gradients are still collected.
    #[test]
    fn a_learned_code_gets_its_gradient_through_the_taped_forward() {
        let device = Device::flex().autodiff();
        let (decoder, theta, euler) = f64_problem(DecoderLayout::Paper, 5, 2, &device);
        let d = decoder.identity_code().dims()[0];
        let mut rng = SplitMix64::new(31);
        let start: Vec<f64> = (0..d).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let code = |c: &[f64], device: &Device| {
            Tensor::<1>::from_data(TensorData::new(c.to_vec(), [d]), (device, DType::F64))
        };
        let plain_device = device.clone().inner();
        let leaf = code(&start, &device).require_grad();
        let learned = decoder.with_identity_code(leaf.clone());
        let (out, tape) = learned.forward_with_tape(theta.clone(), euler.clone(), Kernels::Host);
        let plain_out = decoder
            .valid()
            .with_identity_code(code(&start, &plain_device))
            .forward(
                theta.clone().without_autodiff(),
                euler.clone().without_autodiff(),
            );
        for (a, b) in [
            (out.skeleton.clone(), plain_out.skeleton.clone()),
            (
                out.identity_vertex.clone(),
                plain_out.identity_vertex.clone(),
            ),
            (out.pose_vertex.clone(), plain_out.pose_vertex.clone()),
        ] {
            for (x, y) in values(a.unwrap()).iter().zip(values(b.unwrap())) {
                assert!((x - y).abs() < 1e-12, "outputs {x} vs {y}");
            }
        }
        let mut grads = nonlinear_loss(out).backward();
        let g = values(leaf.grad(&grads).expect("the code has a gradient"));
        let mut params = GradientsParams::from_module(&mut grads, &learned);
        tape.register_grads(&learned, &grads, &mut params);
        let fc1 = decoder.identity_vertex.as_ref().unwrap().fc1.weight.id;
        assert!(
            params.get::<2>(fc1).is_some(),
            "identity corrective weights"
        );
        let pose_fc1 = decoder.pose_vertex.as_ref().unwrap().fc1.weight.id;
        assert!(
            params.get::<2>(pose_fc1).is_some(),
            "pose corrective weights"
        );
        let plain = decoder.valid();
        let (theta_p, euler_p) = (theta.without_autodiff(), euler.without_autodiff());
        let h = 1e-6;
        for k in 0..d {
            let at = |delta: f64| {
                let mut c = start.clone();
                c[k] += delta;
                let m = plain.with_identity_code(code(&c, &plain_device));
                values(nonlinear_loss(m.forward(theta_p.clone(), euler_p.clone())))[0]
            };
            let fd = (at(h) - at(-h)) / (2.0 * h);
            assert!(
                (fd - g[k]).abs() < 1e-6 * fd.abs().max(1.0),
                "code[{k}]: finite differences {fd} vs autodiff {}",
                g[k]
            );
        }
    }

    /// The identity code is a buffer: no gradient, unchanged by an Adam
    /// step and by `unfreeze` / `train`, while the weights do move.
    #[test]
    fn identity_code_is_never_trained() {
        use burn::optim::{AdamConfig, GradientsParams};
        let device = Device::flex().autodiff();
        let decoder = config(DecoderLayout::Paper, CorrectiveSwitches::all())
            .init(&template(V, J), &device)
            .unfreeze()
            .train();
        assert!(!decoder.identity_code().is_require_grad());
        let before = values(decoder.identity_code());
        let fc1_before = values(decoder.skeleton.as_ref().unwrap().fc1.weight.val());
        let (theta, euler) = inputs(2, &device);
        let out = decoder.forward(theta, euler);
        let loss = out.skeleton.unwrap().sum()
            + out.identity_vertex.unwrap().sum()
            + out.skinning_weights.unwrap().powi_scalar(2).sum();
        let grads = loss.backward();
        assert!(decoder.identity_code().grad(&grads).is_none());
        let grads = GradientsParams::from_grads(grads, &decoder);
        let mut optim = AdamConfig::new().init();
        let decoder = optim.step(1e-2, decoder, grads);
        assert_eq!(values(decoder.identity_code()), before);
        assert_ne!(
            values(decoder.skeleton.as_ref().unwrap().fc1.weight.val()),
            fc1_before
        );
    }

    #[test]
    fn save_load_round_trip_restores_outputs_and_identity_code() {
        let device = Device::flex();
        let t = template(V, J);
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("decoder.bpk");
        for layout in [DecoderLayout::Paper, DecoderLayout::Reference] {
            let saved = config(layout, CorrectiveSwitches::all()).init(&t, &device);
            let (theta, euler) = inputs(2, &device);
            let expected = saved.forward(theta.clone(), euler.clone());
            let code = values(saved.identity_code());
            saved.clone().save_file(&file).unwrap();

            // A decoder of another subject (other seed, other random weights).
            let fresh = HandDecoderConfig::new(layout, V, 99)
                .with_num_joints(J)
                .with_correctives(CorrectiveSwitches::all())
                .init(&t, &device);
            assert_ne!(values(fresh.identity_code()), code);
            let loaded = fresh.load_file(&file);
            assert_eq!(values(loaded.identity_code()), code);
            let got = loaded.forward(theta, euler);
            let pairs = [
                (expected.skeleton, got.skeleton),
                (expected.identity_vertex, got.identity_vertex),
                (expected.pose_vertex, got.pose_vertex),
                (expected.skinning_weights, got.skinning_weights),
            ];
            for (e, g) in pairs {
                assert_eq!(values(e.unwrap()), values(g.unwrap()));
            }
            std::fs::remove_file(&file).unwrap();
        }
    }
}

//! Adam with the whole update of a parameter fused into one host pass, for
//! the CPU backends.
//!
//! Burn's `Adam` updates a parameter with about a dozen element-wise tensor
//! operations, each allocating a tensor the size of the parameter; the
//! decoder's two `256 x 3V` layers (19 M weights) made that a third of a
//! training step on the CPU. [`FusedAdam`] computes exactly the same update
//! (`m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
//! `p -= lr sqrt(1 - b2^t) / (1 - b1^t) m / (sqrt(v) + eps sqrt(1 - b2^t))`,
//! the formula and defaults of `burn::optim::AdamConfig`) in one parallel
//! loop over host memory. Its state is recorded under the same names as
//! Burn's Adam (`momentum.time`, `momentum.moment_1`, `momentum.moment_2`),
//! so checkpoints move freely between the two (e.g. CPU and wgpu runs).
//! Non-f32 parameters fall back to tensor operations.

use burn::optim::{
    LearningRate, ModuleOptimizer, Optimizer, RecordState, StateSink, StateSource, join_path,
};
use burn::tensor::{DType, Device, Tensor, TensorData};
use rayon::prelude::*;

/// Adam hyper-parameters (Burn's `AdamConfig` defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FusedAdam {
    /// First-moment decay.
    pub beta_1: f32,
    /// Second-moment decay.
    pub beta_2: f32,
    /// Denominator stabiliser.
    pub epsilon: f32,
}

impl Default for FusedAdam {
    fn default() -> Self {
        Self {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon: 1e-5,
        }
    }
}

impl FusedAdam {
    /// Wrapped for a whole module.
    pub fn init(self) -> ModuleOptimizer {
        ModuleOptimizer::from(self)
    }
}

/// Per-parameter state: step count and the two moments.
#[derive(Clone)]
pub struct FusedAdamState<const D: usize> {
    /// Updates so far.
    pub time: usize,
    /// First moment.
    pub moment_1: Tensor<D>,
    /// Second moment.
    pub moment_2: Tensor<D>,
}

impl<const D: usize> RecordState for FusedAdamState<D> {
    fn state_flatten(&self, prefix: &str, out: &mut StateSink) {
        let p = join_path(prefix, "momentum");
        out.push_scalar(&p, "time", burn_pack::Scalar::from(self.time));
        out.push_tensor(&p, "moment_1", self.moment_1.clone().into_data());
        out.push_tensor(&p, "moment_2", self.moment_2.clone().into_data());
    }

    fn state_unflatten(prefix: &str, src: &mut StateSource, device: &Device) -> Option<Self> {
        let p = join_path(prefix, "momentum");
        let time = usize::try_from(src.take_scalar(&p, "time")?).ok()?;
        let moment_1 = Tensor::from_data(src.take_tensor(&p, "moment_1")?, device);
        let moment_2 = Tensor::from_data(src.take_tensor(&p, "moment_2")?, device);
        Some(Self {
            time,
            moment_1,
            moment_2,
        })
    }
}

fn host_f32<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .try_into_vec::<f32>()
        .expect("an f32 tensor converts to f32")
}

/// The constants of one Adam update (`factor = sqrt(1 - b2^t) / (1 -
/// b1^t)`, `eps` already scaled by `sqrt(1 - b2^t)`).
#[derive(Clone, Copy)]
struct AdamCoefficients {
    b1: f32,
    b2: f32,
    lr: f32,
    factor: f32,
    eps: f32,
}

impl AdamCoefficients {
    /// One update of a run of parameters `p` with moments `m`, `v` and
    /// gradient `g` (all the same length), in the widest instruction set
    /// the CPU has. Every instruction set gives the same bits: the loop has
    /// only correctly rounded IEEE operations (no fused multiply-add), which
    /// the compiler vectorises without reordering. The moments of a first
    /// step are zeros, so `b1 * 0 + (1 - b1) g` is exactly `(1 - b1) g`.
    fn update(self, p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F (checked just above).
                #[allow(unsafe_code)]
                return unsafe { self.update_avx512(p, m, v, g) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2 (checked just above).
                #[allow(unsafe_code)]
                return unsafe { self.update_avx2(p, m, v, g) };
            }
        }
        self.update_portable(p, m, v, g);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn update_avx512(self, p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]) {
        self.update_portable(p, m, v, g);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn update_avx2(self, p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]) {
        self.update_portable(p, m, v, g);
    }

    #[inline(always)]
    fn update_portable(self, p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]) {
        let n = p.len();
        let (m, v, g) = (&mut m[..n], &mut v[..n], &g[..n]);
        let Self {
            b1,
            b2,
            lr,
            factor,
            eps,
        } = self;
        for i in 0..n {
            let gi = g[i];
            let mi = b1 * m[i] + (1.0 - b1) * gi;
            let vi = b2 * v[i] + (1.0 - b2) * (gi * gi);
            m[i] = mi;
            v[i] = vi;
            p[i] -= lr * (mi * factor / (vi.sqrt() + eps));
        }
    }
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = FusedAdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let time = state.as_ref().map_or(0, |s| s.time) + 1;
        let (b1, b2) = (self.beta_1, self.beta_2);
        let bc2 = (1.0 - b2.powi(time as i32)).sqrt();
        let factor = bc2 / (1.0 - b1.powi(time as i32));
        let eps = self.epsilon * bc2;
        let device = tensor.device();
        let shape = tensor.shape();
        if tensor.dtype() != DType::F32 {
            // The same update with tensor operations.
            let (m, v) = match state {
                Some(s) => (
                    s.moment_1.mul_scalar(b1) + grad.clone().mul_scalar(1.0 - b1),
                    s.moment_2.mul_scalar(b2) + grad.square().mul_scalar(1.0 - b2),
                ),
                None => (
                    grad.clone().mul_scalar(1.0 - b1),
                    grad.square().mul_scalar(1.0 - b2),
                ),
            };
            let update = m
                .clone()
                .mul_scalar(factor)
                .div(v.clone().sqrt().add_scalar(eps));
            let next = tensor - update.mul_scalar(lr);
            return (
                next,
                Some(FusedAdamState {
                    time,
                    moment_1: m,
                    moment_2: v,
                }),
            );
        }
        let mut p = host_f32(tensor);
        let g = host_f32(grad);
        let (mut m, mut v) = match state {
            Some(s) => (host_f32(s.moment_1), host_f32(s.moment_2)),
            None => (vec![0.0; p.len()], vec![0.0; p.len()]),
        };
        let coefficients = AdamCoefficients {
            b1,
            b2,
            lr: lr as f32,
            factor,
            eps,
        };
        const CHUNK: usize = 1 << 14;
        p.par_chunks_mut(CHUNK)
            .zip(m.par_chunks_mut(CHUNK))
            .zip(v.par_chunks_mut(CHUNK))
            .zip(g.par_chunks(CHUNK))
            .for_each(|(((p, m), v), g)| coefficients.update(p, m, v, g));
        // The gradient buffer goes back to the decoder's gradient kernel.
        dhm_model::nn::wide_linear::recycle(g);
        let make = |values: Vec<f32>| {
            Tensor::<D>::from_data(
                TensorData::new(values, shape.clone()),
                (&device, DType::F32),
            )
        };
        (
            make(p),
            Some(FusedAdamState {
                time,
                moment_1: make(m),
                moment_2: make(v),
            }),
        )
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        FusedAdamState {
            time: state.time,
            moment_1: state.moment_1.to_device(device),
            moment_2: state.moment_2.to_device(device),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Module;
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::{AdamConfig, GradientsParams};

    #[derive(Module, Debug)]
    struct Net {
        a: Linear,
        b: Linear,
    }

    fn net(device: &Device) -> Net {
        device.seed(3);
        Net {
            a: LinearConfig::new(5, 7).init(device),
            b: LinearConfig::new(7, 2).init(device),
        }
    }

    fn loss(n: &Net, x: &Tensor<2>) -> Tensor<1> {
        n.b.forward(n.a.forward(x.clone()).tanh())
            .powf_scalar(2.0)
            .sum()
    }

    fn params(n: &Net) -> Vec<f32> {
        [
            n.a.weight.val().into_data(),
            n.a.bias.as_ref().unwrap().val().into_data(),
            n.b.weight.val().into_data(),
        ]
        .into_iter()
        .flat_map(|d| d.try_into_vec::<f32>().unwrap())
        .collect()
    }

    fn run(
        mut n: Net,
        mut opt: ModuleOptimizer,
        steps: usize,
        x: &Tensor<2>,
    ) -> (Net, ModuleOptimizer) {
        for k in 0..steps {
            let grads = GradientsParams::from_grads(loss(&n, x).backward(), &n);
            n = opt.step(1e-2 / (1.0 + k as f64), n, grads);
        }
        (n, opt)
    }

    #[test]
    fn equals_burns_adam_and_shares_its_checkpoint_format() {
        let device = Device::flex().autodiff();
        let x = Tensor::<2>::from_data(
            TensorData::new(
                (0..15).map(|i| (i as f32 * 0.37).sin()).collect::<Vec<_>>(),
                [3, 5],
            ),
            &device,
        );
        let (fused, fused_opt) = run(net(&device), FusedAdam::default().init(), 6, &x);
        let (burn_net, _) = run(net(&device), AdamConfig::new().init(), 6, &x);
        let (a, b) = (params(&fused), params(&burn_net));
        assert!(a != params(&net(&device)), "the parameters moved");
        for (p, q) in a.iter().zip(&b) {
            assert!((p - q).abs() <= 1e-6 * (1.0 + q.abs()), "{p} vs {q}");
        }
        // The fused state loads into Burn's Adam and continues identically.
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path().to_path_buf();
        let path = dir.join("opt.bpk");
        fused_opt.save(&path).unwrap();
        let as_burn = AdamConfig::new().init().load(&path).unwrap();
        let (n1, _) = run(fused.clone(), fused_opt, 2, &x);
        let (n2, _) = run(fused, as_burn, 2, &x);
        for (p, q) in params(&n1).iter().zip(&params(&n2)) {
            assert!((p - q).abs() <= 1e-6 * (1.0 + q.abs()), "{p} vs {q}");
        }
    }

    /// The vectorised updates give the plain loop's bits, on every
    /// instruction set this CPU runs, from zero moments (a first step) and
    /// from moments of both signs, over lengths that leave vector tails.
    #[test]
    fn every_instruction_set_gives_the_same_update() {
        use dhm_skin::rng::SplitMix64;
        let c = AdamCoefficients {
            b1: 0.9,
            b2: 0.999,
            lr: 3e-3,
            factor: 0.316,
            eps: 3.2e-7,
        };
        let mut rng = SplitMix64::new(21);
        for n in [1, 7, 16, 37, 1000] {
            let mut random = |scale: f64| -> Vec<f32> {
                (0..n).map(|_| rng.uniform(-scale, scale) as f32).collect()
            };
            let (p, g, m) = (random(1.0), random(2.0), random(0.5));
            let v: Vec<f32> = random(1.0).iter().map(|x| x * x).collect();
            for (m, v) in [(vec![0.0; n], vec![0.0; n]), (m, v)] {
                type Update<'a> = &'a dyn Fn(&mut [f32], &mut [f32], &mut [f32]);
                let updated = |f: Update| {
                    let (mut p, mut m, mut v) = (p.clone(), m.clone(), v.clone());
                    f(&mut p, &mut m, &mut v);
                    (p, m, v)
                };
                let plain = updated(&|p, m, v| c.update_portable(p, m, v, &g));
                let mut runs = vec![updated(&|p, m, v| c.update(p, m, v, &g))];
                #[cfg(target_arch = "x86_64")]
                #[allow(unsafe_code)]
                {
                    if std::arch::is_x86_feature_detected!("avx2") {
                        // SAFETY: the CPU has AVX2 (checked just above).
                        runs.push(updated(&|p, m, v| unsafe { c.update_avx2(p, m, v, &g) }));
                    }
                    if std::arch::is_x86_feature_detected!("avx512f") {
                        // SAFETY: the CPU has AVX-512F (checked just above).
                        runs.push(updated(&|p, m, v| unsafe { c.update_avx512(p, m, v, &g) }));
                    }
                }
                for run in &runs {
                    let bits = |x: &[f32]| x.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&run.0), bits(&plain.0), "parameters, n = {n}");
                    assert_eq!(bits(&run.1), bits(&plain.1), "first moments, n = {n}");
                    assert_eq!(bits(&run.2), bits(&plain.2), "second moments, n = {n}");
                }
                assert_ne!(plain.0, p, "the parameters moved");
            }
        }
    }
}

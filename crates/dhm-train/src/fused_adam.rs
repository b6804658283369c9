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
        let first = time == 1;
        let lr = lr as f32;
        const CHUNK: usize = 1 << 14;
        p.par_chunks_mut(CHUNK)
            .zip(m.par_chunks_mut(CHUNK))
            .zip(v.par_chunks_mut(CHUNK))
            .zip(g.par_chunks(CHUNK))
            .for_each(|(((p, m), v), g)| {
                for i in 0..p.len() {
                    let gi = g[i];
                    // The first step starts the moments from the gradient
                    // alone, as Burn's Adam does.
                    let mi = if first {
                        (1.0 - b1) * gi
                    } else {
                        b1 * m[i] + (1.0 - b1) * gi
                    };
                    let vi = if first {
                        (1.0 - b2) * (gi * gi)
                    } else {
                        b2 * v[i] + (1.0 - b2) * (gi * gi)
                    };
                    m[i] = mi;
                    v[i] = vi;
                    p[i] -= lr * (mi * factor / (vi.sqrt() + eps));
                }
            });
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
}

//! Test helpers: a seeded generator, f64 tensors on the flex autodiff
//! device, and central-difference gradient checks.

use burn::tensor::{DType, Device, Tensor, TensorData};
use dhm_skin::rng::SplitMix64;

/// The workspace's seeded generator with the points and vectors the tests
/// draw.
pub(crate) struct Rng(SplitMix64);

impl Rng {
    pub(crate) fn new(seed: u64) -> Self {
        Self(SplitMix64::new(seed))
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in [lo, hi).
    pub(crate) fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0.uniform(lo, hi)
    }

    pub(crate) fn point(&mut self, lo: f64, hi: f64) -> [f64; 3] {
        [
            self.uniform(lo, hi),
            self.uniform(lo, hi),
            self.uniform(lo, hi),
        ]
    }

    pub(crate) fn vec(&mut self, n: usize, lo: f64, hi: f64) -> Vec<f64> {
        (0..n).map(|_| self.uniform(lo, hi)).collect()
    }
}

/// The flex CPU device with autodiff.
pub(crate) fn device() -> Device {
    Device::flex().autodiff()
}

/// An f64 tensor on the test device.
pub(crate) fn tensor<const D: usize>(values: &[f64], shape: [usize; D]) -> Tensor<D> {
    Tensor::from_data(
        TensorData::new(values.to_vec(), shape),
        (&device(), DType::F64),
    )
}

/// Host copy of a tensor as f64.
pub(crate) fn values<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data()
        .try_into_vec_as::<f64>()
        .expect("read tensor data")
}

/// The single value of a scalar-like tensor.
pub(crate) fn scalar(t: Tensor<1>) -> f64 {
    let v = values(t);
    assert_eq!(v.len(), 1, "expected a one-element tensor");
    v[0]
}

/// Compares the autodiff gradient of `f` at `x` with central differences of
/// step `step`; each entry must agree within `tol * (1 + |fd|)`.
pub(crate) fn check_gradient<const D: usize>(
    x: &[f64],
    shape: [usize; D],
    f: impl Fn(Tensor<D>) -> Tensor<1>,
    step: f64,
    tol: f64,
) {
    let input = tensor(x, shape).require_grad();
    let out = f(input.clone());
    let grads = out.backward();
    let analytic = input
        .grad(&grads)
        .map(values)
        .unwrap_or_else(|| vec![0.0; x.len()]);
    let mut worst = 0.0f64;
    for i in 0..x.len() {
        let mut plus = x.to_vec();
        plus[i] += step;
        let mut minus = x.to_vec();
        minus[i] -= step;
        let fd =
            (scalar(f(tensor(&plus, shape))) - scalar(f(tensor(&minus, shape)))) / (2.0 * step);
        let err = (analytic[i] - fd).abs() / (1.0 + fd.abs());
        worst = worst.max(err);
        assert!(
            err <= tol,
            "gradient entry {i}: autodiff {} vs finite difference {fd} (rel err {err:e} > {tol:e})",
            analytic[i]
        );
    }
    assert!(worst.is_finite());
}

//! Test helpers: a seeded generator, f64 tensors on the flex autodiff
//! device, and central-difference gradient checks.

use burn::tensor::{DType, Device, Tensor, TensorData};

/// Small deterministic generator (SplitMix64) so the tests need no crate.
pub(crate) struct Rng(u64);

impl Rng {
    pub(crate) fn new(seed: u64) -> Self {
        Self(seed)
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    pub(crate) fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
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

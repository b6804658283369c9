//! Small tensor helpers shared by the kinematics modules.

use burn::tensor::{Int, Tensor, TensorData};

/// A constant tensor on the same device and with the same float dtype as `like`.
pub(crate) fn constant_like<const D: usize, const L: usize>(
    values: Vec<f64>,
    shape: [usize; D],
    like: &Tensor<L>,
) -> Tensor<D> {
    let device = like.device();
    Tensor::from_data(TensorData::new(values, shape), (&device, like.dtype()))
}

/// An integer index tensor on the device of `like`.
pub(crate) fn indices_like<const L: usize>(values: &[usize], like: &Tensor<L>) -> Tensor<1, Int> {
    let device = like.device();
    let v: Vec<i64> = values.iter().map(|&i| i as i64).collect();
    Tensor::from_data(TensorData::new(v, [values.len()]), &device)
}

/// Asserts a tensor's shape, naming the tensor. `None` entries are free.
pub(crate) fn assert_shape<const D: usize>(
    name: &str,
    t: &Tensor<D>,
    expected: [Option<usize>; D],
) {
    let dims = t.dims();
    let ok = dims
        .iter()
        .zip(expected.iter())
        .all(|(d, e)| e.is_none_or(|e| *d == e));
    assert!(
        ok,
        "{name}: expected shape {expected:?} (None = any), got {dims:?}"
    );
}

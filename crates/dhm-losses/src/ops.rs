//! Small tensor helpers shared by the losses.

use burn::tensor::{Int, Tensor, TensorData};

/// Float tensor on `like`'s device with `like`'s dtype.
pub(crate) fn float_like<const D: usize, const E: usize>(
    values: Vec<f64>,
    shape: [usize; D],
    like: &Tensor<E>,
) -> Tensor<D> {
    Tensor::from_data(
        TensorData::new(values, shape),
        (&like.device(), like.dtype()),
    )
}

/// 1-D index tensor on `like`'s device.
pub(crate) fn index_like<const E: usize>(indices: Vec<i64>, like: &Tensor<E>) -> Tensor<1, Int> {
    let n = indices.len();
    Tensor::from_data(TensorData::new(indices, [n]), &like.device())
}

/// Euclidean norm over the last axis (`[..., 3] -> [...]` keeping rank via
/// `sum_dim`), with value 0 and gradient 0 where the vector is exactly zero
/// (plain `sqrt` would give a NaN gradient there).
pub(crate) fn safe_norm_last<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let squared = x.square().sum_dim(D - 1);
    let zero = squared.clone().equal_elem(0.0);
    squared
        .mask_fill(zero.clone(), 1.0)
        .sqrt()
        .mask_fill(zero, 0.0)
}

/// Host copy of a tensor as f64 (detached read-back).
///
/// # Panics
/// If the backend cannot read the tensor back (a device failure, not bad input).
pub(crate) fn host_f64<const D: usize>(x: &Tensor<D>) -> Vec<f64> {
    x.clone()
        .detach()
        .into_data()
        .try_into_vec_as::<f64>()
        .expect("dhm-losses: reading a tensor back to the host failed")
}

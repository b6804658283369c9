//! Backward in two stages across a graph cut, so that host kernels (the
//! sparse LBS of [`crate::host_lbs`]) can sit in the middle of a
//! differentiable pipeline without a custom autodiff op.
//!
//! Downstream computations (the losses) run on fresh leaves; [`StagedBackward::backward`]
//! first backpropagates the loss to those leaves only, then maps each
//! leaf's gradient `g` to its upstream inputs (identity for a plain cut,
//! the host vector-Jacobian product for host-skinned vertices) and
//! backpropagates the surrogate `sum_i <u_i, g_i>` through the upstream
//! graph (networks, FK) once. Because `d/du <u, g> = g` with `g` constant,
//! the parameter gradients equal those of a single backward through the
//! uncut graph.
//!
//! Rule: every upstream tensor a differentiable loss uses must go through
//! the cut. A loss term that reached the upstream graph directly would be
//! backpropagated in the first stage; Burn then rejects the second stage
//! (its steps were consumed) with a panic, so the mistake is loud, not a
//! silently missing gradient. Tensors used only as detached data (e.g. the
//! rest mesh for sphere radii) need no cut.

use burn::tensor::{Gradients, Tensor, TensorData};

use crate::host_lbs::{HostFloat, skin_vertices_host_vjp};
use crate::lbs::{HostBuffers, HostSkinningLink};
use crate::pose::PosedHand;

enum Link {
    /// `leaf = detach(upstream)`; the gradient passes unchanged.
    Identity {
        upstream: Tensor<3>,
        leaf: Tensor<3>,
    },
    /// Host-skinned vertices: the gradient goes through the LBS VJP.
    Skinning(HostSkinningLink),
}

/// A graph cut and its two-stage backward (see the [module docs](self)).
#[derive(Default)]
pub struct StagedBackward {
    links: Vec<Link>,
}

impl StagedBackward {
    /// An empty cut.
    pub fn new() -> Self {
        Self::default()
    }

    /// A fresh leaf with the value of `t` for downstream use; at
    /// [`StagedBackward::backward`] its gradient flows into `t`'s graph.
    /// A tensor outside any autodiff graph is returned unchanged.
    ///
    /// # Shapes
    /// - t: any `[A, B, C]`; returns the same shape
    pub fn cut(&mut self, t: Tensor<3>) -> Tensor<3> {
        if !t.is_tracked() {
            return t;
        }
        let leaf = t.clone().detach().require_grad();
        self.links.push(Link::Identity {
            upstream: t,
            leaf: leaf.clone(),
        });
        leaf
    }

    /// The posed vertices of `hand` for downstream use: its host-skinning
    /// leaf when it was skinned on the host on a graph, else a plain
    /// [`StagedBackward::cut`] of the tensor-skinned vertices.
    ///
    /// # Shapes
    /// - returns: `[B, V, 3]`
    pub fn cut_vertices(&mut self, hand: &PosedHand) -> Tensor<3> {
        match &hand.host_skinning {
            Some(link) => {
                self.links.push(Link::Skinning(link.clone()));
                link.leaf.clone()
            }
            None => self.cut(hand.vertices.clone()),
        }
    }

    /// Gradients of `loss` with respect to everything upstream of the cut
    /// (parameters included), as one backward through the uncut graph
    /// would give. Gradients of tensors that only the downstream graph uses
    /// are not returned.
    ///
    /// # Shapes
    /// - loss: `[1]`
    ///
    /// # Panics
    /// If `loss` is not on an autodiff graph, or reached the upstream graph
    /// without the cut (see the [module docs](self)).
    pub fn backward(self, loss: &Tensor<1>) -> Gradients {
        let downstream = loss.backward();
        let mut surrogate: Option<Tensor<1>> = None;
        let mut add = |term: Tensor<1>| {
            surrogate = Some(match surrogate.take() {
                Some(s) => s + term,
                None => term,
            });
        };
        for link in &self.links {
            match link {
                Link::Identity { upstream, leaf } => {
                    if let Some(g) = leaf.grad(&downstream) {
                        add((upstream.clone() * g.autodiff()).sum());
                    }
                }
                Link::Skinning(link) => {
                    let Some(g) = link.leaf.grad(&downstream) else {
                        continue;
                    };
                    let (skin_grad, rest_grad) = skinning_vjp(link, g);
                    add((link.skin.clone() * skin_grad).sum());
                    add((link.rest.clone() * rest_grad).sum());
                }
            }
        }
        match surrogate {
            Some(s) if s.is_tracked() => s.backward(),
            // Nothing upstream received a gradient: no parameter gets one.
            _ => downstream,
        }
    }
}

/// `dL/dA` and `dL/dx` of a host-skinning call for `dL/dy = g`, as tensors
/// on the upstream device.
fn skinning_vjp(link: &HostSkinningLink, g: Tensor<3>) -> (Tensor<3>, Tensor<3>) {
    let b = link.rest.dims()[0];
    let (device, dtype) = (link.rest.device(), link.rest.dtype());
    fn run<T: HostFloat + burn::tensor::Element>(
        link: &HostSkinningLink,
        skin: &[T],
        rest: &[T],
        g: Tensor<3>,
        b: usize,
    ) -> (TensorData, TensorData) {
        let g = g.try_into_vec_as::<T>().expect("vertex gradient to host");
        let grad = skin_vertices_host_vjp(&link.weights, skin, rest, &g, b);
        let skin_dims = link.skin.dims();
        let rest_dims = link.rest.dims();
        (
            TensorData::new(grad.skin, skin_dims),
            TensorData::new(grad.rest, rest_dims),
        )
    }
    let (skin_grad, rest_grad) = match &link.buffers {
        HostBuffers::F32 { skin, rest } => run::<f32>(link, skin, rest, g, b),
        HostBuffers::F64 { skin, rest } => run::<f64>(link, skin, rest, g, b),
    };
    (
        Tensor::from_data(skin_grad, (&device, dtype)),
        Tensor::from_data(rest_grad, (&device, dtype)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{DType, Device};

    fn input(device: &Device) -> Tensor<3> {
        let v: Vec<f64> = (0..12).map(|i| 0.5 * i as f64 - 2.0).collect();
        Tensor::<3>::from_data(TensorData::new(v, [2, 2, 3]), (device, DType::F64)).require_grad()
    }

    fn host(t: Tensor<3>) -> Vec<f64> {
        t.try_into_vec_as::<f64>().unwrap()
    }

    /// `L = sum(leaf^2) + sum(3 leaf)` behind a cut of `u = 2 x`: the
    /// gradient of `x` is `2 (2 u + 3)`, as without the cut.
    #[test]
    fn gradient_through_a_cut_equals_the_uncut_gradient() {
        let device = Device::flex().autodiff();
        let loss_of = |t: Tensor<3>| t.clone().square().sum() + t.mul_scalar(3.0).sum();
        let x = input(&device);
        let want = host(
            x.grad(&loss_of(x.clone().mul_scalar(2.0)).backward())
                .unwrap(),
        );
        let x = input(&device);
        let mut stage = StagedBackward::new();
        let leaf = stage.cut(x.clone().mul_scalar(2.0));
        let grads = stage.backward(&loss_of(leaf));
        let got = host(x.grad(&grads).unwrap());
        for ((w, g), xi) in want.iter().zip(&got).zip(host(x.clone())) {
            assert!((w - g).abs() < 1e-12, "{w} vs {g}");
            assert!((w - 2.0 * (4.0 * xi + 3.0)).abs() < 1e-12);
        }
    }

    /// A loss that also uses the upstream tensor directly (bypassing the
    /// cut) consumes the upstream graph in the first stage: the second
    /// stage is rejected loudly instead of dropping that gradient.
    #[test]
    #[should_panic(expected = "already been consumed")]
    fn a_loss_that_bypasses_the_cut_is_rejected() {
        let device = Device::flex().autodiff();
        let x = input(&device);
        let u = x.mul_scalar(2.0);
        let mut stage = StagedBackward::new();
        let leaf = stage.cut(u.clone());
        let _ = stage.backward(&(leaf.sum() + u.sum()));
    }
}

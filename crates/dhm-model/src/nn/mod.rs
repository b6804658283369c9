//! The DeepHandMesh networks: the pose encoder (image -> theta, on a
//! torchvision-layout ResNet that loads ImageNet weights) and the hand
//! decoder (the corrective MLPs driven by a fixed identity code).
//!
//! Both are plain Burn modules: build them from their configs with
//! `init(&device)`, save and restore them with `Module::save_file` /
//! `load_file`. What they feed (forward kinematics, skinning) is
//! `dhm-skin`; the losses and the training loop live elsewhere.

mod decoder;
mod encoder;
mod host_backbone;
mod host_conv;
mod pretrained;
mod resnet;
mod row_dots;
mod skeleton_form;
pub mod wide_linear;

pub use decoder::{
    CorrectiveSwitches, Correctives, DECODER_HIDDEN, DecoderLayout, HandDecoder, HandDecoderConfig,
    IdentityCorrectives, REFERENCE_SKELETON_HIDDEN, VertexCorrectiveTape, identity_code_from_seed,
};
pub use encoder::{ENCODER_HIDDEN, EncoderHead, PoseEncoder, PoseEncoderConfig, THETA_LIMIT};
pub use host_backbone::BackboneTape;
pub use pretrained::{NetworkError, PretrainedReport};
pub use resnet::{ResNet, ResNetConfig, ResNetDepth, ResidualBlock};
pub use skeleton_form::SkeletonCorrectiveForm;

/// Helpers of the gradient checks: f64 copies of modules, nudging one
/// parameter entry, looking gradients up by parameter path.
#[cfg(test)]
pub(crate) mod test_util {
    use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
    use burn::tensor::{DType, Gradients, Tensor, TensorData};

    /// A tensor's values as f64.
    pub(crate) fn values<const D: usize>(t: Tensor<D>) -> Vec<f64> {
        t.into_data().try_into_vec_as::<f64>().unwrap()
    }

    /// Casts every float parameter and buffer to f64, as fresh leaves that
    /// keep their gradient setting.
    pub(crate) struct ToF64;

    impl ModuleMapper for ToF64 {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            param.map(|t| {
                let (grad, device) = (t.is_require_grad(), t.device());
                Tensor::from_data(t.into_data().convert::<f64>(), (&device, DType::F64))
                    .set_require_grad(grad)
            })
        }
    }

    /// Tracks the dotted parameter path during a traversal.
    #[derive(Default)]
    struct PathStack(Vec<String>);

    impl PathStack {
        fn push(&mut self, name: &str) {
            self.0.push(name.to_string());
        }
        fn pop(&mut self) {
            self.0.pop();
        }
        fn current(&self) -> String {
            self.0.join(".")
        }
    }

    /// Adds `delta` to entry `index` of the parameter at `target`.
    struct Nudge {
        path: PathStack,
        target: String,
        index: usize,
        delta: f64,
    }

    impl ModuleMapper for Nudge {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name);
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            if self.path.current() != self.target {
                return param;
            }
            let (index, delta) = (self.index, self.delta);
            param.map(|t| {
                let (shape, device) = (t.shape(), t.device());
                let mut data = values(t);
                data[index] += delta;
                Tensor::from_data(TensorData::new(data, shape), (&device, DType::F64))
            })
        }
    }

    /// Every float parameter (and buffer) path with its element count.
    pub(crate) fn float_paths<M: Module>(module: &M) -> Vec<(String, usize)> {
        struct Paths(PathStack, Vec<(String, usize)>);
        impl ModuleVisitor for Paths {
            fn enter_module(&mut self, name: &str, _: &str) {
                self.0.push(name);
            }
            fn exit_module(&mut self, _: &str, _: &str) {
                self.0.pop();
            }
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let n = param.lazy_shape().num_elements();
                self.1.push((self.0.current(), n));
            }
        }
        let mut paths = Paths(PathStack::default(), Vec::new());
        module.visit(&mut paths);
        paths.1
    }

    /// The gradient of the parameter at `target`, if it has one.
    pub(crate) fn param_grad<M: Module>(
        module: &M,
        target: &str,
        grads: &Gradients,
    ) -> Option<Vec<f64>> {
        struct Grad<'a>(PathStack, &'a str, &'a Gradients, Option<Vec<f64>>);
        impl ModuleVisitor for Grad<'_> {
            fn enter_module(&mut self, name: &str, _: &str) {
                self.0.push(name);
            }
            fn exit_module(&mut self, _: &str, _: &str) {
                self.0.pop();
            }
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                if self.0.current() == self.1 {
                    self.3 = param.val().grad(self.2).map(values);
                }
            }
        }
        let mut visitor = Grad(PathStack::default(), target, grads, None);
        module.visit(&mut visitor);
        visitor.3
    }

    /// Central differences (step `h`) of `loss` w.r.t. `entries` entries
    /// of each parameter in `paths`, against the autodiff gradients `grads`
    /// of `module`; `|a - n| <= tol (1 + |n|)`. `loss` is evaluated on
    /// copies of `eval_module` (the same weights, possibly on a plain
    /// device) with one entry nudged. Returns the number checked.
    pub(crate) fn check_central_differences<M: Module>(
        module: &M,
        grads: &Gradients,
        eval_module: &M,
        paths: &[(String, usize)],
        entries: usize,
        loss: impl Fn(&M) -> f64,
        h: f64,
        tol: f64,
    ) -> usize {
        let mut checked = 0;
        for (path, n) in paths {
            let analytic =
                param_grad(module, path, grads).unwrap_or_else(|| panic!("{path}: no gradient"));
            for k in 0..entries {
                let index = (k * 7919 + 13) % n;
                let eval = |delta: f64| {
                    loss(&eval_module.clone().map(&mut Nudge {
                        path: PathStack::default(),
                        target: path.clone(),
                        index,
                        delta,
                    }))
                };
                let numeric = (eval(h) - eval(-h)) / (2.0 * h);
                let a = analytic[index];
                assert!(
                    (a - numeric).abs() <= tol * (1.0 + numeric.abs()),
                    "{path}[{index}]: autodiff {a}, central difference {numeric}"
                );
                checked += 1;
            }
        }
        checked
    }
}

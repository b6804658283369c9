//! Loading torchvision ImageNet weights into a [`ResNet`].
//!
//! A torchvision `state_dict` names its tensors like our modules
//! (`conv1.weight`, `layer2.0.downsample.1.running_var`, ...); only the
//! batch-norm affine parameters differ (`weight`/`bias` there,
//! `gamma`/`beta` in Burn), which burn-store's PyTorch adapter maps. The
//! classifier `fc.*` and the `num_batches_tracked` counters have no
//! counterpart and are skipped; any other difference is an error naming the
//! file and the tensor.

use std::path::{Path, PathBuf};

use burn::store::burn_pack::Tensor as PackTensor;
use burn::store::{
    ApplyError, FloatCastAdapter, ModuleAdapter, ModuleSnapshot, ModuleStore, PyTorchToBurnAdapter,
    PytorchStore, SafetensorsStore,
};

use super::resnet::ResNet;

/// What [`ResNet::load_torchvision`] did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PretrainedReport {
    /// Tensors loaded into the backbone (weights and running statistics).
    pub loaded: usize,
    /// Keys of the file that were deliberately not loaded (`fc.*`,
    /// `*.num_batches_tracked`), sorted.
    pub skipped: Vec<String>,
}

/// An error loading network weights. Every variant names the file; tensor
/// errors name the tensor by its key in the file.
#[derive(Debug, thiserror::Error)]
pub enum NetworkError {
    /// The file extension is not one we read.
    #[error(
        "{}: unsupported weight file (expected a .safetensors, .pth or .pt file)",
        path.display()
    )]
    UnsupportedFormat {
        /// The file.
        path: PathBuf,
    },
    /// The file could not be opened or parsed.
    #[error("{}: cannot read weights: {message}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A tensor has another shape than the network's parameter.
    #[error(
        "{}: tensor `{key}` has shape {found:?}, expected {expected:?}{}",
        path.display(),
        if *more > 0 { format!(" (and {more} more shape errors)") } else { String::new() }
    )]
    ShapeMismatch {
        /// The file.
        path: PathBuf,
        /// The tensor's key in the file.
        key: String,
        /// The parameter's shape.
        expected: Vec<usize>,
        /// The tensor's shape in the file.
        found: Vec<usize>,
        /// Further mismatching tensors not named here.
        more: usize,
    },
    /// A tensor could not be converted (not a float tensor, bad data).
    #[error("{}: tensor `{key}`: {message}", path.display())]
    BadTensor {
        /// The file.
        path: PathBuf,
        /// The tensor's key in the file.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// Parameters of the network that the file does not hold.
    #[error("{}: missing tensors {keys:?}", path.display())]
    MissingTensors {
        /// The file.
        path: PathBuf,
        /// Their torchvision keys, sorted.
        keys: Vec<String>,
    },
    /// Tensors of the file that the network has no parameter for (a file
    /// for another depth, say).
    #[error("{}: tensors not in this network {keys:?}", path.display())]
    UnexpectedTensors {
        /// The file.
        path: PathBuf,
        /// Their keys, sorted.
        keys: Vec<String>,
    },
}

/// The checkpoint formats we read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum WeightFormat {
    Safetensors,
    Pytorch,
}

impl WeightFormat {
    fn of(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "safetensors" => Some(Self::Safetensors),
            "pth" | "pt" => Some(Self::Pytorch),
            _ => None,
        }
    }
}

/// Whether a torchvision key has no counterpart in the backbone.
fn is_skipped_key(key: &str) -> bool {
    key.starts_with("fc.") || key.ends_with(".num_batches_tracked")
}

/// The torchvision key of a Burn parameter path (batch-norm `gamma`/`beta`
/// are `weight`/`bias` there; every other name is the same).
fn torchvision_key(burn_path: &str) -> String {
    if let Some(prefix) = burn_path.strip_suffix(".gamma") {
        format!("{prefix}.weight")
    } else if let Some(prefix) = burn_path.strip_suffix(".beta") {
        format!("{prefix}.bias")
    } else {
        burn_path.to_string()
    }
}

fn all_tensors<S: ModuleStore>(store: &mut S) -> Result<Vec<PackTensor>, String> {
    store
        .get_all_tensors()
        .map(|tensors| tensors.values().cloned().collect())
        .map_err(|e| e.to_string())
}

impl ResNet {
    /// Loads a torchvision `state_dict` (a `.pth` / `.pt` PyTorch checkpoint
    /// or a `.safetensors` file) into this backbone: every convolution and
    /// batch-norm tensor, running statistics included, cast to the
    /// backbone's float dtype. `fc.*` and `*.num_batches_tracked` are
    /// skipped.
    ///
    /// # Errors
    /// [`NetworkError`] for an unreadable file, a tensor with the wrong shape
    /// (its key, expected and found shape), backbone tensors missing from
    /// the file, or file tensors the backbone does not have.
    pub fn load_torchvision(
        mut self,
        path: &Path,
    ) -> Result<(Self, PretrainedReport), NetworkError> {
        let format = WeightFormat::of(path).ok_or_else(|| NetworkError::UnsupportedFormat {
            path: path.to_path_buf(),
        })?;
        let read_error = |message: String| NetworkError::Read {
            path: path.to_path_buf(),
            message,
        };
        if !path.is_file() {
            return Err(read_error("no such file".to_string()));
        }
        let tensors = match format {
            WeightFormat::Safetensors => all_tensors(&mut SafetensorsStore::from_file(path)),
            WeightFormat::Pytorch => all_tensors(&mut PytorchStore::from_file(path)),
        }
        .map_err(read_error)?;

        let (skipped, tensors): (Vec<PackTensor>, Vec<PackTensor>) =
            tensors.into_iter().partition(|t| is_skipped_key(&t.name));
        let mut skipped: Vec<String> = skipped.into_iter().map(|t| t.name).collect();
        skipped.sort();

        let adapter: Box<dyn ModuleAdapter> =
            Box::new(PyTorchToBurnAdapter.chain(FloatCastAdapter::to(self.float_dtype())));
        let result = self.apply(tensors, None, Some(adapter), false);

        let mut errors = result.errors;
        errors.sort_by_key(|e| error_path(e).to_string());
        if let Some(first) = errors.first() {
            let path = path.to_path_buf();
            return Err(match first {
                ApplyError::ShapeMismatch {
                    path: key,
                    expected,
                    found,
                } => NetworkError::ShapeMismatch {
                    path,
                    key: torchvision_key(key),
                    expected: expected.to_vec(),
                    found: found.to_vec(),
                    more: errors.len() - 1,
                },
                ApplyError::DTypeMismatch {
                    path: key,
                    expected,
                    found,
                } => NetworkError::BadTensor {
                    path,
                    key: torchvision_key(key),
                    message: format!("dtype {found:?}, expected {expected:?}"),
                },
                ApplyError::AdapterError { path: key, message }
                | ApplyError::LoadError { path: key, message } => NetworkError::BadTensor {
                    path,
                    key: torchvision_key(key),
                    message: message.clone(),
                },
            });
        }
        if !result.missing.is_empty() {
            let mut keys: Vec<String> = result
                .missing
                .iter()
                .map(|(key, _)| torchvision_key(key))
                .collect();
            keys.sort();
            return Err(NetworkError::MissingTensors {
                path: path.to_path_buf(),
                keys,
            });
        }
        if !result.unused.is_empty() {
            let mut keys = result.unused;
            keys.sort();
            return Err(NetworkError::UnexpectedTensors {
                path: path.to_path_buf(),
                keys,
            });
        }
        Ok((
            self,
            PretrainedReport {
                loaded: result.applied.len(),
                skipped,
            },
        ))
    }
}

fn error_path(error: &ApplyError) -> &str {
    match error {
        ApplyError::ShapeMismatch { path, .. }
        | ApplyError::DTypeMismatch { path, .. }
        | ApplyError::AdapterError { path, .. }
        | ApplyError::LoadError { path, .. } => path,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::resnet::{ResNetConfig, ResNetDepth};
    use burn::module::{Module, ModuleVisitor, Param};
    use burn::tensor::{Device, Tensor};
    use dhm_skin::rng::SplitMix64;
    use std::collections::BTreeMap;
    use std::io::Write;

    /// Tensor values of a fake checkpoint.
    #[derive(Clone, Debug)]
    enum Values {
        F32(Vec<f32>),
        I64(Vec<i64>),
    }

    type Checkpoint = BTreeMap<String, (Vec<usize>, Values)>;

    /// A torchvision ResNet-18 `state_dict` at `width`, written down from
    /// torchvision's layout (not from our module), with seeded values.
    fn torchvision_resnet18(width: usize, seed: u64) -> Checkpoint {
        let mut rng = SplitMix64::new(seed);
        let mut out = Checkpoint::new();
        let mut put = |key: String, shape: Vec<usize>| {
            let n = shape.iter().product();
            let values = if key.ends_with("num_batches_tracked") {
                Values::I64(vec![1234])
            } else if key.ends_with("running_var") {
                Values::F32((0..n).map(|_| rng.uniform(0.5, 2.0) as f32).collect())
            } else {
                Values::F32((0..n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect())
            };
            out.insert(key, (shape, values));
        };
        let bn = |put: &mut dyn FnMut(String, Vec<usize>), prefix: &str, c: usize| {
            for name in ["weight", "bias", "running_mean", "running_var"] {
                put(format!("{prefix}.{name}"), vec![c]);
            }
            put(format!("{prefix}.num_batches_tracked"), vec![]);
        };
        put("conv1.weight".into(), vec![width, 3, 7, 7]);
        bn(&mut put, "bn1", width);
        let mut in_c = width;
        for stage in 0..4 {
            let planes = width << stage;
            for block in 0..2 {
                let p = format!("layer{}.{block}", stage + 1);
                let block_in = if block == 0 { in_c } else { planes };
                put(format!("{p}.conv1.weight"), vec![planes, block_in, 3, 3]);
                bn(&mut put, &format!("{p}.bn1"), planes);
                put(format!("{p}.conv2.weight"), vec![planes, planes, 3, 3]);
                bn(&mut put, &format!("{p}.bn2"), planes);
                if block == 0 && stage > 0 {
                    put(
                        format!("{p}.downsample.0.weight"),
                        vec![planes, block_in, 1, 1],
                    );
                    bn(&mut put, &format!("{p}.downsample.1"), planes);
                }
            }
            in_c = planes;
        }
        put("fc.weight".into(), vec![1000, 8 * width]);
        put("fc.bias".into(), vec![1000]);
        out
    }

    fn write_safetensors(path: &Path, checkpoint: &Checkpoint) {
        let bytes: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = checkpoint
            .iter()
            .map(|(key, (shape, values))| match values {
                Values::F32(v) => (
                    key.clone(),
                    safetensors::Dtype::F32,
                    shape.clone(),
                    v.iter().flat_map(|x| x.to_le_bytes()).collect(),
                ),
                Values::I64(v) => (
                    key.clone(),
                    safetensors::Dtype::I64,
                    shape.clone(),
                    v.iter().flat_map(|x| x.to_le_bytes()).collect(),
                ),
            })
            .collect();
        let views = bytes.iter().map(|(key, dtype, shape, data)| {
            (
                key.clone(),
                safetensors::tensor::TensorView::new(*dtype, shape.clone(), data).unwrap(),
            )
        });
        safetensors::serialize_to_file(views, None, path).unwrap();
    }

    /// A minimal pickle (protocol 2) writer, enough for a `state_dict`.
    #[derive(Default)]
    struct Pickle(Vec<u8>);

    impl Pickle {
        fn op(&mut self, op: u8) {
            self.0.push(op);
        }
        fn global(&mut self, module: &str, name: &str) {
            self.op(b'c');
            self.0
                .extend_from_slice(format!("{module}\n{name}\n").as_bytes());
        }
        fn string(&mut self, s: &str) {
            self.op(b'X');
            self.0.extend_from_slice(&(s.len() as u32).to_le_bytes());
            self.0.extend_from_slice(s.as_bytes());
        }
        fn int(&mut self, i: usize) {
            self.op(b'J');
            self.0.extend_from_slice(&(i as i32).to_le_bytes());
        }
        fn int_tuple(&mut self, values: &[usize]) {
            self.op(b'(');
            for &v in values {
                self.int(v);
            }
            self.op(b't');
        }
        fn ordered_dict(&mut self) {
            self.global("collections", "OrderedDict");
            self.op(b')');
            self.op(b'R');
        }
    }

    /// Writes `checkpoint` as `torch.save` (1.6+) does: a zip holding
    /// `archive/data.pkl` (an OrderedDict of `_rebuild_tensor_v2` calls on
    /// persistent storages) and one `archive/data/<key>` entry per storage.
    fn write_torch_zip(path: &Path, checkpoint: &Checkpoint) {
        let mut pickle = Pickle::default();
        pickle.0.extend_from_slice(&[0x80, 2]);
        pickle.ordered_dict();
        pickle.op(b'(');
        let mut storages = Vec::new();
        for (index, (key, (shape, values))) in checkpoint.iter().enumerate() {
            let (storage_type, bytes): (&str, Vec<u8>) = match values {
                Values::F32(v) => (
                    "FloatStorage",
                    v.iter().flat_map(|x| x.to_le_bytes()).collect(),
                ),
                Values::I64(v) => (
                    "LongStorage",
                    v.iter().flat_map(|x| x.to_le_bytes()).collect(),
                ),
            };
            let numel: usize = shape.iter().product();
            let mut strides = vec![1usize; shape.len()];
            for d in (0..shape.len().saturating_sub(1)).rev() {
                strides[d] = strides[d + 1] * shape[d + 1];
            }
            pickle.string(key);
            pickle.global("torch._utils", "_rebuild_tensor_v2");
            pickle.op(b'(');
            pickle.op(b'(');
            pickle.string("storage");
            pickle.global("torch", storage_type);
            pickle.string(&index.to_string());
            pickle.string("cpu");
            pickle.int(numel);
            pickle.op(b't');
            pickle.op(b'Q');
            pickle.int(0);
            pickle.int_tuple(shape);
            pickle.int_tuple(&strides);
            pickle.op(0x89);
            pickle.ordered_dict();
            pickle.op(b't');
            pickle.op(b'R');
            storages.push((index, bytes));
        }
        pickle.op(b'u');
        pickle.op(b'.');

        let file = std::fs::File::create(path).unwrap();
        let mut zip = zip::ZipWriter::new(file);
        let options = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        let mut entry = |name: String, data: &[u8]| {
            zip.start_file(name, options).unwrap();
            zip.write_all(data).unwrap();
        };
        entry("archive/data.pkl".into(), &pickle.0);
        entry("archive/byteorder".into(), b"little");
        for (index, bytes) in &storages {
            entry(format!("archive/data/{index}"), bytes);
        }
        entry("archive/version".into(), b"3\n");
        zip.finish().unwrap();
    }

    /// Every float tensor of the module (parameters and running statistics)
    /// by Burn path.
    fn module_tensors(net: &ResNet) -> BTreeMap<String, (Vec<usize>, Vec<f32>)> {
        struct Collect(Vec<String>, BTreeMap<String, (Vec<usize>, Vec<f32>)>);
        impl ModuleVisitor for Collect {
            fn enter_module(&mut self, name: &str, _: &str) {
                self.0.push(name.to_string());
            }
            fn exit_module(&mut self, _: &str, _: &str) {
                self.0.pop();
            }
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let t = param.val();
                let shape = t.dims().to_vec();
                let values = t.into_data().try_into_vec::<f32>().unwrap();
                self.1.insert(self.0.join("."), (shape, values));
            }
        }
        let mut c = Collect(Vec::new(), BTreeMap::new());
        net.visit(&mut c);
        c.1
    }

    /// The Burn path of a torchvision key: batch norms (`bnK`,
    /// `downsample.1`) call their affine parameters `gamma` / `beta`.
    fn burn_path(torchvision_key: &str) -> String {
        let (module, name) = torchvision_key.rsplit_once('.').unwrap();
        let leaf = module.rsplit('.').next().unwrap();
        let is_bn = leaf.starts_with("bn") || module.ends_with("downsample.1");
        match (is_bn, name) {
            (true, "weight") => format!("{module}.gamma"),
            (true, "bias") => format!("{module}.beta"),
            _ => torchvision_key.to_string(),
        }
    }

    fn check_loaded(net: &ResNet, checkpoint: &Checkpoint, report: &PretrainedReport) {
        let tensors = module_tensors(net);
        let mut compared = 0;
        for (key, (shape, values)) in checkpoint {
            if is_skipped_key(key) {
                assert!(
                    report.skipped.contains(key),
                    "{key} should be reported skipped"
                );
                continue;
            }
            let Values::F32(expected) = values else {
                panic!("{key}: float expected")
            };
            let (got_shape, got) = tensors
                .get(&burn_path(key))
                .unwrap_or_else(|| panic!("{key}: no module tensor"));
            assert_eq!(got_shape, shape, "{key}");
            assert_eq!(got, expected, "{key}");
            compared += 1;
        }
        assert_eq!(
            compared,
            tensors.len(),
            "every module tensor comes from the file"
        );
        assert_eq!(report.loaded, tensors.len());
        // 2 fc tensors + one num_batches_tracked per batch norm (1 + 16 + 3).
        assert_eq!(report.skipped.len(), 2 + 20);
    }

    #[test]
    fn loads_a_torchvision_safetensors_file() {
        let device = Device::flex();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("resnet18.safetensors");
        let checkpoint = torchvision_resnet18(16, 1);
        write_safetensors(&path, &checkpoint);
        let net = ResNetConfig::new(ResNetDepth::R18)
            .with_base_width(16)
            .init(&device);
        let (net, report) = net.load_torchvision(&path).unwrap();
        check_loaded(&net, &checkpoint, &report);
        // The loaded running statistics are what a plain-device forward uses.
        let features = net.forward(Tensor::ones([1, 3, 32, 32], &device));
        assert_eq!(features.dims(), [1, 128]);
    }

    #[test]
    fn loads_a_pytorch_zip_checkpoint() {
        let device = Device::flex();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("resnet18.pth");
        let checkpoint = torchvision_resnet18(16, 2);
        write_torch_zip(&path, &checkpoint);
        let net = ResNetConfig::new(ResNetDepth::R18)
            .with_base_width(16)
            .init(&device);
        let (net, report) = net.load_torchvision(&path).unwrap();
        check_loaded(&net, &checkpoint, &report);
    }

    #[test]
    fn the_encoder_loads_into_its_backbone_and_keeps_its_head() {
        let device = Device::flex();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("resnet18.safetensors");
        let checkpoint = torchvision_resnet18(16, 3);
        write_safetensors(&path, &checkpoint);
        let encoder = crate::nn::PoseEncoderConfig::new(
            ResNetConfig::new(ResNetDepth::R18).with_base_width(16),
            crate::nn::EncoderHead::Paper,
        )
        .init(&device);
        let head = |e: &crate::nn::PoseEncoder| {
            let mut v = e
                .output
                .weight
                .val()
                .into_data()
                .try_into_vec::<f32>()
                .unwrap();
            v.extend(
                e.hidden[0]
                    .bias
                    .as_ref()
                    .unwrap()
                    .val()
                    .into_data()
                    .try_into_vec::<f32>()
                    .unwrap(),
            );
            v
        };
        let head_before = head(&encoder);
        let (encoder, report) = encoder.load_torchvision_backbone(&path).unwrap();
        check_loaded(encoder.backbone(), &checkpoint, &report);
        assert_eq!(head(&encoder), head_before);
    }

    fn load_err(checkpoint: &Checkpoint, name: &str) -> NetworkError {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(name);
        write_safetensors(&path, checkpoint);
        ResNetConfig::new(ResNetDepth::R18)
            .with_base_width(16)
            .init(&Device::flex())
            .load_torchvision(&path)
            .unwrap_err()
    }

    #[test]
    fn a_wrong_shape_names_the_key_and_both_shapes() {
        let mut checkpoint = torchvision_resnet18(16, 4);
        checkpoint.insert(
            "layer2.0.conv1.weight".into(),
            (vec![32, 8, 3, 3], Values::F32(vec![0.0; 32 * 8 * 9])),
        );
        let err = load_err(&checkpoint, "bad.safetensors");
        match &err {
            NetworkError::ShapeMismatch {
                key,
                expected,
                found,
                more,
                ..
            } => {
                assert_eq!(key, "layer2.0.conv1.weight");
                assert_eq!(expected, &[32, 16, 3, 3]);
                assert_eq!(found, &[32, 8, 3, 3]);
                assert_eq!(*more, 0);
            }
            other => panic!("expected a shape mismatch, got {other:?}"),
        }
        let message = err.to_string();
        assert!(message.contains("bad.safetensors") && message.contains("layer2.0.conv1.weight"));

        // A batch-norm weight is named by its torchvision key, not `gamma`.
        let mut checkpoint = torchvision_resnet18(16, 4);
        checkpoint.insert(
            "layer3.1.bn2.weight".into(),
            (vec![3], Values::F32(vec![1.0; 3])),
        );
        match load_err(&checkpoint, "bn.safetensors") {
            NetworkError::ShapeMismatch { key, found, .. } => {
                assert_eq!(key, "layer3.1.bn2.weight");
                assert_eq!(found, [3]);
            }
            other => panic!("expected a shape mismatch, got {other:?}"),
        }
    }

    #[test]
    fn missing_unexpected_and_unreadable_files_are_errors() {
        let mut checkpoint = torchvision_resnet18(16, 5);
        checkpoint.remove("layer4.1.bn2.running_var");
        checkpoint.remove("layer1.0.bn1.bias");
        match load_err(&checkpoint, "missing.safetensors") {
            NetworkError::MissingTensors { keys, path } => {
                assert_eq!(keys, ["layer1.0.bn1.bias", "layer4.1.bn2.running_var"]);
                assert!(path.ends_with("missing.safetensors"));
            }
            other => panic!("expected missing tensors, got {other:?}"),
        }

        // A ResNet-34 block in a ResNet-18 file.
        let mut checkpoint = torchvision_resnet18(16, 5);
        checkpoint.insert(
            "layer1.2.conv1.weight".into(),
            (vec![16, 16, 3, 3], Values::F32(vec![0.0; 16 * 16 * 9])),
        );
        match load_err(&checkpoint, "extra.safetensors") {
            NetworkError::UnexpectedTensors { keys, .. } => {
                assert_eq!(keys, ["layer1.2.conv1.weight"]);
            }
            other => panic!("expected unexpected tensors, got {other:?}"),
        }

        let net = || {
            ResNetConfig::new(ResNetDepth::R18)
                .with_base_width(16)
                .init(&Device::flex())
        };
        let dir = tempfile::tempdir().unwrap();
        let bin = dir.path().join("weights.bin");
        std::fs::write(&bin, b"x").unwrap();
        assert!(matches!(
            net().load_torchvision(&bin),
            Err(NetworkError::UnsupportedFormat { .. })
        ));
        let absent = dir.path().join("absent.pth");
        let err = net().load_torchvision(&absent).unwrap_err();
        assert!(matches!(err, NetworkError::Read { .. }));
        assert!(err.to_string().contains("absent.pth"));
        let garbage = dir.path().join("garbage.safetensors");
        std::fs::write(&garbage, b"not a safetensors file").unwrap();
        let err = net().load_torchvision(&garbage).unwrap_err();
        assert!(matches!(err, NetworkError::Read { .. }), "{err}");
        let garbage = dir.path().join("garbage.pth");
        std::fs::write(&garbage, b"not a checkpoint").unwrap();
        let err = net().load_torchvision(&garbage).unwrap_err();
        assert!(matches!(err, NetworkError::Read { .. }), "{err}");
    }

    #[test]
    fn torchvision_key_maps_batch_norm_affine_names() {
        assert_eq!(torchvision_key("bn1.gamma"), "bn1.weight");
        assert_eq!(
            torchvision_key("layer2.0.downsample.1.beta"),
            "layer2.0.downsample.1.bias"
        );
        assert_eq!(
            torchvision_key("layer2.0.conv1.weight"),
            "layer2.0.conv1.weight"
        );
        assert!(is_skipped_key("fc.weight") && is_skipped_key("bn1.num_batches_tracked"));
        assert!(!is_skipped_key("layer1.0.conv1.weight"));
    }
}

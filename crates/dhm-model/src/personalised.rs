//! A trained subject as a hand model in the reference format: the decoder's
//! identity correctives folded into the template's files.
//!
//! - `local_pose` / `global_pose`: the refined rest skeleton
//!   `L*_j = L_j + [0 | dS_j]`, `G*_c = G*_p L*_c`;
//! - `global_pose_inv`: the template's inverse bind matrices, unchanged. The
//!   reference LBS skins with the inverse bind of the *unrefined* skeleton
//!   (`docs/conventions.md`), so the refined skeleton also moves the skin;
//!   keeping that file is what makes the exported model pose exactly like
//!   the run's decoder (pose corrective off). Its product with the new
//!   `global_pose` is then a pure translation per joint (the joint's rest
//!   displacement), which [`BIND_OFFSET_FILE`] declares so that the
//!   validator accepts it;
//! - `hand.obj`: the rest mesh `M + dM_beta` (texture coordinates kept);
//! - `skinning_weight.txt`: `W + dW_beta` where that corrective was trained.

use std::path::Path;

use dhm_skin::RigData;
use dhm_skin::mat64::{Mat4, mul4};

use crate::atomic::write_atomic;
use crate::error::HandModelError;
use crate::files::{HandModelFiles, ValidationTolerance, write_hand_model_dir_with};
use crate::nn::HandDecoder;

/// `bind_offset.txt`: one line `inverse_bind_offset_mm X`, the largest
/// translation of `global_pose_inv · global_pose` in a personalised model
/// (written by [`write_personalised_hand_model`]). A directory without it is
/// validated strictly.
pub const BIND_OFFSET_FILE: &str = "bind_offset.txt";

/// Weights below this are dropped from an exported skinning-weight row
/// (the row is renormalised).
const WEIGHT_FLOOR: f64 = 1e-9;

/// A personalised hand model and what it declares.
#[derive(Debug, Clone, PartialEq)]
pub struct PersonalisedHandModel {
    /// The files, in the reference format.
    pub files: HandModelFiles,
    /// Largest rest displacement of a joint (mm): the translation of
    /// `global_pose_inv · global_pose`.
    pub bind_offset_mm: f64,
}

fn host_f64<const D: usize>(t: burn::tensor::Tensor<D>) -> Vec<f64> {
    t.try_into_vec_as::<f64>().expect("float tensor data")
}

/// Folds `decoder`'s identity correctives into `template` (the files the
/// decoder was trained with; `rig` is their [`RigData`]).
///
/// # Panics
/// If the decoder was built for another vertex or joint count.
pub fn personalised_hand_model(
    decoder: &HandDecoder,
    template: &HandModelFiles,
    rig: &RigData,
) -> PersonalisedHandModel {
    let (nv, nj) = (decoder.num_vertices(), decoder.num_joints());
    assert_eq!(template.vertices.len(), nv, "template: vertex count");
    assert_eq!(template.parents.len(), nj, "template: joint count");
    let identity = decoder.identity_correctives();
    let mut files = template.clone();
    // Skeleton: dS in its form, added to the local translations.
    if let Some(y) = identity.skeleton {
        let mut ds: Vec<[f64; 3]> = host_f64(y)
            .chunks_exact(3)
            .map(|p| [p[0], p[1], p[2]])
            .collect();
        decoder
            .skeleton_form()
            .apply_host(&mut ds, &rig.parents, &rig.local_translations());
        for (l, d) in files.local_pose.iter_mut().zip(&ds) {
            for i in 0..3 {
                l[i][3] += d[i];
            }
        }
        let order = dhm_skin::topological_order(&rig.parents);
        let mut global: Vec<Mat4> = files.global_pose.clone();
        for &j in &order {
            if let Some(p) = rig.parents[j] {
                global[j] = mul4(&global[p], &files.local_pose[j]);
            }
        }
        files.global_pose = global;
    }
    // Rest mesh.
    if let Some(m) = identity.identity_vertex {
        for (v, d) in files.vertices.iter_mut().zip(host_f64(m).chunks_exact(3)) {
            for i in 0..3 {
                v[i] += d[i];
            }
        }
    }
    // Skinning weights.
    if let Some(w) = identity.skinning_weights {
        let dense = host_f64(w);
        files.skinning_weights = dense
            .chunks_exact(nj)
            .map(|row| {
                let kept: Vec<(usize, f64)> = row
                    .iter()
                    .enumerate()
                    .filter(|(_, w)| **w > WEIGHT_FLOOR)
                    .map(|(j, &w)| (j, w))
                    .collect();
                let sum: f64 = kept.iter().map(|(_, w)| w).sum();
                kept.into_iter().map(|(j, w)| (j, w / sum)).collect()
            })
            .collect();
    }
    let bind_offset_mm = (0..nj)
        .map(|j| {
            let p = mul4(&files.global_pose_inv[j], &files.global_pose[j]);
            (p[0][3] * p[0][3] + p[1][3] * p[1][3] + p[2][3] * p[2][3]).sqrt()
        })
        .fold(0.0, f64::max);
    PersonalisedHandModel {
        files,
        bind_offset_mm,
    }
}

/// Writes a personalised model: the six reference files and
/// [`BIND_OFFSET_FILE`], each atomically. The model is validated first
/// (with its bind offset).
pub fn write_personalised_hand_model(
    dir: &Path,
    model: &PersonalisedHandModel,
) -> Result<(), HandModelError> {
    let tolerance = tolerance_for_offset(Some(model.bind_offset_mm));
    model.files.validate_with(&tolerance)?;
    std::fs::create_dir_all(dir).map_err(|source| HandModelError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    // The declaration first: the six files are then never on disk without it.
    let path = dir.join(BIND_OFFSET_FILE);
    let text = format!("inverse_bind_offset_mm {}\n", model.bind_offset_mm);
    write_atomic(&path, text.as_bytes()).map_err(|source| HandModelError::Io { path, source })?;
    write_hand_model_dir_with(dir, &model.files, &tolerance)
}

/// The default tolerance, widened to a declared bind offset.
pub fn tolerance_for_offset(offset_mm: Option<f64>) -> ValidationTolerance {
    let mut t = ValidationTolerance::default();
    if let Some(mm) = offset_mm {
        t.inverse_translation_mm = t.inverse_translation_mm.max(mm * (1.0 + 1e-9) + 1e-6);
    }
    t
}

/// Reads `DIR/bind_offset.txt` if present: `Ok(None)` when absent, an error
/// naming the file and line when malformed.
pub fn read_bind_offset(dir: &Path) -> Result<Option<f64>, HandModelError> {
    let path = dir.join(BIND_OFFSET_FILE);
    if !path.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(|source| HandModelError::Io {
        path: path.clone(),
        source,
    })?;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut tokens = line.split_whitespace();
        let parse_err = |message: String| HandModelError::Parse {
            path: path.clone(),
            line: i + 1,
            message,
        };
        if tokens.next() != Some("inverse_bind_offset_mm") {
            return Err(parse_err(
                "expected `inverse_bind_offset_mm <mm>`".to_string(),
            ));
        }
        let value: f64 = tokens
            .next()
            .ok_or_else(|| parse_err("inverse_bind_offset_mm: missing value".to_string()))?
            .parse()
            .map_err(|e| parse_err(format!("inverse_bind_offset_mm: {e}")))?;
        if !(value.is_finite() && value >= 0.0) {
            return Err(parse_err(format!(
                "inverse_bind_offset_mm must be finite and >= 0, got {value}"
            )));
        }
        return Ok(Some(value));
    }
    Err(HandModelError::Parse {
        path,
        line: 1,
        message: "empty: expected `inverse_bind_offset_mm <mm>`".to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::files::read_hand_model_dir_with;
    use crate::nn::{CorrectiveSwitches, DecoderLayout, HandDecoderConfig, SkeletonCorrectiveForm};
    use crate::{HandModel, bundled_low_res_hand_model_dir};
    use burn::tensor::Device;
    use dhm_skin::euler_from_theta_f64;
    use dhm_skin::reference::{RootF64, pose_hand_f64};

    fn decoder(template: &HandModel, form: SkeletonCorrectiveForm, weights: bool) -> HandDecoder {
        let device = Device::flex();
        device.seed(11);
        let nv = template.num_vertices();
        let w: Vec<f32> = template
            .rig_data()
            .skinning_weights
            .iter()
            .map(|&w| w as f32)
            .collect();
        HandDecoderConfig::new(DecoderLayout::Paper, nv, 5)
            .with_correctives(CorrectiveSwitches {
                skinning_weight: weights,
                ..CorrectiveSwitches::paper()
            })
            // Large enough that every corrective moves the hand by mm.
            .with_init_std(0.35)
            .with_skeleton_form(Some(form))
            .init(&w, &device)
    }

    /// The run's decoder (pose corrective off) through the f64 oracle.
    fn run_side(d: &HandDecoder, rig: &RigData, euler: &[[f64; 3]]) -> Vec<[f64; 3]> {
        let id = d.identity_correctives();
        let mut ds: Vec<[f64; 3]> = host_f64(id.skeleton.unwrap())
            .chunks_exact(3)
            .map(|p| [p[0], p[1], p[2]])
            .collect();
        d.skeleton_form()
            .apply_host(&mut ds, &rig.parents, &rig.local_translations());
        let dm: Vec<[f64; 3]> = host_f64(id.identity_vertex.unwrap())
            .chunks_exact(3)
            .map(|p| [p[0], p[1], p[2]])
            .collect();
        let mut rig = rig.clone();
        if let Some(w) = id.skinning_weights {
            rig.skinning_weights = host_f64(w);
        }
        pose_hand_f64(&rig, euler, &ds, Some(&dm), &RootF64::Identity).vertices
    }

    #[test]
    fn the_exported_model_poses_like_the_decoder_without_pose_corrective() {
        let template = HandModel::load(&bundled_low_res_hand_model_dir()).unwrap();
        let scratch = tempfile::tempdir().unwrap();
        let tmp = scratch.path().to_path_buf();
        for (form, weights) in [
            (SkeletonCorrectiveForm::Free, false),
            (SkeletonCorrectiveForm::BoneLength, true),
        ] {
            let d = decoder(&template, form, weights);
            let exported = personalised_hand_model(&d, template.files(), template.rig_data());
            assert!(
                exported.bind_offset_mm > 0.1,
                "the skeleton moved: {}",
                exported.bind_offset_mm
            );
            // Written, read back through the validator, and loaded.
            let _ = std::fs::remove_dir_all(&tmp);
            std::fs::create_dir_all(&tmp).unwrap();
            write_personalised_hand_model(&tmp, &exported).unwrap();
            assert_eq!(
                read_bind_offset(&tmp).unwrap(),
                Some(exported.bind_offset_mm)
            );
            // Without the declared offset the strict validator refuses it.
            assert!(read_hand_model_dir_with(&tmp, &ValidationTolerance::default()).is_err());
            let loaded = HandModel::load(&tmp).unwrap();
            let mut worst: f64 = 0.0;
            let mut moved: f64 = 0.0;
            for k in 0..5 {
                let theta: Vec<f64> = (0..dhm_skin::NUM_DOF)
                    .map(|i| (0.37 * (i as f64 + 1.0) * (k as f64 + 1.0)).sin() * 0.8)
                    .collect();
                let euler = euler_from_theta_f64(&theta);
                let want = run_side(&d, template.rig_data(), &euler);
                let zero = vec![[0.0; 3]; dhm_skin::NUM_JOINTS];
                let got = pose_hand_f64(loaded.rig_data(), &euler, &zero, None, &RootF64::Identity)
                    .vertices;
                let plain =
                    pose_hand_f64(template.rig_data(), &euler, &zero, None, &RootF64::Identity)
                        .vertices;
                for ((a, b), c) in got.iter().zip(&want).zip(&plain) {
                    let e = (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt();
                    let m = (0..3).map(|i| (c[i] - b[i]).powi(2)).sum::<f64>().sqrt();
                    worst = worst.max(e);
                    moved = moved.max(m);
                }
            }
            assert!(worst <= 1e-3, "{form:?}: exported model off by {worst} mm");
            assert!(
                moved > 1.0,
                "{form:?}: the correctives must matter ({moved} mm)"
            );
        }
    }

    #[test]
    fn the_pose_corrective_round_trips_and_matches_the_decoder() {
        let template = HandModel::load(&bundled_low_res_hand_model_dir()).unwrap();
        let d = decoder(&template, SkeletonCorrectiveForm::Free, false);
        let w = PoseCorrectiveWeights::of(&d).unwrap();
        let scratch = tempfile::tempdir().unwrap();
        let tmp = scratch.path().to_path_buf();
        let path = tmp.join(POSE_CORRECTIVE_FILE);
        w.write(&path).unwrap();
        let back = PoseCorrectiveWeights::read(&path).unwrap();
        assert_eq!(back, w);
        let theta: Vec<f64> = (0..dhm_skin::NUM_DOF)
            .map(|i| 0.1 * i as f64 - 1.0)
            .collect();
        let device = Device::flex();
        let t = burn::tensor::Tensor::<2>::from_data(
            burn::tensor::TensorData::new(
                theta.iter().map(|&x| x as f32).collect::<Vec<_>>(),
                [1, 28],
            ),
            &device,
        );
        let e = dhm_skin::euler_from_theta(t.clone());
        let want = host_f64(d.forward(t, e).pose_vertex.unwrap());
        let got: Vec<f64> = back.offsets(&theta).into_iter().flatten().collect();
        let worst = want
            .iter()
            .zip(&got)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let size = want.iter().map(|a| a.abs()).fold(0.0, f64::max);
        assert!(size > 0.1, "{size}");
        assert!(worst <= 1e-4 * size.max(1.0), "{worst}");
        // A truncated file is an error naming it.
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 8]).unwrap();
        let err = PoseCorrectiveWeights::read(&path).unwrap_err().to_string();
        assert!(
            err.contains(POSE_CORRECTIVE_FILE) && err.contains("fc2.bias"),
            "{err}"
        );
    }

    #[test]
    fn a_malformed_bind_offset_names_its_file_and_line() {
        let scratch = tempfile::tempdir().unwrap();
        let tmp = scratch.path().to_path_buf();
        for (text, line, needle) in [
            (
                "# c\ninverse_bind_offset_mm x\n",
                2,
                "inverse_bind_offset_mm",
            ),
            ("offset 3\n", 1, "expected"),
            ("inverse_bind_offset_mm -1\n", 1, ">= 0"),
            ("", 1, "empty"),
        ] {
            std::fs::write(tmp.join(BIND_OFFSET_FILE), text).unwrap();
            let e = read_bind_offset(&tmp).unwrap_err().to_string();
            assert!(e.contains(&format!("{BIND_OFFSET_FILE}:{line}")), "{e}");
            assert!(e.contains(needle), "{e}");
        }
    }
}

/// `pose_corrective.safetensors` beside an exported hand model: the pose
/// corrective `dM_theta = relu(x W1 + b1) W2 + b2` of the run (f32
/// tensors `fc1.weight` `[d_in, H]`, `fc1.bias` `[H]`, `fc2.weight`
/// `[H, 3V]`, `fc2.bias` `[3V]`; metadata `input` = `theta` (the paper's
/// 28 pose parameters) or `euler` (the reference code's 66 Euler angles)).
pub const POSE_CORRECTIVE_FILE: &str = "pose_corrective.safetensors";

/// What the pose corrective reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseCorrectiveInput {
    /// The 28 pose parameters (paper layout).
    Theta,
    /// The `[22][3]` Euler angles, flattened (reference layout).
    Euler,
}

/// A pose corrective on the host, for a hand model outside its run.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseCorrectiveWeights {
    /// Its input.
    pub input: PoseCorrectiveInput,
    /// `[d_in, H]` row-major.
    pub w1: Vec<f32>,
    /// `[H]`.
    pub b1: Vec<f32>,
    /// `[H, 3V]` row-major.
    pub w2: Vec<f32>,
    /// `[3V]`.
    pub b2: Vec<f32>,
}

impl PoseCorrectiveWeights {
    /// The pose corrective of `decoder`, `None` without one.
    pub fn of(decoder: &HandDecoder) -> Option<Self> {
        let mlp = decoder.pose_vertex.as_ref()?;
        let f32s = |t: burn::tensor::Tensor<2>| t.try_into_vec_as::<f32>().expect("float tensor");
        let f32s1 = |t: burn::tensor::Tensor<1>| t.try_into_vec_as::<f32>().expect("float tensor");
        let bias = |l: &burn::nn::Linear, n: usize| {
            l.bias
                .as_ref()
                .map_or_else(|| vec![0.0; n], |b| f32s1(b.val()))
        };
        let [_, h] = mlp.fc1.weight.dims();
        let [_, n] = mlp.fc2.weight.dims();
        Some(Self {
            input: match decoder.layout() {
                crate::nn::DecoderLayout::Paper => PoseCorrectiveInput::Theta,
                crate::nn::DecoderLayout::Reference => PoseCorrectiveInput::Euler,
            },
            w1: f32s(mlp.fc1.weight.val()),
            b1: bias(&mlp.fc1, h),
            w2: f32s(mlp.fc2.weight.val()),
            b2: bias(&mlp.fc2, n),
        })
    }

    /// Hidden width `H`.
    pub fn hidden(&self) -> usize {
        self.b1.len()
    }

    /// Input length `d_in`.
    pub fn input_len(&self) -> usize {
        self.w1.len() / self.hidden().max(1)
    }

    /// Vertices `V`.
    pub fn num_vertices(&self) -> usize {
        self.b2.len() / 3
    }

    /// `dM_theta` for one input (f64 accumulation).
    ///
    /// # Shapes
    /// - x: `[d_in]`; returns `[V][3]` (mm)
    ///
    /// # Panics
    /// If `x` has another length than the weights' input.
    pub fn offsets(&self, x: &[f64]) -> Vec<[f64; 3]> {
        let (d, h) = (self.input_len(), self.hidden());
        assert_eq!(x.len(), d, "pose corrective input: expected {d} values");
        let hidden: Vec<f64> = (0..h)
            .map(|k| {
                let s: f64 = (0..d).map(|i| x[i] * f64::from(self.w1[i * h + k])).sum();
                (s + f64::from(self.b1[k])).max(0.0)
            })
            .collect();
        let n = self.b2.len();
        let mut out: Vec<f64> = self.b2.iter().map(|&b| f64::from(b)).collect();
        for (k, &a) in hidden.iter().enumerate() {
            if a == 0.0 {
                continue;
            }
            let row = &self.w2[k * n..(k + 1) * n];
            for (o, &w) in out.iter_mut().zip(row) {
                *o += a * f64::from(w);
            }
        }
        out.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
    }

    /// Writes the safetensors file atomically.
    pub fn write(&self, path: &Path) -> Result<(), HandModelError> {
        let (d, h, n) = (self.input_len(), self.hidden(), self.b2.len());
        let tensors: [(&str, Vec<usize>, &[f32]); 4] = [
            ("fc1.weight", vec![d, h], &self.w1),
            ("fc1.bias", vec![h], &self.b1),
            ("fc2.weight", vec![h, n], &self.w2),
            ("fc2.bias", vec![n], &self.b2),
        ];
        let mut header = serde_json::Map::new();
        let mut meta = serde_json::Map::new();
        meta.insert(
            "input".into(),
            match self.input {
                PoseCorrectiveInput::Theta => "theta",
                PoseCorrectiveInput::Euler => "euler",
            }
            .into(),
        );
        header.insert("__metadata__".into(), serde_json::Value::Object(meta));
        let mut offset = 0usize;
        for (name, shape, data) in &tensors {
            let end = offset + 4 * data.len();
            header.insert(
                (*name).into(),
                serde_json::json!({"dtype": "F32", "shape": shape, "data_offsets": [offset, end]}),
            );
            offset = end;
        }
        let mut json =
            serde_json::to_vec(&serde_json::Value::Object(header)).expect("a JSON map serialises");
        while json.len() % 8 != 0 {
            json.push(b' ');
        }
        let mut bytes = Vec::with_capacity(8 + json.len() + offset);
        bytes.extend_from_slice(&(json.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&json);
        for (_, _, data) in &tensors {
            for v in *data {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        write_atomic(path, &bytes).map_err(|source| HandModelError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Reads a file written by [`PoseCorrectiveWeights::write`]; errors name
    /// the file and the field.
    pub fn read(path: &Path) -> Result<Self, HandModelError> {
        let invalid = |message: String| HandModelError::Invalid {
            path: path.to_path_buf(),
            line: None,
            message,
        };
        let bytes = std::fs::read(path).map_err(|source| HandModelError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        if bytes.len() < 8 {
            return Err(invalid("shorter than the 8-byte header length".into()));
        }
        let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
        let body = bytes
            .get(8..8usize.saturating_add(n))
            .ok_or_else(|| invalid(format!("header length {n} exceeds the file")))?;
        let header: serde_json::Value =
            serde_json::from_slice(body).map_err(|e| invalid(format!("header: {e}")))?;
        let data = &bytes[8 + n..];
        let input = match header
            .pointer("/__metadata__/input")
            .and_then(serde_json::Value::as_str)
        {
            Some("theta") => PoseCorrectiveInput::Theta,
            Some("euler") => PoseCorrectiveInput::Euler,
            other => {
                return Err(invalid(format!(
                    "__metadata__.input must be `theta` or `euler`, got {other:?}"
                )));
            }
        };
        let tensor = |name: &str, rank: usize| -> Result<(Vec<usize>, Vec<f32>), HandModelError> {
            let t = header
                .get(name)
                .ok_or_else(|| invalid(format!("no tensor `{name}`")))?;
            if t.get("dtype").and_then(serde_json::Value::as_str) != Some("F32") {
                return Err(invalid(format!("{name}.dtype must be F32")));
            }
            let usizes = |key: &str| -> Vec<usize> {
                t.get(key)
                    .and_then(serde_json::Value::as_array)
                    .map(|a| {
                        a.iter()
                            .filter_map(|v| v.as_u64().map(|x| x as usize))
                            .collect()
                    })
                    .unwrap_or_default()
            };
            let shape = usizes("shape");
            if shape.len() != rank {
                return Err(invalid(format!("{name}.shape must have {rank} entries")));
            }
            let off = usizes("data_offsets");
            let count: usize = shape.iter().product();
            let ok = off.len() == 2 && off[1] >= off[0] && off[1] - off[0] == 4 * count;
            let raw = data
                .get(off.first().copied().unwrap_or(0)..off.get(1).copied().unwrap_or(0))
                .filter(|_| ok)
                .ok_or_else(|| {
                    invalid(format!(
                        "{name}.data_offsets do not match its shape and the file"
                    ))
                })?;
            let values: Vec<f32> = raw
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect();
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(invalid(format!("{name}[{i}] is not finite")));
            }
            Ok((shape, values))
        };
        let (s1, w1) = tensor("fc1.weight", 2)?;
        let (sb1, b1) = tensor("fc1.bias", 1)?;
        let (s2, w2) = tensor("fc2.weight", 2)?;
        let (sb2, b2) = tensor("fc2.bias", 1)?;
        if sb1[0] != s1[1] || s2[0] != s1[1] || sb2[0] != s2[1] || s2[1] % 3 != 0 {
            return Err(invalid(format!(
                "inconsistent shapes: fc1.weight {s1:?}, fc1.bias {sb1:?}, fc2.weight {s2:?}, fc2.bias {sb2:?}"
            )));
        }
        let expected_in = match input {
            PoseCorrectiveInput::Theta => dhm_skin::NUM_DOF,
            PoseCorrectiveInput::Euler => 3 * dhm_skin::NUM_JOINTS,
        };
        if s1[0] != expected_in {
            return Err(invalid(format!(
                "fc1.weight takes {} inputs, but input `{:?}` has {expected_in}",
                s1[0], input
            )));
        }
        Ok(Self {
            input,
            w1,
            b1,
            w2,
            b2,
        })
    }
}

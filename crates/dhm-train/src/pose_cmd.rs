//! `dhm pose`: pose any hand model from a JSON file and write joints,
//! vertices and loss values (and optionally an OBJ).

use std::path::Path;

use anyhow::{Context, Result, bail};
use burn::tensor::{DType, Device, Tensor, TensorData};
use dhm_losses::{DeepHandMeshLoss, LossConfig, PoseTarget};
use dhm_model::{HandModel, write_obj_mm};
use dhm_skin::{
    ALIGNMENT_JOINTS, Kernels, NUM_DOF, NUM_JOINTS, PoseInput, PosedHand, RootMode,
    euler_from_theta, pose_hand,
};
use serde::{Deserialize, Serialize};

/// The input of `dhm pose` (mm, radians, joint order = skeleton ids).
#[derive(Debug, Clone, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct PoseRequest {
    /// The 28-DOF pose vector (radians). Exactly one of `theta`, `euler`.
    pub theta: Option<Vec<f64>>,
    /// Euler angles `[22][3]` (x, y, z radians, `R = Rz Ry Rx`).
    pub euler: Option<Vec<[f64; 3]>>,
    /// Skeleton corrective `[22][3]` mm, added to the local joint translations.
    pub skeleton_corrective: Option<Vec<[f64; 3]>>,
    /// Per-vertex offsets `[V][3]` mm, added to the template before skinning.
    pub vertex_offset: Option<Vec<[f64; 3]>>,
    /// World joints `[22][3]` mm; when given the root comes from the Kabsch
    /// alignment of the refined rest joints 8, 12, 16, 20, 21 onto them.
    pub target_joints: Option<Vec<[f64; 3]>>,
    /// Validity of each target joint `[22]` (default all valid).
    pub joint_valid: Option<Vec<f64>>,
}

/// The output of `dhm pose`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PoseResponse {
    /// Posed joints `[22][3]` mm.
    pub joints: Vec<[f64; 3]>,
    /// Posed vertices `[V][3]` mm.
    pub vertices: Vec<[f64; 3]>,
    /// Loss values of this pose (see the losses of `dhm-losses`).
    pub losses: serde_json::Map<String, serde_json::Value>,
}

fn check_rows<const N: usize>(
    file: &Path,
    field: &str,
    rows: &[[f64; N]],
    expected: usize,
) -> Result<()> {
    if rows.len() != expected {
        bail!(
            "{}: field `{field}` has {} rows, expected {expected}",
            file.display(),
            rows.len()
        );
    }
    if let Some((i, _)) = rows
        .iter()
        .enumerate()
        .find(|(_, r)| r.iter().any(|v| !v.is_finite()))
    {
        bail!("{}: field `{field}` row {i} is not finite", file.display());
    }
    if let Some((i, _)) = rows
        .iter()
        .enumerate()
        .find(|(_, r)| r.iter().any(|v| v.abs() > MAX_COORDINATE_MM))
    {
        bail!(
            "{}: field `{field}` row {i} is beyond {MAX_COORDINATE_MM:e} mm",
            file.display()
        );
    }
    Ok(())
}

/// The largest magnitude a position or offset of a request may have (mm):
/// 1 km, far beyond any capture, and far enough below `f64::MAX` that
/// posing cannot overflow.
pub const MAX_COORDINATE_MM: f64 = 1e6;

impl PoseRequest {
    /// Parses and checks a request file against a model with `num_vertices`.
    pub fn read(path: &Path, num_vertices: usize) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let req: PoseRequest = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}:{}:{}: {e}", path.display(), e.line(), e.column()))?;
        match (&req.theta, &req.euler) {
            (Some(t), None) => {
                if t.len() != NUM_DOF {
                    bail!(
                        "{}: field `theta` has {} values, expected {NUM_DOF}",
                        path.display(),
                        t.len()
                    );
                }
                if let Some(i) = t.iter().position(|v| !v.is_finite()) {
                    bail!("{}: field `theta` entry {i} is not finite", path.display());
                }
            }
            (None, Some(e)) => check_rows(path, "euler", e, NUM_JOINTS)?,
            _ => bail!(
                "{}: give exactly one of the fields `theta` or `euler`",
                path.display()
            ),
        }
        if let Some(s) = &req.skeleton_corrective {
            check_rows(path, "skeleton_corrective", s, NUM_JOINTS)?;
        }
        if let Some(o) = &req.vertex_offset {
            check_rows(path, "vertex_offset", o, num_vertices)?;
        }
        if let Some(t) = &req.target_joints {
            check_rows(path, "target_joints", t, NUM_JOINTS)?;
        }
        if let Some(v) = &req.joint_valid {
            if req.target_joints.is_none() {
                bail!(
                    "{}: field `joint_valid` needs `target_joints`",
                    path.display()
                );
            }
            if v.len() != NUM_JOINTS || v.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
                bail!(
                    "{}: field `joint_valid` must hold {NUM_JOINTS} non-negative numbers",
                    path.display()
                );
            }
        }
        if let Some(t) = &req.target_joints {
            let valid = req.joint_valid.clone().unwrap_or(vec![1.0; NUM_JOINTS]);
            let points: Vec<[f64; 3]> = ALIGNMENT_JOINTS.iter().map(|&j| t[j]).collect();
            let weights: Vec<f64> = ALIGNMENT_JOINTS.iter().map(|&j| valid[j]).collect();
            if let Some(why) = dhm_skin::alignment_degeneracy(&points, &weights) {
                bail!(
                    "{}: fields `target_joints` / `joint_valid`: the root cannot be aligned \
                     onto the alignment joints {ALIGNMENT_JOINTS:?}: {why}",
                    path.display()
                );
            }
        }
        Ok(req)
    }
}

fn rows_tensor(rows: &[[f64; 3]], device: &Device, dtype: DType) -> Tensor<3> {
    let flat: Vec<f64> = rows.iter().flatten().copied().collect();
    Tensor::from_data(TensorData::new(flat, [1, rows.len(), 3]), (device, dtype))
}

fn to_rows(t: Tensor<3>) -> Vec<[f64; 3]> {
    let v: Vec<f64> = t.try_into_vec_as::<f64>().expect("read back");
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

/// Poses `model` as `req` asks, on `device` in `dtype`.
pub fn pose_request(
    model: &HandModel,
    req: &PoseRequest,
    device: &Device,
    dtype: DType,
) -> PosedHand {
    let rig = model.rig(device, dtype);
    let euler = match (&req.theta, &req.euler) {
        (Some(theta), _) => euler_from_theta(Tensor::from_data(
            TensorData::new(theta.clone(), [1, NUM_DOF]),
            (device, dtype),
        )),
        (None, Some(e)) => rows_tensor(e, device, dtype),
        (None, None) => unreachable!("checked by PoseRequest::read"),
    };
    let root = match &req.target_joints {
        Some(t) => RootMode::Aligned {
            target_joints: rows_tensor(t, device, dtype),
            joint_weights: req.joint_valid.as_ref().map(|v| {
                Tensor::from_data(TensorData::new(v.clone(), [1, NUM_JOINTS]), (device, dtype))
            }),
        },
        None => RootMode::Identity,
    };
    pose_hand(
        &rig,
        PoseInput {
            euler,
            skeleton_corrective: req
                .skeleton_corrective
                .as_ref()
                .map(|s| rows_tensor(s, device, dtype)),
            vertex_offset: req
                .vertex_offset
                .as_ref()
                .map(|o| rows_tensor(o, device, dtype)),
            skinning_weights: None,
            root,
            skinning: Kernels::Tensor,
        },
    )
}

/// The non-image losses of a posed hand with the reference definitions:
/// `penetration_rigid`, `penetration_nonrigid`, `penetration` (= rigid + 5
/// nonrigid), `laplacian` (mean squared uniform Laplacian of the posed mesh)
/// and, when `target_joints` are given, `pose` (masked L1, mean over 22 x 3).
pub fn pose_losses(
    model: &HandModel,
    req: &PoseRequest,
    posed: &PosedHand,
    device: &Device,
    dtype: DType,
) -> Result<serde_json::Map<String, serde_json::Value>> {
    let loss = DeepHandMeshLoss::new(
        model.parents(),
        model.segmentation(),
        model.faces(),
        &LossConfig::default(),
    )?;
    let rig = model.rig(device, dtype);
    let target = req.target_joints.as_ref().map(|t| PoseTarget {
        joints: rows_tensor(t, device, dtype),
        valid: Tensor::from_data(
            TensorData::new(
                req.joint_valid
                    .clone()
                    .unwrap_or_else(|| vec![1.0; NUM_JOINTS]),
                [1, NUM_JOINTS],
            ),
            (device, dtype),
        ),
    });
    let v = loss.non_image_terms(
        &posed.joints,
        &posed.vertices,
        &posed.rest_joints(),
        &posed.rest_pose_vertices(&rig),
        target.as_ref(),
    );
    let mut map = serde_json::Map::new();
    map.insert("penetration_rigid".into(), v.penetration_rigid.into());
    map.insert(
        "penetration_nonrigid".into(),
        v.penetration_non_rigid.into(),
    );
    map.insert("penetration".into(), v.penetration.into());
    map.insert("laplacian".into(), v.laplacian.into());
    if let Some(p) = v.pose {
        map.insert("pose".into(), p.into());
    }
    Ok(map)
}

/// When the hand-model directory holds an exported pose corrective
/// ([`dhm_model::POSE_CORRECTIVE_FILE`]), adds its `dM_theta`
/// for the request's pose to the request's vertex offsets.
fn add_pose_corrective(
    dir: &Path,
    model: &HandModel,
    req: &mut PoseRequest,
    input: &Path,
) -> Result<()> {
    use dhm_model::{POSE_CORRECTIVE_FILE, PoseCorrectiveInput, PoseCorrectiveWeights};
    let path = dir.join(POSE_CORRECTIVE_FILE);
    if !path.is_file() {
        return Ok(());
    }
    let weights = PoseCorrectiveWeights::read(&path)?;
    anyhow::ensure!(
        weights.num_vertices() == model.num_vertices(),
        "{}: the pose corrective has {} vertices, the hand model {}",
        path.display(),
        weights.num_vertices(),
        model.num_vertices()
    );
    let x: Vec<f64> = match (weights.input, &req.theta, &req.euler) {
        (PoseCorrectiveInput::Theta, Some(theta), _) => theta.clone(),
        (PoseCorrectiveInput::Theta, None, _) => bail!(
            "{}: the hand model's pose corrective ({}) reads the 28 pose parameters: give `theta`, not `euler`",
            input.display(),
            path.display()
        ),
        (PoseCorrectiveInput::Euler, Some(theta), _) => dhm_skin::euler_from_theta_f64(theta)
            .into_iter()
            .flatten()
            .collect(),
        (PoseCorrectiveInput::Euler, None, Some(e)) => e.iter().flatten().copied().collect(),
        (PoseCorrectiveInput::Euler, None, None) => unreachable!("checked by PoseRequest::read"),
    };
    let offsets = weights.offsets(&x);
    req.vertex_offset = Some(match req.vertex_offset.take() {
        Some(given) => given
            .iter()
            .zip(&offsets)
            .map(|(a, b)| [a[0] + b[0], a[1] + b[1], a[2] + b[2]])
            .collect(),
        None => offsets,
    });
    Ok(())
}

/// The whole command: read, pose, write `output` (and `obj`), atomically.
/// A hand model exported with its pose corrective applies it.
pub fn run_pose(
    hand_model: &Path,
    input: &Path,
    output: &Path,
    obj: Option<&Path>,
    device: &Device,
    dtype: DType,
) -> Result<()> {
    let model = HandModel::load(hand_model)?;
    let mut req = PoseRequest::read(input, model.num_vertices())?;
    add_pose_corrective(hand_model, &model, &mut req, input)?;
    let posed = pose_request(&model, &req, device, dtype);
    let joints = to_rows(posed.joints.clone());
    let vertices = to_rows(posed.vertices.clone());
    if let Some(what) = [("joints", &joints), ("vertices", &vertices)]
        .into_iter()
        .find(|(_, rows)| rows.iter().flatten().any(|v| !v.is_finite()))
        .map(|(what, _)| what)
    {
        bail!(
            "{}: the posed {what} are not finite in {dtype:?} (values too large for it?)",
            input.display()
        );
    }
    let losses = pose_losses(&model, &req, &posed, device, dtype)?;
    let response = PoseResponse {
        joints,
        vertices,
        losses,
    };
    if let Some(obj) = obj {
        write_obj_mm(obj, &response.vertices, model.faces())?;
    }
    let json = serde_json::to_vec_pretty(&response)?;
    dhm_model::atomic::write_atomic(output, &json)
        .with_context(|| format!("{}: cannot write", output.display()))?;
    Ok(())
}

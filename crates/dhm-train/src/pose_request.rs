//! The pose request file that `dhm pose` and `dhm render` read (mm,
//! radians, joint order = skeleton ids): its strict reader, whose errors name
//! the file and the field, and the posing of a hand model as it asks.

use std::path::Path;

use anyhow::{Context, Result, bail};
use burn::tensor::{DType, Device, Tensor, TensorData};
use dhm_model::HandModel;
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

pub(crate) fn rows_tensor(rows: &[[f64; 3]], device: &Device, dtype: DType) -> Tensor<3> {
    let flat: Vec<f64> = rows.iter().flatten().copied().collect();
    Tensor::from_data(TensorData::new(flat, [1, rows.len(), 3]), (device, dtype))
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

//! `dhm pose`: pose any hand model from a JSON file and write joints,
//! vertices and loss values (and optionally an OBJ).

use std::path::Path;

use anyhow::{Context, Result, bail};
use burn::tensor::{DType, Device, Tensor, TensorData};
use dhm_losses::{DeepHandMeshLoss, LossConfig, PoseTarget};
use dhm_model::{HandModel, write_obj_mm};
use dhm_skin::{NUM_JOINTS, PosedHand};
use serde::{Deserialize, Serialize};

use crate::pose_request::{PoseRequest, pose_request, rows_tensor};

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

fn to_rows(t: Tensor<3>) -> Vec<[f64; 3]> {
    let v: Vec<f64> = t.try_into_vec_as::<f64>().expect("read back");
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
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

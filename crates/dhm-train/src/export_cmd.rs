//! `dhm export --run RUN --out DIR`: the trained subject as a hand model in
//! the reference format ([`dhm_model::personalised`]): refined rest
//! skeleton, rest mesh with the identity corrective, skinning weights with
//! `dW_beta` where trained. `dhm pose --hand-model DIR` then reproduces the
//! run's decoder with the pose corrective off.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use dhm_model::{HandModel, personalised_hand_model, write_obj_mm, write_personalised_hand_model};
use dhm_model::{POSE_CORRECTIVE_FILE, PoseCorrectiveWeights};
use serde::Serialize;

use crate::backend::BackendKind;
use crate::checkpoint::{latest_checkpoint, load_model};
use crate::run_config::RunConfig;
use crate::run_setup::template_weights;

/// What `dhm export` wrote.
#[derive(Clone, Debug, Serialize)]
pub struct ExportSummary {
    /// The checkpoint exported.
    pub checkpoint: PathBuf,
    /// The hand-model directory.
    pub out: PathBuf,
    /// Largest rest displacement of a joint (mm).
    pub bind_offset_mm: f64,
    /// Largest vertex offset of the rest mesh from the template (mm).
    pub max_vertex_offset_mm: f64,
    /// The rest mesh as OBJ (mm), when asked for.
    pub obj: Option<PathBuf>,
    /// The rest mesh as binary glTF (metres, the format's unit), when asked
    /// for.
    pub glb: Option<PathBuf>,
    /// The pose corrective's weights, when asked for.
    pub pose_corrective: Option<PathBuf>,
}

/// Exports `run`'s newest checkpoint into `out`; `obj` also writes the rest
/// mesh as a Wavefront OBJ in millimetres, `glb` as binary glTF (metres),
/// `with_pose_corrective` the pose
/// corrective's weights (which `dhm pose --hand-model DIR` then applies).
pub fn run_export(
    run: &Path,
    out: &Path,
    obj: bool,
    glb: bool,
    with_pose_corrective: bool,
    backend: BackendKind,
) -> Result<ExportSummary> {
    let config_path = run.join("config.json");
    anyhow::ensure!(
        config_path.is_file(),
        "{}: not a run directory (no config.json)",
        run.display()
    );
    let config = RunConfig::read(&config_path)?;
    let hand_model_dir = config.hand_model_path();
    let template = HandModel::load(&hand_model_dir).with_context(|| {
        format!(
            "{}: hand_model_dir {}",
            config_path.display(),
            hand_model_dir.display()
        )
    })?;
    config
        .check_hand_model(&hand_model_dir, template.num_vertices())
        .map_err(|e| anyhow::anyhow!("{}: {e}", config_path.display()))?;
    let checkpoint = latest_checkpoint(run)?
        .with_context(|| format!("{}: no checkpoint (train first)", run.display()))?;
    let device = backend.device()?;
    let model = config.network.init(&template_weights(&template), &device);
    let model = load_model(&checkpoint, model)?;
    let exported = personalised_hand_model(&model.decoder, template.files(), template.rig_data());
    std::fs::create_dir_all(out).with_context(|| format!("{}", out.display()))?;
    write_personalised_hand_model(out, &exported)?;
    let max_vertex_offset_mm = exported
        .files
        .vertices
        .iter()
        .zip(&template.files().vertices)
        .map(|(a, b)| (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt())
        .fold(0.0, f64::max);
    let obj = if obj {
        let path = out.join("rest_mesh.obj");
        write_obj_mm(&path, &exported.files.vertices, &exported.files.faces)?;
        Some(path)
    } else {
        None
    };
    let glb = if glb {
        let path = out.join("rest_mesh.glb");
        dhm_model::glb::write_glb_mm(&path, &exported.files.vertices, &exported.files.faces)?;
        Some(path)
    } else {
        None
    };
    let pose_corrective = if with_pose_corrective {
        let weights = PoseCorrectiveWeights::of(&model.decoder).with_context(|| {
            format!(
                "{}: the run has no pose corrective to export",
                run.display()
            )
        })?;
        let path = out.join(POSE_CORRECTIVE_FILE);
        weights.write(&path)?;
        Some(path)
    } else {
        // A stale file from an earlier export would be applied by `dhm pose`.
        let stale = out.join(POSE_CORRECTIVE_FILE);
        if stale.is_file() {
            std::fs::remove_file(&stale).with_context(|| format!("{}", stale.display()))?;
        }
        None
    };
    Ok(ExportSummary {
        glb,
        pose_corrective,
        checkpoint,
        out: out.to_path_buf(),
        bind_offset_mm: exported.bind_offset_mm,
        max_vertex_offset_mm,
        obj,
    })
}

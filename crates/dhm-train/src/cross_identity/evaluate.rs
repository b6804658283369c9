//! Ground-truth-pose errors of a cross-identity run's subjects: for each
//! subject, the decoder driven by the studio's exact pose of every test
//! frame (root Kabsch-aligned onto the exact joints, as `dhm eval`'s
//! `full_gt_pose` row) with (a) no correctives (the template), (b) the mean
//! of the run's codes, (c) the subject's own code. Written to
//! `RUN/identity_report.{json,md}`.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use dhm_model::atomic::write_atomic;
use dhm_model::nn::CorrectiveSwitches;
use serde::{Deserialize, Serialize};

use super::{IdentityCodes, code_tensor};
use crate::backend::BackendKind;
use crate::eval_cmd::{EvalSplit, evaluate_gt_pose};
use crate::loaded_run::LoadedRun;

/// `RUN/identity_report.json` (and `.md`).
pub const IDENTITY_REPORT: &str = "identity_report";

/// The template row's name.
pub const TEMPLATE_ROW: &str = "template";
/// The row of the mean of the run's codes.
pub const MEAN_CODE_ROW: &str = "mean_code";
/// The row of the subject's own code.
pub const OWN_CODE_ROW: &str = "own_code";

/// One subject under one model, on the ground-truth pose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IdentityRow {
    /// Subject.
    pub subject: u32,
    /// [`TEMPLATE_ROW`], [`MEAN_CODE_ROW`] or [`OWN_CODE_ROW`].
    pub model: String,
    /// Joint error (mm).
    pub p_err_mm: Option<f64>,
    /// Output-to-scan surface error (mm).
    pub m_err_mm: Option<f64>,
    /// Per-vertex error against the exact meshes (mm).
    pub v_err_mm: Option<f64>,
    /// Frames measured.
    pub frames: usize,
}

/// `RUN/identity_report.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IdentityReport {
    /// The frames measured: the subjects' test frames.
    pub split: String,
    /// Every subject's rows.
    pub rows: Vec<IdentityRow>,
}

impl IdentityReport {
    /// The row of `subject` under `model`.
    pub fn row(&self, subject: u32, model: &str) -> Option<&IdentityRow> {
        self.rows
            .iter()
            .find(|r| r.subject == subject && r.model == model)
    }

    /// A Markdown table of the rows.
    pub fn markdown(&self) -> String {
        let mm = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
        let mut s = format!(
            "Ground-truth pose of the {} frames (mm).\n\n| subject | model | P_err | M_err | V_err | frames |\n|---|---|---|---|---|---|\n",
            self.split
        );
        for r in &self.rows {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} |",
                r.subject,
                r.model,
                mm(r.p_err_mm),
                mm(r.m_err_mm),
                mm(r.v_err_mm),
                r.frames
            );
        }
        s
    }
}

/// Evaluates every subject of `codes` with the decoder of the run `run`
/// on the capture at `data` (the [`MEAN_CODE_ROW`] at `mean`: the training
/// codes' mean, where a fit starts), writes the report into `run` and
/// returns it; `None` when no subject has ground truth (not a studio
/// capture).
pub fn evaluate_identities(
    run: &Path,
    data: &Path,
    codes: &IdentityCodes,
    mean: &[f64],
    backend: BackendKind,
) -> Result<Option<IdentityReport>> {
    let split = EvalSplit::Test;
    let mut rows = Vec::new();
    let mut loaded = LoadedRun::load(run, backend, Some(data.to_path_buf()), None)?;
    let decoder = loaded.model.decoder.clone();
    let device = loaded.device.clone();
    for (&subject, code) in codes.subjects.iter().zip(&codes.codes) {
        loaded.set_subject(subject)?;
        let models = [
            (
                TEMPLATE_ROW,
                decoder
                    .clone()
                    .without_correctives(CorrectiveSwitches::all()),
            ),
            (
                MEAN_CODE_ROW,
                decoder.with_identity_code(code_tensor(mean, &device)),
            ),
            (
                OWN_CODE_ROW,
                decoder.with_identity_code(code_tensor(code, &device)),
            ),
        ];
        for (name, d) in models {
            loaded.set_decoder(d);
            let Some(acc) = evaluate_gt_pose(&loaded, split)? else {
                continue;
            };
            let m = acc.metrics();
            rows.push(IdentityRow {
                subject,
                model: name.to_string(),
                p_err_mm: m.p_err_mm,
                m_err_mm: m.m_err_mm,
                v_err_mm: m.v_err_mm,
                frames: m.frames,
            });
        }
    }
    if rows.is_empty() {
        return Ok(None);
    }
    let report = IdentityReport {
        split: split.name().to_string(),
        rows,
    };
    write_atomic(
        &run.join(format!("{IDENTITY_REPORT}.json")),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    write_atomic(
        &run.join(format!("{IDENTITY_REPORT}.md")),
        report.markdown().as_bytes(),
    )?;
    Ok(Some(report))
}

//! The evaluation report of `dhm eval`: typed metrics per model, JSON for
//! tools and Markdown for people, both written atomically.
//!
//! Metric definitions are those of [`dhm_losses::metrics`]: `P_err` is the
//! mean over all valid joints of all samples, `M_err` the mean over all
//! output vertices of all samples of the distance to the scan surface, its
//! reverse the mean over scan vertices of the distance to the output
//! surface, `V_err` the mean per-vertex distance where ground-truth meshes of
//! the template topology exist (synthetic data). All in millimetres.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use dhm_losses::metrics::ErrorAccumulator;
use serde::{Deserialize, Serialize};

/// Model key of the full DeepHandMesh model in [`EvalReport::models`].
pub const FULL_MODEL: &str = "full";
/// Model key of the comparison baseline (e.g. without the correctives).
pub const BASELINE_MODEL: &str = "baseline";
/// Palm vertices this close to a fingertip joint (mm) count for
/// [`ModelMetrics::contact_v_err_mm`].
pub const CONTACT_RADIUS_MM: f64 = 20.0;
/// Model name of the ground-truth meshes' own row (self-penetration and
/// smoothness only).
pub const GROUND_TRUTH_MODEL: &str = "ground_truth";
/// Row name of the pose-coverage reference: every test frame's nearest
/// training pose, rigidly aligned ([`crate::pose_coverage`]); P_err only.
pub const NEAREST_TRAINING_POSE_MODEL: &str = "nearest_training_pose";
/// Row name of the full model trained end to end (the paper's procedure)
/// beside a staged one: `RUN/end_to_end`.
pub const FULL_END_TO_END_MODEL: &str = "full_end_to_end";
/// Model key of the trained full model with every corrective removed at
/// test time (`dhm eval --without all-correctives`).
pub const FULL_WITHOUT_CORRECTIVES_MODEL: &str = "full_without_correctives";
/// The frame the metrics are measured in, by default.
pub const DEFAULT_FRAME: &str = "kabsch-aligned world frame (train mode)";
/// File name of the JSON report inside the output directory.
pub const REPORT_JSON: &str = "report.json";
/// File name of the Markdown report inside the output directory.
pub const REPORT_MD: &str = "report.md";

/// The metrics of one model over one split (mm; `None` = not measured).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ModelMetrics {
    /// Mean joint position error over all valid joints of all samples.
    pub p_err_mm: Option<f64>,
    /// Mean distance from output vertices to the scan surface.
    pub m_err_mm: Option<f64>,
    /// Mean distance from scan vertices to the output surface.
    pub m_err_reverse_mm: Option<f64>,
    /// Mean per-vertex distance to ground-truth meshes of the same topology.
    pub v_err_mm: Option<f64>,
    /// Mean over samples of the deepest self-penetration of the output
    /// mesh (one part inside a non-adjacent one,
    /// [`dhm_losses::self_penetration`]).
    #[serde(default)]
    pub penetration_depth_mm: Option<f64>,
    /// Share of samples (0-1) whose output mesh penetrates itself anywhere.
    #[serde(default)]
    pub penetration_share: Option<f64>,
    /// Mean `|L v|` of the output mesh (uniform Laplacian; smoothness,
    /// compare with the ground truth's row).
    #[serde(default)]
    pub laplacian_mm: Option<f64>,
    /// V_err of the palm vertices within [`CONTACT_RADIUS_MM`] of a
    /// fingertip, on the frames whose ground truth has fingertip-palm
    /// contact (the pose corrective's job; synthetic captures, ground-truth
    /// pose only).
    #[serde(default)]
    pub contact_v_err_mm: Option<f64>,
    /// Number of evaluated samples (images).
    pub samples: usize,
    /// Number of distinct capture frames among them.
    pub frames: usize,
}

/// Running totals of one model during evaluation; [`Self::metrics`] turns
/// them into a [`ModelMetrics`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModelAccumulator {
    /// Joint distances of the valid joints, one sample per image.
    pub p_err: ErrorAccumulator,
    /// Output-to-scan distances of the output vertices.
    pub m_err: ErrorAccumulator,
    /// Scan-to-output distances of the scan vertices.
    pub m_err_reverse: ErrorAccumulator,
    /// Per-vertex distances to ground-truth meshes.
    pub v_err: ErrorAccumulator,
    /// The deepest self-penetration of each sample's mesh (one value per
    /// sample).
    pub penetration_depth: ErrorAccumulator,
    /// Samples whose mesh penetrates itself.
    pub penetrating_samples: usize,
    /// Each sample's mean `|L v|` (one value per sample).
    pub laplacian: ErrorAccumulator,
    /// Per-vertex errors of the palm vertices near a fingertip, on contact
    /// frames.
    pub contact_v_err: ErrorAccumulator,
    /// Samples seen.
    pub samples: usize,
    /// Distinct frames seen (counted by the caller).
    pub frames: usize,
}

impl ModelAccumulator {
    /// Adds another accumulator's totals (e.g. from another thread).
    pub fn merge(&mut self, other: &ModelAccumulator) {
        self.p_err.merge(&other.p_err);
        self.m_err.merge(&other.m_err);
        self.m_err_reverse.merge(&other.m_err_reverse);
        self.v_err.merge(&other.v_err);
        self.penetration_depth.merge(&other.penetration_depth);
        self.penetrating_samples += other.penetrating_samples;
        self.laplacian.merge(&other.laplacian);
        self.contact_v_err.merge(&other.contact_v_err);
        self.samples += other.samples;
        self.frames += other.frames;
    }

    /// The means so far.
    pub fn metrics(&self) -> ModelMetrics {
        ModelMetrics {
            p_err_mm: self.p_err.mean_mm(),
            m_err_mm: self.m_err.mean_mm(),
            m_err_reverse_mm: self.m_err_reverse.mean_mm(),
            v_err_mm: self.v_err.mean_mm(),
            penetration_depth_mm: self.penetration_depth.mean_mm(),
            penetration_share: (self.penetration_depth.samples() > 0)
                .then(|| self.penetrating_samples as f64 / self.penetration_depth.samples() as f64),
            laplacian_mm: self.laplacian.mean_mm(),
            contact_v_err_mm: self.contact_v_err.mean_mm(),
            samples: self.samples,
            frames: self.frames,
        }
    }
}

/// Relative improvements of a model over a baseline,
/// `(baseline - model) / baseline * 100` (percent; positive = model better).
/// `None` where either value is missing or the baseline is not positive.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Margins {
    /// On `P_err`.
    pub p_err_percent: Option<f64>,
    /// On `M_err`.
    pub m_err_percent: Option<f64>,
    /// On the reverse `M_err`.
    pub m_err_reverse_percent: Option<f64>,
    /// On `V_err`.
    pub v_err_percent: Option<f64>,
}

/// `(baseline - model) / baseline * 100`.
fn margin(model: Option<f64>, baseline: Option<f64>) -> Option<f64> {
    match (model, baseline) {
        (Some(m), Some(b)) if m.is_finite() && b.is_finite() && b > 0.0 => {
            Some((b - m) / b * 100.0)
        }
        _ => None,
    }
}

/// The report of one evaluation run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Subject (capture) id.
    pub subject: u32,
    /// Split evaluated, e.g. `"test"`.
    pub split: String,
    /// Metrics per model name ([`FULL_MODEL`], [`BASELINE_MODEL`], ...).
    pub models: BTreeMap<String, ModelMetrics>,
    /// The frame the distances are measured in ([`DEFAULT_FRAME`]).
    pub frame: String,
    /// Free-form remarks (skipped samples, settings).
    pub notes: Vec<String>,
}

/// Errors reading, writing or merging reports; file errors name the file.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// Reading a file failed.
    #[error("{path}: reading: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A report file is not valid JSON of the expected shape.
    #[error("{path}:{line}:{column}: {source}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line of the error.
        line: usize,
        /// 1-based column of the error.
        column: usize,
        /// The JSON error.
        #[source]
        source: serde_json::Error,
    },
    /// Writing a file failed.
    #[error("{path}: writing: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A metric is NaN or infinite (JSON cannot hold it faithfully).
    #[error("{path}: model `{model}`: {field} = {value} is not finite")]
    NonFinite {
        /// The file that was to be written.
        path: PathBuf,
        /// Model name.
        model: String,
        /// Field name.
        field: &'static str,
        /// The value.
        value: f64,
    },
    /// Two reports of different runs cannot be merged.
    #[error("merging reports: {field} differs (`{ours}` vs `{theirs}`)")]
    MergeMismatch {
        /// Field that differs.
        field: &'static str,
        /// This report's value.
        ours: String,
        /// The other report's value.
        theirs: String,
    },
    /// A mean over no reports was asked for.
    #[error("averaging reports: no report given")]
    NoReports,
}

fn cell(v: Option<f64>) -> String {
    v.map_or_else(|| "n/a".to_string(), |x| format!("{x:.2}"))
}

fn percent(v: Option<f64>) -> String {
    v.map_or_else(|| "n/a".to_string(), |x| format!("{x:.2}%"))
}

/// A share in 0-1 as a percentage of samples.
fn percent_share(v: Option<f64>) -> String {
    v.map_or_else(|| "n/a".to_string(), |x| format!("{:.0}%", 100.0 * x))
}

/// Keeps a name from breaking the Markdown table.
fn table_text(s: &str) -> String {
    s.replace('|', "\\|")
}

impl EvalReport {
    /// An empty report for `subject` and `split`, in [`DEFAULT_FRAME`].
    pub fn new(subject: u32, split: impl Into<String>) -> Self {
        Self {
            subject,
            split: split.into(),
            models: BTreeMap::new(),
            frame: DEFAULT_FRAME.to_string(),
            notes: Vec::new(),
        }
    }

    /// Improvements of `model` over `baseline` (all `None` when either is
    /// not in the report).
    pub fn margin_percent(&self, model: &str, baseline: &str) -> Margins {
        let (Some(m), Some(b)) = (self.models.get(model), self.models.get(baseline)) else {
            return Margins::default();
        };
        Margins {
            p_err_percent: margin(m.p_err_mm, b.p_err_mm),
            m_err_percent: margin(m.m_err_mm, b.m_err_mm),
            m_err_reverse_percent: margin(m.m_err_reverse_mm, b.m_err_reverse_mm),
            v_err_percent: margin(m.v_err_mm, b.v_err_mm),
        }
    }

    /// The report as Markdown: a heading, the frame, one table row per model
    /// (mm, two decimals, `n/a` for missing values), a margin line when both
    /// [`FULL_MODEL`] and [`BASELINE_MODEL`] are present, then the notes.
    pub fn to_markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# DeepHandMesh evaluation: subject {}, split `{}`\n",
            self.subject, self.split
        );
        let _ = writeln!(s, "Frame: {}\n", self.frame);
        s.push_str(
            "| model | P_err (mm) | M_err (mm) | M_err reverse (mm) | V_err (mm) | deepest penetration (mm) | penetrating | mean \\|Lv\\| (mm) | contact V_err (mm) | samples | frames |\n",
        );
        s.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
        for (name, m) in &self.models {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                table_text(name),
                cell(m.p_err_mm),
                cell(m.m_err_mm),
                cell(m.m_err_reverse_mm),
                cell(m.v_err_mm),
                cell(m.penetration_depth_mm),
                percent_share(m.penetration_share),
                cell(m.laplacian_mm),
                cell(m.contact_v_err_mm),
                m.samples,
                m.frames
            );
        }
        if self.models.contains_key(FULL_MODEL) && self.models.contains_key(BASELINE_MODEL) {
            let g = self.margin_percent(FULL_MODEL, BASELINE_MODEL);
            let _ = writeln!(
                s,
                "\nMargin of `{FULL_MODEL}` over `{BASELINE_MODEL}` ((baseline - model) / baseline): \
P_err {}, M_err {}, M_err reverse {}, V_err {}.",
                percent(g.p_err_percent),
                percent(g.m_err_percent),
                percent(g.m_err_reverse_percent),
                percent(g.v_err_percent)
            );
        }
        if self.models.contains_key(FULL_MODEL)
            && self.models.contains_key(FULL_WITHOUT_CORRECTIVES_MODEL)
        {
            let g = self.margin_percent(FULL_MODEL, FULL_WITHOUT_CORRECTIVES_MODEL);
            let _ = writeln!(
                s,
                "\nWhat the trained correctives add at the same poses (`{FULL_MODEL}` over \
`{FULL_WITHOUT_CORRECTIVES_MODEL}`): P_err {}, M_err {}, M_err reverse {}, V_err {}.",
                percent(g.p_err_percent),
                percent(g.m_err_percent),
                percent(g.m_err_reverse_percent),
                percent(g.v_err_percent)
            );
        }
        if !self.notes.is_empty() {
            s.push_str("\nNotes:\n");
            for n in &self.notes {
                let _ = writeln!(s, "- {n}");
            }
        }
        s
    }

    fn check_finite(&self, path: &Path) -> Result<(), ReportError> {
        for (name, m) in &self.models {
            for (field, v) in [
                ("p_err_mm", m.p_err_mm),
                ("m_err_mm", m.m_err_mm),
                ("m_err_reverse_mm", m.m_err_reverse_mm),
                ("v_err_mm", m.v_err_mm),
                ("penetration_depth_mm", m.penetration_depth_mm),
                ("penetration_share", m.penetration_share),
                ("laplacian_mm", m.laplacian_mm),
                ("contact_v_err_mm", m.contact_v_err_mm),
            ] {
                if let Some(value) = v.filter(|x| !x.is_finite()) {
                    return Err(ReportError::NonFinite {
                        path: path.to_path_buf(),
                        model: name.clone(),
                        field,
                        value,
                    });
                }
            }
        }
        Ok(())
    }

    /// Writes `dir/report.json` (pretty) and `dir/report.md`, each
    /// atomically; creates `dir`. Non-finite metrics are an error.
    pub fn write(&self, dir: &Path) -> Result<(), ReportError> {
        self.write_as(dir, REPORT_JSON, REPORT_MD)
    }

    /// [`EvalReport::write`] under other file names (the reports of other
    /// splits).
    pub fn write_as(&self, dir: &Path, json_name: &str, md_name: &str) -> Result<(), ReportError> {
        let json_path = dir.join(json_name);
        self.check_finite(&json_path)?;
        // Serialising plain structs of numbers and strings cannot fail.
        let mut json = serde_json::to_string_pretty(self).expect("report serialises");
        json.push('\n');
        let write = |path: PathBuf, bytes: &[u8]| {
            dhm_model::atomic::write_atomic(&path, bytes)
                .map_err(|source| ReportError::Write { path, source })
        };
        write(json_path, json.as_bytes())?;
        write(dir.join(md_name), self.to_markdown().as_bytes())
    }

    /// Reads a `report.json`.
    pub fn read(path: &Path) -> Result<Self, ReportError> {
        let text = std::fs::read_to_string(path).map_err(|source| ReportError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|source| ReportError::Parse {
            path: path.to_path_buf(),
            line: source.line(),
            column: source.column(),
            source,
        })
    }

    /// The mean over `reports` (e.g. one per training seed) of the same
    /// subject, split and frame: every metric of a model present in all of
    /// them is the unweighted mean of its values (missing where any report
    /// lacks it), `samples` the total and `frames` the largest count; a
    /// model missing from some report is left out, and a note says so.
    pub fn mean_of(reports: &[EvalReport]) -> Result<EvalReport, ReportError> {
        let first = reports.first().ok_or(ReportError::NoReports)?;
        let mut mean = EvalReport::new(first.subject, first.split.clone());
        mean.frame = first.frame.clone();
        for r in &reports[1..] {
            first.check_comparable(r)?;
        }
        let n = reports.len() as f64;
        for name in first.models.keys() {
            let all: Vec<&ModelMetrics> =
                reports.iter().filter_map(|r| r.models.get(name)).collect();
            if all.len() < reports.len() {
                mean.notes.push(format!(
                    "{name}: in {} of the {} reports; left out of the mean",
                    all.len(),
                    reports.len()
                ));
                continue;
            }
            let avg = |f: fn(&ModelMetrics) -> Option<f64>| -> Option<f64> {
                all.iter()
                    .map(|m| f(m))
                    .sum::<Option<f64>>()
                    .map(|total| total / n)
            };
            mean.models.insert(
                name.clone(),
                ModelMetrics {
                    p_err_mm: avg(|m| m.p_err_mm),
                    m_err_mm: avg(|m| m.m_err_mm),
                    m_err_reverse_mm: avg(|m| m.m_err_reverse_mm),
                    v_err_mm: avg(|m| m.v_err_mm),
                    penetration_depth_mm: avg(|m| m.penetration_depth_mm),
                    penetration_share: avg(|m| m.penetration_share),
                    laplacian_mm: avg(|m| m.laplacian_mm),
                    contact_v_err_mm: avg(|m| m.contact_v_err_mm),
                    samples: all.iter().map(|m| m.samples).sum(),
                    frames: all.iter().map(|m| m.frames).max().unwrap_or(0),
                },
            );
        }
        mean.notes.insert(
            0,
            format!(
                "mean over {} reports (one per training seed): each metric is the mean of the reports' values; samples are totals",
                reports.len()
            ),
        );
        Ok(mean)
    }

    /// Whether `other` measures the same subject and split in the same
    /// frame (else the [`ReportError::MergeMismatch`] naming the field).
    fn check_comparable(&self, other: &EvalReport) -> Result<(), ReportError> {
        let mismatch = |field, ours: String, theirs: String| {
            Err(ReportError::MergeMismatch {
                field,
                ours,
                theirs,
            })
        };
        if self.subject != other.subject {
            return mismatch(
                "subject",
                self.subject.to_string(),
                other.subject.to_string(),
            );
        }
        if self.split != other.split {
            return mismatch("split", self.split.clone(), other.split.clone());
        }
        if self.frame != other.frame {
            return mismatch("frame", self.frame.clone(), other.frame.clone());
        }
        Ok(())
    }

    /// Adds the models of another report of the same subject, split and
    /// frame; a model present in both takes `other`'s metrics. Notes are
    /// appended (exact duplicates dropped).
    pub fn merge(&mut self, other: EvalReport) -> Result<(), ReportError> {
        self.check_comparable(&other)?;
        self.models.extend(other.models);
        for n in other.notes {
            if !self.notes.contains(&n) {
                self.notes.push(n);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's numbers (MANO vs DeepHandMesh) as a two-model report.
    fn two_models() -> EvalReport {
        let mut r = EvalReport::new(4, "test");
        r.models.insert(
            BASELINE_MODEL.into(),
            ModelMetrics {
                p_err_mm: Some(13.81),
                m_err_mm: Some(8.93),
                m_err_reverse_mm: None,
                v_err_mm: None,
                penetration_depth_mm: Some(1.5),
                penetration_share: Some(0.25),
                laplacian_mm: Some(0.8),
                contact_v_err_mm: None,
                samples: 120,
                frames: 20,
            },
        );
        r.models.insert(
            FULL_MODEL.into(),
            ModelMetrics {
                p_err_mm: Some(9.86),
                m_err_mm: Some(6.55),
                m_err_reverse_mm: Some(7.104),
                v_err_mm: None,
                penetration_depth_mm: Some(0.5),
                penetration_share: Some(0.1),
                laplacian_mm: Some(0.6),
                contact_v_err_mm: None,
                samples: 120,
                frames: 20,
            },
        );
        r.notes.push("2 samples skipped (no valid joint)".into());
        r
    }

    #[test]
    fn mean_of_reports_averages_each_metric() {
        let a = two_models();
        let mut b = two_models();
        let full = b.models.get_mut(FULL_MODEL).unwrap();
        full.p_err_mm = full.p_err_mm.map(|v| v + 2.0);
        full.m_err_mm = None;
        b.models.insert(
            "extra".into(),
            ModelMetrics {
                p_err_mm: Some(1.0),
                ..ModelMetrics::default()
            },
        );
        let mean = EvalReport::mean_of(&[a.clone(), b.clone()]).unwrap();
        let (fa, fm) = (&a.models[FULL_MODEL], &mean.models[FULL_MODEL]);
        assert!((fm.p_err_mm.unwrap() - (fa.p_err_mm.unwrap() + 1.0)).abs() < 1e-12);
        // Missing in one report: missing in the mean.
        assert_eq!(fm.m_err_mm, None);
        assert_eq!(fm.samples, 2 * fa.samples);
        assert_eq!(fm.frames, fa.frames);
        // Identical inputs give themselves back.
        assert_eq!(
            mean.models[BASELINE_MODEL].p_err_mm,
            a.models[BASELINE_MODEL].p_err_mm
        );
        // A model missing from a report is left out, with a note; "extra"
        // is only in the second report, so it never enters.
        let mean_ba = EvalReport::mean_of(&[b.clone(), a.clone()]).unwrap();
        assert!(!mean_ba.models.contains_key("extra"));
        assert!(
            mean_ba
                .notes
                .iter()
                .any(|n| n.starts_with("extra: in 1 of the 2"))
        );
        // Another split cannot be averaged in; nothing is no report.
        let mut other = a.clone();
        other.split = "train".into();
        assert!(matches!(
            EvalReport::mean_of(&[a, other]),
            Err(ReportError::MergeMismatch { field: "split", .. })
        ));
        assert!(matches!(
            EvalReport::mean_of(&[]),
            Err(ReportError::NoReports)
        ));
    }

    #[test]
    fn margins_follow_the_formula() {
        let r = two_models();
        let g = r.margin_percent(FULL_MODEL, BASELINE_MODEL);
        // (13.81 - 9.86) / 13.81 * 100 and (8.93 - 6.55) / 8.93 * 100; 1e-9 %.
        assert!((g.p_err_percent.unwrap() - 395.0 / 13.81).abs() < 1e-9);
        assert!((g.m_err_percent.unwrap() - 238.0 / 8.93).abs() < 1e-9);
        assert_eq!(g.m_err_reverse_percent, None);
        assert_eq!(g.v_err_percent, None);
        // Swapped roles give a negative margin.
        let back = r.margin_percent(BASELINE_MODEL, FULL_MODEL);
        assert!((back.p_err_percent.unwrap() - (9.86 - 13.81) / 9.86 * 100.0).abs() < 1e-9);
        assert_eq!(r.margin_percent(FULL_MODEL, "missing"), Margins::default());
        assert_eq!(margin(Some(1.0), Some(0.0)), None);
    }

    #[test]
    fn markdown_golden_two_models() {
        let want = "\
# DeepHandMesh evaluation: subject 4, split `test`

Frame: kabsch-aligned world frame (train mode)

| model | P_err (mm) | M_err (mm) | M_err reverse (mm) | V_err (mm) | deepest penetration (mm) | penetrating | mean \\|Lv\\| (mm) | contact V_err (mm) | samples | frames |
|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|
| baseline | 13.81 | 8.93 | n/a | n/a | 1.50 | 25% | 0.80 | n/a | 120 | 20 |
| full | 9.86 | 6.55 | 7.10 | n/a | 0.50 | 10% | 0.60 | n/a | 120 | 20 |

Margin of `full` over `baseline` ((baseline - model) / baseline): P_err 28.60%, M_err 26.65%, M_err reverse n/a, V_err n/a.

Notes:
- 2 samples skipped (no valid joint)
";
        assert_eq!(two_models().to_markdown(), want);
        // With a test-time ablation row: its own margin line.
        let mut three = two_models();
        let mut stripped = three.models[FULL_MODEL].clone();
        stripped.p_err_mm = Some(12.5);
        stripped.m_err_mm = Some(8.2);
        three
            .models
            .insert(FULL_WITHOUT_CORRECTIVES_MODEL.into(), stripped);
        assert!(three.to_markdown().contains(
            "What the trained correctives add at the same poses (`full` over \
`full_without_correctives`): P_err 21.12%, M_err 20.12%, M_err reverse 0.00%, V_err n/a."
        ));
        // Without a baseline: no margin line.
        let mut one = two_models();
        one.models.remove(BASELINE_MODEL);
        assert!(!one.to_markdown().contains("Margin"));
    }

    #[test]
    fn json_round_trip_through_files() {
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path().to_path_buf();
        let r = two_models();
        r.write(&dir).unwrap();
        let back = EvalReport::read(&dir.join(REPORT_JSON)).unwrap();
        assert_eq!(back, r);
        let md = std::fs::read_to_string(dir.join(REPORT_MD)).unwrap();
        assert_eq!(md, r.to_markdown());
        // Only the two files, no temp leftovers.
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 2);
    }

    #[test]
    fn malformed_file_error_names_file_and_line() {
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path().to_path_buf();
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.json");
        std::fs::write(&path, "{\n  \"subject\": 4,\n  \"split\": test\n}\n").unwrap();
        let err = EvalReport::read(&path).unwrap_err();
        assert!(matches!(err, ReportError::Parse { line: 3, .. }), "{err:?}");
        let msg = err.to_string();
        assert!(msg.contains("bad.json:3:"), "{msg}");
        // A missing field is reported too.
        std::fs::write(&path, "{\"subject\": 4}").unwrap();
        let msg = EvalReport::read(&path).unwrap_err().to_string();
        assert!(msg.contains("bad.json") && msg.contains("split"), "{msg}");
        let missing = EvalReport::read(&dir.join("none.json")).unwrap_err();
        assert!(missing.to_string().contains("none.json"));
    }

    #[test]
    fn non_finite_metrics_are_not_written() {
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path().to_path_buf();
        let mut r = two_models();
        r.models.get_mut(FULL_MODEL).unwrap().v_err_mm = Some(f64::NAN);
        let err = r.write(&dir).unwrap_err();
        assert!(err.to_string().contains("v_err_mm"), "{err}");
        assert!(!dir.join(REPORT_JSON).exists());
    }

    #[test]
    fn merge_adds_models_and_checks_the_run() {
        let mut a = two_models();
        a.models.remove(FULL_MODEL);
        let mut b = two_models();
        b.models.remove(BASELINE_MODEL);
        b.notes.push("full model from checkpoint 35".into());
        a.merge(b).unwrap();
        assert_eq!(a.models.len(), 2);
        assert_eq!(a.notes.len(), 2);
        assert_eq!(a.models[FULL_MODEL].m_err_mm, Some(6.55));
        let mut other = EvalReport::new(5, "test");
        other.models.insert("x".into(), ModelMetrics::default());
        assert!(matches!(
            a.merge(other),
            Err(ReportError::MergeMismatch {
                field: "subject",
                ..
            })
        ));
        assert_eq!(a.models.len(), 2);
    }

    #[test]
    fn accumulator_gives_the_means() {
        let mut acc = ModelAccumulator::default();
        acc.p_err.add_sample(&[2.0, 4.0]);
        acc.m_err.add_sample(&[1.0]);
        acc.samples = 1;
        acc.frames = 1;
        let mut other = ModelAccumulator::default();
        other.p_err.add_sample(&[9.0]);
        other.samples = 1;
        acc.merge(&other);
        let m = acc.metrics();
        assert_eq!(m.p_err_mm, Some(5.0));
        assert_eq!(m.m_err_mm, Some(1.0));
        assert_eq!(m.v_err_mm, None);
        assert_eq!((m.samples, m.frames), (2, 1));
    }
}

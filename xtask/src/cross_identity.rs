//! `cargo xtask cross-identity`: the cross-identity experiment. A studio
//! capture of several subjects (`dhm synth --subjects N`); one decoder with
//! learned identity codes trained on the first ones; every held-out subject
//! (never trained on) fitted from 1, 5 and 20 of its frames with the
//! decoder frozen; a personalised model trained on each held-out subject's
//! whole capture by the same loop. Every model is measured on the
//! ground-truth pose of the held-out subject's test frames; `OUT/cross_identity.md`
//! and `.json` hold the table and its two checks (5 frames beat the
//! template on P_err and M_err for every held-out subject, and stay within
//! 1.5x of the personalised model), `OUT/identity_space.png` the rest
//! meshes at a few codes. Finished steps are skipped, interrupted ones
//! resumed.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use dhm_model::atomic::write_atomic;
use dhm_train::backend::BackendKind;
use dhm_train::cross_identity::{
    CODES_JSON, FitIdentityOptions, IdentityReport, IdentityRow, IdentityRunOptions, MEAN_CODE_ROW,
    OWN_CODE_ROW, TEMPLATE_ROW, fit_identity, identity_space_png, train_identities,
};
use dhm_train::run_config::{ModelVariant, TrainOverrides, TrainPreset};
use serde::{Deserialize, Serialize};

use crate::train::preset_config;

/// Options of `cargo xtask cross-identity`.
#[derive(Debug, clap::Args)]
pub struct CrossIdentityArgs {
    /// Output directory.
    #[arg(long, default_value = "runs/cross_identity")]
    pub out: PathBuf,
    /// The capture (generated when it holds no `splits.json`).
    #[arg(long, default_value = "runs/data/people")]
    pub data: PathBuf,
    /// Training subjects (comma-separated).
    #[arg(long, value_delimiter = ',', num_args = 1.., default_value = "1,2,3,4,5,6,7,8")]
    pub train: Vec<u32>,
    /// Held-out subjects (comma-separated).
    #[arg(long, value_delimiter = ',', num_args = 1.., default_value = "9,10,11")]
    pub held_out: Vec<u32>,
    /// Frame counts of the fits (comma-separated).
    #[arg(long, value_delimiter = ',', num_args = 1.., default_value = "1,5,20")]
    pub frames: Vec<usize>,
    /// Joint-optimisation steps per training subject of the cross-identity
    /// model.
    #[arg(long, default_value_t = 250)]
    pub steps_per_subject: u64,
    /// Joint-optimisation steps of each personalised model (the staged
    /// schedule's model building has 700).
    #[arg(long, default_value_t = 700)]
    pub personal_steps: u64,
    /// Seed of the first subject of the capture (the others follow).
    #[arg(long, default_value_t = 100)]
    pub seed: u64,
    /// How the capture's subjects are drawn (when it is generated).
    #[arg(long, value_enum, default_value = "factored")]
    pub population: dhm_train::synth_cmd::PopulationArg,
    /// The length of the identity codes (the paper's 32 by default).
    #[arg(long, default_value_t = 32)]
    pub identity_dim: usize,
}

/// One held-out subject's row group.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct HeldOutRows {
    /// Subject.
    pub subject: u32,
    /// Model name -> errors: `template`, `mean_code`, `fit_F` per frame
    /// count, `personalised`.
    pub rows: Vec<IdentityRow>,
}

/// `OUT/cross_identity.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CrossIdentityTable {
    /// Training subjects.
    pub train: Vec<u32>,
    /// Their own-code rows (how well the shared decoder fits them).
    pub train_rows: Vec<IdentityRow>,
    /// Held-out subjects.
    pub held_out: Vec<HeldOutRows>,
    /// Every held-out subject: 5-frame fit below the template on P_err and
    /// M_err.
    pub five_frames_beat_template: Option<bool>,
    /// Every held-out subject: 5-frame fit within 1.5x of the personalised
    /// model on P_err and M_err.
    pub five_frames_within_1_5x: Option<bool>,
}

fn renamed(row: &IdentityRow, model: &str) -> IdentityRow {
    IdentityRow {
        model: model.to_string(),
        ..row.clone()
    }
}

fn report(run: &Path) -> Result<Option<IdentityReport>> {
    let p = run.join(format!(
        "{}.json",
        dhm_train::cross_identity::IDENTITY_REPORT
    ));
    if !p.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&p).with_context(|| format!("{}", p.display()))?;
    Ok(Some(
        serde_json::from_str(&text).with_context(|| format!("{}", p.display()))?,
    ))
}

/// Runs a loop into `run` unless its report is there; resumes a started one.
fn ensure(run: &Path, go: impl Fn(bool) -> Result<()>) -> Result<IdentityReport> {
    if let Some(r) = report(run)? {
        return Ok(r);
    }
    let started = run
        .join(dhm_train::cross_identity::IDENTITIES_JSON)
        .is_file();
    go(started)?;
    report(run)?
        .with_context(|| format!("{}: no identity report (no ground truth?)", run.display()))
}

pub fn run(args: &CrossIdentityArgs) -> Result<()> {
    anyhow::ensure!(
        args.train.iter().all(|s| !args.held_out.contains(s)),
        "a held-out subject is also a training subject"
    );
    let first = *args
        .train
        .iter()
        .chain(&args.held_out)
        .min()
        .context("no subjects")?;
    let last = *args
        .train
        .iter()
        .chain(&args.held_out)
        .max()
        .context("no subjects")?;
    let hand_model = dhm_model::bundled_hand_model_dir();
    if !args.data.join("splits.json").is_file() {
        let n = last - first + 1;
        eprintln!(
            "xtask cross-identity: synthesising {n} subjects into {}",
            args.data.display()
        );
        dhm_train::synth_cmd::run_synth(
            &hand_model,
            &args.data,
            first,
            args.seed,
            &dhm_train::synth_cmd::CaptureOptions {
                subjects: n,
                population: args.population,
                ..Default::default()
            },
        )?;
    }
    let config = preset_config(
        TrainPreset::Default,
        ModelVariant::Full,
        &args.data,
        args.train[0],
        hand_model,
    )?
    .with_overrides(&TrainOverrides {
        identity_dim: Some(args.identity_dim),
        ..TrainOverrides::default()
    });
    let options = |resume| IdentityRunOptions {
        backend: BackendKind::Cpu,
        resume,
        progress: true,
        stop_after: None,
    };
    let cross = args.out.join("cross");
    let cross_report = ensure(&cross, |resume| {
        train_identities(
            &config,
            &args.train,
            args.steps_per_subject,
            &cross,
            &options(resume),
        )
        .map(|_| ())
    })?;
    identity_space_png(
        &cross,
        &args.out.join("identity_space.png"),
        BackendKind::Cpu,
    )?;
    let mut held = Vec::new();
    for &k in &args.held_out {
        let mut rows = Vec::new();
        for &f in &args.frames {
            let out = args.out.join(format!("fit_s{k}_f{f}"));
            let r = ensure(&out, |resume| {
                fit_identity(&FitIdentityOptions {
                    run: cross.clone(),
                    data: Some(args.data.clone()),
                    subject: k,
                    frames: f,
                    out: out.clone(),
                    steps: None,
                    run_options: options(resume),
                })
                .map(|_| ())
            })?;
            if rows.is_empty() {
                for name in [TEMPLATE_ROW, MEAN_CODE_ROW] {
                    if let Some(row) = r.row(k, name) {
                        rows.push(row.clone());
                    }
                }
            }
            if let Some(row) = r.row(k, OWN_CODE_ROW) {
                rows.push(renamed(row, &format!("fit_{f}_frames")));
            }
        }
        let personal = args.out.join(format!("personal_s{k}"));
        let r = ensure(&personal, |resume| {
            let c = dhm_train::run_config::RunConfig {
                data: dhm_train::run_config::DataConfig {
                    subject: k,
                    ..config.data.clone()
                },
                ..config.clone()
            };
            train_identities(&c, &[k], args.personal_steps, &personal, &options(resume)).map(|_| ())
        })?;
        if let Some(row) = r.row(k, OWN_CODE_ROW) {
            rows.push(renamed(row, "personalised"));
        }
        held.push(HeldOutRows { subject: k, rows });
    }
    let find = |h: &HeldOutRows, m: &str| h.rows.iter().find(|r| r.model == m).cloned();
    let check = |f: &dyn Fn(&IdentityRow, &IdentityRow) -> bool, other: &str| -> Option<bool> {
        held.iter()
            .map(|h| Some(f(&find(h, "fit_5_frames")?, &find(h, other)?)))
            .collect::<Option<Vec<bool>>>()
            .map(|v| v.into_iter().all(|b| b))
    };
    let lt = |a: Option<f64>, b: Option<f64>, factor: f64| matches!((a, b), (Some(a), Some(b)) if a < factor * b);
    let table = CrossIdentityTable {
        train: args.train.clone(),
        train_rows: cross_report
            .rows
            .iter()
            .filter(|r| r.model == OWN_CODE_ROW || r.model == TEMPLATE_ROW)
            .cloned()
            .collect(),
        five_frames_beat_template: check(
            &|a, b| lt(a.p_err_mm, b.p_err_mm, 1.0) && lt(a.m_err_mm, b.m_err_mm, 1.0),
            TEMPLATE_ROW,
        ),
        five_frames_within_1_5x: check(
            &|a, b| lt(a.p_err_mm, b.p_err_mm, 1.5) && lt(a.m_err_mm, b.m_err_mm, 1.5),
            "personalised",
        ),
        held_out: held,
    };
    let md = to_markdown(&table);
    write_atomic(&args.out.join("cross_identity.md"), md.as_bytes())?;
    write_atomic(
        &args.out.join("cross_identity.json"),
        serde_json::to_string_pretty(&table)?.as_bytes(),
    )?;
    println!("{md}");
    eprintln!(
        "xtask cross-identity: {} and {}",
        args.out.join("cross_identity.md").display(),
        cross.join(CODES_JSON).display()
    );
    Ok(())
}

/// The table as Markdown: held-out subjects first, then the training ones.
pub fn to_markdown(t: &CrossIdentityTable) -> String {
    use std::fmt::Write as _;
    let mm = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    let mut s = String::from(
        "Ground-truth pose of each subject's test frames (mm): P_err / M_err / V_err.\n\n\
         | held-out subject | model | P_err | M_err | V_err |\n|---|---|---|---|---|\n",
    );
    let line = |s: &mut String, r: &IdentityRow| {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} |",
            r.subject,
            r.model,
            mm(r.p_err_mm),
            mm(r.m_err_mm),
            mm(r.v_err_mm)
        );
    };
    for r in t.held_out.iter().flat_map(|h| &h.rows) {
        line(&mut s, r);
    }
    let yes = |b: Option<bool>| match b {
        Some(true) => "yes",
        Some(false) => "no",
        None => "-",
    };
    let _ = write!(
        s,
        "\n5 frames beat the template (P_err and M_err) on every held-out subject: {}; \
         within 1.5x of the personalised model: {}.\n\n\
         | training subject | model | P_err | M_err | V_err |\n|---|---|---|---|---|\n",
        yes(t.five_frames_beat_template),
        yes(t.five_frames_within_1_5x)
    );
    for r in &t.train_rows {
        line(&mut s, r);
    }
    s
}

//! `cargo xtask ablations`: the paper's ablations, trained. Every row is the
//! default preset's full model (its own schedule) with one change: a loss
//! left out, a corrective left out, the skinning-weight corrective added,
//! the reference code's decoder layout, or the low-resolution template.
//! Each row is trained once per training seed into `OUT/ROW/seed_N` and
//! evaluated on the test gestures; `OUT/ablations.json` and
//! `OUT/ablations.md` hold every row's mean and spread over the seeds. Rows
//! already trained and evaluated are skipped, interrupted ones resumed, so
//! the command can be stopped and run again. A row and seed already recorded
//! in a table (`OUT/ablations.json`, or the one named by `--reuse`, e.g. the
//! committed `docs/results/ablations.json`) with the same epochs is taken
//! from it, so a table can be completed over several machines.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use dhm_model::atomic::write_atomic;
use dhm_train::backend::BackendKind;
use dhm_train::eval_cmd::{EvalOptions, EvalSplit, GT_POSE_SUFFIX, run_eval};
use dhm_train::report::{EvalReport, FULL_MODEL, GROUND_TRUTH_MODEL, ModelMetrics, REPORT_JSON};
use dhm_train::run_config::{
    Ablations, DecoderLayoutArg, LaplacianTargetArg, ModelVariant, RunConfig, TrainOverrides,
    TrainPreset,
};
use serde::{Deserialize, Serialize};

use crate::train::{check_seeds, preset_config, train_or_resume};

/// Options of `cargo xtask ablations`.
#[derive(Debug, clap::Args)]
pub struct AblationArgs {
    /// Output directory: one folder per row, one per seed inside it.
    #[arg(long, default_value = "runs/ablations")]
    pub out: PathBuf,
    /// Dataset root (the default capture of `cargo xtask train`).
    #[arg(long, default_value = "runs/data/synthetic")]
    pub data: PathBuf,
    /// Training seeds (comma-separated); every row is trained once per seed.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_value = "7,1,0")]
    pub train_seeds: Vec<u64>,
    /// Only these rows (comma-separated names of the table; default: all).
    #[arg(long, value_delimiter = ',', num_args = 1..)]
    pub rows: Vec<String>,
    /// Override the number of epochs of every row (a shorter, coarser table).
    #[arg(long)]
    pub epochs: Option<u64>,
    /// A table (`ablations.json`) whose recorded rows and seeds are taken as
    /// they are instead of being trained again (same epochs only).
    #[arg(long)]
    pub reuse: Option<PathBuf>,
}

/// The weight (per mm^2) of the correctives' L2 regulariser in the
/// low-resolution row that has it (the supplement gives none).
pub const LOW_RES_CORRECTIVE_L2: f64 = 0.01;

/// One row of the table: a name and what it changes.
#[derive(Clone, Debug)]
pub struct Row {
    /// Folder and table name.
    pub name: &'static str,
    /// What the row changes, for the table.
    pub what: &'static str,
    /// The training switches.
    pub ablations: Ablations,
    /// Train on the low-resolution bundled template instead.
    pub low_res_template: bool,
    /// The L2 regulariser of the correctives, with this weight (per mm^2).
    pub corrective_l2: Option<f64>,
}

/// The rows, in the table's order: the full model first.
pub fn rows() -> Vec<Row> {
    let none = Ablations::default();
    let row = |name, what, f: fn(&mut Ablations)| {
        let mut a = none;
        f(&mut a);
        Row {
            name,
            what,
            ablations: a,
            low_res_template: false,
            corrective_l2: None,
        }
    };
    let mut rows = vec![
        row("full", "the default preset's full model", |_| {}),
        row("no_pose_loss", "without the pose (joint) loss", |a| {
            a.no_pose_loss = true
        }),
        row("no_depth_loss", "without the depth loss", |a| {
            a.no_depth_loss = true
        }),
        row("no_penetration_loss", "without the penetration loss", |a| {
            a.no_penetration_loss = true
        }),
        row(
            "no_laplacian_loss",
            "without the Laplacian regulariser",
            |a| a.no_laplacian_loss = true,
        ),
        row(
            "laplacian_on_correctives",
            "the Laplacian on the vertex correctives dM instead of the output mesh",
            |a| a.laplacian_target = Some(LaplacianTargetArg::VertexCorrective),
        ),
        row(
            "no_skeleton_corrective",
            "without the skeleton corrective dS",
            |a| a.no_skeleton_corrective = true,
        ),
        row(
            "no_identity_corrective",
            "without the identity vertex corrective dM_beta",
            |a| a.no_identity_corrective = true,
        ),
        row(
            "no_pose_corrective",
            "without the pose vertex corrective dM_theta",
            |a| a.no_pose_corrective = true,
        ),
        row(
            "skinning_weight_corrective",
            "with the supplement's skinning-weight corrective dW_beta",
            |a| a.skinning_weight_corrective = true,
        ),
        row(
            "reference_layout",
            "the reference code's corrective networks",
            |a| a.decoder_layout = Some(DecoderLayoutArg::Reference),
        ),
    ];
    rows.push(Row {
        name: "low_res_template",
        what: "the low-resolution template (the source mesh, no subdivision), without L2 regularisers of the correctives",
        ablations: none,
        low_res_template: true,
        corrective_l2: None,
    });
    rows.push(Row {
        name: "low_res_template_l2",
        what: "the low-resolution template with the supplement's L2 regularisers of dS, dM_beta, dM_theta (weight 0.01 / mm^2)",
        ablations: none,
        low_res_template: true,
        corrective_l2: Some(LOW_RES_CORRECTIVE_L2),
    });
    rows
}

/// One seed's numbers of a row: the test rows and the ground-truth-pose row
/// of its report.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SeedResult {
    /// Training seed.
    pub seed: u64,
    /// The full model on the test gestures.
    pub test: ModelMetrics,
    /// The decoder alone on the test frames' ground-truth poses.
    pub gt_pose: Option<ModelMetrics>,
}

/// A row's results.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RowResult {
    /// Row name.
    pub name: String,
    /// What it changes.
    pub what: String,
    /// One entry per seed run.
    pub seeds: Vec<SeedResult>,
}

/// `OUT/ablations.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct AblationTable {
    /// The training seeds of every row.
    pub train_seeds: Vec<u64>,
    /// Epochs override, if any.
    pub epochs: Option<u64>,
    /// The ground-truth meshes' own penetration and smoothness.
    pub ground_truth: Option<ModelMetrics>,
    /// The rows, in order.
    pub rows: Vec<RowResult>,
}

/// Runs the ablations.
pub fn run(args: &AblationArgs) -> Result<()> {
    check_seeds(&args.train_seeds)?;
    if !args.data.join("splits.json").is_file() {
        bail!(
            "{}: no capture (splits.json); run `cargo xtask train` first, or `dhm synth --out {}`",
            args.data.display(),
            args.data.display()
        );
    }
    let all = rows();
    for r in &args.rows {
        if !all.iter().any(|row| row.name == r) {
            let names: Vec<&str> = all.iter().map(|row| row.name).collect();
            bail!("--rows: no row `{r}` (rows: {})", names.join(", "));
        }
    }
    let chosen: Vec<&Row> = all
        .iter()
        .filter(|row| args.rows.is_empty() || args.rows.iter().any(|r| r == row.name))
        .collect();
    let mut recorded = Vec::new();
    for path in [Some(args.out.join("ablations.json")), args.reuse.clone()]
        .into_iter()
        .flatten()
    {
        if path.is_file() {
            let text =
                std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?;
            let t: AblationTable = serde_json::from_str(&text)
                .with_context(|| format!("{}: not an ablation table", path.display()))?;
            recorded.push(t);
        }
    }
    let mut table = AblationTable {
        train_seeds: args.train_seeds.clone(),
        epochs: args.epochs,
        ground_truth: recorded.iter().find_map(|t| t.ground_truth.clone()),
        rows: Vec::new(),
    };
    for (i, row) in chosen.iter().enumerate() {
        table.rows.push(RowResult {
            name: row.name.to_string(),
            what: row.what.to_string(),
            seeds: Vec::new(),
        });
        for &seed in &args.train_seeds {
            let result = if let Some(r) = recorded_result(&recorded, args.epochs, row.name, seed) {
                eprintln!(
                    "xtask ablations: row {}/{} `{}`, seed {seed}: recorded",
                    i + 1,
                    chosen.len(),
                    row.name
                );
                r
            } else {
                let run = args.out.join(row.name).join(format!("seed_{seed}"));
                eprintln!(
                    "xtask ablations: row {}/{} `{}`, seed {seed} -> {}",
                    i + 1,
                    chosen.len(),
                    row.name,
                    run.display()
                );
                let report = train_and_evaluate(args, row, seed, &run)?;
                if table.ground_truth.is_none() {
                    table.ground_truth = report.models.get(GROUND_TRUTH_MODEL).cloned();
                }
                let test = report.models.get(FULL_MODEL).cloned().with_context(|| {
                    format!("{}: no `{FULL_MODEL}` row", run.join(REPORT_JSON).display())
                })?;
                SeedResult {
                    seed,
                    test,
                    gt_pose: report
                        .models
                        .get(&format!("{FULL_MODEL}{GT_POSE_SUFFIX}"))
                        .cloned(),
                }
            };
            table
                .rows
                .last_mut()
                .expect("pushed above")
                .seeds
                .push(result);
            // Written after every seed, so an interrupted command leaves a table.
            write_table(&args.out, &table)?;
        }
    }
    println!("{}", to_markdown(&table));
    println!("table: {}", args.out.join("ablations.md").display());
    Ok(())
}

/// The result of `row` and `seed` recorded in one of `tables` trained with
/// the same epochs, if any.
fn recorded_result(
    tables: &[AblationTable],
    epochs: Option<u64>,
    row: &str,
    seed: u64,
) -> Option<SeedResult> {
    tables
        .iter()
        .filter(|t| t.epochs == epochs)
        .flat_map(|t| t.rows.iter())
        .filter(|r| r.name == row)
        .flat_map(|r| r.seeds.iter())
        .find(|s| s.seed == seed)
        .cloned()
}

/// The run config of `row` and `seed`: the default preset's full model on
/// the row's template, with the row's changes.
fn row_config(row: &Row, data: &Path, seed: u64, epochs: Option<u64>) -> Result<RunConfig> {
    let hand_model = if row.low_res_template {
        dhm_model::bundled_low_res_hand_model_dir()
    } else {
        dhm_model::bundled_hand_model_dir()
    };
    Ok(preset_config(
        TrainPreset::Default,
        ModelVariant::Full,
        data,
        1,
        hand_model,
    )?
    .with_overrides(&TrainOverrides {
        seed: Some(seed),
        epochs,
        corrective_l2: row.corrective_l2,
        ..TrainOverrides::default()
    })
    .with_ablations(&row.ablations))
}

/// Trains (or resumes, or skips when finished) one row's run and evaluates
/// it once; returns its report.
fn train_and_evaluate(args: &AblationArgs, row: &Row, seed: u64, run: &Path) -> Result<EvalReport> {
    let report_path = run.join(REPORT_JSON);
    if report_path.is_file() {
        return Ok(EvalReport::read(&report_path)?);
    }
    let config = row_config(row, &args.data, seed, args.epochs)?;
    train_or_resume(&config, run)?;
    Ok(run_eval(
        run,
        &EvalOptions {
            backend: BackendKind::Cpu,
            data: None,
            subject: None,
            renders: 1,
            obj_dir: None,
            batch_size: 8,
            progress: true,
            test_time_ablations: Vec::new(),
            split: EvalSplit::Test,
        },
    )?)
}

fn write_table(out: &Path, table: &AblationTable) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("{}", out.display()))?;
    let json = out.join("ablations.json");
    write_atomic(&json, serde_json::to_string_pretty(table)?.as_bytes())
        .with_context(|| format!("{}", json.display()))?;
    let md = out.join("ablations.md");
    write_atomic(&md, to_markdown(table).as_bytes())
        .with_context(|| format!("{}", md.display()))?;
    let short = out.join("ablations_short.md");
    write_atomic(&short, to_short_markdown(table).as_bytes())
        .with_context(|| format!("{}", short.display()))?;
    Ok(())
}

/// `mean ± standard deviation` of the values present (the population
/// spread over the seeds), `–` when none is.
pub fn mean_spread(values: &[Option<f64>], digits: usize) -> String {
    let v: Vec<f64> = values.iter().flatten().copied().collect();
    if v.is_empty() {
        return "–".to_string();
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    if v.len() == 1 {
        return format!("{mean:.digits$}");
    }
    let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    format!("{mean:.digits$} ± {sd:.digits$}")
}

/// The table: one line per row, every number a mean ± spread over its seeds.
pub fn to_markdown(table: &AblationTable) -> String {
    let mut s = format!(
        "# Ablations\n\nThe default preset's full model with one change per row; training seeds {:?}{}. Test: the held-out gestures through the encoder; GT pose: the decoder alone on their ground-truth poses (the subject model itself), with its outputs' self-penetration (deepest, share of frames) and smoothness (mean |Lv|). Millimetres; mean ± spread over the seeds.\n\n",
        table.train_seeds,
        table
            .epochs
            .map_or(String::new(), |e| format!(", epochs: {e}"))
    );
    s.push_str("| row | seeds | what | test P_err | test M_err | test V_err | GT-pose P_err | GT-pose M_err | GT-pose V_err | GT-pose penetration (mm) | GT-pose penetrating | GT-pose mean \\|Lv\\| |\n");
    s.push_str("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in &table.rows {
        let test = |f: fn(&ModelMetrics) -> Option<f64>| -> Vec<Option<f64>> {
            r.seeds.iter().map(|x| f(&x.test)).collect()
        };
        let gt = |f: fn(&ModelMetrics) -> Option<f64>| -> Vec<Option<f64>> {
            r.seeds
                .iter()
                .map(|x| x.gt_pose.as_ref().and_then(f))
                .collect()
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.name,
            r.seeds
                .iter()
                .map(|x| x.seed.to_string())
                .collect::<Vec<_>>()
                .join(", "),
            r.what,
            mean_spread(&test(|m| m.p_err_mm), 2),
            mean_spread(&test(|m| m.m_err_mm), 2),
            mean_spread(&test(|m| m.v_err_mm), 2),
            mean_spread(&gt(|m| m.p_err_mm), 2),
            mean_spread(&gt(|m| m.m_err_mm), 2),
            mean_spread(&gt(|m| m.v_err_mm), 2),
            mean_spread(&gt(|m| m.penetration_depth_mm), 2),
            percent(&gt(|m| m.penetration_share)),
            mean_spread(&gt(|m| m.laplacian_mm), 3),
        ));
    }
    if let Some(g) = &table.ground_truth {
        s.push_str(&format!(
            "| ground truth | | the test frames' true meshes | | | | | | | {} | {} | {} |\n",
            mean_spread(&[g.penetration_depth_mm], 2),
            percent(&[g.penetration_share]),
            mean_spread(&[g.laplacian_mm], 3),
        ));
    }
    s
}

/// The README's short table: per row the seed count, test P_err and the
/// ground-truth-pose P_err, M_err, penetration depth and smoothness.
pub fn to_short_markdown(table: &AblationTable) -> String {
    let mut s = String::from(
        "| row | seeds | test P_err | GT-pose P_err | GT-pose M_err | GT-pose penetration (mm) | GT-pose mean \\|Lv\\| |\n|---|---|---:|---:|---:|---:|---:|\n",
    );
    for r in &table.rows {
        let test: Vec<Option<f64>> = r.seeds.iter().map(|x| x.test.p_err_mm).collect();
        let gt = |f: fn(&ModelMetrics) -> Option<f64>| -> Vec<Option<f64>> {
            r.seeds
                .iter()
                .map(|x| x.gt_pose.as_ref().and_then(f))
                .collect()
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            r.name,
            r.seeds.len(),
            mean_spread(&test, 2),
            mean_spread(&gt(|m| m.p_err_mm), 2),
            mean_spread(&gt(|m| m.m_err_mm), 2),
            mean_spread(&gt(|m| m.penetration_depth_mm), 2),
            mean_spread(&gt(|m| m.laplacian_mm), 3),
        ));
    }
    if let Some(g) = &table.ground_truth {
        s.push_str(&format!(
            "| ground truth | | | | | {} | {} |\n",
            mean_spread(&[g.penetration_depth_mm], 2),
            mean_spread(&[g.laplacian_mm], 3),
        ));
    }
    s
}

/// Shares (0-1) as a percentage `mean ± spread %`.
fn percent(shares: &[Option<f64>]) -> String {
    let p: Vec<Option<f64>> = shares.iter().map(|v| v.map(|x| 100.0 * x)).collect();
    match mean_spread(&p, 0).as_str() {
        "–" => "–".to_string(),
        v => format!("{v} %"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_row_changes_something_else() {
        let rows = rows();
        assert_eq!(rows[0].name, "full");
        let configs: Vec<String> = rows
            .iter()
            .map(|r| {
                let c = row_config(r, Path::new("data"), 7, None).unwrap();
                serde_json::to_string(&c).unwrap()
            })
            .collect();
        for i in 0..configs.len() {
            for j in i + 1..configs.len() {
                assert_ne!(
                    configs[i], configs[j],
                    "{} and {}",
                    rows[i].name, rows[j].name
                );
            }
        }
        let mut names: Vec<&str> = rows.iter().map(|r| r.name).collect();
        names.dedup();
        assert_eq!(names.len(), rows.len());
    }

    #[test]
    fn recorded_results_match_row_seed_and_epochs() {
        let metrics = ModelMetrics::default();
        let table = AblationTable {
            train_seeds: vec![7, 1],
            epochs: Some(1),
            ground_truth: None,
            rows: vec![RowResult {
                name: "full".into(),
                what: String::new(),
                seeds: vec![SeedResult {
                    seed: 1,
                    test: metrics.clone(),
                    gt_pose: None,
                }],
            }],
        };
        let tables = [table];
        assert!(recorded_result(&tables, Some(1), "full", 1).is_some());
        assert!(recorded_result(&tables, Some(1), "full", 7).is_none());
        assert!(recorded_result(&tables, None, "full", 1).is_none());
        assert!(recorded_result(&tables, Some(1), "no_pose_loss", 1).is_none());
        let md = to_markdown(&tables[0]);
        assert!(md.contains("| full | 1 |"), "{md}");
        let short = to_short_markdown(&tables[0]);
        assert!(short.contains("| full | 1 | – |"), "{short}");
    }

    #[test]
    fn spreads_are_population_standard_deviations() {
        assert_eq!(mean_spread(&[Some(1.0), Some(3.0), None], 2), "2.00 ± 1.00");
        assert_eq!(mean_spread(&[Some(1.5)], 1), "1.5");
        assert_eq!(mean_spread(&[None, None], 1), "–");
    }
}

//! `cargo xtask train`: the README's main job. Generates the synthetic
//! capture if absent, trains the full model and the LBS-only baseline
//! (resuming either if interrupted), evaluates both on the held-out test
//! gestures, writes `OUT/report.json` / `OUT/report.md` and prints the table.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use dhm_train::BackendKind;
use dhm_train::checkpoint::latest_checkpoint;
use dhm_train::eval_cmd::{EvalOptions, EvalSplit, TestTimeAblation, run_eval};
use dhm_train::report::{BASELINE_MODEL, FULL_MODEL};
use dhm_train::run_config::{
    DataConfig, LaplacianTargetArg, ModelVariant, RunConfig, TrainOverrides, TrainPreset,
};
use dhm_train::synth_cmd::{SynthPresetArg, run_synth};
use dhm_train::train_cmd::{TrainOptions, TrainSummary, train};

/// Options of `cargo xtask train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Output directory: the full model's run; the baseline goes to
    /// `OUT/baseline`.
    #[arg(long, default_value = "runs/default")]
    pub out: PathBuf,
    /// Dataset root; generated with `dhm synth` (same preset) when it holds
    /// no `splits.json`.
    #[arg(long, default_value = "runs/data/synthetic")]
    pub data: PathBuf,
    /// Training preset (and synthetic-capture preset when generating).
    #[arg(long, value_enum, default_value = "default")]
    pub preset: TrainPreset,
    /// Burn backend. `wgpu` re-runs the job through `cargo run -p dhm-train
    /// --features wgpu` (the xtask binary itself carries only the CPU backend).
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: BackendKind,
    /// Subject number.
    #[arg(long, default_value_t = 1)]
    pub subject: u32,
    /// Seed of the synthetic capture.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Seed of the training runs (network initialisation, batches, views);
    /// default: the preset's. Different seeds show the run-to-run spread.
    #[arg(long)]
    pub train_seed: Option<u64>,
    /// The decoder's learning rate relative to the encoder's (full model);
    /// default: the preset's (1).
    #[arg(long)]
    pub decoder_lr_factor: Option<f64>,
    /// Skip the LBS-only baseline.
    #[arg(long)]
    pub no_baseline: bool,
    /// Which mesh the Laplacian smooths (both runs); default: the preset's.
    #[arg(long, value_enum)]
    pub laplacian_target: Option<LaplacianTargetArg>,
}

fn finished(run: &Path) -> Result<bool> {
    let path = run.join("train_summary.json");
    if !path.is_file() {
        return Ok(false);
    }
    let text = std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?;
    let s: TrainSummary = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}:{}: {e}", path.display(), e.line()))?;
    Ok(s.steps_done >= s.total_steps)
}

fn train_or_resume(config: &RunConfig, run: &Path) -> Result<()> {
    if finished(run)? {
        eprintln!(
            "xtask train: {} is already trained; skipping",
            run.display()
        );
        return Ok(());
    }
    let resume = latest_checkpoint(run)?.is_some();
    let t = Instant::now();
    let s = train(
        config,
        run,
        &TrainOptions {
            backend: BackendKind::Cpu,
            resume,
            stop_after: None,
            progress: true,
        },
    )?;
    eprintln!(
        "xtask train: {:?}: {} steps in {:.0} s ({:.0} ms/step)",
        config.variant,
        s.steps_done,
        t.elapsed().as_secs_f64(),
        s.mean_step_ms
    );
    Ok(())
}

/// `dhm` through cargo with the wgpu feature, for `--backend wgpu`.
fn dhm_wgpu(args: &[String]) -> Result<()> {
    let mut cmd = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    cmd.args([
        "run",
        "--package",
        "dhm-train",
        "--features",
        "wgpu",
        "--bin",
        "dhm",
        "--",
    ])
    .args(["--backend", "wgpu"])
    .args(args);
    eprintln!("xtask train: {cmd:?}");
    let status = cmd.status()?;
    if !status.success() {
        bail!("dhm {} failed with {status}", args.join(" "));
    }
    Ok(())
}

/// Runs the main job.
pub fn run(args: &TrainArgs) -> Result<()> {
    let start = Instant::now();
    if !args.data.join("splits.json").is_file() {
        let preset = match args.preset {
            TrainPreset::Default => SynthPresetArg::Default,
            TrainPreset::Paper => SynthPresetArg::Paper,
        };
        eprintln!(
            "xtask train: generating the synthetic capture in {}",
            args.data.display()
        );
        let s = run_synth(
            &dhm_model::bundled_hand_model_dir(),
            &args.data,
            args.subject,
            args.seed,
            preset,
            None,
        )?;
        eprintln!(
            "xtask train: {} frames x {} cameras ({} images)",
            s.frames,
            s.cameras.len(),
            s.images
        );
    }
    let mut variants = vec![(ModelVariant::Full, args.out.clone())];
    if !args.no_baseline {
        variants.push((ModelVariant::Baseline, args.out.join("baseline")));
    }
    if args.backend == BackendKind::Wgpu {
        let s = |p: &Path| p.display().to_string();
        for (variant, run) in &variants {
            let mut a = vec![
                "train".to_string(),
                "--data".into(),
                s(&args.data),
                "--subject".into(),
                args.subject.to_string(),
                "--out".into(),
                s(run),
                "--preset".into(),
                format!("{:?}", args.preset).to_lowercase(),
                "--variant".into(),
                format!("{variant:?}").to_lowercase(),
            ];
            if finished(run)? {
                continue;
            }
            if latest_checkpoint(run)?.is_some() {
                a.push("--resume".into());
            }
            if let Some(seed) = args.train_seed {
                a.push("--train-seed".into());
                a.push(seed.to_string());
            }
            if let Some(f) = args.decoder_lr_factor {
                a.push("--decoder-lr-factor".into());
                a.push(f.to_string());
            }
            if let Some(t) = args.laplacian_target {
                a.push("--laplacian-target".into());
                a.push(
                    clap::ValueEnum::to_possible_value(&t)
                        .expect("every target has a name")
                        .get_name()
                        .to_string(),
                );
            }
            dhm_wgpu(&a)?;
        }
        dhm_wgpu(&["eval".into(), "--run".into(), s(&args.out)])?;
        return Ok(());
    }
    let hand_model = dhm_model::bundled_hand_model_dir();
    let nv = dhm_model::HandModel::load(&hand_model)?
        .rig_data()
        .template_vertices
        .len();
    for (variant, run) in &variants {
        let data = DataConfig {
            root: args.data.clone(),
            subject: args.subject,
            split_file: None,
            krt: dhm_data::KrtReadConfig::default(),
        };
        let mut config = RunConfig::preset(args.preset, *variant, data, hand_model.clone(), nv)
            .with_overrides(&TrainOverrides {
                seed: args.train_seed,
                decoder_lr_factor: args.decoder_lr_factor,
                ..TrainOverrides::default()
            });
        if let Some(t) = args.laplacian_target {
            config.losses.laplacian.target = t.into();
        }
        train_or_resume(&config, run)?;
    }
    let report = run_eval(
        &args.out,
        &EvalOptions {
            backend: BackendKind::Cpu,
            data: None,
            subject: None,
            renders: 4,
            obj_dir: None,
            batch_size: 8,
            progress: true,
            test_time_ablations: vec![TestTimeAblation::AllCorrectives],
            split: EvalSplit::Test,
        },
    )?;
    println!("{}", report.to_markdown());
    if !args.no_baseline {
        let m = report.margin_percent(FULL_MODEL, BASELINE_MODEL);
        let pct = |v: Option<f64>| v.map_or("n/a".to_string(), |x| format!("{x:+.1}%"));
        println!(
            "full model vs LBS-only baseline: P_err {}, M_err {}, V_err {} (positive = full better; the paper: ~29% / ~27% over MANO)",
            pct(m.p_err_percent),
            pct(m.m_err_percent),
            pct(m.v_err_percent)
        );
        let gt = |n: &str| format!("{n}{}", dhm_train::eval_cmd::GT_POSE_SUFFIX);
        if report.models.contains_key(&gt(FULL_MODEL)) {
            let m = report.margin_percent(&gt(FULL_MODEL), &gt(BASELINE_MODEL));
            println!(
                "with the ground-truth pose (decoder alone): P_err {}, M_err {}, V_err {}",
                pct(m.p_err_percent),
                pct(m.m_err_percent),
                pct(m.v_err_percent)
            );
        }
    }
    println!(
        "report: {} ({:.1} min in all)",
        args.out.join("report.json").display(),
        start.elapsed().as_secs_f64() / 60.0
    );
    Ok(())
}

//! `cargo xtask train`: the README's main job. Generates the synthetic
//! capture if absent, trains the full model and the LBS-only baseline
//! (resuming either if interrupted), evaluates both on the held-out test
//! gestures, writes `OUT/report.json` / `OUT/report.md` and prints the table.
//! With `--train-seeds a,b,..` it does that once per seed (`OUT/seed_N`) and
//! reports the mean over the seeds.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use dhm_train::backend::BackendKind;
use dhm_train::eval_cmd::{EvalOptions, EvalSplit, TestTimeAblation, run_eval};
use dhm_train::report::{BASELINE_MODEL, EvalReport, FULL_MODEL, REPORT_JSON};
use dhm_train::run_config::{
    DataConfig, LaplacianTargetArg, ModelVariant, RunConfig, ScheduleArg, TrainOverrides,
    TrainPreset,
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
    #[arg(long, conflicts_with = "train_seeds")]
    pub train_seed: Option<u64>,
    /// Several training seeds (comma-separated, e.g. `7,1,0`): each pair of
    /// runs goes to `OUT/seed_N` with its own report, and `OUT/report.json`
    /// holds the mean over the seeds (one run's margin is partly the luck of
    /// its seed; each seed adds the time of one job).
    #[arg(long, value_delimiter = ',', num_args = 1..)]
    pub train_seeds: Vec<u64>,
    /// The decoder's learning rate relative to the encoder's (full model);
    /// default: the preset's (1).
    #[arg(long)]
    pub decoder_lr_factor: Option<f64>,
    /// The skeleton corrective's learning rate relative to the rest of the
    /// decoder's (full model); default: the preset's (1).
    #[arg(long)]
    pub skeleton_lr_factor: Option<f64>,
    /// Skip the LBS-only baseline.
    #[arg(long)]
    pub no_baseline: bool,
    /// How the full model is trained; default: the preset's (`staged` for
    /// `default`, `end-to-end` for `paper`).
    #[arg(long, value_enum)]
    pub schedule: Option<ScheduleArg>,
    /// Skip the second full model trained end to end (the paper's
    /// procedure, `OUT/end_to_end`) that a staged main run is compared with.
    #[arg(long)]
    pub no_end_to_end: bool,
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

/// The config of `preset` for `variant` on the capture at `data`
/// (`subject`), with the hand model in `hand_model`.
pub(crate) fn preset_config(
    preset: TrainPreset,
    variant: ModelVariant,
    data: &Path,
    subject: u32,
    hand_model: PathBuf,
) -> Result<RunConfig> {
    let nv = dhm_model::HandModel::load(&hand_model)?
        .rig_data()
        .template_vertices
        .len();
    let data = DataConfig {
        root: data.to_path_buf(),
        subject,
        split_file: None,
        krt: dhm_data::krt::KrtReadConfig::default(),
    };
    Ok(RunConfig::preset(preset, variant, data, hand_model, nv))
}

pub(crate) fn train_or_resume(config: &RunConfig, run: &Path) -> Result<()> {
    if finished(run)? {
        eprintln!(
            "xtask train: {} is already trained; skipping",
            run.display()
        );
        return Ok(());
    }
    let resume = dhm_train::train_cmd::has_progress(run)?;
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

/// The cargo arguments that select the `dhm` binary with the wgpu feature
/// (after `run` or `build`).
pub const DHM_WITH_WGPU: [&str; 6] = [
    "--package",
    "dhm-train",
    "--features",
    "wgpu",
    "--bin",
    "dhm",
];

/// Runs `dhm --backend KIND ARGS` built with that GPU backend's feature.
fn dhm_gpu(kind: BackendKind, args: &[String]) -> Result<()> {
    let mut cmd = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    let backend = clap::ValueEnum::to_possible_value(&kind)
        .expect("every backend has a name")
        .get_name()
        .to_string();
    cmd.arg("run")
        .args(["--package", "dhm-train", "--features", kind.feature()])
        .args(["--bin", "dhm", "--"])
        .args(["--backend", backend.as_str()])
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
    check_seeds(&args.train_seeds)?;
    if !args.data.join("splits.json").is_file() {
        let preset = match args.preset {
            TrainPreset::Default => SynthPresetArg::Default,
            TrainPreset::Paper => SynthPresetArg::Paper,
        };
        eprintln!(
            "xtask train: generating the synthetic capture in {}",
            args.data.display()
        );
        let s = &run_synth(
            &dhm_model::bundled_hand_model_dir(),
            &args.data,
            args.subject,
            args.seed,
            &dhm_train::synth_cmd::CaptureOptions {
                preset,
                ..Default::default()
            },
        )?[0];
        eprintln!(
            "xtask train: {} frames x {} cameras ({} images)",
            s.frames,
            s.cameras.len(),
            s.images
        );
    }
    if args.train_seeds.is_empty() {
        let report = train_and_evaluate(args, &args.out, args.train_seed)?;
        print_report(args, &report);
    } else {
        let mut reports = Vec::new();
        for &seed in &args.train_seeds {
            let out = args.out.join(format!("seed_{seed}"));
            eprintln!("xtask train: training seed {seed} -> {}", out.display());
            let report = train_and_evaluate(args, &out, Some(seed))?;
            if !args.no_baseline {
                let m = report.margin_percent(FULL_MODEL, BASELINE_MODEL);
                println!(
                    "training seed {seed}: full vs baseline P_err {}, M_err {}, V_err {}",
                    pct(m.p_err_percent),
                    pct(m.m_err_percent),
                    pct(m.v_err_percent)
                );
            }
            reports.push(report);
        }
        let mean = EvalReport::mean_of(&reports)?;
        mean.write(&args.out)?;
        println!("mean over training seeds {:?}:", args.train_seeds);
        print_report(args, &mean);
    }
    println!(
        "report: {} ({:.1} min in all)",
        args.out.join(REPORT_JSON).display(),
        start.elapsed().as_secs_f64() / 60.0
    );
    Ok(())
}

/// Each training seed at most once (a repeat would be counted twice in the
/// mean).
pub(crate) fn check_seeds(seeds: &[u64]) -> Result<()> {
    for (i, s) in seeds.iter().enumerate() {
        if seeds[..i].contains(s) {
            bail!("--train-seeds: seed {s} is given twice");
        }
    }
    Ok(())
}

fn pct(v: Option<f64>) -> String {
    v.map_or("n/a".to_string(), |x| format!("{x:+.1}%"))
}

/// Prints the table and the margins of `report`.
fn print_report(args: &TrainArgs, report: &EvalReport) {
    println!("{}", report.to_markdown());
    if args.no_baseline {
        return;
    }
    let m = report.margin_percent(FULL_MODEL, BASELINE_MODEL);
    println!(
        "full model vs LBS-only baseline: P_err {}, M_err {}, V_err {} (positive = full better; the paper: ~29% / ~27% over MANO)",
        pct(m.p_err_percent),
        pct(m.m_err_percent),
        pct(m.v_err_percent)
    );
    let e2e = dhm_train::report::FULL_END_TO_END_MODEL;
    if report.models.contains_key(e2e) {
        let m = report.margin_percent(e2e, BASELINE_MODEL);
        println!(
            "full model trained end to end (the paper's procedure) vs baseline: P_err {}, M_err {}, V_err {}",
            pct(m.p_err_percent),
            pct(m.m_err_percent),
            pct(m.v_err_percent)
        );
    }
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

/// Trains the full model into `out` and the baseline into `out/baseline`
/// (each skipped when finished, resumed when interrupted) with training
/// seed `train_seed` (`None`: the preset's), evaluates both and returns the
/// report written to `out`.
fn train_and_evaluate(args: &TrainArgs, out: &Path, train_seed: Option<u64>) -> Result<EvalReport> {
    let mut variants = vec![(ModelVariant::Full, out.to_path_buf(), args.schedule)];
    if !args.no_baseline {
        variants.push((ModelVariant::Baseline, out.join("baseline"), None));
    }
    let staged_main = match args.schedule {
        Some(s) => s == ScheduleArg::Staged,
        None => args.preset == TrainPreset::Default,
    };
    if staged_main && !args.no_end_to_end {
        variants.push((
            ModelVariant::Full,
            out.join(dhm_train::eval_cmd::END_TO_END_DIR),
            Some(ScheduleArg::EndToEnd),
        ));
    }
    if matches!(args.backend, BackendKind::Wgpu | BackendKind::Cuda) {
        let s = |p: &Path| p.display().to_string();
        for (variant, run, schedule) in &variants {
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
            if dhm_train::train_cmd::has_progress(run)? {
                a.push("--resume".into());
            }
            if let Some(seed) = train_seed {
                a.push("--train-seed".into());
                a.push(seed.to_string());
            }
            if let Some(schedule) = schedule {
                a.push("--schedule".into());
                a.push(
                    clap::ValueEnum::to_possible_value(schedule)
                        .expect("every schedule has a name")
                        .get_name()
                        .to_string(),
                );
            }
            if let Some(f) = args.decoder_lr_factor {
                a.push("--decoder-lr-factor".into());
                a.push(f.to_string());
            }
            if let Some(f) = args.skeleton_lr_factor {
                a.push("--skeleton-lr-factor".into());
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
            dhm_gpu(args.backend, &a)?;
        }
        dhm_gpu(args.backend, &["eval".into(), "--run".into(), s(out)])?;
        return Ok(EvalReport::read(&out.join(REPORT_JSON))?);
    }
    for (variant, run, schedule) in &variants {
        let mut config = preset_config(
            args.preset,
            *variant,
            &args.data,
            args.subject,
            dhm_model::bundled_hand_model_dir(),
        )?
        .with_overrides(&TrainOverrides {
            seed: train_seed,
            decoder_lr_factor: args.decoder_lr_factor,
            skeleton_lr_factor: args.skeleton_lr_factor,
            schedule: *schedule,
            ..TrainOverrides::default()
        });
        if let Some(t) = args.laplacian_target {
            config.losses.laplacian.target = t.into();
        }
        train_or_resume(&config, run)?;
    }
    let report = run_eval(
        out,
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
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        train: TrainArgs,
    }

    fn parse(args: &[&str]) -> Result<TrainArgs, clap::Error> {
        Cli::try_parse_from([&["xtask-train"], args].concat()).map(|c| c.train)
    }

    #[test]
    fn training_seeds_parse_and_are_checked() {
        let a = parse(&[]).unwrap();
        assert!(a.train_seeds.is_empty());
        assert_eq!(a.train_seed, None);
        let a = parse(&["--train-seeds", "7,1,0"]).unwrap();
        assert_eq!(a.train_seeds, vec![7, 1, 0]);
        assert!(check_seeds(&a.train_seeds).is_ok());
        assert_eq!(parse(&["--train-seed", "3"]).unwrap().train_seed, Some(3));
        // One seed or several, not both; no seed twice.
        assert!(parse(&["--train-seed", "3", "--train-seeds", "1,2"]).is_err());
        let err = check_seeds(&[7, 1, 7]).unwrap_err().to_string();
        assert!(err.contains("seed 7 is given twice"), "{err}");
    }
}

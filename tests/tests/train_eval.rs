//! Training, exact resume, evaluation and inference end to end on a tiny
//! synthetic capture (low-resolution template, 3 cameras, small crops).

use dhm_model::{HandModel, bundled_low_res_hand_model_dir};
use dhm_tests::{TempDir, tiny_capture, tiny_config};
use dhm_train::BackendKind;
use dhm_train::eval_cmd::{EvalOptions, EvalSplit, TestTimeAblation, run_eval};
use dhm_train::infer_cmd::run_infer;
use dhm_train::report::{BASELINE_MODEL, EvalReport, FULL_MODEL};
use dhm_train::run_config::ModelVariant;
use dhm_train::train_cmd::{TrainOptions, read_metrics, train};

fn options(resume: bool, stop_after: Option<u64>) -> TrainOptions {
    dhm_tests::cpu_train_options(resume, stop_after)
}

#[test]
fn train_resume_eval_and_infer() {
    let dir = TempDir::new("dhm-train-eval");
    let data = dir.0.join("data");
    tiny_capture(&data);

    // 9 samples, batch 2 -> 4 steps per epoch, 2 epochs = 8 steps.
    let run = dir.0.join("run");
    // Epoch 0 trains the encoder alone, later epochs everything: the
    // resumed run below crosses that boundary.
    let full = tiny_config(&data, ModelVariant::Full, 2);
    let summary = train(&full, &run, &options(false, None)).unwrap();
    assert_eq!((summary.steps_done, summary.total_steps), (8, 8));
    assert!(run.join("config.json").is_file());
    assert!(run.join("loss_curves.png").is_file());
    assert!(run.join("metrics.csv").is_file());
    let straight = read_metrics(&run).unwrap();
    assert_eq!(straight.len(), 8);
    assert!(
        straight
            .iter()
            .all(|r| r.loss.total.is_finite() && !r.skipped)
    );
    assert!(
        straight
            .iter()
            .all(|r| r.loss.depth.is_some() && r.loss.pose.is_some())
    );
    // A second fresh run into the same directory is refused.
    let err = train(&full, &run, &options(false, None)).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");

    // Interrupted after 5 steps, then resumed: the same losses, bit for bit.
    let interrupted = dir.0.join("interrupted");
    let s = train(&full, &interrupted, &options(false, Some(5))).unwrap();
    assert_eq!(s.steps_done, 5);
    assert!(!interrupted.join("loss_curves.png").exists());
    let s = train(&full, &interrupted, &options(true, None)).unwrap();
    assert_eq!(s.steps_done, 8);
    let resumed = read_metrics(&interrupted).unwrap();
    assert_eq!(resumed.len(), 8);
    for (a, b) in straight.iter().zip(&resumed) {
        assert_eq!(a.step, b.step);
        assert_eq!(a.loss, b.loss, "step {}: resumed losses differ", a.step);
    }

    // The LBS-only baseline beside it, then the evaluation of both.
    let baseline = tiny_config(&data, ModelVariant::Baseline, 1);
    train(&baseline, &run.join("baseline"), &options(false, None)).unwrap();
    let obj_dir = dir.0.join("objs");
    // One comparison render per model, on the CPU, 4 samples per pass.
    let eval_options = |split, obj_dir, test_time_ablations| EvalOptions {
        backend: BackendKind::Cpu,
        data: None,
        subject: None,
        renders: 1,
        obj_dir,
        batch_size: 4,
        progress: false,
        test_time_ablations,
        split,
    };
    let report = run_eval(
        &run,
        &eval_options(
            EvalSplit::Test,
            Some(obj_dir.clone()),
            vec![TestTimeAblation::AllCorrectives],
        ),
    )
    .unwrap();
    for name in [FULL_MODEL, BASELINE_MODEL] {
        let m = &report.models[name];
        assert_eq!(
            (m.samples, m.frames),
            (6, 2),
            "{name}: 2 test frames x 3 cameras"
        );
        for (what, v) in [
            ("p", m.p_err_mm),
            ("m", m.m_err_mm),
            ("m rev", m.m_err_reverse_mm),
            ("v", m.v_err_mm),
        ] {
            let v = v.unwrap_or_else(|| panic!("{name}: {what}_err missing"));
            assert!(
                v.is_finite() && v > 0.0 && v < 200.0,
                "{name} {what}_err = {v}"
            );
        }
        // The surface error never exceeds the exact per-vertex error.
        assert!(m.m_err_mm.unwrap() <= m.v_err_mm.unwrap() + 1e-9);
    }
    // The test-time ablation: the full run's encoder on the plain template.
    let ablated = &report.models["full_without_correctives"];
    assert_eq!((ablated.samples, ablated.frames), (6, 2));
    // On the ground-truth pose its decoder half is the template, exactly as
    // the baseline's, while the full model's own correctives move the mesh.
    let stripped = &report.models["full_without_correctives_gt_pose"];
    let template = &report.models["baseline_gt_pose"];
    let full_gt = &report.models["full_gt_pose"];
    for (a, b) in [
        (stripped.p_err_mm, template.p_err_mm),
        (stripped.m_err_mm, template.m_err_mm),
        (stripped.v_err_mm, template.v_err_mm),
    ] {
        let (a, b) = (a.unwrap(), b.unwrap());
        assert!((a - b).abs() <= 1e-9 * b, "{a} vs {b}");
    }
    assert_ne!(full_gt.v_err_mm, template.v_err_mm);
    // report.json reads back (serde_json's float parsing may differ in the last bit).
    let back = EvalReport::read(&run.join("report.json")).unwrap();
    for (name, m) in &report.models {
        let b = &back.models[name];
        assert_eq!((b.samples, b.frames), (m.samples, m.frames));
        assert!((b.p_err_mm.unwrap() - m.p_err_mm.unwrap()).abs() < 1e-9);
        assert!((b.m_err_mm.unwrap() - m.m_err_mm.unwrap()).abs() < 1e-9);
    }
    assert!(run.join("report.md").is_file());
    let pngs = std::fs::read_dir(&run)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with("compare_")
        })
        .count();
    assert_eq!(
        pngs, 3,
        "one comparison per model: full, its ablation, baseline"
    );
    assert_eq!(std::fs::read_dir(&obj_dir).unwrap().count(), 3 * 6);

    // The training split goes to its own report and leaves report.json alone.
    let test_json = std::fs::read(run.join("report.json")).unwrap();
    let train_report = run_eval(&run, &eval_options(EvalSplit::Train, None, vec![])).unwrap();
    assert_eq!(std::fs::read(run.join("report.json")).unwrap(), test_json);
    assert_eq!(train_report.split, "train");
    let back = EvalReport::read(&run.join("report_train.json")).unwrap();
    assert_eq!(back.split, "train");
    assert!(run.join("report_train.md").is_file());
    // Its renders carry the split in their names, beside the test ones.
    let names: Vec<String> = std::fs::read_dir(&run)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    for model in [FULL_MODEL, BASELINE_MODEL] {
        let prefix = format!("compare_train_{model}_");
        assert!(
            names.iter().any(|n| n.starts_with(&prefix)),
            "{prefix} in {names:?}"
        );
    }
    let train_frames = 3;
    for name in [FULL_MODEL, BASELINE_MODEL] {
        let m = &train_report.models[name];
        assert_eq!(
            (m.samples, m.frames),
            (3 * train_frames, train_frames),
            "{name}: training frames x 3 cameras"
        );
        assert!(m.p_err_mm.unwrap().is_finite());
    }

    // Inference on one input image.
    let image = std::fs::read_dir(data.join("images/subject_1/test_wave"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let image = std::fs::read_dir(&image)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let out = dir.0.join("infer.obj");
    let o = run_infer(&run, &image, &out, BackendKind::Cpu).unwrap();
    assert_eq!(o.theta.len(), 28);
    assert!(o.theta.iter().all(|t| t.abs() < std::f64::consts::PI));
    let text = std::fs::read_to_string(&out).unwrap();
    let nv = HandModel::load(&bundled_low_res_hand_model_dir())
        .unwrap()
        .rig_data()
        .template_vertices
        .len();
    assert_eq!(text.lines().filter(|l| l.starts_with("v ")).count(), nv);
    assert!(out.with_extension("json").is_file());
}

//! The texture stage end to end on a tiny textured capture: a staged run
//! fine-tuned with the texture consistency loss, its report, the output run
//! (the source's encoder, a new decoder) evaluated, resume and refusals.
//! Its own test binary: training seeds the backend's global generator, so
//! it must not run beside another training test in one process.

use dhm_model::HandModel;
use dhm_tests::tiny_staged_config;
use dhm_train::backend::BackendKind;
use dhm_train::checkpoint::{latest_checkpoint, load_model};
use dhm_train::eval_cmd::{EvalOptions, EvalSplit, run_eval};
use dhm_train::report::FULL_MODEL;
use dhm_train::run_setup::template_weights;
use dhm_train::train_cmd::{read_metrics, train};

fn host(t: burn::tensor::Tensor<3>) -> Vec<f32> {
    t.try_into_vec_as::<f32>().unwrap()
}

#[test]
fn the_texture_stage_fine_tunes_the_subject_model_and_reports_before_and_after() {
    use dhm_train::texture_stage::{
        TEXTURE_DIR, TEXTURE_REPORT_JSON, TextureReport, TextureStageConfig, TextureStageOptions,
        TextureStagePreset, train_texture,
    };
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    dhm_tests::tiny_textured_capture(&data);
    let config = tiny_staged_config(&data, 1);
    let run = dir.path().join("run");
    train(&config, &run, &dhm_tests::cpu_train_options(false, None)).unwrap();
    let stage = TextureStageConfig {
        steps: 4,
        batch_frames: 2,
        views: 2,
        view_size: 64,
        texture_size: 64,
        lr_milestones: vec![3],
        checkpoint_every: 2,
        learning_rate: 1e-3,
        ..TextureStageConfig::preset(TextureStagePreset::Default, 3)
    };
    let out = dir.path().join("texture");
    let opts = TextureStageOptions {
        from: run.clone(),
        out: out.clone(),
        config: stage.clone(),
        backend: BackendKind::Cpu,
        resume: false,
        progress: false,
    };
    let report = train_texture(&opts).unwrap();
    let rows = read_metrics(&out.join(TEXTURE_DIR)).unwrap();
    assert_eq!(rows.len(), 4);
    assert!(rows.iter().all(
        |r| r.loss.texture.is_some_and(|t| t.is_finite() && t > 0.0) && r.loss.depth.is_some()
    ));
    for m in [&report.before, &report.after] {
        assert!(
            m.texels > 0 && m.texel_spread.is_finite() && m.texel_spread > 0.0,
            "{m:?}"
        );
        assert!(m.tangential_drift_mm.is_finite() && m.v_err_mm >= m.tangential_drift_mm);
    }
    let read: TextureReport =
        serde_json::from_str(&std::fs::read_to_string(out.join(TEXTURE_REPORT_JSON)).unwrap())
            .unwrap();
    // serde_json's float parsing may differ in the last ulp.
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(1.0);
    assert_eq!(read.frames, report.frames);
    assert!(close(read.after.v_err_mm, report.after.v_err_mm));
    assert!(close(read.before.texel_spread, report.before.texel_spread));
    for png in [
        "texture_reference.png",
        "texture_spread_before.png",
        "texture_spread_after.png",
    ] {
        assert!(out.join(png).is_file(), "{png}");
    }
    // The output is a run: the source's encoder, a changed decoder.
    let hm = HandModel::load(&config.hand_model_dir).unwrap();
    let device = burn::tensor::Device::flex();
    let init = || config.network.init(&template_weights(&hm), &device);
    let source = load_model(&latest_checkpoint(&run).unwrap().unwrap(), init()).unwrap();
    let tuned = load_model(&latest_checkpoint(&out).unwrap().unwrap(), init()).unwrap();
    let (a, b) = (
        source.decoder.identity_correctives(),
        tuned.decoder.identity_correctives(),
    );
    assert_ne!(
        host(a.identity_vertex.unwrap()),
        host(b.identity_vertex.unwrap())
    );
    let flat = |m: &dhm_model::DeepHandMesh| {
        let x = burn::tensor::Tensor::<4>::ones([1, 3, 64, 64], &device).mul_scalar(0.5);
        m.encoder.forward(x).try_into_vec_as::<f32>().unwrap()
    };
    assert_eq!(flat(&source), flat(&tuned));
    let eval = run_eval(
        &out,
        &EvalOptions {
            backend: BackendKind::Cpu,
            data: None,
            subject: None,
            renders: 0,
            obj_dir: None,
            batch_size: 4,
            progress: false,
            test_time_ablations: Vec::new(),
            split: EvalSplit::Test,
        },
    )
    .unwrap();
    assert!(eval.models[FULL_MODEL].p_err_mm.is_some_and(f64::is_finite));
    // Resuming a finished stage changes nothing; other settings are refused.
    let again = train_texture(&TextureStageOptions {
        resume: true,
        ..opts.clone()
    })
    .unwrap();
    assert_eq!(again, report);
    let other = train_texture(&TextureStageOptions {
        resume: true,
        config: TextureStageConfig { steps: 5, ..stage },
        ..opts.clone()
    })
    .unwrap_err();
    assert!(other.to_string().contains("other settings"), "{other}");
    // Without --resume an existing stage is not overwritten.
    let e = train_texture(&opts).unwrap_err();
    assert!(e.to_string().contains("--resume"), "{e}");
}

//! Cross-identity end to end on a tiny capture of three subjects: one
//! decoder with learned codes on two of them (files, report, exact resume,
//! refusals), a code fitted to the third with the decoder frozen, and the
//! fitted identity exported as a hand model.
//! Its own test binary: training seeds the backend's global generator, so
//! it must not run beside another training test in one process.

use std::path::Path;

use dhm_data::synth::{PoseLibrary, SequenceSpec, SynthConfig, synthesize_subjects};
use dhm_tests::tiny_staged_config;
use dhm_train::backend::BackendKind;
use dhm_train::cross_identity::{
    CODES_JSON, FitIdentityOptions, IDENTITIES_DIR, IdentitiesFile, IdentityCodes,
    IdentityRunOptions, MEAN_CODE_ROW, OWN_CODE_ROW, TEMPLATE_ROW, fit_identity,
    identity_space_png, train_identities,
};
use dhm_train::loaded_run::LoadedRun;
use dhm_train::train_cmd::read_metrics;

fn three_subjects(root: &Path) {
    let lib = PoseLibrary::bundled().unwrap();
    let c = SynthConfig::small(
        1,
        21,
        3,
        vec![SequenceSpec::new(
            "train_mix",
            &["neutral_relaxed", "fist"],
            3,
        )],
        vec![SequenceSpec::new("test_wave", &["five_spread"], 2)],
    );
    synthesize_subjects(&c, 3, &lib, root).unwrap();
}

fn options(resume: bool, stop_after: Option<u64>) -> IdentityRunOptions {
    IdentityRunOptions {
        backend: BackendKind::Cpu,
        resume,
        progress: false,
        stop_after,
    }
}

#[test]
fn one_decoder_learns_codes_and_a_new_subject_is_fitted_from_few_frames() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    three_subjects(&data);
    let config = tiny_staged_config(&data, 1);
    // 2 subjects x 4 IK steps + 2 x 3 joint steps.
    let run = dir.path().join("cross");
    let summary = train_identities(&config, &[1, 2], 3, &run, &options(false, None)).unwrap();
    assert!(summary.finished);
    assert_eq!(summary.steps, 14);
    let rows = read_metrics(&run.join(IDENTITIES_DIR)).unwrap();
    assert_eq!(rows.len(), 14);
    assert!(
        rows[8..]
            .iter()
            .all(|r| r.loss.depth.is_some() && r.loss.total.is_finite())
    );
    assert!(rows[..8].iter().all(|r| r.loss.depth.is_none()));
    let codes = IdentityCodes::read(&run.join(CODES_JSON)).unwrap();
    assert_eq!(codes.subjects, vec![1, 2]);
    // The codes started at the seeded N(0, 1) draws and were trained.
    let d = config.network.decoder.identity_dim;
    let seed = config.network.decoder.identity_seed;
    for (i, c) in codes.codes.iter().enumerate() {
        let start = dhm_model::nn::identity_code_from_seed(seed + i as u64, d);
        let moved = c
            .iter()
            .zip(&start)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(moved > 1e-4, "code {i} did not move ({moved})");
    }
    // The whole-model checkpoint holds subject 1's code.
    let loaded = LoadedRun::load_networks(&run, BackendKind::Cpu).unwrap();
    let saved: Vec<f64> = loaded
        .model
        .decoder
        .identity_code()
        .into_data()
        .try_into_vec_as::<f64>()
        .unwrap();
    for (a, b) in saved.iter().zip(&codes.codes[0]) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
    let report = summary.report.expect("the studio has ground truth");
    for s in [1, 2] {
        for m in [TEMPLATE_ROW, MEAN_CODE_ROW, OWN_CODE_ROW] {
            let r = report.row(s, m).unwrap_or_else(|| panic!("{s} {m}"));
            assert!(
                r.p_err_mm.is_some_and(f64::is_finite) && r.frames == 2,
                "{r:?}"
            );
            assert!(r.m_err_mm.is_some() && r.v_err_mm.is_some(), "{r:?}");
        }
    }
    assert!(run.join("identity_report.md").is_file());
    let png = dir.path().join("space.png");
    identity_space_png(&run, &png, BackendKind::Cpu).unwrap();
    let img = image::open(&png).unwrap();
    assert!(img.height() > 2 * img.width() / 3, "three rows");

    // Stopped and resumed: the same codes, bit for bit.
    let twin = dir.path().join("twin");
    let stopped = train_identities(&config, &[1, 2], 3, &twin, &options(false, Some(10))).unwrap();
    assert!(!stopped.finished && stopped.steps == 10 && stopped.report.is_none());
    let resumed = train_identities(&config, &[1, 2], 3, &twin, &options(true, None)).unwrap();
    assert!(resumed.finished);
    // (The codes are f32; JSON's float parsing may differ in the last f64 ulp.)
    let f32s =
        |c: &IdentityCodes| -> Vec<f32> { c.codes.iter().flatten().map(|&x| x as f32).collect() };
    assert_eq!(f32s(&resumed.codes), f32s(&codes));
    // Refusals: a started folder without --resume, other subjects on resume,
    // a subject twice.
    let e = train_identities(&config, &[1, 2], 3, &run, &options(false, None)).unwrap_err();
    assert!(format!("{e:#}").contains("--resume"), "{e:#}");
    let e = train_identities(&config, &[1, 3], 3, &twin, &options(true, None)).unwrap_err();
    assert!(format!("{e:#}").contains("identities.json"), "{e:#}");
    let e = train_identities(
        &config,
        &[2, 2],
        3,
        &dir.path().join("x"),
        &options(false, None),
    )
    .unwrap_err();
    assert!(format!("{e:#}").contains("twice"), "{e:#}");

    // A held-out subject's code from 2 frames, decoder frozen.
    let fitted = dir.path().join("fit3");
    let fit = |out: &Path, frames: usize| FitIdentityOptions {
        run: run.clone(),
        data: None,
        subject: 3,
        frames,
        out: out.to_path_buf(),
        steps: Some(3),
        run_options: options(false, None),
    };
    let summary = fit_identity(&fit(&fitted, 2)).unwrap();
    assert!(summary.finished);
    assert_eq!(summary.codes.subjects, vec![3]);
    let file: IdentitiesFile =
        serde_json::from_str(&std::fs::read_to_string(fitted.join("identities.json")).unwrap())
            .unwrap();
    assert_eq!(file.fitted_from.as_ref().unwrap().frames, 2);
    assert_eq!(file.schedule.decoder_lr, None);
    let report = summary.report.unwrap();
    let own = report.row(3, OWN_CODE_ROW).unwrap();
    let mean = report.row(3, MEAN_CODE_ROW).unwrap();
    assert_ne!(own.v_err_mm, mean.v_err_mm, "the fit moved the code");
    // The decoder stayed frozen: the fitted run's networks are the source's
    // but for the code.
    let source = LoadedRun::load_networks(&run, BackendKind::Cpu).unwrap();
    let target = LoadedRun::load_networks(&fitted, BackendKind::Cpu).unwrap();
    let w = |l: &LoadedRun| -> Vec<f32> {
        let code = l.model.decoder.identity_code().zeros_like();
        let c = l
            .model
            .decoder
            .with_identity_code(code)
            .identity_correctives();
        c.identity_vertex
            .unwrap()
            .into_data()
            .try_into_vec_as::<f32>()
            .unwrap()
    };
    assert_eq!(w(&source), w(&target));
    // The fitted identity exports as a hand model.
    let exported = dhm_train::export_cmd::run_export(
        &fitted,
        &dir.path().join("hand3"),
        true,
        false,
        false,
        BackendKind::Cpu,
    )
    .unwrap();
    assert!(exported.max_vertex_offset_mm > 0.0);
    // Bad requests.
    let e = fit_identity(&fit(&dir.path().join("f0"), 0)).unwrap_err();
    assert!(format!("{e:#}").contains("--frames"), "{e:#}");
    let e = fit_identity(&fit(&dir.path().join("f99"), 99)).unwrap_err();
    assert!(format!("{e:#}").contains("fewer than the 99"), "{e:#}");
    let e = fit_identity(&FitIdentityOptions {
        run: data.clone(),
        ..fit(&dir.path().join("fx"), 1)
    })
    .unwrap_err();
    assert!(
        format!("{e:#}").contains("not a cross-identity run"),
        "{e:#}"
    );
}

//! The staged schedule end to end on a tiny synthetic capture: inverse
//! kinematics and model building (no images), then the encoder against the
//! frozen decoder; exact resume inside either phase; evaluation; export of
//! the personalised model.

use dhm_model::HandModel;
use dhm_tests::{tiny_capture, tiny_staged_config};
use dhm_train::backend::BackendKind;
use dhm_train::checkpoint::{latest_checkpoint, load_model, load_module};
use dhm_train::eval_cmd::{EvalOptions, EvalSplit, run_eval};
use dhm_train::export_cmd::run_export;
use dhm_train::report::FULL_MODEL;
use dhm_train::run_setup::template_weights;
use dhm_train::staged::{FIT_DIR, FITTED_POSES, FitModel, FittedPoses};
use dhm_train::train_cmd::{TrainOptions, read_metrics, train};

fn options(resume: bool, stop_after: Option<u64>) -> TrainOptions {
    dhm_tests::cpu_train_options(resume, stop_after)
}

fn host(t: burn::tensor::Tensor<3>) -> Vec<f32> {
    t.try_into_vec_as::<f32>().unwrap()
}

#[test]
fn staged_training_builds_the_model_first_and_resumes_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_capture(&data);
    // 4 IK + 5 model-building steps, then 9 samples / batch 2 = 4 encoder steps.
    let config = tiny_staged_config(&data, 1);
    let run = dir.path().join("run");
    let s = train(&config, &run, &options(false, None)).unwrap();
    assert_eq!((s.steps_done, s.total_steps), (13, 13));
    let fit = read_metrics(&run.join(FIT_DIR)).unwrap();
    assert_eq!(fit.len(), 9);
    // IK: pose loss only, and it falls.
    assert!(fit[..4].iter().all(|r| r.loss.depth.is_none()));
    assert!(fit[3].loss.pose.unwrap() < fit[0].loss.pose.unwrap());
    // Model building: every loss.
    assert!(fit[4..].iter().all(|r| r.loss.depth.is_some()
        && r.loss.penetration.is_some()
        && r.loss.laplacian.is_some()));
    let fitted = FittedPoses::read(&run.join(FIT_DIR).join(FITTED_POSES)).unwrap();
    assert_eq!(fitted.frames.len(), 3, "one pose vector per training frame");
    assert!(fitted.frames.iter().all(|f| f.theta.len() == 28));
    assert!(fitted.ik_pose_loss.is_finite());
    // Encoder phase: pose loss and the loss towards the fitted poses.
    let enc = read_metrics(&run).unwrap();
    assert_eq!(enc.len(), 4);
    assert!(enc.iter().all(|r| r.loss.pose.is_some()
        && r.loss.depth.is_none()
        && r.theta_loss.is_some_and(f64::is_finite)));

    // The encoder phase leaves the built decoder exactly as it was.
    let hm = HandModel::load(&config.hand_model_dir).unwrap();
    let device = burn::tensor::Device::flex();
    let init = || config.network.init(&template_weights(&hm), &device);
    let fit_dir = latest_checkpoint(&run.join(FIT_DIR)).unwrap().unwrap();
    let poses =
        burn::module::Param::from_tensor(burn::tensor::Tensor::<2>::zeros([3, 28], &device));
    let built = load_module(
        &fit_dir,
        FitModel {
            model: init(),
            poses,
        },
    )
    .unwrap();
    let trained = load_model(&latest_checkpoint(&run).unwrap().unwrap(), init()).unwrap();
    let (a, b) = (
        built.model.decoder.identity_correctives(),
        trained.decoder.identity_correctives(),
    );
    assert_eq!(host(a.skeleton.unwrap()), host(b.skeleton.unwrap()));
    assert_eq!(
        host(a.identity_vertex.unwrap()),
        host(b.identity_vertex.unwrap())
    );
    // ... and the fitted poses saved are the pose vectors of that checkpoint.
    // (f32 values; serde_json's parsing of their f64 text may differ in the
    // last bit of the f64, never of the f32.)
    let table = built.poses.val().try_into_vec_as::<f32>().unwrap();
    let saved: Vec<f32> = fitted
        .frames
        .iter()
        .flat_map(|f| f.theta.iter().map(|&t| t as f32))
        .collect();
    assert_eq!(table, saved);

    // Interrupted during model building, then during the encoder phase:
    // the same losses, bit for bit.
    let other = dir.path().join("interrupted");
    let s = train(&config, &other, &options(false, Some(6))).unwrap();
    assert_eq!(s.steps_done, 6);
    assert!(!other.join(FIT_DIR).join(FITTED_POSES).exists());
    let err = train(&config, &other, &options(false, None)).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");
    let s = train(&config, &other, &options(true, Some(11))).unwrap();
    assert_eq!(s.steps_done, 11);
    let s = train(&config, &other, &options(true, None)).unwrap();
    assert_eq!(s.steps_done, 13);
    let fit_resumed = read_metrics(&other.join(FIT_DIR)).unwrap();
    let enc_resumed = read_metrics(&other).unwrap();
    assert_eq!((fit_resumed.len(), enc_resumed.len()), (9, 4));
    for (a, b) in fit
        .iter()
        .zip(&fit_resumed)
        .chain(enc.iter().zip(&enc_resumed))
    {
        assert_eq!(a.step, b.step);
        assert_eq!(a.loss, b.loss, "step {}: resumed losses differ", a.step);
        assert_eq!(a.theta_loss, b.theta_loss);
    }

    // Evaluation: the staged run is an ordinary full-model run.
    let report = run_eval(
        &run,
        &EvalOptions {
            backend: BackendKind::Cpu,
            data: None,
            subject: None,
            renders: 0,
            obj_dir: None,
            batch_size: 4,
            progress: false,
            test_time_ablations: vec![],
            split: EvalSplit::Test,
        },
    )
    .unwrap();
    assert!(report.models[FULL_MODEL].p_err_mm.unwrap().is_finite());
    assert!(report.models.contains_key("full_gt_pose"));

    // Export: a hand model in the reference format that loads.
    let out = dir.path().join("subject");
    let e = run_export(&run, &out, true, true, true, BackendKind::Cpu).unwrap();
    // An independent glTF reader takes the GLB: one mesh, every vertex.
    let glb = gltf::Gltf::from_slice(&std::fs::read(e.glb.as_ref().unwrap()).unwrap()).unwrap();
    let prim = glb.meshes().next().unwrap().primitives().next().unwrap();
    let positions = prim.get(&gltf::Semantic::Positions).unwrap();
    assert_eq!(positions.count(), hm.num_vertices());
    assert_eq!(prim.indices().unwrap().count(), 3 * hm.faces().len());
    assert!(e.pose_corrective.as_ref().unwrap().is_file());
    assert!(e.obj.as_ref().unwrap().is_file());
    let exported = HandModel::load(&out).unwrap();
    assert_eq!(exported.num_vertices(), hm.num_vertices());
    // `dhm pose` on the exported model (with its pose corrective) poses it
    // as the run's own decoder does, in the wrist frame.
    let theta: Vec<f64> = (0..28).map(|i| 0.05 * i as f64 - 0.6).collect();
    let request = dir.path().join("pose.json");
    std::fs::write(&request, serde_json::json!({ "theta": theta }).to_string()).unwrap();
    let response = dir.path().join("posed.json");
    dhm_train::pose_cmd::run_pose(
        &out,
        &request,
        &response,
        None,
        &device,
        burn::tensor::DType::F64,
    )
    .unwrap();
    let posed: dhm_train::pose_cmd::PoseResponse =
        serde_json::from_str(&std::fs::read_to_string(&response).unwrap()).unwrap();
    let rig = hm.rig(&device, burn::tensor::DType::F32);
    let t = burn::tensor::Tensor::<2>::from_data(
        burn::tensor::TensorData::new(theta.iter().map(|&x| x as f32).collect::<Vec<_>>(), [1, 28]),
        &device,
    );
    let pred = trained.decode(
        &rig,
        t,
        dhm_skin::RootMode::Identity,
        dhm_skin::Kernels::Tensor,
        None,
    );
    let want = pred.hand.vertices.try_into_vec_as::<f64>().unwrap();
    let worst = posed
        .vertices
        .iter()
        .flatten()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        worst < 1e-2,
        "dhm pose on the export is {worst} mm off the run's decoder (f32)"
    );
    // A folder that is not a run says so.
    let err = run_export(&data, &out, false, false, false, BackendKind::Cpu).unwrap_err();
    assert!(err.to_string().contains("not a run directory"), "{err}");
}

//! `dhm render` end to end: a posed bundled hand in world space, a reference
//! KRT file with two colour cameras and one other, reference-format depth
//! pickles read back with our reader, depth at a fingertip near the joint.

use burn::tensor::{DType, Device};
use dhm_data::krt::{KrtReadConfig, read_krt};
use dhm_data::pickle::read_depth_map;
use dhm_data::synth::camera_from_calibration;
use dhm_model::{HandModel, bundled_hand_model_dir};
use dhm_skin::reference::{RootF64, pose_hand_f64};
use dhm_train::render_cmd::run_render;

fn krt_block(name: &str, r: [[f64; 3]; 3], campos: [f64; 3]) -> String {
    let t: Vec<f64> = (0..3)
        .map(|i| -(r[i][0] * campos[0] + r[i][1] * campos[1] + r[i][2] * campos[2]))
        .collect();
    format!(
        "{name}\n600 0 167\n0 600 256\n0 0 1\n0 0 0 0 0\n{} {} {} {}\n{} {} {} {}\n{} {} {} {}\n\n",
        r[0][0],
        r[0][1],
        r[0][2],
        t[0],
        r[1][0],
        r[1][1],
        r[1][2],
        t[1],
        r[2][0],
        r[2][1],
        r[2][2],
        t[2]
    )
}

#[test]
fn render_writes_reference_depth_maps_that_match_the_pose() {
    let model = HandModel::load(&bundled_hand_model_dir()).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    // Place the hand (its joints' centroid) 500 mm in front of camera 400001.
    let rest = model.rig_data().rest_joint_positions();
    let mut c = [0.0; 3];
    for p in &rest {
        for i in 0..3 {
            c[i] += p[i] / rest.len() as f64;
        }
    }
    let targets: Vec<[f64; 3]> = rest
        .iter()
        .map(|p| [p[0] - c[0], p[1] - c[1], p[2] - c[2] + 500.0])
        .collect();
    let euler = vec![[0.0; 3]; 22];
    std::fs::write(
        dir.join("pose.json"),
        serde_json::json!({ "euler": euler, "target_joints": targets }).to_string(),
    )
    .unwrap();
    let krt = [
        krt_block(
            "400001",
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            [0.0, 0.0, 0.0],
        ),
        krt_block(
            "500001",
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            [0.0, 0.0, 0.0],
        ),
        krt_block(
            "400002",
            [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]],
            [500.0, 0.0, 500.0],
        ),
    ]
    .concat();
    std::fs::write(dir.join("KRT_512"), krt).unwrap();
    let out = dir.join("renders");
    let views = run_render(
        &bundled_hand_model_dir(),
        &dir.join("pose.json"),
        &dir.join("KRT_512"),
        &out,
        (334, 512),
        &Device::flex(),
        DType::F64,
    )
    .unwrap();
    assert_eq!(
        views.iter().map(|v| v.camera.as_str()).collect::<Vec<_>>(),
        ["400001", "400002"],
        "only colour cameras"
    );
    let posed = pose_hand_f64(
        model.rig_data(),
        &euler,
        &vec![[0.0; 3]; 22],
        None,
        &RootF64::Aligned(targets),
    );
    let cams = read_krt(&dir.join("KRT_512"), &KrtReadConfig::default())
        .unwrap()
        .cameras;
    for (view, calib) in views.iter().zip(&cams) {
        assert!(
            view.covered_pixels > 2000,
            "camera {} sees the hand: {} pixels",
            view.camera,
            view.covered_pixels
        );
        let map = read_depth_map(&out.join(format!("depthmap{}.pkl", view.camera))).unwrap();
        assert_eq!((map.width, map.height), (334, 512));
        assert!(out.join(format!("depth{}.png", view.camera)).exists());
        // At the pixels of a few joints, the rendered depth is the nearest mesh
        // surface: compare with the nearest vertex projecting within 2.5 px
        // (vertex spacing is about 2 px here) and check it is in front of the joint.
        let cam = camera_from_calibration(calib);
        let projected: Vec<(f64, f64, f64)> =
            posed.vertices.iter().map(|p| cam.project(*p)).collect();
        for joint in [10usize, 14, 6, 21] {
            let (u, v, z) = cam.project(posed.joints[joint]);
            let (i, j) = (u.round(), v.round());
            let d = map.at(i as usize, j as usize) as f64;
            let nearest = projected
                .iter()
                .filter(|(pu, pv, _)| (pu - i).hypot(pv - j) < 2.5)
                .map(|p| p.2)
                .fold(f64::INFINITY, f64::min);
            assert!(
                d > 0.0 && d <= z + 1e-3,
                "camera {} joint {joint}: depth {d}, joint z {z}",
                view.camera
            );
            assert!(
                (d - nearest).abs() < 4.0,
                "camera {} joint {joint}: depth {d}, nearest vertex z {nearest}",
                view.camera
            );
        }
    }
}

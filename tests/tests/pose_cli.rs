//! `dhm pose` end to end on the bundled template: agreement with the f64
//! reference pipeline, OBJ output, and clear errors for bad input files.

use std::path::PathBuf;

use burn::tensor::{DType, Device};
use dhm_model::{HandModel, bundled_hand_model_dir};
use dhm_skin::reference::{RootF64, euler_from_theta_f64, pose_hand_f64};
use dhm_train::pose_cmd::{PoseResponse, run_pose};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dhm-pose-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn theta() -> Vec<f64> {
    (0..28)
        .map(|k| 0.05 * ((k * 7 % 11) as f64 - 5.0))
        .collect()
}

#[test]
fn pose_matches_the_f64_reference_to_a_micrometre() {
    let model = HandModel::load(&bundled_hand_model_dir()).expect("bundled model loads");
    let dir = scratch("ref");
    let rest = model.rig_data().rest_joint_positions();
    // Targets: the rest joints shifted and turned, so the Kabsch root is non-trivial.
    let (s, c) = (0.3f64.sin(), 0.3f64.cos());
    let targets: Vec<[f64; 3]> = rest
        .iter()
        .map(|p| {
            [
                c * p[0] - s * p[1] + 40.0,
                s * p[0] + c * p[1] - 12.0,
                p[2] + 300.0,
            ]
        })
        .collect();
    let ds: Vec<[f64; 3]> = (0..22)
        .map(|j| [0.1 * j as f64, -0.05 * j as f64, 0.2])
        .collect();
    let input = serde_json::json!({ "theta": theta(), "skeleton_corrective": ds, "target_joints": targets });
    std::fs::write(dir.join("in.json"), input.to_string()).unwrap();
    run_pose(
        &bundled_hand_model_dir(),
        &dir.join("in.json"),
        &dir.join("out.json"),
        Some(&dir.join("posed.obj")),
        &Device::flex(),
        DType::F64,
    )
    .expect("dhm pose runs");
    let out: PoseResponse =
        serde_json::from_slice(&std::fs::read(dir.join("out.json")).unwrap()).unwrap();
    let reference = pose_hand_f64(
        model.rig_data(),
        &euler_from_theta_f64(&theta()),
        &ds,
        None,
        &RootF64::Aligned(targets),
    );
    assert_eq!(out.vertices.len(), model.num_vertices());
    let max_err = out
        .vertices
        .iter()
        .zip(&reference.vertices)
        .chain(out.joints.iter().zip(&reference.joints))
        .flat_map(|(a, b)| (0..3).map(move |i| (a[i] - b[i]).abs()))
        .fold(0.0f64, f64::max);
    assert!(
        max_err < 1e-3,
        "max deviation from the f64 reference {max_err} mm (limit 1e-3 mm)"
    );
    let obj = std::fs::read_to_string(dir.join("posed.obj")).unwrap();
    assert_eq!(
        obj.lines().filter(|l| l.starts_with("v ")).count(),
        model.num_vertices()
    );
    assert_eq!(
        obj.lines().filter(|l| l.starts_with("f ")).count(),
        model.faces().len()
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_input_files_give_errors_naming_file_and_field() {
    let dir = scratch("bad");
    let cases = [
        ("{\"theta\": [1, 2", "in.json:1:"),
        ("{\"theta\": [0.0, 1.0]}", "field `theta` has 2 values"),
        ("{\"euler\": [[0,0,0]]}", "field `euler` has 1 rows"),
        ("{}", "exactly one of the fields `theta` or `euler`"),
        (
            "{\"theta\": [0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0], \"joint_valid\": [1]}",
            "`joint_valid` needs `target_joints`",
        ),
        (
            "{\"theta\": [0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0], \"vertex_offset\": [[0,0,0]]}",
            "field `vertex_offset` has 1 rows",
        ),
        ("{\"thetta\": []}", "unknown field `thetta`"),
    ];
    for (text, expected) in cases {
        std::fs::write(dir.join("in.json"), text).unwrap();
        let err = run_pose(
            &bundled_hand_model_dir(),
            &dir.join("in.json"),
            &dir.join("out.json"),
            None,
            &Device::flex(),
            DType::F64,
        )
        .expect_err("bad input must fail");
        let msg = format!("{err:#}");
        assert!(
            msg.contains(expected) && msg.contains("in.json"),
            "for {text:?}: got {msg:?}, wanted {expected:?}"
        );
        assert!(!dir.join("out.json").exists(), "no output written on error");
    }
    let err = run_pose(
        &dir.join("no-such-model"),
        &dir.join("in.json"),
        &dir.join("out.json"),
        None,
        &Device::flex(),
        DType::F64,
    )
    .unwrap_err();
    assert!(format!("{err:#}").contains("no-such-model"), "{err:#}");
    std::fs::remove_dir_all(&dir).unwrap();
}

//! wgpu correctness smoke test (feature `wgpu`; on a machine without a GPU it
//! runs on Mesa's lavapipe software Vulkan driver): the same pose on wgpu and
//! on flex, forward and gradients.
#![cfg(feature = "wgpu")]

use burn::tensor::{DType, Device, DeviceKind, Tensor, TensorData};
use dhm_model::{HandModel, bundled_low_res_hand_model_dir};
use dhm_skin::{PoseInput, RootMode, euler_from_theta, pose_hand};

fn pose(device: &Device, model: &HandModel) -> (Vec<f32>, Vec<f32>) {
    let rig = model.rig(device, DType::F32);
    let theta: Vec<f32> = (0..28).map(|k| 0.04 * (k as f32 - 14.0)).collect();
    let theta = Tensor::<2>::from_data(TensorData::new(theta, [1, 28]), device).require_grad();
    let out = pose_hand(
        &rig,
        PoseInput {
            euler: euler_from_theta(theta.clone()),
            skeleton_corrective: None,
            vertex_offset: None,
            skinning_weights: None,
            root: RootMode::Rest,
        },
    );
    let v = out.vertices.clone().try_into_vec_as::<f32>().unwrap();
    let g = out.vertices.sum().backward();
    (v, theta.grad(&g).unwrap().try_into_vec_as::<f32>().unwrap())
}

#[test]
fn wgpu_pose_matches_flex() {
    let model = HandModel::load(&bundled_low_res_hand_model_dir()).unwrap();
    let (v_cpu, g_cpu) = pose(&Device::flex().autodiff(), &model);
    let (v_gpu, g_gpu) = pose(&Device::wgpu(DeviceKind::DefaultDevice).autodiff(), &model);
    let dv = v_cpu
        .iter()
        .zip(&v_gpu)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(
        dv < 1e-2,
        "vertices differ by {dv} mm between flex and wgpu"
    );
    for (a, b) in g_cpu.iter().zip(&g_gpu) {
        assert!(
            (a - b).abs() <= 1e-2 * (1.0 + a.abs()),
            "theta gradient {a} (flex) vs {b} (wgpu)"
        );
    }
}

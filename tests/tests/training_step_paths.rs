//! The training step's fast gradient path (`step_losses` + `StepBackward`:
//! host LBS behind a graph cut, hand-written vertex-corrective backward,
//! host-pass rigid penetration, the encoder's backbone on the host kernels)
//! against the plain one (tensor LBS and one
//! autodiff backward through everything): the same loss and the same
//! gradient for every parameter of encoder and decoder, on the bundled
//! 12.5k-vertex hand with all four losses.

use burn::module::{ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{DType, Device, Tensor, TensorData};
use dhm_losses::{CorrectiveInputs, DeepHandMeshLoss, LossInputs, PoseTarget};
use dhm_model::{HandModel, bundled_hand_model_dir};
use dhm_raster::RasterConfig;
use dhm_raster::{Camera, Faces};
use dhm_skin::rng::SplitMix64;
use dhm_skin::{Kernels, RootMode};
use dhm_train::mesh_view::look_at_camera;
use dhm_train::run_config::{ModelVariant, RunConfig, TrainPreset};
use dhm_train::step::{
    DepthInputs, StepInputs, StepTimes, TrainedPart, depth_pixel_sum, step_losses,
};

const B: usize = 2;
const VIEWS: usize = 2;
const W: u32 = 40;
const H: u32 = 32;

/// Compares the gradients of every float parameter between two sets.
struct Compare<'a> {
    want: &'a GradientsParams,
    got: &'a GradientsParams,
    compared: usize,
    worst: f64,
}

impl ModuleVisitor for Compare<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let (want, got) = (self.want.get::<D>(param.id), self.got.get::<D>(param.id));
        let (want, got) = match (want, got) {
            (None, None) => return,
            (Some(w), Some(g)) => (w, g),
            (w, _) => panic!(
                "parameter {:?}: gradient only on the {} path",
                param.id,
                if w.is_some() { "plain" } else { "fast" }
            ),
        };
        let host = |t: Tensor<D>| t.into_data().try_into_vec_as::<f64>().unwrap();
        let (want, got) = (host(want), host(got));
        assert_eq!(want.len(), got.len());
        let scale = want.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(scale > 0.0, "parameter {:?}: zero gradient", param.id);
        let err = want
            .iter()
            .zip(&got)
            .map(|(w, g)| (w - g).abs())
            .fold(0.0, f64::max)
            / scale;
        assert!(
            err < 2e-3,
            "parameter {:?}: relative error {err:e}",
            param.id
        );
        self.worst = self.worst.max(err);
        self.compared += 1;
    }
}

/// Without and with the correctives' L2 regulariser, one after the other
/// in one test: the models are drawn from the backend's global generator,
/// which two tests running at once would share in an unknown order.
#[test]
fn fast_training_step_gradients_equal_the_plain_backward() {
    fast_and_plain_paths_agree(None);
    fast_and_plain_paths_agree(Some(0.05));
}

/// The comparison, with the correctives' L2 regulariser at weight
/// `corrective_l2` when given.
fn fast_and_plain_paths_agree(corrective_l2: Option<f64>) {
    let hm = HandModel::load(&bundled_hand_model_dir()).unwrap();
    let nv = hm.num_vertices();
    let device = Device::flex().autodiff();
    let mut config = RunConfig::preset_without_data(TrainPreset::Default, ModelVariant::Full, nv);
    if let Some(w) = corrective_l2 {
        config.losses.corrective_l2.term = dhm_losses::Term::Enabled;
        config.losses.corrective_l2.weight = w;
    }
    let rig = hm.rig(&device, DType::F32);
    let faces = Faces::new(hm.faces().to_vec(), nv).unwrap();
    let losses =
        DeepHandMeshLoss::new(hm.parents(), hm.segmentation(), hm.faces(), &config.losses).unwrap();
    let weights = dhm_train::run_setup::template_weights(&hm);
    device.seed(3);
    // Larger decoder weights than the N(0, 0.01) init, so that the
    // correctives move the mesh by millimetres and the ReLUs split.
    let mut network = config.network.clone();
    network.decoder.init_std = 0.05;
    let model = network.init(&weights, &device);

    let mut rng = SplitMix64::new(4);
    let input = config.examples.input;
    let pixels: Vec<f32> = (0..B * 3 * (input.width * input.height) as usize)
        .map(|_| rng.uniform(0.0, 1.0) as f32)
        .collect();
    let images = Tensor::<4>::from_data(
        TensorData::new(pixels, [B, 3, input.height as usize, input.width as usize]),
        (&device, DType::F32),
    );
    let rest = hm.rig_data().rest_joint_positions();
    let joints: Vec<f32> = (0..B)
        .flat_map(|b| {
            let shift = 20.0 * b as f64;
            rest.iter()
                .flat_map(move |p| [p[0] + 30.0 + shift, p[1] - 5.0, p[2] + 2.0])
                .map(|x| x as f32)
        })
        .collect();
    let target = Tensor::<3>::from_data(TensorData::new(joints, [B, 22, 3]), (&device, DType::F32));
    let valid = Tensor::<2>::ones([B, 22], (&device, DType::F32));
    let centre = [rest[0][0] + 30.0, rest[0][1], rest[0][2]];
    let cameras: Vec<Vec<Camera>> = (0..B)
        .map(|_| {
            (0..VIEWS)
                .map(|k| look_at_camera(centre, 450.0, 150.0 * k as f64, 15.0, W, H, 35.0).unwrap())
                .collect()
        })
        .collect();
    let depth_target = vec![452.0f32; B * VIEWS * (W * H) as usize];
    let raster = RasterConfig::default();
    let beta = config.losses.depth.beta_mm;

    // The plain path: tensor LBS, one backward through everything.
    let theta = model.encoder.forward(images.clone());
    let pred = model.decode(
        &rig,
        theta,
        RootMode::Aligned {
            target_joints: target.clone(),
            joint_weights: Some(valid.clone()),
        },
        Kernels::Tensor,
        None,
    );
    let depth = depth_pixel_sum(
        pred.hand.vertices.clone(),
        &faces,
        &cameras,
        &raster,
        &depth_target,
        beta,
    );
    let plain = losses
        .forward(LossInputs {
            joints: pred.hand.joints.clone(),
            verts: pred.hand.vertices.clone(),
            rest_joints: pred.hand.rest_joints(),
            rest_verts: pred.hand.rest_pose_vertices(&rig),
            pose: Some(PoseTarget {
                joints: target.clone(),
                valid: valid.clone(),
            }),
            depth: Some(depth),
            vertex_corrective: None,
            correctives: Some(CorrectiveInputs {
                skeleton: pred.correctives.skeleton.clone(),
                identity_vertex: pred.correctives.identity_vertex.clone(),
                pose_vertex: pred.correctives.pose_vertex.clone(),
            }),
        })
        .unwrap();
    let plain_values = plain.values();
    let want = GradientsParams::from_grads(plain.total.backward(), &model);

    // The fast path the trainer runs, the encoder's backbone on the host
    // kernels.
    let (theta, backbone) = model.encoder.forward_with(images, Kernels::Host);
    assert!(
        backbone.is_host(),
        "f32 images on the CPU take the host kernels"
    );
    let inputs = StepInputs {
        rig: &rig,
        losses: &losses,
        joints: target,
        valid,
        depth: Some(DepthInputs {
            faces: &faces,
            cameras: &cameras,
            raster: &raster,
            target: &depth_target,
            beta_mm: beta,
        }),
        skinning: Kernels::Host,
    };
    let (terms, backward) = step_losses(&model, theta, &inputs, &mut StepTimes::default()).unwrap();
    let backward = backward.with_backbone(backbone);
    let fast_values = terms.values();
    let split = backward.gradients(&terms.total, &model, TrainedPart::Whole);
    let mut got = split.encoder;
    let decoder = split.decoder.expect("the decoder trains");
    let skeleton = split
        .skeleton
        .expect("the skeleton corrective has its own gradients");
    // Merge the two sets (disjoint parameters) for the comparison.
    struct Merge<'a>(&'a mut GradientsParams, GradientsParams);
    impl ModuleVisitor for Merge<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.1.remove::<D>(param.id) {
                self.0.register::<D>(param.id, g);
            }
        }
    }
    burn::module::Module::visit(&model.decoder, &mut Merge(&mut got, decoder));
    // The skeleton corrective's gradients are only in its own set: merging
    // it adds parameters that the decoder's set did not hold.
    let before = got.len();
    burn::module::Module::visit(&model.decoder, &mut Merge(&mut got, skeleton));
    assert_eq!(got.len(), before + 4, "skeleton fc1/fc2 weight and bias");

    for (name, a, b) in [
        ("total", Some(plain_values.total), Some(fast_values.total)),
        ("pose", plain_values.pose, fast_values.pose),
        ("depth", plain_values.depth, fast_values.depth),
        (
            "penetration",
            plain_values.penetration,
            fast_values.penetration,
        ),
        ("laplacian", plain_values.laplacian, fast_values.laplacian),
        (
            "corrective_l2",
            plain_values.corrective_l2.or(Some(0.0)),
            fast_values.corrective_l2.or(Some(0.0)),
        ),
    ] {
        let (a, b) = (a.expect(name), b.expect(name));
        assert!(
            (a - b).abs() <= 1e-4 * a.abs().max(1e-3),
            "{name}: plain {a} vs fast {b}"
        );
    }
    assert!(plain_values.depth.unwrap() > 0.0 && plain_values.laplacian.unwrap() > 0.0);
    assert_eq!(fast_values.corrective_l2.is_some(), corrective_l2.is_some());
    if let Some(l2) = fast_values.corrective_l2 {
        assert!(l2 > 0.0, "the correctives are not zero: {l2}");
    }
    let mut compare = Compare {
        want: &want,
        got: &got,
        compared: 0,
        worst: 0.0,
    };
    burn::module::Module::visit(&model, &mut compare);
    // Encoder (ResNet + head) and the decoder's three corrective MLPs.
    assert!(
        compare.compared > 40,
        "only {} parameters compared",
        compare.compared
    );
    eprintln!(
        "{} parameter gradients compared, worst relative error {:e}",
        compare.compared, compare.worst
    );
}

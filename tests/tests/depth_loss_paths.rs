//! The depth loss formed in the renderer's host pass (what training uses)
//! against the tensor path (`render_depth` then `depth_loss`): same value
//! and same vertex gradient on the bundled hand, both reductions.

use burn::tensor::{DType, Device, Tensor, TensorData};
use dhm_losses::{DepthReduction, DepthTarget, depth_loss, depth_loss_from_pixel_sum};
use dhm_model::{HandModel, bundled_hand_model_dir};
use dhm_raster::RasterConfig;
use dhm_raster::{Camera, Faces, render_depth, render_depth_batch};
use dhm_train::mesh_view::look_at_camera;
use dhm_train::step::depth_pixel_sum;

const B: usize = 2;
const C: usize = 3;
const W: u32 = 48;
const H: u32 = 40;

fn grad_of(loss: Tensor<1>, x: &Tensor<3>) -> Vec<f32> {
    x.grad(&loss.backward())
        .expect("verts gradient")
        .into_data()
        .try_into_vec_as::<f32>()
        .unwrap()
}

#[test]
fn host_pass_depth_loss_equals_tensor_path() {
    let hm = HandModel::load(&bundled_hand_model_dir()).unwrap();
    let rest = &hm.rig_data().template_vertices;
    let nv = rest.len();
    let faces = Faces::new(hm.faces().to_vec(), nv).unwrap();
    let centroid = rest.iter().fold([0.0f64; 3], |a, p| {
        [0, 1, 2].map(|d| a[d] + p[d] / nv as f64)
    });
    // Sample b: the template shifted; the target: the same mesh inflated by
    // 2 % about its centroid (depth differences of ~0.1-2 mm, both Smooth-L1
    // branches), with every 7th target pixel missing.
    let sample = |b: usize, scale: f64| -> Vec<[f32; 3]> {
        rest.iter()
            .map(|p| {
                [0, 1, 2].map(|d| {
                    (centroid[d] + scale * (p[d] - centroid[d]) + 3.0 * b as f64 * (d as f64 - 1.0))
                        as f32
                })
            })
            .collect()
    };
    let verts: Vec<[f32; 3]> = (0..B).flat_map(|b| sample(b, 1.0)).collect();
    let target_verts: Vec<[f32; 3]> = (0..B).flat_map(|b| sample(b, 1.02)).collect();
    let cameras: Vec<Vec<Camera>> = (0..B)
        .map(|b| {
            (0..C)
                .map(|k| {
                    look_at_camera(
                        centroid,
                        450.0,
                        120.0 * k as f64 + 10.0 * b as f64,
                        20.0,
                        W,
                        H,
                        35.0,
                    )
                    .unwrap()
                })
                .collect()
        })
        .collect();
    let raster = RasterConfig::default();
    let mut target = render_depth_batch(&target_verts, &faces, &cameras, &raster);
    for (p, t) in target.iter_mut().enumerate() {
        if p % 7 == 0 {
            *t = 0.0;
        }
    }
    let covered = target.iter().filter(|&&t| t > 0.0).count();
    assert!(
        covered > 500,
        "the hand must cover the views: {covered} pixels"
    );

    let device = Device::flex().autodiff();
    let flat: Vec<f32> = verts.iter().flatten().copied().collect();
    let x0 = Tensor::<3>::from_data(TensorData::new(flat, [B, nv, 3]), (&device, DType::F32));
    let target_t = Tensor::<4>::from_data(
        TensorData::new(target.clone(), [B, C, H as usize, W as usize]),
        (&device, DType::F32),
    );
    for reduction in [DepthReduction::Reference, DepthReduction::MaskedMean] {
        let x = x0.clone().require_grad();
        let rendered = render_depth(x.clone(), &faces, &cameras, &raster);
        let tensor_loss = depth_loss(rendered, target_t.clone(), 1.0, reduction);
        let want = tensor_loss.clone().into_scalar::<f32>() as f64;
        let want_grad = grad_of(tensor_loss, &x);

        let x = x0.clone().require_grad();
        let DepthTarget::PixelSum {
            sum,
            masked,
            pixels,
        } = depth_pixel_sum(x.clone(), &faces, &cameras, &raster, &target, 1.0)
        else {
            panic!("depth_pixel_sum returns a pixel sum");
        };
        assert_eq!(pixels, B * C * (W * H) as usize);
        let host_loss = depth_loss_from_pixel_sum(sum, masked, pixels, reduction);
        let got = host_loss.clone().into_scalar::<f32>() as f64;
        let got_grad = grad_of(host_loss, &x);
        // Tolerance: the tensor path sums in f32, the host pass in f64.
        assert!(
            (got - want).abs() < 1e-5 * want.abs(),
            "{reduction:?}: host pass {got} vs tensor path {want}"
        );
        let scale = want_grad.iter().fold(0.0f32, |m, g| m.max(g.abs()));
        assert!(scale > 0.0, "{reduction:?}: non-trivial gradient expected");
        let mut nonzero = 0;
        for (i, (g, w)) in got_grad.iter().zip(&want_grad).enumerate() {
            assert!(
                (g - w).abs() <= 1e-4 * scale,
                "{reduction:?}: vertex {} coord {}: host pass {g} vs tensor path {w}",
                i / 3,
                i % 3
            );
            nonzero += (*w != 0.0) as usize;
        }
        assert!(
            nonzero > 300,
            "{reduction:?}: {nonzero} non-zero gradient entries"
        );
    }
}

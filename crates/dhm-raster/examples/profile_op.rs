//! Stage timings of the Burn depth op at training size (development aid).
//!
//! `cargo run --release -p dhm-raster --example profile_op`

use std::time::Instant;

use burn::tensor::{Device, IndexingUpdateOp, Int, Tensor, TensorData};
use dhm_raster::primitives::uv_sphere;
use dhm_raster::{Camera, Faces, Intrinsics, RasterConfig, render_depth, render_depth_batch};

fn main() {
    let (b, c, w) = (32usize, 6usize, 256u32);
    let (unit, tris) = uv_sphere(101, 125);
    let nv = unit.len();
    let faces = Faces::new(tris, nv).unwrap();
    let mut verts = Vec::new();
    for _ in 0..b {
        verts.extend(unit.iter().map(|p| [p[0] * 45.0, p[1] * 90.0, p[2] * 30.0]));
    }
    let k = Intrinsics {
        fx: 560.0,
        fy: 560.0,
        cx: 128.0,
        cy: 128.0,
    };
    let cameras: Vec<Vec<Camera>> = (0..b)
        .map(|_| {
            (0..c)
                .map(|ci| {
                    let a = ci as f64 * std::f64::consts::TAU / c as f64;
                    Camera::look_at(
                        k,
                        [450.0 * a.sin(), 60.0, -450.0 * a.cos()],
                        [0.0; 3],
                        [0.0, 1.0, 0.0],
                        w,
                        w,
                    )
                    .unwrap()
                })
                .collect()
        })
        .collect();
    let config = RasterConfig::default();
    let t = Instant::now();
    let d = render_depth_batch(&verts, &faces, &cameras, &config);
    let n = d.iter().filter(|&&x| x > 0.0).count();
    println!(
        "host forward {:?}, covered {n} ({:.1}%)",
        t.elapsed(),
        100.0 * n as f64 / d.len() as f64
    );

    let device = Device::flex().autodiff();
    let flat: Vec<f32> = verts.iter().flatten().copied().collect();
    let x = Tensor::<3>::from_data(TensorData::new(flat, [b, nv, 3]), &device).require_grad();
    let r = Tensor::<4>::from_data(
        TensorData::new(vec![0.5f32; d.len()], [b, c, 256, 256]),
        &device,
    );
    for _ in 0..2 {
        let t = Instant::now();
        let out = render_depth(x.clone(), &faces, &cameras, &config);
        let t1 = t.elapsed();
        let loss = (out * r.clone()).sum();
        let t2 = t.elapsed();
        let g = loss.backward();
        let t3 = t.elapsed();
        let _ = x.grad(&g).unwrap().into_data();
        println!(
            "op fwd {t1:?}, loss {:?}, backward {:?}, grad read {:?}",
            t2 - t1,
            t3 - t2,
            t.elapsed() - t3
        );
    }
    // Primitive costs on flex (no autodiff).
    let dev = Device::flex();
    let big = Tensor::<1>::zeros([d.len()], &dev);
    let idx: Vec<i64> = (0..n as i64).map(|i| (i * 4) % d.len() as i64).collect();
    let t = Instant::now();
    let it = Tensor::<1, Int>::from_data(TensorData::new(idx, [n]), &dev);
    println!("upload {n} i64: {:?}", t.elapsed());
    let vals = Tensor::<1>::ones([n], &dev);
    let t = Instant::now();
    let s = big
        .clone()
        .select_assign(0, it.clone(), vals, IndexingUpdateOp::Add);
    let _ = s.into_data();
    println!("select_assign N into B*C*H*W: {:?}", t.elapsed());
    let t = Instant::now();
    let s = big.clone().select(0, it.clone());
    let _ = s.into_data();
    println!("select N from B*C*H*W: {:?}", t.elapsed());
    let rows = Tensor::<2>::zeros([b * 25000, 3], &dev);
    let fr: Vec<i64> = (0..n as i64).map(|i| i % (b as i64 * 25000)).collect();
    let fr = Tensor::<1, Int>::from_data(TensorData::new(fr, [n]), &dev);
    let t = Instant::now();
    let s = rows.clone().select(0, fr.clone());
    let _ = s.clone().into_data();
    println!("select N rows of 3: {:?}", t.elapsed());
    let t = Instant::now();
    let back = rows.select_assign(0, fr, s, IndexingUpdateOp::Add);
    let _ = back.into_data();
    println!("select_assign N rows of 3: {:?}", t.elapsed());
    let t = Instant::now();
    let m = (r.clone() * r.clone()).sum().into_data();
    println!("mul+sum 12.6M: {:?} {m:?}", t.elapsed());
}

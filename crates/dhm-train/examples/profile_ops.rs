//! Timings of the flex tensor primitives and LBS formulations at the
//! decoder's sizes (B = 32, V = 12.5k, J = 22): development aid for choosing
//! formulations. `cargo run -p dhm-train --example profile_ops`

use std::time::Instant;

use burn::tensor::{Device, Distribution, Tensor};

fn time<T>(name: &str, mut f: impl FnMut() -> T) {
    let _ = f();
    let n = 5;
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(f());
    }
    println!(
        "{name:<48} {:8.2} ms",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
}

fn main() {
    dhm_train::alloc::tune_allocator_for_tensors();
    let device = Device::flex();
    let (b, v, j) = (32usize, 12500usize, 22usize);
    let u = Distribution::Uniform(-1.0, 1.0);
    let w = Tensor::<2>::random([v, j], Distribution::Uniform(0.0, 1.0), &device);
    let p = Tensor::<3>::random([b, j, 12], u, &device);
    let x = Tensor::<3>::random([b, v, 3], u, &device);
    let big = Tensor::<4>::random([b, v, 3, 4], u, &device);
    let h = Tensor::<4>::random([b, v, 1, 4], u, &device);
    time("matmul [1,V,J] x [B,J,12]", || {
        w.clone().unsqueeze_dim::<3>(0).matmul(p.clone())
    });
    time("matmul [V,J] x [J,B*12]", || {
        w.clone()
            .matmul(p.clone().swap_dims(0, 1).reshape([j, b * 12]))
    });
    let wt = w.clone().transpose().reshape([j, v]);
    let pt = p.clone().reshape([b * j, 12]);
    let _ = &pt;
    let p2 = p
        .clone()
        .swap_dims(0, 1)
        .reshape([j, b * 12])
        .transpose()
        .reshape([b * 12, j]);
    time("matmul [B*12,J] x [J,V] (transposed)", || {
        p2.clone().matmul(wt.clone())
    });
    let p3 = p.clone().swap_dims(1, 2).reshape([b, 12, j]);
    time("matmul [B,12,J] x [1,J,V]", || {
        p3.clone().matmul(wt.clone().unsqueeze_dim::<3>(0))
    });
    let w64 = w.clone().cast(burn::tensor::DType::F64);
    let p64 = p
        .clone()
        .swap_dims(0, 1)
        .reshape([j, b * 12])
        .cast(burn::tensor::DType::F64);
    time("matmul f64 [V,J] x [J,B*12]", || {
        w64.clone().matmul(p64.clone())
    });
    time("mul [B,V,3,4] * [B,V,1,4]", || big.clone() * h.clone());
    time("sum_dim(3) of [B,V,3,4]", || big.clone().sum_dim(3));
    time("cat [B,V,3] + ones -> [B,V,4]", || {
        Tensor::cat(vec![x.clone(), x.clone().ones_like().narrow(2, 0, 1)], 2)
    });
    time("add [B,V,3] + [B,V,3]", || x.clone() + x.clone());
    time("swap_dims(0,1)+reshape [B,V,3]->[V,B*3]", || {
        x.clone().swap_dims(0, 1).reshape([v, b * 3])
    });
    time("slice [B,V,3,4] -> [..,3] and [..,3..4]", || {
        (big.clone().narrow(3, 0, 3), big.clone().narrow(3, 3, 1))
    });
    // Current LBS formulation (blend, homogeneous product, sum).
    time("LBS current", || {
        let blended = w
            .clone()
            .unsqueeze_dim::<3>(0)
            .matmul(p.clone())
            .reshape([b, v, 3, 4]);
        let ones = Tensor::<3>::ones([b, v, 1], &device);
        let hom = Tensor::cat(vec![x.clone(), ones], 2).reshape([b, v, 1, 4]);
        (blended * hom).sum_dim(3).reshape([b, v, 3])
    });
    // Split: rotation blend times x (3 products) plus translation blend.
    time("LBS split columns", || {
        let pr = p.clone().reshape([b, j, 3, 4]);
        let rot = pr.clone().narrow(3, 0, 3).reshape([b, j, 9]);
        let tr = pr.narrow(3, 3, 1).reshape([b, j, 3]);
        let w3 = w.clone().unsqueeze_dim::<3>(0);
        let a = w3.clone().matmul(rot).reshape([b, v, 3, 3]);
        let t = w3.matmul(tr);
        (a * x.clone().unsqueeze_dim::<4>(2))
            .sum_dim(3)
            .reshape([b, v, 3])
            + t
    });
    // Per-component: out_i = sum_k A_ik x_k + t_i, with x_k as [B, V, 1] columns.
    time("LBS per column", || {
        let w3 = w.clone().unsqueeze_dim::<3>(0);
        let blended = w3.matmul(p.clone()); // [B, V, 12]: rows (i, c) c in 0..4
        let mut out = blended.clone().narrow(2, 3, 1).reshape([b, v, 1]);
        let _ = &mut out;
        let xs: Vec<Tensor<3>> = (0..3).map(|k| x.clone().narrow(2, k, 1)).collect();
        let comps: Vec<Tensor<3>> = (0..3)
            .map(|i| {
                let mut acc = blended.clone().narrow(2, 4 * i + 3, 1);
                for (k, xk) in xs.iter().enumerate() {
                    acc = acc + blended.clone().narrow(2, 4 * i + k, 1) * xk.clone();
                }
                acc
            })
            .collect();
        Tensor::cat(comps, 2)
    });
    // Planar: blended planes [12, B, V] from one matmul, then same-shape ops.
    time("LBS planar", || {
        let lhs = p.clone().permute([2, 0, 1]).reshape([12 * b, j]);
        let blended = lhs.matmul(w.clone().transpose()).reshape([12, b, v]);
        let xp = x.clone().permute([2, 0, 1]);
        let plane = |t: &Tensor<3>, k: usize| t.clone().narrow(0, k, 1);
        let xs = [plane(&xp, 0), plane(&xp, 1), plane(&xp, 2)];
        let rows: Vec<Tensor<3>> = (0..3)
            .map(|r| {
                plane(&blended, 4 * r) * xs[0].clone()
                    + plane(&blended, 4 * r + 1) * xs[1].clone()
                    + plane(&blended, 4 * r + 2) * xs[2].clone()
                    + plane(&blended, 4 * r + 3)
            })
            .collect();
        Tensor::cat(rows, 0).permute([1, 2, 0]).into_data()
    });
    time("LBS current + into_data", || {
        let blended = w
            .clone()
            .unsqueeze_dim::<3>(0)
            .matmul(p.clone())
            .reshape([b, v, 3, 4]);
        let ones = Tensor::<3>::ones([b, v, 1], &device);
        let hom = Tensor::cat(vec![x.clone(), ones], 2).reshape([b, v, 1, 4]);
        (blended * hom).sum_dim(3).reshape([b, v, 3]).into_data()
    });
    let lin_w = Tensor::<2>::random([256, 3 * v], u, &device);
    let hid = Tensor::<2>::random([b, 256], u, &device);
    time("matmul [B,256] x [256,3V] (pose fc2)", || {
        hid.clone().matmul(lin_w.clone())
    });
    let g_out = Tensor::<2>::random([b, 3 * v], u, &device);
    time(
        "matmul [B,3V] x [3V,256] rhs = W^T view (fc2 input grad, as autodiff)",
        || g_out.clone().matmul(lin_w.clone().transpose()).into_data(),
    );
    time(
        "matmul [256,3V] x [3V,B] rhs = g^T view, then ^T (same product)",
        || {
            lin_w
                .clone()
                .matmul(g_out.clone().transpose())
                .transpose()
                .into_data()
        },
    );
    time(
        "matmul [256,B] x [B,3V] lhs = h^T view (fc2 weight grad)",
        || hid.clone().transpose().matmul(g_out.clone()).into_data(),
    );
    let lin_wt = Tensor::<2>::random([3 * v, 256], u, &device);
    time(
        "matmul [B,256] x [256,3V] rhs = col-major view (fc2 fwd, Col layout)",
        || hid.clone().matmul(lin_wt.clone().transpose()).into_data(),
    );
    time(
        "matmul [B,3V] x [3V,256] rhs contiguous (fc2 input grad, Col layout)",
        || g_out.clone().matmul(lin_wt.clone()).into_data(),
    );
    time("transpose copy [256,3V] -> contiguous", || {
        lin_w.clone().transpose().into_data()
    });
    let hid1 = Tensor::<2>::random([1, 256], u, &device);
    time("matmul [1,256] x [256,3V]", || {
        hid1.clone().matmul(lin_w.clone())
    });
}

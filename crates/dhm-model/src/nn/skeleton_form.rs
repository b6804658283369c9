//! How the skeleton corrective's network output becomes `dS`.
//!
//! The paper and the reference code add a free 3-vector to every joint's
//! rest translation ([`SkeletonCorrectiveForm::Free`]). A free offset of a
//! finger joint also turns its bone, which on a joint with a rotational DOF
//! is the same as a change of pose: the corrective, shared by every frame,
//! can then take up the encoder's systematic pose error instead of the
//! subject's anatomy. [`SkeletonCorrectiveForm::BoneLength`] removes that
//! ambiguity: the offset of every joint whose parent is not the root is
//! projected onto its rest bone direction (the bone only gets longer or
//! shorter), while the root's children (the palm's joints: metacarpal
//! bases and the thumb's carpometacarpal joint) keep free offsets, since
//! the palm's shape is more than lengths. The network is the same in both
//! forms (`3 J` outputs); only their use differs.
//!
//! With a rest bone `t_j` (joint `j`'s translation in its parent's frame)
//! and its unit direction `u_j = t_j / |t_j|`, bone-length form:
//! `dS_j = (y_j . u_j) u_j` for a finger joint, `dS_j = y_j` for the root and
//! its children, where `y_j` is the network's output for joint `j`. A finger
//! bone of zero length has no direction to grow along: its `u_j` is 0, so it
//! keeps its (zero) length instead of getting an arbitrary direction.

use burn::config::Config;
use burn::tensor::{Tensor, TensorData, assert_shape};

/// A finger bone shorter than this (mm) counts as zero-length.
const ZERO_BONE_MM: f64 = 1e-9;

/// How the skeleton corrective's output is applied (see the
/// [module docs](self)).
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum SkeletonCorrectiveForm {
    /// A free offset per joint (the paper and the reference code).
    Free,
    /// Finger bones change their lengths only; the root's children keep
    /// free offsets.
    BoneLength,
}

impl SkeletonCorrectiveForm {
    /// Per joint, the unit axis its offset is projected onto (zero for a
    /// zero-length finger bone), or `None` where the offset stays free.
    ///
    /// # Shapes
    /// - parents: `[J]`; local_translations: `[J][3]` (mm)
    ///
    /// # Panics
    /// If the lengths differ (a bug of the caller).
    pub fn bone_axes(
        self,
        parents: &[Option<usize>],
        local_translations: &[[f64; 3]],
    ) -> Vec<Option<[f64; 3]>> {
        assert_eq!(
            parents.len(),
            local_translations.len(),
            "bone_axes: one rest translation per joint"
        );
        parents
            .iter()
            .zip(local_translations)
            .map(|(&parent, t)| match (self, parent) {
                (Self::Free, _) | (_, None) => None,
                (Self::BoneLength, Some(p)) if parents[p].is_none() => None,
                (Self::BoneLength, Some(_)) => {
                    let n = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
                    Some(if n > ZERO_BONE_MM {
                        [t[0] / n, t[1] / n, t[2] / n]
                    } else {
                        [0.0; 3]
                    })
                }
            })
            .collect()
    }

    /// `dS` from the network output `y` (tensor form; differentiable, and
    /// the identity for [`SkeletonCorrectiveForm::Free`]).
    ///
    /// # Shapes
    /// - y: `[B, J, 3]` (mm); parents: `[J]`; local_translations: `[J][3]`
    /// - returns: `[B, J, 3]` (mm)
    pub fn apply(
        self,
        y: Tensor<3>,
        parents: &[Option<usize>],
        local_translations: &[[f64; 3]],
    ) -> Tensor<3> {
        let [b, j, _] = y.dims();
        assert_shape!(y, [b, parents.len(), 3]);
        if self == Self::Free {
            return y;
        }
        let axes = self.bone_axes(parents, local_translations);
        let axis: Vec<f64> = axes.iter().flat_map(|a| a.unwrap_or([0.0; 3])).collect();
        let free: Vec<f64> = axes
            .iter()
            .map(|a| if a.is_none() { 1.0 } else { 0.0 })
            .collect();
        let opts = (&y.device(), y.dtype());
        let axis = Tensor::<3>::from_data(TensorData::new(axis, [1, j, 3]), opts);
        let free = Tensor::<3>::from_data(TensorData::new(free, [1, j, 1]), opts);
        let along = (y.clone() * axis.clone()).sum_dim(2);
        y * free + along * axis
    }

    /// [`SkeletonCorrectiveForm::apply`] on host values, in place.
    ///
    /// # Shapes
    /// - y: `[J][3]` (mm); parents: `[J]`; local_translations: `[J][3]`
    pub fn apply_host(
        self,
        y: &mut [[f64; 3]],
        parents: &[Option<usize>],
        local_translations: &[[f64; 3]],
    ) {
        assert_eq!(y.len(), parents.len(), "apply_host: one offset per joint");
        for (d, axis) in y
            .iter_mut()
            .zip(self.bone_axes(parents, local_translations))
        {
            if let Some(u) = axis {
                let s = d[0] * u[0] + d[1] * u[1] + d[2] * u[2];
                *d = [s * u[0], s * u[1], s * u[2]];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{DType, Device};

    /// root 0 -> 1 -> 2 -> 3, and root -> 4.
    fn chain() -> (Vec<Option<usize>>, Vec<[f64; 3]>) {
        (
            vec![None, Some(0), Some(1), Some(2), Some(0)],
            vec![
                [10.0, 20.0, 30.0],
                [0.0, 50.0, 0.0],
                [3.0, 4.0, 0.0],
                [0.0, 0.0, -2.0],
                [8.0, 6.0, 0.0],
            ],
        )
    }

    fn offsets() -> Vec<[f64; 3]> {
        vec![
            [1.0, 2.0, 3.0],
            [4.0, 5.0, 6.0],
            [5.0, 10.0, 7.0],
            [1.0, -1.0, 4.0],
            [-1.0, 2.0, 0.5],
        ]
    }

    #[test]
    fn bone_length_projects_finger_bones_only_golden() {
        let (parents, t) = chain();
        assert_eq!(
            SkeletonCorrectiveForm::BoneLength.bone_axes(&parents, &t),
            vec![
                None,
                None,
                Some([0.6, 0.8, 0.0]),
                Some([0.0, 0.0, -1.0]),
                None
            ]
        );
        assert!(
            SkeletonCorrectiveForm::Free
                .bone_axes(&parents, &t)
                .iter()
                .all(Option::is_none)
        );
        let mut y = offsets();
        SkeletonCorrectiveForm::BoneLength.apply_host(&mut y, &parents, &t);
        // Joint 2: (5, 10, 7) . (0.6, 0.8, 0) = 11 -> 11 (0.6, 0.8, 0).
        // Joint 3: (1, -1, 4) . (0, 0, -1) = -4 -> (0, 0, 4).
        let want = [
            [1.0, 2.0, 3.0],
            [4.0, 5.0, 6.0],
            [6.6, 8.8, 0.0],
            [0.0, 0.0, 4.0],
            [-1.0, 2.0, 0.5],
        ];
        for (g, w) in y.iter().zip(want) {
            for k in 0..3 {
                assert!((g[k] - w[k]).abs() < 1e-12, "{y:?}");
            }
        }
        let mut free = offsets();
        SkeletonCorrectiveForm::Free.apply_host(&mut free, &parents, &t);
        assert_eq!(free, offsets());
        // A zero-length finger bone gets no offset (and no panic).
        let mut flat = t.clone();
        flat[3] = [0.0; 3];
        let mut y = offsets();
        SkeletonCorrectiveForm::BoneLength.apply_host(&mut y, &parents, &flat);
        assert_eq!(y[3], [0.0; 3]);
        assert!((y[2][0] - 6.6).abs() < 1e-12 && y[1] == offsets()[1]);
    }

    fn tensor(rows: &[[f64; 3]], b: usize, device: &Device) -> Tensor<3> {
        let j = rows.len();
        let flat: Vec<f64> = (0..b)
            .flat_map(|i| rows.iter().flatten().map(move |v| v * (1.0 + i as f64)))
            .collect();
        Tensor::from_data(TensorData::new(flat, [b, j, 3]), (device, DType::F64))
    }

    #[test]
    fn tensor_form_equals_the_host_form() {
        let (parents, t) = chain();
        let device = Device::flex();
        for form in [
            SkeletonCorrectiveForm::Free,
            SkeletonCorrectiveForm::BoneLength,
        ] {
            let got = form.apply(tensor(&offsets(), 2, &device), &parents, &t);
            let got = got.into_data().try_into_vec_as::<f64>().unwrap();
            for b in 0..2 {
                let mut want: Vec<[f64; 3]> = offsets()
                    .iter()
                    .map(|r| r.map(|v| v * (1.0 + b as f64)))
                    .collect();
                form.apply_host(&mut want, &parents, &t);
                for (g, w) in got[b * 15..(b + 1) * 15].iter().zip(want.iter().flatten()) {
                    assert!((g - w).abs() < 1e-12, "{form:?}");
                }
            }
        }
    }

    /// Central differences of `sum(w * apply(y))` against autodiff (f64).
    #[test]
    fn bone_length_gradient_matches_finite_differences() {
        let (parents, t) = chain();
        let device = Device::flex().autodiff();
        let w: Vec<f64> = (0..15).map(|i| 0.3 + 0.17 * i as f64).collect();
        let weights =
            Tensor::<3>::from_data(TensorData::new(w.clone(), [1, 5, 3]), (&device, DType::F64));
        let y = tensor(&offsets(), 1, &device).require_grad();
        let loss =
            (SkeletonCorrectiveForm::BoneLength.apply(y.clone(), &parents, &t) * weights).sum();
        let grads = loss.backward();
        let g = y
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_into_vec_as::<f64>()
            .unwrap();
        // The same function on a plain f64 device, nudged one entry at a time.
        let plain = Device::flex();
        let f = |flat: &[f64]| {
            let y = Tensor::<3>::from_data(
                TensorData::new(flat.to_vec(), [1, 5, 3]),
                (&plain, DType::F64),
            );
            let d = SkeletonCorrectiveForm::BoneLength.apply(y, &parents, &t);
            let d = d.into_data().try_into_vec_as::<f64>().unwrap();
            d.iter().zip(&w).map(|(a, b)| a * b).sum::<f64>()
        };
        let base: Vec<f64> = offsets().iter().flatten().copied().collect();
        let h = 1e-6;
        for i in 0..15 {
            let (mut up, mut down) = (base.clone(), base.clone());
            up[i] += h;
            down[i] -= h;
            let fd = (f(&up) - f(&down)) / (2.0 * h);
            assert!((fd - g[i]).abs() < 1e-7, "entry {i}: fd {fd} vs {}", g[i]);
        }
    }
}

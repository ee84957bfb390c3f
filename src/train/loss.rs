//! The release's per-step losses (all L1-type, weights 1): point matching on the
//! prior points, rotation, translation (xy and z), size.

use super::pose::{scaled_rotated, PoseBatch};
use candle_core::{Device, Result, Tensor, D};
use nalgebra::{Matrix3, Rotation3, Vector3};

/// Ground truth of a batch, with the symmetry flags the losses need.
#[derive(Debug, Clone)]
pub struct Target {
    /// Ground-truth rotations (object axes as columns).
    pub rotation: Vec<Matrix3<f64>>,
    /// (B, 3) ground-truth translations.
    pub translation: Tensor,
    /// (B, 3) ground-truth sizes.
    pub size: Tensor,
    /// Per entry: symmetric about the object's y axis (bottle, bowl, can, and a mug
    /// whose handle is not visible).
    pub symmetric: Vec<bool>,
}

/// The rotation loss of the entries that are not y-symmetric.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum RotLoss {
    /// The release: `1 − cos θ`. It is quadratic near the ground truth (0.004 at 5°,
    /// where the symmetric entries' y-column L1 is 0.03), so the last degrees of a
    /// camera's, laptop's or mug's rotation carry almost no gradient.
    #[default]
    Angular,
    /// L1 between all three columns (mean over the nine entries): linear in the angle
    /// like the symmetric entries' y-column L1, and on the same scale.
    Columns,
}

/// How a step's losses are combined: the rotation loss of the non-symmetric entries and
/// the weight of the two translation terms (the release: `angular`, 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossSpec {
    /// The non-symmetric entries' rotation loss.
    pub rot: RotLoss,
    /// Factor on `trans_xy` and `trans_z` in the total. Each one's L1 in metres is a sixth
    /// to a tenth of the rotation term, and the xy gradient reaches the features only through
    /// `z / f` (metres per pixel of `vx`, `vy`), so translation is the weakest signal
    /// the shared features get; a weight above 1 strengthens it.
    pub trans_weight: f64,
}

impl From<RotLoss> for LossSpec {
    /// That rotation loss with the release's translation weight (1).
    fn from(rot: RotLoss) -> LossSpec {
        LossSpec { rot, trans_weight: 1.0 }
    }
}

/// One step's losses, each a scalar tensor, and their sum.
#[derive(Debug, Clone)]
pub struct StepLoss {
    /// `3·L1(R(s⊙p), R_gt(s_gt⊙p))` with the symmetry-aware R_gt.
    pub point: Tensor,
    /// [`RotLoss`] for non-symmetric entries, L1 of the y columns for symmetric ones.
    pub rot: Tensor,
    /// L1 of the x and y translation components.
    pub trans_xy: Tensor,
    /// L1 of the z translation component.
    pub trans_z: Tensor,
    /// L1 of the size.
    pub size: Tensor,
    /// The sum of the above, the translation terms weighted by
    /// [`LossSpec::trans_weight`] (all weights 1 in the release).
    pub total: Tensor,
}

/// Scalar values of a [`StepLoss`], for logs and the progress bar.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossValues {
    /// Point matching.
    pub point: f64,
    /// Rotation.
    pub rot: f64,
    /// Translation xy.
    pub trans_xy: f64,
    /// Translation z.
    pub trans_z: f64,
    /// Size.
    pub size: f64,
    /// Weighted sum (see [`StepLoss::total`]).
    pub total: f64,
}

impl StepLoss {
    /// The values as f64 (reads the scalars back from the device).
    pub fn values(&self) -> Result<LossValues> {
        let f = |t: &Tensor| -> Result<f64> { t.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>() };
        Ok(LossValues {
            point: f(&self.point)?,
            rot: f(&self.rot)?,
            trans_xy: f(&self.trans_xy)?,
            trans_z: f(&self.trans_z)?,
            size: f(&self.size)?,
            total: f(&self.total)?,
        })
    }
}

impl LossValues {
    /// Entry-wise `self + w·other`, for running means.
    pub fn add_scaled(&mut self, other: &LossValues, w: f64) {
        self.point += w * other.point;
        self.rot += w * other.rot;
        self.trans_xy += w * other.trans_xy;
        self.trans_z += w * other.trans_z;
        self.size += w * other.size;
        self.total += w * other.total;
    }
}

/// The rotation about the ground truth's y axis that brings `gt` closest to `est`
/// (maximal `trace(estᵀ·gt·R_y(θ))`): the ground truth a y-symmetric object should
/// be judged against. Closed form: `θ = atan2(A₂₀ − A₀₂, A₀₀ + A₂₂)`, `A = estᵀ·gt`.
pub fn closest_symmetric(gt: &Matrix3<f64>, est: &Matrix3<f64>) -> Matrix3<f64> {
    let a = est.transpose() * gt;
    let theta = (a[(2, 0)] - a[(0, 2)]).atan2(a[(0, 0)] + a[(2, 2)]);
    gt * Rotation3::from_axis_angle(&Vector3::y_axis(), theta).into_inner()
}

/// Packs rotations into a (B, 3, 3) f32 tensor.
fn rotations_tensor(r: &[Matrix3<f64>], device: &Device) -> Result<Tensor> {
    let v: Vec<f32> = r.iter().flat_map(|m| (0..9).map(move |k| m[(k / 3, k % 3)] as f32)).collect();
    Tensor::from_vec(v, (r.len(), 3, 3), device)
}

/// The losses of one step's estimate `est` against `target`, on the unit-box prior
/// points `prior_unit` (B, N, 3), combined as `spec` says.
pub fn step_loss(est: &PoseBatch, target: &Target, prior_unit: &Tensor, spec: impl Into<LossSpec>) -> Result<StepLoss> {
    let spec = spec.into();
    let device = est.rotation.device();
    let b = target.rotation.len();
    // The symmetric ground truth depends on the estimate only through a choice of
    // angle, which carries no gradient: compute it on detached values.
    let est_r = est.rotation.detach().to_vec3::<f32>()?;
    let gt_r: Vec<Matrix3<f64>> = target
        .rotation
        .iter()
        .zip(est_r.iter())
        .zip(target.symmetric.iter())
        .map(|((gt, e), &sym)| {
            if sym {
                closest_symmetric(gt, &Matrix3::from_fn(|i, j| e[i][j] as f64))
            } else {
                *gt
            }
        })
        .collect();
    let gt_rt = rotations_tensor(&gt_r, device)?;

    let pred_pts = scaled_rotated(&est.rotation, &est.size, prior_unit)?;
    let gt_pts = scaled_rotated(&gt_rt, &target.size, prior_unit)?;
    let point = (pred_pts - gt_pts)?.abs()?.mean_all()?.affine(3.0, 0.0)?;

    let non_sym = match spec.rot {
        // 1 − cos θ = (3 − tr(Rᵀ R_gt)) / 2 (smooth at θ = 0, unlike acos).
        RotLoss::Angular => (&est.rotation * &gt_rt)?.sum(D::Minus1)?.sum(D::Minus1)?.affine(-0.5, 1.5)?,
        RotLoss::Columns => (&est.rotation - &gt_rt)?.abs()?.flatten_from(1)?.mean(1)?,
    };
    // y columns (B, 3): L1 mean over the three entries.
    let ycol = (est.rotation.narrow(2, 1, 1)? - gt_rt.narrow(2, 1, 1)?)?.abs()?.squeeze(2)?.mean(1)?;
    let sym: Vec<f32> = target.symmetric.iter().map(|&s| if s { 1.0 } else { 0.0 }).collect();
    let sym = Tensor::from_vec(sym, b, device)?;
    let rot = ((&sym * &ycol)? + (sym.affine(-1.0, 1.0)? * &non_sym)?)?.mean_all()?;

    let dt = (&est.translation - &target.translation)?.abs()?;
    let trans_xy = dt.narrow(1, 0, 2)?.mean_all()?;
    let trans_z = dt.narrow(1, 2, 1)?.mean_all()?;
    let size = (&est.size - &target.size)?.abs()?.mean_all()?;
    let trans = (&trans_xy + &trans_z)?.affine(spec.trans_weight, 0.0)?;
    let total = (((&point + &rot)? + trans)? + &size)?;
    Ok(StepLoss { point, rot, trans_xy, trans_z, size, total })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_symmetric_removes_a_spin_about_y() {
        let gt = Rotation3::from_euler_angles(0.4, -0.3, 1.2).into_inner();
        let spin = Rotation3::from_axis_angle(&Vector3::y_axis(), 1.9).into_inner();
        let tilt = Rotation3::from_axis_angle(&Vector3::x_axis(), 0.05).into_inner();
        let est = gt * spin * tilt;
        let g = closest_symmetric(&gt, &est);
        // Same y axis as the ground truth, and the spin is gone: only the tilt is left.
        assert!((g.column(1) - gt.column(1)).norm() < 1e-12);
        let left = Rotation3::from_matrix_unchecked(g.transpose() * est).angle();
        assert!((left - 0.05).abs() < 1e-9, "{left}");
    }

    #[test]
    fn losses_vanish_at_the_ground_truth_and_not_elsewhere() {
        let dev = Device::Cpu;
        let r = Rotation3::from_euler_angles(0.1, 0.7, -0.2).into_inner();
        let t = Vector3::new(0.0, 0.1, 0.8);
        let s = Vector3::new(0.1, 0.15, 0.1);
        let prior = Tensor::rand(-0.5f32, 0.5, (2, 64, 3), &dev).unwrap();
        let target = Target {
            rotation: vec![r, r],
            translation: Tensor::from_vec(vec![0f32, 0.1, 0.8, 0.0, 0.1, 0.8], (2, 3), &dev).unwrap(),
            size: Tensor::from_vec(vec![0.1f32, 0.15, 0.1, 0.1, 0.15, 0.1], (2, 3), &dev).unwrap(),
            symmetric: vec![false, true],
        };
        let same = PoseBatch::from_nalgebra(&[r, r], &[t, t], &[s, s], &dev).unwrap();
        let v = step_loss(&same, &target, &prior, RotLoss::Angular).unwrap().values().unwrap();
        assert!(v.total.abs() < 1e-5, "{v:?}");
        // A spin about y costs nothing for the symmetric entry only.
        let spun = r * Rotation3::from_axis_angle(&Vector3::y_axis(), 1.0).into_inner();
        let sym_only = Target { symmetric: vec![true, true], ..target.clone() };
        let est = PoseBatch::from_nalgebra(&[spun, spun], &[t, t], &[s, s], &dev).unwrap();
        assert!(step_loss(&est, &sym_only, &prior, RotLoss::Columns).unwrap().values().unwrap().total.abs() < 1e-5);
        let v = step_loss(&est, &target, &prior, RotLoss::Angular).unwrap().values().unwrap();
        assert!(v.rot > 0.1 && v.point > 0.01, "{v:?}");
    }

    #[test]
    fn the_translation_weight_scales_only_the_translation_terms_of_the_total() {
        let dev = Device::Cpu;
        let r = Rotation3::from_euler_angles(0.2, -0.4, 0.6).into_inner();
        let s = Vector3::new(0.1, 0.15, 0.1);
        let prior = Tensor::rand(-0.5f32, 0.5, (1, 32, 3), &dev).unwrap();
        let target = Target {
            rotation: vec![r],
            translation: Tensor::from_vec(vec![0f32, 0.1, 0.8], (1, 3), &dev).unwrap(),
            size: Tensor::from_vec(vec![0.1f32, 0.15, 0.1], (1, 3), &dev).unwrap(),
            symmetric: vec![false],
        };
        let off = r * Rotation3::from_axis_angle(&Vector3::x_axis(), 0.2).into_inner();
        let est = PoseBatch::from_nalgebra(&[off], &[Vector3::new(0.02, 0.09, 0.83)], &[s * 1.1], &dev).unwrap();
        let one = step_loss(&est, &target, &prior, RotLoss::Columns).unwrap().values().unwrap();
        let five = step_loss(&est, &target, &prior, LossSpec { rot: RotLoss::Columns, trans_weight: 5.0 }).unwrap().values().unwrap();
        assert_eq!((one.point, one.rot, one.trans_xy, one.trans_z, one.size), (five.point, five.rot, five.trans_xy, five.trans_z, five.size));
        let trans = one.trans_xy + one.trans_z;
        assert!(trans > 0.01, "{one:?}");
        assert!((five.total - one.total - 4.0 * trans).abs() < 1e-6, "{one:?} {five:?}");
    }

    #[test]
    fn column_loss_is_linear_in_the_angle_where_the_angular_one_is_quadratic() {
        let dev = Device::Cpu;
        let r = Rotation3::from_euler_angles(0.3, -0.5, 0.9).into_inner();
        let t = Vector3::new(0.0, 0.0, 0.7);
        let s = Vector3::new(0.1, 0.1, 0.1);
        let prior = Tensor::rand(-0.5f32, 0.5, (1, 32, 3), &dev).unwrap();
        let target = Target {
            rotation: vec![r],
            translation: Tensor::from_vec(vec![0f32, 0.0, 0.7], (1, 3), &dev).unwrap(),
            size: Tensor::from_vec(vec![0.1f32; 3], (1, 3), &dev).unwrap(),
            symmetric: vec![false],
        };
        let rot_at = |deg: f64, kind: RotLoss| {
            let axis = nalgebra::Unit::new_normalize(Vector3::new(1.0, 2.0, -0.5));
            let est = r * Rotation3::from_axis_angle(&axis, deg.to_radians()).into_inner();
            let e = PoseBatch::from_nalgebra(&[est], &[t], &[s], &dev).unwrap();
            step_loss(&e, &target, &prior, kind).unwrap().values().unwrap().rot
        };
        let (a5, a10) = (rot_at(5.0, RotLoss::Angular), rot_at(10.0, RotLoss::Angular));
        let (c5, c10) = (rot_at(5.0, RotLoss::Columns), rot_at(10.0, RotLoss::Columns));
        assert!((a10 / a5 - 4.0).abs() < 0.1, "{a5} {a10}");
        assert!((c10 / c5 - 2.0).abs() < 0.1, "{c5} {c10}");
        // At 5° the column loss is several times the angular one.
        assert!(c5 > 5.0 * a5, "{c5} {a5}");
    }
}

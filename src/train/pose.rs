//! The pose update of one refinement step, in differentiable tensors.
//!
//! It mirrors the refiner's nalgebra update (rot6d → ΔR, `R1 = ΔR·R0`, the
//! image-space translation update with the focal lengths, `s1 = s0 + Δs`) so that
//! training optimises exactly what inference applies.

use crate::model::HeadOutputs;
use candle_core::{DType, Device, Result, Tensor, D};
use nalgebra::{Matrix3, Vector3};

/// One pose as nalgebra values: rotation, translation, size.
pub type RotTransSize = (Matrix3<f64>, Vector3<f64>, Vector3<f64>);

/// A batch of pose and size estimates as tensors (f32): `rotation` (B, 3, 3) with
/// the object axes as columns, `translation` (B, 3) and `size` (B, 3) in metres.
#[derive(Debug, Clone)]
pub struct PoseBatch {
    /// (B, 3, 3) object → camera rotations.
    pub rotation: Tensor,
    /// (B, 3) object centres in the camera frame.
    pub translation: Tensor,
    /// (B, 3) box extents along the object axes.
    pub size: Tensor,
}

impl PoseBatch {
    /// Packs nalgebra estimates into tensors on `device`.
    pub fn from_nalgebra(
        rotations: &[Matrix3<f64>],
        translations: &[Vector3<f64>],
        sizes: &[Vector3<f64>],
        device: &Device,
    ) -> Result<PoseBatch> {
        let b = rotations.len();
        let mut r = Vec::with_capacity(b * 9);
        for m in rotations {
            for i in 0..3 {
                for j in 0..3 {
                    r.push(m[(i, j)] as f32);
                }
            }
        }
        let flat = |v: &[Vector3<f64>]| v.iter().flat_map(|x| x.iter().map(|&c| c as f32)).collect::<Vec<f32>>();
        Ok(PoseBatch {
            rotation: Tensor::from_vec(r, (b, 3, 3), device)?,
            translation: Tensor::from_vec(flat(translations), (b, 3), device)?,
            size: Tensor::from_vec(flat(sizes), (b, 3), device)?,
        })
    }

    /// The same estimates cut from the autograd graph: the release detaches the
    /// estimate between refinement steps, which also keeps memory flat.
    pub fn detach(&self) -> PoseBatch {
        PoseBatch {
            rotation: self.rotation.detach(),
            translation: self.translation.detach(),
            size: self.size.detach(),
        }
    }

    /// Back to nalgebra (f64), one `(R, t, s)` per batch entry.
    pub fn to_nalgebra(&self) -> Result<Vec<RotTransSize>> {
        let r = self.rotation.to_dtype(DType::F32)?.to_vec3::<f32>()?;
        let t = self.translation.to_dtype(DType::F32)?.to_vec2::<f32>()?;
        let s = self.size.to_dtype(DType::F32)?.to_vec2::<f32>()?;
        Ok(r.iter()
            .zip(t.iter().zip(s.iter()))
            .map(|(r, (t, s))| {
                (
                    Matrix3::from_fn(|i, j| r[i][j] as f64),
                    Vector3::new(t[0] as f64, t[1] as f64, t[2] as f64),
                    Vector3::new(s[0] as f64, s[1] as f64, s[2] as f64),
                )
            })
            .collect())
    }
}

/// Column `i` of a (B, 3) tensor as (B, 1).
fn col(x: &Tensor, i: usize) -> Result<Tensor> {
    x.narrow(1, i, 1)
}

/// Row-wise cross product of two (B, 3) tensors.
fn cross(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let (a0, a1, a2) = (col(a, 0)?, col(a, 1)?, col(a, 2)?);
    let (b0, b1, b2) = (col(b, 0)?, col(b, 1)?, col(b, 2)?);
    Tensor::cat(
        &[
            ((&a1 * &b2)? - (&a2 * &b1)?)?,
            ((&a2 * &b0)? - (&a0 * &b2)?)?,
            ((&a0 * &b1)? - (&a1 * &b0)?)?,
        ],
        1,
    )
}

/// Row-wise normalisation of a (B, 3) tensor; the epsilon keeps the gradient finite
/// for a degenerate head output.
fn normalize(x: &Tensor) -> Result<Tensor> {
    let n = x.sqr()?.sum_keepdim(1)?.affine(1.0, 1e-12)?.sqrt()?;
    x.broadcast_div(&n)
}

/// rot6d (B, 6) = (a, b) → rotation matrices (B, 3, 3) with columns
/// `x̂ = a/|a|`, `ẑ = (x̂ × b)/|x̂ × b|`, `ŷ = ẑ × x̂`.
pub fn rot6d_to_matrix(rot6d: &Tensor) -> Result<Tensor> {
    let a = rot6d.narrow(1, 0, 3)?;
    let b = rot6d.narrow(1, 3, 3)?;
    let x = normalize(&a)?;
    let z = normalize(&cross(&x, &b)?)?;
    let y = cross(&z, &x)?;
    Tensor::stack(&[x, y, z], D::Minus1)
}

/// One refinement step's update of `pose` by the heads' outputs, with the camera's
/// focal lengths: `R1 = ΔR·R0`, `z1 = vz·z0`,
/// `(x1, y1) = z1·((vx, vy)/(fx, fy) + (x0, y0)/z0)`, `s1 = s0 + Δs`.
pub fn apply_update(pose: &PoseBatch, out: &HeadOutputs, fx: f64, fy: f64) -> Result<PoseBatch> {
    let delta = rot6d_to_matrix(&out.rot6d)?;
    let rotation = delta.matmul(&pose.rotation)?;
    let t0 = &pose.translation;
    let z0 = col(t0, 2)?;
    let z1 = (col(&out.dt, 2)? * &z0)?;
    let x1 = ((col(&out.dt, 0)?.affine(1.0 / fx, 0.0)? + (col(t0, 0)? / &z0)?)? * &z1)?;
    let y1 = ((col(&out.dt, 1)?.affine(1.0 / fy, 0.0)? + (col(t0, 1)? / &z0)?)? * &z1)?;
    let translation = Tensor::cat(&[x1, y1, z1], 1)?;
    let size = (&pose.size + &out.ds)?;
    Ok(PoseBatch { rotation, translation, size })
}

/// The focalized network inputs of one step: `obs = O − t0` (B, N, 3),
/// `prior = R0·(s0 ⊙ p)` (B, N, 3), from the observed points `observed` (B, N, 3)
/// and the unit-box prior points `prior_unit` (B, N, 3).
pub fn focalize(pose: &PoseBatch, observed: &Tensor, prior_unit: &Tensor) -> Result<(Tensor, Tensor)> {
    let obs = observed.broadcast_sub(&pose.translation.unsqueeze(1)?)?;
    let prior = scaled_rotated(&pose.rotation, &pose.size, prior_unit)?;
    Ok((obs, prior))
}

/// `R·(s ⊙ p)` for every prior point: rows are points, so `(s ⊙ p)·Rᵀ`.
pub fn scaled_rotated(rotation: &Tensor, size: &Tensor, prior_unit: &Tensor) -> Result<Tensor> {
    let scaled = prior_unit.broadcast_mul(&size.unsqueeze(1)?)?;
    scaled.matmul(&rotation.transpose(1, 2)?.contiguous()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn rot6d_of_two_matrix_columns_gives_back_the_matrix() {
        let r = Rotation3::from_euler_angles(0.3, -1.1, 2.0).into_inner();
        // A rescaled first column and a second column pushed off orthogonality must
        // still give back R (Gram–Schmidt).
        let a = r.column(0) * 2.5;
        let b = r.column(1) * 0.7 + r.column(0) * 0.4;
        let v: Vec<f32> = a.iter().chain(b.iter()).map(|&x| x as f32).collect();
        let t = Tensor::from_vec(v, (1, 6), &Device::Cpu).unwrap();
        let m = rot6d_to_matrix(&t).unwrap().to_vec3::<f32>().unwrap();
        for i in 0..3 {
            for j in 0..3 {
                assert!((m[0][i][j] as f64 - r[(i, j)]).abs() < 1e-5, "{i}{j}");
            }
        }
    }

    #[test]
    fn identity_update_keeps_the_pose() {
        let dev = Device::Cpu;
        let r = Rotation3::from_euler_angles(0.2, 0.1, -0.4).into_inner();
        let t = Vector3::new(0.05, -0.02, 0.7);
        let s = Vector3::new(0.1, 0.2, 0.1);
        let pose = PoseBatch::from_nalgebra(&[r], &[t], &[s], &dev).unwrap();
        let out = HeadOutputs {
            rot6d: Tensor::new(&[[1f32, 0., 0., 0., 1., 0.]], &dev).unwrap(),
            dt: Tensor::new(&[[0f32, 0., 1.]], &dev).unwrap(),
            ds: Tensor::new(&[[0f32, 0., 0.]], &dev).unwrap(),
        };
        let p = apply_update(&pose, &out, 591.0, 590.0).unwrap().to_nalgebra().unwrap();
        assert!((p[0].0 - r).abs().max() < 1e-6);
        assert!((p[0].1 - t).abs().max() < 1e-6);
        assert!((p[0].2 - s).abs().max() < 1e-6);
    }

    #[test]
    fn tensor_update_agrees_with_the_refiners_nalgebra_update() {
        use crate::refine::update::{rot6d_to_matrix as rot6d_na, update_translation};
        let dev = Device::Cpu;
        let r0 = Rotation3::from_euler_angles(-0.5, 0.8, 0.3).into_inner();
        let t0 = Vector3::new(0.07, -0.04, 0.65);
        let s0 = Vector3::new(0.12, 0.09, 0.15);
        let rot6d = [0.9f32, 0.1, -0.2, 0.15, 1.1, 0.3];
        let dt = [4.5f32, -7.25, 1.03];
        let ds = [0.01f32, -0.02, 0.005];
        let (fx, fy) = (591.0125, 590.16775);
        let pose = PoseBatch::from_nalgebra(&[r0], &[t0], &[s0], &dev).unwrap();
        let out = HeadOutputs {
            rot6d: Tensor::new(&[rot6d], &dev).unwrap(),
            dt: Tensor::new(&[dt], &dev).unwrap(),
            ds: Tensor::new(&[ds], &dev).unwrap(),
        };
        let got = apply_update(&pose, &out, fx, fy).unwrap().to_nalgebra().unwrap();
        let r1 = rot6d_na(&rot6d.map(f64::from)).unwrap() * r0;
        let t1 = update_translation(&t0, &dt.map(f64::from), fx, fy).unwrap();
        let s1 = s0 + Vector3::from(ds.map(f64::from));
        assert!((got[0].0 - r1).abs().max() < 1e-5);
        assert!((got[0].1 - t1).abs().max() < 1e-5);
        assert!((got[0].2 - s1).abs().max() < 1e-6);
    }
}

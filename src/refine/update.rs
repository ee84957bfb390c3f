//! The pose arithmetic around the network, in f64: checking and repairing the initial
//! estimate, and applying one step's head outputs.

use nalgebra::{Matrix3, Vector3};

/// A rotation whose Frobenius distance to the nearest rotation exceeds this is refused
/// rather than repaired: it is not a rotation with rounding noise but something else
/// (a scaled matrix, a wrong convention, garbage).
pub const ORTHONORMAL_TOLERANCE: f64 = 0.05;

/// The nearest rotation to `m` (its polar factor, det +1), if `m` is close to one.
///
/// Refuses, with a reason, a non-finite matrix, one with det ≤ 0 (a reflection or a
/// singular matrix), and one farther than [`ORTHONORMAL_TOLERANCE`] from a rotation.
pub fn sanitize_rotation(m: &Matrix3<f64>) -> Result<Matrix3<f64>, String> {
    if !m.iter().all(|v| v.is_finite()) {
        return Err("the initial rotation has non-finite entries".into());
    }
    let det = m.determinant();
    if det <= 0.0 {
        return Err(format!("the initial rotation has determinant {det:.3e} <= 0 (a reflection or singular)"));
    }
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err("the initial rotation could not be decomposed".into());
    };
    let r = u * v_t;
    if r.determinant() <= 0.0 {
        return Err("the initial rotation's nearest orthonormal matrix is a reflection".into());
    }
    let off = (m - r).norm();
    if off > ORTHONORMAL_TOLERANCE {
        return Err(format!(
            "the initial rotation is not orthonormal (distance {off:.3} to the nearest rotation > {ORTHONORMAL_TOLERANCE})"
        ));
    }
    Ok(r)
}

/// The rotation update ΔR of a rot6d output (a, b): Gram-Schmidt with x̂ = a/|a|,
/// ẑ = (x̂ × b)/|x̂ × b|, ŷ = ẑ × x̂, as columns.
///
/// Fails when a is zero or b is parallel to a (no rotation is defined).
pub fn rot6d_to_matrix(rot6d: &[f64; 6]) -> Result<Matrix3<f64>, String> {
    let a = Vector3::new(rot6d[0], rot6d[1], rot6d[2]);
    let b = Vector3::new(rot6d[3], rot6d[4], rot6d[5]);
    let na = a.norm();
    if !na.is_finite() || na <= f64::EPSILON {
        return Err(format!("rot6d first vector has norm {na:.3e}"));
    }
    let x = a / na;
    let c = x.cross(&b);
    let nc = c.norm();
    if !nc.is_finite() || nc <= f64::EPSILON {
        return Err(format!("rot6d vectors are parallel (|x̂ × b| = {nc:.3e})"));
    }
    let z = c / nc;
    let y = z.cross(&x);
    Ok(Matrix3::from_columns(&[x, y, z]))
}

/// The translation update in image space: `z1 = vz z0`,
/// `(x1, y1) = z1 ((vx, vy) / (fx, fy) + (x0, y0) / z0)`.
///
/// Fails when the result is not finite or not in front of the camera.
pub fn update_translation(t0: &Vector3<f64>, v: &[f64; 3], fx: f64, fy: f64) -> Result<Vector3<f64>, String> {
    let z1 = v[2] * t0.z;
    let t1 = Vector3::new(z1 * (v[0] / fx + t0.x / t0.z), z1 * (v[1] / fy + t0.y / t0.z), z1);
    if !t1.iter().all(|c| c.is_finite()) {
        return Err(format!("the translation update is not finite ({:?})", v));
    }
    if z1 <= 0.0 {
        return Err(format!("the translation update puts the object at depth {z1:.3e} m (vz = {:.3e})", v[2]));
    }
    Ok(t1)
}

/// Whether a size is usable: every extent finite and positive.
pub fn size_is_valid(s: &Vector3<f64>) -> bool {
    s.iter().all(|c| c.is_finite() && *c > 0.0)
}

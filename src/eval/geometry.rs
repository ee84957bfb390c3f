//! The per-pair quantities of the NOCS benchmark: 3D IoU, rotation and translation error.
//!
//! Definitions follow the evaluation code of the CATRE/GeoReF release
//! (`compute_3d_iou_new`, `compute_RT_degree_cm_symmetry`), which differs from the
//! original NOCS code in one place: the boxes' axis-aligned extents are taken over the
//! eight corners (the NOCS code reduced over the wrong array axis).

use nalgebra::{Matrix3, Vector3};

use crate::geometry::PoseEstimate;

/// How many rotations about the y axis are tried for a y-symmetric object.
pub const SYMMETRY_STEPS: usize = 20;

/// The turns about y by `2π i / 20`, i = 0..19, computed once.
static TURNS: std::sync::LazyLock<[Matrix3<f64>; SYMMETRY_STEPS]> =
    std::sync::LazyLock::new(|| {
        std::array::from_fn(|i| {
            let theta = 2.0 * std::f64::consts::PI * i as f64 / SYMMETRY_STEPS as f64;
            let (s, c) = theta.sin_cos();
            #[rustfmt::skip]
        let turn = Matrix3::new(
            c, 0.0, s,
            0.0, 1.0, 0.0,
            -s, 0.0, c,
        );
            turn
        })
    });

/// The axis-aligned box (min, max corners) in the camera frame around a posed box.
///
/// A box centred on `t` with half-extents `h` along the columns of `r` reaches, along
/// camera axis k, `Σ_j |r_kj| h_j` from its centre: the same extremes as the eight
/// corners, without building them.
fn camera_aabb(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    size: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let half = r.abs() * (size.abs() * 0.5);
    (t - half, t + half)
}

/// IoU of two axis-aligned boxes given as (min, max) corners.
fn aabb_iou(a: &(Vector3<f64>, Vector3<f64>), b: &(Vector3<f64>, Vector3<f64>)) -> f64 {
    let lo = a.0.sup(&b.0);
    let hi = a.1.inf(&b.1);
    let overlap = hi - lo;
    // The release treats boxes that merely touch (zero overlap) like disjoint ones.
    let intersection = if overlap.min() < 0.0 {
        0.0
    } else {
        overlap.product()
    };
    let union = (a.1 - a.0).product() + (b.1 - b.0).product() - intersection;
    let iou = intersection / union;
    // Degenerate (zero-volume or non-finite) boxes overlap nothing.
    if iou.is_finite() && union > 0.0 {
        iou
    } else {
        0.0
    }
}

/// The release's 3D IoU between a prediction and a ground truth.
///
/// It is the IoU of the camera-frame axis-aligned boxes around the two posed boxes (not
/// the IoU of the oriented boxes themselves). For a `y_symmetric` object the
/// prediction is also turned about its own y axis by `2π i / 20`, i = 0..19, and the
/// best IoU is kept, so an error about the symmetry axis costs nothing.
pub fn box_iou(pred: &PoseEstimate, gt: &PoseEstimate, y_symmetric: bool) -> f64 {
    let gt_box = camera_aabb(&gt.rotation, &gt.translation, &gt.size);
    if !y_symmetric {
        let pred_box = camera_aabb(&pred.rotation, &pred.translation, &pred.size);
        return aabb_iou(&pred_box, &gt_box);
    }
    let mut best = 0.0f64;
    for turn in TURNS.iter() {
        let pred_box = camera_aabb(&(pred.rotation * turn), &pred.translation, &pred.size);
        best = best.max(aabb_iou(&pred_box, &gt_box));
    }
    best
}

/// A rotation matrix with any uniform scale divided out, as the release does before
/// comparing rotations (it accepts scaled `sRT` matrices).
fn unscaled(r: &Matrix3<f64>) -> Matrix3<f64> {
    let det = r.determinant();
    if det.is_finite() && det > 0.0 {
        r / det.cbrt()
    } else {
        *r
    }
}

/// Rotation error in degrees.
///
/// For a `y_symmetric` object it is the angle between the two y axes (the second
/// columns); otherwise the geodesic angle `acos((tr(R_pred R_gtᵀ) − 1) / 2)`. Cosines
/// are clamped to [−1, 1]; the release clamps only the geodesic case, and for the y-axis
/// case an exactly parallel pair can then give NaN, which its threshold tests accept —
/// clamping gives 0°, the same verdict.
pub fn rotation_error_deg(pred: &Matrix3<f64>, gt: &Matrix3<f64>, y_symmetric: bool) -> f64 {
    let (p, g) = (unscaled(pred), unscaled(gt));
    let cos = if y_symmetric {
        let (yp, yg) = (p.column(1), g.column(1));
        yp.dot(&yg) / (yp.norm() * yg.norm())
    } else {
        ((p * g.transpose()).trace() - 1.0) / 2.0
    };
    cos.clamp(-1.0, 1.0).acos().to_degrees()
}

/// Translation error in centimetres (poses are in metres).
pub fn translation_error_cm(pred: &Vector3<f64>, gt: &Vector3<f64>) -> f64 {
    (pred - gt).norm() * 100.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn pose(rotation: Matrix3<f64>, t: [f64; 3], s: [f64; 3]) -> PoseEstimate {
        PoseEstimate {
            rotation,
            translation: Vector3::from(t),
            size: Vector3::from(s),
        }
    }

    fn about_y(deg: f64) -> Matrix3<f64> {
        *Rotation3::from_axis_angle(&Vector3::y_axis(), deg.to_radians()).matrix()
    }

    #[test]
    fn aabb_matches_the_extremes_of_the_eight_corners() {
        let r = *Rotation3::from_euler_angles(0.3, -1.1, 2.0).matrix();
        let p = pose(r, [0.1, -0.2, 0.7], [0.05, 0.12, 0.2]);
        let (lo, hi) = camera_aabb(&p.rotation, &p.translation, &p.size);
        let corners = p.box_corners();
        for k in 0..3 {
            let min = corners.iter().map(|c| c[k]).fold(f64::INFINITY, f64::min);
            let max = corners
                .iter()
                .map(|c| c[k])
                .fold(f64::NEG_INFINITY, f64::max);
            assert!((lo[k] - min).abs() < 1e-12 && (hi[k] - max).abs() < 1e-12);
        }
    }

    #[test]
    fn degenerate_boxes_have_zero_iou() {
        let gt = pose(Matrix3::identity(), [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]);
        assert_eq!(box_iou(&gt, &gt, false), 0.0);
        let nan = pose(Matrix3::identity(), [f64::NAN, 0.0, 1.0], [0.1, 0.1, 0.1]);
        let ok = pose(Matrix3::identity(), [0.0, 0.0, 1.0], [0.1, 0.1, 0.1]);
        assert_eq!(box_iou(&nan, &ok, true), 0.0);
    }

    #[test]
    fn rotation_error_of_a_turn_about_y() {
        // 90° about y: geodesic 90°, y axes unchanged.
        let r = about_y(90.0);
        assert!((rotation_error_deg(&r, &Matrix3::identity(), false) - 90.0).abs() < 1e-9);
        assert!(rotation_error_deg(&r, &Matrix3::identity(), true).abs() < 1e-6);
        // A 30° tilt about x moves the y axis by 30°.
        let tilt = *Rotation3::from_axis_angle(&Vector3::x_axis(), 30f64.to_radians()).matrix();
        assert!((rotation_error_deg(&tilt, &Matrix3::identity(), true) - 30.0).abs() < 1e-9);
        // A scaled rotation (sRT) compares like its rotation.
        assert!((rotation_error_deg(&(r * 2.0), &Matrix3::identity(), false) - 90.0).abs() < 1e-9);
        let cm = translation_error_cm(&Vector3::new(0.03, 0.04, 1.0), &Vector3::new(0.0, 0.0, 1.0));
        assert!((cm - 5.0).abs() < 1e-12);
    }
}

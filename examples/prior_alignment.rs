//! How well each REAL275 instance's canonical frame agrees with its category prior:
//! both shapes scaled to the unit box per axis, the instance turned by rotation-only ICP
//! (nearest neighbours both ways, from the identity) onto the prior. A large offset with
//! an unchanged Chamfer distance means the shape does not pin the frame down: the
//! rotation the network has to learn is not the one that matches the prior best
//! (docs/training.md, "Session 6"). A second table turns each test instance onto each
//! train instance of its category the same way: how far the frames of the instance shapes
//! the final alignment may fit lie from a new instance's (docs/training.md, "Session 20").
//!
//! ```sh
//! cargo run --release --example prior_alignment
//! ```

use georef::priors::Priors;
use georef::synth::{ModelLibrary, Split};
use nalgebra::{Matrix3, Rotation3, Vector3};

/// Scales a point set to the unit box per axis (2·max|p| = 1 on every axis).
fn unit_box(points: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
    let half = points.iter().fold(Vector3::zeros(), |m: Vector3<f64>, p| m.sup(&p.abs()));
    points.iter().map(|p| p.component_div(&(2.0 * half))).collect()
}

/// For each point of `a`, its nearest point of `b` and the distance.
fn nearest(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Vec<(usize, f64)> {
    a.iter()
        .map(|p| {
            b.iter()
                .enumerate()
                .map(|(j, q)| (j, (p - q).norm_squared()))
                .fold((0, f64::INFINITY), |best, c| if c.1 < best.1 { c } else { best })
        })
        .map(|(j, d2)| (j, d2.sqrt()))
        .collect()
}

/// The symmetric Chamfer distance of `inst` turned by `r` to `prior`.
fn chamfer(inst: &[Vector3<f64>], prior: &[Vector3<f64>], r: &Matrix3<f64>) -> f64 {
    let turned: Vec<Vector3<f64>> = inst.iter().map(|p| r * p).collect();
    let mean = |v: Vec<(usize, f64)>| v.iter().map(|x| x.1).sum::<f64>() / v.len() as f64;
    0.5 * (mean(nearest(&turned, prior)) + mean(nearest(prior, &turned)))
}

/// Rotation-only ICP of `inst` onto `prior` from the identity (Kabsch on both
/// directions' correspondences each round).
fn align(inst: &[Vector3<f64>], prior: &[Vector3<f64>]) -> Matrix3<f64> {
    let mut r = Matrix3::identity();
    for _ in 0..40 {
        let turned: Vec<Vector3<f64>> = inst.iter().map(|p| r * p).collect();
        let mut pairs: Vec<(Vector3<f64>, Vector3<f64>)> = nearest(&turned, prior).into_iter().enumerate().map(|(i, (j, _))| (inst[i], prior[j])).collect();
        pairs.extend(nearest(prior, &turned).into_iter().enumerate().map(|(j, (i, _))| (inst[i], prior[j])));
        let n = pairs.len() as f64;
        let ca = pairs.iter().map(|p| p.0).sum::<Vector3<f64>>() / n;
        let cb = pairs.iter().map(|p| p.1).sum::<Vector3<f64>>() / n;
        let h = pairs.iter().fold(Matrix3::zeros(), |h, (a, b)| h + (a - ca) * (b - cb).transpose());
        let svd = h.svd(true, true);
        let (Some(u), Some(vt)) = (svd.u, svd.v_t) else { break };
        let d = (vt.transpose() * u.transpose()).determinant().signum();
        r = vt.transpose() * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    }
    r
}

fn main() -> anyhow::Result<()> {
    let library = ModelLibrary::load(&ModelLibrary::default_dir())?;
    let priors = Priors::load_dir(&Priors::shipped_dir())?;
    println!("{:<6} {:<24} {:>9} {:>16} {:>15}", "split", "instance", "offset °", "Chamfer at I", "after ICP");
    for model in library.models() {
        let Some(prior) = priors.get(model.category) else { continue };
        let prior = unit_box(&prior.iter().map(|p| p.cast::<f64>()).collect::<Vec<_>>());
        let inst = unit_box(&model.surfels.points.iter().map(|p| p.cast::<f64>()).collect::<Vec<_>>());
        let r = align(&inst, &prior);
        let offset = Rotation3::from_matrix_unchecked(r).angle().to_degrees();
        println!(
            "{:<6} {:<24} {:>9.1} {:>16.4} {:>15.4}",
            model.split.to_string(),
            model.name,
            offset,
            chamfer(&inst, &prior, &Matrix3::identity()),
            chamfer(&inst, &prior, &r)
        );
    }
    println!();
    println!("{:<24} {:<24} {:>9} {:>16} {:>15}", "test instance", "train instance", "offset °", "Chamfer at I", "after ICP");
    let unit = |m: &georef::synth::ObjectModel| unit_box(&m.surfels.points.iter().map(|p| p.cast::<f64>()).collect::<Vec<_>>());
    for test in library.split(Split::Test) {
        for train in library.split(Split::Train).into_iter().filter(|t| t.category == test.category) {
            let (a, b) = (unit(test), unit(train));
            let r = align(&a, &b);
            let offset = Rotation3::from_matrix_unchecked(r).angle().to_degrees();
            println!("{:<24} {:<24} {:>9.1} {:>16.4} {:>15.4}", test.name, train.name, offset, chamfer(&a, &b, &Matrix3::identity()), chamfer(&a, &b, &r));
        }
    }
    Ok(())
}

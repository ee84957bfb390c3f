//! Local surface estimates of a sampled point set: normals and point spacing.
//!
//! The object models and the category priors are 1024 surface samples without faces;
//! the renderer needs an oriented disc per sample and point-to-plane ICP needs normals.
//! Both come from the k nearest neighbours of each point (brute force: the sets are
//! small and this runs once per model).

use nalgebra::{Matrix3, Vector3};

/// Neighbours used for the normal's plane fit.
pub const NORMAL_NEIGHBOURS: usize = 12;
/// Neighbours whose mean distance is a point's local spacing.
pub const SPACING_NEIGHBOURS: usize = 4;

/// Per-point normal (unit, unoriented) and local spacing of a point set.
#[derive(Debug, Clone, PartialEq)]
pub struct Surface {
    /// The unit normal of the plane fitted to each point's neighbourhood.
    pub normals: Vec<Vector3<f32>>,
    /// The mean distance of each point to its [`SPACING_NEIGHBOURS`] nearest neighbours.
    pub spacing: Vec<f32>,
    /// The mean offset of each point's [`NORMAL_NEIGHBOURS`] neighbours, projected on
    /// its tangent plane: about zero inside a surface, pointing inwards (about half the
    /// spacing long) on its border.
    pub inward: Vec<Vector3<f32>>,
}

/// A point is on a border when its neighbours' mean tangent offset exceeds this
/// fraction of its spacing (inside a surface it is about 0.1–0.2).
pub const BORDER_RATIO: f32 = 0.4;

/// A point set prepared for splatting: one disc per point.
#[derive(Debug, Clone, PartialEq)]
pub struct Surfels {
    /// Disc centres (metres, in the set's own frame).
    pub points: Vec<Vector3<f32>>,
    /// Unit normals (unoriented).
    pub normals: Vec<Vector3<f32>>,
    /// Local point spacing (metres): the disc radius is a multiple of it.
    pub spacing: Vec<f32>,
    /// For points on the border of an open surface (a laptop's screen edge, a bowl's
    /// rim), the unit tangent direction towards the surface; zero elsewhere. The
    /// renderer clips such discs so they do not overhang the border.
    pub border: Vec<Vector3<f32>>,
}

impl Surfels {
    /// Estimates the discs of a point set (O(n²): once per model).
    pub fn from_points(points: Vec<Vector3<f32>>) -> Surfels {
        let s = estimate(&points);
        let border = s
            .inward
            .iter()
            .zip(&s.spacing)
            .map(|(v, sp)| if v.norm() > BORDER_RATIO * sp { v.normalize() } else { Vector3::zeros() })
            .collect();
        Surfels { points, normals: s.normals, spacing: s.spacing, border }
    }
}

/// Estimates normals and spacing; a set with fewer than 3 points gets +z normals and
/// zero spacing (there is no surface to fit).
pub fn estimate(points: &[Vector3<f32>]) -> Surface {
    let n = points.len();
    let k = NORMAL_NEIGHBOURS.min(n.saturating_sub(1));
    let mut normals = Vec::with_capacity(n);
    let mut spacing = Vec::with_capacity(n);
    let mut inward = Vec::with_capacity(n);
    let mut dist: Vec<(f32, usize)> = Vec::with_capacity(n);
    for (i, p) in points.iter().enumerate() {
        dist.clear();
        dist.extend(points.iter().enumerate().filter(|&(j, _)| j != i).map(|(j, q)| ((q - p).norm_squared(), j)));
        if k < 2 {
            normals.push(Vector3::z());
            spacing.push(0.0);
            inward.push(Vector3::zeros());
            continue;
        }
        dist.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
        let near = &mut dist[..k];
        near.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        let ks = SPACING_NEIGHBOURS.min(k);
        spacing.push(near[..ks].iter().map(|(d, _)| d.sqrt()).sum::<f32>() / ks as f32);
        let mean: Vector3<f64> =
            near.iter().map(|&(_, j)| points[j].cast::<f64>()).sum::<Vector3<f64>>() / k as f64;
        let mut cov = Matrix3::<f64>::zeros();
        for &(_, j) in near.iter() {
            let d = points[j].cast::<f64>() - mean;
            cov += d * d.transpose();
        }
        let eig = cov.symmetric_eigen();
        let (imin, _) = eig
            .eigenvalues
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .expect("3 eigenvalues");
        let nrm = eig.eigenvectors.column(imin).into_owned().normalize();
        let off = mean - p.cast::<f64>();
        inward.push((off - nrm * nrm.dot(&off)).cast::<f32>());
        normals.push(nrm.cast::<f32>());
    }
    Surface { normals, spacing, inward }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grid_in_a_plane_has_the_plane_normal_and_its_spacing() {
        let pts: Vec<Vector3<f32>> =
            (0..100).map(|i| Vector3::new((i % 10) as f32 * 0.01, (i / 10) as f32 * 0.01, 0.5)).collect();
        let s = estimate(&pts);
        for (i, (n, d)) in s.normals.iter().zip(&s.spacing).enumerate() {
            assert!(n.z.abs() > 0.999, "normal {n:?}");
            let interior = (1..9).contains(&(i % 10)) && (1..9).contains(&(i / 10));
            let inward = s.inward[i];
            assert!(inward.z.abs() < 1e-6, "tangent");
            if interior {
                assert!((*d - 0.01).abs() < 1e-4, "spacing {d} at {i}");
            }
            if i % 10 == 0 && (2..8).contains(&(i / 10)) {
                // Left border: the neighbours lie towards +x.
                assert!(inward.x > 0.004 && inward.y.abs() < 1e-3, "border {inward:?}");
            }
        }
    }
}

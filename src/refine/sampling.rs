//! The release's test-time sampling of the observed points: a ball around the initial
//! translation, grown until it holds a few points, then resampled to the network's N.

use nalgebra::{Point3, Vector3};
use rand::Rng;

/// The ball's radius is this fraction of the initial box diagonal |s0|.
pub const RADIUS_FACTOR: f64 = 0.6;
/// The smallest ball radius (metres), for tiny or degenerate initial sizes.
pub const MIN_RADIUS_M: f64 = 0.05;
/// The ball grows while it holds fewer points than this.
pub const MIN_INSIDE: usize = 10;
/// Each growth multiplies the radius by this.
pub const GROWTH: f64 = 1.1;
/// At most this many growths.
pub const MAX_GROWTHS: usize = 10;

/// The outcome of [`ball_sample`].
#[derive(Debug, Clone, PartialEq)]
pub struct BallSample {
    /// Exactly N points (camera frame), drawn from the selected set.
    pub points: Vec<Vector3<f32>>,
    /// The final ball radius (metres).
    pub radius: f64,
    /// How many input points were inside the final ball; 0 means none were and the
    /// whole cloud was used instead.
    pub inside: usize,
}

/// Selects the observed points the way the release's test path does.
///
/// Keeps the points strictly within `r = max(0.6 |s0|, 0.05 m)` of `t0`; while fewer than
/// 10 are inside, grows r by 10 % (at most 10 times); if none is inside even then,
/// keeps the whole cloud. The selected set is repeated until it has at least `n`
/// points and `n` of them are drawn without replacement. Returns `None` when `points`
/// is empty or `n` is 0. `points` must be finite (the caller drops the rest).
pub fn ball_sample<R: Rng + ?Sized>(
    points: &[Point3<f32>],
    center: &Vector3<f64>,
    size: &Vector3<f64>,
    n: usize,
    rng: &mut R,
) -> Option<BallSample> {
    if points.is_empty() || n == 0 {
        return None;
    }
    let dist2: Vec<f64> = points.iter().map(|p| (p.coords.cast::<f64>() - center).norm_squared()).collect();
    let count_within = |r: f64| dist2.iter().filter(|&&d| d < r * r).count();

    let mut radius = (RADIUS_FACTOR * size.norm()).max(MIN_RADIUS_M);
    let mut inside = count_within(radius);
    let mut growths = 0;
    while inside < MIN_INSIDE && growths < MAX_GROWTHS {
        radius *= GROWTH;
        inside = count_within(radius);
        growths += 1;
    }
    let selected: Vec<Vector3<f32>> = if inside == 0 {
        points.iter().map(|p| p.coords).collect()
    } else {
        points
            .iter()
            .zip(&dist2)
            .filter(|(_, &d)| d < radius * radius)
            .map(|(p, _)| p.coords)
            .collect()
    };
    let copies = n.div_ceil(selected.len());
    let pool = selected.len() * copies;
    let picks = rand::seq::index::sample(rng, pool, n);
    let points = picks.iter().map(|i| selected[i % selected.len()]).collect();
    Some(BallSample { points, radius, inside })
}

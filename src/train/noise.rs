//! Training-time randomness: the initial pose drawn around the ground truth, and the
//! release's augmentations of the observed cloud.
//!
//! The release draws the initial pose with small widths (rotation std from
//! {10, 5, 2.5, 1.25}°, translation std per axis from {2, 1, 0.5} cm, size std from
//! {1, 0.5, 0.2} cm). Our benchmark's initial poses are SPD-like — rotation errors
//! 5–30° with a tail to 60°, translation 1–5 cm, size ±20 % — so a refiner trained
//! only on the release's widths would never have seen most of its inputs. The default
//! [`InitNoise::widened`] keeps the release's levels and adds wider ones (see
//! `docs/training.md` for the choice).

use crate::geometry::{Category, PoseEstimate};
use nalgebra::{Matrix3, Point3, Rotation3, Unit, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal, StandardNormal};

/// The distribution of the initial pose around the ground truth. For each sample one
/// level of each list is picked uniformly.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct InitNoise {
    /// Rotation noise levels (degrees): the angle about a uniform random axis is
    /// |N(0, std)|, redrawn while above `rot_max_deg`.
    pub rot_std_deg: Vec<f64>,
    /// The largest rotation error drawn (degrees).
    pub rot_max_deg: f64,
    /// Translation noise levels, std per axis (metres).
    pub trans_std_m: Vec<f64>,
    /// Absolute size noise levels, std per axis (metres), as the release.
    pub size_std_m: Vec<f64>,
    /// Relative size noise levels, std per axis (fraction of the true extent); the
    /// level 0 keeps only the absolute noise.
    pub size_std_rel: Vec<f64>,
    /// The translation error along the camera's viewing axis (z) is this many times the
    /// lateral ones: depth is what a detector gets most wrong (1: isotropic, the release).
    #[serde(default = "isotropic")]
    pub trans_z_stretch: f64,
    /// Levels of the pull of the initial size towards the category's mean size, one per
    /// sample: `s0 = s + λ (mean − s)` before the size noise, as a detector's regressed
    /// size (0: none, the release).
    #[serde(default = "no_pull")]
    pub size_pull: Vec<f64>,
    /// The mean size per category in class-id order (the train instances'); needed when
    /// a pull level is not 0.
    #[serde(default)]
    pub mean_size: Vec<[f64; 3]>,
}

fn isotropic() -> f64 {
    1.0
}

fn no_pull() -> Vec<f64> {
    vec![0.0]
}

impl InitNoise {
    /// The release's widths.
    pub fn release() -> InitNoise {
        InitNoise {
            rot_std_deg: vec![10.0, 5.0, 2.5, 1.25],
            rot_max_deg: 45.0,
            trans_std_m: vec![0.02, 0.01, 0.005],
            size_std_m: vec![0.01, 0.005, 0.002],
            size_std_rel: vec![0.0],
            trans_z_stretch: isotropic(),
            size_pull: no_pull(),
            mean_size: Vec::new(),
        }
    }

    /// The release's rotation widths with exact translation and size: isolates the
    /// rotation correction (a curriculum's first stage, or a diagnosis).
    pub fn rotation_only() -> InitNoise {
        InitNoise {
            trans_std_m: vec![0.0],
            size_std_m: vec![0.0],
            size_std_rel: vec![0.0],
            ..InitNoise::release()
        }
    }

    /// The release's widths plus wider levels that cover SPD-like initial poses
    /// (rotation to 60° and beyond, translation to 5 cm, size ±20 %).
    pub fn widened() -> InitNoise {
        InitNoise {
            rot_std_deg: vec![30.0, 20.0, 10.0, 5.0, 2.5],
            rot_max_deg: 75.0,
            trans_std_m: vec![0.04, 0.02, 0.01, 0.005],
            size_std_m: vec![0.01, 0.005, 0.002],
            size_std_rel: vec![0.15, 0.08, 0.0],
            ..InitNoise::release()
        }
    }

    /// [`InitNoise::widened`] with a detector's error shapes (issue 13): translation
    /// errors 1.5 times larger along the viewing ray, and in two of three samples the
    /// size pulled 30 or 60 % of the way towards `mean_size` (per category, class-id
    /// order), as a category-level detector regresses it.
    pub fn detector(mean_size: Vec<[f64; 3]>) -> InitNoise {
        InitNoise { trans_z_stretch: 1.5, size_pull: vec![0.0, 0.3, 0.6], mean_size, ..InitNoise::widened() }
    }

    /// Checks the lists are non-empty and every level finite and non-negative.
    pub fn validate(&self) -> Result<(), String> {
        let lists: [(&str, &[f64]); 4] = [
            ("rotation", &self.rot_std_deg),
            ("translation", &self.trans_std_m),
            ("size (absolute)", &self.size_std_m),
            ("size (relative)", &self.size_std_rel),
        ];
        for (name, l) in lists {
            if l.is_empty() || l.iter().any(|v| !v.is_finite() || *v < 0.0) {
                return Err(format!("{name} noise levels must be a non-empty list of finite values >= 0, got {l:?}"));
            }
        }
        if !(self.rot_max_deg > 0.0 && self.rot_max_deg <= 180.0) {
            return Err(format!("the largest rotation noise must be in (0, 180] degrees, got {}", self.rot_max_deg));
        }
        if !(self.trans_z_stretch.is_finite() && self.trans_z_stretch > 0.0) {
            return Err(format!("the translation noise's z stretch must be finite and > 0, got {}", self.trans_z_stretch));
        }
        if self.size_pull.is_empty() || self.size_pull.iter().any(|l| !(0.0..=1.0).contains(l)) {
            return Err(format!("size pull levels must be a non-empty list of values in [0, 1], got {:?}", self.size_pull));
        }
        if self.pulls() && self.mean_size.len() != Category::ALL.len() {
            return Err(format!("a size pull needs the mean size of all {} categories, got {}", Category::ALL.len(), self.mean_size.len()));
        }
        if self.mean_size.iter().flatten().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(format!("mean sizes must be finite and > 0, got {:?}", self.mean_size));
        }
        Ok(())
    }

    /// Whether any size pull level is not 0.
    fn pulls(&self) -> bool {
        self.size_pull.iter().any(|&l| l != 0.0)
    }

    /// Draws an initial estimate around `gt`, an object of `category`. The noise of the
    /// release's and the widened levels draws exactly what it drew before the detector
    /// shapes existed, so runs resume and reproduce unchanged.
    pub fn sample<R: Rng + ?Sized>(&self, gt: &PoseEstimate, category: Category, rng: &mut R) -> PoseEstimate {
        let pick = |l: &[f64], rng: &mut R| l[rng.random_range(0..l.len())];
        let rot_std = pick(&self.rot_std_deg, rng).to_radians();
        let max = self.rot_max_deg.to_radians();
        let angle = loop {
            let a = (rot_std * rng.sample::<f64, _>(StandardNormal)).abs();
            if a <= max {
                break a;
            }
        };
        let delta = Rotation3::from_axis_angle(&random_axis(rng), angle).into_inner();
        let t_std = pick(&self.trans_std_m, rng);
        let mut dt = Vector3::from_fn(|_, _| t_std * rng.sample::<f64, _>(StandardNormal));
        dt.z *= self.trans_z_stretch;
        let s_abs = pick(&self.size_std_m, rng);
        let s_rel = pick(&self.size_std_rel, rng);
        let centre = match self.mean_size.get(category.index()) {
            Some(mean) if self.pulls() => {
                let pull = pick(&self.size_pull, rng);
                gt.size + (Vector3::from(*mean) - gt.size) * pull
            }
            _ => gt.size,
        };
        let size = Vector3::from_fn(|i, _| {
            let noisy = centre[i] * (1.0 + s_rel * rng.sample::<f64, _>(StandardNormal))
                + s_abs * rng.sample::<f64, _>(StandardNormal);
            // Keep every extent a usable, positive size.
            noisy.max(0.3 * gt.size[i])
        });
        PoseEstimate { rotation: delta * gt.rotation, translation: gt.translation + dt, size }
    }
}

/// A uniformly distributed unit vector.
fn random_axis<R: Rng + ?Sized>(rng: &mut R) -> Unit<Vector3<f64>> {
    loop {
        let v = Vector3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal));
        if v.norm() > 1e-6 {
            return Unit::new_normalize(v);
        }
    }
}

/// The release's augmentations, with its probabilities.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Augment {
    /// Probability of dropping points, and the fraction dropped then.
    pub drop_prob: f64,
    /// See `drop_prob`.
    pub drop_fraction: f64,
    /// Probability of Gaussian depth noise, and its largest std (metres): each cloud
    /// gets a std drawn uniformly in [0, level], applied along the viewing ray.
    pub noise_prob: f64,
    /// See `noise_prob`.
    pub noise_level: f64,
    /// Probability of the box augmentation: the object stretched along its own axes
    /// by a factor in [1 − box_range, 1 + box_range] per axis (cloud and true size).
    pub box_prob: f64,
    /// See `box_prob`.
    pub box_range: f64,
    /// Probability of the pose augmentation: cloud and true pose rotated about the
    /// object centre by up to `pose_rot_deg` and shifted by up to `pose_shift_m` per axis.
    pub pose_prob: f64,
    /// See `pose_prob`.
    pub pose_rot_deg: f64,
    /// See `pose_prob`.
    pub pose_shift_m: f64,
}

impl Default for Augment {
    fn default() -> Self {
        Augment {
            drop_prob: 0.5,
            drop_fraction: 0.2,
            noise_prob: 0.9,
            noise_level: 0.01,
            box_prob: 0.5,
            box_range: 0.2,
            pose_prob: 0.5,
            pose_rot_deg: 15.0,
            pose_shift_m: 0.02,
        }
    }
}

impl Augment {
    /// No augmentation (the held-out evaluation set).
    pub fn none() -> Augment {
        Augment { drop_prob: 0.0, noise_prob: 0.0, box_prob: 0.0, pose_prob: 0.0, ..Augment::default() }
    }

    /// Augments one observed cloud and its ground truth in place.
    pub fn apply<R: Rng + ?Sized>(&self, points: &mut Vec<Point3<f32>>, gt: &mut PoseEstimate, rng: &mut R) {
        if rng.random_bool(self.box_prob.clamp(0.0, 1.0)) {
            let k = Vector3::from_fn(|_, _| 1.0 + rng.random_range(-self.box_range..=self.box_range));
            let (r, t) = (gt.rotation, gt.translation);
            for p in points.iter_mut() {
                let local = r.transpose() * (p.coords.cast::<f64>() - t);
                *p = Point3::from((r * local.component_mul(&k) + t).cast::<f32>());
            }
            gt.size = gt.size.component_mul(&k);
        }
        if rng.random_bool(self.pose_prob.clamp(0.0, 1.0)) {
            let angle = rng.random_range(0.0..=self.pose_rot_deg.to_radians());
            let d: Matrix3<f64> = Rotation3::from_axis_angle(&random_axis(rng), angle).into_inner();
            let shift = Vector3::from_fn(|_, _| rng.random_range(-self.pose_shift_m..=self.pose_shift_m));
            let t = gt.translation;
            for p in points.iter_mut() {
                *p = Point3::from((d * (p.coords.cast::<f64>() - t) + t + shift).cast::<f32>());
            }
            gt.rotation = d * gt.rotation;
            gt.translation = t + shift;
        }
        if points.len() > 10 && rng.random_bool(self.drop_prob.clamp(0.0, 1.0)) {
            let keep = ((1.0 - self.drop_fraction) * points.len() as f64).round().max(1.0) as usize;
            let idx = rand::seq::index::sample(rng, points.len(), keep);
            let mut picked: Vec<usize> = idx.into_vec();
            picked.sort_unstable();
            *points = picked.into_iter().map(|i| points[i]).collect();
        }
        if rng.random_bool(self.noise_prob.clamp(0.0, 1.0)) {
            let std = rng.random_range(0.0..=self.noise_level);
            if let Ok(normal) = Normal::new(0.0, std) {
                for p in points.iter_mut() {
                    let z = p.z as f64;
                    if z > 1e-6 {
                        // Depth noise moves the point along its viewing ray.
                        let nz = z + normal.sample(rng);
                        *p = Point3::from((p.coords.cast::<f64>() * (nz / z)).cast::<f32>());
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn gt() -> PoseEstimate {
        PoseEstimate {
            rotation: Rotation3::from_euler_angles(0.3, 0.2, 0.1).into_inner(),
            translation: Vector3::new(0.0, 0.0, 0.8),
            size: Vector3::new(0.1, 0.2, 0.1),
        }
    }

    #[test]
    fn rotation_only_noise_keeps_translation_and_size_exact() {
        let noise = InitNoise::rotation_only();
        noise.validate().unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let g = gt();
        let mut turned = 0;
        for _ in 0..200 {
            let e = noise.sample(&g, Category::Bottle, &mut rng);
            assert_eq!((e.translation, e.size), (g.translation, g.size));
            turned += (Rotation3::from_matrix_unchecked(e.rotation * g.rotation.transpose()).angle() > 1e-3) as usize;
        }
        assert!(turned > 190, "{turned} of 200 rotated");
    }

    #[test]
    fn widened_noise_covers_the_benchmark_range_and_respects_the_cap() {
        let noise = InitNoise::widened();
        noise.validate().unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let g = gt();
        let (mut over20, mut over5cm, mut size20) = (0, 0, 0);
        let n = 4000;
        for _ in 0..n {
            let e = noise.sample(&g, Category::Bottle, &mut rng);
            let ang = Rotation3::from_matrix_unchecked(e.rotation * g.rotation.transpose()).angle().to_degrees();
            assert!(ang <= 75.0 + 1e-9);
            over20 += (ang > 20.0) as usize;
            over5cm += ((e.translation - g.translation).norm() > 0.05) as usize;
            size20 += ((e.size.y / g.size.y - 1.0).abs() > 0.2) as usize;
            assert!(e.size.iter().all(|s| *s > 0.0));
        }
        // Wide errors are common but not the majority.
        for (what, k) in [("rot > 20°", over20), ("t > 5 cm", over5cm), ("size > 20 %", size20)] {
            assert!(k > n / 50 && k < n / 2, "{what}: {k} of {n}");
        }
        assert!(InitNoise { rot_std_deg: vec![], ..noise }.validate().is_err());
    }

    #[test]
    fn detector_noise_stretches_depth_and_pulls_sizes_to_the_mean() {
        let mean = [0.3, 0.1, 0.3];
        let mut means = vec![[1.0; 3]; 6];
        means[Category::Camera.index()] = mean;
        let noise = InitNoise::detector(means.clone());
        noise.validate().unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let g = gt();
        let (mut lateral, mut depth, mut towards, n) = (0.0, 0.0, 0usize, 3000);
        for _ in 0..n {
            let e = noise.sample(&g, Category::Camera, &mut rng);
            let dt = e.translation - g.translation;
            lateral += dt.x.abs() + dt.y.abs();
            depth += 2.0 * dt.z.abs();
            // x and z of the mean are larger than the true size, y smaller.
            towards += (e.size.x > g.size.x && e.size.y < g.size.y && e.size.z > g.size.z) as usize;
        }
        assert!((depth / lateral - 1.5).abs() < 0.1, "depth/lateral error ratio {}", depth / lateral);
        // Two in three samples are pulled; unpulled ones go that way by chance 1/8 of the time.
        assert!(towards > n / 2 && towards < 9 * n / 10, "{towards} of {n} pulled towards the mean");
        // Without a pull or a stretch the fields draw nothing: the widened draws are unchanged.
        let off = InitNoise { mean_size: means, ..InitNoise::widened() };
        let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(5), ChaCha8Rng::seed_from_u64(5));
        for _ in 0..50 {
            let (x, y) = (InitNoise::widened().sample(&g, Category::Camera, &mut a), off.sample(&g, Category::Camera, &mut b));
            assert_eq!((x.rotation, x.translation, x.size), (y.rotation, y.translation, y.size));
        }
        assert!(InitNoise { mean_size: vec![], ..noise.clone() }.validate().is_err());
        assert!(InitNoise { size_pull: vec![1.5], ..noise }.validate().is_err());
    }

    #[test]
    fn box_and_pose_augmentation_keep_cloud_and_ground_truth_consistent() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let g = gt();
        // Points on the corners of the true box stay on the corners of the augmented box.
        let mut pts: Vec<Point3<f32>> = g.box_corners().iter().map(|p| p.cast::<f32>()).collect();
        let aug = Augment { drop_prob: 0.0, noise_prob: 0.0, box_prob: 1.0, pose_prob: 1.0, ..Augment::default() };
        let mut g2 = g;
        aug.apply(&mut pts, &mut g2, &mut rng);
        assert!(g2.size != g.size && g2.translation != g.translation);
        for (p, c) in pts.iter().zip(g2.box_corners().iter()) {
            assert!((p.cast::<f64>() - c).norm() < 1e-5);
        }
    }

    #[test]
    fn point_drop_removes_a_fifth() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut pts = vec![Point3::new(0.0f32, 0.0, 1.0); 1000];
        let aug = Augment { drop_prob: 1.0, noise_prob: 0.0, box_prob: 0.0, pose_prob: 0.0, ..Augment::default() };
        let mut g = gt();
        aug.apply(&mut pts, &mut g, &mut rng);
        assert_eq!(pts.len(), 800);
    }
}

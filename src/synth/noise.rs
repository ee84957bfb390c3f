//! The noise models: depth sensor, segmentation masks, and the initial estimates.
//!
//! Every default is a number stated here and in `docs/synth.md`; `none()` turns a
//! model off (the consistency tests render noise-free scenes).

use crate::geometry::PoseEstimate;
use crate::synth::render::Render;
use nalgebra::{Rotation3, Unit, Vector3};
use rand::Rng;
use rand_distr::StandardNormal;

/// Depth sensor noise: distance-dependent Gaussian depth noise and missing pixels.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SensorNoise {
    /// Depth noise std at 0.4 m (metres): σ(z) = base + quad·(z − 0.4)², after
    /// the axial noise model of Nguyen et al. (2012) for structured-light sensors,
    /// scaled up a little towards REAL275's Structure Sensor.
    pub depth_sigma_base_m: f64,
    /// The quadratic growth of the depth noise std (metres per m²).
    pub depth_sigma_quad: f64,
    /// Probability that any pixel is missing.
    pub dropout: f64,
    /// Probability that a pixel on a depth discontinuity is missing (real sensors lose
    /// most silhouette pixels).
    pub edge_dropout: f64,
    /// A depth step larger than this between 4-neighbours (metres) is a discontinuity.
    pub edge_jump_m: f64,
    /// Probability that a kept pixel on a discontinuity is a flying pixel: its depth is
    /// mixed with the far side's (time-of-flight and stereo sensors average across
    /// edges). 0 in the default model (older configs read as 0).
    #[serde(default)]
    pub flying_pixel_prob: f64,
    /// Depth quantisation step (metres; 0: none). Real sensors report millimetres or
    /// coarser disparity steps.
    #[serde(default)]
    pub quantization_m: f64,
}

impl Default for SensorNoise {
    fn default() -> Self {
        SensorNoise {
            depth_sigma_base_m: 0.0015,
            depth_sigma_quad: 0.0025,
            dropout: 0.02,
            edge_dropout: 0.5,
            edge_jump_m: 0.02,
            flying_pixel_prob: 0.0,
            quantization_m: 0.0,
        }
    }
}

impl SensorNoise {
    /// A perfect sensor.
    pub fn none() -> Self {
        SensorNoise {
            depth_sigma_base_m: 0.0,
            depth_sigma_quad: 0.0,
            dropout: 0.0,
            edge_dropout: 0.0,
            edge_jump_m: 0.02,
            flying_pixel_prob: 0.0,
            quantization_m: 0.0,
        }
    }

    /// The depth noise std at depth `z` (metres).
    pub fn sigma(&self, z: f64) -> f64 {
        self.depth_sigma_base_m + self.depth_sigma_quad * (z - 0.4) * (z - 0.4)
    }

    /// The measured depth of each pixel of `render` (`NaN` where missing).
    pub fn apply<R: Rng + ?Sized>(&self, render: &Render, rng: &mut R) -> Vec<f32> {
        let w = render.viewport.width as usize;
        let h = render.viewport.height as usize;
        let d = &render.depth;
        let jump = self.edge_jump_m as f32;
        let mut out = vec![f32::NAN; d.len()];
        for row in 0..h {
            for col in 0..w {
                let i = row * w + col;
                let z = d[i];
                if !z.is_finite() {
                    continue;
                }
                if self.dropout > 0.0 && rng.random::<f64>() < self.dropout {
                    continue;
                }
                let mut z_seen = z;
                if self.edge_dropout > 0.0 || self.flying_pixel_prob > 0.0 {
                    let step = |j: usize| !(d[j] - z).abs().le(&jump);
                    // The first neighbour across a discontinuity (a farther one, or the void).
                    let across = [(col > 0).then(|| i - 1), (col + 1 < w).then(|| i + 1), (row > 0).then(|| i - w), (row + 1 < h).then(|| i + w)]
                        .into_iter()
                        .flatten()
                        .find(|&j| step(j));
                    if let Some(j) = across {
                        if self.edge_dropout > 0.0 && rng.random::<f64>() < self.edge_dropout {
                            continue;
                        }
                        if self.flying_pixel_prob > 0.0 && d[j].is_finite() && rng.random::<f64>() < self.flying_pixel_prob {
                            let a = rng.random::<f32>();
                            z_seen = z + a * (d[j] - z);
                        }
                    }
                }
                let sigma = self.sigma(z_seen as f64);
                let noise = if sigma > 0.0 { sigma * rng.sample::<f64, _>(StandardNormal) } else { 0.0 };
                let measured = z_seen + noise as f32;
                out[i] = if self.quantization_m > 0.0 {
                    let q = self.quantization_m as f32;
                    (measured / q).round() * q
                } else {
                    measured
                };
            }
        }
        out
    }
}

/// Segmentation-mask perturbation, as an instance segmenter's masks bleed into the
/// table and the neighbours, miss thin borders, or sit a few pixels off.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MaskNoise {
    /// Probability of dilating a mask.
    pub dilate_prob: f64,
    /// A dilation's radius is uniform in 1..=this (pixels).
    pub dilate_max_px: u32,
    /// Probability of eroding a mask (when it was not dilated).
    pub erode_prob: f64,
    /// An erosion's radius is uniform in 1..=this (pixels).
    pub erode_max_px: u32,
    /// Probability of shifting a mask.
    pub shift_prob: f64,
    /// A shift is uniform in −this..=this pixels per axis.
    pub shift_max_px: u32,
}

impl Default for MaskNoise {
    fn default() -> Self {
        MaskNoise { dilate_prob: 0.5, dilate_max_px: 4, erode_prob: 0.3, erode_max_px: 2, shift_prob: 0.5, shift_max_px: 3 }
    }
}

impl MaskNoise {
    /// Exact masks.
    pub fn none() -> Self {
        MaskNoise { dilate_prob: 0.0, dilate_max_px: 0, erode_prob: 0.0, erode_max_px: 0, shift_prob: 0.0, shift_max_px: 0 }
    }

    /// Perturbs a row-major `w × h` mask in place.
    pub fn perturb<R: Rng + ?Sized>(&self, mask: &mut Vec<bool>, w: usize, h: usize, rng: &mut R) {
        if self.dilate_max_px > 0 && rng.random::<f64>() < self.dilate_prob {
            let r = rng.random_range(1..=self.dilate_max_px) as i64;
            *mask = morph(mask, w, h, r, true);
        } else if self.erode_max_px > 0 && rng.random::<f64>() < self.erode_prob {
            let r = rng.random_range(1..=self.erode_max_px) as i64;
            *mask = morph(mask, w, h, r, false);
        }
        if self.shift_max_px > 0 && rng.random::<f64>() < self.shift_prob {
            let m = self.shift_max_px as i64;
            let (dx, dy) = (rng.random_range(-m..=m), rng.random_range(-m..=m));
            let mut out = vec![false; mask.len()];
            for y in 0..h as i64 {
                for x in 0..w as i64 {
                    let (sx, sy) = (x - dx, y - dy);
                    if sx >= 0 && sy >= 0 && sx < w as i64 && sy < h as i64 {
                        out[(y * w as i64 + x) as usize] = mask[(sy * w as i64 + sx) as usize];
                    }
                }
            }
            *mask = out;
        }
    }
}

/// Dilation (`grow`) or erosion with a disc of radius `r` pixels; outside is empty.
fn morph(mask: &[bool], w: usize, h: usize, r: i64, grow: bool) -> Vec<bool> {
    let offsets: Vec<(i64, i64)> =
        (-r..=r).flat_map(|dy| (-r..=r).map(move |dx| (dx, dy))).filter(|(dx, dy)| dx * dx + dy * dy <= r * r).collect();
    let at = |x: i64, y: i64| x >= 0 && y >= 0 && x < w as i64 && y < h as i64 && mask[y as usize * w + x as usize];
    let mut out = vec![false; mask.len()];
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            out[y as usize * w + x as usize] = if grow {
                offsets.iter().any(|(dx, dy)| at(x + dx, y + dy))
            } else {
                offsets.iter().all(|(dx, dy)| at(x + dx, y + dy))
            };
        }
    }
    out
}

/// The initial-estimate noise model, shaped like a weak category-level estimator such
/// as SPD: rotation errors mostly 5–30° with a tail to 60°, translation errors of
/// 1–5 cm (larger along the viewing ray), sizes within about ±20 %, and a few
/// outliers far worse than that.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct InitNoise {
    /// Median rotation error (degrees); the angle is log-normal about a uniform axis.
    pub rot_median_deg: f64,
    /// Std of the log of the rotation angle.
    pub rot_log_sigma: f64,
    /// Largest rotation error of an inlier (degrees).
    pub rot_max_deg: f64,
    /// Median translation error (metres); the magnitude is log-normal.
    pub trans_median_m: f64,
    /// Std of the log of the translation magnitude.
    pub trans_log_sigma: f64,
    /// The error direction is uniform on the sphere stretched by this along the
    /// camera's z (depth is what estimators get most wrong).
    pub trans_z_stretch: f64,
    /// Std of the relative size error shared by the three axes.
    pub size_sigma: f64,
    /// Std of the extra relative size error of each axis.
    pub size_axis_sigma: f64,
    /// Probability that an estimate is an outlier: rotation error uniform in
    /// 60–150°, translation error ×2.5 and size errors ×2.
    pub outlier_prob: f64,
    /// The largest pull of the size towards the category's mean (train instances): the
    /// size starts from `s + u · size_pull · (mean − s)`, u uniform in [0, 1], before
    /// the size errors; 0: no pull.
    #[serde(default)]
    pub size_pull: f64,
}

/// Relative size factors are kept within [1 − this, 1 + this].
pub const MAX_RELATIVE_SIZE_ERROR: f64 = 0.6;

impl Default for InitNoise {
    fn default() -> Self {
        InitNoise {
            rot_median_deg: 10.0,
            rot_log_sigma: 0.6,
            rot_max_deg: 60.0,
            trans_median_m: 0.018,
            trans_log_sigma: 0.45,
            trans_z_stretch: 1.5,
            size_sigma: 0.08,
            size_axis_sigma: 0.04,
            outlier_prob: 0.05,
            size_pull: 0.0,
        }
    }
}

impl InitNoise {
    /// Initial estimates equal to the ground truth.
    pub fn none() -> Self {
        InitNoise {
            rot_median_deg: 0.0,
            rot_log_sigma: 0.0,
            rot_max_deg: 0.0,
            trans_median_m: 0.0,
            trans_log_sigma: 0.0,
            trans_z_stretch: 1.0,
            size_sigma: 0.0,
            size_axis_sigma: 0.0,
            outlier_prob: 0.0,
            size_pull: 0.0,
        }
    }

    /// Checks that every parameter is finite and in range.
    pub fn validate(&self) -> Result<(), String> {
        let nonneg = [
            ("rot_median_deg", self.rot_median_deg),
            ("rot_log_sigma", self.rot_log_sigma),
            ("rot_max_deg", self.rot_max_deg),
            ("trans_median_m", self.trans_median_m),
            ("trans_log_sigma", self.trans_log_sigma),
            ("size_sigma", self.size_sigma),
            ("size_axis_sigma", self.size_axis_sigma),
        ];
        for (name, v) in nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("initial-pose noise {name} = {v} must be finite and >= 0"));
            }
        }
        if self.rot_max_deg > 180.0 {
            return Err(format!("initial-pose noise rot_max_deg = {} must be <= 180", self.rot_max_deg));
        }
        if !(self.trans_z_stretch.is_finite() && self.trans_z_stretch > 0.0) {
            return Err(format!("initial-pose noise trans_z_stretch = {} must be > 0", self.trans_z_stretch));
        }
        check_probability("initial-pose size_pull", self.size_pull)?;
        check_probability("initial-pose outlier_prob", self.outlier_prob)
    }

    /// Draws an initial estimate around the ground truth `gt`, whose category's mean size
    /// is `mean` (used only with a size pull; without one the draws are those of a
    /// config without the field).
    pub fn sample<R: Rng + ?Sized>(&self, gt: &PoseEstimate, mean: Option<&Vector3<f64>>, rng: &mut R) -> PoseEstimate {
        let outlier = self.outlier_prob > 0.0 && rng.random::<f64>() < self.outlier_prob;
        let normal = |rng: &mut R| rng.sample::<f64, _>(StandardNormal);
        let angle_deg = if outlier {
            rng.random_range(60.0..150.0)
        } else if self.rot_median_deg > 0.0 {
            (self.rot_median_deg * (self.rot_log_sigma * normal(rng)).exp()).min(self.rot_max_deg)
        } else {
            0.0
        };
        let axis = random_unit(rng, 1.0);
        let err = Rotation3::from_axis_angle(&axis, angle_deg.to_radians());
        let rotation = err.matrix() * gt.rotation;
        let factor = if outlier { 2.5 } else { 1.0 };
        let magnitude = if self.trans_median_m > 0.0 {
            self.trans_median_m * (self.trans_log_sigma * normal(rng)).exp() * factor
        } else {
            0.0
        };
        let translation = gt.translation + random_unit(rng, self.trans_z_stretch).into_inner() * magnitude;
        let size_factor = if outlier { 2.0 } else { 1.0 };
        let common = self.size_sigma * size_factor * normal(rng);
        let centre = match mean {
            Some(mean) if self.size_pull > 0.0 => gt.size + (mean - gt.size) * (self.size_pull * rng.random::<f64>()),
            _ => gt.size,
        };
        let size = centre.map(|s| {
            let rel = (common + self.size_axis_sigma * size_factor * normal(rng))
                .clamp(-MAX_RELATIVE_SIZE_ERROR, MAX_RELATIVE_SIZE_ERROR);
            s * (1.0 + rel)
        });
        PoseEstimate { rotation, translation, size }
    }
}

/// A probability in [0, 1], or a message naming it.
pub(crate) fn check_probability(name: &str, p: f64) -> Result<(), String> {
    if (0.0..=1.0).contains(&p) {
        Ok(())
    } else {
        Err(format!("{name} = {p} must be a probability in [0, 1]"))
    }
}

/// A random unit vector, uniform on the sphere stretched by `z_stretch` along z.
fn random_unit<R: Rng + ?Sized>(rng: &mut R, z_stretch: f64) -> Unit<Vector3<f64>> {
    loop {
        let v = Vector3::new(
            rng.sample::<f64, _>(StandardNormal),
            rng.sample::<f64, _>(StandardNormal),
            rng.sample::<f64, _>(StandardNormal) * z_stretch,
        );
        if let Some(u) = Unit::try_new(v, 1e-9) {
            return u;
        }
    }
}

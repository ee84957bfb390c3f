//! Camera sequences around a static scene: what a tracker sees between detections.
//!
//! A [`SequenceGenerator`] places one scene's objects once and moves the camera along a
//! smooth path around them, hand-held or robot-arm-like, at [`SequenceConfig::fps`].
//! Every frame is rendered with its own sensor and mask noise, and carries ground truth
//! and a fresh detector-like initial estimate per object; which frames publish their
//! detections is the caller's choice ([`SequenceConfig::detect_every`]). Objects keep
//! their placement slot as their id across the sequence, so a cloud that leaves the view
//! (occluded, out of the image) and comes back has the same id.
//!
//! Frame `i` of sequence `k` is a pure function of `(seed, k, i)`: the layout and the
//! camera path come from ChaCha8 stream `u64::MAX − k`, frame `i`'s noise from stream
//! `k·2³² + i`.

use crate::synth::model::ModelLibrary;
use crate::synth::scene::{look_at, Frame, SceneConfig, SceneError, SceneGenerator, WorldObject};
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::TAU;
use std::fmt;
use std::str::FromStr;

/// The fastest camera centre speed a path is drawn with (m/s).
pub const MAX_LINEAR_SPEED: f64 = 0.3;
/// Most frames of one sequence (its frame index shares a 64-bit stream id with `k`).
pub const MAX_SEQUENCE_FRAMES: u64 = 1 << 32;

/// How the camera moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motion {
    /// A person walking slowly around the table: a steady orbit with the shake of a
    /// hand (look-point jitter 0.4–1.3 Hz, roll wobble, breathing-slow distance and
    /// elevation changes).
    HandHeld,
    /// A wrist camera on an arm sweeping back and forth over the table: sinusoidal
    /// azimuth sweeps with slow elevation and distance changes, no shake, no roll.
    RobotArm,
}

impl Motion {
    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Motion::HandHeld => "hand-held",
            Motion::RobotArm => "robot-arm",
        }
    }
}

impl fmt::Display for Motion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Motion {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "hand-held" => Ok(Motion::HandHeld),
            "robot-arm" => Ok(Motion::RobotArm),
            other => Err(format!("unknown motion {other:?} (expected hand-held or robot-arm)")),
        }
    }
}

/// What a sequence is, besides its scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SequenceConfig {
    /// The camera's motion.
    pub motion: Motion,
    /// Frames per second (the depth camera's rate).
    pub fps: f64,
    /// Detections are published on frames `0, N, 2N, …` (the detector's slower rate).
    pub detect_every: u64,
    /// Which sequence of the seed (each has its own scene and path).
    pub index: u64,
}

impl Default for SequenceConfig {
    fn default() -> Self {
        SequenceConfig { motion: Motion::HandHeld, fps: 30.0, detect_every: 10, index: 0 }
    }
}

impl SequenceConfig {
    /// Checks every parameter, naming the first bad one.
    pub fn validate(&self) -> Result<(), SceneError> {
        if !(self.fps.is_finite() && (1.0..=240.0).contains(&self.fps)) {
            return Err(SceneError::Config(format!("fps {} must be within 1..=240", self.fps)));
        }
        if self.detect_every == 0 || self.detect_every > 10_000 {
            return Err(SceneError::Config(format!("detect_every {} must be within 1..=10000", self.detect_every)));
        }
        if self.index >= 1 << 31 {
            return Err(SceneError::Config(format!("sequence index {} must be below 2^31", self.index)));
        }
        Ok(())
    }
}

/// A smooth camera path around a look point (world frame, z up).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraPath {
    motion: Motion,
    look: Vector3<f64>,
    azimuth: f64,
    elevation: f64,
    distance: f64,
    /// Hand-held: orbit rate (rad/s). Robot arm: peak sweep rate (rad/s).
    rate: f64,
    /// Robot arm: sweep amplitude (rad).
    sweep: f64,
    /// Phases of the periodic terms.
    phase: [f64; 8],
}

impl CameraPath {
    /// Draws a path of `motion` around `look`, with a start elevation and distance
    /// inside the scene's ranges.
    pub fn draw<R: Rng + ?Sized>(motion: Motion, look: Vector3<f64>, scene: &SceneConfig, rng: &mut R) -> CameraPath {
        let elev_lo = scene.elevation_min_deg.max(30.0).min(scene.elevation_max_deg);
        let elev_hi = scene.elevation_max_deg.min(55.0).max(elev_lo);
        let elevation = rng.random_range(elev_lo..=elev_hi).to_radians();
        // Far enough that the whole table area stays in the image while the camera moves.
        let dist_lo = scene.distance_min_m.max(0.55).min(scene.distance_max_m);
        let dist_hi = scene.distance_max_m.min(0.85).max(dist_lo);
        let distance = rng.random_range(dist_lo..=dist_hi);
        let azimuth = rng.random_range(0.0..TAU);
        let radius = distance * elevation.cos();
        let (rate, sweep) = match motion {
            Motion::HandHeld => {
                let rate = rng.random_range(8.0f64..20.0).to_radians().min(0.8 * MAX_LINEAR_SPEED / radius);
                (if rng.random_bool(0.5) { rate } else { -rate }, 0.0)
            }
            Motion::RobotArm => {
                let sweep = rng.random_range(25.0f64..45.0).to_radians();
                let peak = rng.random_range(18.0f64..45.0).to_radians().min(MAX_LINEAR_SPEED / radius);
                (peak, sweep)
            }
        };
        let mut phase = [0.0; 8];
        for p in &mut phase {
            *p = rng.random_range(0.0..TAU);
        }
        CameraPath { motion, look, azimuth, elevation, distance, rate, sweep, phase }
    }

    /// The camera at time `t` seconds: (world-to-camera rotation, centre).
    pub fn camera(&self, t: f64) -> (Matrix3<f64>, Vector3<f64>) {
        let p = &self.phase;
        let wave = |amp: f64, hz: f64, phase: f64| amp * (TAU * hz * t + phase).sin();
        let (azim, elev, dist, look, roll) = match self.motion {
            Motion::HandHeld => {
                let azim = self.azimuth + self.rate * t;
                let elev = self.elevation + wave(5f64.to_radians(), 0.12, p[0]);
                let dist = self.distance + wave(0.05, 0.2, p[1]);
                let jitter = Vector3::new(
                    wave(0.010, 0.45, p[2]) + wave(0.004, 1.3, p[3]),
                    wave(0.010, 0.55, p[4]) + wave(0.004, 1.1, p[5]),
                    wave(0.006, 0.7, p[6]),
                );
                let roll = wave(3f64.to_radians(), 0.4, p[7]) + wave(1f64.to_radians(), 1.2, p[2]);
                (azim, elev, dist, self.look + jitter, roll)
            }
            Motion::RobotArm => {
                // Peak rate = sweep · 2π / period.
                let period = TAU * self.sweep / self.rate;
                let azim = self.azimuth + self.sweep * (TAU * t / period + p[0]).sin();
                let elev = self.elevation + 8f64.to_radians() * (TAU * t / (2.3 * period) + p[1]).sin();
                let dist = self.distance + 0.06 * (TAU * t / (1.7 * period) + p[2]).sin();
                (azim, elev, dist, self.look, 0.0)
            }
        };
        let centre = look + dist * Vector3::new(elev.cos() * azim.cos(), elev.cos() * azim.sin(), elev.sin());
        (look_at(&look, &centre, roll), centre)
    }
}

/// The camera's speed over a stretch of frames.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotionStats {
    /// Mean speed of the camera centre (m/s).
    pub mean_linear: f64,
    /// Highest frame-to-frame speed of the camera centre (m/s).
    pub max_linear: f64,
    /// Mean rotation rate (degrees/s).
    pub mean_angular: f64,
    /// Highest frame-to-frame rotation rate (degrees/s).
    pub max_angular: f64,
}

/// One frame of a sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceFrame {
    /// The rendered frame; `objects[k].slot` is the object's id within the sequence and
    /// `objects[k].initial` a fresh detector-like estimate.
    pub frame: Frame,
    /// Whether the detector ran on this frame (`index % detect_every == 0`).
    pub detected: bool,
    /// Seconds since the sequence's first frame.
    pub time_s: f64,
}

/// Generates the frames of one camera sequence over one static scene.
#[derive(Debug, Clone)]
pub struct SequenceGenerator {
    scene: SceneGenerator,
    config: SequenceConfig,
    world: Vec<WorldObject>,
    path: CameraPath,
}

impl SequenceGenerator {
    /// Places the scene of sequence `config.index` and draws its camera path.
    pub fn new(library: &ModelLibrary, scene: SceneConfig, config: SequenceConfig) -> Result<SequenceGenerator, SceneError> {
        config.validate()?;
        let scene = SceneGenerator::new(library, scene)?;
        let mut rng = ChaCha8Rng::seed_from_u64(scene.config().seed);
        rng.set_stream(u64::MAX - config.index);
        let world = scene.place(&mut rng);
        let mut look = world.iter().map(|(_, _, p)| p).sum::<Vector3<f64>>() / world.len().max(1) as f64;
        // Objects' centres sit above the table; the path looks at their mean height.
        look.z = world.iter().map(|(_, _, p)| p.z).sum::<f64>() / world.len().max(1) as f64;
        let path = CameraPath::draw(config.motion, look, scene.config(), &mut rng);
        Ok(SequenceGenerator { scene, config, world, path })
    }

    /// The configuration.
    pub fn config(&self) -> &SequenceConfig {
        &self.config
    }

    /// Objects placed in the scene (not all are in view in every frame).
    pub fn objects(&self) -> usize {
        self.world.len()
    }

    /// The camera of frame `index`: (world-to-camera rotation, centre).
    pub fn camera(&self, index: u64) -> (Matrix3<f64>, Vector3<f64>) {
        self.path.camera(index as f64 / self.config.fps)
    }

    /// Frame `index` (below [`MAX_SEQUENCE_FRAMES`]).
    pub fn frame(&self, index: u64) -> SequenceFrame {
        let mut rng = ChaCha8Rng::seed_from_u64(self.scene.config().seed);
        rng.set_stream((self.config.index << 32) | (index % MAX_SEQUENCE_FRAMES));
        let (r_cw, centre) = self.camera(index);
        SequenceFrame {
            frame: self.scene.view(index, &self.world, &r_cw, &centre, &mut rng),
            detected: index % self.config.detect_every == 0,
            time_s: index as f64 / self.config.fps,
        }
    }

    /// The camera's speeds over frames `0..frames`.
    pub fn motion_stats(&self, frames: u64) -> MotionStats {
        let mut s = MotionStats::default();
        if frames < 2 {
            return s;
        }
        let mut prev = self.camera(0);
        for i in 1..frames {
            let cur = self.camera(i);
            let linear = (cur.1 - prev.1).norm() * self.config.fps;
            let r = prev.0 * cur.0.transpose();
            let angular = ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees() * self.config.fps;
            s.mean_linear += linear;
            s.mean_angular += angular;
            s.max_linear = s.max_linear.max(linear);
            s.max_angular = s.max_angular.max(angular);
            prev = cur;
        }
        s.mean_linear /= (frames - 1) as f64;
        s.mean_angular /= (frames - 1) as f64;
        s
    }

    /// How many placed objects frame `index`'s camera keeps in range and in the image.
    pub fn in_view(&self, index: u64) -> usize {
        let (r_cw, centre) = self.camera(index);
        self.scene.in_view_count(&self.world, &r_cw, &centre)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both motions stay within the hand-held / robot-arm envelope the sequences
    /// promise (0.05–0.3 m/s, 10–40°/s on average) over many drawn paths.
    #[test]
    fn paths_move_at_handheld_and_arm_speeds() {
        let scene = SceneConfig::default();
        for motion in [Motion::HandHeld, Motion::RobotArm] {
            for seed in 0..20u64 {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let path = CameraPath::draw(motion, Vector3::new(0.0, 0.0, 0.05), &scene, &mut rng);
                let fps = 30.0;
                let (mut lin, mut ang, mut max_lin) = (0.0, 0.0, 0.0f64);
                let n = 300;
                let mut prev = path.camera(0.0);
                for i in 1..=n {
                    let cur = path.camera(i as f64 / fps);
                    let l = (cur.1 - prev.1).norm() * fps;
                    let r = prev.0 * cur.0.transpose();
                    ang += ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees() * fps;
                    lin += l;
                    max_lin = max_lin.max(l);
                    // Still a rotation, and looking down at the table.
                    assert!((cur.0 * cur.0.transpose() - Matrix3::identity()).abs().max() < 1e-9);
                    assert!(cur.1.z > 0.1, "{motion} seed {seed}: camera below the table");
                    prev = cur;
                }
                let (lin, ang) = (lin / n as f64, ang / n as f64);
                assert!((0.05..=0.3).contains(&lin), "{motion} seed {seed}: mean {lin} m/s");
                assert!((10.0..=40.0).contains(&ang), "{motion} seed {seed}: mean {ang} deg/s");
                assert!(max_lin <= 0.45, "{motion} seed {seed}: peak {max_lin} m/s");
            }
        }
    }

    #[test]
    fn bad_configs_are_named() {
        let bad = SequenceConfig { detect_every: 0, ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("detect_every"));
        let bad = SequenceConfig { fps: f64::NAN, ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("fps"));
        assert_eq!("robot-arm".parse::<Motion>(), Ok(Motion::RobotArm));
        assert!("drone".parse::<Motion>().is_err());
    }
}

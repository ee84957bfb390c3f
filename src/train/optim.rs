//! AdamW with a saveable state, and the release's learning-rate schedule
//! (linear warm-up, flat, cosine anneal).
//!
//! candle_nn's AdamW keeps its moments private, so a resumed run could not continue
//! the same optimisation; this one stores them by variable name.

use candle_core::{backprop::GradStore, DType, Device, Result, Tensor, Var};
use std::collections::HashMap;
use std::path::Path;

/// AdamW hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamWConfig {
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator epsilon.
    pub eps: f64,
    /// Decoupled weight decay (the release uses none).
    pub weight_decay: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        AdamWConfig { beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 }
    }
}

/// One parameter with its two moments.
struct Slot {
    name: String,
    var: Var,
    m: Tensor,
    v: Tensor,
    /// A per-element learning-rate factor (broadcast to the variable), if any.
    gain: Option<Tensor>,
}

/// AdamW over named variables (a `VarMap`'s contents), with save/load of its state.
pub struct AdamW {
    cfg: AdamWConfig,
    slots: Vec<Slot>,
    step: u64,
}

impl AdamW {
    /// An optimiser over `vars` (name → variable), moments at zero. Names are sorted
    /// so that the update order, and thus the result, does not depend on hashing.
    pub fn new(vars: HashMap<String, Var>, cfg: AdamWConfig) -> Result<AdamW> {
        let mut named: Vec<(String, Var)> = vars.into_iter().collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let slots = named
            .into_iter()
            .map(|(name, var)| {
                let m = var.as_tensor().zeros_like()?;
                let v = var.as_tensor().zeros_like()?;
                Ok(Slot { name, var, m, v, gain: None })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(AdamW { cfg, slots, step: 0 })
    }

    /// Multiplies the learning rate of variable `name` element-wise by `gain` (broadcast
    /// to its shape). For Adam this equals training `w / gain` instead of `w`: it lets an
    /// output whose natural unit is large (pixels) move as fast as the others.
    pub fn set_gain(&mut self, name: &str, gain: Tensor) -> Result<()> {
        let slot = self
            .slots
            .iter_mut()
            .find(|s| s.name == name)
            .ok_or_else(|| candle_core::Error::Msg(format!("no variable `{name}` to set a learning-rate gain on")))?;
        gain.broadcast_as(slot.var.as_tensor().shape())?;
        slot.gain = Some(gain.to_dtype(slot.m.dtype())?.to_device(slot.var.as_tensor().device())?);
        Ok(())
    }

    /// Updates taken so far.
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// The global L2 norm of the gradients of this optimiser's variables.
    pub fn grad_norm(&self, grads: &GradStore) -> Result<f64> {
        let mut sq = 0f64;
        for s in &self.slots {
            if let Some(g) = grads.get(s.var.as_tensor()) {
                sq += g.sqr()?.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
            }
        }
        Ok(sq.sqrt())
    }

    /// One update with learning rate `lr`, the gradients first scaled to a global norm of
    /// at most `clip` (one bad batch, e.g. a near-degenerate pose, must not throw the
    /// moments off); variables without a gradient are left as they are (their moments do
    /// not decay either).
    pub fn step_clipped(&mut self, grads: &GradStore, lr: f64, clip: Option<f64>) -> Result<()> {
        let scale = match clip {
            Some(max) => {
                let norm = self.grad_norm(grads)?;
                if !norm.is_finite() {
                    // A NaN gradient would poison every moment: skip the batch.
                    return Ok(());
                }
                if norm > max { max / norm } else { 1.0 }
            }
            None => 1.0,
        };
        self.update(grads, lr, scale)
    }

    /// One update with learning rate `lr`; variables without a gradient are left as
    /// they are (their moments do not decay either).
    pub fn step(&mut self, grads: &GradStore, lr: f64) -> Result<()> {
        self.update(grads, lr, 1.0)
    }

    fn update(&mut self, grads: &GradStore, lr: f64, scale: f64) -> Result<()> {
        self.step += 1;
        let c = self.cfg;
        let bc1 = 1.0 - c.beta1.powi(self.step as i32);
        let bc2 = 1.0 - c.beta2.powi(self.step as i32);
        for s in self.slots.iter_mut() {
            let Some(g) = grads.get(s.var.as_tensor()) else { continue };
            // Gradients and moments are detached: a moment computed from a gradient
            // with its history would keep every past iteration's graph alive.
            let g = (g.detach().to_dtype(s.m.dtype())? * scale)?;
            let m = ((&s.m * c.beta1)? + (&g * (1.0 - c.beta1))?)?;
            let v = ((&s.v * c.beta2)? + (g.sqr()? * (1.0 - c.beta2))?)?;
            let mut upd = (m.affine(1.0 / bc1, 0.0)? / (v.affine(1.0 / bc2, 0.0)?.sqrt()? + c.eps)?)?;
            if let Some(gain) = &s.gain {
                upd = upd.broadcast_mul(gain)?;
            }
            let theta = s.var.as_tensor();
            let decayed = (theta * (1.0 - lr * c.weight_decay))?;
            s.var.set(&(decayed - (upd * lr)?)?)?;
            s.m = m.detach();
            s.v = v.detach();
        }
        Ok(())
    }

    /// Writes the moments (`m.<name>`, `v.<name>`) and the step count to safetensors.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut map: HashMap<String, Tensor> = HashMap::new();
        for s in &self.slots {
            map.insert(format!("m.{}", s.name), s.m.clone());
            map.insert(format!("v.{}", s.name), s.v.clone());
        }
        // The step count as a tensor keeps the whole state in one standard file.
        map.insert("step".into(), Tensor::new(&[self.step as f64], &Device::Cpu)?);
        candle_core::safetensors::save(&map, path)
    }

    /// Restores a state written by [`AdamW::save`] for the same variables; a missing
    /// or wrongly shaped moment is an error, so a checkpoint of another model is refused.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let map = candle_core::safetensors::load(path, &Device::Cpu)?;
        let step = map
            .get("step")
            .ok_or_else(|| candle_core::Error::Msg(format!("{}: no `step` entry", path.display())))?
            .to_dtype(DType::F64)?
            .to_vec1::<f64>()?;
        let mut restored = Vec::with_capacity(self.slots.len());
        for s in &self.slots {
            let get = |k: String| -> Result<Tensor> {
                let t = map
                    .get(&k)
                    .ok_or_else(|| candle_core::Error::Msg(format!("{}: missing `{k}`", path.display())))?;
                if t.dims() != s.m.dims() {
                    return Err(candle_core::Error::Msg(format!(
                        "{}: `{k}` has shape {:?}, the model needs {:?}",
                        path.display(),
                        t.dims(),
                        s.m.dims()
                    )));
                }
                t.to_dtype(s.m.dtype())?.to_device(s.m.device())
            };
            restored.push((get(format!("m.{}", s.name))?, get(format!("v.{}", s.name))?));
        }
        for (s, (m, v)) in self.slots.iter_mut().zip(restored) {
            s.m = m;
            s.v = v;
        }
        self.step = step.first().copied().unwrap_or(0.0) as u64;
        Ok(())
    }
}

/// Learning rate over iterations: linear warm-up from 0, flat, then a cosine anneal
/// to `final_factor · base` from `anneal_start` (a fraction of the run) to the end.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Schedule {
    /// The flat learning rate.
    pub base: f64,
    /// Warm-up iterations.
    pub warmup: u64,
    /// Total iterations of the run.
    pub total: u64,
    /// Where the anneal starts, as a fraction of `total` (the release: 0.72).
    pub anneal_start: f64,
    /// The learning rate at the end, as a fraction of `base`.
    pub final_factor: f64,
}

impl Schedule {
    /// The learning rate of iteration `it` (0-based).
    pub fn lr(&self, it: u64) -> f64 {
        if it < self.warmup {
            return self.base * (it + 1) as f64 / self.warmup as f64;
        }
        let start = (self.anneal_start * self.total as f64) as u64;
        if it < start || self.total <= start {
            return self.base;
        }
        let p = ((it - start) as f64 / (self.total - start) as f64).min(1.0);
        let lo = self.base * self.final_factor;
        lo + (self.base - lo) * 0.5 * (1.0 + (std::f64::consts::PI * p).cos())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_warms_up_stays_flat_then_anneals() {
        let s = Schedule { base: 1e-3, warmup: 10, total: 100, anneal_start: 0.72, final_factor: 0.0 };
        assert!((s.lr(0) - 1e-4).abs() < 1e-12);
        assert!((s.lr(9) - 1e-3).abs() < 1e-12);
        assert_eq!(s.lr(50), 1e-3);
        assert_eq!(s.lr(72), 1e-3);
        assert!(s.lr(86) < 6e-4 && s.lr(86) > 4e-4);
        assert!(s.lr(99) < 1e-5);
    }

    #[test]
    fn adamw_minimises_a_quadratic_and_its_state_round_trips() {
        let dev = Device::Cpu;
        let x = Var::new(&[3f32, -2.0], &dev).unwrap();
        let mut vars = HashMap::new();
        vars.insert("x".to_string(), x.clone());
        let mut opt = AdamW::new(vars.clone(), AdamWConfig::default()).unwrap();
        for _ in 0..200 {
            let loss = x.as_tensor().sqr().unwrap().sum_all().unwrap();
            opt.step(&loss.backward().unwrap(), 0.05).unwrap();
        }
        let v = x.as_tensor().to_vec1::<f32>().unwrap();
        assert!(v[0].abs() < 0.1 && v[1].abs() < 0.1, "{v:?}");

        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("opt.safetensors");
        opt.save(&p).unwrap();
        let mut other = AdamW::new(vars, AdamWConfig::default()).unwrap();
        other.load(&p).unwrap();
        assert_eq!(other.step_count(), 200);
        let a = opt.slots[0].v.to_vec1::<f32>().unwrap();
        let b = other.slots[0].v.to_vec1::<f32>().unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn gains_scale_the_step_and_a_nan_gradient_is_skipped() {
        let dev = Device::Cpu;
        let x = Var::new(&[1f32, 1.0, 1.0], &dev).unwrap();
        let mut vars = HashMap::new();
        vars.insert("x".to_string(), x.clone());
        let mut opt = AdamW::new(vars, AdamWConfig::default()).unwrap();
        opt.set_gain("x", Tensor::new(&[50f32, 1.0, 0.2], &dev).unwrap()).unwrap();
        assert!(opt.set_gain("y", Tensor::new(&[1f32], &dev).unwrap()).is_err());
        assert!(opt.set_gain("x", Tensor::new(&[1f32, 2.0], &dev).unwrap()).is_err());
        // The same gradient on every entry: Adam's first step is lr·gain per entry.
        let loss = x.as_tensor().sum_all().unwrap();
        opt.step_clipped(&loss.backward().unwrap(), 1e-3, Some(1.0)).unwrap();
        let v = x.as_tensor().to_vec1::<f32>().unwrap();
        let moved: Vec<f32> = v.iter().map(|a| 1.0 - a).collect();
        for (m, want) in moved.iter().zip([0.05f32, 1e-3, 2e-4]) {
            assert!((m - want).abs() < 1e-3 * want, "{moved:?}");
        }
        // A non-finite gradient leaves the variables and the moments alone.
        let before = x.as_tensor().to_vec1::<f32>().unwrap();
        let nan = (x.as_tensor().sum_all().unwrap() * f64::NAN).unwrap();
        opt.step_clipped(&nan.backward().unwrap(), 1e-3, Some(1.0)).unwrap();
        assert_eq!(x.as_tensor().to_vec1::<f32>().unwrap(), before);
        assert!(opt.slots[0].m.to_vec1::<f32>().unwrap().iter().all(|m| m.is_finite()));
    }
}

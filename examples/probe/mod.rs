//! What the alignment probes (`align_probe`, `shapes_probe`, `centre_probe`,
//! `laptop_probe`) share: the shipped network with its step gains but without the final
//! alignment, the fit's settings changed from the environment, and a median.

// Each probe includes this module and uses part of it, as tests share `tests/common`.
#![allow(dead_code)]

use georef::priors::Priors;
use georef::refine::align::AlignConfig;
use georef::refine::{load_network, GeoRefRefiner};
use std::collections::BTreeMap;
use std::path::Path;

/// The shipped model with its step gains, no final alignment (nor twist search) and no grown box, on `priors`.
pub fn unaligned_refiner(priors: Priors) -> anyhow::Result<GeoRefRefiner> {
    let weights = Path::new("config/models/georef.safetensors");
    let (network, mut gains) = load_network(weights, &candle_core::Device::Cpu).map_err(anyhow::Error::msg)?;
    gains.align = BTreeMap::new();
    gains.align_shapes = BTreeMap::new();
    gains.align_centre = BTreeMap::new();
    gains.align_twist = BTreeMap::new();
    gains.extent = BTreeMap::new();
    Ok(GeoRefRefiner::new(network, priors, candle_core::Device::Cpu).with_step_gains(gains))
}

/// `cfg` with `POINTS=n`, `ITERATIONS=n`, `DECAY=f`, `EXACT=n`, `TAPER=1`, `VISIBILITY=1` and `TAPER_PRIOR=w` from
/// the environment, when set.
pub fn from_env(mut cfg: AlignConfig) -> anyhow::Result<AlignConfig> {
    if let Ok(n) = std::env::var("POINTS") {
        cfg.points = n.parse()?;
    }
    if let Ok(n) = std::env::var("ITERATIONS") {
        cfg.iterations = n.parse()?;
    }
    if let Ok(f) = std::env::var("DECAY") {
        cfg.kernel_decay = f.parse()?;
    }
    if let Ok(b) = std::env::var("TAPER") {
        cfg.taper = b == "1";
    }
    if let Ok(n) = std::env::var("EXACT") {
        cfg.exact_every = n.parse()?;
    }
    if let Ok(b) = std::env::var("VISIBILITY") {
        cfg.visibility = b == "1";
    }
    if let Ok(w) = std::env::var("TAPER_PRIOR") {
        cfg.taper_prior = w.parse()?;
    }
    Ok(cfg)
}

/// The median of the finite values (NaN when there are none).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

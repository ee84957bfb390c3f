//! Deterministic initial weights, with heads that start as the identity update.
//!
//! candle draws initial values from an unseeded thread RNG, so two runs with the
//! same seed would start from different weights. [`initialize`] redraws every
//! randomly initialised variable from the run's seed with PyTorch's default scale
//! (uniform in ±1/√fan_in, which is also what the release's HS-layers use: their
//! `weights`, `bias` and `directions` get ±1/√(columns of the matrix)); constant
//! variables (GroupNorm's ones and zeros) are left as they are.
//!
//! Then every head is set to start from "no change": its slot weighting `conv_p`
//! averages the point slots, its last conv is scaled down, and that conv's bias
//! carries the identity update — rot6d (1, 0, 0, 0, 1, 0), translation (0, 0, 1)
//! (vz multiplies the depth), size 0. A fresh network then leaves the pose where it
//! is instead of sending it to depth 0 (vz ≈ 0), which would make the next step's
//! `x0/z0` blow up; the first iterations learn corrections, not the identity.

use candle_core::{DType, Result, Tensor};
use candle_nn::VarMap;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Each head's name and the bias of its output conv that makes it the identity update.
pub const IDENTITY_HEADS: [(&str, [f32; 3]); 4] = [
    ("rot_head.rot_head_x", [1.0, 0.0, 0.0]),
    ("rot_head.rot_head_y", [0.0, 1.0, 0.0]),
    ("ts_head.head_t", [0.0, 0.0, 1.0]),
    ("ts_head.head_s", [0.0, 0.0, 0.0]),
];

/// The output conv of the heads starts at this fraction of its default scale.
pub const HEAD_OUTPUT_SCALE: f64 = 0.01;

/// Redraws the random variables of `varmap` from `seed`, then makes the heads start
/// as the identity update (see the module doc).
pub fn initialize(varmap: &VarMap, seed: u64) -> Result<()> {
    let data = varmap.data().lock().map_err(|_| candle_core::Error::Msg("poisoned var map".into()))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let fan_in_of = |name: &str| -> Option<usize> {
        let dims = data.get(name)?.as_tensor().dims().to_vec();
        (dims.len() >= 2).then(|| dims.iter().product::<usize>() / dims[0].max(1))
    };
    for (k, name) in names.iter().enumerate() {
        let var = &data[*name];
        let t = var.as_tensor();
        let values = t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
        let first = values.first().copied().unwrap_or(0.0);
        if values.iter().all(|v| *v == first) {
            continue;
        }
        let dims = t.dims();
        let fan_in = if dims.len() >= 2 {
            dims.iter().product::<usize>() / dims[0].max(1)
        } else {
            // A bias takes the fan-in of its layer's weight matrix.
            let prefix = name.rsplit_once('.').map(|(p, _)| p).unwrap_or("");
            fan_in_of(&format!("{prefix}.weight"))
                .or_else(|| fan_in_of(&format!("{prefix}.weights")))
                .unwrap_or(values.len())
        };
        let bound = 1.0 / (fan_in.max(1) as f64).sqrt();
        // One stream per variable, in name order: adding a variable does not shift the others.
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(k as u64 + 1);
        let fresh: Vec<f32> = (0..values.len()).map(|_| rng.random_range(-bound..=bound) as f32).collect();
        var.set(&Tensor::from_vec(fresh, t.shape(), t.device())?.to_dtype(t.dtype())?)?;
    }
    for (head, bias) in IDENTITY_HEADS {
        let get = |suffix: &str| {
            data.get(&format!("{head}.{suffix}"))
                .ok_or_else(|| candle_core::Error::Msg(format!("the network has no `{head}.{suffix}`")))
        };
        let conv_p = get("conv_p.weight")?;
        let slots = conv_p.as_tensor().elem_count();
        conv_p.set(&conv_p.as_tensor().ones_like()?.affine(1.0 / slots as f64, 0.0)?)?;
        let conv_p_bias = get("conv_p.bias")?;
        conv_p_bias.set(&conv_p_bias.as_tensor().zeros_like()?)?;
        let w = get("neck.0.weight")?;
        w.set(&w.as_tensor().affine(HEAD_OUTPUT_SCALE, 0.0)?)?;
        let b = get("neck.0.bias")?;
        b.set(&Tensor::new(&bias, b.as_tensor().device())?.reshape(b.as_tensor().shape())?)?;
    }
    Ok(())
}

/// Loads the weights of a network built for `from_points` points per cloud into
/// `varmap`, built for `to_points`: every variable is copied unchanged except the heads'
/// point-slot weightings `conv_p`, whose 2N slots are resampled so that the new network
/// starts out computing what the old one did:
/// - observed slots are exchangeable (the points are a random draw from the cloud, and
///   the trained weights are nearly uniform over them), so slot j takes old slot
///   `j mod from` scaled by `from / to`: the weighted sum keeps its expected value;
/// - prior slots are not (slot i is always the category prior's i-th point), so the
///   first `min(from, to)` keep their weights and any new ones start at 0.
///
/// What the slot weights cannot absorb is that a denser cloud has smaller k-neighbour
/// patches; fine-tuning has to. Returns the names of the resized variables.
pub fn load_resized_point_slots(varmap: &VarMap, weights: &std::path::Path, from_points: usize, to_points: usize) -> Result<Vec<String>> {
    let saved = candle_core::safetensors::load(weights, &candle_core::Device::Cpu)?;
    let data = varmap.data().lock().map_err(|_| candle_core::Error::Msg("poisoned var map".into()))?;
    let mut resized = Vec::new();
    for (name, var) in data.iter() {
        let old = saved
            .get(name)
            .ok_or_else(|| candle_core::Error::Msg(format!("{} has no `{name}`", weights.display())))?;
        let t = var.as_tensor();
        let value = if name.ends_with("conv_p.weight") {
            let w = old.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
            if w.len() != 2 * from_points || t.elem_count() != 2 * to_points {
                return Err(candle_core::Error::Msg(format!(
                    "`{name}` has {} slots, expected {} (saved) and {} (new) for {from_points} → {to_points} points",
                    w.len(),
                    2 * from_points,
                    t.elem_count()
                )));
            }
            let scale = from_points as f32 / to_points as f32;
            let observed = (0..to_points).map(|j| w[j % from_points] * scale);
            let prior = (0..to_points).map(|i| if i < from_points { w[from_points + i] } else { 0.0 });
            resized.push(name.clone());
            Tensor::from_vec(observed.chain(prior).collect::<Vec<f32>>(), t.shape(), t.device())?
        } else {
            old.clone()
        };
        if value.shape() != t.shape() {
            return Err(candle_core::Error::Msg(format!("`{name}`: saved shape {:?}, the network's {:?}", value.shape(), t.shape())));
        }
        var.set(&value.to_dtype(t.dtype())?.to_device(t.device())?)?;
    }
    resized.sort();
    Ok(resized)
}

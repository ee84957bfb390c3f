//! Parity of the full refiner with the authors' release, recorded in the shared
//! fixture: step-1 head outputs and the estimate after each of the 4 steps, for both
//! the safetensors and the PyTorch-checkpoint copy of the weights.

use candle_core::Device;
use georef::model::{Config, CpuMode, GeoRef};
use georef::priors::Priors;
use georef::refine::parity::ParityFixture;
use georef::refine::GeoRefRefiner;
use std::path::Path;

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures/georef_parity");

#[test]
fn fixture_is_read_in_full() {
    let f = ParityFixture::load(Path::new(FIXTURE), 512).unwrap();
    assert_eq!(f.inputs.len(), 4);
    assert_eq!(f.iterations(), 4);
    assert!(f.first_heads.is_some());
    for inp in &f.inputs {
        assert_eq!((inp.observed.len(), inp.prior.len()), (512, 512));
        assert!(inp.fx > 100.0 && inp.fy > 100.0);
        assert!(inp.initial.translation.z > 0.0);
    }
    // A network built for another point count is refused with the key and both shapes.
    let err = ParityFixture::load(Path::new(FIXTURE), 256).unwrap_err().to_string();
    assert!(err.contains("input.observed") && err.contains("256"), "{err}");
}

/// The pose update alone, checked against the release: the recorded step-1 head
/// outputs applied to the recorded input give the recorded step-1 estimate.
#[test]
fn recorded_heads_reproduce_the_recorded_first_step() {
    use georef::refine::update::{rot6d_to_matrix, update_translation};
    let f = ParityFixture::load(Path::new(FIXTURE), 512).unwrap();
    let heads = f.first_heads.as_ref().unwrap();
    for ((inp, h), want) in f.inputs.iter().zip(heads).zip(&f.expected[0]) {
        let delta = rot6d_to_matrix(&h.rot6d.map(f64::from)).unwrap();
        let rotation = delta * inp.initial.rotation;
        let translation = update_translation(&inp.initial.translation, &h.dt.map(f64::from), inp.fx, inp.fy).unwrap();
        let size = inp.initial.size + nalgebra::Vector3::from(h.ds.map(f64::from));
        assert!((rotation - want.rotation).amax() < 1e-5, "{rotation} vs {}", want.rotation);
        assert!((translation - want.translation).amax() < 1e-6, "{translation} vs {}", want.translation);
        assert!((size - want.size).amax() < 1e-6, "{size} vs {}", want.size);
        // And the step does something: this is not the identity.
        assert!((want.translation - inp.initial.translation).amax() > 1e-4);
    }
}

/// The whole refiner against the fixture, in every instruction set this CPU has.
fn check(weights: &str) {
    for mode in CpuMode::supported() {
        check_mode(weights, mode);
    }
}

// The bf16 products of `CpuMode::Amx` (8 significant bits per input, f32 sums): its
// stated tolerances (docs/speed.md), about twice the fixture's largest deviations
// (features 1.9e-2, rot6d/dt 8.4e-4, rotation 3.2e-4, translation 7.7e-6, size 5.5e-6
// after 4 steps), against 2e-2, 1e-4 and 1e-5 for the f32 levels.
const BF16_FEATURES: f64 = 4e-2;
const BF16_ROTATION: f64 = 2e-3;
const BF16_TRANSLATION: f64 = 2e-5;

#[test]
fn parity_in_bf16_on_amx_tiles() {
    if !CpuMode::Amx.is_supported() {
        eprintln!("no AMX-BF16 on this CPU: the bf16 mode cannot run here");
        return;
    }
    check_mode("weights.safetensors", CpuMode::Amx);
}

fn check_mode(weights: &str, mode: CpuMode) {
    let cfg = Config::paper();
    let mut model = GeoRef::load(&cfg, &Path::new(FIXTURE).join(weights), &Device::Cpu).unwrap();
    model.set_cpu_mode(mode).unwrap();
    let weights = format!("{weights} {mode}");
    let refiner = GeoRefRefiner::new(model, Priors::empty(), Device::Cpu);
    let fixture = ParityFixture::load(Path::new(FIXTURE), cfg.num_points()).unwrap();
    let results: Vec<_> = refiner
        .refine_sampled(&fixture.inputs, 4)
        .into_iter()
        .map(|r| r.unwrap())
        .collect();
    for r in &results {
        assert_eq!(r.poses.len(), 5);
        assert_eq!(r.heads.len(), 4);
    }
    let deviations = fixture.deviations(&results);
    assert_eq!(deviations.len(), 3 + 3 * 4, "every quantity and step is compared");

    // Step-1 dense features, within 2e-2 of each case's largest |feature| (near-tied
    // kNN neighbours flip between implementations; see the fixture README).
    let (heads, features) = refiner.first_step_features(&fixture.inputs).unwrap();
    let feature_dev = fixture.feature_deviations(&features).unwrap();
    assert_eq!(feature_dev.len(), 4);
    let bf16 = mode == CpuMode::Amx;
    for d in &feature_dev {
        eprintln!("{weights}: {} (relative): {:.3e}", d.quantity, d.max_abs);
        let tolerance = if bf16 { BF16_FEATURES } else { 2e-2 };
        assert!(d.max_abs <= tolerance, "{weights}: {} {}", d.quantity, d.max_abs);
    }
    for (h, r) in heads.iter().zip(&results) {
        assert_eq!(*h, r.heads[0], "the features call runs the same step 1");
    }
    for d in &deviations {
        let tolerance = match (d.quantity, bf16) {
            ("rotation" | "rot6d" | "dt", false) => 1e-4,
            ("translation" | "size" | "ds", false) => 1e-5,
            ("rotation" | "rot6d" | "dt", true) => BF16_ROTATION,
            ("translation" | "size" | "ds", true) => BF16_TRANSLATION,
            (other, _) => panic!("unexpected quantity {other}"),
        };
        eprintln!("{weights}: {} step {}: {:.3e}", d.quantity, d.iteration, d.max_abs);
        assert!(d.max_abs <= tolerance, "{weights}: {} at step {}: {} > {tolerance}", d.quantity, d.iteration, d.max_abs);
    }
    // The weights are random, so the recorded steps do move the estimate: parity is
    // not met trivially by returning the input.
    let moved = results[0].poses[4].translation - fixture.inputs[0].initial.translation;
    assert!(moved.amax() > 1e-3, "{moved}");
}

#[test]
fn parity_with_safetensors_weights() {
    check("weights.safetensors");
}

#[test]
fn parity_with_pytorch_checkpoint_weights() {
    check("weights.pth");
}

//! Category priors (mean shapes) loaded from PLY files.
//!
//! API CONTRACT (owned by the refiner work): `Priors` maps each `Category` to its
//! prior points (unit box per axis); `Priors::load_dir("config/priors")`,
//! `Priors::set(category, path)` (refuses a bad file with a reason, keeps the old one).

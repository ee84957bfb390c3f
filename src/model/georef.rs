//! The whole network: `feat_net`, `rot_head`, `ts_head`, with its two forward paths.

use super::config::Config;
use super::cpu::{CpuMode, CpuModeError};
use super::fast::FastNet;
use super::net::Net;
use super::weights;
use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use std::path::Path;

/// The heads' raw outputs of one refinement step, each with the batch first.
#[derive(Debug, Clone)]
pub struct HeadOutputs {
    /// (B, 6): the two rot6d vectors (a, b): `a` from `rot_head_x`, `b` from `rot_head_y`.
    pub rot6d: Tensor,
    /// (B, 3): the image-space translation update (vx, vy, vz).
    pub dt: Tensor,
    /// (B, 3): the size update Δs (metres).
    pub ds: Tensor,
}

/// The dense per-point features the heads see, in the release's layout (B, C, N):
/// `[g broadcast ; f_r]` and `[g broadcast ; f_ts]` for each cloud.
#[derive(Debug, Clone)]
pub struct DenseFeatures {
    /// Observed cloud, rotation branch (`feat_r`).
    pub feat_r: Tensor,
    /// Observed cloud, translation/size branch (`feat_ts`).
    pub feat_ts: Tensor,
    /// Prior cloud, rotation branch (`kps_feat_r`).
    pub kps_feat_r: Tensor,
    /// Prior cloud, translation/size branch (`kps_feat_ts`).
    pub kps_feat_ts: Tensor,
}

/// Checks the shapes of a step's inputs: (B, N, 3), (B, N, 3), (B, 3) with N = num_points.
fn check_inputs(cfg: &Config, obs: &Tensor, prior: &Tensor, size: &Tensor) -> Result<usize> {
    let n = cfg.num_points;
    let (b, no, c) = obs.dims3()?;
    if (no, c) != (n, 3) || prior.dims() != [b, n, 3] || size.dims() != [b, 3] || b == 0 {
        candle_core::bail!(
            "GeoRef inputs must be obs (B, {n}, 3), prior (B, {n}, 3), size (B, 3) with B ≥ 1; got {:?}, {:?}, {:?}",
            obs.dims(),
            prior.dims(),
            size.dims()
        );
    }
    Ok(b)
}

/// The GeoReF network.
pub struct GeoRef {
    cfg: Config,
    net: Net,
    fast: FastNet,
}

impl GeoRef {
    /// Loads weights (safetensors or a PyTorch checkpoint) for the given config; the
    /// checkpoint's names and shapes are checked against the config first.
    pub fn load(cfg: &Config, weights_path: &Path, device: &Device) -> anyhow::Result<GeoRef> {
        cfg.validate()?;
        let tensors = weights::load_checkpoint(cfg, weights_path, device)?;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, device);
        Ok(Self::from_var_builder(cfg, vb)?)
    }

    /// Builds the network on `vb` (any VarBuilder holding the release's names).
    pub fn from_var_builder(cfg: &Config, vb: VarBuilder) -> Result<GeoRef> {
        cfg.validate().map_err(candle_core::Error::wrap)?;
        let cpu = CpuMode::from_env().map_err(candle_core::Error::wrap)?;
        let net = Net::new(vb, cfg)?;
        let fast = FastNet::new(cfg, &net, cpu)?;
        Ok(GeoRef { cfg: cfg.clone(), net, fast })
    }

    /// A trainable network whose parameters live in `varmap` (created there with the
    /// release's initialisation if absent). After optimiser steps call
    /// [`GeoRef::sync_fast`] before using [`GeoRef::forward`].
    pub fn from_varmap(cfg: &Config, varmap: &VarMap, device: &Device) -> Result<GeoRef> {
        Self::from_var_builder(cfg, VarBuilder::from_varmap(varmap, DType::F32, device))
    }

    /// Copies the current parameter values into the fast inference path.
    pub fn sync_fast(&mut self) -> Result<()> {
        self.fast = FastNet::new(&self.cfg, &self.net, self.fast.cpu())?;
        Ok(())
    }

    /// The instruction set [`GeoRef::forward`] runs on: [`CpuMode::from_env`] at
    /// construction.
    pub fn cpu_mode(&self) -> CpuMode {
        self.fast.cpu()
    }

    /// Forces the instruction set of [`GeoRef::forward`]; fails if the CPU lacks it.
    pub fn set_cpu_mode(&mut self, mode: CpuMode) -> std::result::Result<(), CpuModeError> {
        self.fast.set_cpu(mode.checked()?);
        Ok(())
    }

    /// The config this network was built with.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// Fast inference: `obs` (B, N, 3) = O - t0, `prior` (B, N, 3) = R0 (s0 ⊙ p),
    /// `size` (B, 3) = s0, all f32.
    pub fn forward(&self, obs: &Tensor, prior: &Tensor, size: &Tensor) -> Result<HeadOutputs> {
        Ok(self.forward_fast(obs, prior, size, false)?.0)
    }

    /// [`GeoRef::forward`] that also returns the dense features the heads saw.
    pub fn forward_with_features(&self, obs: &Tensor, prior: &Tensor, size: &Tensor) -> Result<(HeadOutputs, DenseFeatures)> {
        let (out, feats) = self.forward_fast(obs, prior, size, true)?;
        Ok((out, feats.expect("features were requested")))
    }

    fn forward_fast(&self, obs: &Tensor, prior: &Tensor, size: &Tensor, features: bool) -> Result<(HeadOutputs, Option<DenseFeatures>)> {
        let b = check_inputs(&self.cfg, obs, prior, size)?;
        let to_vec = |t: &Tensor| -> Result<Vec<f32>> { t.to_dtype(DType::F32)?.flatten_all()?.to_vec1() };
        let mut v = to_vec(obs)?;
        v.extend(to_vec(prior)?);
        let sizes = to_vec(size)?;
        let out = on_pool(|| self.fast.forward(&v, &sizes, b, features));
        let dev = obs.device();
        let heads = HeadOutputs {
            rot6d: Tensor::from_vec(out.rot6d, (b, 6), dev)?,
            dt: Tensor::from_vec(out.dt, (b, 3), dev)?,
            ds: Tensor::from_vec(out.ds, (b, 3), dev)?,
        };
        let feats = match out.features {
            None => None,
            Some(f) => {
                let (n, c) = (self.cfg.num_points, self.cfg.head_in());
                // (2B, n, C) row-major → per cloud kind (B, C, n).
                let t = |x: Vec<f32>, first: usize| -> Result<Tensor> {
                    Tensor::from_vec(x, (2 * b, n, c), dev)?.narrow(0, first, b)?.transpose(1, 2)?.contiguous()
                };
                let (fr, fts) = (f.0, f.1);
                Some(DenseFeatures {
                    feat_r: t(fr.clone(), 0)?,
                    feat_ts: t(fts.clone(), 0)?,
                    kps_feat_r: t(fr, b)?,
                    kps_feat_ts: t(fts, b)?,
                })
            }
        };
        Ok((heads, feats))
    }

    /// The differentiable forward pass (candle ops; the kNN indices carry no gradient),
    /// same inputs and outputs as [`GeoRef::forward`].
    pub fn forward_train(&self, obs: &Tensor, prior: &Tensor, size: &Tensor) -> Result<HeadOutputs> {
        Ok(self.forward_train_with_features(obs, prior, size)?.0)
    }

    /// [`GeoRef::forward_train`] that also returns the dense features.
    pub fn forward_train_with_features(&self, obs: &Tensor, prior: &Tensor, size: &Tensor) -> Result<(HeadOutputs, DenseFeatures)> {
        let b = check_inputs(&self.cfg, obs, prior, size)?;
        let n = self.cfg.num_points;
        let v = Tensor::cat(&[obs, prior], 0)?;
        let out = self.net.feat_net.forward(&v)?;
        let g = out.g.unsqueeze(1)?.broadcast_as((2 * b, n, self.cfg.conv4))?;
        let dense = |f: &Tensor| Tensor::cat(&[&g, f], 2); // (2B, n, C)
        let (dr, dts) = (dense(&out.f_r)?, dense(&out.f_ts)?);
        let c = self.cfg.head_in();
        // (2B, n, C) → (B, 2n, C): each detection's observed slots, then its prior slots.
        let slots = |x: &Tensor| x.reshape((2, b, n, c))?.transpose(0, 1)?.reshape((b, 2 * n, c));
        let (xr, xt) = (slots(&dr)?, slots(&dts)?);
        let xs = Tensor::cat(&[&xt, &size.unsqueeze(1)?.broadcast_as((b, 2 * n, 3))?.contiguous()?], 2)?;
        let h = &self.net.heads;
        let rot6d = Tensor::cat(&[h[0].forward(&xr)?, h[1].forward(&xr)?], 1)?;
        let heads = HeadOutputs { rot6d, dt: h[2].forward(&xt)?, ds: h[3].forward(&xs)? };
        let layout = |x: &Tensor, first: usize| x.narrow(0, first, b)?.transpose(1, 2)?.contiguous();
        let feats = DenseFeatures {
            feat_r: layout(&dr, 0)?,
            feat_ts: layout(&dts, 0)?,
            kps_feat_r: layout(&dr, b)?,
            kps_feat_ts: layout(&dts, b)?,
        };
        Ok((heads, feats))
    }
}

/// Runs `f` on a worker of rayon's global pool (`join` from outside the pool hands the
/// whole call to a worker and parks the caller). Called from outside, the fast path's
/// sequential stretches would run on the caller's thread while the workers spin between
/// parallel sections: three busy threads on two cores, and a quarter more CPU time.
fn on_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_some() {
        return f();
    }
    rayon::join(f, || ()).0
}


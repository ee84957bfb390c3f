//! The learned alignment transforms (LATs): `p_mat` (a 3x3 matrix from the points) and
//! `f_mat` (two feature-space matrices from HS-layer features).

use super::config::Config;
use super::conv::Pointwise;
use super::hs_layer::{HsLayer, Neighbours};
use candle_core::{Device, Module, Result, Tensor};
use candle_nn::VarBuilder;

/// Adds the identity to a batch of flattened `d × d` matrices and reshapes them.
fn plus_identity(x: &Tensor, d: usize) -> Result<Tensor> {
    let clouds = x.dim(0)?;
    let eye = Tensor::eye(d, x.dtype(), x.device())?.reshape((1, d * d))?;
    x.broadcast_add(&eye)?.reshape((clouds, d, d))
}

/// `feat_net.p_mat`: a PointNet-style 3x3 transform of the points.
#[derive(Debug, Clone)]
pub struct PointLat {
    /// `conv1..conv3`: 1x1 convs with ReLU, max-pooled over points.
    pub convs: [Pointwise; 3],
    /// `fc1`, `fc2` with ReLU, then `fc3` to the 9 entries.
    pub fcs: [Pointwise; 3],
}

impl PointLat {
    /// Builds `p_mat` under `vb`.
    pub fn new(vb: VarBuilder, cfg: &Config) -> Result<Self> {
        Ok(PointLat {
            convs: [
                Pointwise::conv(vb.pp("conv1"), 3, cfg.p_mat_conv1, true)?,
                Pointwise::conv(vb.pp("conv2"), cfg.p_mat_conv1, cfg.p_mat_conv2, true)?,
                Pointwise::conv(vb.pp("conv3"), cfg.p_mat_conv2, cfg.p_mat_conv3, true)?,
            ],
            fcs: [
                Pointwise::linear(vb.pp("fc1"), cfg.p_mat_conv3, cfg.p_mat_fc1)?,
                Pointwise::linear(vb.pp("fc2"), cfg.p_mat_fc1, cfg.p_mat_fc2)?,
                Pointwise::linear(vb.pp("fc3"), cfg.p_mat_fc2, 9)?,
            ],
        })
    }

    /// `v` (clouds, n, 3) → M (clouds, 3, 3), applied as `v · M`.
    pub fn forward(&self, v: &Tensor) -> Result<Tensor> {
        let mut x = v.clone();
        for c in &self.convs {
            x = c.forward(&x)?.relu()?;
        }
        let x = x.max(1)?;
        let x = self.fcs[0].forward(&x)?.relu()?;
        let x = self.fcs[1].forward(&x)?.relu()?;
        plus_identity(&self.fcs[2].forward(&x)?, 3)
    }
}

/// `feat_net.f_mat`: two HS-layers and an MLP giving `M_r` (`fc3`) and `M_ts` (`fc4`).
#[derive(Debug, Clone)]
pub struct FeatLat {
    /// `conv1`, `conv2`: HS-layers, each followed by ReLU.
    pub hs: [HsLayer; 2],
    /// `conv3` (ReLU, max-pooled), `fc1`, `fc2` (ReLU each), `fc3`, `fc4`.
    pub mlp: [Pointwise; 5],
    /// Side of the matrices (the feature width).
    pub dim: usize,
    /// Neighbours per point.
    pub k: usize,
}

impl FeatLat {
    /// Builds `f_mat` under `vb`.
    pub fn new(vb: VarBuilder, cfg: &Config) -> Result<Self> {
        let d = cfg.hs_conv_1;
        Ok(FeatLat {
            hs: [
                HsLayer::new(vb.pp("conv1"), d, cfg.f_mat_conv1, cfg.supports)?,
                HsLayer::new(vb.pp("conv2"), cfg.f_mat_conv1, cfg.f_mat_conv2, cfg.supports)?,
            ],
            mlp: [
                Pointwise::conv(vb.pp("conv3"), cfg.f_mat_conv2, cfg.f_mat_conv3, true)?,
                Pointwise::linear(vb.pp("fc1"), cfg.f_mat_conv3, cfg.f_mat_fc1)?,
                Pointwise::linear(vb.pp("fc2"), cfg.f_mat_fc1, cfg.f_mat_fc2)?,
                Pointwise::linear(vb.pp("fc3"), cfg.f_mat_fc2, d * d)?,
                Pointwise::linear(vb.pp("fc4"), cfg.f_mat_fc2, d * d)?,
            ],
            dim: d,
            k: cfg.neighbors,
        })
    }

    /// From the untransformed vertices `v` (clouds, n, 3), their point-distance neighbours
    /// and the surface features `f` (clouds, n, d): (M_r, M_ts), each (clouds, d, d).
    pub fn forward(&self, v: &Tensor, nbr_v: &Neighbours, f: &Tensor) -> Result<(Tensor, Tensor)> {
        let x = self.hs[0].forward(v, f, &Neighbours::by_features(f, self.k)?, nbr_v)?.relu()?;
        let x = self.hs[1].forward(v, &x, &Neighbours::by_features(&x, self.k)?, nbr_v)?.relu()?;
        let x = self.mlp[0].forward(&x)?.relu()?.max(1)?;
        let x = self.mlp[1].forward(&x)?.relu()?;
        let h = self.mlp[2].forward(&x)?.relu()?;
        let m_r = plus_identity(&self.mlp[3].forward(&h)?, self.dim)?;
        let m_ts = plus_identity(&self.mlp[4].forward(&h)?, self.dim)?;
        Ok((m_r, m_ts))
    }
}

/// The flattened identity added to a LAT's output, for the fast path.
pub fn identity_flat(d: usize) -> Result<Vec<f32>> {
    Tensor::eye(d, candle_core::DType::F32, &Device::Cpu)?.flatten_all()?.to_vec1()
}

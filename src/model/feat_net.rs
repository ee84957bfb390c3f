//! `feat_net`: per-cloud HS-layer features with the LATs and the cross-cloud transform.

use super::config::Config;
use super::conv::Pointwise;
use super::hs_layer::{HsLayer, HsSurface, Neighbours};
use super::lat::{FeatLat, PointLat};
use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

/// The feature net's outputs for 2B stacked clouds (observed clouds first, then priors).
#[derive(Debug, Clone)]
pub struct FeatOut {
    /// `f_r` after the cross-cloud transform: (2B, n, d).
    pub f_r: Tensor,
    /// `f_ts` after the cross-cloud transform: (2B, n, d).
    pub f_ts: Tensor,
    /// The global feature `g` per cloud: (2B, conv4).
    pub g: Tensor,
}

/// `feat_net` (one set of weights for both clouds).
#[derive(Debug, Clone)]
pub struct FeatNet {
    /// `p_mat`.
    pub p_mat: PointLat,
    /// `hs_conv_1`.
    pub hs_conv_1: HsSurface,
    /// `f_mat`.
    pub f_mat: FeatLat,
    /// `hs_conv_2`.
    pub hs_conv_2: HsLayer,
    /// `conv3` (ReLU) and `conv4` (max-pooled into `g`).
    pub convs: [Pointwise; 2],
    /// Neighbours per point.
    pub k: usize,
}

impl FeatNet {
    /// Builds `feat_net` under `vb`.
    pub fn new(vb: VarBuilder, cfg: &Config) -> Result<Self> {
        Ok(FeatNet {
            p_mat: PointLat::new(vb.pp("p_mat"), cfg)?,
            hs_conv_1: HsSurface::new(vb.pp("hs_conv_1"), cfg.hs_conv_1, cfg.supports)?,
            f_mat: FeatLat::new(vb.pp("f_mat"), cfg)?,
            hs_conv_2: HsLayer::new(vb.pp("hs_conv_2"), cfg.hs_conv_1, cfg.hs_conv_2, cfg.supports)?,
            convs: [
                Pointwise::conv(vb.pp("conv3"), cfg.hs_conv_2, cfg.conv3, true)?,
                Pointwise::conv(vb.pp("conv4"), cfg.conv3, cfg.conv4, true)?,
            ],
            k: cfg.neighbors,
        })
    }

    /// `v` (2B, n, 3): the B focalized observed clouds, then the B focalized priors.
    pub fn forward(&self, v: &Tensor) -> Result<FeatOut> {
        let b = v.dim(0)? / 2;
        let m = self.p_mat.forward(v)?;
        let v_t = v.matmul(&m)?;
        let f = self.hs_conv_1.forward(&v_t, &Neighbours::by_points(&v_t, self.k)?)?.relu()?;
        let nbr_v = Neighbours::by_points(v, self.k)?;
        let (m_r, m_ts) = self.f_mat.forward(v, &nbr_v, &f)?;
        let f_ts = f.matmul(&m_ts)?;
        let f_r = f_ts.matmul(&m_r)?;
        // Cross-cloud: the observed features take the prior's matrices on top.
        let cross = |x: &Tensor, m: &Tensor| -> Result<Tensor> {
            let obs = x.narrow(0, 0, b)?.matmul(&m.narrow(0, b, b)?)?;
            Tensor::cat(&[obs, x.narrow(0, b, b)?], 0)
        };
        let f_r = cross(&f_r, &m_r)?;
        let f_ts = cross(&f_ts, &m_ts)?;
        let u = (&f_r + &f_ts)?;
        let x = self.hs_conv_2.forward(v, &u, &Neighbours::by_features(&u, self.k)?, &nbr_v)?.relu()?;
        let x = self.convs[0].forward(&x)?.relu()?;
        let g = self.convs[1].forward(&x)?.max(1)?;
        Ok(FeatOut { f_r, f_ts, g })
    }
}

//! The differentiable network: the candle modules of `feat_net` and the four heads,
//! named as the release's state dict.

use super::config::Config;
use super::feat_net::FeatNet;
use super::head::Head;
use candle_core::Result;
use candle_nn::VarBuilder;

/// The differentiable network: candle modules named as the release's state dict.
#[derive(Debug, Clone)]
pub(crate) struct Net {
    pub(crate) feat_net: FeatNet,
    /// `rot_head.rot_head_x`, `rot_head.rot_head_y`, `ts_head.head_t`, `ts_head.head_s`.
    pub(crate) heads: [Head; 4],
}

impl Net {
    /// Builds (or, on a `VarMap`, creates) every module under `vb`.
    pub(crate) fn new(vb: VarBuilder, cfg: &Config) -> Result<Self> {
        let c = cfg.head_in();
        Ok(Net {
            feat_net: FeatNet::new(vb.pp("feat_net"), cfg)?,
            heads: [
                Head::new(vb.pp("rot_head").pp("rot_head_x"), cfg, c)?,
                Head::new(vb.pp("rot_head").pp("rot_head_y"), cfg, c)?,
                Head::new(vb.pp("ts_head").pp("head_t"), cfg, c)?,
                Head::new(vb.pp("ts_head").pp("head_s"), cfg, c + 3)?,
            ],
        })
    }
}

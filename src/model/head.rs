//! The regression heads (`RotHead` in the release): two 1x1 convs with GroupNorm and the
//! erf GELU, a 1x1 neck to 3 channels, and `conv_p`, a learned weighted sum over the 2N
//! point slots (observed points first, then prior points).

use super::config::Config;
use super::conv::Pointwise;
use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

/// The release initialises head convs from N(0, 0.001²) so the first deltas are tiny.
const HEAD_INIT: Init = Init::Randn { mean: 0.0, stdev: 0.001 };

/// A GroupNorm over (channels of a group × all 2N point slots), per detection.
#[derive(Debug, Clone)]
pub struct GroupNorm {
    /// γ (channels).
    pub weight: Tensor,
    /// β (channels).
    pub bias: Tensor,
    /// Number of groups.
    pub groups: usize,
    /// ε.
    pub eps: f64,
}

impl GroupNorm {
    fn new(vb: VarBuilder, channels: usize, groups: usize, eps: f64) -> Result<Self> {
        Ok(GroupNorm {
            weight: vb.get_with_hints(channels, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(channels, "bias", Init::Const(0.0))?,
            groups,
            eps,
        })
    }
}

impl Module for GroupNorm {
    /// `x` (B, slots, C) row-major.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, slots, c) = x.dims3()?;
        let xg = x.reshape((b, slots, self.groups, c / self.groups))?;
        let mean = xg.mean_keepdim(3)?.mean_keepdim(1)?;
        let centred = xg.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(3)?.mean_keepdim(1)?;
        let xn = centred.broadcast_div(&(var + self.eps)?.sqrt()?)?.reshape((b, slots, c))?;
        xn.broadcast_mul(&self.weight)?.broadcast_add(&self.bias)
    }
}

/// One head: `layers.0` conv, `layers.1` GN, GELU, `layers.3` conv, `layers.4` GN, GELU,
/// `neck.0` conv to 3, `conv_p` over the point slots.
#[derive(Debug, Clone)]
pub struct Head {
    /// `layers.0` (C_in → D) and `layers.3` (D → D).
    pub convs: [Pointwise; 2],
    /// `layers.1` and `layers.4`.
    pub norms: [GroupNorm; 2],
    /// `neck.0` (D → 3).
    pub neck: Pointwise,
    /// `conv_p.weight` flattened to (2N, 1).
    pub conv_p_weight: Tensor,
    /// `conv_p.bias` (1).
    pub conv_p_bias: Tensor,
}

impl Head {
    /// Builds a head with `c_in` input channels under `vb`.
    pub fn new(vb: VarBuilder, cfg: &Config, c_in: usize) -> Result<Self> {
        let d = cfg.head_dim;
        let slots = 2 * cfg.num_points;
        let l = vb.pp("layers");
        Ok(Head {
            convs: [
                Pointwise::conv_init(l.pp("0"), c_in, d, true, HEAD_INIT)?,
                Pointwise::conv_init(l.pp("3"), d, d, true, HEAD_INIT)?,
            ],
            norms: [
                GroupNorm::new(l.pp("1"), d, cfg.head_groups, cfg.gn_eps)?,
                GroupNorm::new(l.pp("4"), d, cfg.head_groups, cfg.gn_eps)?,
            ],
            neck: Pointwise::conv_init(vb.pp("neck").pp("0"), d, 3, true, HEAD_INIT)?,
            conv_p_weight: vb.pp("conv_p").get_with_hints((1, slots, 1), "weight", HEAD_INIT)?.reshape((slots, 1))?,
            conv_p_bias: vb.pp("conv_p").get_with_hints(1, "bias", HEAD_INIT)?,
        })
    }

    /// `x` (B, 2N, C_in) → (B, 3).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let h = self.norms[0].forward(&self.convs[0].forward(x)?)?.gelu_erf()?;
        let h = self.norms[1].forward(&self.convs[1].forward(&h)?)?.gelu_erf()?;
        let y = self.neck.forward(&h)?; // (B, 2N, 3)
        let b = y.dim(0)?;
        let w = self.conv_p_weight.unsqueeze(0)?.broadcast_as((b, self.conv_p_weight.dim(0)?, 1))?.contiguous()?;
        y.transpose(1, 2)?.contiguous()?.matmul(&w)?.squeeze(2)?.broadcast_add(&self.conv_p_bias)
    }
}

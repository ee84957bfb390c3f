//! Pointwise layers on row-major features: the release's 1x1 `Conv1d` and `Linear`.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

/// PyTorch's default initialisation for a layer with `fan_in` inputs.
pub(crate) fn default_init(fan_in: usize) -> Init {
    let bound = 1.0 / (fan_in as f64).sqrt();
    Init::Uniform { lo: -bound, up: bound }
}

/// A 1x1 `Conv1d` (weight `(out, in, 1)`) or a `Linear` (weight `(out, in)`), applied to
/// the last dimension of a row-major tensor `(..., in)`.
#[derive(Debug, Clone)]
pub struct Pointwise {
    weight: Tensor,
    bias: Option<Tensor>,
    c_in: usize,
    c_out: usize,
}

impl Pointwise {
    /// A 1x1 conv named `<vb>.weight` (and `<vb>.bias` when `bias`).
    pub fn conv(vb: VarBuilder, c_in: usize, c_out: usize, bias: bool) -> Result<Self> {
        Self::conv_init(vb, c_in, c_out, bias, default_init(c_in))
    }

    /// A 1x1 conv with a chosen initialisation (used for the heads' small init).
    pub fn conv_init(vb: VarBuilder, c_in: usize, c_out: usize, bias: bool, init: Init) -> Result<Self> {
        let weight = vb.get_with_hints((c_out, c_in, 1), "weight", init)?.reshape((c_out, c_in))?;
        let bias = if bias { Some(vb.get_with_hints(c_out, "bias", init)?) } else { None };
        Ok(Pointwise { weight, bias, c_in, c_out })
    }

    /// A `Linear` layer with bias.
    pub fn linear(vb: VarBuilder, c_in: usize, c_out: usize) -> Result<Self> {
        let init = default_init(c_in);
        let weight = vb.get_with_hints((c_out, c_in), "weight", init)?;
        let bias = Some(vb.get_with_hints(c_out, "bias", init)?);
        Ok(Pointwise { weight, bias, c_in, c_out })
    }

    /// The weight transposed to `(in, out)` row-major, for the fast path's gemms.
    pub fn weight_t(&self) -> Result<Vec<f32>> {
        self.weight.t()?.flatten_all()?.to_vec1()
    }

    /// The weight as `(out, in)`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias, if any.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }

    /// Input channels.
    pub fn c_in(&self) -> usize {
        self.c_in
    }

    /// Output channels.
    pub fn c_out(&self) -> usize {
        self.c_out
    }
}

impl Module for Pointwise {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let rows = x.elem_count() / self.c_in;
        let y = x.reshape((rows, self.c_in))?.matmul(&self.weight.t()?)?;
        let y = match &self.bias {
            Some(b) => y.broadcast_add(b)?,
            None => y,
        };
        let mut out = dims;
        *out.last_mut().expect("a tensor with channels") = self.c_out;
        y.reshape(out)
    }
}

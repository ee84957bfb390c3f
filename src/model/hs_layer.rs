//! The HS-layers (`hsgcn3d`): the surface layer `HSlayer_surface` and `HS_layer`, with
//! their outlier-robust global feature (ORL), as differentiable candle modules.

use super::conv::Pointwise;
use super::cpu::CpuMode;
use super::hs_op::HsGraph;
use super::knn;
use candle_core::{DType, Device, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};
use std::sync::Arc;

/// The neighbours of every point of `clouds` stacked clouds, as one flat U32 tensor of
/// row indices into the stacked clouds (for `index_select`).
#[derive(Debug, Clone)]
pub struct Neighbours {
    global: Tensor,
    local: Arc<Vec<u32>>,
    n: usize,
    k: usize,
}

impl Neighbours {
    /// Wraps cloud-local indices (clouds·n × k).
    pub fn from_local(local: Vec<u32>, n: usize, k: usize, device: &Device) -> Result<Self> {
        let len = local.len();
        let global: Vec<u32> = local.iter().enumerate().map(|(e, &j)| j + ((e / (n * k)) * n) as u32).collect();
        Ok(Neighbours { global: Tensor::from_vec(global, len, device)?, local: Arc::new(local), n, k })
    }

    /// Neighbours by point distance of `v` (clouds, n, 3).
    pub fn by_points(v: &Tensor, k: usize) -> Result<Self> {
        let (clouds, n, _) = v.dims3()?;
        let data = v.flatten_all()?.to_vec1::<f32>()?;
        let mut local = vec![0u32; clouds * n * k];
        knn::knn_points(CpuMode::default(), &data, clouds, n, k, &mut local);
        Self::from_local(local, n, k, v.device())
    }

    /// Neighbours by feature distance of `f` (clouds, n, d).
    pub fn by_features(f: &Tensor, k: usize) -> Result<Self> {
        let (clouds, n, d) = f.dims3()?;
        let data = f.flatten_all()?.to_vec1::<f32>()?;
        let mut local = vec![0u32; clouds * n * k];
        knn::knn_features(CpuMode::default(), &data, d, d, clouds, n, k, &mut local);
        Self::from_local(local, n, k, f.device())
    }

    /// Gathers rows of `x` (clouds, n, d) at the neighbours: (clouds, n, k, d).
    pub fn gather(&self, x: &Tensor) -> Result<Tensor> {
        let (clouds, n, d) = x.dims3()?;
        x.reshape((clouds * n, d))?.index_select(&self.global, 0)?.reshape((clouds, n, self.k, d))
    }

    /// These neighbours over the vertices `v` (clouds, n, 3), for the fused aggregation.
    pub fn graph(&self, v: &Tensor) -> Result<HsGraph> {
        HsGraph::new(Arc::new(v.flatten_all()?.to_vec1()?), self.local.clone(), self.n, self.k)
    }
}

/// `x · w` over the last dimension of `x` (..., K) for a matrix `w` (K, N).
pub(crate) fn mm_rows(x: &Tensor, w: &Tensor) -> Result<Tensor> {
    let dims = x.dims().to_vec();
    let (k, n) = w.dims2()?;
    let y = x.reshape((x.elem_count() / k, k))?.matmul(w)?;
    let mut out = dims;
    *out.last_mut().expect("a tensor with channels") = n;
    y.reshape(out)
}

/// Normalises each column of the support directions (3, S·C).
fn unit_columns(dirs: &Tensor) -> Result<Tensor> {
    let len = (dirs.sqr()?.sum_keepdim(0)? + 1e-24)?.sqrt()?;
    dirs.broadcast_div(&len)
}

/// The ORL: `conv2([f0 ; mean_points(max_neighbours(f0))]) + f0`, the concatenation done
/// as two products so the broadcast global half costs one row per cloud.
#[derive(Debug, Clone)]
struct Orl {
    conv2: Pointwise,
    c: usize,
}

impl Orl {
    fn new(vb: VarBuilder, c: usize) -> Result<Self> {
        Ok(Orl { conv2: Pointwise::conv(vb.pp("conv2"), 2 * c, c, false)?, c })
    }

    fn forward(&self, f0: &Tensor, nbr: &Neighbours) -> Result<Tensor> {
        let global = nbr.gather(f0)?.max(2)?.mean_keepdim(1)?; // (clouds, 1, C)
        let w = self.conv2.weight(); // (C, 2C)
        let local = mm_rows(f0, &w.narrow(1, 0, self.c)?.t()?)?;
        let global = mm_rows(&global, &w.narrow(1, self.c, self.c)?.t()?)?;
        local.broadcast_add(&global)? + f0
    }

    /// `conv2`'s weight, for the fast path.
    fn conv2(&self) -> &Pointwise {
        &self.conv2
    }
}

/// `HSlayer_surface`: structure features from point directions alone (params
/// `directions`, `STE_layer`, `conv2`).
#[derive(Debug, Clone)]
pub struct HsSurface {
    directions: Tensor,
    ste: Pointwise,
    orl: Orl,
    kernels: usize,
    supports: usize,
}

impl HsSurface {
    /// Builds the layer under `vb` with `kernels` output channels.
    pub fn new(vb: VarBuilder, kernels: usize, supports: usize) -> Result<Self> {
        let stdv = 1.0 / ((supports * kernels) as f64).sqrt();
        let directions =
            vb.get_with_hints((3, supports * kernels), "directions", Init::Uniform { lo: -stdv, up: stdv })?;
        Ok(HsSurface {
            directions,
            ste: Pointwise::conv(vb.pp("STE_layer"), 3, kernels, false)?,
            orl: Orl::new(vb, kernels)?,
            kernels,
            supports,
        })
    }

    /// `v` (clouds, n, 3) with its point-distance neighbours: (clouds, n, kernels).
    pub fn forward(&self, v: &Tensor, nbr: &Neighbours) -> Result<Tensor> {
        let (clouds, n, _) = v.dims3()?;
        let f0 = nbr.graph(v)?.surface(&unit_columns(&self.directions)?, self.kernels, self.supports)?;
        let f0 = f0.reshape((clouds, n, self.kernels))?;
        self.orl.forward(&f0, nbr)? + self.ste.forward(v)?
    }

    /// Parameters for the fast path: (unit support directions (3, S·K) row-major,
    /// `STE_layer` weight (3, K), `conv2` weight (2K, K)).
    pub fn fast_params(&self) -> Result<(Vec<f32>, Vec<f32>, Vec<f32>)> {
        Ok((
            unit_columns(&self.directions)?.flatten_all()?.to_vec1()?,
            self.ste.weight_t()?,
            self.orl.conv2().weight_t()?,
        ))
    }

    /// Output channels.
    pub fn kernels(&self) -> usize {
        self.kernels
    }
}

/// `HS_layer`: a graph convolution whose receptive field comes from feature distance
/// (params `weights`, `bias`, `directions`, `STE_layer`, `conv2`).
#[derive(Debug, Clone)]
pub struct HsLayer {
    weights: Tensor,
    bias: Tensor,
    directions: Tensor,
    ste: Pointwise,
    orl: Orl,
    c_in: usize,
    c_out: usize,
    supports: usize,
}

/// The fast path's copy of an [`HsLayer`]'s parameters, row-major.
pub struct HsLayerParams {
    /// `weights` (C_in, (S+1)·C_out).
    pub weights: Vec<f32>,
    /// `bias` ((S+1)·C_out).
    pub bias: Vec<f32>,
    /// Unit support directions (3, S·C_out).
    pub directions: Vec<f32>,
    /// `STE_layer` transposed (C_in, C_out).
    pub ste: Vec<f32>,
    /// `conv2` transposed (2·C_out, C_out).
    pub conv2: Vec<f32>,
}

impl HsLayer {
    /// Builds the layer under `vb`.
    pub fn new(vb: VarBuilder, c_in: usize, c_out: usize, supports: usize) -> Result<Self> {
        let stdv = 1.0 / ((c_out * (supports + 1)) as f64).sqrt();
        let init = Init::Uniform { lo: -stdv, up: stdv };
        Ok(HsLayer {
            weights: vb.get_with_hints((c_in, (supports + 1) * c_out), "weights", init)?,
            bias: vb.get_with_hints((supports + 1) * c_out, "bias", init)?,
            directions: vb.get_with_hints((3, supports * c_out), "directions", init)?,
            ste: Pointwise::conv(vb.pp("STE_layer"), c_in, c_out, false)?,
            orl: Orl::new(vb, c_out)?,
            c_in,
            c_out,
            supports,
        })
    }

    /// Vertices `v` (clouds, n, 3) and features `f` (clouds, n, C_in), with the feature-
    /// distance neighbours of `f` and the point-distance neighbours of `v` (for the ORL).
    pub fn forward(&self, v: &Tensor, f: &Tensor, nbr_feat: &Neighbours, nbr_orl: &Neighbours) -> Result<Tensor> {
        let (clouds, n, _) = v.dims3()?;
        let y = mm_rows(f, &self.weights)?.broadcast_add(&self.bias)?;
        let y = y.reshape((clouds * n, (self.supports + 1) * self.c_out))?;
        let f0 = nbr_feat.graph(v)?.aggregate(&y, &unit_columns(&self.directions)?, self.c_out, self.supports)?;
        let f0 = f0.reshape((clouds, n, self.c_out))?;
        self.orl.forward(&f0, nbr_orl)? + self.ste.forward(f)?
    }

    /// Parameters for the fast path.
    pub fn fast_params(&self) -> Result<HsLayerParams> {
        Ok(HsLayerParams {
            weights: self.weights.flatten_all()?.to_vec1()?,
            bias: self.bias.to_dtype(DType::F32)?.to_vec1()?,
            directions: unit_columns(&self.directions)?.flatten_all()?.to_vec1()?,
            ste: self.ste.weight_t()?,
            conv2: self.orl.conv2().weight_t()?,
        })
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

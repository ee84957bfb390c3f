//! The HS-layer support aggregation as a differentiable candle op.
//!
//! Written with tensor ops, `mean_s max_j relu(d_ij · dir_s) · y_j,s` builds several
//! (points × neighbours × supports × channels) tensors in the forward pass and as many
//! again in the backward pass; in training they were most of the time and memory. This
//! op runs the fast path's fused kernel forward and a fused kernel backward that
//! recomputes each maximum's winning neighbour instead of storing it.
//!
//! The vertices carry no gradient: in GeoReF they are the observed and prior points
//! focalized by an estimate that is detached between refinement steps.

use super::cpu::CpuMode;
use super::kernels::{self, Graph};
use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;
use std::sync::Arc;

/// The geometry of one aggregation: vertices and neighbour lists of stacked clouds.
#[derive(Debug, Clone)]
pub struct HsGraph {
    /// Vertices, rows × 3.
    v: Arc<Vec<f32>>,
    /// Cloud-local neighbour indices, rows × k.
    nbr: Arc<Vec<u32>>,
    n: usize,
    k: usize,
}

impl HsGraph {
    /// Vertices `v` (rows × 3, `n` per cloud) and cloud-local neighbours (rows × k).
    pub fn new(v: Arc<Vec<f32>>, nbr: Arc<Vec<u32>>, n: usize, k: usize) -> Result<Self> {
        let rows = v.len() / 3;
        if v.len() != rows * 3 || !rows.is_multiple_of(n.max(1)) || nbr.len() != rows * k || nbr.iter().any(|&j| j as usize >= n) {
            candle_core::bail!("HS graph: {} coordinates, {} neighbour entries, {n} points per cloud, k {k}", v.len(), nbr.len());
        }
        Ok(HsGraph { v, nbr, n, k })
    }

    fn graph(&self) -> Graph<'_> {
        Graph { v: &self.v, nbr: &self.nbr, n: self.n, k: self.k }
    }

    fn rows(&self) -> usize {
        self.v.len() / 3
    }

    /// `HS_layer`'s `centre + mean_s max_j relu(d_ij · dir_s) · support_j,s`: `y` (rows,
    /// (S+1)·C) holds `[centre | support]`, `dirs` (3, S·C) the unit support directions.
    /// Returns (rows, C).
    pub fn aggregate(&self, y: &Tensor, dirs: &Tensor, c: usize, s: usize) -> Result<Tensor> {
        y.contiguous()?.apply_op2(&dirs.contiguous()?, HsAggregate { graph: self.clone(), c, s })
    }

    /// `HSlayer_surface`'s `mean_s max_j relu(d_ij · dir_s)` for unit support directions
    /// `dirs` (3, S·C): (rows, C).
    pub fn surface(&self, dirs: &Tensor, c: usize, s: usize) -> Result<Tensor> {
        dirs.contiguous()?.apply_op1(HsSurfaceAggregate { graph: self.clone(), c, s })
    }
}

/// The data of a contiguous f32 tensor.
fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(data) = s else { candle_core::bail!("HS aggregation: {what} must be f32") };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("HS aggregation: {what} must be contiguous"),
    }
}

fn check_dirs(l: &Layout, c: usize, s: usize) -> Result<()> {
    if l.dims() != [3, s * c] {
        candle_core::bail!("HS aggregation: directions {:?}, expected [3, {}]", l.dims(), s * c);
    }
    Ok(())
}

struct HsAggregate {
    graph: HsGraph,
    c: usize,
    s: usize,
}

impl CustomOp2 for HsAggregate {
    fn name(&self) -> &'static str {
        "hs-aggregate"
    }

    fn cpu_fwd(&self, ys: &CpuStorage, yl: &Layout, ds: &CpuStorage, dl: &Layout) -> Result<(CpuStorage, Shape)> {
        let (rows, c, s) = (self.graph.rows(), self.c, self.s);
        if yl.dims() != [rows, (s + 1) * c] {
            candle_core::bail!("HS aggregation: features {:?}, expected [{rows}, {}]", yl.dims(), (s + 1) * c);
        }
        check_dirs(dl, c, s)?;
        let mut out = vec![0f32; rows * c];
        kernels::hs_aggregate(CpuMode::default(), self.graph.graph(), f32_slice(ds, dl, "directions")?, c, s, Some(f32_slice(ys, yl, "features")?), &mut out);
        Ok((CpuStorage::F32(out), Shape::from((rows, c))))
    }

    fn bwd(&self, y: &Tensor, dirs: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let yv = y.flatten_all()?.to_vec1::<f32>()?;
        let dv = dirs.flatten_all()?.to_vec1::<f32>()?;
        let gv = grad.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
        let (gy, gd) = backward(self.graph.graph(), &dv, self.c, self.s, Some(&yv), &gv);
        let gy = Tensor::from_vec(gy.expect("features were given"), y.dims(), y.device())?;
        Ok((Some(gy), Some(Tensor::from_vec(gd, dirs.dims(), dirs.device())?)))
    }
}

struct HsSurfaceAggregate {
    graph: HsGraph,
    c: usize,
    s: usize,
}

impl CustomOp1 for HsSurfaceAggregate {
    fn name(&self) -> &'static str {
        "hs-surface-aggregate"
    }

    fn cpu_fwd(&self, ds: &CpuStorage, dl: &Layout) -> Result<(CpuStorage, Shape)> {
        let (rows, c, s) = (self.graph.rows(), self.c, self.s);
        check_dirs(dl, c, s)?;
        let mut out = vec![0f32; rows * c];
        kernels::hs_aggregate(CpuMode::default(), self.graph.graph(), f32_slice(ds, dl, "directions")?, c, s, None, &mut out);
        Ok((CpuStorage::F32(out), Shape::from((rows, c))))
    }

    fn bwd(&self, dirs: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let dv = dirs.flatten_all()?.to_vec1::<f32>()?;
        let gv = grad.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
        let (_, gd) = backward(self.graph.graph(), &dv, self.c, self.s, None, &gv);
        Ok(Some(Tensor::from_vec(gd, dirs.dims(), dirs.device())?))
    }
}

/// Columns of the support block handled by one task of the backward pass: each task owns
/// its columns of the feature gradient, so the scatter to neighbour rows needs no locks.
const BWD_COLS: usize = 16;

/// Gradients of the aggregation with respect to `y` (when given) and the directions, for
/// the output gradient `grad` (rows × C). Each maximum's gradient goes to its first
/// winning neighbour (ties are, but for ReLU's zeros, of measure zero; at those zeros
/// both partial derivatives vanish anyway).
fn backward(g: Graph<'_>, dirs: &[f32], c: usize, s: usize, y: Option<&[f32]>, grad: &[f32]) -> (Option<Vec<f32>>, Vec<f32>) {
    let rows = g.v.len() / 3;
    let sc = s * c;
    let w = (s + 1) * c;
    let inv_s = 1.0 / s as f32;
    // Unit neighbour directions, as the forward kernel computes them.
    let mut unit = vec![0f32; rows * g.k * 3];
    unit.par_chunks_mut(g.k * 3).enumerate().for_each(|(i, u)| {
        let base = (i / g.n) * g.n;
        let vi = &g.v[3 * i..3 * i + 3];
        for (jn, &j) in g.nbr[i * g.k..(i + 1) * g.k].iter().enumerate() {
            let vj = &g.v[3 * (base + j as usize)..3 * (base + j as usize) + 3];
            let d = [vj[0] - vi[0], vj[1] - vi[1], vj[2] - vi[2]];
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-12);
            u[3 * jn..3 * jn + 3].copy_from_slice(&[d[0] / len, d[1] / len, d[2] / len]);
        }
    });
    let blocks: Vec<(usize, usize)> = (0..sc).step_by(BWD_COLS).map(|a| (a, (a + BWD_COLS).min(sc))).collect();
    // Per block: its columns of d/dy (rows × width, support part only) and of d/ddirs.
    let parts: Vec<(Vec<f32>, Vec<f32>)> = blocks
        .par_iter()
        .map(|&(a, b)| {
            let width = b - a;
            let mut gy = if y.is_some() { vec![0f32; rows * width] } else { Vec::new() };
            let mut gd = vec![0f32; 3 * width];
            for i in 0..rows {
                let base = (i / g.n) * g.n;
                let nb = &g.nbr[i * g.k..(i + 1) * g.k];
                let u = &unit[i * g.k * 3..(i + 1) * g.k * 3];
                for col in a..b {
                    let go = grad[i * c + col % c] * inv_s;
                    if go == 0.0 {
                        continue;
                    }
                    let (d0, d1, d2) = (dirs[col], dirs[sc + col], dirs[2 * sc + col]);
                    let mut best = (f32::NEG_INFINITY, 0usize, 0f32, 0f32);
                    for (jn, &j) in nb.iter().enumerate() {
                        let th = (u[3 * jn] * d0 + u[3 * jn + 1] * d1 + u[3 * jn + 2] * d2).max(0.0);
                        let sup = match y {
                            Some(y) => y[(base + j as usize) * w + c + col],
                            None => 1.0,
                        };
                        let val = th * sup;
                        if val > best.0 {
                            best = (val, jn, th, sup);
                        }
                    }
                    let (_, jn, th, sup) = best;
                    if !gy.is_empty() {
                        gy[(base + nb[jn] as usize) * width + col - a] += go * th;
                    }
                    if th > 0.0 {
                        let f = go * sup;
                        gd[col - a] += f * u[3 * jn];
                        gd[width + col - a] += f * u[3 * jn + 1];
                        gd[2 * width + col - a] += f * u[3 * jn + 2];
                    }
                }
            }
            (gy, gd)
        })
        .collect();
    let mut gd = vec![0f32; 3 * sc];
    for (&(a, b), (_, pd)) in blocks.iter().zip(&parts) {
        let width = b - a;
        for axis in 0..3 {
            gd[axis * sc + a..axis * sc + b].copy_from_slice(&pd[axis * width..(axis + 1) * width]);
        }
    }
    let gy = y.map(|_| {
        let mut gy = vec![0f32; rows * w];
        gy.par_chunks_mut(w).enumerate().for_each(|(i, row)| {
            row[..c].copy_from_slice(&grad[i * c..(i + 1) * c]);
            for (&(a, b), (py, _)) in blocks.iter().zip(&parts) {
                let width = b - a;
                row[c + a..c + b].copy_from_slice(&py[i * width..(i + 1) * width]);
            }
        });
        gy
    });
    (gy, gd)
}

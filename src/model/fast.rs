//! The fast inference path: the same network as the candle modules, on row-major f32
//! buffers with all 2B clouds stacked (observed clouds first, then priors), so that each
//! 1x1 conv is one gemm, the HS-layer graph operations run fused per point, and each
//! head's broadcast global feature is folded into a per-cloud bias.

use super::amx;
use super::config::Config;
use super::conv::Pointwise;
use super::cpu::CpuMode;
use super::head::Head;
use super::hs_layer::HsLayerParams;
use super::kernels::{self, gemm, gemm_serial, Graph, Mat, MatMut};
use super::knn;
use super::lat::identity_flat;
use super::net::Net;
use candle_core::Result;
use rayon::prelude::*;
use std::sync::OnceLock;

/// Rows per block when a conv's output is only needed max-pooled: the block stays in cache.
const POOL_BLOCK: usize = 128;

thread_local! {
    /// Each thread's block of a max-pooled product ([`Dense::apply_max`]), kept between
    /// calls: rayon calls a `map_init` initialiser once per split job, which zeroed a
    /// fresh half megabyte for nearly every block.
    static BLOCK_SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// A pointwise layer, weight transposed to (in, out).
struct Dense {
    wt: Vec<f32>,
    bias: Option<Vec<f32>>,
    c_in: usize,
    c_out: usize,
    /// The weight in bf16 tiles, packed on first use in [`CpuMode::Amx`].
    packed: OnceLock<amx::PackedB>,
}

impl Dense {
    fn new(p: &Pointwise) -> Result<Self> {
        Ok(Dense {
            wt: p.weight_t()?,
            bias: p.bias().map(|b| b.to_vec1()).transpose()?,
            c_in: p.c_in(),
            c_out: p.c_out(),
            packed: OnceLock::new(),
        })
    }

    /// A layer from its transposed weight (c_in × c_out, row-major) and bias.
    fn from_parts(wt: Vec<f32>, bias: Option<Vec<f32>>, c_in: usize, c_out: usize) -> Self {
        debug_assert_eq!(wt.len(), c_in * c_out);
        Dense { wt, bias, c_in, c_out, packed: OnceLock::new() }
    }

    fn apply(&self, cpu: CpuMode, x: &[f32], rows: usize, relu: bool) -> Vec<f32> {
        let mut y = self.bias.as_ref().map_or_else(|| vec![0f32; rows * self.c_out], |b| b.repeat(rows));
        self.product(cpu, &mut y, x, rows, self.bias.is_some(), true);
        if relu {
            kernels::relu_inplace(&mut y);
        }
        y
    }

    /// `dst (rows × out) = x · W` (`+=` with `accumulate`); large products may use every
    /// thread when `parallel`, otherwise one.
    fn product(&self, cpu: CpuMode, dst: &mut [f32], x: &[f32], rows: usize, accumulate: bool, parallel: bool) {
        let size = rows * self.c_in * self.c_out;
        if cpu == CpuMode::Amx && rows >= amx::MIN_ROWS && size >= kernels::AMX_MIN_PRODUCT {
            let wt = amx::Strided { data: &self.wt, rs: self.c_out, cs: 1 };
            let packed = self.packed.get_or_init(|| amx::PackedB::new(wt, self.c_in, self.c_out, true));
            let x = amx::Strided { data: x, rs: self.c_in, cs: 1 };
            let threads = parallel && size >= kernels::PARALLEL_PRODUCT;
            return amx::gemm_packed(rows, x, packed, dst, self.c_out, accumulate, threads);
        }
        let d = MatMut::new(dst, rows, self.c_out, self.c_out as isize);
        let (a, b) = (Mat::rows(x, rows, self.c_in), Mat::rows(&self.wt, self.c_in, self.c_out));
        match (parallel, accumulate) {
            (false, false) => gemm_serial(cpu, d, a, b),
            _ => gemm(cpu, d, a, b, accumulate),
        }
    }

    /// `max over each cloud's n rows of (x · W) + bias`, computed block by block so the
    /// (rows × out) product is never stored: (clouds × out). Blocks of all clouds run in
    /// parallel, each as one single-threaded product: fewer, larger tasks than splitting
    /// every block's product across threads.
    fn apply_max(&self, cpu: CpuMode, x: &[f32], clouds: usize, n: usize) -> Vec<f32> {
        let co = self.c_out;
        let blocks_per_cloud = n.div_ceil(POOL_BLOCK);
        let partial: Vec<Vec<f32>> = (0..clouds * blocks_per_cloud)
            .into_par_iter()
            .map(|task| {
                let (cl, r0) = (task / blocks_per_cloud, (task % blocks_per_cloud) * POOL_BLOCK);
                let m = POOL_BLOCK.min(n - r0);
                let xs = &x[(cl * n + r0) * self.c_in..(cl * n + r0 + m) * self.c_in];
                BLOCK_SCRATCH.with_borrow_mut(|scratch| {
                    // The product overwrites the block, so what a previous block left
                    // there never matters: the buffer is only zeroed when it grows.
                    if scratch.len() < m * co {
                        scratch.resize(m * co, 0.0);
                    }
                    self.product(cpu, &mut scratch[..m * co], xs, m, false, false);
                    let mut best = scratch[..co].to_vec();
                    for row in scratch[co..m * co].chunks(co) {
                        best.iter_mut().zip(row).for_each(|(a, &v)| *a = a.max(v));
                    }
                    best
                })
            })
            .collect();
        let mut out = vec![f32::NEG_INFINITY; clouds * co];
        for (task, best) in partial.iter().enumerate() {
            let o = &mut out[(task / blocks_per_cloud) * co..(task / blocks_per_cloud + 1) * co];
            o.iter_mut().zip(best).for_each(|(a, &v)| *a = a.max(v));
        }
        if let Some(b) = &self.bias {
            for o in out.chunks_mut(co) {
                o.iter_mut().zip(b).for_each(|(a, &bv)| *a += bv);
            }
        }
        out
    }
}

/// The ORL and STE of an HS-layer: `out = f0 + f0·W2a + global·W2b + ste_in·W_ste`.
struct OrlSte {
    conv2_local: Vec<f32>,
    conv2_global: Vec<f32>,
    ste: Vec<f32>,
    ste_in: usize,
    c: usize,
}

impl OrlSte {
    fn new(conv2_t: &[f32], ste: Vec<f32>, ste_in: usize, c: usize) -> Self {
        OrlSte {
            conv2_local: conv2_t[..c * c].to_vec(),
            conv2_global: conv2_t[c * c..].to_vec(),
            ste,
            ste_in,
            c,
        }
    }

    /// ReLU(ORL(f0) + STE(ste_x)) with the ORL's neighbours `g`.
    fn apply_relu(&self, cpu: CpuMode, g: Graph<'_>, f0: &[f32], ste_x: &[f32]) -> Vec<f32> {
        let c = self.c;
        let rows = f0.len() / c;
        let clouds = rows / g.n;
        let global = kernels::orl_global(g, f0, c);
        let gb = kernels::linear(cpu, &global, clouds, c, &self.conv2_global, None, c, false);
        let mut out = f0.to_vec();
        out.par_chunks_mut(c).enumerate().for_each(|(r, o)| {
            let b = &gb[(r / g.n) * c..(r / g.n + 1) * c];
            o.iter_mut().zip(b).for_each(|(x, &bv)| *x += bv);
        });
        gemm(cpu, MatMut::new(&mut out, rows, c, c as isize), Mat::rows(f0, rows, c), Mat::rows(&self.conv2_local, c, c), true);
        gemm(cpu, MatMut::new(&mut out, rows, c, c as isize), Mat::rows(ste_x, rows, self.ste_in), Mat::rows(&self.ste, self.ste_in, c), true);
        kernels::relu_inplace(&mut out);
        out
    }
}

/// `hs_conv_1` (`HSlayer_surface`).
struct Surface {
    dirs: Vec<f32>,
    orl: OrlSte,
    kernels: usize,
}

/// An `HS_layer`.
struct Hs {
    /// The support features' 1x1 conv: c_in → (supports + 1) · c_out.
    linear: Dense,
    dirs: Vec<f32>,
    orl: OrlSte,
    c_in: usize,
    c_out: usize,
}

impl Hs {
    fn new(p: HsLayerParams, c_in: usize, c_out: usize) -> Self {
        let width = p.bias.len();
        Hs {
            orl: OrlSte::new(&p.conv2, p.ste, c_in, c_out),
            linear: Dense::from_parts(p.weights, Some(p.bias), c_in, width),
            dirs: p.directions,
            c_in,
            c_out,
        }
    }

    /// ReLU(HS_layer(v, f)) with the ORL neighbours `nbr_v` of `v`.
    fn apply_relu(&self, cpu: CpuMode, v: &[f32], nbr_v: &[u32], f: &[f32], n: usize, k: usize, s: usize) -> Vec<f32> {
        let rows = f.len() / self.c_in;
        let mut nbr_f = vec![0u32; rows * k];
        knn::knn_features(cpu, f, self.c_in, self.c_in, rows / n, n, k, &mut nbr_f);
        debug_assert_eq!(self.linear.c_out, (s + 1) * self.c_out);
        let y = self.linear.apply(cpu, f, rows, false);
        let mut f0 = vec![0f32; rows * self.c_out];
        kernels::hs_aggregate(cpu, Graph { v, nbr: &nbr_f, n, k }, &self.dirs, self.c_out, s, Some(&y), &mut f0);
        self.orl.apply_relu(cpu, Graph { v, nbr: nbr_v, n, k }, &f0, f)
    }
}

/// One head with its first conv split as `W_g·g (+ W_s·s0) + b` per cloud and `W_f·f`
/// per point.
struct FastHead {
    w_global: Vec<f32>,
    w_size: Option<Vec<f32>>,
    w_point: Dense,
    b0: Vec<f32>,
    gn: [(Vec<f32>, Vec<f32>); 2],
    conv3: Dense,
    neck_w: Vec<f32>,
    neck_b: Vec<f32>,
    conv_p_w: Vec<f32>,
    conv_p_b: f32,
}

impl FastHead {
    fn new(h: &Head, cfg: &Config) -> Result<Self> {
        let (gdim, d, hd) = (cfg.conv4, cfg.hs_conv_1, cfg.head_dim);
        let wt = h.convs[0].weight_t()?; // (C_in, D)
        let norm = |i: usize| -> Result<(Vec<f32>, Vec<f32>)> {
            Ok((h.norms[i].weight.to_vec1()?, h.norms[i].bias.to_vec1()?))
        };
        Ok(FastHead {
            w_global: wt[..gdim * hd].to_vec(),
            w_point: Dense::from_parts(wt[gdim * hd..(gdim + d) * hd].to_vec(), None, d, hd),
            w_size: (h.convs[0].c_in() > gdim + d).then(|| wt[(gdim + d) * hd..].to_vec()),
            b0: h.convs[0].bias().expect("head convs have a bias").to_vec1()?,
            gn: [norm(0)?, norm(1)?],
            conv3: Dense::new(&h.convs[1])?,
            neck_w: h.neck.weight().flatten_all()?.to_vec1()?,
            neck_b: h.neck.bias().expect("the neck has a bias").to_vec1()?,
            conv_p_w: h.conv_p_weight.flatten_all()?.to_vec1()?,
            conv_p_b: h.conv_p_bias.to_vec1::<f32>()?[0],
        })
    }

    /// The per-cloud bias of the first conv: `b0 + W_g·g_c (+ W_s·s0)` (clouds × D).
    fn first_bias(&self, cpu: CpuMode, g: &[f32], size: &[f32], clouds: usize, gdim: usize, hd: usize) -> Vec<f32> {
        let mut bias = self.b0.repeat(clouds);
        gemm(cpu, MatMut::new(&mut bias, clouds, hd, hd as isize), Mat::rows(g, clouds, gdim), Mat::rows(&self.w_global, gdim, hd), true);
        if let Some(ws) = &self.w_size {
            let batch = clouds / 2;
            for (cl, row) in bias.chunks_mut(hd).enumerate() {
                let s = &size[(cl % batch) * 3..(cl % batch) * 3 + 3];
                for (ch, o) in row.iter_mut().enumerate() {
                    *o += s[0] * ws[ch] + s[1] * ws[hd + ch] + s[2] * ws[2 * hd + ch];
                }
            }
        }
        bias
    }
}

/// What one fast forward returns.
pub(crate) struct FastOut {
    /// B × 6.
    pub rot6d: Vec<f32>,
    /// B × 3.
    pub dt: Vec<f32>,
    /// B × 3.
    pub ds: Vec<f32>,
    /// (feat_r, feat_ts), each 2B·n rows of `[g ; f]`, when asked for.
    pub features: Option<(Vec<f32>, Vec<f32>)>,
}

/// The fast path's copy of every parameter, laid out for its kernels.
pub(crate) struct FastNet {
    cfg: Config,
    cpu: CpuMode,
    p_mat: [Dense; 6],
    hs_conv_1: Surface,
    f_mat_hs: [Hs; 2],
    f_mat: [Dense; 5],
    hs_conv_2: Hs,
    conv3: Dense,
    conv4: Dense,
    heads: [FastHead; 4],
}

impl FastNet {
    /// Copies `net`'s parameters; the kernels will run on `cpu` (checked by the caller).
    pub(crate) fn new(cfg: &Config, net: &Net, cpu: CpuMode) -> Result<Self> {
        let fnet = &net.feat_net;
        let pm = &fnet.p_mat;
        let (dirs, ste, conv2) = fnet.hs_conv_1.fast_params()?;
        let k1 = fnet.hs_conv_1.kernels();
        let hs = |l: &super::hs_layer::HsLayer| -> Result<Hs> { Ok(Hs::new(l.fast_params()?, l.c_in(), l.c_out())) };
        let fm = &fnet.f_mat;
        Ok(FastNet {
            cfg: cfg.clone(),
            cpu,
            p_mat: [
                Dense::new(&pm.convs[0])?,
                Dense::new(&pm.convs[1])?,
                Dense::new(&pm.convs[2])?,
                Dense::new(&pm.fcs[0])?,
                Dense::new(&pm.fcs[1])?,
                Dense::new(&pm.fcs[2])?,
            ],
            hs_conv_1: Surface { dirs, orl: OrlSte::new(&conv2, ste, 3, k1), kernels: k1 },
            f_mat_hs: [hs(&fm.hs[0])?, hs(&fm.hs[1])?],
            f_mat: [
                Dense::new(&fm.mlp[0])?,
                Dense::new(&fm.mlp[1])?,
                Dense::new(&fm.mlp[2])?,
                Dense::new(&fm.mlp[3])?,
                Dense::new(&fm.mlp[4])?,
            ],
            hs_conv_2: hs(&fnet.hs_conv_2)?,
            conv3: Dense::new(&fnet.convs[0])?,
            conv4: Dense::new(&fnet.convs[1])?,
            heads: [
                FastHead::new(&net.heads[0], cfg)?,
                FastHead::new(&net.heads[1], cfg)?,
                FastHead::new(&net.heads[2], cfg)?,
                FastHead::new(&net.heads[3], cfg)?,
            ],
        })
    }

    /// The kernels' instruction set.
    pub(crate) fn cpu(&self) -> CpuMode {
        self.cpu
    }

    /// Switches the kernels' instruction set (checked by the caller).
    pub(crate) fn set_cpu(&mut self, cpu: CpuMode) {
        self.cpu = cpu;
    }

    /// `v`: 2B·n × 3 stacked clouds (observed, then prior), `size`: B × 3.
    pub(crate) fn forward(&self, v: &[f32], size: &[f32], batch: usize, features: bool) -> FastOut {
        let cfg = &self.cfg;
        let cpu = self.cpu;
        let (n, k, s) = (cfg.num_points, cfg.neighbors, cfg.supports);
        let clouds = 2 * batch;
        let rows = clouds * n;
        let d = cfg.hs_conv_1;

        // p_mat → M per cloud; v_t = v · M.
        let h = self.p_mat[0].apply(cpu, v, rows, true);
        let h = self.p_mat[1].apply(cpu, &h, rows, true);
        let mut h = self.p_mat[2].apply_max(cpu, &h, clouds, n);
        kernels::relu_inplace(&mut h);
        let h = self.p_mat[3].apply(cpu, &h, clouds, true);
        let h = self.p_mat[4].apply(cpu, &h, clouds, true);
        let mut m = self.p_mat[5].apply(cpu, &h, clouds, false);
        let eye3 = identity_flat(3).expect("a 3x3 identity");
        m.chunks_mut(9).for_each(|mc| mc.iter_mut().zip(&eye3).for_each(|(a, &e)| *a += e));
        let mut v_t = vec![0f32; rows * 3];
        v_t.par_chunks_mut(3).enumerate().for_each(|(r, o)| {
            let mc = &m[(r / n) * 9..(r / n) * 9 + 9];
            let p = &v[3 * r..3 * r + 3];
            for (j, oj) in o.iter_mut().enumerate() {
                *oj = p[0] * mc[j] + p[1] * mc[3 + j] + p[2] * mc[6 + j];
            }
        });

        // hs_conv_1 on v_t.
        let mut nbr_t = vec![0u32; rows * k];
        knn::knn_points(cpu, &v_t, clouds, n, k, &mut nbr_t);
        let gt = Graph { v: &v_t, nbr: &nbr_t, n, k };
        let mut f0 = vec![0f32; rows * self.hs_conv_1.kernels];
        kernels::hs_aggregate(cpu, gt, &self.hs_conv_1.dirs, self.hs_conv_1.kernels, s, None, &mut f0);
        let f = self.hs_conv_1.orl.apply_relu(cpu, gt, &f0, &v_t);

        // f_mat → M_r, M_ts per cloud.
        let mut nbr_v = vec![0u32; rows * k];
        knn::knn_points(cpu, v, clouds, n, k, &mut nbr_v);
        let x = self.f_mat_hs[0].apply_relu(cpu, v, &nbr_v, &f, n, k, s);
        let x = self.f_mat_hs[1].apply_relu(cpu, v, &nbr_v, &x, n, k, s);
        let mut x = self.f_mat[0].apply_max(cpu, &x, clouds, n);
        kernels::relu_inplace(&mut x);
        let x = self.f_mat[1].apply(cpu, &x, clouds, true);
        let hh = self.f_mat[2].apply(cpu, &x, clouds, true);
        let eye = identity_flat(d).expect("an identity");
        let plus_eye = |mut t: Vec<f32>| {
            t.chunks_mut(d * d).for_each(|mc| mc.iter_mut().zip(&eye).for_each(|(a, &e)| *a += e));
            t
        };
        let m_r = plus_eye(self.f_mat[3].apply(cpu, &hh, clouds, false));
        let m_ts = plus_eye(self.f_mat[4].apply(cpu, &hh, clouds, false));

        // f_ts = f·M_ts, f_r = f_ts·M_r, then the observed clouds take the prior's matrices.
        let per_cloud = |x: &[f32], mats: &[f32], pick: &dyn Fn(usize) -> usize| -> Vec<f32> {
            let mut out = vec![0f32; rows * d];
            for (cl, o) in out.chunks_mut(n * d).enumerate() {
                let mc = pick(cl);
                gemm(cpu, MatMut::new(o, n, d, d as isize), Mat::rows(&x[cl * n * d..(cl + 1) * n * d], n, d), Mat::rows(&mats[mc * d * d..(mc + 1) * d * d], d, d), false);
            }
            out
        };
        let same = |cl: usize| cl;
        let f_ts = per_cloud(&f, &m_ts, &same);
        let f_r = per_cloud(&f_ts, &m_r, &same);
        let cross = |x: Vec<f32>, mats: &[f32]| -> Vec<f32> {
            let obs = batch * n * d;
            let mut y = vec![0f32; x.len()];
            y[obs..].copy_from_slice(&x[obs..]);
            for cl in 0..batch {
                let mc = batch + cl;
                gemm(cpu, MatMut::new(&mut y[cl * n * d..(cl + 1) * n * d], n, d, d as isize), Mat::rows(&x[cl * n * d..(cl + 1) * n * d], n, d), Mat::rows(&mats[mc * d * d..(mc + 1) * d * d], d, d), false);
            }
            y
        };
        let f_r = cross(f_r, &m_r);
        let f_ts = cross(f_ts, &m_ts);

        // hs_conv_2, conv3, conv4 → g.
        let u: Vec<f32> = f_r.iter().zip(&f_ts).map(|(a, b)| a + b).collect();
        let x = self.hs_conv_2.apply_relu(cpu, v, &nbr_v, &u, n, k, s);
        let x = self.conv3.apply(cpu, &x, rows, true);
        let g = self.conv4.apply_max(cpu, &x, clouds, n);

        let feats = features.then(|| {
            let dense = |f: &[f32]| -> Vec<f32> {
                let c = cfg.conv4 + d;
                let mut o = vec![0f32; rows * c];
                o.par_chunks_mut(c).enumerate().for_each(|(r, row)| {
                    row[..cfg.conv4].copy_from_slice(&g[(r / n) * cfg.conv4..(r / n + 1) * cfg.conv4]);
                    row[cfg.conv4..].copy_from_slice(&f[r * d..(r + 1) * d]);
                });
                o
            };
            (dense(&f_r), dense(&f_ts))
        });

        let rot = self.head_pair([&self.heads[0], &self.heads[1]], &f_r, &g, size, batch);
        let ts = self.head_pair([&self.heads[2], &self.heads[3]], &f_ts, &g, size, batch);
        let mut rot6d = vec![0f32; batch * 6];
        for bi in 0..batch {
            rot6d[bi * 6..bi * 6 + 3].copy_from_slice(&rot[0][bi * 3..bi * 3 + 3]);
            rot6d[bi * 6 + 3..bi * 6 + 6].copy_from_slice(&rot[1][bi * 3..bi * 3 + 3]);
        }
        let [dt, ds] = ts;
        FastOut { rot6d, dt, ds, features: feats }
    }

    /// Two heads that see the same point features `f` (rows × d), one per thread: each
    /// runs its products single-threaded, which keeps its activations in that core's
    /// cache and avoids a fork-join inside every product. Returns each head's B × 3 output.
    fn head_pair(&self, heads: [&FastHead; 2], f: &[f32], g: &[f32], size: &[f32], batch: usize) -> [Vec<f32>; 2] {
        let (a, b) = rayon::join(|| self.head(heads[0], f, g, size, batch), || self.head(heads[1], f, g, size, batch));
        [a, b]
    }

    /// One head: B × 3.
    fn head(&self, h: &FastHead, f: &[f32], g: &[f32], size: &[f32], batch: usize) -> Vec<f32> {
        let cfg = &self.cfg;
        let (n, hd) = (cfg.num_points, cfg.head_dim);
        let clouds = 2 * batch;
        let rows = clouds * n;
        // Biases are not added to the rows: GroupNorm takes them into account.
        let cpu = self.cpu;
        let bias0 = h.first_bias(cpu, g, size, clouds, cfg.conv4, hd);
        let mut y0 = vec![0f32; rows * hd];
        h.w_point.product(cpu, &mut y0, f, rows, false, false);
        let (gw, gb) = &h.gn[0];
        kernels::group_norm_gelu(cpu, &mut y0, hd, cfg.head_groups, gw, gb, cfg.gn_eps, batch, n, &bias0);
        let mut y1 = vec![0f32; rows * hd];
        h.conv3.product(cpu, &mut y1, &y0, rows, false, false);
        let b3 = h.conv3.bias.as_deref().expect("head convs have a bias");
        let b3_per_cloud: Vec<f32> = b3.iter().copied().cycle().take(clouds * hd).collect();
        let (gw, gb) = &h.gn[1];
        kernels::group_norm_gelu(cpu, &mut y1, hd, cfg.head_groups, gw, gb, cfg.gn_eps, batch, n, &b3_per_cloud);
        let mut out = vec![0f32; batch * 3];
        let wsum: f64 = h.conv_p_w.iter().map(|&w| w as f64).sum();
        for bi in 0..batch {
            // conv_p(neck(a)) = W_neck · (Σ_j w_j a_j) + b_neck Σ_j w_j + b_p.
            let mut z = vec![0f64; hd];
            for (j, &wj) in h.conv_p_w.iter().enumerate() {
                let r = if j < n { bi * n + j } else { (batch + bi) * n + j - n };
                let a = &y1[r * hd..(r + 1) * hd];
                z.iter_mut().zip(a).for_each(|(zc, &av)| *zc += wj as f64 * av as f64);
            }
            for kk in 0..3 {
                let wn = &h.neck_w[kk * hd..(kk + 1) * hd];
                let dot: f64 = wn.iter().zip(&z).map(|(&w, &zc)| w as f64 * zc).sum();
                out[bi * 3 + kk] = (dot + h.neck_b[kk] as f64 * wsum + h.conv_p_b as f64) as f32;
            }
        }
        out
    }
}

//! Fused CPU kernels of the fast inference path, on row-major f32 buffers
//! (rows = points of all clouds stacked, columns = channels).
//!
//! The hot loops are written once and compiled three times: for the baseline target and
//! with AVX2 + FMA or AVX-512; every kernel takes the [`CpuMode`] to run (FMA rounds
//! slightly differently from the baseline build, well below the network's f32 noise).

use super::cpu::CpuMode;
use rayon::prelude::*;

/// A read-only strided matrix view.
#[derive(Clone, Copy)]
pub struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    rs: isize,
    cs: isize,
}

impl<'a> Mat<'a> {
    /// A view with row stride `rs` and column stride `cs` (both non-negative).
    pub fn new(data: &'a [f32], rows: usize, cols: usize, rs: isize, cs: isize) -> Self {
        assert!(rs >= 0 && cs >= 0);
        if rows > 0 && cols > 0 {
            let last = (rows - 1) * rs as usize + (cols - 1) * cs as usize;
            assert!(last < data.len(), "matrix view exceeds its buffer");
        }
        Mat { data, rows, cols, rs, cs }
    }

    /// A contiguous row-major view.
    pub fn rows(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self::new(data, rows, cols, cols as isize, 1)
    }
}

/// A mutable row-major view with row stride `rs`.
pub struct MatMut<'a> {
    data: &'a mut [f32],
    rows: usize,
    cols: usize,
    rs: isize,
}

impl<'a> MatMut<'a> {
    /// A view of `rows` × `cols` with row stride `rs`.
    pub fn new(data: &'a mut [f32], rows: usize, cols: usize, rs: isize) -> Self {
        assert!(rs >= cols as isize);
        if rows > 0 && cols > 0 {
            assert!((rows - 1) * rs as usize + cols <= data.len(), "matrix view exceeds its buffer");
        }
        MatMut { data, rows, cols, rs }
    }
}

/// Products smaller than this (m·n·k) run in f32 even in [`CpuMode::Amx`].
pub(crate) const AMX_MIN_PRODUCT: usize = 32 * 32 * 32;

/// Products at least this large (m·n·k) are split across threads.
pub(crate) const PARALLEL_PRODUCT: usize = 1 << 18;

/// `dst = a · b`, or `dst += a · b` when `accumulate`; multi-threaded for large products.
pub fn gemm(cpu: CpuMode, dst: MatMut<'_>, a: Mat<'_>, b: Mat<'_>, accumulate: bool) {
    let par = if dst.rows * dst.cols * a.cols >= PARALLEL_PRODUCT {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    gemm_with(cpu, dst, a, b, accumulate, par)
}

fn gemm_with(cpu: CpuMode, dst: MatMut<'_>, a: Mat<'_>, b: Mat<'_>, accumulate: bool, par: gemm::Parallelism) {
    assert!(a.rows == dst.rows && b.cols == dst.cols && a.cols == b.rows, "gemm shape mismatch");
    let (m, n, k) = (dst.rows, dst.cols, a.cols);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            for r in 0..m {
                dst.data[r * dst.rs as usize..r * dst.rs as usize + n].fill(0.0);
            }
        }
        return;
    }
    // Tiny products, and those of a few rows (per-cloud vectors), stay in f32: a 32×32
    // tile block would be mostly padding.
    if cpu == CpuMode::Amx && m >= super::amx::MIN_ROWS && m * n * k >= AMX_MIN_PRODUCT {
        let parallel = !matches!(par, gemm::Parallelism::None);
        let av = super::amx::Strided { data: a.data, rs: a.rs as usize, cs: a.cs as usize };
        let bv = super::amx::Strided { data: b.data, rs: b.rs as usize, cs: b.cs as usize };
        super::amx::gemm(m, n, k, av, bv, dst.data, dst.rs as usize, accumulate, parallel);
        return;
    }
    let p = RawGemm {
        m,
        n,
        k,
        dst: dst.data.as_mut_ptr(),
        dst_cs: 1,
        dst_rs: dst.rs,
        read_dst: accumulate,
        lhs: a.data.as_ptr(),
        lhs_cs: a.cs,
        lhs_rs: a.rs,
        rhs: b.data.as_ptr(),
        rhs_cs: b.cs,
        rhs_rs: b.rs,
    };
    // SAFETY: the views' constructors checked that every addressed element lies inside its
    // buffer, `dst` is borrowed mutably and cannot alias `a` or `b`, every stride is
    // non-negative, and `cpu` was checked against the CPU when it was chosen.
    unsafe { p.run(cpu, par) }
}

/// One product in gemm's raw form (element strides, `dst` column stride first).
struct RawGemm {
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_cs: isize,
    dst_rs: isize,
    read_dst: bool,
    lhs: *const f32,
    lhs_cs: isize,
    lhs_rs: isize,
    rhs: *const f32,
    rhs_cs: isize,
    rhs_rs: isize,
}

/// `gemm::gemm` with its run-time choice of micro-kernels replaced by `$ukr` on `$simd`
/// with `$lanes` lanes: the same call `gemm-f32` makes for that level, which the crate
/// only ever picks by CPU detection.
macro_rules! gemm_at_level {
    ($p:expr, $par:expr, $simd:ty, $ukr:path, $lanes:expr) => {{
        use gemm_common::simd::MixedSimd;
        use $ukr as ukr;
        let p = $p;
        gemm_common::gemm::gemm_basic_generic::<_, f32, $lanes, { ukr::MR_DIV_N * $lanes }, { ukr::NR }, { ukr::MR_DIV_N }, { ukr::H_M }, { ukr::H_N }>(
            <$simd as MixedSimd<f32, f32, f32, f32>>::try_new().expect("the CPU mode was checked"),
            p.m,
            p.n,
            p.k,
            p.dst,
            p.dst_cs,
            p.dst_rs,
            p.read_dst,
            p.lhs,
            p.lhs_cs,
            p.lhs_rs,
            p.rhs,
            p.rhs_cs,
            p.rhs_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            |a, b, c| a * b + c,
            &ukr::UKR,
            &ukr::H_UKR,
            false,
            $par,
        )
    }};
}

impl RawGemm {
    /// `dst = (read_dst ? dst : 0) + lhs · rhs` with `cpu`'s micro-kernels.
    ///
    /// # Safety
    /// The pointers and strides must address valid, non-aliasing (but for `lhs`/`rhs`)
    /// buffers, strides non-negative, and the CPU must support `cpu`.
    unsafe fn run(self, cpu: CpuMode, par: gemm::Parallelism) {
        if cpu == CpuMode::best() {
            // gemm's own dispatch picks this very level: keep its entry point.
            return gemm::gemm(
                self.m, self.n, self.k, self.dst, self.dst_cs, self.dst_rs, self.read_dst, self.lhs, self.lhs_cs, self.lhs_rs, self.rhs,
                self.rhs_cs, self.rhs_rs, 1.0, 1.0, false, false, false, par,
            );
        }
        // gemm::gemm's first step: its micro-kernels want a column-major destination, so a
        // row-major product is computed as its transpose.
        let p = if self.dst_cs.abs() < self.dst_rs.abs() {
            RawGemm {
                m: self.n,
                n: self.m,
                k: self.k,
                dst: self.dst,
                dst_cs: self.dst_rs,
                dst_rs: self.dst_cs,
                read_dst: self.read_dst,
                lhs: self.rhs,
                lhs_cs: self.rhs_rs,
                lhs_rs: self.rhs_cs,
                rhs: self.lhs,
                rhs_cs: self.lhs_rs,
                rhs_rs: self.lhs_cs,
            }
        } else {
            self
        };
        match cpu {
            #[cfg(target_arch = "x86_64")]
            CpuMode::Avx512 | CpuMode::Amx => gemm_at_level!(p, par, gemm_common::simd::V4, gemm_f32::microkernel::avx512f::f32, 16),
            #[cfg(target_arch = "x86_64")]
            CpuMode::Avx2 => gemm_at_level!(p, par, gemm_common::simd::V3, gemm_f32::microkernel::fma::f32, 8),
            _ => gemm_at_level!(p, par, gemm_common::simd::Scalar, gemm_f32::microkernel::scalar::f32, 1),
        }
    }
}

/// `dst = a · b` on the calling thread, for callers that already run in parallel.
pub fn gemm_serial(cpu: CpuMode, dst: MatMut<'_>, a: Mat<'_>, b: Mat<'_>) {
    gemm_with(cpu, dst, a, b, false, gemm::Parallelism::None)
}

/// `y = x · wt + bias` for row-major `x` (rows × k) and `wt` (k × n), optionally ReLU.
pub fn linear(cpu: CpuMode, x: &[f32], rows: usize, k: usize, wt: &[f32], bias: Option<&[f32]>, n: usize, relu: bool) -> Vec<f32> {
    // The bias rows are written once, not over a zeroed buffer first (`repeat` copies).
    let mut y = bias.map_or_else(|| vec![0f32; rows * n], |b| b.repeat(rows));
    gemm(cpu, MatMut::new(&mut y, rows, n, n as isize), Mat::rows(x, rows, k), Mat::rows(wt, k, n), bias.is_some());
    if relu {
        relu_inplace(&mut y);
    }
    y
}

/// In-place ReLU.
pub fn relu_inplace(x: &mut [f32]) {
    x.par_chunks_mut(1 << 14).for_each(|c| c.iter_mut().for_each(|v| *v = v.max(0.0)));
}

/// Geometry shared by the graph operations of one HS-layer call: the vertices (rows × 3,
/// `n` per cloud) and each row's `k` neighbours (indices local to the cloud).
#[derive(Clone, Copy)]
pub struct Graph<'a> {
    /// Vertices, rows × 3.
    pub v: &'a [f32],
    /// Neighbour indices, rows × k.
    pub nbr: &'a [u32],
    /// Points per cloud.
    pub n: usize,
    /// Neighbours per point.
    pub k: usize,
}

/// The HS-layer's support aggregation for all rows, without materialising the
/// (neighbours × supports × channels) products: for each row i and channel c,
/// `out[i, c] = centre[i, c] + mean_s max_j relu(d_ij · dir[:, s·C + c]) · sup[j, s·C + c]`,
/// with `d_ij` the unit direction to neighbour j. `y` holds `[centre | support]`
/// ((S+1)·C columns); `None` is the surface layer (no centre, support ≡ 1).
pub fn hs_aggregate(cpu: CpuMode, g: Graph<'_>, dirs: &[f32], c: usize, s: usize, y: Option<&[f32]>, out: &mut [f32]) {
    let sc = s * c;
    assert!(dirs.len() == 3 * sc && out.len() * 3 == g.v.len() * c && g.nbr.len() * c == out.len() * g.k);
    out.par_chunks_mut(c * 16).enumerate().for_each(|(blk, o)| {
        let mut acc = vec![0f32; sc];
        for (r, orow) in o.chunks_mut(c).enumerate() {
            let i = blk * 16 + r;
            hs_row(cpu, g, i, dirs, c, s, y, &mut acc, orow);
        }
    });
}

#[inline]
#[allow(clippy::too_many_arguments)]
fn hs_row(cpu: CpuMode, g: Graph<'_>, i: usize, dirs: &[f32], c: usize, s: usize, y: Option<&[f32]>, acc: &mut [f32], out: &mut [f32]) {
    match cpu {
        // SAFETY: a mode is only ever chosen after checking the CPU supports it.
        #[cfg(target_arch = "x86_64")]
        CpuMode::Avx512 | CpuMode::Amx => unsafe { hs_row_avx512(g, i, dirs, c, s, y, acc, out) },
        // SAFETY: as above, AVX2 and FMA.
        #[cfg(target_arch = "x86_64")]
        CpuMode::Avx2 => unsafe { hs_row_avx2(g, i, dirs, c, s, y, acc, out) },
        _ => hs_row_generic::<false>(g, i, dirs, c, s, y, acc, out),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn hs_row_avx512(g: Graph<'_>, i: usize, dirs: &[f32], c: usize, s: usize, y: Option<&[f32]>, acc: &mut [f32], out: &mut [f32]) {
    hs_row_generic::<true>(g, i, dirs, c, s, y, acc, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn hs_row_avx2(g: Graph<'_>, i: usize, dirs: &[f32], c: usize, s: usize, y: Option<&[f32]>, acc: &mut [f32], out: &mut [f32]) {
    hs_row_generic::<true>(g, i, dirs, c, s, y, acc, out)
}

/// `a·b + c`, fused where the caller was compiled with FMA (a libm call otherwise).
#[inline(always)]
fn madd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn hs_row_generic<const FMA: bool>(g: Graph<'_>, i: usize, dirs: &[f32], c: usize, s: usize, y: Option<&[f32]>, acc: &mut [f32], out: &mut [f32]) {
    let sc = s * c;
    let base = (i / g.n) * g.n;
    let (d0, rest) = dirs.split_at(sc);
    let (d1, d2) = rest.split_at(sc);
    let vi = &g.v[3 * i..3 * i + 3];
    for (jn, &j) in g.nbr[i * g.k..(i + 1) * g.k].iter().enumerate() {
        let jr = base + j as usize;
        let vj = &g.v[3 * jr..3 * jr + 3];
        let (dx, dy, dz) = (vj[0] - vi[0], vj[1] - vi[1], vj[2] - vi[2]);
        // F.normalize: divide by max(|d|, 1e-12), so a coincident neighbour gives 0.
        let len = (dx * dx + dy * dy + dz * dz).sqrt().max(1e-12);
        let (dx, dy, dz) = (dx / len, dy / len, dz / len);
        match y {
            Some(y) => {
                let w = (s + 1) * c;
                let sup = &y[jr * w + c..jr * w + w];
                let it = acc.iter_mut().zip(sup).zip(d0.iter().zip(d1).zip(d2));
                if jn == 0 {
                    it.for_each(|((a, &sv), ((&a0, &a1), &a2))| *a = madd::<FMA>(dz, a2, madd::<FMA>(dy, a1, dx * a0)).max(0.0) * sv);
                } else {
                    it.for_each(|((a, &sv), ((&a0, &a1), &a2))| *a = a.max(madd::<FMA>(dz, a2, madd::<FMA>(dy, a1, dx * a0)).max(0.0) * sv));
                }
            }
            None => {
                let it = acc.iter_mut().zip(d0.iter().zip(d1).zip(d2));
                if jn == 0 {
                    it.for_each(|(a, ((&a0, &a1), &a2))| *a = madd::<FMA>(dz, a2, madd::<FMA>(dy, a1, dx * a0)).max(0.0));
                } else {
                    it.for_each(|(a, ((&a0, &a1), &a2))| *a = a.max(madd::<FMA>(dz, a2, madd::<FMA>(dy, a1, dx * a0)).max(0.0)));
                }
            }
        }
    }
    out.fill(0.0);
    for sup in acc.chunks(c) {
        out.iter_mut().zip(sup).for_each(|(o, &a)| *o += a);
    }
    let inv = s as f32;
    match y {
        Some(y) => {
            let centre = &y[i * (s + 1) * c..i * (s + 1) * c + c];
            out.iter_mut().zip(centre).for_each(|(o, &ce)| *o = ce + *o / inv);
        }
        None => out.iter_mut().for_each(|o| *o /= inv),
    }
}

/// The ORL's global feature per cloud: the mean over points of the maximum over each
/// point's neighbours of `f0` (rows × c); returns clouds × c.
pub fn orl_global(g: Graph<'_>, f0: &[f32], c: usize) -> Vec<f32> {
    let clouds = f0.len() / (c * g.n);
    let mut out = vec![0f32; clouds * c];
    out.par_chunks_mut(c).enumerate().for_each(|(cl, o)| {
        let base = cl * g.n;
        let mut sum = vec![0f64; c];
        let mut m = vec![0f32; c];
        for i in base..base + g.n {
            for (jn, &j) in g.nbr[i * g.k..(i + 1) * g.k].iter().enumerate() {
                let row = &f0[(base + j as usize) * c..(base + j as usize + 1) * c];
                if jn == 0 {
                    m.copy_from_slice(row);
                } else {
                    m.iter_mut().zip(row).for_each(|(a, &v)| *a = a.max(v));
                }
            }
            sum.iter_mut().zip(&m).for_each(|(s, &v)| *s += v as f64);
        }
        o.iter_mut().zip(&sum).for_each(|(o, &s)| *o = (s / g.n as f64) as f32);
    });
    out
}

/// GroupNorm (per detection, over its two clouds' rows) followed by the erf GELU, in
/// place on `x` (rows × d), of `x + bias`: `bias`
/// (clouds × d) is a per-cloud channel offset that the statistics and the affine step
/// take into account, so the caller need not add it to every row first. Rows are
/// grouped by cloud: detection b owns clouds b and `batch + b`, `n` rows each.
#[allow(clippy::too_many_arguments)]
pub fn group_norm_gelu(cpu: CpuMode, x: &mut [f32], d: usize, groups: usize, gamma: &[f32], beta: &[f32], eps: f64, batch: usize, n: usize, bias: &[f32]) {
    let clouds = 2 * batch;
    assert!(bias.len() == clouds * d && x.len() == clouds * n * d);
    let cg = d / groups;
    // Per-cloud channel sums of x itself; the bias enters in closed form below.
    let x_ro: &[f32] = x;
    let stats: Vec<(Vec<f64>, Vec<f64>)> = (0..clouds)
        .into_par_iter()
        .map(|cl| {
            let mut sum = vec![0f64; d];
            let mut sq = vec![0f64; d];
            for r in cl * n..(cl + 1) * n {
                let row = &x_ro[r * d..(r + 1) * d];
                for ((s, q), &v) in sum.iter_mut().zip(sq.iter_mut()).zip(row) {
                    *s += v as f64;
                    *q += (v as f64) * (v as f64);
                }
            }
            (sum, sq)
        })
        .collect();
    // Per-cloud channel scale and shift.
    let mut affine = vec![(0f32, 0f32); clouds * d];
    let nf = n as f64;
    for b in 0..batch {
        let pair = [b, batch + b];
        let count = (2 * n * cg) as f64;
        for gi in 0..groups {
            let (mut s, mut q) = (0f64, 0f64);
            for &cl in &pair {
                let (sum, sq) = &stats[cl];
                for ch in gi * cg..(gi + 1) * cg {
                    let o = bias[cl * d + ch] as f64;
                    s += sum[ch] + nf * o;
                    q += sq[ch] + 2.0 * o * sum[ch] + nf * o * o;
                }
            }
            let mean = s / count;
            let var = (q / count - mean * mean).max(0.0);
            let rstd = 1.0 / (var + eps).sqrt();
            for &cl in &pair {
                for ch in gi * cg..(gi + 1) * cg {
                    let a = rstd * gamma[ch] as f64;
                    let shift = beta[ch] as f64 + (bias[cl * d + ch] as f64 - mean) * a;
                    affine[cl * d + ch] = (a as f32, shift as f32);
                }
            }
        }
    }
    const ROWS: usize = 16;
    x.par_chunks_mut(d * ROWS).enumerate().for_each(|(blk, rows)| {
        for (r, row) in rows.chunks_mut(d).enumerate() {
            let cl = (blk * ROWS + r) / n;
            gelu_affine_row(cpu, row, &affine[cl * d..(cl + 1) * d]);
        }
    });
}

#[inline]
fn gelu_affine_row(cpu: CpuMode, row: &mut [f32], affine: &[(f32, f32)]) {
    match cpu {
        // SAFETY: a mode is only ever chosen after checking the CPU supports it.
        #[cfg(target_arch = "x86_64")]
        CpuMode::Avx512 | CpuMode::Amx => unsafe { gelu_affine_row_avx512(row, affine) },
        // SAFETY: as above, AVX2 and FMA.
        #[cfg(target_arch = "x86_64")]
        CpuMode::Avx2 => unsafe { gelu_affine_row_avx2(row, affine) },
        _ => gelu_affine_row_generic::<false>(row, affine),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn gelu_affine_row_avx512(row: &mut [f32], affine: &[(f32, f32)]) {
    gelu_affine_row_generic::<true>(row, affine)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn gelu_affine_row_avx2(row: &mut [f32], affine: &[(f32, f32)]) {
    gelu_affine_row_generic::<true>(row, affine)
}

#[inline(always)]
fn gelu_affine_row_generic<const FMA: bool>(row: &mut [f32], affine: &[(f32, f32)]) {
    row.iter_mut().zip(affine).for_each(|(v, &(a, b))| *v = gelu::<FMA>(madd::<FMA>(*v, a, b)));
}

/// GELU in its erf form (PyTorch's default): `0.5 x (1 + erf(x / √2))`.
#[inline(always)]
pub fn gelu<const FMA: bool>(x: f32) -> f32 {
    0.5 * x * (1.0 + erf::<FMA>(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// erf to 1.5e-7 absolute (Abramowitz & Stegun 7.1.26), branch-free so it vectorises.
#[inline(always)]
pub fn erf<const FMA: bool>(x: f32) -> f32 {
    let m = madd::<FMA>;
    let ax = x.abs();
    let t = 1.0 / m(0.327_591_1, ax, 1.0);
    let poly = t * m(t, m(t, m(t, m(t, 1.061_405_4, -1.453_152), 1.421_413_7), -0.284_496_74), 0.254_829_6);
    let y = 1.0 - poly * exp_nonpositive::<FMA>(-ax * ax);
    y.copysign(x)
}

/// `e^z` for z ≤ 0 to about 2 ulp, branch-free: z = n ln2 + r, e^r by its Taylor series.
#[inline(always)]
fn exp_nonpositive<const FMA: bool>(z: f32) -> f32 {
    let m = madd::<FMA>;
    let z = z.max(-87.0);
    // Round to nearest by the 1.5·2^23 trick (no SSE4.1 rounding instruction needed).
    const MAGIC: f32 = 12_582_912.0;
    let shifted = m(z, std::f32::consts::LOG2_E, MAGIC);
    let n = shifted - MAGIC;
    let r = m(-n, 1.428_606_8e-6, m(-n, 0.693_145_75, z));
    let p = m(r, m(r, m(r, m(r, m(r, m(r, m(r, 1.0 / 5040.0, 1.0 / 720.0), 1.0 / 120.0), 1.0 / 24.0), 1.0 / 6.0), 0.5), 1.0), 1.0);
    // The integer n sits in the low mantissa bits of `shifted`: reading it from there
    // stays in vector registers, where the saturating `as i32` is scalarised.
    let n_int = shifted.to_bits().wrapping_sub(MAGIC.to_bits()) as i32;
    let scale = f32::from_bits(((n_int + 127) as u32) << 23);
    p * scale
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erf_and_exp_are_accurate() {
        let mut worst_erf = 0f64;
        let mut worst_exp = 0f64;
        for i in -4000i32..=4000 {
            let x = i as f64 * 0.002;
            let e = candle_core::cpu::erf::erf_f64(x);
            worst_erf = worst_erf.max((erf::<false>(x as f32) as f64 - e).abs()).max((erf::<true>(x as f32) as f64 - e).abs());
            let z = (-(i.abs() as f64) * 0.02) as f32;
            let ez = (z as f64).exp();
            worst_exp = worst_exp.max(((exp_nonpositive::<false>(z) as f64 - ez) / ez).abs()).max(((exp_nonpositive::<true>(z) as f64 - ez) / ez).abs());
        }
        assert!(worst_erf < 6e-7, "erf error {worst_erf}");
        assert!(worst_exp < 1e-6, "exp error {worst_exp}");
    }

    /// Each mode computes a product within f32 noise of f64, and forcing the portable mode
    /// really reaches gemm: its unfused multiply-adds round differently from the FMA
    /// kernels somewhere (AVX2 and AVX-512 accumulate in the same order, so they agree).
    #[test]
    fn every_mode_runs_its_own_gemm() {
        let (m, k, n) = (70, 45, 33);
        let mut state = 7u64;
        let mut next = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        };
        // `a` is read through a transposed view of a (k × m) buffer.
        let at: Vec<f32> = (0..k * m).map(|_| next()).collect();
        let b: Vec<f32> = (0..k * n).map(|_| next()).collect();
        let want: Vec<f64> = (0..m * n)
            .map(|e| (0..k).map(|t| at[t * m + e / n] as f64 * b[t * n + e % n] as f64).sum())
            .collect();
        let mut results = std::collections::HashMap::new();
        for cpu in CpuMode::supported() {
            let mut c = vec![0f32; m * n];
            gemm(cpu, MatMut::new(&mut c, m, n, n as isize), Mat::new(&at, m, k, 1, m as isize), Mat::rows(&b, k, n), false);
            let err = c.iter().zip(&want).map(|(&g, &w)| (g as f64 - w).abs()).fold(0.0, f64::max);
            assert!(err < 1e-5, "{cpu}: {err}");
            results.insert(cpu, c);
        }
        if CpuMode::best() != CpuMode::Portable {
            assert!(results[&CpuMode::Portable] != results[&CpuMode::best()], "portable and {} agree to the bit: was it forced?", CpuMode::best());
        }
    }

    #[test]
    fn gemm_accumulates_and_transposes() {
        let a = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0]; // 2 x 3
        // a · aᵀ via a transposed view, added to ones.
        for cpu in CpuMode::supported() {
            let mut c = vec![1.0f32; 4];
            gemm(cpu, MatMut::new(&mut c, 2, 2, 2), Mat::rows(&a, 2, 3), Mat::new(&a, 3, 2, 1, 3), true);
            assert_eq!(c, vec![15.0, 33.0, 33.0, 78.0], "{cpu}");
        }
    }
}

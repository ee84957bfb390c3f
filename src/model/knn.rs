//! k-nearest-neighbour selection inside one cloud, the point itself excluded.
//!
//! The release takes the `k + 1` smallest squared distances and drops the first, which is
//! the point itself unless rounding puts a coincident point ahead of it; excluding the
//! point by index gives the same set in every case but that one (where the coincident
//! point's features equal the point's own). Both the differentiable and the fast path use
//! these functions, so they always agree on neighbours given equal inputs.

use super::cpu::CpuMode;
use super::kernels::{gemm, Mat, MatMut};
use rayon::prelude::*;

/// Keeps the `k` smallest `(distance, index)` pairs seen, ascending; ties keep the lower
/// index, since candidates arrive in index order and only a strictly smaller one enters.
struct TopK<'a> {
    dist: &'a mut [f32],
    idx: &'a mut [u32],
    len: usize,
}

impl<'a> TopK<'a> {
    fn new(dist: &'a mut [f32], idx: &'a mut [u32]) -> Self {
        TopK { dist, idx, len: 0 }
    }

    #[inline]
    fn push(&mut self, d: f32, j: u32) {
        // A NaN distance (from a NaN coordinate) ranks last instead of poisoning the order.
        let d = if d.is_nan() { f32::INFINITY } else { d };
        let k = self.dist.len();
        if self.len == k {
            if d >= self.dist[k - 1] {
                return;
            }
            self.len -= 1;
        }
        let mut p = self.len;
        while p > 0 && self.dist[p - 1] > d {
            self.dist[p] = self.dist[p - 1];
            self.idx[p] = self.idx[p - 1];
            p -= 1;
        }
        self.dist[p] = d;
        self.idx[p] = j;
        self.len += 1;
    }
}

/// Rows per parallel task: enough work to amortise a task, few enough to balance.
const ROWS_PER_TASK: usize = 16;

/// For every point of one cloud (`x`: n × 3, row-major), the indices of its `k` nearest
/// other points by squared Euclidean distance, into `out` (n × k).
pub fn knn_points_cloud(cpu: CpuMode, x: &[f32], k: usize, out: &mut [u32]) {
    knn_points(cpu, x, 1, x.len() / 3, k, out)
}

/// The `out.len()` smallest entries of `dist` other than `dist[skip]`, ascending, ties to
/// the lower index.
///
/// Once `k` candidates are held, almost every entry is farther than the k-th: the scan
/// tests blocks of entries against that bound at once and visits only the ones that pass.
fn select_k(cpu: CpuMode, dist: &[f32], skip: usize, out: &mut [u32]) {
    match cpu {
        // SAFETY: a mode is only ever chosen after checking the CPU supports it.
        #[cfg(target_arch = "x86_64")]
        CpuMode::Avx512 | CpuMode::Amx => unsafe { select_k_avx512(dist, skip, out) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        CpuMode::Avx2 => unsafe { select_k_avx2(dist, skip, out) },
        _ => select_k_generic(dist, skip, out),
    }
}

#[inline(always)]
fn select_k_generic(dist: &[f32], skip: usize, out: &mut [u32]) {
    let k = out.len();
    let mut best = [0f32; 64 + RERANK];
    let mut top = TopK::new(&mut best[..k], out);
    let j = fill(dist, skip, &mut top);
    scan(dist, skip, j, &mut top);
}

/// The first k candidates enter unconditionally (a NaN ranks as +inf); returns where
/// the scan goes on.
#[inline(always)]
fn fill(dist: &[f32], skip: usize, top: &mut TopK<'_>) -> usize {
    let mut j = 0;
    while top.len < top.dist.len() && j < dist.len() {
        if j != skip {
            top.push(dist[j], j as u32);
        }
        j += 1;
    }
    j
}

/// A sorted selection that candidates below its bound enter.
trait Selection {
    /// The k-th smallest distance held: only smaller ones can enter.
    fn bound(&self) -> f32;
    /// Inserts a candidate known to be below the bound.
    fn insert(&mut self, d: f32, j: u32);
}

impl Selection for TopK<'_> {
    #[inline(always)]
    fn bound(&self) -> f32 {
        self.dist[self.dist.len() - 1]
    }

    #[inline(always)]
    fn insert(&mut self, d: f32, j: u32) {
        self.push(d, j);
    }
}

/// A selection of up to [`LANE_SLOTS`] pairs held in vector registers.
trait Lanes: Selection {
    /// The k selected indices, ascending by distance.
    fn write(&self, out: &mut [u32]);
}

/// Pairs a register-held selection can keep (the presets use k = 10 and k + 4 = 14).
const LANE_SLOTS: usize = 16;

/// [`select_k_generic`] with the selection in vector registers: an insertion is the same
/// few vector instructions wherever it lands, where the scalar insertion's shifting loop
/// mispredicts a branch on nearly every candidate. Needs `k < dist.len()`.
#[inline(always)]
fn select_k_in<L: Lanes>(dist: &[f32], skip: usize, out: &mut [u32], mut lanes: L) {
    // The first k candidates enter unconditionally: NaN and +inf as the largest finite
    // value, which every empty slot (+inf) exceeds and which ties in index order, as
    // `TopK` ranks them.
    let (mut j, mut filled) = (0, 0);
    while filled < out.len() {
        if j != skip {
            let d = dist[j];
            lanes.insert(if d < f32::MAX { d } else { f32::MAX }, j as u32);
            filled += 1;
        }
        j += 1;
    }
    scan(dist, skip, j, &mut lanes);
    lanes.write(out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn select_k_avx512(dist: &[f32], skip: usize, out: &mut [u32]) {
    let k = out.len();
    if k > LANE_SLOTS || dist.len() <= k {
        return select_k_generic(dist, skip, out);
    }
    // SAFETY: this function runs only where the CPU has AVX-512F.
    select_k_in(dist, skip, out, unsafe { Lanes512::empty(k) })
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn select_k_avx2(dist: &[f32], skip: usize, out: &mut [u32]) {
    let k = out.len();
    if k > LANE_SLOTS || dist.len() <= k {
        return select_k_generic(dist, skip, out);
    }
    // SAFETY: this function runs only where the CPU has AVX2.
    select_k_in(dist, skip, out, unsafe { Lanes256::empty(k) })
}

/// The k ≤ 16 smallest pairs, ascending, in the first k lanes of a distance and an
/// index register. The lanes after the k-th hold stale pairs: lane p only ever reads
/// lanes p and p − 1, so they never reach the first k.
#[cfg(target_arch = "x86_64")]
struct Lanes512 {
    dist: std::arch::x86_64::__m512,
    idx: std::arch::x86_64::__m512i,
    k: usize,
    bound: f32,
}

#[cfg(target_arch = "x86_64")]
impl Lanes512 {
    /// k lanes of +inf: every candidate enters.
    #[target_feature(enable = "avx512f")]
    unsafe fn empty(k: usize) -> Lanes512 {
        use std::arch::x86_64::*;
        Lanes512 { dist: _mm512_set1_ps(f32::INFINITY), idx: _mm512_setzero_si512(), k, bound: f32::INFINITY }
    }

    /// Lane p takes lane p − 1 if that is larger than d (the shift), d if it is the
    /// first lane larger than d, else keeps its own; equal distances stay ahead of d, so
    /// ties keep the lower index.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn insert_avx512(&mut self, d: f32, j: u32) {
        use std::arch::x86_64::*;
        let up = _mm512_set_epi32(14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0, 0);
        let dv = _mm512_set1_ps(d);
        let prev_d = _mm512_permutexvar_ps(up, self.dist);
        let prev_i = _mm512_permutexvar_epi32(up, self.idx);
        let here = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(self.dist, dv);
        let shift = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(prev_d, dv) & !1;
        self.dist = _mm512_mask_blend_ps(shift, _mm512_mask_blend_ps(here, self.dist, dv), prev_d);
        self.idx = _mm512_mask_blend_epi32(shift, _mm512_mask_blend_epi32(here, self.idx, _mm512_set1_epi32(j as i32)), prev_i);
        let kth = _mm512_permutexvar_ps(_mm512_set1_epi32(self.k as i32 - 1), self.dist);
        self.bound = _mm512_cvtss_f32(kth);
    }
}

#[cfg(target_arch = "x86_64")]
impl Selection for Lanes512 {
    #[inline(always)]
    fn bound(&self) -> f32 {
        self.bound
    }

    #[inline(always)]
    fn insert(&mut self, d: f32, j: u32) {
        // SAFETY: a Lanes512 is only built inside `select_k_avx512`, on a CPU with AVX-512F.
        unsafe { self.insert_avx512(d, j) }
    }
}

#[cfg(target_arch = "x86_64")]
impl Lanes for Lanes512 {
    fn write(&self, out: &mut [u32]) {
        let mut i = [0u32; 16];
        // SAFETY: the store writes the 16 lanes into a 16-element array (AVX-512F: see
        // `insert`).
        unsafe { std::arch::x86_64::_mm512_storeu_si512(i.as_mut_ptr().cast(), self.idx) };
        out.copy_from_slice(&i[..self.k]);
    }
}

/// [`Lanes512`] in two AVX2 registers per array: slot p of the high half reads slot 7
/// of the low half as its left neighbour.
#[cfg(target_arch = "x86_64")]
struct Lanes256 {
    dist: [std::arch::x86_64::__m256; 2],
    idx: [std::arch::x86_64::__m256i; 2],
    k: usize,
    bound: f32,
}

#[cfg(target_arch = "x86_64")]
impl Lanes256 {
    /// k slots of +inf: every candidate enters.
    #[target_feature(enable = "avx2")]
    unsafe fn empty(k: usize) -> Lanes256 {
        use std::arch::x86_64::*;
        let inf = _mm256_set1_ps(f32::INFINITY);
        Lanes256 { dist: [inf, inf], idx: [_mm256_setzero_si256(); 2], k, bound: f32::INFINITY }
    }

    /// As [`Lanes512::insert_avx512`].
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn insert_avx2(&mut self, d: f32, j: u32) {
        use std::arch::x86_64::*;
        let rot = _mm256_setr_epi32(7, 0, 1, 2, 3, 4, 5, 6);
        let (dv, jv) = (_mm256_set1_ps(d), _mm256_castsi256_ps(_mm256_set1_epi32(j as i32)));
        let idx = [_mm256_castsi256_ps(self.idx[0]), _mm256_castsi256_ps(self.idx[1])];
        let rd = [_mm256_permutevar8x32_ps(self.dist[0], rot), _mm256_permutevar8x32_ps(self.dist[1], rot)];
        let ri = [_mm256_permutevar8x32_ps(idx[0], rot), _mm256_permutevar8x32_ps(idx[1], rot)];
        // Slot 0 has a −∞ left neighbour (it never shifts); slot 8 has slot 7.
        let prev_d = [_mm256_blend_ps::<1>(rd[0], _mm256_set1_ps(f32::NEG_INFINITY)), _mm256_blend_ps::<1>(rd[1], rd[0])];
        let prev_i = [ri[0], _mm256_blend_ps::<1>(ri[1], ri[0])];
        for h in 0..2 {
            let here = _mm256_cmp_ps::<_CMP_GT_OQ>(self.dist[h], dv);
            let shift = _mm256_cmp_ps::<_CMP_GT_OQ>(prev_d[h], dv);
            self.dist[h] = _mm256_blendv_ps(_mm256_blendv_ps(self.dist[h], dv, here), prev_d[h], shift);
            self.idx[h] = _mm256_castps_si256(_mm256_blendv_ps(_mm256_blendv_ps(idx[h], jv, here), prev_i[h], shift));
        }
        let slot = self.k - 1;
        let kth = _mm256_permutevar8x32_ps(self.dist[slot / 8], _mm256_set1_epi32((slot % 8) as i32));
        self.bound = _mm256_cvtss_f32(kth);
    }
}

#[cfg(target_arch = "x86_64")]
impl Selection for Lanes256 {
    #[inline(always)]
    fn bound(&self) -> f32 {
        self.bound
    }

    #[inline(always)]
    fn insert(&mut self, d: f32, j: u32) {
        // SAFETY: a Lanes256 is only built inside `select_k_avx2`, on a CPU with AVX2.
        unsafe { self.insert_avx2(d, j) }
    }
}

#[cfg(target_arch = "x86_64")]
impl Lanes for Lanes256 {
    fn write(&self, out: &mut [u32]) {
        let mut i = [0u32; 16];
        // SAFETY: two 8-lane stores into a 16-element array (AVX2: see `insert`).
        unsafe {
            std::arch::x86_64::_mm256_storeu_si256(i.as_mut_ptr().cast(), self.idx[0]);
            std::arch::x86_64::_mm256_storeu_si256(i.as_mut_ptr().add(8).cast(), self.idx[1]);
        }
        out.copy_from_slice(&i[..self.k]);
    }
}

/// Offers `dist[j..]` (except `skip`) to a full selection. Almost every entry is farther
/// than the bound: blocks of entries are tested against it at once and only the ones
/// that pass are visited.
#[inline(always)]
fn scan<S: Selection>(dist: &[f32], skip: usize, mut j: usize, sel: &mut S) {
    const BLOCK: usize = 16;
    // Strictly below the bound or nothing: a NaN compares false and never enters.
    let visit = |sel: &mut S, j: usize| {
        let d = dist[j];
        if j != skip && d < sel.bound() {
            sel.insert(d, j as u32);
        }
    };
    while j < dist.len() && !j.is_multiple_of(BLOCK) {
        visit(sel, j);
        j += 1;
    }
    for (b, block) in dist[j..].chunks(BLOCK).enumerate() {
        let bound = sel.bound();
        let mut mask = 0u32;
        for (t, &d) in block.iter().enumerate() {
            mask |= ((d < bound) as u32) << t;
        }
        while mask != 0 {
            let t = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            visit(sel, j + b * BLOCK + t);
        }
    }
}

/// Like [`knn_points_cloud`] for `clouds` consecutive clouds of `n` points each; the
/// indices are local to each cloud.
pub fn knn_points(cpu: CpuMode, x: &[f32], clouds: usize, n: usize, k: usize, out: &mut [u32]) {
    debug_assert!(k < n && out.len() == clouds * n * k && x.len() == clouds * n * 3);
    // Coordinates split by axis so that a row's distances vectorise.
    let axis = |a: usize| -> Vec<f32> { (0..clouds * n).map(|j| x[3 * j + a]).collect() };
    let (xs, ys, zs) = (axis(0), axis(1), axis(2));
    out.par_chunks_mut(k * ROWS_PER_TASK).enumerate().for_each(|(blk, rows)| {
        let mut row_dist = vec![0f32; n];
        for (r, row) in rows.chunks_mut(k).enumerate() {
            let i = blk * ROWS_PER_TASK + r;
            let base = (i / n) * n;
            let (xi, yi, zi) = (xs[i], ys[i], zs[i]);
            let cloud = base..base + n;
            for (((d, &px), &py), &pz) in row_dist.iter_mut().zip(&xs[cloud.clone()]).zip(&ys[cloud.clone()]).zip(&zs[cloud]) {
                let (dx, dy, dz) = (px - xi, py - yi, pz - zi);
                *d = dx * dx + dy * dy + dz * dz;
            }
            select_k(cpu, &row_dist, i - base, row);
        }
    });
}

/// Extra candidates taken from the gemm-based ranking and re-ranked by exact distance.
const RERANK: usize = 4;

/// Neighbours by feature distance for `clouds` clouds of `n` rows of width `d` in `x`
/// (row stride `ld`); indices local to each cloud, into `out` (clouds·n × k).
///
/// The release ranks by `|a|² + |b|² − 2 a·b`, whose f32 cancellation error is relative to
/// `|a|²`, so near-tied neighbours flip between any two implementations. Here the same
/// formula (from one gemm per cloud) runs on mean-centred features, which shrinks that
/// error, and the best `k + 4` candidates are re-ranked by the exact `Σ (a − b)²`: the
/// result is the true neighbour set unless two distances agree to about 1e-7.
pub fn knn_features(cpu: CpuMode, x: &[f32], ld: usize, d: usize, clouds: usize, n: usize, k: usize, out: &mut [u32]) {
    let kc = (k + RERANK).min(n - 1);
    // Clouds in parallel as well as rows: at batch 1 there are only two clouds, and one
    // cloud's gram product is too small to keep both cores busy on its own.
    out[..clouds * n * k].par_chunks_mut(n * k).enumerate().for_each(|(c, out_c)| {
        let f = &x[c * n * ld..];
        let mut mean = vec![0f64; d];
        for i in 0..n {
            mean.iter_mut().zip(&f[i * ld..i * ld + d]).for_each(|(m, &v)| *m += v as f64);
        }
        let mean: Vec<f32> = mean.iter().map(|m| (m / n as f64) as f32).collect();
        let mut xc = vec![0f32; n * d];
        let mut sq = vec![0f32; n];
        for i in 0..n {
            let row = &mut xc[i * d..(i + 1) * d];
            row.iter_mut().zip(&f[i * ld..i * ld + d]).zip(&mean).for_each(|((o, &v), &m)| *o = v - m);
            sq[i] = row.iter().map(|v| v * v).sum();
        }
        let mut gram = vec![0f32; n * n];
        gemm(cpu, MatMut::new(&mut gram, n, n, n as isize), Mat::rows(&xc, n, d), Mat::new(&xc, d, n, 1, d as isize), false);
        let (gram, sq, xc) = (&gram, &sq, &xc);
        out_c.par_chunks_mut(k * ROWS_PER_TASK).enumerate().for_each(|(blk, rows)| {
            let mut row_dist = vec![0f32; n];
            for (r, row) in rows.chunks_mut(k).enumerate() {
                let i = blk * ROWS_PER_TASK + r;
                row_dist.iter_mut().zip(&gram[i * n..(i + 1) * n]).zip(sq.iter()).for_each(|((o, &g), &sj)| *o = sq[i] + sj - 2.0 * g);
                let mut idx = [0u32; 64 + RERANK];
                select_k(cpu, &row_dist, i, &mut idx[..kc]);
                let a = &xc[i * d..(i + 1) * d];
                let mut exact = [(0f64, 0u32); 64 + RERANK];
                let exact = &mut exact[..kc];
                for (e, &j) in exact.iter_mut().zip(&idx[..kc]) {
                    *e = (exact_sq_dist(a, &xc[j as usize * d..(j as usize + 1) * d]), j);
                }
                exact.sort_unstable_by(|p, q| p.0.total_cmp(&q.0).then(p.1.cmp(&q.1)));
                row.iter_mut().zip(exact.iter()).for_each(|(o, e)| *o = e.1);
            }
        });
    });
}

/// `Σ (a − b)²` in f64, over eight independent partial sums so that it vectorises (a
/// single running sum would pin the loop to one scalar addition per element).
fn exact_sq_dist(a: &[f32], b: &[f32]) -> f64 {
    const LANES: usize = 8;
    let mut acc = [0f64; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (pa, pb) in ca.zip(cb) {
        for t in 0..LANES {
            let d = (pa[t] - pb[t]) as f64;
            acc[t] += d * d;
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(&p, &q)| ((p - q) as f64).powi(2)).sum();
    acc.iter().sum::<f64>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn excludes_self_and_orders_by_distance() {
        // Points on a line at 0, 1, 3, 6, 10: neighbours of 3 are 1 (d=2), 6 (3), 0 (3 → tie, lower index 0 first).
        let xs = [0.0f32, 1.0, 3.0, 6.0, 10.0];
        let pts: Vec<f32> = xs.iter().flat_map(|&x| [x, 0.0, 0.0]).collect();
        for cpu in CpuMode::supported() {
            let mut out = vec![0u32; 5 * 3];
            knn_points(cpu, &pts, 1, 5, 3, &mut out);
            assert_eq!(&out[6..9], &[1, 0, 3]);
            for i in 0..5 {
                assert!(!out[i * 3..i * 3 + 3].contains(&(i as u32)));
            }
            let mut feat_out = vec![0u32; 5 * 3];
            knn_features(cpu, &pts, 3, 3, 1, 5, 3, &mut feat_out);
            assert_eq!(out, feat_out, "{cpu}");
        }
    }

    #[test]
    fn duplicates_and_nan_keep_valid_indices() {
        let pts = vec![1.0f32, 2.0, 3.0, 1.0, 2.0, 3.0, f32::NAN, 0.0, 0.0, 5.0, 5.0, 5.0];
        for cpu in CpuMode::supported() {
            let mut out = vec![0u32; 4 * 2];
            knn_points(cpu, &pts, 1, 4, 2, &mut out);
            assert_eq!(out[0], 1);
            assert_eq!(out[2], 0);
            assert!(out.iter().all(|&j| j < 4));
        }
    }

    #[test]
    fn selection_matches_a_full_sort() {
        let mut state = 12345u64;
        let mut next = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 33) as u32
        };
        for case in 0..200 {
            let len = 12 + (next() % 600) as usize;
            // Both sides of the fixed-width path (k ≤ 16, k = 10 and 14 in the presets) and beyond.
            let k = 1 + (next() as usize % 20.min(len - 1));
            // Few distinct values, so ties are common; some NaNs.
            let dist: Vec<f32> = (0..len)
                .map(|_| match next() % 50 {
                    0 => f32::NAN,
                    v => (v % 17) as f32 * 0.5,
                })
                .collect();
            let skip = next() as usize % len;
            let mut want: Vec<(f32, u32)> = (0..len)
                .filter(|&j| j != skip)
                .map(|j| (if dist[j].is_nan() { f32::INFINITY } else { dist[j] }, j as u32))
                .collect();
            want.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let want: Vec<u32> = want[..k].iter().map(|p| p.1).collect();
            for cpu in CpuMode::supported() {
                let mut got = vec![0u32; k];
                select_k(cpu, &dist, skip, &mut got);
                assert_eq!(got, want, "case {case} ({cpu}): len {len}, k {k}, skip {skip}");
            }
        }
    }
}

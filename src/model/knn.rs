//! k-nearest-neighbour selection inside one cloud, the point itself excluded.
//!
//! The release takes the `k + 1` smallest squared distances and drops the first, which is
//! the point itself unless rounding puts a coincident point ahead of it; excluding the
//! point by index gives the same set in every case but that one (where the coincident
//! point's features equal the point's own). Both the differentiable and the fast path use
//! these functions, so they always agree on neighbours given equal inputs.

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

/// For every point of one cloud (`x`: n × 3, row-major), the indices of its `k` nearest
/// other points by squared Euclidean distance, into `out` (n × k).
pub fn knn_points_cloud(x: &[f32], k: usize, out: &mut [u32]) {
    let n = x.len() / 3;
    debug_assert!(k < n && out.len() == n * k);
    // Coordinates split by axis so that a row's distances vectorise.
    let axis = |a: usize| -> Vec<f32> { (0..n).map(|j| x[3 * j + a]).collect() };
    let (xs, ys, zs) = (axis(0), axis(1), axis(2));
    out.par_chunks_mut(k * 16).enumerate().for_each(|(blk, rows)| {
        let mut row_dist = vec![0f32; n];
        for (r, row) in rows.chunks_mut(k).enumerate() {
            let i = blk * 16 + r;
            let (xi, yi, zi) = (xs[i], ys[i], zs[i]);
            for (((d, &px), &py), &pz) in row_dist.iter_mut().zip(&xs).zip(&ys).zip(&zs) {
                let (dx, dy, dz) = (px - xi, py - yi, pz - zi);
                *d = dx * dx + dy * dy + dz * dz;
            }
            select_k(&row_dist, i, row);
        }
    });
}

/// The `out.len()` smallest entries of `dist` other than `dist[skip]`, ascending, ties to
/// the lower index.
fn select_k(dist: &[f32], skip: usize, out: &mut [u32]) {
    let k = out.len();
    let mut best = [0f32; 64 + RERANK];
    let mut top = TopK::new(&mut best[..k], out);
    for (j, &d) in dist.iter().enumerate() {
        if j != skip {
            top.push(d, j as u32);
        }
    }
}

/// Like [`knn_points_cloud`] for `clouds` consecutive clouds of `n` points each; the
/// indices are local to each cloud.
pub fn knn_points(x: &[f32], clouds: usize, n: usize, k: usize, out: &mut [u32]) {
    for c in 0..clouds {
        knn_points_cloud(&x[c * n * 3..(c + 1) * n * 3], k, &mut out[c * n * k..(c + 1) * n * k]);
    }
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
pub fn knn_features(x: &[f32], ld: usize, d: usize, clouds: usize, n: usize, k: usize, out: &mut [u32]) {
    let kc = (k + RERANK).min(n - 1);
    let mut gram = vec![0f32; n * n];
    let mut xc = vec![0f32; n * d];
    let mut sq = vec![0f32; n];
    for c in 0..clouds {
        let f = &x[c * n * ld..];
        let mut mean = vec![0f64; d];
        for i in 0..n {
            mean.iter_mut().zip(&f[i * ld..i * ld + d]).for_each(|(m, &v)| *m += v as f64);
        }
        let mean: Vec<f32> = mean.iter().map(|m| (m / n as f64) as f32).collect();
        for i in 0..n {
            let row = &mut xc[i * d..(i + 1) * d];
            row.iter_mut().zip(&f[i * ld..i * ld + d]).zip(&mean).for_each(|((o, &v), &m)| *o = v - m);
            sq[i] = row.iter().map(|v| v * v).sum();
        }
        gemm(MatMut::new(&mut gram, n, n, n as isize), Mat::rows(&xc, n, d), Mat::new(&xc, d, n, 1, d as isize), false);
        let (gram, sq, xc) = (&gram, &sq, &xc);
        out[c * n * k..(c + 1) * n * k].par_chunks_mut(k).enumerate().for_each(|(i, row)| {
            let mut idx = [0u32; 64 + RERANK];
            let row_dist: Vec<f32> = gram[i * n..(i + 1) * n].iter().zip(sq.iter()).map(|(&g, &sj)| sq[i] + sj - 2.0 * g).collect();
            select_k(&row_dist, i, &mut idx[..kc]);
            let a = &xc[i * d..(i + 1) * d];
            let mut exact = [(0f64, 0u32); 64 + RERANK];
            let exact = &mut exact[..kc];
            for (e, &j) in exact.iter_mut().zip(&idx[..kc]) {
                let b = &xc[j as usize * d..(j as usize + 1) * d];
                *e = (a.iter().zip(b).map(|(&p, &q)| ((p - q) as f64).powi(2)).sum(), j);
            }
            exact.sort_unstable_by(|p, q| p.0.total_cmp(&q.0).then(p.1.cmp(&q.1)));
            row.iter_mut().zip(exact.iter()).for_each(|(o, e)| *o = e.1);
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn excludes_self_and_orders_by_distance() {
        // Points on a line at 0, 1, 3, 6, 10: neighbours of 3 are 1 (d=2), 6 (3), 0 (3 → tie, lower index 0 first).
        let xs = [0.0f32, 1.0, 3.0, 6.0, 10.0];
        let pts: Vec<f32> = xs.iter().flat_map(|&x| [x, 0.0, 0.0]).collect();
        let mut out = vec![0u32; 5 * 3];
        knn_points(&pts, 1, 5, 3, &mut out);
        assert_eq!(&out[6..9], &[1, 0, 3]);
        for i in 0..5 {
            assert!(!out[i * 3..i * 3 + 3].contains(&(i as u32)));
        }
        let mut feat_out = vec![0u32; 5 * 3];
        knn_features(&pts, 3, 3, 1, 5, 3, &mut feat_out);
        assert_eq!(out, feat_out);
    }

    #[test]
    fn duplicates_and_nan_keep_valid_indices() {
        let pts = vec![1.0f32, 2.0, 3.0, 1.0, 2.0, 3.0, f32::NAN, 0.0, 0.0, 5.0, 5.0, 5.0];
        let mut out = vec![0u32; 4 * 2];
        knn_points(&pts, 1, 4, 2, &mut out);
        assert_eq!(out[0], 1);
        assert_eq!(out[2], 0);
        assert!(out.iter().all(|&j| j < 4));
    }
}

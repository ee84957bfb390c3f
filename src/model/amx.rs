//! bf16 matrix products on AMX tiles (Intel Sapphire Rapids and later), for
//! [`crate::model::CpuMode::Amx`].
//!
//! A product `C = A·B` (f32 in, f32 out) is computed with both inputs rounded to bf16 and
//! f32 accumulation (`tdpbf16ps`): 16×16 output tiles, 32 products deep per instruction.
//! Both inputs are repacked tile by tile (A per call, a layer's B once): every 16×32 bf16
//! tile is 1 KiB of contiguous memory, so a tile load reads 16 consecutive cache lines.
//! Loading tiles straight from row-major matrices instead strides by the row length,
//! and at rows of 4 KiB (1024 columns) all 16 lines of a tile fall into one L1 set.
//! Packing costs O(M·K + K·N) against the product's O(M·N·K). Rust has no stable AMX
//! intrinsics, so the few tile instructions are inline assembly; the compiler never
//! allocates tile registers itself, so they are free between the assembly blocks of one
//! task on one thread.
//!
//! Linux grants a process the tile state only on request
//! (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`); [`available`] asks once and
//! reports whether the CPU has AMX-BF16 and the kernel allowed it.

use rayon::prelude::*;
use std::sync::OnceLock;

/// Rows (of A and C) and columns (of B and C) per tile.
const TILE: usize = 16;
/// bf16 products per tile step: a tile row of 64 bytes.
const DEPTH: usize = 32;
/// u16 elements in one packed tile: 16 rows of 64 bytes, stored contiguously.
const TILE_LEN: usize = TILE * DEPTH;
/// Output block per kernel call: 2×2 tiles.
const BLOCK: usize = 2 * TILE;

/// Products with fewer rows than this run in f32: a row block would be mostly padding.
pub const MIN_ROWS: usize = BLOCK;

/// Whether this CPU and OS run AMX-BF16 tile instructions in this process.
pub fn available() -> bool {
    static OK: OnceLock<bool> = OnceLock::new();
    *OK.get_or_init(detect)
}

#[cfg(target_arch = "x86_64")]
fn detect() -> bool {
    // CPUID.(EAX=7,ECX=0):EDX bit 22 = AMX-BF16, bit 24 = AMX-TILE.
    let leaf = std::arch::x86_64::__cpuid_count(7, 0);
    let has = leaf.edx & (1 << 22) != 0 && leaf.edx & (1 << 24) != 0 && std::is_x86_feature_detected!("avx512f");
    has && request_tile_permission()
}

#[cfg(not(target_arch = "x86_64"))]
fn detect() -> bool {
    false
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn request_tile_permission() -> bool {
    const SYS_ARCH_PRCTL: i64 = 158;
    const ARCH_REQ_XCOMP_PERM: i64 = 0x1023;
    const XFEATURE_XTILEDATA: i64 = 18;
    let ret: i64;
    // SAFETY: arch_prctl only changes this process's permitted xsave features.
    unsafe {
        std::arch::asm!(
            "syscall",
            inlateout("rax") SYS_ARCH_PRCTL => ret,
            in("rdi") ARCH_REQ_XCOMP_PERM,
            in("rsi") XFEATURE_XTILEDATA,
            lateout("rcx") _,
            lateout("r11") _,
            options(nostack),
        );
    }
    ret == 0
}

#[cfg(all(target_arch = "x86_64", not(target_os = "linux")))]
fn request_tile_permission() -> bool {
    false
}

/// f32 → bf16, rounding to nearest even (inputs are finite).
fn bf16(x: f32) -> u16 {
    let b = x.to_bits();
    ((b + 0x7fff + ((b >> 16) & 1)) >> 16) as u16
}

/// Rounds a contiguous run to bf16: `out[i] = bf16(x[i])`.
fn bf16_run(x: &[f32], out: &mut [u16]) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F (checked above).
        return unsafe { bf16_run_avx512(x, out) };
    }
    out.iter_mut().zip(x).for_each(|(o, &v)| *o = bf16(v));
}

/// [`bf16_run`] compiled for AVX-512, so the loop runs 16 lanes wide.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn bf16_run_avx512(x: &[f32], out: &mut [u16]) {
    out.iter_mut().zip(x).for_each(|(o, &v)| *o = bf16(v));
}

fn round_up(x: usize, to: usize) -> usize {
    x.div_ceil(to) * to
}

/// A strided f32 matrix: element (i, j) at `data[i·rs + j·cs]`.
#[derive(Clone, Copy)]
pub struct Strided<'a> {
    /// The elements.
    pub data: &'a [f32],
    /// Row stride.
    pub rs: usize,
    /// Column stride.
    pub cs: usize,
}

/// A right-hand matrix (k × n) rounded to bf16, in the tiles the instruction reads: tile
/// (column tile t, depth step s) is 16 pair-rows, pair-row r holding (b[2r][j],
/// b[2r+1][j]) for the tile's 16 columns j; zero-padded to whole 2-tile column blocks.
/// Packing a layer's weights once saves repacking them on every call.
pub struct PackedB {
    k: usize,
    n: usize,
    /// Column tiles (even).
    col_tiles: usize,
    /// Depth steps of 32.
    steps: usize,
    data: Vec<u16>,
}

impl PackedB {
    /// Packs `b` (k × n), on every thread when `parallel`.
    ///
    /// # Panics
    /// If the view is smaller than its shape.
    pub fn new(b: Strided<'_>, k: usize, n: usize, parallel: bool) -> PackedB {
        assert!(fits(b, k, n), "gemm view exceeds its buffer");
        let col_tiles = round_up(n.max(1), BLOCK) / TILE;
        let steps = k.max(1).div_ceil(DEPTH);
        let mut data = vec![0u16; col_tiles * steps * TILE_LEN];
        let pack = |(t, tiles): (usize, &mut [u16])| {
            let cols = n.saturating_sub(t * TILE).min(TILE);
            for (s, tile) in tiles.chunks_mut(TILE_LEN).enumerate() {
                for (r, pair_row) in tile.chunks_mut(DEPTH).enumerate() {
                    for p in 0..2 {
                        let kk = s * DEPTH + 2 * r + p;
                        if kk >= k {
                            break;
                        }
                        for j in 0..cols {
                            pair_row[2 * j + p] = bf16(b.data[kk * b.rs + (t * TILE + j) * b.cs]);
                        }
                    }
                }
            }
        };
        if parallel {
            data.par_chunks_mut(steps * TILE_LEN).enumerate().for_each(pack);
        } else {
            data.chunks_mut(steps * TILE_LEN).enumerate().for_each(pack);
        }
        PackedB { k, n, col_tiles, steps, data }
    }
}

fn fits(v: Strided<'_>, rows: usize, cols: usize) -> bool {
    rows == 0 || cols == 0 || (rows - 1) * v.rs + (cols - 1) * v.cs < v.data.len()
}

/// `dst (m×n, row stride dst_rs) = a (m×k) · b (k×n)`, or `+=` with `accumulate`.
///
/// # Panics
/// If [`available`] is false, or a view is smaller than its shape.
pub fn gemm(m: usize, n: usize, k: usize, a: Strided<'_>, b: Strided<'_>, dst: &mut [f32], dst_rs: usize, accumulate: bool, parallel: bool) {
    gemm_packed(m, a, &PackedB::new(b, k, n, parallel), dst, dst_rs, accumulate, parallel)
}

/// `a` (m × k) in tiles: tile (row tile i, depth step s) holds rows 16i.. and depths
/// 32s.., row-major; zero-padded to whole 2-tile row blocks.
fn pack_a(a: Strided<'_>, m: usize, k: usize, steps: usize, parallel: bool) -> Vec<u16> {
    let row_tiles = round_up(m, BLOCK) / TILE;
    let mut ap = vec![0u16; row_tiles * steps * TILE_LEN];
    let pack = |(t, tiles): (usize, &mut [u16])| {
        for i in 0..TILE.min(m.saturating_sub(t * TILE)) {
            let r = t * TILE + i;
            for (s, tile) in tiles.chunks_mut(TILE_LEN).enumerate() {
                let (p0, p1) = (s * DEPTH, ((s + 1) * DEPTH).min(k));
                let out = &mut tile[i * DEPTH..i * DEPTH + p1 - p0];
                if a.cs == 1 {
                    bf16_run(&a.data[r * a.rs + p0..r * a.rs + p1], out);
                } else {
                    out.iter_mut().enumerate().for_each(|(p, v)| *v = bf16(a.data[r * a.rs + (p0 + p) * a.cs]));
                }
            }
        }
    };
    if parallel {
        ap.par_chunks_mut(steps * TILE_LEN).enumerate().for_each(pack);
    } else {
        ap.chunks_mut(steps * TILE_LEN).enumerate().for_each(pack);
    }
    ap
}

/// `dst (m×n) = a (m×k) · b`, or `+=` with `accumulate`, `b` packed beforehand.
///
/// # Panics
/// If [`available`] is false, or a view is smaller than its shape.
pub fn gemm_packed(m: usize, a: Strided<'_>, b: &PackedB, dst: &mut [f32], dst_rs: usize, accumulate: bool, parallel: bool) {
    assert!(available(), "AMX-BF16 is not available");
    let (n, k, steps) = (b.n, b.k, b.steps);
    if m == 0 || n == 0 {
        return;
    }
    assert!(fits(a, m, k), "gemm view exceeds its buffer");
    assert!((m - 1) * dst_rs + n <= dst.len() && dst_rs >= n, "gemm destination exceeds its buffer");
    let ap = pack_a(a, m, k, steps, parallel);
    let block_tiles = 2 * steps * TILE_LEN;
    let run = |(bi, rows): (usize, &mut [f32])| {
        let a_block = &ap[bi * block_tiles..(bi + 1) * block_tiles];
        let row_count = m.saturating_sub(bi * BLOCK).min(BLOCK);
        let mut spill = [0f32; BLOCK * BLOCK];
        // SAFETY (all tile calls): available() checked; the configuration stays loaded on
        // this thread until `release`, as no other code here touches tiles.
        unsafe { configure() };
        for bj in 0..b.col_tiles / 2 {
            let b_block = &b.data[bj * block_tiles..(bj + 1) * block_tiles];
            let c0 = bj * BLOCK;
            let cols = n.saturating_sub(c0).min(BLOCK);
            if row_count == BLOCK && cols == BLOCK && rows.len() >= (BLOCK - 1) * dst_rs + c0 + BLOCK {
                // A whole block: the tiles load from and store to `dst` directly.
                unsafe { block(a_block, b_block, steps, rows[c0..].as_mut_ptr(), dst_rs, accumulate) };
            } else {
                if accumulate {
                    for i in 0..row_count {
                        spill[i * BLOCK..i * BLOCK + cols].copy_from_slice(&rows[i * dst_rs + c0..i * dst_rs + c0 + cols]);
                    }
                }
                unsafe { block(a_block, b_block, steps, spill.as_mut_ptr(), BLOCK, accumulate) };
                for i in 0..row_count {
                    rows[i * dst_rs + c0..i * dst_rs + c0 + cols].copy_from_slice(&spill[i * BLOCK..i * BLOCK + cols]);
                }
            }
        }
        unsafe { release() };
    };
    // Row blocks of the destination, one per task: BLOCK rows (the last may be short).
    let chunks: Vec<(usize, &mut [f32])> = split_rows(dst, dst_rs, m, BLOCK).into_iter().enumerate().collect();
    if parallel {
        chunks.into_par_iter().for_each(run);
    } else {
        chunks.into_iter().for_each(run);
    }
}

/// `dst`'s rows in blocks of `rows` (each slice starts at its block's first row).
fn split_rows(dst: &mut [f32], rs: usize, m: usize, rows: usize) -> Vec<&mut [f32]> {
    let mut out = Vec::with_capacity(m.div_ceil(rows));
    let mut rest = dst;
    let mut left = m;
    while left > 0 {
        let take = left.min(rows);
        let len = if left > take { take * rs } else { rest.len() };
        let cur = std::mem::take(&mut rest);
        let cut = len.min(cur.len());
        let (head, tail) = cur.split_at_mut(cut);
        out.push(head);
        rest = tail;
        left -= take;
    }
    out
}

/// The tile configuration: palette 1; tmm0–3 C (16 rows × 16 f32), tmm4–5 A (16 rows ×
/// 32 bf16), tmm6–7 B (16 pair-rows × 16 columns × 2 bf16): every row 64 bytes.
#[repr(C, align(64))]
struct TileConfig([u8; 64]);

fn config() -> TileConfig {
    let mut c = [0u8; 64];
    c[0] = 1;
    for t in 0..8 {
        c[16 + 2 * t..18 + 2 * t].copy_from_slice(&64u16.to_le_bytes());
        c[48 + t] = 16;
    }
    TileConfig(c)
}

/// Loads the tile configuration on this thread.
#[cfg(target_arch = "x86_64")]
unsafe fn configure() {
    let cfg = config();
    // SAFETY: the caller checked `available()`; the configuration is a valid palette 1.
    unsafe { std::arch::asm!("ldtilecfg [{cfg}]", cfg = in(reg) cfg.0.as_ptr(), options(nostack)) };
}

/// Releases this thread's tile state.
#[cfg(target_arch = "x86_64")]
unsafe fn release() {
    // SAFETY: the caller checked `available()`.
    unsafe { std::arch::asm!("tilerelease", options(nostack)) };
}

/// One 32×32 output block over `steps` × 32 of depth, with the tiles configured: `a` is
/// the block's two packed row tiles, `b` its two packed column tiles, `c` the block's
/// first element in a matrix of row stride `ldc` (f32), loaded first with `accumulate`.
#[cfg(target_arch = "x86_64")]
unsafe fn block(a: &[u16], b: &[u16], steps: usize, c: *mut f32, ldc: usize, accumulate: bool) {
    use std::arch::asm;
    debug_assert!(a.len() >= 2 * steps * TILE_LEN && b.len() >= 2 * steps * TILE_LEN);
    let ldc = ldc * 4;
    let (c0, c1) = (c as *mut u8, unsafe { (c as *mut u8).add(64) });
    let (c2, c3) = unsafe { (c0.add(16 * ldc), c0.add(16 * ldc + 64)) };
    // SAFETY (all blocks): every tile load reads one packed 1 KiB tile inside `a` or `b`,
    // and every C load or store 16 rows of 64 bytes inside the caller's block.
    if accumulate {
        unsafe { asm!(
            "tileloadd tmm0, [{c0} + {ldc}*1]",
            "tileloadd tmm1, [{c1} + {ldc}*1]",
            "tileloadd tmm2, [{c2} + {ldc}*1]",
            "tileloadd tmm3, [{c3} + {ldc}*1]",
            c0 = in(reg) c0, c1 = in(reg) c1, c2 = in(reg) c2, c3 = in(reg) c3, ldc = in(reg) ldc,
            options(nostack, readonly),
        ) };
    } else {
        unsafe { asm!("tilezero tmm0", "tilezero tmm1", "tilezero tmm2", "tilezero tmm3", options(nostack, nomem)) };
    }
    let stride = 64usize;
    let (a0, b0) = (a.as_ptr() as *const u8, b.as_ptr() as *const u8);
    let (a1, b1) = unsafe { (a0.add(steps * TILE_LEN * 2), b0.add(steps * TILE_LEN * 2)) };
    for s in 0..steps {
        let off = s * TILE_LEN * 2;
        unsafe { asm!(
            "tileloadd tmm4, [{a0} + {st}*1]",
            "tileloadd tmm6, [{b0} + {st}*1]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tileloadd tmm7, [{b1} + {st}*1]",
            "tdpbf16ps tmm1, tmm4, tmm7",
            "tileloadd tmm5, [{a1} + {st}*1]",
            "tdpbf16ps tmm2, tmm5, tmm6",
            "tdpbf16ps tmm3, tmm5, tmm7",
            a0 = in(reg) a0.add(off),
            a1 = in(reg) a1.add(off),
            b0 = in(reg) b0.add(off),
            b1 = in(reg) b1.add(off),
            st = in(reg) stride,
            options(nostack, readonly),
        ) };
    }
    unsafe { asm!(
        "tilestored [{c0} + {ldc}*1], tmm0",
        "tilestored [{c1} + {ldc}*1], tmm1",
        "tilestored [{c2} + {ldc}*1], tmm2",
        "tilestored [{c3} + {ldc}*1], tmm3",
        c0 = in(reg) c0, c1 = in(reg) c1, c2 = in(reg) c2, c3 = in(reg) c3, ldc = in(reg) ldc,
        options(nostack),
    ) };
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn configure() {
    unreachable!("AMX is x86-64 only")
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn release() {
    unreachable!("AMX is x86-64 only")
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn block(_: &[u16], _: &[u16], _: usize, _: *mut f32, _: usize, _: bool) {
    unreachable!("AMX is x86-64 only")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference(m: usize, n: usize, k: usize, a: &[f32], b: &[f32]) -> Vec<f64> {
        let mut c = vec![0f64; m * n];
        for i in 0..m {
            for p in 0..k {
                for j in 0..n {
                    c[i * n + j] += a[i * k + p] as f64 * b[p * n + j] as f64;
                }
            }
        }
        c
    }

    #[test]
    fn bf16_rounds_to_nearest_even() {
        assert_eq!(bf16(1.0), 0x3f80);
        assert_eq!(bf16(-2.5), 0xc020);
        // 1 + 2^-8 is halfway between two bf16 values: ties go to the even one (1.0).
        assert_eq!(bf16(1.0 + 1.0 / 256.0), 0x3f80);
        assert_eq!(bf16(1.0 + 3.0 / 256.0), 0x3f82);
    }

    #[test]
    fn products_match_f64_within_bf16_rounding_for_odd_shapes() {
        if !available() {
            eprintln!("no AMX-BF16 here: skipped");
            return;
        }
        for &(m, n, k, transposed) in &[(1, 1, 1, false), (33, 17, 45, false), (64, 96, 128, true), (100, 70, 31, true), (96, 64, 64, false)] {
            let a: Vec<f32> = (0..m * k).map(|i| ((i * 37 % 101) as f32 - 50.0) / 25.0).collect();
            let b: Vec<f32> = (0..k * n).map(|i| ((i * 53 % 89) as f32 - 44.0) / 22.0).collect();
            let want = reference(m, n, k, &a, &b);
            // b given row-major or as the transpose of an n×k matrix.
            let bt: Vec<f32> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
            let bv = if transposed { Strided { data: &bt, rs: 1, cs: k } } else { Strided { data: &b, rs: n, cs: 1 } };
            // Accumulating onto ones and overwriting them; whole 32×32 blocks load and
            // store the destination directly, partial ones go through a spill block.
            for accumulate in [true, false] {
                let mut got = vec![1f32; m * (n + 3)];
                gemm(m, n, k, Strided { data: &a, rs: k, cs: 1 }, bv, &mut got, n + 3, accumulate, m > 40);
                let scale = (k as f64).sqrt() * 4.0;
                let offset = if accumulate { 1.0 } else { 0.0 };
                for i in 0..m {
                    for j in 0..n {
                        let (g, w) = (got[i * (n + 3) + j] as f64 - offset, want[i * n + j]);
                        // bf16 keeps 8 significant bits: each product errs by ≤ 2^-8 relative.
                        assert!((g - w).abs() <= 1e-2 * scale, "{m}x{n}x{k} ({i},{j}): {g} vs {w}");
                    }
                    assert!(got[i * (n + 3) + n..(i + 1) * (n + 3)].iter().all(|&x| x == 1.0), "padding columns untouched");
                }
            }
        }
    }
}

//! bf16 matrix products on AMX tiles (Intel Sapphire Rapids and later), for
//! [`crate::model::CpuMode::Amx`].
//!
//! A product `C = A·B` (f32 in, f32 out) is computed with both inputs rounded to bf16 and
//! f32 accumulation (`tdpbf16ps`): 16×16 output tiles, 32 products deep per instruction.
//! The inputs are repacked per call (A row-major, B in the pairs layout the instruction
//! reads), padded with zeros to whole tiles; that costs O(M·K + K·N) against the
//! product's O(M·N·K). Rust has no stable AMX intrinsics, so the few tile instructions
//! are inline assembly; the compiler never allocates tile registers itself, so they are
//! free between the assembly blocks of one kernel call on one thread.
//!
//! Linux grants a process the tile state only on request
//! (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`); [`available`] asks once and
//! reports whether the CPU has AMX-BF16 and the kernel allowed it.

use rayon::prelude::*;
use std::sync::OnceLock;

/// Output block per kernel call: 2×2 tiles of 16×16.
const BLOCK: usize = 32;
/// bf16 products per tile step (a 16-row tile of 64-byte rows).
const DEPTH: usize = 32;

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

/// A right-hand matrix (k × n) rounded to bf16 and laid out as the tile instruction
/// reads it: pair-row r holds (b[2r][j], b[2r+1][j]) for every column j, zero-padded to
/// whole tiles. Packing a layer's weights once saves repacking them on every call.
pub struct PackedB {
    k: usize,
    n: usize,
    np: usize,
    kp: usize,
    data: Vec<u16>,
}

impl PackedB {
    /// Packs `b` (k × n).
    ///
    /// # Panics
    /// If the view is smaller than its shape.
    pub fn new(b: Strided<'_>, k: usize, n: usize) -> PackedB {
        assert!(fits(b, k, n), "gemm view exceeds its buffer");
        let (np, kp) = (round_up(n.max(1), BLOCK), round_up(k.max(1), DEPTH));
        let mut data = vec![0u16; kp * np];
        data.par_chunks_mut(2 * np).enumerate().for_each(|(r, row)| {
            for p in 0..2 {
                let kk = 2 * r + p;
                if kk >= k {
                    break;
                }
                for j in 0..n {
                    row[2 * j + p] = bf16(b.data[kk * b.rs + j * b.cs]);
                }
            }
        });
        PackedB { k, n, np, kp, data }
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
    gemm_packed(m, a, &PackedB::new(b, k, n), dst, dst_rs, accumulate, parallel)
}

/// `dst (m×n) = a (m×k) · b`, or `+=` with `accumulate`, `b` packed beforehand.
///
/// # Panics
/// If [`available`] is false, or a view is smaller than its shape.
pub fn gemm_packed(m: usize, a: Strided<'_>, b: &PackedB, dst: &mut [f32], dst_rs: usize, accumulate: bool, parallel: bool) {
    assert!(available(), "AMX-BF16 is not available");
    let (n, k, np, kp) = (b.n, b.k, b.np, b.kp);
    if m == 0 || n == 0 {
        return;
    }
    assert!(fits(a, m, k), "gemm view exceeds its buffer");
    assert!((m - 1) * dst_rs + n <= dst.len() && dst_rs >= n, "gemm destination exceeds its buffer");
    let mp = round_up(m, BLOCK);
    let mut ap = vec![0u16; mp * kp];
    let pack_row = |(i, row): (usize, &mut [u16])| {
        if a.cs == 1 {
            // Contiguous rows (every layer's activations): a loop the compiler vectorises.
            row[..k].iter_mut().zip(&a.data[i * a.rs..i * a.rs + k]).for_each(|(v, &x)| *v = bf16(x));
        } else {
            for (p, v) in row[..k].iter_mut().enumerate() {
                *v = bf16(a.data[i * a.rs + p * a.cs]);
            }
        }
    };
    if parallel {
        ap.par_chunks_mut(kp).take(m).enumerate().for_each(pack_row);
    } else {
        ap.chunks_mut(kp).take(m).enumerate().for_each(pack_row);
    }
    let bp = &b.data;
    let blocks_n = np / BLOCK;
    let run = |(bi, rows): (usize, &mut [f32])| {
        let mut tile = [0f32; BLOCK * BLOCK];
        for bj in 0..blocks_n {
            // SAFETY: available() checked; the packed buffers hold whole padded tiles.
            unsafe { block(&ap[bi * BLOCK * kp..], kp, &bp[bj * BLOCK * 2..], np, kp / DEPTH, &mut tile) };
            let (r0, c0) = (bi * BLOCK, bj * BLOCK);
            for (ti, t) in tile.chunks(BLOCK).enumerate().take(m.saturating_sub(r0).min(BLOCK)) {
                let cols = n.saturating_sub(c0).min(BLOCK);
                let out = &mut rows[ti * dst_rs + c0..ti * dst_rs + c0 + cols];
                if accumulate {
                    out.iter_mut().zip(t).for_each(|(o, x)| *o += x);
                } else {
                    out.copy_from_slice(&t[..cols]);
                }
            }
        }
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

/// One 32×32 output block over `steps` × 32 of depth: `a` is its 32 rows of packed A (row
/// length `kp`), `b` its 32 columns of packed B (pair-row length `2·np`).
#[cfg(target_arch = "x86_64")]
unsafe fn block(a: &[u16], kp: usize, b: &[u16], np: usize, steps: usize, out: &mut [f32; BLOCK * BLOCK]) {
    use std::arch::asm;
    let cfg = config();
    let lda = kp * 2;
    let ldb = np * 4;
    let ldc = BLOCK * 4;
    let (a, b, c) = (a.as_ptr() as *const u8, b.as_ptr() as *const u8, out.as_mut_ptr() as *mut u8);
    // SAFETY (all blocks): the caller checked `available()`; every tile load reads 16
    // rows of 64 bytes inside the packed buffers, every store writes inside `out`.
    unsafe { asm!(
        "ldtilecfg [{cfg}]",
        "tilezero tmm0",
        "tilezero tmm1",
        "tilezero tmm2",
        "tilezero tmm3",
        cfg = in(reg) cfg.0.as_ptr(),
        options(nostack),
    ) };
    for s in 0..steps {
        let a0 = unsafe { a.add(s * DEPTH * 2) };
        let a1 = unsafe { a0.add(16 * lda) };
        let b0 = unsafe { b.add(s * (DEPTH / 2) * ldb) };
        let b1 = unsafe { b0.add(64) };
        unsafe { asm!(
            "tileloadd tmm4, [{a0} + {lda}*1]",
            "tileloadd tmm5, [{a1} + {lda}*1]",
            "tileloadd tmm6, [{b0} + {ldb}*1]",
            "tileloadd tmm7, [{b1} + {ldb}*1]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tdpbf16ps tmm1, tmm4, tmm7",
            "tdpbf16ps tmm2, tmm5, tmm6",
            "tdpbf16ps tmm3, tmm5, tmm7",
            a0 = in(reg) a0,
            a1 = in(reg) a1,
            b0 = in(reg) b0,
            b1 = in(reg) b1,
            lda = in(reg) lda,
            ldb = in(reg) ldb,
            options(nostack, readonly),
        ) };
    }
    unsafe { asm!(
        "tilestored [{c0} + {ldc}*1], tmm0",
        "tilestored [{c1} + {ldc}*1], tmm1",
        "tilestored [{c2} + {ldc}*1], tmm2",
        "tilestored [{c3} + {ldc}*1], tmm3",
        "tilerelease",
        c0 = in(reg) c,
        c1 = in(reg) c.add(64),
        c2 = in(reg) c.add(16 * ldc),
        c3 = in(reg) c.add(16 * ldc + 64),
        ldc = in(reg) ldc,
        options(nostack),
    ) };
}

#[cfg(not(target_arch = "x86_64"))]
unsafe fn block(_: &[u16], _: usize, _: &[u16], _: usize, _: usize, _: &mut [f32; BLOCK * BLOCK]) {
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
        for &(m, n, k, transposed) in &[(1, 1, 1, false), (33, 17, 45, false), (64, 96, 128, true), (100, 70, 31, true)] {
            let a: Vec<f32> = (0..m * k).map(|i| ((i * 37 % 101) as f32 - 50.0) / 25.0).collect();
            let b: Vec<f32> = (0..k * n).map(|i| ((i * 53 % 89) as f32 - 44.0) / 22.0).collect();
            let want = reference(m, n, k, &a, &b);
            // b given row-major or as the transpose of an n×k matrix.
            let bt: Vec<f32> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
            let bv = if transposed { Strided { data: &bt, rs: 1, cs: k } } else { Strided { data: &b, rs: n, cs: 1 } };
            let mut got = vec![1f32; m * (n + 3)];
            gemm(m, n, k, Strided { data: &a, rs: k, cs: 1 }, bv, &mut got, n + 3, true, m > 40);
            let scale = (k as f64).sqrt() * 4.0;
            for i in 0..m {
                for j in 0..n {
                    let (g, w) = (got[i * (n + 3) + j] as f64 - 1.0, want[i * n + j]);
                    // bf16 keeps 8 significant bits: each product errs by ≤ 2^-8 relative.
                    assert!((g - w).abs() <= 1e-2 * scale, "{m}x{n}x{k} ({i},{j}): {g} vs {w}");
                }
                assert!(got[i * (n + 3) + n..(i + 1) * (n + 3)].iter().all(|&x| x == 1.0), "padding columns untouched");
            }
        }
    }
}

//! What the explicit vector code of the engine shares: the switch that turns it off, the CPU
//! test for the AVX2 paths, the table that packs the lanes a compare mask selects, and the
//! transpose of four 32-byte rows (x, y, z, r) into component vectors. Written by hand: the
//! passes need these exact operations for their bits and their speed, and no crate offers them.

use std::sync::atomic::{AtomicBool, Ordering};

/// Set (by [`force_scalar`]) to keep the engine off explicit vector instructions.
static SCALAR_ONLY: AtomicBool = AtomicBool::new(false);

/// Make every later contact loop and neighbour build of this process use the baseline law and
/// the scalar passes (`on` = true), as on a CPU without AVX2/AVX-512; the results have the same
/// bits either way (checked by `tests/simd_paths.rs`). Also set by the environment variable
/// `GRANFLOW_SCALAR=1` at the first use.
pub fn force_scalar(on: bool) {
    SCALAR_ONLY.store(on, Ordering::Relaxed);
}

/// Whether explicit vector code is off ([`force_scalar`] or `GRANFLOW_SCALAR=1`).
pub fn scalar_only() -> bool {
    static ENV: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    SCALAR_ONLY.load(Ordering::Relaxed)
        || *ENV.get_or_init(|| std::env::var("GRANFLOW_SCALAR").is_ok_and(|v| v == "1"))
}

/// Whether the AVX2 passes may run: the CPU has AVX2 and POPCNT, and vector code is on.
pub fn avx2_allowed() -> bool {
    if scalar_only() {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("popcnt")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// For each 4-bit mask, the lanes of its set bits in order (the rest 0): the permutation that
/// packs the selected lanes of a 4-lane vector to its front.
pub const PACK4: [[u32; 4]; 16] = {
    let mut t = [[0u32; 4]; 16];
    let mut m = 0;
    while m < 16 {
        let (mut n, mut l) = (0, 0);
        while l < 4 {
            if m >> l & 1 == 1 {
                t[m][n] = l as u32;
                n += 1;
            }
            l += 1;
        }
        m += 1;
    }
    t
};

/// The rows `base[4 idx[l] .. 4 idx[l] + 4]` (a `Pos`: x, y, z, r) of four entries, loaded whole
/// and transposed into (X, Y, Z, R) vectors: fewer micro-operations than four gathers on the AMD
/// cores of the development machine.
///
/// # Safety
/// The CPU has AVX2; every row lies inside the allocation at `base`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub unsafe fn rows4(base: *const f64, idx: [usize; 4]) -> [std::arch::x86_64::__m256d; 4] {
    // SAFETY: the rows are in the allocation (the caller's contract).
    unsafe { rows4_at(idx.map(|i| base.add(4 * i))) }
}

/// The four f64 at each of four addresses, loaded whole (unaligned) and transposed: component c
/// of the result holds `*row[l].add(c)` in lane l.
///
/// # Safety
/// The CPU has AVX2; each `row[l] .. row[l] + 4` is readable.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub unsafe fn rows4_at(row: [*const f64; 4]) -> [std::arch::x86_64::__m256d; 4] {
    use std::arch::x86_64::*;
    // SAFETY: the rows are readable (the caller's contract); unaligned loads.
    unsafe {
        let p = |l: usize| _mm256_loadu_pd(row[l]);
        transpose4([p(0), p(1), p(2), p(3)])
    }
}

/// The 4 × 4 transpose of four vectors (row l, lane c → component c, lane l).
///
/// # Safety
/// The CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub unsafe fn transpose4(p: [std::arch::x86_64::__m256d; 4]) -> [std::arch::x86_64::__m256d; 4] {
    use std::arch::x86_64::*;
    let (t0, t1) = (
        _mm256_unpacklo_pd(p[0], p[1]),
        _mm256_unpackhi_pd(p[0], p[1]),
    );
    let (t2, t3) = (
        _mm256_unpacklo_pd(p[2], p[3]),
        _mm256_unpackhi_pd(p[2], p[3]),
    );
    [
        _mm256_permute2f128_pd::<0x20>(t0, t2),
        _mm256_permute2f128_pd::<0x20>(t1, t3),
        _mm256_permute2f128_pd::<0x31>(t0, t2),
        _mm256_permute2f128_pd::<0x31>(t1, t3),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pack_table_lists_the_set_bits_in_order() {
        assert_eq!(PACK4[0b0000], [0, 0, 0, 0]);
        assert_eq!(PACK4[0b1010], [1, 3, 0, 0]);
        assert_eq!(PACK4[0b1111], [0, 1, 2, 3]);
        assert_eq!(PACK4[0b0100], [2, 0, 0, 0]);
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn four_rows_transpose_into_components() {
        if !avx2_allowed() {
            return;
        }
        let rows: Vec<f64> = (0..40).map(|k| k as f64).collect();
        // SAFETY: AVX2 checked; rows 0..10 exist
        let v = unsafe { rows4(rows.as_ptr(), [7, 2, 9, 0]) };
        let get = |x: std::arch::x86_64::__m256d| {
            let mut o = [0.0; 4];
            // SAFETY: o holds four f64
            unsafe { std::arch::x86_64::_mm256_storeu_pd(o.as_mut_ptr(), x) };
            o
        };
        for (c, comp) in v.into_iter().enumerate() {
            let want = [7usize, 2, 9, 0].map(|i| (4 * i + c) as f64);
            assert_eq!(get(comp), want, "component {c}");
        }
    }
}

//! The Gauss-Newton matrix `J^T W J`, accumulated a block of Jacobian rows at a time.
//!
//! Each sample pixel gives three Jacobian rows (one per colour channel) and a weight per row. The
//! rows are gathered into a block and, when it is full, `H += (W J_block)^T J_block` is added
//! tile by tile: an `MR x NR` tile of `H` is held in registers while the block's rows stream
//! past it, so that `H` is read and written once per block rather than once per row (one rank-1
//! update of `H` per row was memory-bound). `H` is symmetric, so only the tiles on and below the
//! diagonal are summed and [`Gram::finish`] mirrors them. On x86-64 CPUs with AVX2 and FMA
//! (checked at run time) the same kernel is compiled for them. Each entry is one fused
//! multiply-add chain over the block's rows in order, added to the sum: the arithmetic of
//! `matrixmultiply`'s FMA `sgemm` kernels, which did this before (it allocated its packing
//! buffers on every call), so the lower triangle, all that the Cholesky factorisation of a step
//! reads, is the same to the bit (checked against its AVX-512 kernel: `eval synth` identical).
//! [`gram_reference`] is the plain kernel it is tested against.
//!
//! f32 throughout; the buffers are owned by the accumulator and reused between calls: once they
//! have grown to the largest parameter count, accumulating allocates nothing.

/// Rows gathered before each block is added (32 pixels of 3 channels).
pub const BLOCK_ROWS: usize = 96;

/// Rows and columns of the `H` tile one kernel call keeps in registers (8 x 8 f32: eight AVX
/// registers).
const MR: usize = 8;
const NR: usize = 8;

/// Accumulates `H = sum_k w_k j_k j_k^T` over rows `j_k` of `n` entries.
#[derive(Debug, Default)]
pub struct Gram {
    n: usize,
    /// `n` rounded up to a whole number of tiles: the row stride of the buffers below, whose
    /// padding columns stay zero.
    stride: usize,
    /// The block's rows, row-major (`BLOCK_ROWS x stride`).
    rows: Vec<f32>,
    /// The same rows times their weights.
    weighted: Vec<f32>,
    filled: usize,
    /// The sum's tiles on and below the diagonal (`stride x stride`, row-major).
    lower: Vec<f32>,
    /// `H`, row-major `n x n` (made by [`Gram::finish`]).
    h: Vec<f32>,
}

impl Gram {
    pub fn new() -> Gram {
        Gram::default()
    }

    /// Starts a new sum over rows of `n` entries.
    pub fn reset(&mut self, n: usize) {
        self.n = n;
        self.stride = n.div_ceil(NR.max(MR)) * NR.max(MR);
        self.filled = 0;
        for buf in [&mut self.rows, &mut self.weighted] {
            buf.clear();
            buf.resize(BLOCK_ROWS * self.stride, 0.0);
        }
        self.lower.clear();
        self.lower.resize(self.stride * self.stride, 0.0);
    }

    /// Adds `weight * row row^T` (`row.len()` must be the `n` of [`Gram::reset`]).
    #[inline]
    pub fn push(&mut self, row: &[f32], weight: f32) {
        let n = self.n;
        debug_assert_eq!(row.len(), n);
        let at = self.filled * self.stride;
        self.rows[at..at + n].copy_from_slice(row);
        for (w, &r) in self.weighted[at..at + n].iter_mut().zip(row) {
            *w = r * weight;
        }
        self.filled += 1;
        if self.filled == BLOCK_ROWS {
            self.flush();
        }
    }

    fn flush(&mut self) {
        let (k, s) = (self.filled, self.stride);
        if k == 0 || s == 0 {
            return;
        }
        let (weighted, rows) = (&self.weighted[..k * s], &self.rows[..k * s]);
        add_lower_best(s, weighted, rows, &mut self.lower);
        self.filled = 0;
    }

    /// The sum, row-major `n x n`.
    pub fn finish(&mut self) -> &[f32] {
        self.flush();
        let (n, s) = (self.n, self.stride);
        self.h.clear();
        self.h.resize(n * n, 0.0);
        for a in 0..n {
            for b in 0..=a {
                let v = self.lower[a * s + b];
                self.h[a * n + b] = v;
                self.h[b * n + a] = v;
            }
        }
        &self.h
    }
}

/// [`add_lower`], fused where the CPU can.
fn add_lower_best(s: usize, weighted: &[f32], rows: &[f32], lower: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if super::has_avx2_fma() {
        // SAFETY: the CPU has the features the function is compiled for (checked above).
        unsafe { add_lower_fma(s, weighted, rows, lower) };
        return;
    }
    add_lower::<false>(s, weighted, rows, lower);
}

/// [`add_lower`] compiled for AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn add_lower_fma(s: usize, weighted: &[f32], rows: &[f32], lower: &mut [f32]) {
    add_lower::<true>(s, weighted, rows, lower);
}

/// `lower += weighted^T rows` on the tiles on and below the diagonal, for blocks of rows of
/// stride `s` (a whole number of tiles); `FMA` fuses each multiply-add.
#[inline(always)]
fn add_lower<const FMA: bool>(s: usize, weighted: &[f32], rows: &[f32], lower: &mut [f32]) {
    for a0 in (0..s).step_by(MR) {
        for b0 in (0..(a0 + MR).div_ceil(NR) * NR).step_by(NR) {
            let mut acc = [[0.0f32; NR]; MR];
            for (w, r) in weighted.chunks_exact(s).zip(rows.chunks_exact(s)) {
                let (Ok(w), Ok(r)) = (
                    <&[f32; MR]>::try_from(&w[a0..a0 + MR]),
                    <&[f32; NR]>::try_from(&r[b0..b0 + NR]),
                ) else {
                    continue; // unreachable: `s` is a whole number of tiles
                };
                for (acc_i, &w_i) in acc.iter_mut().zip(w) {
                    for (acc_ij, &r_j) in acc_i.iter_mut().zip(r) {
                        *acc_ij = if FMA {
                            w_i.mul_add(r_j, *acc_ij)
                        } else {
                            *acc_ij + w_i * r_j
                        };
                    }
                }
            }
            for (i, acc_i) in acc.iter().enumerate() {
                let at = (a0 + i) * s + b0;
                for (h, &v) in lower[at..at + NR].iter_mut().zip(acc_i) {
                    *h += v;
                }
            }
        }
    }
}

/// The plain kernel: `H = sum_k w_k j_k j_k^T` one row at a time (row-major `n x n`).
pub fn gram_reference(rows: &[f32], weights: &[f32], n: usize) -> Vec<f32> {
    let mut h = vec![0.0f32; n * n];
    for (row, &w) in rows.chunks_exact(n).zip(weights) {
        for a in 0..n {
            let wa = w * row[a];
            for b in 0..n {
                h[a * n + b] += wa * row[b];
            }
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small fixed-seed generator (xorshift), values in [-1, 1), about a third of them zero
    /// (Jacobian rows are sparse).
    fn rows(count: usize, n: usize, mut seed: u64) -> Vec<f32> {
        (0..count * n)
            .map(|_| {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                let u = (seed >> 40) as f32 / (1u64 << 24) as f32;
                if u < 0.33 { 0.0 } else { 2.0 * u - 1.0 }
            })
            .collect()
    }

    #[test]
    fn blocked_sum_matches_the_plain_kernel() {
        // Counts below, at and across the block size, and parameter counts of the fitter's sets.
        for (count, n) in [(1, 7), (95, 71), (96, 71), (250, 140), (1000, 3)] {
            let j = rows(count, n, 0x9e37_79b9 + count as u64);
            let w: Vec<f32> = (0..count).map(|k| 0.5 + (k % 5) as f32 * 0.25).collect();
            let mut g = Gram::new();
            g.reset(n);
            for (row, &wk) in j.chunks_exact(n).zip(&w) {
                g.push(row, wk);
            }
            let fast = g.finish().to_vec();
            let slow = gram_reference(&j, &w, n);
            let scale = slow.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let worst = fast
                .iter()
                .zip(&slow)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(
                worst <= 1e-5 * scale.max(1.0),
                "{count} rows of {n}: worst difference {worst} (largest entry {scale})"
            );
        }
    }

    #[test]
    fn both_kernels_match_the_plain_kernel() {
        // The portable kernel and the AVX2/FMA one (where the CPU has it), on one block.
        let (count, s) = (BLOCK_ROWS, 24);
        let j = rows(count, s, 0x51ed_270b);
        let w: Vec<f32> = (0..count).map(|k| 0.25 + (k % 3) as f32 * 0.5).collect();
        let weighted: Vec<f32> = j
            .chunks_exact(s)
            .zip(&w)
            .flat_map(|(row, &wk)| row.iter().map(move |v| v * wk))
            .collect();
        let slow = gram_reference(&j, &w, s);
        let mut kernels: Vec<(&str, Vec<f32>)> = Vec::new();
        let mut plain = vec![0.0f32; s * s];
        add_lower::<false>(s, &weighted, &j, &mut plain);
        kernels.push(("portable", plain));
        #[cfg(target_arch = "x86_64")]
        if crate::fit::has_avx2_fma() {
            let mut fused = vec![0.0f32; s * s];
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            unsafe { add_lower_fma(s, &weighted, &j, &mut fused) };
            kernels.push(("avx2+fma", fused));
        }
        for (name, lower) in kernels {
            for a in 0..s {
                for b in 0..=a {
                    let (got, want) = (lower[a * s + b], slow[a * s + b]);
                    assert!(
                        (got - want).abs() <= 1e-4 * want.abs().max(1.0),
                        "{name} kernel, H[{a}][{b}]: {got}, expected {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn reset_forgets_the_previous_sum() {
        let mut g = Gram::new();
        g.reset(4);
        g.push(&[1.0, 2.0, 3.0, 4.0], 2.0);
        let _ = g.finish();
        g.reset(2);
        g.push(&[1.0, -1.0], 1.0);
        assert_eq!(g.finish(), &[1.0, -1.0, -1.0, 1.0]);
    }
}

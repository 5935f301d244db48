//! The Gauss-Newton matrix `J^T W J`, accumulated a block of Jacobian rows at a time.
//!
//! Each sample pixel gives three Jacobian rows (one per colour channel) and a weight per row. The
//! rows are gathered into a block and, when it is full, `H += (W J_block)^T J_block` is one
//! matrix product (`matrixmultiply::sgemm`, which picks AVX/FMA kernels at run time). That
//! keeps the arithmetic in cache-blocked SIMD kernels instead of one rank-1 update of `H` per
//! row, which was memory-bound. [`gram_reference`] is the plain kernel it is tested against.
//!
//! f32 throughout; the buffers are owned by the accumulator and reused between calls (no
//! allocation once they have grown to the largest parameter count).

/// Rows gathered before each matrix product (32 pixels of 3 channels).
pub const BLOCK_ROWS: usize = 96;

/// Accumulates `H = sum_k w_k j_k j_k^T` over rows `j_k` of `n` entries.
#[derive(Debug, Default)]
pub struct Gram {
    n: usize,
    /// The block's rows, row-major (`BLOCK_ROWS x n`).
    rows: Vec<f32>,
    /// The same rows times their weights.
    weighted: Vec<f32>,
    filled: usize,
    /// `H`, row-major `n x n` (complete only after [`Gram::finish`]).
    h: Vec<f32>,
}

impl Gram {
    pub fn new() -> Gram {
        Gram::default()
    }

    /// Starts a new sum over rows of `n` entries.
    pub fn reset(&mut self, n: usize) {
        self.n = n;
        self.filled = 0;
        self.rows.resize(BLOCK_ROWS * n, 0.0);
        self.weighted.resize(BLOCK_ROWS * n, 0.0);
        self.h.clear();
        self.h.resize(n * n, 0.0);
    }

    /// Adds `weight * row row^T` (`row.len()` must be the `n` of [`Gram::reset`]).
    #[inline]
    pub fn push(&mut self, row: &[f32], weight: f32) {
        let n = self.n;
        debug_assert_eq!(row.len(), n);
        let at = self.filled * n;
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
        let (n, k) = (self.n, self.filled);
        if k == 0 || n == 0 {
            return;
        }
        // H (n x n) += A (n x k) B (k x n) with A = weighted^T, B = rows.
        // SAFETY: `weighted` and `rows` hold at least k rows of n entries, `h` holds n x n, the
        // strides below address exactly those elements, and `h` does not alias the inputs.
        unsafe {
            matrixmultiply::sgemm(
                n,
                k,
                n,
                1.0,
                self.weighted.as_ptr(),
                1,
                n as isize,
                self.rows.as_ptr(),
                n as isize,
                1,
                1.0,
                self.h.as_mut_ptr(),
                n as isize,
                1,
            );
        }
        self.filled = 0;
    }

    /// The sum, row-major `n x n`.
    pub fn finish(&mut self) -> &[f32] {
        self.flush();
        &self.h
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

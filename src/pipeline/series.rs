//! Per-record timings of a run in bounded memory: a live camera runs for hours, and its
//! summary must not grow with it. The first [`Series::CAPACITY`] values are kept exactly (every
//! file and benchmark the project measures fits), later ones replace kept ones at random
//! (reservoir sampling, a fixed seed), so the percentiles stay those of a uniform sample of
//! the whole run. The count, the mean and the maximum are always exact.

/// Values of one timing (ms), one per record.
#[derive(Clone, Debug)]
pub struct Series {
    kept: Vec<f64>,
    seen: u64,
    sum: f64,
    max: f64,
    rng: u64,
}

impl Default for Series {
    fn default() -> Series {
        Series::with_capacity(0)
    }
}

impl Series {
    /// Values kept at most: 2^16, 36 minutes at 30 fps, 512 KiB.
    pub const CAPACITY: usize = 1 << 16;

    /// An empty series with room for `n` values (at most [`Series::CAPACITY`]), so that the
    /// first `n` pushes do not allocate.
    pub fn with_capacity(n: usize) -> Series {
        Series {
            kept: Vec::with_capacity(n.min(Series::CAPACITY)),
            seen: 0,
            sum: 0.0,
            max: f64::NEG_INFINITY,
            rng: 0x9e37_79b9_7f4a_7c15,
        }
    }

    pub fn push(&mut self, v: f64) {
        self.seen += 1;
        self.sum += v;
        self.max = self.max.max(v);
        if self.kept.len() < Series::CAPACITY {
            self.kept.push(v);
            return;
        }
        // Algorithm R: the n-th value replaces a kept one with probability CAPACITY / n.
        self.rng ^= self.rng << 13;
        self.rng ^= self.rng >> 7;
        self.rng ^= self.rng << 17;
        let j = self.rng % self.seen;
        if let Some(slot) = self.kept.get_mut(j as usize) {
            *slot = v;
        }
    }

    /// Values pushed.
    pub fn len(&self) -> u64 {
        self.seen
    }

    pub fn is_empty(&self) -> bool {
        self.seen == 0
    }

    /// Values kept (all of them up to [`Series::CAPACITY`]).
    pub fn kept(&self) -> &[f64] {
        &self.kept
    }

    /// Mean of every value pushed; 0 for none.
    pub fn mean(&self) -> f64 {
        if self.seen == 0 {
            0.0
        } else {
            self.sum / self.seen as f64
        }
    }

    /// Percentile `q` in [0, 100] by nearest rank over the kept values (exact up to
    /// [`Series::CAPACITY`] values); 100 is the exact maximum. 0 for an empty series.
    pub fn percentile(&self, q: f64) -> f64 {
        if self.kept.is_empty() {
            return 0.0;
        }
        if q >= 100.0 {
            return self.max;
        }
        let mut s = self.kept.clone();
        s.sort_by(f64::total_cmp);
        let k = ((q / 100.0 * s.len() as f64).ceil() as usize).clamp(1, s.len());
        s[k - 1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_exact_up_to_the_capacity() {
        let mut s = Series::with_capacity(10);
        for v in [5.0, 1.0, 4.0, 2.0, 3.0, 10.0, 9.0, 8.0, 7.0, 6.0] {
            s.push(v);
        }
        assert_eq!(s.len(), 10);
        assert_eq!(s.percentile(50.0), 5.0);
        assert_eq!(s.percentile(90.0), 9.0);
        assert_eq!(s.percentile(99.0), 10.0);
        assert_eq!(s.percentile(100.0), 10.0);
        assert_eq!(s.percentile(0.0), 1.0);
        assert_eq!(s.mean(), 5.5);
        assert_eq!(Series::default().percentile(50.0), 0.0);
    }

    #[test]
    fn a_long_run_keeps_a_bounded_uniform_sample() {
        // Four times the capacity of values 0..n in order: a sample that kept only the first
        // ones would put the median at an eighth of n.
        let n = 4 * Series::CAPACITY as u64;
        let mut s = Series::default();
        for i in 0..n {
            s.push(i as f64);
        }
        assert_eq!(s.len(), n);
        assert_eq!(s.kept().len(), Series::CAPACITY);
        assert_eq!(s.percentile(100.0), (n - 1) as f64);
        assert_eq!(s.mean(), (n - 1) as f64 / 2.0);
        for q in [10.0, 50.0, 90.0] {
            let want = q / 100.0 * n as f64;
            let got = s.percentile(q);
            assert!(
                (got - want).abs() < 0.01 * n as f64,
                "p{q} {got}: expected {want} within 1 % of the range"
            );
        }
    }
}

//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// `../shared` beside the checkout, if present.
pub fn shared() -> Option<PathBuf> {
    let p = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared"));
    if p.is_dir() {
        Some(p)
    } else {
        eprintln!("skipped: ../shared is not beside the checkout");
        None
    }
}

/// A small deterministic generator (xorshift64*), for fixed-seed inputs.
pub struct Rng(pub u64);
impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545F4914F6CDD1D)
    }
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    pub fn normal(&mut self) -> f32 {
        let u1 = self.uniform().max(1e-7);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }
}

/// Median, 95th percentile and maximum of a sample.
pub fn stats(v: &mut [f32]) -> (f32, f32, f32) {
    v.sort_by(|a, b| a.total_cmp(b));
    let q = |f: f32| v[((v.len() - 1) as f32 * f).round() as usize];
    (q(0.5), q(0.95), v[v.len() - 1])
}

/// `assert!(|a - b| <= tol)` that prints both values and the difference.
#[macro_export]
macro_rules! assert_approx_eq {
    ($a:expr, $b:expr, $tol:expr $(, $($msg:tt)+)?) => {{
        let (a, b, tol) = ($a as f64, $b as f64, $tol as f64);
        let msg = String::new() $(+ &format!($($msg)+))?;
        assert!((a - b).abs() <= tol, "{} = {a} vs {} = {b}: difference {} > {tol} {msg}", stringify!($a), stringify!($b), (a - b).abs());
    }};
}

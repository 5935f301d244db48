//! The corner angles of the vertex normals, eight at a time: `atan2(y, x)` for `y > 0`, by
//! fdlibm's single-precision arctangent (`e_atan2f.c`, `s_atanf.c`: the argument reduction
//! into four intervals, the odd polynomial of eleven terms, the table of `atan` values split
//! into high and low parts) step for step, so that it gives what the GNU C library's `atan2f`
//! gives (the same algorithm), to the bit, without a call, a branch or a table load per value:
//! the lanes vectorise. Checked against `f32::atan2` in the tests: `atan` over every float in
//! `[2^-10, 2^20)`, and `atan2` on random pairs.
//!
//! Lanes outside that range of `|y / x|` (the tiny and huge ratios, where the C library takes
//! its special cases), or with `y` not positive, go to `f32::atan2` itself.
//!
//! The algorithm and its constants are fdlibm's:
//!
//! ```text
//! Copyright (C) 1993 by Sun Microsystems, Inc. All rights reserved.
//!
//! Developed at SunPro, a Sun Microsystems, Inc. business.
//! Permission to use, copy, modify, and distribute this
//! software is freely granted, provided that this notice
//! is preserved.
//! ```
//! (conversion to single precision by Ian Lance Taylor, Cygnus Support).

/// Lanes per call.
pub const LANES: usize = 8;

/// `|y / x|` from here up to [`FAST_MAX`] (exclusive) takes the lane path.
const FAST_MIN: f32 = 1.0 / 1024.0;
const FAST_MAX: f32 = 1048576.0;

// fdlibm's decimal constants as it writes them (each the float it rounds to; clippy would
// shorten them to the digits a float holds, which is the same value, but these are the ones to
// compare with the source).
/// `atan(0.5)`, `atan(1)`, `atan(1.5)`, `atan(inf)`: high and low parts.
#[allow(clippy::excessive_precision)]
const ATAN_HI: [f32; 4] = [
    4.6364760399e-01,
    7.8539812565e-01,
    9.8279368877e-01,
    1.5707962513e+00,
];
#[allow(clippy::excessive_precision)]
const ATAN_LO: [f32; 4] = [
    5.0121582440e-09,
    3.7748947079e-08,
    3.4473217170e-08,
    7.5497894159e-08,
];
/// The polynomial's coefficients, `atan(x) ~ x - x (sum_i T[i] x^(2i + 2))`.
#[allow(clippy::excessive_precision)]
const T: [f32; 11] = [
    3.3333334327e-01,
    -2.0000000298e-01,
    1.4285714924e-01,
    -1.1111110449e-01,
    9.0908870101e-02,
    -7.6918758452e-02,
    6.6610731184e-02,
    -5.8335702866e-02,
    4.9768779427e-02,
    -3.6531571299e-02,
    1.6285819933e-02,
];
/// pi as the nearest float, and what it falls short of pi by (negative: it is above).
#[allow(clippy::excessive_precision)]
const PI: f32 = 3.1415927410e+00;
#[allow(clippy::excessive_precision)]
const PI_LO: f32 = -8.7422776573e-08;

/// `atan2(y[k], x[k])` for each lane (see the module doc).
#[inline(always)]
pub fn atan2_pos(y: &[f32; LANES], x: &[f32; LANES]) -> [f32; LANES] {
    let mut t = [0.0f32; LANES];
    for ((t, &y), &x) in t.iter_mut().zip(y).zip(x) {
        *t = (y / x).abs();
    }
    let mut out = [0.0f32; LANES];
    for ((o, &t), &x) in out.iter_mut().zip(&t).zip(x) {
        *o = lane(t, x);
    }
    for (((o, &t), &y), &x) in out.iter_mut().zip(&t).zip(y).zip(x) {
        if !((FAST_MIN..FAST_MAX).contains(&t) && y > 0.0) {
            *o = y.atan2(x);
        }
    }
    out
}

/// One lane of [`atan2_pos`] from `t = |y / x|` and the sign of `x`, for `y > 0` and
/// `FAST_MIN <= t < FAST_MAX` (any other lane's value is replaced after).
#[inline(always)]
fn lane(t: f32, x: f32) -> f32 {
    // The interval of `t` (fdlibm's `id`: -1, then 0-3) and its reduced argument
    // `num / den` (for the first, `t / 1 = t` exactly).
    let (id, num, den) = if t < 0.4375 {
        (4, t, 1.0)
    } else if t < 0.6875 {
        (0, 2.0 * t - 1.0, 2.0 + t)
    } else if t < 1.1875 {
        (1, t - 1.0, t + 1.0)
    } else if t < 2.4375 {
        (2, t - 1.5, 1.0 + 1.5 * t)
    } else {
        (3, -1.0, t)
    };
    let r = num / den;
    let z = r * r;
    let w = z * z;
    let s1 = z * (T[0] + w * (T[2] + w * (T[4] + w * (T[6] + w * (T[8] + w * T[10])))));
    let s2 = w * (T[1] + w * (T[3] + w * (T[5] + w * (T[7] + w * T[9]))));
    let a = if id == 4 {
        r - r * (s1 + s2)
    } else {
        let k = id & 3;
        ATAN_HI[k] - ((r * (s1 + s2) - ATAN_LO[k]) - r)
    };
    if x > 0.0 { a } else { PI - (a - PI_LO) }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `atan(t)` as the lanes compute it (`atan2(t, 1)`), against `f32::atan` over every
    /// float of the lane range (a stride of 3 through its bit patterns, 84 million values).
    /// The C library this is checked against is the GNU one (elsewhere `f32::atan` may be
    /// another algorithm).
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    #[test]
    fn atan_is_the_c_librarys_over_the_lane_range() {
        let (lo, hi) = (FAST_MIN.to_bits(), FAST_MAX.to_bits());
        let mut bad = Vec::new();
        for b in (lo..hi).step_by(3) {
            let t = f32::from_bits(b);
            let (got, want) = (lane(t, 1.0), t.atan());
            if got.to_bits() != want.to_bits() && bad.len() < 5 {
                bad.push((t, got, want));
            }
        }
        assert!(bad.is_empty(), "(t, lanes, f32::atan): {bad:?}");
    }

    /// `atan2` against `f32::atan2` on 2 million fixed-seed pairs, `x` of either sign, both
    /// spread over twelve orders of magnitude, edge lanes (`x = 0`, tiny and huge ratios,
    /// `y <= 0`) among them.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    #[test]
    fn atan2_is_the_c_librarys() {
        let mut s: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        let mut bad = Vec::new();
        for round in 0..250_000 {
            let mut y = [0.0f32; LANES];
            let mut x = [0.0f32; LANES];
            for k in 0..LANES {
                let a = next();
                let mag = |bits: u64, e: u64| {
                    f32::from_bits((bits & 0x7f_ffff) as u32 | (((e % 40) + 107) as u32) << 23)
                };
                y[k] = mag(a, a >> 23);
                x[k] = mag(a >> 29, a >> 52) * if (a >> 63) == 1 { -1.0 } else { 1.0 };
            }
            if round % 1000 == 0 {
                (x[0], x[1], y[2], y[3]) = (0.0, -0.0, 0.0, -1.0);
                (y[4], x[4]) = (1e-20, 1e10);
                (y[5], x[5]) = (1e10, -1e-20);
            }
            let got = atan2_pos(&y, &x);
            for k in 0..LANES {
                let want = y[k].atan2(x[k]);
                if got[k].to_bits() != want.to_bits() && bad.len() < 5 {
                    bad.push((y[k], x[k], got[k], want));
                }
            }
        }
        assert!(bad.is_empty(), "(y, x, lanes, f32::atan2): {bad:?}");
    }
}

//! YCbCr -> RGB8 conversion (BT.601) for the Y4M reader and the YUYV cameras.
//!
//! Two ranges: *limited* ("studio swing": Y 16-235, Cb/Cr 16-240, what cameras' YUYV and nearly
//! every Y4M file carry) and *full* (Y, Cb, Cr 0-255, JFIF style). Arithmetic is 16.16 fixed
//! point with rounding, results clamped to 0-255.

/// Fixed-point BT.601 YCbCr -> RGB coefficients for one range.
#[derive(Debug, Clone, Copy)]
pub(super) struct YuvToRgb {
    y_offset: i32,
    y_scale: i32,
    r_from_v: i32,
    g_from_u: i32,
    g_from_v: i32,
    b_from_u: i32,
}

const ONE: f64 = 65536.0;

impl YuvToRgb {
    /// BT.601 with limited (`full == false`) or full range.
    pub(super) fn bt601(full: bool) -> YuvToRgb {
        // Full-range (JFIF) coefficients; limited range stretches Y by 255/219, chroma by 255/224.
        let (y_offset, y_gain, c_gain) = if full {
            (0, 1.0, 1.0)
        } else {
            (16, 255.0 / 219.0, 255.0 / 224.0)
        };
        let fix = |v: f64| (v * ONE).round() as i32;
        YuvToRgb {
            y_offset,
            y_scale: fix(y_gain),
            r_from_v: fix(1.402 * c_gain),
            g_from_u: fix(0.344_136 * c_gain),
            g_from_v: fix(0.714_136 * c_gain),
            b_from_u: fix(1.772 * c_gain),
        }
    }

    /// Writes the RGB of one pixel into `out[0..3]`.
    #[inline]
    pub(super) fn pixel(&self, y: u8, u: u8, v: u8, out: &mut [u8]) {
        let c = (i32::from(y) - self.y_offset) * self.y_scale + (1 << 15);
        let d = i32::from(u) - 128;
        let e = i32::from(v) - 128;
        let clamp = |x: i32| (x >> 16).clamp(0, 255) as u8;
        if let [r, g, b, ..] = out {
            *r = clamp(c + self.r_from_v * e);
            *g = clamp(c - self.g_from_u * d - self.g_from_v * e);
            *b = clamp(c + self.b_from_u * d);
        }
    }

    /// Planar 4:2:0 (chroma planes of `ceil(w/2) x ceil(h/2)`) to RGB8; each chroma sample is
    /// used for its 2x2 block (nearest neighbour). Slices must hold whole planes (checked by the
    /// caller); `out` must be `3 * w * h` bytes.
    pub(super) fn planar_420(&self, y: &[u8], u: &[u8], v: &[u8], w: usize, out: &mut [u8]) {
        let cw = w.div_ceil(2);
        for (row, (y_row, out_row)) in y
            .chunks_exact(w)
            .zip(out.chunks_exact_mut(3 * w))
            .enumerate()
        {
            let c0 = (row / 2) * cw;
            let (Some(u_row), Some(v_row)) = (u.get(c0..c0 + cw), v.get(c0..c0 + cw)) else {
                return;
            };
            for (x, (&yy, px)) in y_row.iter().zip(out_row.chunks_exact_mut(3)).enumerate() {
                self.pixel(yy, u_row[x / 2], v_row[x / 2], px);
            }
        }
    }

    /// Planar 4:4:4 to RGB8 (all planes `w x h`).
    pub(super) fn planar_444(&self, y: &[u8], u: &[u8], v: &[u8], out: &mut [u8]) {
        for (((&yy, &uu), &vv), px) in y.iter().zip(u).zip(v).zip(out.chunks_exact_mut(3)) {
            self.pixel(yy, uu, vv, px);
        }
    }

    /// Packed YUYV (Y0 U Y1 V per pixel pair; rows `stride` bytes apart) to RGB8 in `out`
    /// (resized to `3 * w * h`). Returns false, leaving `out` unspecified, when `src` is too
    /// short for `h` rows.
    pub(super) fn yuyv(
        &self,
        src: &[u8],
        w: usize,
        h: usize,
        stride: usize,
        out: &mut Vec<u8>,
    ) -> bool {
        let row_bytes = w.div_ceil(2) * 4;
        let needed = match h.checked_sub(1) {
            Some(last) => last.saturating_mul(stride).saturating_add(row_bytes),
            None => 0,
        };
        if w == 0 || stride < row_bytes || src.len() < needed {
            return false;
        }
        out.resize(3 * w * h, 0);
        for (row, out_row) in out.chunks_exact_mut(3 * w).enumerate() {
            let start = row * stride;
            let Some(src_row) = src.get(start..start + row_bytes) else {
                return false;
            };
            for (pair, quad) in src_row.chunks_exact(4).enumerate() {
                let [y0, u, y1, v] = [quad[0], quad[1], quad[2], quad[3]];
                let x = 2 * pair;
                if let Some(px) = out_row.get_mut(3 * x..3 * x + 3) {
                    self.pixel(y0, u, v, px);
                }
                if let Some(px) = out_row.get_mut(3 * x + 3..3 * x + 6) {
                    self.pixel(y1, u, v, px);
                }
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limited_range_extremes() {
        let c = YuvToRgb::bt601(false);
        let mut px = [0u8; 3];
        c.pixel(16, 128, 128, &mut px);
        assert_eq!(px, [0, 0, 0]);
        c.pixel(235, 128, 128, &mut px);
        assert_eq!(px, [255, 255, 255]);
        // BT.601 red: Y 81, Cb 90, Cr 240.
        c.pixel(81, 90, 240, &mut px);
        assert!(px[0] >= 253 && px[1] <= 2 && px[2] <= 2, "{px:?}");
    }

    #[test]
    fn full_range_grey_is_identity() {
        let c = YuvToRgb::bt601(true);
        let mut px = [0u8; 3];
        for v in [0u8, 1, 77, 128, 254, 255] {
            c.pixel(v, 128, 128, &mut px);
            assert_eq!(px, [v; 3]);
        }
    }

    #[test]
    fn yuyv_rows_with_padding() {
        let c = YuvToRgb::bt601(false);
        // 3x2 picture (odd width: the last pair has one used pixel), stride 16 bytes.
        let mut src = vec![0u8; 16 + 8];
        for row in 0..2 {
            let s = &mut src[row * 16..row * 16 + 8];
            s.copy_from_slice(&[16, 128, 235, 128, 126, 128, 0, 128]);
        }
        let mut out = Vec::new();
        assert!(c.yuyv(&src, 3, 2, 16, &mut out));
        assert_eq!(out.len(), 18);
        assert_eq!(&out[0..9], &[0, 0, 0, 255, 255, 255, 128, 128, 128]);
        assert_eq!(&out[9..18], &out[0..9].to_vec()[..]);
        assert!(
            !c.yuyv(&src[..20], 3, 2, 16, &mut out),
            "short buffer accepted"
        );
        assert!(
            !c.yuyv(&src, 3, 2, 4, &mut out),
            "stride below a row accepted"
        );
    }
}

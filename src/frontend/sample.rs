//! The networks' input pictures: a letterboxed copy of the whole frame (detector) and a rotated
//! square crop (landmark model), as NCHW f32 planes of `gain * v + offset` for 8-bit values v.
//!
//! Both shrink with an area (box) filter, so that a large face or frame does not alias: the
//! letterbox in one separable pass; the crop in two steps, a separable area resampling of the
//! region's axis-aligned bounding box to the crop's pixel size, then the rotation by bilinear
//! interpolation at that size. Either costs about one read of the source pixels concerned plus
//! a few operations per output pixel, whatever the scale.

use super::Roi;
use crate::capture::Frame;

/// Where the letterboxed picture sits in the tensor: a frame point at `f` (edge-based, the
/// frame spanning `[0, width]`) is at `pad + scale * f` in the tensor (edge-based too).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Letterbox {
    pub scale: f32,
    pub pad_x: f32,
    pub pad_y: f32,
}

impl Letterbox {
    /// The frame point (pixel centres at integer coordinates) of the tensor point `(tx, ty)`
    /// (edge-based).
    pub fn frame_point(&self, tx: f32, ty: f32) -> [f32; 2] {
        [
            (tx - self.pad_x) / self.scale - 0.5,
            (ty - self.pad_y) / self.scale - 0.5,
        ]
    }
}

/// What a resampling reads outside the source.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Edge {
    /// Zero (black).
    Zero,
    /// The nearest edge sample.
    Replicate,
}

/// The taps of a 1-D resampling: for each output sample, the first source index and the number
/// of taps, whose weights follow one another in `weights`.
#[derive(Default)]
struct Taps {
    spans: Vec<(usize, usize)>,
    weights: Vec<f32>,
}

impl Taps {
    /// An area (box) filter whose window is one output sample wide, or one source sample wide
    /// when enlarging (which makes it linear interpolation): output sample `o` covers
    /// `[o, o + 1]` of the output axis (edge-based), which is `(x - pad) / scale` on the source
    /// axis (`scale` output samples per source sample). The weights of a window sum to 1, parts
    /// outside `[0, n_src)` reading as `edge` says.
    fn area(&mut self, n_out: usize, n_src: usize, scale: f32, pad: f32, edge: Edge) {
        self.spans.clear();
        self.weights.clear();
        let half = 0.5 * (1.0 / scale).max(1.0);
        let norm = 1.0 / (2.0 * half);
        let last = n_src as i64 - 1;
        for o in 0..n_out {
            let c = (o as f32 + 0.5 - pad) / scale;
            let (lo, hi) = (c - half, c + half);
            let (k_lo, k_hi) = (lo.floor() as i64, hi.ceil() as i64 - 1);
            let (first, end) = match edge {
                Edge::Zero => (k_lo.max(0), k_hi.min(last)),
                Edge::Replicate => (k_lo.clamp(0, last), k_hi.clamp(0, last)),
            };
            let start = self.weights.len();
            if n_src == 0 || first > end {
                self.spans.push((0, 0));
                continue;
            }
            self.weights.resize(start + (end - first + 1) as usize, 0.0);
            for k in k_lo..=k_hi {
                let idx = match edge {
                    Edge::Zero if k < 0 || k > last => continue,
                    Edge::Zero => k,
                    Edge::Replicate => k.clamp(0, last),
                };
                let w = (hi.min(k as f32 + 1.0) - lo.max(k as f32)).max(0.0) * norm;
                self.weights[start + (idx - first) as usize] += w;
            }
            self.spans
                .push((first as usize, (end - first + 1) as usize));
        }
    }

    /// The smallest and largest source index read (`None` if none is).
    fn range(&self) -> Option<(usize, usize)> {
        self.spans
            .iter()
            .filter(|s| s.1 > 0)
            .fold(None, |r, &(k, n)| {
                let (a, b) = r.unwrap_or((k, k + n - 1));
                Some((a.min(k), b.max(k + n - 1)))
            })
    }
}

/// Resamples the frame to `cols.spans.len()` x `rows.spans.len()` interleaved RGB f32 samples
/// (0-255) in `out`; `pass` holds the horizontal pass.
fn separable(frame: &Frame, cols: &Taps, rows: &Taps, pass: &mut Vec<f32>, out: &mut Vec<f32>) {
    let w = frame.width as usize;
    let (ow, oh) = (cols.spans.len(), rows.spans.len());
    out.clear();
    out.resize(ow * oh * 3, 0.0);
    let Some((r0, r1)) = rows.range().filter(|_| ow > 0) else {
        return;
    };
    pass.clear();
    pass.resize((r1 - r0 + 1) * ow * 3, 0.0);
    let (pixels, _) = frame.rgb.as_chunks::<3>();
    let (pass_pixels, _) = pass.as_chunks_mut::<3>();
    for (y, dst) in (r0..=r1).zip(pass_pixels.chunks_exact_mut(ow)) {
        let row = &pixels[y * w..(y + 1) * w];
        let mut wi = 0;
        for (d, &(k0, len)) in dst.iter_mut().zip(&cols.spans) {
            let mut acc = [0f32; 3];
            for (p, &wt) in row[k0..k0 + len].iter().zip(&cols.weights[wi..wi + len]) {
                acc[0] += wt * p[0] as f32;
                acc[1] += wt * p[1] as f32;
                acc[2] += wt * p[2] as f32;
            }
            wi += len;
            *d = acc;
        }
    }
    let mut wi = 0;
    for (oy, &(k0, len)) in rows.spans.iter().enumerate() {
        let weights = &rows.weights[wi..wi + len];
        wi += len;
        let dst = &mut out[oy * ow * 3..(oy + 1) * ow * 3];
        for (t, &wt) in weights.iter().enumerate() {
            let src = &pass[(k0 + t - r0) * ow * 3..(k0 + t - r0 + 1) * ow * 3];
            for (d, s) in dst.iter_mut().zip(src) {
                *d += wt * s;
            }
        }
    }
}

/// Buffers of [`letterbox`] and [`crop`], kept between calls.
#[derive(Default)]
pub(super) struct Scratch {
    cols: Taps,
    rows: Taps,
    pass: Vec<f32>,
    image: Vec<f32>,
}

/// Fills `out` (resized to `3 * n * n`) with the frame scaled by `n / max(width, height)`,
/// centred, on black, as `gain * v + offset`.
pub(super) fn letterbox(
    frame: &Frame,
    n: usize,
    gain: f32,
    offset: f32,
    out: &mut Vec<f32>,
    s: &mut Scratch,
) -> Letterbox {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let scale = n as f32 / w.max(h) as f32;
    let lb = Letterbox {
        scale,
        pad_x: 0.5 * (n as f32 - scale * w as f32),
        pad_y: 0.5 * (n as f32 - scale * h as f32),
    };
    s.cols.area(n, w, scale, lb.pad_x, Edge::Zero);
    s.rows.area(n, h, scale, lb.pad_y, Edge::Zero);
    separable(frame, &s.cols, &s.rows, &mut s.pass, &mut s.image);
    to_planes(&s.image, n * n, gain, offset, out);
    lb
}

/// Interleaved RGB to three planes of `gain * v + offset`.
fn to_planes(rgb: &[f32], plane: usize, gain: f32, offset: f32, out: &mut Vec<f32>) {
    out.clear();
    out.resize(3 * plane, 0.0);
    let (r, rest) = out.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    for (i, p) in rgb.chunks_exact(3).enumerate() {
        r[i] = gain * p[0] + offset;
        g[i] = gain * p[1] + offset;
        b[i] = gain * p[2] + offset;
    }
}

/// Fills `out` (resized to `3 * n * n`) with the square region `roi` of the frame resampled to
/// `n x n`, as `gain * v + offset`; outside the frame the nearest edge pixel is repeated.
pub(super) fn crop(
    frame: &Frame,
    roi: &Roi,
    n: usize,
    gain: f32,
    offset: f32,
    out: &mut Vec<f32>,
    s: &mut Scratch,
) {
    let (w, h) = (frame.width as usize, frame.height as usize);
    // Frame pixels per crop pixel.
    let scale = roi.size / n as f32;
    let (sin, cos) = roi.rotation.sin_cos();
    // The region's axis-aligned bounding box (pixel-centre coordinates), with a margin of two
    // crop pixels for the interpolation.
    let reach = 0.5 * roi.size * (cos.abs() + sin.abs()) + 2.0 * scale;
    let (x0, y0) = (roi.center[0] - reach, roi.center[1] - reach);
    // The intermediate grid: pixel (i, j) covers the frame's edge-based square
    // [ex0 + i * scale, ex0 + (i + 1) * scale] x [ey0 + j * scale, ...].
    let (ex0, ey0) = (x0 + 0.5, y0 + 0.5);
    let side = (2.0 * reach / scale).ceil() as usize + 1;
    s.cols
        .area(side, w, 1.0 / scale, -ex0 / scale, Edge::Replicate);
    s.rows
        .area(side, h, 1.0 / scale, -ey0 / scale, Edge::Replicate);
    separable(frame, &s.cols, &s.rows, &mut s.pass, &mut s.image);
    // Rotation at unit scale: crop pixel (i, j) (centre at edge-based (i + 0.5, j + 0.5)) is at
    // intermediate pixel-centre coordinates t0 + (i + 0.5) a + (j + 0.5) b.
    let (img, _) = s.image.as_chunks::<3>();
    let max = side as i32 - 1;
    let half = 0.5 * n as f32;
    let (cx, cy) = (
        (roi.center[0] + 0.5 - ex0) / scale - 0.5,
        (roi.center[1] + 0.5 - ey0) / scale - 0.5,
    );
    let (ax, ay, bx, by) = (cos, sin, -sin, cos);
    out.clear();
    out.resize(3 * n * n, 0.0);
    if n == 0 {
        return;
    }
    // Row by row of the three planes at once: the writes need no index checks, the reads one
    // per pixel (not per channel).
    let (r, rest) = out.split_at_mut(n * n);
    let (g, b) = rest.split_at_mut(n * n);
    let rows = r
        .chunks_exact_mut(n)
        .zip(g.chunks_exact_mut(n))
        .zip(b.chunks_exact_mut(n));
    for (j, ((r, g), b)) in rows.enumerate() {
        let v = j as f32 + 0.5 - half;
        for (i, ((r, g), b)) in r.iter_mut().zip(g.iter_mut()).zip(b.iter_mut()).enumerate() {
            let u = i as f32 + 0.5 - half;
            let (x, y) = (cx + u * ax + v * bx, cy + u * ay + v * by);
            // floor() without a libm call (x86-64 before SSE4.1 has no rounding instruction).
            let (xi, yi) = (x as i32 - i32::from(x < 0.0), y as i32 - i32::from(y < 0.0));
            let (fx, fy) = (x - xi as f32, y - yi as f32);
            let (xa, xb) = (xi.clamp(0, max) as usize, (xi + 1).clamp(0, max) as usize);
            let (ya, yb) = (yi.clamp(0, max) as usize, (yi + 1).clamp(0, max) as usize);
            let (p00, p10) = (img[ya * side + xa], img[ya * side + xb]);
            let (p01, p11) = (img[yb * side + xa], img[yb * side + xb]);
            let lerp = |c: usize| {
                let top = p00[c] + fx * (p10[c] - p00[c]);
                let bottom = p01[c] + fx * (p11[c] - p01[c]);
                gain * (top + fy * (bottom - top)) + offset
            };
            (*r, *g, *b) = (lerp(0), lerp(1), lerp(2));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 3]) -> Frame {
        let mut fr = Frame::empty();
        fr.width = w;
        fr.height = h;
        fr.rgb = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .flat_map(|(x, y)| f(x, y))
            .collect();
        fr
    }

    /// [`crop`]'s sampling written plainly, one index per channel, from the intermediate
    /// picture that [`crop`] leaves in `s.image` (`side` pixels square).
    fn crop_reference(roi: &Roi, n: usize, gain: f32, offset: f32, s: &Scratch) -> Vec<f32> {
        let side = s.cols.spans.len();
        let scale = roi.size / n as f32;
        let (sin, cos) = roi.rotation.sin_cos();
        let reach = 0.5 * roi.size * (cos.abs() + sin.abs()) + 2.0 * scale;
        let (ex0, ey0) = (roi.center[0] - reach + 0.5, roi.center[1] - reach + 0.5);
        let (cx, cy) = (
            (roi.center[0] + 0.5 - ex0) / scale - 0.5,
            (roi.center[1] + 0.5 - ey0) / scale - 0.5,
        );
        let (img, max, half) = (&s.image, side as i32 - 1, 0.5 * n as f32);
        let mut out = vec![0.0; 3 * n * n];
        for j in 0..n {
            let v = j as f32 + 0.5 - half;
            for i in 0..n {
                let u = i as f32 + 0.5 - half;
                let (x, y) = (cx + u * cos + v * -sin, cy + u * sin + v * cos);
                let (xi, yi) = (x.floor() as i32, y.floor() as i32);
                let (fx, fy) = (x - xi as f32, y - yi as f32);
                let (xa, xb) = (xi.clamp(0, max) as usize, (xi + 1).clamp(0, max) as usize);
                let (ya, yb) = (yi.clamp(0, max) as usize, (yi + 1).clamp(0, max) as usize);
                for c in 0..3 {
                    let at = |x: usize, y: usize| img[(y * side + x) * 3 + c];
                    let top = at(xa, ya) + fx * (at(xb, ya) - at(xa, ya));
                    let bottom = at(xa, yb) + fx * (at(xb, yb) - at(xa, yb));
                    out[c * n * n + j * n + i] = gain * (top + fy * (bottom - top)) + offset;
                }
            }
        }
        out
    }

    #[test]
    fn crop_samples_as_the_plain_loop_does() {
        let f = frame(160, 120, |x, y| {
            [
                ((x * 7 + y * 13) % 251) as u8,
                ((x * x + 3 * y) % 253) as u8,
                ((x * y) % 247) as u8,
            ]
        });
        let mut s = Scratch::default();
        let mut out = Vec::new();
        for (center, size, rotation) in [
            ([80.0, 60.0], 90.0, 0.0),
            ([71.3, 52.8], 73.0, 0.21),
            ([20.0, 100.0], 130.0, -0.7),
            ([150.5, 10.5], 40.0, 2.9),
        ] {
            let roi = Roi {
                center,
                size,
                rotation,
            };
            crop(&f, &roi, 48, 1.0 / 127.5, -1.0, &mut out, &mut s);
            let want = crop_reference(&roi, 48, 1.0 / 127.5, -1.0, &s);
            assert!(out == want, "{roi:?}");
        }
    }

    #[test]
    fn an_empty_crop_or_letterbox_is_empty() {
        let f = frame(16, 8, |x, _| [x as u8, 0, 0]);
        let mut out = vec![1.0];
        let mut s = Scratch::default();
        let roi = Roi {
            center: [8.0, 4.0],
            size: 8.0,
            rotation: 0.3,
        };
        crop(&f, &roi, 0, 1.0, 0.0, &mut out, &mut s);
        assert!(out.is_empty());
        out.push(1.0);
        letterbox(&f, 0, 1.0, 0.0, &mut out, &mut s);
        assert!(out.is_empty());
    }

    #[test]
    fn area_weights_sum_to_one() {
        let mut t = Taps::default();
        for (scale, edge) in [
            (0.2, Edge::Replicate),
            (0.37, Edge::Zero),
            (3.0, Edge::Replicate),
        ] {
            t.area(40, 100, scale, -3.3, edge);
            let mut wi = 0;
            for &(_, n) in &t.spans {
                let s: f32 = t.weights[wi..wi + n].iter().sum();
                wi += n;
                if edge == Edge::Replicate {
                    assert!((s - 1.0).abs() < 1e-5, "{scale}: {s}");
                }
            }
        }
    }

    #[test]
    fn letterbox_of_a_flat_frame() {
        let f = frame(64, 32, |_, _| [255, 0, 51]);
        let mut out = Vec::new();
        let lb = letterbox(&f, 16, 1.0 / 255.0, 0.0, &mut out, &mut Scratch::default());
        assert_eq!((lb.scale, lb.pad_x, lb.pad_y), (0.25, 0.0, 4.0));
        // Rows 4..12 hold the picture, the rest is black.
        for y in 0..16 {
            let want = if (4..12).contains(&y) { 1.0 } else { 0.0 };
            for x in 0..16 {
                assert!((out[y * 16 + x] - want).abs() < 1e-5, "({x}, {y})");
                assert!((out[2 * 256 + y * 16 + x] - 0.2 * want).abs() < 1e-5);
                assert_eq!(out[256 + y * 16 + x], 0.0);
            }
        }
        assert_eq!(lb.frame_point(8.0, 8.0), [31.5, 15.5]);
    }

    #[test]
    fn crop_follows_the_region() {
        // A horizontal ramp: the value is the frame's x coordinate.
        let f = frame(200, 100, |x, _| [x as u8, 0, 0]);
        let mut out = Vec::new();
        let mut s = Scratch::default();
        // Unit scale, no rotation: crop pixel i is frame column 50 + i.
        let roi = Roi {
            center: [81.5, 49.5],
            size: 64.0,
            rotation: 0.0,
        };
        crop(&f, &roi, 64, 1.0, 0.0, &mut out, &mut s);
        for i in 0..64 {
            assert!(
                (out[10 * 64 + i] - (50 + i) as f32).abs() < 1e-3,
                "{i}: {}",
                out[i]
            );
        }
        // Turned a quarter turn: the crop's y axis runs along the frame's -x, so crop row j
        // holds frame column 81.5 + 31.5 - j, constant along the row.
        let roi = Roi {
            rotation: std::f32::consts::FRAC_PI_2,
            ..roi
        };
        crop(&f, &roi, 64, 1.0, 0.0, &mut out, &mut s);
        for j in 0..64 {
            let want = 113.0 - j as f32;
            assert!(
                (out[j * 64 + 20] - want).abs() < 1e-2,
                "{j}: {}",
                out[j * 64 + 20]
            );
        }
        // Twice the size: the mean over each pair of columns.
        let roi = Roi {
            size: 128.0,
            rotation: 0.0,
            ..roi
        };
        crop(&f, &roi, 64, 1.0, 0.0, &mut out, &mut s);
        for i in 0..64 {
            // Crop pixel i covers the frame's edge-based [18 + 2i, 20 + 2i]: columns 18 + 2i
            // and 19 + 2i.
            let want = 18.5 + 2.0 * i as f32;
            assert!(
                (out[5 * 64 + i] - want).abs() < 1e-2,
                "{i}: {} {want}",
                out[5 * 64 + i]
            );
        }
    }
}

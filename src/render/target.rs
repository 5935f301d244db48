//! The caller-owned output buffers of a render and their conversion to 8-bit RGB.

use glam::Vec3;

use super::raster::PixelBox;

/// Marks a pixel no triangle covers in [`Target::tri_id`].
pub const NO_TRIANGLE: u32 = u32::MAX;

/// The output of [`Renderer::render`](super::Renderer::render): row-major buffers of
/// `width * height` pixels (index `y * width + x`), reused across frames.
///
/// After a render, for every pixel:
/// - `color`: linear RGB. Covered pixels hold the Phong value, which is *not* clamped: with albedo
///   in [0, 1] it lies in `[0, ambient + diffuse + specular]` and may exceed 1. Uncovered pixels
///   hold the background colour.
/// - `depth`: the camera z (cm) of the surface seen at the pixel centre, `+inf` where uncovered.
/// - `tri_id`: the index of the triangle seen, [`NO_TRIANGLE`] where uncovered.
/// - `bary`: the perspective-correct barycentric weights of the pixel centre in that triangle
///   (summing to 1; the camera-space point is `sum_k bary[k] * vertices_cam[tri[k]]`), zero where
///   uncovered.
///
/// The renderer only clears the [`bbox`](Target::bbox) of the previous render, so it relies on
/// everything outside that box being in the cleared state. If you write into the buffers yourself,
/// call [`invalidate`](Target::invalidate) before the next render.
#[derive(Clone, Debug)]
pub struct Target {
    pub width: u32,
    pub height: u32,
    pub color: Vec<Vec3>,
    pub depth: Vec<f32>,
    pub tri_id: Vec<u32>,
    pub bary: Vec<[f32; 3]>,
    /// Covered-pixel box of the last render, half-open.
    pub(super) covered_box: Option<(u32, u32, u32, u32)>,
    /// The background the colour buffer outside `covered_box` holds; `None`: unknown.
    pub(super) background: Option<Vec3>,
    /// When set, the next render clears every buffer in full.
    pub(super) dirty: bool,
}

impl Target {
    /// Empty buffers for a `width x height` image (colour black until the first render).
    pub fn new(width: u32, height: u32) -> Target {
        let n = width as usize * height as usize;
        Target {
            width,
            height,
            color: vec![Vec3::ZERO; n],
            depth: vec![f32::INFINITY; n],
            tri_id: vec![NO_TRIANGLE; n],
            bary: vec![[0.0; 3]; n],
            covered_box: None,
            background: None,
            dirty: false,
        }
    }

    /// Makes this a `width x height` target (cleared at the next render). Keeps the buffers'
    /// capacity, so a target that only shrinks or regrows does not allocate.
    pub fn resize(&mut self, width: u32, height: u32) {
        if (width, height) == (self.width, self.height) {
            return;
        }
        let n = width as usize * height as usize;
        self.width = width;
        self.height = height;
        self.color.resize(n, Vec3::ZERO);
        self.depth.resize(n, f32::INFINITY);
        self.tri_id.resize(n, NO_TRIANGLE);
        self.bary.resize(n, [0.0; 3]);
        self.covered_box = None;
        self.invalidate();
    }

    /// Makes room for targets of up to `pixels` pixels, so that resizing to them later does
    /// not allocate.
    pub fn reserve(&mut self, pixels: usize) {
        let n = self.len();
        let more = pixels.saturating_sub(n);
        self.color.reserve_exact(more);
        self.depth.reserve_exact(more);
        self.tri_id.reserve_exact(more);
        self.bary.reserve_exact(more);
    }

    /// The number of pixels.
    #[inline]
    pub fn len(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// True for a zero-sized target.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether a triangle covers pixel `i` (`y * width + x`).
    #[inline]
    pub fn covered(&self, i: usize) -> bool {
        self.tri_id[i] != NO_TRIANGLE
    }

    /// The bounding box of the pixels the last render covered, `(x0, y0, x1, y1)` half-open
    /// (`x0 <= x < x1`, `y0 <= y < y1`); `None` when nothing was covered.
    #[inline]
    pub fn bbox(&self) -> Option<(u32, u32, u32, u32)> {
        self.covered_box
    }

    /// Makes the next render clear the whole target (call after writing into the buffers).
    pub fn invalidate(&mut self) {
        self.dirty = true;
        self.background = None;
    }

    /// Prepares a render: clears depth and triangle ids in the previous covered box (or
    /// everything when dirty; the whole colour buffer when the background changed). Returns the
    /// previous box, whose colour and barycentrics [`finish`](Target::finish) restores.
    pub(super) fn begin(&mut self, background: Vec3) -> Option<PixelBox> {
        let dirty = self.dirty;
        let old = self.begin_geometry();
        if dirty || self.background != Some(background) {
            self.color.fill(background);
            self.background = Some(background);
        }
        old
    }

    /// Prepares a depth-only render: as [`begin`](Target::begin), but the colour buffer is left
    /// as it is and marked stale (the next full render refills it).
    pub(super) fn begin_depth(&mut self) -> Option<PixelBox> {
        let old = self.begin_geometry();
        self.background = None;
        old
    }

    /// What both `begin`s clear: depth and triangle ids in the previous covered box, or depth,
    /// ids and barycentrics everywhere when dirty. Returns the previous box.
    fn begin_geometry(&mut self) -> Option<PixelBox> {
        if self.dirty {
            self.depth.fill(f32::INFINITY);
            self.tri_id.fill(NO_TRIANGLE);
            self.bary.fill([0.0; 3]);
            self.dirty = false;
            self.covered_box = None;
            return None;
        }
        let old = self.covered_box.take().map(|(x0, y0, x1, y1)| PixelBox {
            x0: x0 as usize,
            y0: y0 as usize,
            x1: x1 as usize,
            y1: y1 as usize,
        });
        if let Some(o) = old {
            let w = self.width as usize;
            for y in o.y0..o.y1 {
                let r = y * w + o.x0..y * w + o.x1;
                self.depth[r.clone()].fill(f32::INFINITY);
                self.tri_id[r].fill(NO_TRIANGLE);
            }
        }
        old
    }

    /// Ends a render whose shading pass rewrote colour and barycentrics of every pixel in
    /// `region`: restores them in the part of the previous box `old` outside it, and records the
    /// covered box.
    pub(super) fn finish(&mut self, old: Option<PixelBox>, region: PixelBox, covered: PixelBox) {
        let bg = self.background.unwrap_or(Vec3::ZERO);
        if let Some(o) = old {
            let w = self.width as usize;
            let mut wipe = |a: usize, b: usize| {
                if a < b {
                    self.color[a..b].fill(bg);
                    self.bary[a..b].as_flattened_mut().fill(0.0);
                }
            };
            for y in o.y0..o.y1 {
                let row = y * w;
                if region.is_empty() || y < region.y0 || y >= region.y1 {
                    wipe(row + o.x0, row + o.x1);
                } else {
                    wipe(row + o.x0, row + o.x1.min(region.x0));
                    wipe(row + o.x0.max(region.x1), row + o.x1);
                }
            }
        }
        self.covered_box = (!covered.is_empty()).then_some((
            covered.x0 as u32,
            covered.y0 as u32,
            covered.x1 as u32,
            covered.y1 as u32,
        ));
    }
}

#[inline]
fn quantise(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// The colour buffer as 8-bit RGB (clamped to [0, 1], times 255, rounded), row-major, 3 bytes a
/// pixel. `out` is cleared and refilled (no allocation once it has the capacity).
pub fn to_rgb8(target: &Target, out: &mut Vec<u8>) {
    out.clear();
    out.reserve(target.color.len() * 3);
    for c in &target.color {
        out.extend_from_slice(&[quantise(c.x), quantise(c.y), quantise(c.z)]);
    }
}

/// Like [`to_rgb8`], but pixels no triangle covers take their value from `background_rgb8`
/// (same size and layout as the output).
///
/// # Panics
/// If `background_rgb8.len() != 3 * width * height`.
pub fn composite_rgb8(target: &Target, background_rgb8: &[u8], out: &mut Vec<u8>) {
    assert_eq!(
        background_rgb8.len(),
        target.color.len() * 3,
        "composite_rgb8: background has {} bytes, expected {} ({}x{}x3)",
        background_rgb8.len(),
        target.color.len() * 3,
        target.width,
        target.height
    );
    out.clear();
    out.reserve(target.color.len() * 3);
    for ((c, id), bg) in target
        .color
        .iter()
        .zip(&target.tri_id)
        .zip(background_rgb8.chunks_exact(3))
    {
        if *id == NO_TRIANGLE {
            out.extend_from_slice(bg);
        } else {
            out.extend_from_slice(&[quantise(c.x), quantise(c.y), quantise(c.z)]);
        }
    }
}

//! Drawing on 8-bit RGB images: landmarks and a rendered model blended over a picture.

use glam::{Vec2, Vec3};

/// An 8-bit RGB image, row-major, `width * height * 3` bytes.
pub struct RgbImage<'a> {
    pub width: u32,
    pub height: u32,
    pub data: &'a mut [u8],
}

impl RgbImage<'_> {
    #[inline]
    fn put(&mut self, x: i32, y: i32, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.width && (y as u32) < self.height {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }

    /// A small cross at `p` (pixel centres at integers).
    pub fn cross(&mut self, p: Vec2, r: i32, c: [u8; 3]) {
        let (x, y) = (p.x.round() as i32, p.y.round() as i32);
        for d in -r..=r {
            self.put(x + d, y, c);
            self.put(x, y + d, c);
        }
    }

    /// Blends `colour` (linear, in \[0, 1\]) over pixel `i` with opacity `alpha`.
    pub fn blend(&mut self, i: usize, colour: Vec3, alpha: f32) {
        let c = colour.clamp(Vec3::ZERO, Vec3::ONE) * 255.0;
        for (k, v) in c.to_array().iter().enumerate() {
            let o = &mut self.data[i * 3 + k];
            *o = (*o as f32 * (1.0 - alpha) + v * alpha).round() as u8;
        }
    }
}

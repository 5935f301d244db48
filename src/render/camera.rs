//! The pinhole camera.

use glam::{Vec2, Vec3};

/// A pinhole camera, OpenCV axes (x right, y down, z forward), no distortion.
///
/// Pixel centres sit at integer coordinates: pixel `(x, y)` covers `[x - 0.5, x + 0.5] x
/// [y - 0.5, y + 0.5]`, so the image centre is `((width - 1) / 2, (height - 1) / 2)` and a point on
/// the optical axis projects to `(cx, cy)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Focal length in pixels along x.
    pub fx: f32,
    /// Focal length in pixels along y.
    pub fy: f32,
    /// Principal point, pixels.
    pub cx: f32,
    pub cy: f32,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// A camera with square pixels, the principal point at the image centre and a focal length of
    /// `focal_px` (default: the image width, a horizontal field of view of about 53 degrees).
    pub fn new(width: u32, height: u32, focal_px: Option<f32>) -> Camera {
        let f = focal_px.unwrap_or(width as f32);
        Camera {
            fx: f,
            fy: f,
            cx: (width as f32 - 1.0) * 0.5,
            cy: (height as f32 - 1.0) * 0.5,
            width,
            height,
        }
    }

    /// Projects a camera-space point (z > 0) to pixel coordinates.
    #[inline]
    pub fn project(&self, p_cam: Vec3) -> Vec2 {
        let iz = 1.0 / p_cam.z;
        Vec2::new(
            self.fx * p_cam.x * iz + self.cx,
            self.fy * p_cam.y * iz + self.cy,
        )
    }

    /// The direction of the ray through pixel coordinates `px`, scaled to `z = 1` (not unit): the
    /// camera-space point seen at `px` at depth `z` is `z * pixel_ray(px)`.
    #[inline]
    pub fn pixel_ray(&self, px: Vec2) -> Vec3 {
        Vec3::new((px.x - self.cx) / self.fx, (px.y - self.cy) / self.fy, 1.0)
    }

    /// The camera whose pixel `(i, j)` is this camera's pixel `(x0 + i * stride, y0 + j * stride)`,
    /// `nx x ny` pixels: the same rays, so a render through it equals this camera's render at those
    /// pixels (the fitter renders only its sample grid this way).
    pub fn window(&self, x0: u32, y0: u32, stride: u32, nx: u32, ny: u32) -> Camera {
        let s = stride.max(1) as f32;
        Camera {
            fx: self.fx / s,
            fy: self.fy / s,
            cx: (self.cx - x0 as f32) / s,
            cy: (self.cy - y0 as f32) / s,
            width: nx,
            height: ny,
        }
    }

    /// The number of pixels, `width * height`.
    #[inline]
    pub fn n_pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_projects_to_image_centre() {
        let c = Camera::new(640, 480, None);
        assert_eq!(c.fx, 640.0);
        assert_eq!(c.fy, 640.0);
        let p = c.project(Vec3::new(0.0, 0.0, 50.0));
        assert_eq!(p, Vec2::new(319.5, 239.5));
        let q = c.project(Vec3::new(1.0, -2.0, 10.0));
        assert!((q - Vec2::new(319.5 + 64.0, 239.5 - 128.0)).length() < 1e-4);
        let r = c.pixel_ray(q) * 10.0;
        assert!((r - Vec3::new(1.0, -2.0, 10.0)).length() < 1e-5);
        assert_eq!(Camera::new(8, 6, Some(3.0)).fx, 3.0);
    }

    #[test]
    fn window_sees_the_same_rays() {
        let c = Camera::new(640, 480, Some(700.0));
        let w = c.window(100, 60, 4, 50, 40);
        let p = Vec3::new(-3.0, 2.0, 40.0);
        let full = c.project(p);
        let sub = w.project(p);
        assert!((full - (Vec2::new(100.0, 60.0) + sub * 4.0)).length() < 1e-3);
        let r = w.pixel_ray(Vec2::new(7.0, 5.0));
        let r_full = c.pixel_ray(Vec2::new(128.0, 80.0));
        assert!((r - r_full).length() < 1e-6, "{r} vs {r_full}");
    }
}

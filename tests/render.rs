//! Integration tests of the software renderer on hand-built meshes (no embedded model).

use facetrack::model::{Light, Material, Pose, Texture};
use facetrack::render::{
    Camera, MeshRef, NO_TRIANGLE, RenderError, Renderer, TRI_FRONT, Target, composite_rgb8,
    to_rgb8, vertex_normals,
};
use glam::{Mat3, Vec2, Vec3};

/// An owned mesh for the tests.
#[derive(Clone, Debug, Default)]
struct Mesh {
    positions: Vec<Vec3>,
    triangles: Vec<[u16; 3]>,
    material: Vec<Material>,
    uv: Vec<Vec2>,
    albedo: Vec<Vec3>,
}

impl Mesh {
    fn as_ref(&self) -> MeshRef<'_> {
        MeshRef {
            positions: &self.positions,
            triangles: &self.triangles,
            tri_material: &self.material,
            uv: &self.uv,
            albedo: &self.albedo,
        }
    }

    /// Painted triangles of one albedo from positions and indices.
    fn painted(positions: Vec<Vec3>, triangles: Vec<[u16; 3]>, albedo: Vec3) -> Mesh {
        let n = positions.len();
        Mesh {
            material: vec![Material::Sclera; triangles.len()],
            uv: vec![Vec2::ZERO; n],
            albedo: vec![albedo; n],
            positions,
            triangles,
        }
    }

    /// A UV ellipsoid centred at the origin with semi-axes `r`, `rings` latitude bands and `segs`
    /// longitude segments, wound counter-clockwise seen from outside; `Face` material with
    /// `uv = (longitude / 2 pi, 1 - latitude / pi)`.
    fn ellipsoid(r: Vec3, rings: usize, segs: usize) -> Mesh {
        use std::f32::consts::PI;
        let mut m = Mesh::default();
        m.positions.push(Vec3::new(0.0, r.y, 0.0));
        m.uv.push(Vec2::new(0.5, 1.0));
        for i in 1..rings {
            let th = PI * i as f32 / rings as f32;
            for j in 0..segs {
                let ph = 2.0 * PI * j as f32 / segs as f32;
                m.positions.push(Vec3::new(
                    r.x * th.sin() * ph.cos(),
                    r.y * th.cos(),
                    r.z * th.sin() * ph.sin(),
                ));
                m.uv.push(Vec2::new(
                    j as f32 / segs as f32,
                    1.0 - i as f32 / rings as f32,
                ));
            }
        }
        m.positions.push(Vec3::new(0.0, -r.y, 0.0));
        m.uv.push(Vec2::new(0.5, 0.0));
        let south = m.positions.len() - 1;
        let ring = |i: usize, j: usize| 1 + (i - 1) * segs + j % segs;
        let mut tris: Vec<[usize; 3]> = Vec::new();
        for j in 0..segs {
            tris.push([0, ring(1, j), ring(1, j + 1)]);
            tris.push([south, ring(rings - 1, j + 1), ring(rings - 1, j)]);
        }
        for i in 1..rings - 1 {
            for j in 0..segs {
                tris.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
                tris.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
            }
        }
        for t in tris {
            let [a, b, c] = t.map(|i| m.positions[i]);
            // Orient outward (the surface is star-shaped about the origin).
            let t = if (b - a).cross(c - a).dot(a + b + c) > 0.0 {
                t
            } else {
                [t[0], t[2], t[1]]
            };
            m.triangles.push(t.map(|i| i as u16));
        }
        m.material = vec![Material::Face; m.triangles.len()];
        m.albedo = vec![Vec3::splat(0.7); m.positions.len()];
        m
    }
}

fn identity_pose() -> Pose {
    Pose {
        rotation: Mat3::IDENTITY,
        t_cm: Vec3::ZERO,
    }
}

fn flat_texture() -> Texture {
    let mut t = Texture::new(2, 2, Vec2::ZERO, Vec2::ONE);
    t.texels.fill(Vec3::splat(0.5));
    t
}

/// Ambient only: colour = albedo.
fn ambient_light() -> Light {
    Light {
        direction_cam: Vec3::new(0.0, 0.0, -1.0),
        ambient: 1.0,
        diffuse: 0.0,
        specular: 0.0,
        shininess: 1.0,
        ..Light::default()
    }
}

/// The camera-space point with pixel coordinates `(u, v)` at depth `z` for a camera.
fn unproject(cam: &Camera, u: f32, v: f32, z: f32) -> Vec3 {
    Vec3::new((u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z)
}

fn render(
    mesh: &Mesh,
    cam: &Camera,
    pose: &Pose,
    light: &Light,
    texture: &Texture,
) -> (Target, Renderer) {
    let mut r = Renderer::new();
    let mut t = Target::new(cam.width, cam.height);
    r.render(
        &mesh.as_ref(),
        texture,
        cam,
        pose,
        light,
        Vec3::new(0.1, 0.2, 0.3),
        &mut t,
    )
    .unwrap();
    (t, r)
}

fn mask_string(t: &Target) -> String {
    let w = t.width as usize;
    let mut s = String::new();
    for i in 0..t.len() {
        s.push(if t.covered(i) { '#' } else { '.' });
        if i % w == w - 1 {
            s.push('\n');
        }
    }
    s
}

#[test]
fn one_triangle_by_hand() {
    let cam = Camera {
        fx: 10.0,
        fy: 10.0,
        cx: 3.5,
        cy: 2.5,
        width: 8,
        height: 6,
    };
    // Corners at pixel coordinates (0.5, 0.5), (0.5, 4.5), (6.5, 0.5), depth 10: counter-clockwise
    // as the viewer sees it (y down), so the face normal is (0, 0, -1), toward the camera.
    let positions = vec![
        Vec3::new(-3.0, -2.0, 10.0),
        Vec3::new(-3.0, 2.0, 10.0),
        Vec3::new(3.0, -2.0, 10.0),
    ];
    let albedo = Vec3::new(0.8, 0.5, 0.25);
    let mesh = Mesh::painted(positions, vec![[0, 1, 2]], albedo);
    let light = Light {
        direction_cam: Vec3::new(0.0, 0.0, -1.0),
        ambient: 0.3,
        diffuse: 0.5,
        specular: 0.2,
        shininess: 4.0,
        ..Light::default()
    };
    let bg = Vec3::new(0.1, 0.2, 0.3);
    let mut r = Renderer::new();
    let mut t = Target::new(8, 6);
    r.render(
        &mesh.as_ref(),
        &flat_texture(),
        &cam,
        &identity_pose(),
        &light,
        bg,
        &mut t,
    )
    .unwrap();
    // Inside: x >= 1, y >= 1 (centres right of / below the edges at 0.5) and below the hypotenuse
    // 4x + 6y <= 29 (never an equality at integer centres).
    let expected = "\
........
.#####..
.####...
.##.....
.#......
........
";
    assert_eq!(mask_string(&t), expected);
    for y in 0..6usize {
        for x in 0..8usize {
            let i = y * 8 + x;
            if !t.covered(i) {
                assert_eq!(t.tri_id[i], NO_TRIANGLE);
                assert_eq!(t.color[i], bg);
                assert_eq!(t.depth[i], f32::INFINITY);
                continue;
            }
            assert_eq!(t.tri_id[i], 0);
            assert!((t.depth[i] - 10.0).abs() < 1e-5, "depth {}", t.depth[i]);
            // N = L = (0, 0, -1): N.L = 1, R = N, R.V = 10 / |P| with P = (x - 3.5, y - 2.5, 10).
            let (dx, dy) = (x as f64 - 3.5, y as f64 - 2.5);
            let rv = 10.0 / (dx * dx + dy * dy + 100.0).sqrt();
            let spec = 0.2 * rv.powi(4);
            let a = [0.8f64, 0.5, 0.25];
            let c = t.color[i];
            for (k, got) in [c.x, c.y, c.z].into_iter().enumerate() {
                let want = a[k] * (0.3 + 0.5) + spec;
                assert!(
                    (got as f64 - want).abs() < 1e-5,
                    "pixel ({x},{y}) channel {k}: {got} vs {want}"
                );
            }
            // Screen-linear barycentrics (the triangle is parallel to the image plane):
            // corner 1 weight (y - 0.5) / 4, corner 2 weight (x - 0.5) / 6.
            let b = t.bary[i];
            let want = [
                1.0 - (y as f32 - 0.5) / 4.0 - (x as f32 - 0.5) / 6.0,
                (y as f32 - 0.5) / 4.0,
                (x as f32 - 0.5) / 6.0,
            ];
            for k in 0..3 {
                assert!((b[k] - want[k]).abs() < 1e-5, "bary {b:?} vs {want:?}");
            }
        }
    }
    assert_eq!(t.bbox(), Some((1, 1, 6, 5)));
}

/// A triangle of pixel coordinates (counter-clockwise as seen) at depth z.
fn screen_triangle(cam: &Camera, px: [(f32, f32); 3], z: f32) -> [Vec3; 3] {
    px.map(|(u, v)| unproject(cam, u, v, z))
}

#[test]
fn nearer_triangle_wins_in_both_orders() {
    let cam = Camera::new(24, 16, Some(20.0));
    let near = screen_triangle(&cam, [(2.2, 1.3), (3.1, 13.7), (14.6, 8.2)], 10.0);
    let far = screen_triangle(&cam, [(6.3, 2.1), (8.4, 14.9), (21.7, 3.3)], 20.0);
    let single = |tri: [Vec3; 3]| {
        let m = Mesh::painted(tri.to_vec(), vec![[0, 1, 2]], Vec3::ONE);
        render(
            &m,
            &cam,
            &identity_pose(),
            &ambient_light(),
            &flat_texture(),
        )
        .0
    };
    let (tn, tf) = (single(near), single(far));
    let mut overlap = 0;
    for order in [[near, far], [far, near]] {
        let positions: Vec<Vec3> = order.iter().flatten().copied().collect();
        let near_id = if order[0] == near { 0 } else { 1 };
        let mut m = Mesh::painted(positions, vec![[0, 1, 2], [3, 4, 5]], Vec3::ONE);
        m.albedo[3 * near_id..3 * near_id + 3].fill(Vec3::new(1.0, 0.0, 0.0));
        let (t, _) = render(
            &m,
            &cam,
            &identity_pose(),
            &ambient_light(),
            &flat_texture(),
        );
        overlap = 0;
        for i in 0..t.len() {
            if tn.covered(i) {
                assert_eq!(t.tri_id[i], near_id as u32, "pixel {i}");
                assert!((t.depth[i] - 10.0).abs() < 1e-4);
                assert!((t.color[i] - Vec3::new(1.0, 0.0, 0.0)).abs().max_element() < 1e-5);
                overlap += tf.covered(i) as usize;
            } else if tf.covered(i) {
                assert_eq!(t.tri_id[i], 1 - near_id as u32);
                assert!((t.depth[i] - 20.0).abs() < 1e-4);
            } else {
                assert!(!t.covered(i));
            }
        }
    }
    assert!(
        overlap > 10,
        "the triangles should overlap, {overlap} pixels"
    );
}

#[test]
fn clockwise_triangles_are_culled() {
    let cam = Camera::new(16, 12, Some(16.0));
    let tri = screen_triangle(&cam, [(2.0, 2.0), (3.0, 10.0), (13.0, 6.0)], 10.0);
    let ccw = Mesh::painted(tri.to_vec(), vec![[0, 1, 2]], Vec3::ONE);
    let cw = Mesh::painted(tri.to_vec(), vec![[0, 2, 1]], Vec3::ONE);
    let (t, r) = render(
        &ccw,
        &cam,
        &identity_pose(),
        &ambient_light(),
        &flat_texture(),
    );
    assert!((0..t.len()).filter(|&i| t.covered(i)).count() > 20);
    assert_eq!(r.triangle_flags()[0] & TRI_FRONT, TRI_FRONT);
    let (t, r) = render(
        &cw,
        &cam,
        &identity_pose(),
        &ambient_light(),
        &flat_texture(),
    );
    assert!((0..t.len()).all(|i| !t.covered(i)));
    assert_eq!(t.bbox(), None);
    assert_eq!(r.triangle_flags()[0] & TRI_FRONT, 0);
}

#[test]
fn near_plane_rejects_triangles() {
    let cam = Camera::new(16, 12, Some(16.0));
    let mut tri = screen_triangle(&cam, [(2.0, 2.0), (3.0, 10.0), (13.0, 6.0)], 10.0);
    tri[1] = unproject(&cam, 3.0, 10.0, 0.5);
    let m = Mesh::painted(tri.to_vec(), vec![[0, 1, 2]], Vec3::ONE);
    let (t, _) = render(
        &m,
        &cam,
        &identity_pose(),
        &ambient_light(),
        &flat_texture(),
    );
    assert!((0..t.len()).all(|i| !t.covered(i)));
}

/// Mean grey level of the covered pixels left and right of the image centre.
fn left_right(t: &Target, cam: &Camera) -> (f32, f32) {
    let (mut l, mut nl, mut r, mut nr) = (0.0, 0, 0.0, 0);
    for i in 0..t.len() {
        if !t.covered(i) {
            continue;
        }
        let x = (i % t.width as usize) as f32;
        let g = t.color[i].element_sum() / 3.0;
        if x < cam.cx {
            l += g;
            nl += 1;
        } else if x > cam.cx {
            r += g;
            nr += 1;
        }
    }
    assert!(nl > 100 && nr > 100, "{nl} {nr}");
    (l / nl as f32, r / nr as f32)
}

#[test]
fn light_direction_decides_the_bright_side() {
    let cam = Camera::new(64, 48, None);
    let mut sphere = Mesh::ellipsoid(Vec3::splat(5.0), 16, 24);
    sphere.material.fill(Material::Sclera);
    let pose = Pose {
        rotation: Mat3::IDENTITY,
        t_cm: Vec3::new(0.0, 0.0, 30.0),
    };
    let light = |x: f32| Light {
        direction_cam: Vec3::new(x, 0.0, -0.3).normalize(),
        ambient: 0.2,
        diffuse: 0.7,
        specular: 0.1,
        shininess: 10.0,
        ..Light::default()
    };
    // Toward the light: camera +x is the image's right.
    let (t, _) = render(&sphere, &cam, &pose, &light(1.0), &flat_texture());
    let (l, r) = left_right(&t, &cam);
    assert!(r > l + 0.2, "lit from the right: left {l}, right {r}");
    let (t, _) = render(&sphere, &cam, &pose, &light(-1.0), &flat_texture());
    let (l, r) = left_right(&t, &cam);
    assert!(l > r + 0.2, "lit from the left: left {l}, right {r}");
}

/// How many of the single-triangle renders cover each pixel.
fn coverage_counts(mesh: &Mesh, cam: &Camera, pose: &Pose) -> Vec<u32> {
    let mut counts = vec![0u32; cam.n_pixels()];
    let mut r = Renderer::new();
    let mut t = Target::new(cam.width, cam.height);
    for tri in &mesh.triangles {
        let single = Mesh {
            triangles: vec![*tri],
            material: vec![Material::Sclera],
            ..mesh.clone()
        };
        r.render(
            &single.as_ref(),
            &flat_texture(),
            cam,
            pose,
            &ambient_light(),
            Vec3::ZERO,
            &mut t,
        )
        .unwrap();
        for (c, id) in counts.iter_mut().zip(&t.tri_id) {
            *c += (*id != NO_TRIANGLE) as u32;
        }
    }
    counts
}

#[test]
fn quad_shared_edge_covers_each_pixel_once() {
    // Pixel coordinates equal camera x, y at depth 10.
    let cam = Camera {
        fx: 10.0,
        fy: 10.0,
        cx: 0.0,
        cy: 0.0,
        width: 12,
        height: 10,
    };
    // Corners on pixel centres: A (1,1), B (1,7), C (9,7), D (9,1); the diagonal A-C passes
    // through the centre (5,4). Top-left rule: the top (y = 1) and left (x = 1) edges are in,
    // the bottom (y = 7) and right (x = 9) edges out.
    let p = |x: f32, y: f32| Vec3::new(x, y, 10.0);
    let quad = Mesh::painted(
        vec![p(1.0, 1.0), p(1.0, 7.0), p(9.0, 7.0), p(9.0, 1.0)],
        vec![[0, 1, 2], [0, 2, 3]],
        Vec3::ONE,
    );
    let counts = coverage_counts(&quad, &cam, &identity_pose());
    for y in 0..10 {
        for x in 0..12 {
            let want = ((1..=8).contains(&x) && (1..=6).contains(&y)) as u32;
            assert_eq!(counts[y * 12 + x], want, "pixel ({x},{y})");
        }
    }
    let (t, _) = render(
        &quad,
        &cam,
        &identity_pose(),
        &ambient_light(),
        &flat_texture(),
    );
    for (i, c) in counts.iter().enumerate() {
        assert_eq!(t.covered(i), *c == 1);
    }
    // The diagonal's centre (5,4) and the corner A belong to the upper-right triangle, whose
    // diagonal is a left edge.
    assert_eq!(t.tri_id[4 * 12 + 5], 1);
    assert_eq!(t.tri_id[12 + 1], 1);
    assert_eq!(t.bbox(), Some((1, 1, 9, 7)));
}

/// A small deterministic generator (64-bit LCG).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

#[test]
fn jittered_grid_has_no_gaps_and_no_double_cover() {
    let cam = Camera::new(36, 26, Some(30.0));
    let mut rng = Lcg(7);
    let (nx, ny) = (7usize, 5usize);
    let mut positions = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            let (mut u, mut v) = (0.5 + 5.0 * i as f32, 0.5 + 5.0 * j as f32);
            if i > 0 && i < nx - 1 && j > 0 && j < ny - 1 {
                // Interior vertices on pixel centres, so many edges pass through centres.
                u = (u - 0.5) + (rng.next() * 3.0).floor() - 1.0;
                v = (v - 0.5) + (rng.next() * 3.0).floor() - 1.0;
            }
            let z = 10.0 + 4.0 * rng.next();
            positions.push(unproject(&cam, u, v, z));
        }
    }
    let mut triangles = Vec::new();
    for j in 0..ny - 1 {
        for i in 0..nx - 1 {
            let k = |i: usize, j: usize| (j * nx + i) as u16;
            // Alternate the diagonal.
            if (i + j) % 2 == 0 {
                triangles.push([k(i, j), k(i, j + 1), k(i + 1, j + 1)]);
                triangles.push([k(i, j), k(i + 1, j + 1), k(i + 1, j)]);
            } else {
                triangles.push([k(i, j), k(i, j + 1), k(i + 1, j)]);
                triangles.push([k(i + 1, j), k(i, j + 1), k(i + 1, j + 1)]);
            }
        }
    }
    let grid = Mesh::painted(positions, triangles, Vec3::ONE);
    let counts = coverage_counts(&grid, &cam, &identity_pose());
    let w = cam.width as usize;
    for (i, c) in counts.iter().enumerate() {
        let (x, y) = (i % w, i / w);
        let want = ((1..=30).contains(&x) && (1..=20).contains(&y)) as u32;
        assert_eq!(*c, want, "pixel ({x},{y})");
    }
}

#[test]
fn barycentrics_are_perspective_correct() {
    let cam = Camera::new(80, 60, Some(70.0));
    // A quad tilted 60 degrees about the vertical axis and 20 about the horizontal one.
    let s = 6.0;
    let quad = Mesh::painted(
        vec![
            Vec3::new(-s, -s, 0.0),
            Vec3::new(-s, s, 0.0),
            Vec3::new(s, s, 0.0),
            Vec3::new(s, -s, 0.0),
        ],
        vec![[0, 1, 2], [0, 2, 3]],
        Vec3::ONE,
    );
    for angle in [60f32, -60.0] {
        let pose = Pose {
            rotation: Mat3::from_rotation_y(angle.to_radians()) * Mat3::from_rotation_x(0.35),
            t_cm: Vec3::new(1.0, 0.5, 20.0),
        };
        let (t, r) = render(&quad, &cam, &pose, &ambient_light(), &flat_texture());
        let vc = r.vertices_cam();
        let mut n = 0;
        let mut max_affine_error = 0.0f32;
        for i in 0..t.len() {
            if !t.covered(i) {
                continue;
            }
            n += 1;
            let b = t.bary[i];
            let tri = quad.triangles[t.tri_id[i] as usize].map(usize::from);
            let p = vc[tri[0]] * b[0] + vc[tri[1]] * b[1] + vc[tri[2]] * b[2];
            let px = Vec2::new((i % t.width as usize) as f32, (i / t.width as usize) as f32);
            let ray = cam.pixel_ray(px);
            let ang = p.cross(ray).length().atan2(p.dot(ray));
            assert!(ang < 1e-4, "angle {ang} at {px}");
            assert!((b.iter().sum::<f32>() - 1.0).abs() < 1e-5);
            assert!(b.iter().all(|&w| w > -1e-3));
            assert!((t.depth[i] - p.z).abs() < 1e-4 * p.z);
            // Screen-space (affine) weights would put the point off the ray.
            let pr = tri.map(|k| r.projected()[k]);
            let area = (pr[1] - pr[0]).perp_dot(pr[2] - pr[0]);
            let a1 = (px - pr[0]).perp_dot(pr[2] - pr[0]) / -area;
            max_affine_error = max_affine_error.max((a1 - b[1]).abs());
        }
        assert!(n > 300, "{n} pixels");
        assert!(
            max_affine_error > 0.02,
            "the test scene should be strongly perspective"
        );
    }
}

#[test]
fn texture_is_sampled_on_the_correct_sides() {
    let cam = Camera {
        fx: 10.0,
        fy: 10.0,
        cx: 0.0,
        cy: 0.0,
        width: 32,
        height: 8,
    };
    let (red, blue) = (Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 0.0, 1.0));
    let mut tex = Texture::new(4, 2, Vec2::ZERO, Vec2::ONE);
    for y in 0..2 {
        for x in 0..4 {
            tex.texels[y * 4 + x] = if x < 2 { red } else { blue };
        }
    }
    let p = |x: f32, y: f32| Vec3::new(x, y, 10.0);
    let quad = Mesh {
        positions: vec![p(0.5, 0.5), p(0.5, 6.5), p(30.5, 6.5), p(30.5, 0.5)],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        material: vec![Material::Face; 2],
        uv: vec![
            Vec2::new(0.0, 1.0),
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(1.0, 1.0),
        ],
        albedo: vec![Vec3::new(0.0, 1.0, 0.0); 4],
    };
    let (t, _) = render(&quad, &cam, &identity_pose(), &ambient_light(), &tex);
    let mut mixed = 0;
    for y in 1..=6usize {
        for x in 1..=30usize {
            let i = y * 32 + x;
            assert!(t.covered(i));
            let c = t.color[i];
            // u = (x - 0.5) / 30; texel columns 0 and 1 (u < 1/3) are red, 2 and 3 (u > 2/3) blue.
            if x <= 10 {
                assert!((c - red).abs().max_element() < 1e-5, "({x},{y}) {c}");
            } else if x >= 21 {
                assert!((c - blue).abs().max_element() < 1e-5, "({x},{y}) {c}");
            } else {
                assert!(c.x > 0.0 && c.z > 0.0 && c.y == 0.0, "({x},{y}) {c}");
                mixed += 1;
            }
        }
    }
    assert!(mixed > 0);
}

#[test]
fn angle_weighted_normals_of_a_cube_are_symmetric() {
    // A cube (corners at +-1) whose faces are split along different diagonals: a corner touches
    // one or two triangles of a face, yet each face's angles at a corner sum to 90 degrees, so
    // only angle weighting gives the symmetric corner normal.
    let mut positions = Vec::new();
    for i in 0..8 {
        positions.push(
            Vec3::new((i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32) * 2.0 - 1.0,
        );
    }
    let quads: [[u16; 4]; 6] = [
        [0, 2, 3, 1], // z = -1
        [4, 5, 7, 6], // z = +1
        [0, 1, 5, 4], // y = -1
        [2, 6, 7, 3], // y = +1
        [0, 4, 6, 2], // x = -1
        [1, 3, 7, 5], // x = +1
    ];
    let mut triangles = Vec::new();
    for (k, q) in quads.iter().enumerate() {
        if k < 3 {
            triangles.push([q[0], q[1], q[2]]);
            triangles.push([q[0], q[2], q[3]]);
        } else {
            triangles.push([q[0], q[1], q[3]]);
            triangles.push([q[1], q[2], q[3]]);
        }
    }
    for t in &triangles {
        let [a, b, c] = t.map(|i| positions[i as usize]);
        assert!((b - a).cross(c - a).dot(a + b + c) > 0.0, "outward winding");
    }
    let mut normals = vec![Vec3::ZERO; 8];
    vertex_normals(&positions, &triangles, &mut normals);
    for (p, n) in positions.iter().zip(&normals) {
        assert!((*n - p.normalize()).length() < 1e-5, "{p} -> {n}");
    }
}

#[test]
fn sphere_normals_are_radial_and_in_camera_space() {
    let sphere = Mesh::ellipsoid(Vec3::splat(3.0), 12, 16);
    let pose = Pose {
        rotation: Mat3::from_rotation_y(0.7) * Mat3::from_rotation_x(-0.4),
        t_cm: Vec3::new(2.0, -1.0, 40.0),
    };
    let (_, r) = render(
        &sphere,
        &Camera::new(64, 48, None),
        &pose,
        &ambient_light(),
        &flat_texture(),
    );
    for (v, n) in r.vertices_cam().iter().zip(r.normals_cam()) {
        let radial = (*v - pose.t_cm).normalize();
        assert!(n.dot(radial) > 0.995, "{n} vs {radial}");
        assert!((n.length() - 1.0).abs() < 1e-5);
    }
    for (v, p) in r.vertices_cam().iter().zip(r.projected()) {
        assert!((Camera::new(64, 48, None).project(*v) - *p).length() < 1e-4);
    }
}

/// A textured ellipsoid (texels from seed `seed`) with every `mouth_every`-th triangle painted.
fn textured_sphere(seed: u64, mouth_every: usize) -> (Mesh, Texture) {
    let mut sphere = Mesh::ellipsoid(Vec3::new(4.0, 5.0, 3.0), 14, 20);
    let mut tex = Texture::new(16, 16, Vec2::ZERO, Vec2::ONE);
    let mut rng = Lcg(seed);
    for t in &mut tex.texels {
        *t = Vec3::new(rng.next(), rng.next(), rng.next());
    }
    for (k, m) in sphere.material.iter_mut().enumerate() {
        if k % mouth_every == 0 {
            *m = Material::Mouth;
        }
    }
    (sphere, tex)
}

/// Renders each frame of a sequence into one reused target and checks every buffer equals a
/// fresh target's render (the partial clear leaves nothing behind).
#[test]
fn reused_target_matches_fresh_renders() {
    let cam = Camera::new(96, 72, None);
    let (sphere, tex) = textured_sphere(3, 5);
    let frames = [
        (Vec3::new(0.0, 0.0, 20.0), Vec3::ZERO),
        (Vec3::new(3.0, 1.0, 60.0), Vec3::ZERO),
        (Vec3::new(-8.0, -5.0, 25.0), Vec3::ZERO),
        (Vec3::new(-8.0, -5.0, 25.0), Vec3::new(0.5, 0.5, 0.5)),
        (Vec3::new(0.0, 0.0, -30.0), Vec3::new(0.5, 0.5, 0.5)), // behind the camera
        (Vec3::new(100.0, 0.0, 20.0), Vec3::new(0.5, 0.5, 0.5)), // off screen
        (Vec3::new(1.0, 2.0, 30.0), Vec3::new(0.5, 0.5, 0.5)),
    ];
    let mut reused = Target::new(96, 72);
    let mut r = Renderer::new();
    for (k, (t_cm, bg)) in frames.iter().enumerate() {
        let pose = Pose {
            rotation: Mat3::from_rotation_y(0.3 * k as f32),
            t_cm: *t_cm,
        };
        let light = Light::default();
        r.render(
            &sphere.as_ref(),
            &tex,
            &cam,
            &pose,
            &light,
            *bg,
            &mut reused,
        )
        .unwrap();
        let mut fresh = Target::new(96, 72);
        Renderer::new()
            .render(&sphere.as_ref(), &tex, &cam, &pose, &light, *bg, &mut fresh)
            .unwrap();
        assert_eq!(reused.color, fresh.color, "frame {k}");
        assert_eq!(reused.depth, fresh.depth, "frame {k}");
        assert_eq!(reused.tri_id, fresh.tri_id, "frame {k}");
        assert_eq!(reused.bary, fresh.bary, "frame {k}");
        assert_eq!(reused.bbox(), fresh.bbox(), "frame {k}");
        // The box is exactly the covered pixels' bounding box.
        let w = 96usize;
        let cov: Vec<(usize, usize)> = (0..reused.len())
            .filter(|&i| reused.covered(i))
            .map(|i| (i % w, i / w))
            .collect();
        let want = (!cov.is_empty()).then(|| {
            let x0 = cov.iter().map(|c| c.0).min().unwrap() as u32;
            let x1 = cov.iter().map(|c| c.0).max().unwrap() as u32 + 1;
            let y0 = cov.iter().map(|c| c.1).min().unwrap() as u32;
            let y1 = cov.iter().map(|c| c.1).max().unwrap() as u32 + 1;
            (x0, y0, x1, y1)
        });
        assert_eq!(reused.bbox(), want, "frame {k}");
        assert_eq!(want.is_none(), k == 4 || k == 5, "frame {k}");
    }
    // After writing into the buffers, invalidate() restores a full clear.
    reused.color.fill(Vec3::splat(9.0));
    reused.tri_id.fill(3);
    reused.invalidate();
    let pose = Pose {
        rotation: Mat3::IDENTITY,
        t_cm: Vec3::new(0.0, 0.0, 50.0),
    };
    r.render(
        &sphere.as_ref(),
        &tex,
        &cam,
        &pose,
        &Light::default(),
        Vec3::ZERO,
        &mut reused,
    )
    .unwrap();
    let mut fresh = Target::new(96, 72);
    Renderer::new()
        .render(
            &sphere.as_ref(),
            &tex,
            &cam,
            &pose,
            &Light::default(),
            Vec3::ZERO,
            &mut fresh,
        )
        .unwrap();
    assert_eq!(reused.color, fresh.color);
    assert_eq!(reused.tri_id, fresh.tri_id);
}

#[test]
fn depth_only_renders_match_full_ones_and_leave_the_target_reusable() {
    let cam = Camera::new(96, 72, None);
    let (sphere, tex) = textured_sphere(5, 4);
    let light = Light::default();
    let bg = Vec3::new(0.2, 0.3, 0.4);
    let mut reused = Target::new(96, 72);
    let mut r = Renderer::new();
    // Depth-only and full renders in turn on one target, moving the sphere (off screen once).
    for k in 0..8 {
        let pose = Pose {
            rotation: Mat3::from_rotation_y(0.4 * k as f32),
            t_cm: Vec3::new(
                if k == 5 { 100.0 } else { k as f32 - 4.0 },
                1.0,
                22.0 + 3.0 * k as f32,
            ),
        };
        let mut fresh = Target::new(96, 72);
        Renderer::new()
            .render(&sphere.as_ref(), &tex, &cam, &pose, &light, bg, &mut fresh)
            .unwrap();
        if k % 3 == 1 {
            r.render(&sphere.as_ref(), &tex, &cam, &pose, &light, bg, &mut reused)
                .unwrap();
            assert_eq!(reused.color, fresh.color, "frame {k}");
        } else {
            r.render_depth(&sphere.as_ref(), &cam, &pose, &mut reused)
                .unwrap();
            // The colour is stale after a depth-only render: whatever it holds, the next full
            // render does not depend on it.
            reused.color.fill(Vec3::splat(7.0));
        }
        assert_eq!(reused.depth, fresh.depth, "frame {k}");
        assert_eq!(reused.tri_id, fresh.tri_id, "frame {k}");
        assert_eq!(reused.bary, fresh.bary, "frame {k}");
        assert_eq!(reused.bbox(), fresh.bbox(), "frame {k}");
    }
}

#[test]
fn render_does_not_reallocate() {
    let cam = Camera::new(64, 48, None);
    let sphere = Mesh::ellipsoid(Vec3::splat(4.0), 12, 18);
    let mut r = Renderer::new();
    let mut t = Target::new(64, 48);
    let pose = |z: f32| Pose {
        rotation: Mat3::IDENTITY,
        t_cm: Vec3::new(0.0, 0.0, z),
    };
    r.render(
        &sphere.as_ref(),
        &flat_texture(),
        &cam,
        &pose(30.0),
        &Light::default(),
        Vec3::ZERO,
        &mut t,
    )
    .unwrap();
    let ptrs = (
        t.color.as_ptr(),
        t.depth.as_ptr(),
        t.tri_id.as_ptr(),
        t.bary.as_ptr(),
        r.vertices_cam().as_ptr(),
        r.normals_cam().as_ptr(),
        r.projected().as_ptr(),
        r.triangle_flags().as_ptr(),
    );
    for z in [20.0, 40.0, 25.0] {
        r.render(
            &sphere.as_ref(),
            &flat_texture(),
            &cam,
            &pose(z),
            &Light::default(),
            Vec3::ONE,
            &mut t,
        )
        .unwrap();
        let now = (
            t.color.as_ptr(),
            t.depth.as_ptr(),
            t.tri_id.as_ptr(),
            t.bary.as_ptr(),
            r.vertices_cam().as_ptr(),
            r.normals_cam().as_ptr(),
            r.projected().as_ptr(),
            r.triangle_flags().as_ptr(),
        );
        assert_eq!(ptrs, now);
    }
}

#[test]
fn bad_inputs_are_refused_with_expected_and_got() {
    let cam = Camera::new(16, 12, None);
    let tri = screen_triangle(&cam, [(2.0, 2.0), (3.0, 10.0), (13.0, 6.0)], 10.0);
    let good = Mesh::painted(tri.to_vec(), vec![[0, 1, 2]], Vec3::ONE);
    let mut r = Renderer::new();
    let go = |r: &mut Renderer, m: &Mesh, t: &mut Target| {
        r.render(
            &m.as_ref(),
            &flat_texture(),
            &cam,
            &identity_pose(),
            &Light::default(),
            Vec3::ZERO,
            t,
        )
    };
    let mut t = Target::new(16, 12);
    assert_eq!(go(&mut r, &good, &mut t), Ok(()));

    let e = go(&mut r, &good, &mut Target::new(15, 12)).unwrap_err();
    assert!(matches!(e, RenderError::TargetSize { .. }));
    let msg = e.to_string();
    assert!(msg.contains("15x12") && msg.contains("16x12"), "{msg}");

    let mut m = good.clone();
    m.uv.pop();
    let msg = go(&mut r, &m, &mut t).unwrap_err().to_string();
    assert!(
        msg.contains("uv") && msg.contains('2') && msg.contains('3'),
        "{msg}"
    );

    let mut m = good.clone();
    m.material.push(Material::Face);
    let msg = go(&mut r, &m, &mut t).unwrap_err().to_string();
    assert!(
        msg.contains("tri_material") && msg.contains('2') && msg.contains('1'),
        "{msg}"
    );

    let mut m = good.clone();
    m.triangles.push([0, 7, 1]);
    m.material.push(Material::Face);
    let e = go(&mut r, &m, &mut t).unwrap_err();
    assert_eq!(
        e,
        RenderError::IndexOutOfRange {
            triangle: 1,
            vertex: 7,
            n_vertices: 3
        }
    );
    assert!(e.to_string().contains('7') && e.to_string().contains('3'));

    let mut t2 = Target::new(16, 12);
    t2.depth.pop();
    assert!(matches!(
        go(&mut r, &good, &mut t2),
        Err(RenderError::TargetBuffer { .. })
    ));
}

#[test]
fn rgb8_conversion_and_compositing() {
    let cam = Camera::new(16, 12, Some(16.0));
    let tri = screen_triangle(&cam, [(2.0, 2.0), (3.0, 10.0), (13.0, 6.0)], 10.0);
    let m = Mesh::painted(tri.to_vec(), vec![[0, 1, 2]], Vec3::new(1.5, 0.4, -0.2));
    let mut r = Renderer::new();
    let mut t = Target::new(16, 12);
    let bg = Vec3::new(0.0, 1.0, 0.25);
    r.render(
        &m.as_ref(),
        &flat_texture(),
        &cam,
        &identity_pose(),
        &ambient_light(),
        bg,
        &mut t,
    )
    .unwrap();
    let mut rgb = Vec::new();
    to_rgb8(&t, &mut rgb);
    assert_eq!(rgb.len(), 16 * 12 * 3);
    let image: Vec<u8> = (0..16 * 12 * 3).map(|i| (i % 251) as u8).collect();
    let mut comp = Vec::new();
    composite_rgb8(&t, &image, &mut comp);
    for i in 0..t.len() {
        let px = &rgb[3 * i..3 * i + 3];
        if t.covered(i) {
            // 1.5 clamps to 255, 0.4 gives 102, -0.2 clamps to 0.
            assert_eq!(px, &[255, 102, 0]);
            assert_eq!(&comp[3 * i..3 * i + 3], px);
        } else {
            assert_eq!(px, &[0, 255, 64]);
            assert_eq!(&comp[3 * i..3 * i + 3], &image[3 * i..3 * i + 3]);
        }
    }
}

#[test]
fn window_render_equals_full_render_at_its_pixels() {
    // The fitter renders only its sample grid through `Camera::window`; it must see what a full
    // render sees there (coverage, triangle, colour).
    let cam = Camera::new(160, 120, Some(150.0));
    let sphere = Mesh::ellipsoid(Vec3::new(4.0, 5.0, 3.0), 14, 20);
    let mut tex = Texture::new(16, 16, Vec2::ZERO, Vec2::ONE);
    let mut rng = Lcg(11);
    for t in &mut tex.texels {
        *t = Vec3::new(rng.next(), rng.next(), rng.next());
    }
    let pose = Pose {
        rotation: Mat3::from_rotation_y(0.4) * Mat3::from_rotation_x(-0.2),
        t_cm: Vec3::new(0.5, -0.3, 22.0),
    };
    let light = Light {
        direction_cam: Vec3::new(0.3, -0.4, -0.87).normalize(),
        ambient: 0.4,
        diffuse: 0.6,
        specular: 0.2,
        shininess: 12.0,
        ..Light::default()
    };
    let (full, _) = render(&sphere, &cam, &pose, &light, &tex);
    let (x0, y0, stride) = (37u32, 21u32, 3u32);
    let (nx, ny) = ((160 - x0).div_ceil(stride), (120 - y0).div_ceil(stride));
    let (win, _) = render(
        &sphere,
        &cam.window(x0, y0, stride, nx, ny),
        &pose,
        &light,
        &tex,
    );
    let (mut same_tri, mut n, mut off, mut worst) = (0, 0, 0, 0.0f32);
    for j in 0..ny {
        for i in 0..nx {
            let a = ((y0 + j * stride) * 160 + x0 + i * stride) as usize;
            let b = (j * nx + i) as usize;
            n += 1;
            if full.tri_id[a] == win.tri_id[b] {
                same_tri += 1;
                let d = (full.color[a] - win.color[b]).abs().max_element();
                off += (d > 1e-3) as usize;
                worst = worst.max(d);
            }
        }
    }
    // Snapping to 1/256 of a window pixel may move a few edge pixels to the neighbour triangle.
    assert!(
        same_tri * 100 >= n * 99,
        "{same_tri} of {n} pixels agree on the triangle"
    );
    // Both renders snap vertices to 1/256 pixel (of their own pixels): on grazing triangles at the
    // limb that moves the barycentrics visibly; elsewhere the colours agree.
    assert!(
        off * 50 <= n,
        "{off} of {n} pixels differ by more than 1e-3"
    );
    assert!(worst < 0.03, "largest colour difference {worst}");
}

/// The camera's colour response maps each covered pixel's channel by its gain and offset and
/// leaves the background alone.
#[test]
fn the_colour_response_scales_and_shifts_each_channel_of_covered_pixels() {
    let cam = Camera::new(64, 48, None);
    let sphere = Mesh::ellipsoid(Vec3::new(4.0, 5.0, 3.0), 14, 20);
    let mut tex = Texture::new(16, 16, Vec2::ZERO, Vec2::ONE);
    let mut rng = Lcg(5);
    for t in &mut tex.texels {
        *t = Vec3::new(rng.next(), rng.next(), rng.next());
    }
    let pose = Pose {
        rotation: Mat3::from_rotation_y(0.3),
        t_cm: Vec3::new(0.0, 0.0, 30.0),
    };
    let plain = Light {
        direction_cam: Vec3::new(0.3, -0.4, -0.87).normalize(),
        specular: 0.2,
        ..Light::default()
    };
    let graded = Light {
        gain: Vec3::new(1.3, 1.0, 0.7),
        offset: Vec3::new(0.05, -0.02, 0.1),
        ..plain
    };
    let (a, _) = render(&sphere, &cam, &pose, &plain, &tex);
    let (b, _) = render(&sphere, &cam, &pose, &graded, &tex);
    let mut covered = 0;
    for i in 0..a.len() {
        assert_eq!(a.tri_id[i], b.tri_id[i]);
        let want = if a.tri_id[i] == u32::MAX {
            a.color[i]
        } else {
            covered += 1;
            graded.gain * a.color[i] + graded.offset
        };
        assert!((b.color[i] - want).abs().max_element() < 1e-6, "pixel {i}");
    }
    assert!(covered > 200, "{covered} covered pixels");
}

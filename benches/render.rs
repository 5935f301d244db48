//! Render benchmark: a 640x480 image of a face-sized textured ellipsoid (738 vertices, 1472
//! triangles) 50 cm in front of a camera with a 640 px focal length, on one core.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use facetrack::model::{Euler, Light, Material, Pose, Texture};
use facetrack::render::{Camera, MeshRef, Renderer, Target};
use glam::{Vec2, Vec3};

struct Mesh {
    positions: Vec<Vec3>,
    triangles: Vec<[u16; 3]>,
    material: Vec<Material>,
    uv: Vec<Vec2>,
    albedo: Vec<Vec3>,
}

/// A UV ellipsoid with semi-axes `r` (model axes: y up, z out of the face), counter-clockwise
/// seen from outside, `Face` material except a band of painted triangles (like eyes and mouth).
fn ellipsoid(r: Vec3, rings: usize, segs: usize) -> Mesh {
    use std::f32::consts::PI;
    let mut positions = vec![Vec3::new(0.0, r.y, 0.0)];
    let mut uv = vec![Vec2::new(0.5, 1.0)];
    for i in 1..rings {
        let th = PI * i as f32 / rings as f32;
        for j in 0..segs {
            let ph = 2.0 * PI * j as f32 / segs as f32;
            positions.push(Vec3::new(
                r.x * th.sin() * ph.cos(),
                r.y * th.cos(),
                r.z * th.sin() * ph.sin(),
            ));
            uv.push(Vec2::new(
                j as f32 / segs as f32,
                1.0 - i as f32 / rings as f32,
            ));
        }
    }
    positions.push(Vec3::new(0.0, -r.y, 0.0));
    uv.push(Vec2::new(0.5, 0.0));
    let south = positions.len() - 1;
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
    let triangles: Vec<[u16; 3]> = tris
        .into_iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| positions[i]);
            let t = if (b - a).cross(c - a).dot(a + b + c) > 0.0 {
                t
            } else {
                [t[0], t[2], t[1]]
            };
            t.map(|i| i as u16)
        })
        .collect();
    let material = (0..triangles.len())
        .map(|k| {
            if k % 23 == 0 {
                Material::Sclera
            } else {
                Material::Face
            }
        })
        .collect();
    let albedo = positions.iter().map(|p| (*p / r).abs()).collect();
    Mesh {
        positions,
        triangles,
        material,
        uv,
        albedo,
    }
}

/// A 128x128 texture from a fixed formula.
fn texture() -> Texture {
    let mut t = Texture::new(128, 128, Vec2::ZERO, Vec2::ONE);
    for y in 0..128 {
        for x in 0..128 {
            let (u, v) = (x as f32 / 127.0, y as f32 / 127.0);
            t.texels[y * 128 + x] = Vec3::new(
                0.6 + 0.3 * (9.0 * u).sin() * (7.0 * v).cos(),
                0.45 + 0.2 * (13.0 * u + 3.0 * v).sin(),
                0.35 + 0.15 * ((x ^ y) & 15) as f32 / 15.0,
            );
        }
    }
    t
}

fn bench_render(c: &mut Criterion) {
    let mesh = ellipsoid(Vec3::new(7.5, 9.5, 8.5), 24, 32);
    let mref = MeshRef {
        positions: &mesh.positions,
        triangles: &mesh.triangles,
        tri_material: &mesh.material,
        uv: &mesh.uv,
        albedo: &mesh.albedo,
    };
    let tex = texture();
    let cam = Camera::new(640, 480, Some(640.0));
    let light = Light::default();
    let bg = Vec3::new(0.2, 0.2, 0.2);
    let mut renderer = Renderer::new();
    let mut target = Target::new(640, 480);
    let frontal = Pose::from_euler(Euler::default(), Vec3::new(0.0, 0.0, 50.0));
    let turned = Pose::from_euler(
        Euler {
            yaw: 25.0,
            pitch: -10.0,
            roll: 5.0,
        },
        Vec3::new(2.0, -1.0, 50.0),
    );
    // Sanity: the ellipsoid covers about pi * 96 * 122 pixels (7.5 x 9.5 cm at 12.8 px/cm).
    renderer
        .render(&mref, &tex, &cam, &frontal, &light, bg, &mut target)
        .unwrap();
    let covered = (0..target.len()).filter(|&i| target.covered(i)).count();
    assert!(covered > 35_000, "{covered} pixels covered");
    println!(
        "mesh: {} vertices, {} triangles; {covered} pixels covered, bbox {:?}",
        mesh.positions.len(),
        mesh.triangles.len(),
        target.bbox()
    );

    let mut g = c.benchmark_group("render");
    g.bench_function("640x480_face_ellipsoid_frontal", |b| {
        b.iter(|| {
            renderer
                .render(
                    black_box(&mref),
                    &tex,
                    &cam,
                    black_box(&frontal),
                    &light,
                    bg,
                    &mut target,
                )
                .unwrap();
            black_box(target.color[240 * 640 + 320]);
        })
    });
    g.bench_function("640x480_face_ellipsoid_turned", |b| {
        b.iter(|| {
            renderer
                .render(
                    black_box(&mref),
                    &tex,
                    &cam,
                    black_box(&turned),
                    &light,
                    bg,
                    &mut target,
                )
                .unwrap();
            black_box(target.color[240 * 640 + 320]);
        })
    });
    // Alternating poses: the clear has to wipe the previous frame's box.
    let mut k = 0u32;
    g.bench_function("640x480_face_ellipsoid_alternating", |b| {
        b.iter(|| {
            k += 1;
            let pose = if k.is_multiple_of(2) {
                &frontal
            } else {
                &turned
            };
            renderer
                .render(
                    black_box(&mref),
                    &tex,
                    &cam,
                    black_box(pose),
                    &light,
                    bg,
                    &mut target,
                )
                .unwrap();
            black_box(target.color[240 * 640 + 320]);
        })
    });
    // The depth-only render the output stage's landmark visibility uses (same geometry).
    g.bench_function("640x480_face_ellipsoid_depth_only_frontal", |b| {
        b.iter(|| {
            renderer
                .render_depth(black_box(&mref), &cam, black_box(&frontal), &mut target)
                .unwrap();
            black_box(target.depth[240 * 640 + 320]);
        })
    });
    g.finish();
}

/// The embedded 735-vertex model (mean face, mean texture, default light), frontal and turned,
/// 50 cm in front of a 640 px focal length camera.
fn bench_model(c: &mut Criterion) {
    let m = facetrack::model::embedded().expect("embedded model");
    let cam = Camera::new(640, 480, None);
    let mut shape = Vec::new();
    m.shape(&[], &[], &[[0.0; 2]; 2], &mut shape);
    let mesh = MeshRef {
        positions: &shape,
        triangles: &m.triangles,
        tri_material: &m.tri_material,
        uv: &m.uv,
        albedo: &m.albedo,
    };
    let tex = m.texture.mean.clone();
    let light = Light::default();
    let mut r = Renderer::new();
    let mut t = Target::new(640, 480);
    let mut g = c.benchmark_group("render_model");
    for (name, yaw) in [
        ("640x480_model_frontal", 0.0f32),
        ("640x480_model_yaw30", 30.0),
    ] {
        let pose = Pose::from_euler(
            Euler {
                yaw,
                ..Default::default()
            },
            Vec3::new(0.0, 0.0, 50.0),
        );
        r.render(&mesh, &tex, &cam, &pose, &light, Vec3::ZERO, &mut t)
            .expect("render");
        let covered = t.tri_id.iter().filter(|&&v| v != u32::MAX).count();
        eprintln!("{name}: {covered} covered pixels");
        g.bench_function(name, |b| {
            b.iter(|| {
                r.render(
                    black_box(&mesh),
                    &tex,
                    &cam,
                    &pose,
                    &light,
                    Vec3::ZERO,
                    &mut t,
                )
                .expect("render")
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench_render, bench_model);
criterion_main!(benches);

//! The scripted motion of a synthetic clip: smooth random trajectories (sums of sinusoids with
//! random frequencies and phases), expression events that rise and fall a few at a time, blinks.

use super::Preset;
use crate::model::{Euler, FaceModel, Gaze, Light};
use glam::Vec3;
use std::f32::consts::TAU;

/// A small deterministic generator (xorshift64*), so clips depend only on their seed.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.uniform()
    }
    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f32 {
        let u1 = self.uniform().max(1e-7);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
    }
}

/// A smooth signal in [-amplitude, amplitude]: three sinusoids with random periods and phases.
#[derive(Clone, Debug)]
pub struct Smooth {
    terms: [(f32, f32, f32); 3],
    amplitude: f32,
}

impl Smooth {
    /// `min_period` frames is the shortest period used.
    pub fn new(rng: &mut Rng, amplitude: f32, min_period: f32) -> Smooth {
        let mut terms = [(0.0, 0.0, 0.0); 3];
        let weights = [0.6, 0.3, 0.1];
        for (k, t) in terms.iter_mut().enumerate() {
            let period = min_period * rng.range(1.0, 2.5) * (3 - k) as f32 / 1.5;
            *t = (weights[k], TAU / period, rng.range(0.0, TAU));
        }
        Smooth { terms, amplitude }
    }
    pub fn at(&self, frame: f32) -> f32 {
        self.amplitude
            * self
                .terms
                .iter()
                .map(|(w, om, ph)| w * (om * frame + ph).sin())
                .sum::<f32>()
    }
}

/// One expression event: rises over `ramp` frames from `start`, holds, falls.
#[derive(Clone, Debug)]
struct Event {
    expressions: Vec<usize>,
    weight: f32,
    start: f32,
    ramp: f32,
    hold: f32,
}

impl Event {
    fn at(&self, f: f32) -> f32 {
        let t = f - self.start;
        let total = 2.0 * self.ramp + self.hold;
        if t <= 0.0 || t >= total {
            0.0
        } else if t < self.ramp {
            self.weight * 0.5 * (1.0 - (std::f32::consts::PI * t / self.ramp).cos())
        } else if t < self.ramp + self.hold {
            self.weight
        } else {
            let u = t - self.ramp - self.hold;
            self.weight * 0.5 * (1.0 + (std::f32::consts::PI * u / self.ramp).cos())
        }
    }
}

/// The state of a frame.
pub struct FrameState {
    pub euler: Euler,
    pub face_centre_cam: Vec3,
    pub expression: Vec<f32>,
    pub gaze: Gaze,
    pub light: Light,
}

/// Everything that moves in a clip.
pub struct Script {
    n_expr: usize,
    yaw: Smooth,
    pitch: Smooth,
    roll: Smooth,
    tx: Smooth,
    ty: Smooth,
    tz: Smooth,
    gaze_yaw: Smooth,
    gaze_pitch: Smooth,
    light_az: Smooth,
    light_el: Smooth,
    ambient: Smooth,
    diffuse: Smooth,
    base_light: Light,
    events: Vec<Event>,
    lids: [[usize; 4]; 2],
}

fn idx(model: &FaceModel, name: &str) -> usize {
    model.expression_index(name).unwrap_or(usize::MAX)
}

impl Script {
    pub fn new(model: &FaceModel, preset: Preset, frames: u32, rng: &mut Rng) -> Script {
        // (yaw, pitch, roll amplitude deg, shortest period frames, translation cm, distance cm)
        let (ya, pa, ra, period, tr, dz) = match preset {
            Preset::Still => (0.0, 0.0, 0.0, 100.0, 0.0, 0.0),
            Preset::Easy => (15.0, 10.0, 5.0, 90.0, 0.5, 1.0),
            Preset::Pose => (45.0, 20.0, 15.0, 70.0, 3.0, 8.0),
            // Shortest period 28 frames at 45 deg: peak speed near 8 deg per frame.
            Preset::Hard => (40.0, 20.0, 15.0, 28.0, 3.0, 6.0),
        };
        let still = preset == Preset::Still;
        let light_moves = matches!(preset, Preset::Pose | Preset::Hard);
        let base_light = Light {
            direction_cam: Vec3::new(rng.range(-0.3, 0.3), rng.range(-0.5, -0.1), -1.0).normalize(),
            ambient: rng.range(0.4, 0.5),
            diffuse: rng.range(0.55, 0.65),
            specular: 0.06,
            shininess: 12.0,
            ..Light::default()
        };
        let mut s = Script {
            n_expr: model.expression.len(),
            yaw: Smooth::new(rng, ya, period),
            pitch: Smooth::new(rng, pa, period),
            roll: Smooth::new(rng, ra, period),
            tx: Smooth::new(rng, tr, period * 1.5),
            ty: Smooth::new(rng, tr * 0.6, period * 1.5),
            tz: Smooth::new(rng, dz, period * 2.0),
            gaze_yaw: Smooth::new(rng, if still { 0.0 } else { 20.0 }, 45.0),
            gaze_pitch: Smooth::new(rng, if still { 0.0 } else { 10.0 }, 60.0),
            light_az: Smooth::new(rng, if light_moves { 0.6 } else { 0.0 }, 120.0),
            light_el: Smooth::new(rng, if light_moves { 0.3 } else { 0.0 }, 150.0),
            ambient: Smooth::new(rng, if preset == Preset::Hard { 0.12 } else { 0.0 }, 60.0),
            diffuse: Smooth::new(rng, if preset == Preset::Hard { 0.15 } else { 0.0 }, 50.0),
            base_light,
            events: Vec::new(),
            lids: crate::model::LID_NAMES.map(|eye| eye.map(|n| idx(model, n))),
        };
        if still {
            return s;
        }
        // Expressions, a few at a time.
        let mild: &[&[&str]] = &[
            &["mouthSmile_L", "mouthSmile_R"],
            &["jawOpen"],
            &["browInnerUp_L", "browInnerUp_R"],
            &["mouthPucker"],
            &["browDown_L", "browDown_R"],
            &["mouthFunnel"],
            &["cheekSquint_L", "cheekSquint_R"],
            &["mouthLeft"],
            &["mouthRight"],
            &["browOuterUp_L", "browOuterUp_R"],
            &["mouthFrown_L", "mouthFrown_R"],
        ];
        let (max_w, gap) = match preset {
            Preset::Hard => (0.8, 18.0),
            Preset::Pose => (0.6, 30.0),
            _ => (0.4, 40.0),
        };
        let mut t = rng.range(0.0, 15.0);
        while t < frames as f32 {
            let pick = mild[(rng.next_u64() % mild.len() as u64) as usize];
            let weight = if preset == Preset::Hard && pick == ["jawOpen"] {
                0.8
            } else {
                rng.range(0.3 * max_w, max_w)
            };
            s.events.push(Event {
                expressions: pick.iter().map(|n| idx(model, n)).collect(),
                weight,
                start: t,
                ramp: rng.range(8.0, 20.0),
                hold: rng.range(5.0, 30.0),
            });
            t += rng.range(0.5, 1.0) * gap;
        }
        // Blinks every 2-5 s (winks in `hard`).
        let (bl, br) = (idx(model, "eyeBlink_L"), idx(model, "eyeBlink_R"));
        let mut t = rng.range(10.0, 60.0);
        while t < frames as f32 {
            let eyes = if preset == Preset::Hard && rng.uniform() < 0.5 {
                vec![if rng.uniform() < 0.5 { bl } else { br }]
            } else {
                vec![bl, br]
            };
            s.events.push(Event {
                expressions: eyes,
                weight: 1.0,
                start: t,
                ramp: 3.0,
                hold: 1.0,
            });
            t += rng.range(60.0, 150.0);
        }
        s
    }

    /// The state at frame `f`, the face centre `distance` cm in front of the camera on average.
    pub fn at(&mut self, f: u32, distance: f32) -> FrameState {
        let x = f as f32;
        let mut expression = vec![0.0f32; self.n_expr];
        for e in &self.events {
            let w = e.at(x);
            for &j in &e.expressions {
                if let Some(v) = expression.get_mut(j) {
                    *v = (*v + w).min(1.0);
                }
            }
        }
        let (gy, gp) = (self.gaze_yaw.at(x), self.gaze_pitch.at(x));
        let gaze = [[gy, gp], [gy, gp]];
        // Lids follow the gaze.
        for (e, lids) in self.lids.iter().enumerate() {
            for (&j, a) in lids.iter().zip(crate::model::lid_weights(gaze[e])) {
                if let Some(v) = expression.get_mut(j) {
                    *v = (*v + a).min(1.0);
                }
            }
        }
        let b = self.base_light;
        let d = b.direction_cam;
        let (az, el) = (self.light_az.at(x), self.light_el.at(x));
        let dir = Vec3::new(d.x + az, d.y + el, d.z).normalize();
        let light = Light {
            direction_cam: dir,
            ambient: (b.ambient + self.ambient.at(x)).clamp(0.15, 0.9),
            diffuse: (b.diffuse + self.diffuse.at(x)).clamp(0.2, 1.0),
            ..b
        };
        FrameState {
            euler: Euler {
                yaw: self.yaw.at(x),
                pitch: self.pitch.at(x),
                roll: self.roll.at(x),
            },
            face_centre_cam: Vec3::new(self.tx.at(x), self.ty.at(x), distance + self.tz.at(x)),
            expression,
            gaze,
            light,
        }
    }
}

/// A fixed background: a smooth two-colour gradient with a few soft blobs (RGB8).
pub fn background(width: u32, height: u32, rng: &mut Rng) -> Vec<u8> {
    let c0 = Vec3::new(
        rng.range(0.2, 0.7),
        rng.range(0.2, 0.7),
        rng.range(0.2, 0.7),
    );
    let c1 = Vec3::new(
        rng.range(0.2, 0.7),
        rng.range(0.2, 0.7),
        rng.range(0.2, 0.7),
    );
    let blobs: Vec<(f32, f32, f32, Vec3)> = (0..6)
        .map(|_| {
            (
                rng.range(0.0, width as f32),
                rng.range(0.0, height as f32),
                rng.range(0.05, 0.25) * width as f32,
                Vec3::new(
                    rng.range(-0.2, 0.2),
                    rng.range(-0.2, 0.2),
                    rng.range(-0.2, 0.2),
                ),
            )
        })
        .collect();
    let mut out = Vec::with_capacity((width * height * 3) as usize);
    for y in 0..height {
        for x in 0..width {
            let t = (x as f32 / width as f32 + y as f32 / height as f32) * 0.5;
            let mut c = c0.lerp(c1, t);
            for &(bx, by, r, dc) in &blobs {
                let d2 = ((x as f32 - bx).powi(2) + (y as f32 - by).powi(2)) / (r * r);
                c += dc * (-d2).exp();
            }
            let c = c.clamp(Vec3::ZERO, Vec3::ONE) * 255.0;
            out.extend_from_slice(&[c.x.round() as u8, c.y.round() as u8, c.z.round() as u8]);
        }
    }
    out
}

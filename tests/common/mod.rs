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

/// A live tracker (no inline acquirer) that has adopted the acquisition of frame 0 of the
/// shipped pose clip (detector box, then the single-image fit), as the pipeline's stages hand
/// it over; the source stands at frame 1.
pub struct LiveStart {
    pub source: Box<dyn facetrack::capture::Source>,
    pub frame: facetrack::capture::Frame,
    pub cam: facetrack::render::Camera,
    pub tracker: facetrack::pipeline::Tracker,
}

pub fn live_start_on_the_pose_clip(
    m: &facetrack::model::FaceModel,
    db: &facetrack::aaaam::Database,
    cfg: &facetrack::pipeline::TrackConfig,
) -> LiveStart {
    use facetrack::fit::detect::Detector;
    use facetrack::pipeline::acquire::Acquirer;
    let clip = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/recordings/synth_pose_s7001.mjpeg.avi"
    );
    let mut source = facetrack::capture::open(clip).unwrap();
    let (w, h) = (source.info().width, source.info().height);
    let cam = facetrack::render::Camera::new(w, h, None);
    let mut frame = facetrack::capture::Frame::empty();
    assert!(source.read(&mut frame).unwrap());
    let face = Detector::new(Default::default())
        .unwrap()
        .best(&frame.rgb, w, h)
        .unwrap()
        .expect("a face on frame 0");
    let acquired = Acquirer::new(m, &cam, cfg, db.clone())
        .unwrap()
        .acquire(m, 0, &frame.rgb, face)
        .unwrap()
        .expect("acquired");
    let mut tracker = facetrack::pipeline::Tracker::new(m, &cam, cfg, None).unwrap();
    assert!(tracker.adopt(acquired));
    LiveStart {
        source,
        frame,
        cam,
        tracker,
    }
}

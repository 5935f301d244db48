//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// A file of the project's `recordings/` (the shipped synthetic clips and their ground truth).
pub fn recording(name: &str) -> String {
    format!("{}/recordings/{name}", env!("CARGO_MANIFEST_DIR"))
}

/// The variable naming the shared data folder (the ICT FaceKit, the London photos, the real
/// recordings), read at run time.
pub const SHARED_VAR: &str = "FACETRACK_SHARED";

/// The shared data folder, looked up when the test runs: `$FACETRACK_SHARED` if set and not
/// empty, else `../shared`; a relative path counts from the package root (beside the checkout,
/// for the default). The tests that read it are `#[ignore = "needs ../shared"]`, run on purpose
/// with `--ignored`, so a missing folder fails them, saying where it was looked for.
pub fn shared() -> PathBuf {
    let dir = std::env::var_os(SHARED_VAR)
        .filter(|v| !v.is_empty())
        .map_or_else(|| PathBuf::from("../shared"), PathBuf::from);
    // `join` keeps an absolute `dir` as it is.
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
    assert!(
        p.is_dir(),
        "{} is not a folder: this test needs the shared data; put it at ../shared beside the \
         checkout or set {SHARED_VAR} to its folder",
        p.display()
    );
    p
}

/// `rel` (a file or folder) under [`shared`], which must exist: a missing one fails the test,
/// naming the path and [`SHARED_VAR`].
pub fn shared_file(rel: &str) -> PathBuf {
    let p = shared().join(rel);
    assert!(
        p.exists(),
        "{} is missing: this test needs it in the shared data ({SHARED_VAR} or ../shared)",
        p.display()
    );
    p
}

/// The ffmpeg program the capture code runs: `$FACETRACK_FFMPEG` if set, else `ffmpeg` on PATH.
pub fn ffmpeg() -> PathBuf {
    facetrack::capture::CaptureOptions::from_env().ffmpeg
}

/// The ffprobe program: `$FACETRACK_FFPROBE` if set, else `ffprobe` on PATH.
pub fn ffprobe() -> PathBuf {
    facetrack::capture::CaptureOptions::from_env().ffprobe
}

/// Fails the test unless [`ffmpeg`] and [`ffprobe`] run (the tests that need them are
/// `#[ignore = "needs ffmpeg"]`, run on purpose with `--ignored`).
pub fn require_ffmpeg() {
    for (tool, var) in [
        (ffmpeg(), "FACETRACK_FFMPEG"),
        (ffprobe(), "FACETRACK_FFPROBE"),
    ] {
        let ok = std::process::Command::new(&tool)
            .arg("-version")
            .output()
            .is_ok_and(|o| o.status.success());
        assert!(
            ok,
            "{} does not run: this test needs ffmpeg and ffprobe; install ffmpeg (e.g. \
             `apt-get install ffmpeg`) or set {var} to the program",
            tool.display()
        );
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
    use facetrack::pipeline::acquire::{Acquirer, Where};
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
    let acquired = Acquirer::new(m, &cam, cfg, db.clone(), Where::Live)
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

/// The median time of one tracking-set solver iteration (`cargo bench --features bench --bench
/// fit`'s `fit/tracking_set_iteration_640x480`: the same fixed-seed frame and start) on the
/// machines docs/measurements.md's speeds were measured on, ms.
pub const REFERENCE_ITERATION_MS: f32 = 0.71;

/// How many times slower than the measurements' machines this one runs the tracker's inner loop (1 at
/// least, 8 at most): the median of 15 timings of 8 tracking-set iterations against
/// [`REFERENCE_ITERATION_MS`]. Measured once per test binary, and printed. The tests that feed a
/// clip like a camera divide its frame rate by this and multiply the budget by it, so that on a
/// slow machine they see the load a camera puts on the intended one (on a CI machine four to
/// five times slower, a background acquisition and its catch-up took the whole 3 s clip).
pub fn slowness() -> f32 {
    static K: std::sync::OnceLock<f32> = std::sync::OnceLock::new();
    *K.get_or_init(|| {
        let ms = tracking_iteration_ms();
        let k = (ms / REFERENCE_ITERATION_MS).clamp(1.0, 8.0);
        println!(
            "this machine: {ms:.2} ms per tracking-set iteration against {REFERENCE_ITERATION_MS} \
             on the measurements' machines: realtime tests run {k:.2}x slowed down"
        );
        k
    })
}

/// The frame that `cargo bench --features bench --bench fit` fits (a 640x480 pose frame of
/// seed 4711) and its start: the true identity and texture, the pose 2 degrees and 5 mm off.
pub fn bench_frame(m: &facetrack::model::FaceModel) -> (Vec<u8>, facetrack::model::FaceParams) {
    use facetrack::model::{Euler, Pose};
    use facetrack::synth::{Preset, SynthConfig, generate};
    let cfg = SynthConfig {
        preset: Preset::Pose,
        frames: 1,
        seed: 4711,
        width: 640,
        height: 480,
        focal_px: 640.0,
        noise: 0.01,
        jpeg_quality: 90,
    };
    let mut frame = None;
    generate(m, &cfg, |rgb, rec| {
        frame = Some((rgb.to_vec(), rec.clone()));
        Ok(())
    })
    .expect("synth");
    let (rgb, rec) = frame.expect("one frame");
    let pose = rec.pose.expect("pose");
    let (rotation, t_cm) = (pose.rotation(), glam::Vec3::from(pose.t_cm));
    let mut start = m.neutral_params(50.0);
    start.identity = rec.identity.clone().expect("identity");
    start.texture = rec.texture.clone().expect("texture");
    let e = Pose { rotation, t_cm }.euler();
    start.pose = Pose::from_euler(
        Euler {
            yaw: e.yaw + 2.0,
            pitch: e.pitch - 1.0,
            roll: e.roll,
        },
        t_cm + glam::Vec3::new(0.3, 0.0, 0.5),
    );
    (rgb, start)
}

/// One solver iteration with the tracker's settings under a 12 ms budget (its sample count, or
/// `samples`; no expression normals), as the bench times it.
pub fn tracking_iteration_options(samples: Option<usize>) -> facetrack::fit::solve::FitOptions {
    let preset = facetrack::pipeline::TrackConfig::from_budget(12.0);
    facetrack::fit::solve::FitOptions {
        max_iterations: 1,
        samples: samples.unwrap_or(preset.samples),
        expression_normals: false,
        expression_prior: preset.expression_prior,
        ..Default::default()
    }
}

fn tracking_iteration_ms() -> f32 {
    use facetrack::fit::params::ParamSet;
    use facetrack::fit::solve::Fitter;
    let m = facetrack::model::embedded().unwrap();
    let (rgb, start) = bench_frame(&m);
    let cam = facetrack::render::Camera::new(640, 480, None);
    let opts = tracking_iteration_options(None);
    let mut fitter = Fitter::new(&m, &cam);
    let grid = fitter
        .grid_for(&m, &cam, &start, opts.samples, 0.15)
        .unwrap()
        .unwrap();
    let set = ParamSet::tracking();
    let mut once = || {
        fitter
            .fit(&m, &cam, &rgb, &start, &set, &grid, &opts)
            .unwrap();
    };
    once(); // warm-up
    let mut ms: Vec<f32> = (0..15)
        .map(|_| {
            let t = std::time::Instant::now();
            for _ in 0..8 {
                once();
            }
            t.elapsed().as_secs_f32() * 1e3 / 8.0
        })
        .collect();
    stats(&mut ms).0
}

/// A [`facetrack::pipeline::TrackConfig`] for a clip fed like a camera at `budget_ms` on
/// the measurements' machines, slowed down by [`slowness`] on this one: the budget times it, the playback
/// rate over it.
pub fn realtime_config(budget_ms: f32) -> facetrack::pipeline::TrackConfig {
    let k = slowness();
    facetrack::pipeline::TrackConfig {
        playback_rate: 1.0 / k,
        ..facetrack::pipeline::TrackConfig::from_budget(budget_ms * k)
    }
}

/// RGB8 `rgb` (`w` x `h`) shrunk `shrink` times by averaging `shrink` x `shrink` blocks
/// (rounded), written into the RGB8 picture `big` (`big_w` wide) with its top left corner at
/// `at`; the rest of `big` is left as it is.
pub fn shrink_into(
    rgb: &[u8],
    w: u32,
    h: u32,
    shrink: u32,
    big: &mut [u8],
    big_w: u32,
    at: (u32, u32),
) {
    let (sw, sh) = (w / shrink, h / shrink);
    let n = shrink * shrink;
    for y in 0..sh {
        for x in 0..sw {
            for c in 0..3 {
                let mut sum = 0u32;
                for dy in 0..shrink {
                    for dx in 0..shrink {
                        let (sx, sy) = (x * shrink + dx, y * shrink + dy);
                        sum += rgb[((sy * w + sx) * 3 + c) as usize] as u32;
                    }
                }
                let i = ((at.1 + y) * big_w + at.0 + x) * 3 + c;
                big[i as usize] = ((sum + n / 2) / n) as u8;
            }
        }
    }
}

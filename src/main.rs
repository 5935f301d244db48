//! The `facetrack` command line. Records go to stdout or files; logs go to stderr.

use clap::{Parser, Subcommand};
use facetrack::{aaaam, builder, model, output, synth};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "facetrack",
    version,
    about = "Real-time 3D face tracking by analysis-by-synthesis"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// No progress bar (offline `track`, `fit` on a folder and `eval` show one when stderr is
    /// a terminal).
    #[arg(long, global = true)]
    quiet: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Inspect, show or rebuild the face model.
    Model {
        #[command(subcommand)]
        command: ModelCommand,
    },
    /// Render a video of a random person with exact ground truth per frame.
    Synth(synth::SynthArgs),
    /// Fit the face model to one image (or one frame of an MJPEG AVI).
    Fit(FitArgs),
    /// Measure single-image fits (synthetic ground truth, London photos).
    Eval {
        #[command(subcommand)]
        command: EvalCommand,
    },
    /// Build the AAAAM database.
    Db {
        #[command(subcommand)]
        command: DbCommand,
    },
    /// Track the face through a camera or a recording: one JSON record per processed frame.
    Track(TrackArgs),
    /// Measure the tracker's latency (paced like a camera) or throughput (--fast).
    Bench(BenchArgs),
    /// Record a camera (or any input) to an MJPEG AVI with the capture times beside it, to
    /// replay with `track --realtime` at the original timing.
    Record(RecordArgs),
}

#[derive(clap::Args)]
struct RecordArgs {
    /// /dev/videoN, camera:N (feature nokhwa), or any input `track` reads.
    input: String,
    /// The MJPEG AVI to write (named *.avi, e.g. session.mjpeg.avi); the capture times go
    /// beside it (session.ts.jsonl: the name less .avi and .mjpeg, plus .ts.jsonl).
    out: PathBuf,
    /// Stop after this many pictures.
    #[arg(long)]
    frames: Option<u64>,
    /// Stop after this many seconds of capture time.
    #[arg(long)]
    seconds: Option<f64>,
    /// Read a file at its own timing, as a camera delivers it (how to record a replay).
    #[arg(long)]
    realtime: bool,
}

/// `record`: until the input ends, a limit, or Ctrl-C (SIGINT, SIGTERM, SIGHUP), which
/// finishes the file and exits 0; a second one exits at once, leaving the AVI unfinished.
fn cmd_record(a: &RecordArgs) -> Result<(), Exit> {
    use facetrack::capture::record;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    let out = a.out.clone();
    ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::Relaxed) {
            eprintln!(
                "facetrack: interrupted again: {} left unfinished",
                out.display()
            );
            std::process::exit(130);
        }
        tracing::info!("interrupted: finishing {}", out.display());
    })
    .map_err(|e| format!("cannot catch Ctrl-C: {e}"))?;
    let mut source = facetrack::capture::open(&a.input)?;
    let options = record::RecordOptions {
        max_frames: a.frames,
        max_seconds: a.seconds,
        realtime: a.realtime,
        ..record::RecordOptions::default()
    };
    let s = record::record(source.as_mut(), &a.out, &stop, &options)?;
    tracing::info!(
        frames = s.frames,
        as_received = s.as_received,
        encoded = s.encoded,
        bad_stored = s.bad_stored,
        bad_skipped = s.bad_skipped,
        seconds = s.duration_s,
        end = ?s.end,
        timestamps = %s.timestamps.display(),
        "recorded {}",
        s.avi.display()
    );
    Ok(())
}

/// The clip `track` and `bench` replay when no INPUT is given.
const DEFAULT_CLIP: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/recordings/synth_pose_s7001.mjpeg.avi"
);

#[derive(clap::Args)]
struct TrackArgs {
    /// /dev/videoN, camera:N (feature nokhwa), an MJPEG AVI, a folder of images, a Y4M file or
    /// any video ffmpeg reads (default: the shipped clip recordings/synth_pose_s7001.mjpeg.avi).
    input: Option<String>,
    /// Write the records here (JSON lines) instead of stdout.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Per-frame time budget from capture to result, ms.
    #[arg(long, default_value_t = 30.0)]
    budget_ms: f32,
    /// Feed a file at its frame rate and keep only the newest frame when behind (cameras
    /// always are).
    #[arg(long)]
    realtime: bool,
    /// With --realtime, replay a file paced like a camera at this multiple of its frame rate (0.25: a 30 fps
    /// clip at 7.5 fps); with --budget-ms scaled by the inverse, a slow machine gets the load a
    /// camera puts on a fast one.
    #[arg(long, default_value_t = 1.0)]
    rate: f32,
    /// Focal length in pixels (default: the image width).
    #[arg(long)]
    focal_px: Option<f32>,
    /// Also write this MJPEG AVI: every frame of the recording with its record drawn over it
    /// (the fitted model blended in, the 68 landmarks, a border by state). Recordings only: the
    /// frames are read again after tracking.
    #[arg(long)]
    overlay: Option<PathBuf>,
    /// Also write the records as CSV to this file (columns: docs/interop.md).
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Smooth the reported pose and expressions: one-euro or one-euro:MIN_CUTOFF,BETA
    /// (default 0.3,30; see docs/interop.md). Off by default.
    #[arg(long, value_name = "FILTER")]
    smooth: Option<String>,
    /// Learn the person's resting expression over the first SECONDS of tracking; records then
    /// add `expression_calibrated`, which the network outputs send.
    #[arg(long, value_name = "SECONDS")]
    calibrate_neutral: Option<f64>,
    /// Send the VMC protocol (OSC over UDP) to HOST:PORT (port 39539 if left out); repeatable.
    #[arg(long, value_name = "HOST:PORT")]
    vmc: Vec<String>,
    /// Send OpenSeeFace's packets over UDP to HOST:PORT (port 11573 if left out); repeatable.
    #[arg(long, value_name = "HOST:PORT")]
    osf: Vec<String>,
    /// Mirror the VMC output (the avatar turns and winks the other way).
    #[arg(long)]
    mirror: bool,
    /// Start at this frame of a recording: the frames before it are read and passed over, and
    /// the records keep the recording's frame numbers. Recordings only.
    #[arg(long, value_name = "N", default_value_t = 0)]
    start_frame: u64,
    /// Switch the photometric term off: every fit is the front-end's points and the priors
    /// alone (an ablation; the light, texture and gaze are not fitted).
    #[arg(long)]
    no_photometric: bool,
    /// Read the gaze from the eyes on every tracked frame (a local search over the eye
    /// pixels) instead of leaving it to the solver's steps, which follow the lids: better gaze
    /// and eye points on the project's renders and real clips. Off by default: it adds about
    /// 0.9 ms to every frame's latency at 640x480, and live it makes the pose on a fast,
    /// expressive independent render worse.
    #[arg(long)]
    gaze_search: bool,
}

#[derive(clap::Args)]
struct BenchArgs {
    /// As for `track` (default: the shipped clip recordings/synth_pose_s7001.mjpeg.avi).
    input: Option<String>,
    /// Per-frame time budget, ms.
    #[arg(long, default_value_t = 30.0)]
    budget_ms: f32,
    /// Feed every frame as fast as the pipeline takes them and measure throughput: the live
    /// tracker's (acquisition and joint person fits on their own thread; the refinement waits
    /// for each acquisition, so no frame is passed over).
    #[arg(long)]
    fast: bool,
    /// With --fast, let every stage run on any CPU (by default the refinement and the
    /// acquisition get one to themselves: `TrackConfig::fast_placement`).
    #[arg(long)]
    unplaced: bool,
    /// Unless --fast, replay a file paced like a camera at this multiple of its frame rate (0.25: a 30 fps
    /// clip at 7.5 fps); with --budget-ms scaled by the inverse, a slow machine gets the load a
    /// camera puts on a fast one.
    #[arg(long, default_value_t = 1.0)]
    rate: f32,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Focal length in pixels (default: the image width).
    #[arg(long)]
    focal_px: Option<f32>,
}

#[derive(clap::Args)]
struct FitArgs {
    /// An image (PNG, JPEG, PNM, BMP, TIFF or WebP; grey, 16-bit and alpha are converted to
    /// RGB8), an MJPEG AVI (with --frame), or a folder of images (each fitted, JSON records).
    image: PathBuf,
    /// Print a JSON record (the ground-truth schema plus residual, confidence, iterations,
    /// timings_ms) instead of a summary: one line per face.
    #[arg(long)]
    json: bool,
    /// Write the image with the fitted model blended over it and the 68 landmarks drawn.
    #[arg(long)]
    overlay: Option<PathBuf>,
    /// Focal length in pixels (default: the image width).
    #[arg(long)]
    focal_px: Option<f32>,
    /// Which stored picture of a video to fit (0-based).
    #[arg(long, default_value_t = 0)]
    frame: usize,
    /// Fit from the face detector's box alone, without the learned front-end's points.
    #[arg(long)]
    no_frontend: bool,
    /// Switch the photometric term off: the fit is the front-end's points and the priors
    /// alone (an ablation; the light, texture and gaze are not fitted).
    #[arg(long)]
    no_photometric: bool,
    /// Fit every face the front-end finds, largest first (one record or summary each), instead
    /// of the largest alone.
    #[arg(long)]
    all_faces: bool,
    /// Write the JSON records to this file (implies --json); with a folder as IMAGE, one
    /// record per image (per face with --all-faces), in file-name order.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Solver knobs for measurements (defaults: the fitter's).
#[derive(clap::Args, Clone, Debug)]
struct SolverArgs {
    /// Target number of sample pixels per iteration.
    #[arg(long)]
    samples: Option<usize>,
    /// Weight of the pull of expressions toward 0.
    #[arg(long)]
    expression_prior: Option<f32>,
    /// The priors weigh as much as this many pixels.
    #[arg(long)]
    prior_pixels: Option<f32>,
    /// Identity modes fitted.
    #[arg(long)]
    identity: Option<usize>,
    /// Texture modes fitted.
    #[arg(long)]
    texture: Option<usize>,
    /// Leave the shape modes' normal derivatives out of the Jacobian.
    #[arg(long)]
    no_shape_normals: bool,
    /// AAAAM iterations (0: no AAAAM start).
    #[arg(long)]
    aaaam_iterations: Option<usize>,
    /// Iterations of the half-resolution all-parameter phase.
    #[arg(long)]
    half_iterations: Option<usize>,
    /// Iterations of the last, full-resolution phase.
    #[arg(long)]
    final_iterations: Option<usize>,
    /// How many of the scored start rotations are fitted.
    #[arg(long)]
    keep_starts: Option<usize>,
    /// Leave the gaze to the Newton phases (no search over the eyes).
    #[arg(long)]
    no_gaze_search: bool,
    /// Fit from the face detector's box alone, without the learned front-end's points (an
    /// ablation).
    #[arg(long)]
    no_frontend: bool,
    /// Weight of the feature term in a fit from the front-end's points.
    #[arg(long)]
    feature_weight: Option<f32>,
    /// Switch the photometric term off: every fit is the front-end's points and the priors
    /// alone (an ablation; the light, texture and gaze are not fitted).
    #[arg(long)]
    no_photometric: bool,
}

impl SolverArgs {
    fn config(&self) -> facetrack::fit::image::ImageFitConfig {
        let mut c = facetrack::fit::image::ImageFitConfig::default();
        if let Some(v) = self.samples {
            c.solver.samples = v;
        }
        if let Some(v) = self.expression_prior {
            c.solver.expression_prior = v;
        }
        if let Some(v) = self.prior_pixels {
            c.solver.prior_pixels = v;
        }
        if let Some(v) = self.identity {
            c.identity = v;
        }
        if let Some(v) = self.texture {
            c.texture = v;
        }
        if let Some(v) = self.aaaam_iterations {
            c.aaaam_iterations = v;
        }
        if let Some(v) = self.half_iterations {
            c.half_iterations = v;
        }
        if let Some(v) = self.final_iterations {
            c.final_iterations = v;
        }
        if let Some(v) = self.keep_starts {
            c.keep_starts = v;
        }
        if self.no_gaze_search {
            c.gaze_search = false;
        }
        if let Some(v) = self.feature_weight {
            c.features.weight = v;
        }
        c.solver.photometric = !self.no_photometric;
        if self.no_shape_normals {
            c.solver.expression_normals = false;
            c.solver.identity_normals = false;
        }
        c
    }
}

#[derive(Subcommand)]
enum EvalCommand {
    /// Fit frames of a synthetic clip, each alone from the detector, against the ground truth.
    Synth {
        #[arg(long, value_enum, default_value = "pose")]
        preset: synth::Preset,
        #[arg(long, default_value_t = 9001)]
        seed: u64,
        #[arg(long, default_value_t = 90)]
        frames: u32,
        /// Fit every STEP-th frame.
        #[arg(long, default_value_t = 5)]
        step: u32,
        /// Only frames with |yaw| up to this, degrees.
        #[arg(long, default_value_t = 30.0)]
        max_yaw: f32,
        #[command(flatten)]
        solver: SolverArgs,
    },
    /// Track a synthetic clip made on the fly (JPEG-coded like `synth` writes it) and score
    /// the records against its ground truth.
    Track {
        #[arg(long, value_enum, default_value = "pose")]
        preset: synth::Preset,
        #[arg(long, default_value_t = 9101)]
        seed: u64,
        #[arg(long, default_value_t = 90)]
        frames: u32,
        /// Colour noise (default: the preset's).
        #[arg(long)]
        noise: Option<f32>,
        /// Per-frame time budget, ms.
        #[arg(long, default_value_t = 30.0)]
        budget_ms: f32,
        /// Override the temporal prior's weight.
        #[arg(long)]
        temporal_weight: Option<f32>,
        /// Override the predicted turn, degrees, at which the temporal prior's weight halves
        /// (`inf`: the same weight at any speed).
        #[arg(long)]
        temporal_turn_deg: Option<f32>,
        /// Override the number of tracked frames that refine identity and texture.
        #[arg(long)]
        person_frames: Option<usize>,
        /// Override the refinement's sample pixels.
        #[arg(long)]
        samples: Option<usize>,
        /// Override the identity modes estimated.
        #[arg(long)]
        identity: Option<usize>,
        /// Override the tracking expression prior.
        #[arg(long)]
        expression_prior: Option<f32>,
        /// The gaze by a local search over the eyes, at most this many degrees a frame
        /// (`TrackConfig::gaze_step_deg`; 0, the default: by the solver's steps).
        #[arg(long)]
        gaze_step_deg: Option<f32>,
        /// Let expressions turn the normals in the refinement's Jacobian.
        #[arg(long)]
        expression_normals: bool,
        /// Weight of a linear pull of expressions toward 0 (default 0).
        #[arg(long)]
        expression_linear: Option<f32>,
        /// Override the settling steps after acquisition.
        #[arg(long)]
        settle_iterations: Option<usize>,
        /// Override the settling's convergence tolerance.
        #[arg(long)]
        settle_tolerance: Option<f32>,
        /// Override the person's keyframes (0: no joint identity fit).
        #[arg(long)]
        keyframes: Option<usize>,
        /// Override the rotation between keyframes, degrees.
        #[arg(long)]
        keyframe_deg: Option<f32>,
        /// Override the steps of each joint fit over the keyframes.
        #[arg(long)]
        keyframe_iterations: Option<usize>,
        /// Override jawOpen's pull toward 0 in tracking, as a fraction of the expression prior.
        #[arg(long)]
        jaw_prior_scale: Option<f32>,
        /// Override the joint keyframe fits' identity and texture prior, as a fraction.
        #[arg(long)]
        keyframe_prior_scale: Option<f32>,
        /// Override the AAAAMs rebuilt for the person once known (live, realtime, fast; 0: none).
        #[arg(long)]
        person_aaaams: Option<usize>,
        /// Switch the photometric term off (an ablation: the points and the priors alone).
        #[arg(long)]
        no_photometric: bool,
        /// Override the identity modes of the acquisition's fit and settling.
        #[arg(long)]
        acquire_identity: Option<usize>,
        /// Override the identity modes of the background joint keyframe fits (live, realtime,
        /// fast).
        #[arg(long)]
        live_identity: Option<usize>,
        /// Override how often a fresh acquisition may compete (0: never).
        #[arg(long)]
        reacquire_every: Option<usize>,
        /// Feed the clip at 30 fps as a camera would (background acquisition, drops when
        /// behind) instead of replaying every frame.
        #[arg(long)]
        realtime: bool,
        /// With --realtime, feed the clip at this multiple of 30 fps (see `bench --rate`).
        #[arg(long, default_value_t = 1.0)]
        rate: f32,
        /// Feed every frame as fast as the pipeline takes them, through the live tracker (as
        /// `bench --fast`: acquisition and person fits on their own thread).
        #[arg(long, conflicts_with = "realtime")]
        fast: bool,
        /// Override the texture modes estimated.
        #[arg(long)]
        texture: Option<usize>,
    },
    /// Score tracker records (`track --out`) against a clip's ground truth (`synth --gt`'s, or
    /// the independent renders' schema): tracked share, rotation error, landmark NME,
    /// expression errors and how the confidence follows the error.
    Records {
        /// The tracker's records (JSON lines).
        records: PathBuf,
        /// The clip's ground truth (JSON lines).
        #[arg(long)]
        gt: PathBuf,
        /// Score the records smoothed as `track --smooth FILTER` would have (one-euro or
        /// one-euro:MIN_CUTOFF,BETA): the filter's effect on the same records.
        #[arg(long, value_name = "FILTER")]
        smooth: Option<String>,
    },
    /// Fit the London photos held out of the texture model.
    London {
        #[arg(long, default_value = "../shared/faces-london")]
        faces: PathBuf,
        #[command(flatten)]
        solver: SolverArgs,
    },
    /// Start single-image fits at the ground truth of an independent render's frames (every
    /// STEP-th) and let them move: how far the energy's minimum lies from the truth, with
    /// every parameter free (with the front-end's points and without) and with pose and light
    /// alone.
    Drift {
        /// The clip (as for `track`).
        input: String,
        /// Its ground truth (the independent renders' schema, JSON lines).
        #[arg(long)]
        gt: PathBuf,
        /// Every this many frames.
        #[arg(long, default_value_t = 10)]
        step: usize,
        #[command(flatten)]
        solver: SolverArgs,
    },
    /// Run the landmark stage's front-end over a clip and measure its points against the
    /// surface points the fit pins them to, projected at the ground truth: the front-end's
    /// bias (mean offset) and noise on that material, per group of points.
    Frontend {
        /// The clip (as for `track`).
        input: String,
        /// Its ground truth (`synth --gt`'s or the independent renders' schema, JSON lines).
        #[arg(long)]
        gt: PathBuf,
    },
    /// Track a recording and compare the records with another tracker's on it (frames with a
    /// face, landmark distance): `../shared/recordings/mediapipe` has MediaPipe's.
    Peer {
        /// The recording (as for `track`).
        input: String,
        /// The other tracker's JSON lines: per frame `frame`, `found`, `landmarks68_px`.
        #[arg(long)]
        peer: PathBuf,
        /// Feed the recording at its frame rate, as a camera would.
        #[arg(long)]
        realtime: bool,
        /// Switch the photometric term off: every fit is the front-end's points and the priors
        /// alone (an ablation; the light, texture and gaze are not fitted).
        #[arg(long)]
        no_photometric: bool,
        /// As for `track`: the gaze read from the eyes.
        #[arg(long)]
        gaze_search: bool,
    },
}

#[derive(Subcommand)]
enum DbCommand {
    /// Build AAAAMs around the default states (yaw -30..30 by 15, pitch -15, 0, 15).
    Build {
        /// Where to write the database.
        #[arg(long, default_value = "facetrack.ftdb")]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum ModelCommand {
    /// What the embedded model holds.
    Info {
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Render a contact sheet of the model's modes to a PNG.
    Show {
        #[arg(long)]
        out: PathBuf,
    },
    /// Make the table of where the front-end's landmarks lie on the model's surface, from
    /// renders of random people (writes the Rust source of src/pipeline/frontend_points.rs).
    Correspond {
        /// Renders to sample.
        #[arg(long, default_value_t = 200)]
        renders: usize,
        /// Seed of the random people and poses.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Where to write the table.
        #[arg(long, default_value = "src/pipeline/frontend_points.rs")]
        out: PathBuf,
    },
    /// Rebuild the model file from the raw data (deterministic).
    Build {
        /// The ICT-FaceKit folder.
        #[arg(long, default_value = "../shared/ict-facekit")]
        ict: PathBuf,
        /// The Face Research Lab London set folder.
        #[arg(long, default_value = "../shared/faces-london")]
        faces: PathBuf,
        /// Where to write the model file.
        #[arg(long)]
        out: PathBuf,
    },
}

/// The progress bar of offline `track`, `fit` on a folder and `eval`: drawn on stderr when it
/// is a terminal and `--quiet` is not given, hidden otherwise.
struct Bar(indicatif::ProgressBar);

impl Bar {
    fn new(quiet: bool, unit: &str) -> Bar {
        let target = if quiet {
            indicatif::ProgressDrawTarget::hidden()
        } else {
            indicatif::ProgressDrawTarget::stderr()
        };
        let bar = indicatif::ProgressBar::with_draw_target(None, target);
        let style = indicatif::ProgressStyle::with_template(&format!(
            "{{bar:30}} {{pos}}/{{len}} {unit}s, {{per_sec}}, {{eta}} left"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
        bar.set_style(style);
        Bar(bar)
    }
}

impl facetrack::progress::Progress for Bar {
    fn set_total(&self, total: u64) {
        self.0.set_length(total);
    }
    fn advance(&self, n: u64) {
        self.0.inc(n);
    }
}

impl Drop for Bar {
    fn drop(&mut self) {
        self.0.finish_and_clear();
    }
}

/// An error with the exit code it maps to.
struct Exit(u8, String);

impl<E: std::fmt::Display> From<E> for Exit {
    fn from(e: E) -> Self {
        Exit(1, e.to_string())
    }
}

/// Logs to stderr, filtered by `RUST_LOG` as `target=level` pairs and a bare default level
/// (`RUST_LOG=facetrack=debug`, `RUST_LOG=warn`); `info` when it is unset. A malformed
/// `RUST_LOG` is reported and the default used.
fn init_logging() {
    use tracing_subscriber::filter::{LevelFilter, Targets};
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let default = || Targets::new().with_default(LevelFilter::INFO);
    let (filter, bad) = match std::env::var("RUST_LOG") {
        Ok(spec) if !spec.trim().is_empty() => match spec.parse::<Targets>() {
            Ok(t) => (t, None),
            Err(e) => (default(), Some(format!("RUST_LOG={spec:?} ignored: {e}"))),
        },
        _ => (default(), None),
    };
    tracing_subscriber::registry()
        .with(tracing_subscriber::fmt::layer().with_writer(std::io::stderr))
        .with(filter)
        .init();
    if let Some(msg) = bad {
        tracing::warn!("{msg}");
    }
}

fn main() -> ExitCode {
    // Output into a closed pipe (`facetrack eval ... | head`) ends the process quietly, as it
    // does other command-line tools, rather than as a panic of `println!`.
    #[cfg(target_os = "linux")]
    // SAFETY: `signal` with `SIG_DFL` only restores the default action, before any thread runs.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    init_logging();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Exit(code, msg)) => {
            eprintln!("facetrack: {msg}");
            ExitCode::from(code)
        }
    }
}

/// Loads an image file (PNG, JPEG, PNM, BMP, TIFF, WebP), or one frame of an MJPEG AVI, as
/// RGB8.
fn load_picture(path: &std::path::Path, frame: usize) -> Result<(u32, u32, Vec<u8>), Exit> {
    let is_avi = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("avi"));
    if is_avi {
        let mut r = facetrack::capture::avi::AviReader::open(path)?;
        let mut jpeg = Vec::new();
        r.read_frame(frame, &mut jpeg)?;
        let mut rgb = Vec::new();
        let (w, h) = facetrack::capture::avi::decode_jpeg_rgb8(&jpeg, &mut rgb)
            .map_err(|e| Exit(1, format!("{}: frame {frame}: {e}", path.display())))?;
        return Ok((w, h, rgb));
    }
    let p = facetrack::capture::picture::read_picture(path)?;
    Ok((p.width, p.height, p.rgb))
}

/// `fit`'s fitter, remade when the picture's size changes (a folder's images may differ).
struct Fitters {
    m: model::FaceModel,
    db: aaaam::Database,
    focal_px: Option<f32>,
    frontend: bool,
    photometric: bool,
    current: Option<facetrack::pipeline::photo::PhotoFitter>,
}

impl Fitters {
    /// The model and AAAAMs for `fit`'s settings; the fitter comes with the first picture.
    fn new(a: &FitArgs) -> Result<Fitters, Exit> {
        let m = model::embedded()?;
        let db = aaaam::Database::embedded(&m)?;
        Ok(Fitters {
            m,
            db,
            focal_px: a.focal_px,
            frontend: !a.no_frontend,
            photometric: !a.no_photometric,
            current: None,
        })
    }

    fn get(
        &mut self,
        w: u32,
        h: u32,
    ) -> Result<
        (
            &model::FaceModel,
            &mut facetrack::pipeline::photo::PhotoFitter,
        ),
        Exit,
    > {
        let cam = facetrack::render::Camera::new(w, h, self.focal_px);
        if self
            .current
            .as_ref()
            .is_none_or(|f| (f.camera().width, f.camera().height) != (w, h))
        {
            let mut config = facetrack::fit::image::ImageFitConfig::default();
            config.solver.photometric = self.photometric;
            self.current = Some(facetrack::pipeline::photo::PhotoFitter::with_frontend(
                &self.m,
                &cam,
                config,
                self.db.clone(),
                self.frontend,
            )?);
        }
        match self.current.as_mut() {
            Some(f) => Ok((&self.m, f)),
            None => Err(Exit(1, "no fitter".into())),
        }
    }
}

/// Fits one picture: a record per face found (none: an empty list), the faces drawn over a
/// copy of the picture when `overlay` is asked for.
fn fit_picture(
    fitters: &mut Fitters,
    (w, h, rgb): (u32, u32, &[u8]),
    frame: u64,
    all_faces: bool,
    overlay: Option<&mut Vec<u8>>,
) -> Result<Vec<(output::record::FrameRecord, facetrack::fit::image::ImageFit)>, Exit> {
    let (m, fitter) = fitters.get(w, h)?;
    let fits = if all_faces {
        fitter.fit_all(m, rgb)?
    } else {
        fitter.fit(m, rgb)?.into_iter().collect()
    };
    let cam = *fitter.camera();
    let mut drawn = overlay;
    let mut shape = Vec::new();
    let mut out = Vec::new();
    for fit in fits {
        let p = &fit.fit.params;
        m.shape_of(p, &mut shape);
        let target = fitter
            .image_fitter_mut()
            .pyramid_mut()
            .finest_mut()
            .render_full(m, &cam, p)?;
        let mut lm = vec![glam::Vec2::ZERO; m.landmarks.len()];
        let mut vis = vec![false; m.landmarks.len()];
        facetrack::render::landmarks(m, &shape, &p.pose, &cam, target, &mut lm, &mut vis);
        if let Some(d) = drawn.as_deref_mut() {
            let mut img = output::overlay::RgbImage {
                width: w,
                height: h,
                data: d,
            };
            img.blend_render(target, 0.5);
            img.landmarks(lm.iter().copied(), &vis);
        }
        let mut rec = output::record::FrameRecord::from_params(frame, 0.0, &cam, m, p, &lm, &vis);
        rec.fit = Some(output::record::FitFields {
            state: None,
            confidence: fit.confidence,
            residual: Some(fit.fit.residual),
            iterations: fit.fit.iterations,
            over_budget: None,
            timings_ms: fit
                .timings_ms
                .iter()
                .map(|(k, v)| (k.to_string(), *v))
                .collect(),
        });
        out.push((rec, fit));
    }
    Ok(out)
}

fn cmd_fit(a: &FitArgs, quiet: bool) -> Result<(), Exit> {
    if let Some(f) = a.focal_px
        && !(f.is_finite() && f > 0.0)
    {
        return Err(Exit(
            1,
            format!("--focal-px {f}: expected a positive focal length in pixels"),
        ));
    }
    if a.image.is_dir() {
        return cmd_fit_folder(a, quiet);
    }
    let (w, h, rgb) = load_picture(&a.image, a.frame)?;
    let mut fitters = Fitters::new(a)?;
    // The overlay is drawn on a copy: each face's render is blended over the picture.
    let mut drawn = a.overlay.as_ref().map(|_| rgb.clone());
    let fits = fit_picture(
        &mut fitters,
        (w, h, &rgb),
        a.frame as u64,
        a.all_faces,
        drawn.as_mut(),
    )?;
    if fits.is_empty() {
        return Err(Exit(2, format!("no face found in {}", a.image.display())));
    }
    let mut out = fit_output(a)?;
    for (rec, fit) in &fits {
        if a.json || a.out.is_some() {
            serde_json::to_writer(&mut out, rec)?;
            out.write_all(b"\n")?;
        } else {
            print_fit(&fitters.m, &a.image, fit);
        }
    }
    out.flush()?;
    if let (Some(out), Some(d)) = (&a.overlay, &drawn) {
        image::save_buffer(out, d, w, h, image::ExtendedColorType::Rgb8)
            .map_err(|e| Exit(1, format!("{}: cannot write PNG: {e}", out.display())))?;
    }
    Ok(())
}

/// Where `fit` writes its records: `--out`, else stdout.
fn fit_output(a: &FitArgs) -> Result<Box<dyn std::io::Write>, Exit> {
    Ok(match &a.out {
        Some(p) => Box::new(std::io::BufWriter::new(
            std::fs::File::create(p)
                .map_err(|e| Exit(1, format!("{}: cannot create: {e}", p.display())))?,
        )),
        None => Box::new(std::io::BufWriter::new(std::io::stdout())),
    })
}

/// `fit DIR`: every image of the folder in name order, one JSON record per face (a record with
/// the face fields `null` where none was found), each naming its `image`; an image that cannot
/// be read gets a record with its `error`, a warning, and the run goes on (exit code 1 at the
/// end).
fn cmd_fit_folder(a: &FitArgs, quiet: bool) -> Result<(), Exit> {
    if a.overlay.is_some() {
        return Err(Exit(
            1,
            format!(
                "{}: --overlay draws one picture; not with a folder",
                a.image.display()
            ),
        ));
    }
    let files = facetrack::capture::folder::image_files(&a.image)?;
    let mut fitters = Fitters::new(a)?;
    let mut out = fit_output(a)?;
    let bar = Bar::new(quiet || a.out.is_none(), "image");
    bar.0.set_length(files.len() as u64);
    let mut failed = 0;
    for (k, path) in files.iter().enumerate() {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let mut recs = Vec::new();
        match facetrack::capture::picture::read_picture(path) {
            Ok(p) => {
                let cam = facetrack::render::Camera::new(p.width, p.height, a.focal_px);
                let fits = fit_picture(
                    &mut fitters,
                    (p.width, p.height, &p.rgb),
                    k as u64,
                    a.all_faces,
                    None,
                )?;
                if fits.is_empty() {
                    recs.push(output::record::FrameRecord::without_face(
                        k as u64, 0.0, &cam,
                    ));
                }
                recs.extend(fits.into_iter().map(|(r, _)| r));
            }
            Err(e) => {
                tracing::warn!("{e}; going on with the next image");
                failed += 1;
                recs.push(output::record::FrameRecord {
                    frame: k as u64,
                    error: Some(e.to_string()),
                    ..Default::default()
                });
            }
        }
        for mut r in recs {
            r.image = Some(name.clone());
            serde_json::to_writer(&mut out, &r)?;
            out.write_all(b"\n")?;
        }
        bar.0.inc(1);
    }
    drop(bar);
    out.flush()?;
    if failed > 0 {
        return Err(Exit(
            1,
            format!(
                "{}: {failed} of {} images could not be read (each has a record with its error)",
                a.image.display(),
                files.len()
            ),
        ));
    }
    Ok(())
}

/// `fit`'s summary of one face.
fn print_fit(m: &model::FaceModel, image: &std::path::Path, fit: &facetrack::fit::image::ImageFit) {
    let p = &fit.fit.params;
    let e = p.pose.euler();
    println!(
        "{}: face at yaw {:.1}, pitch {:.1}, roll {:.1} deg, {:.1} cm away; residual {:.4}, confidence {:.2}, {} iterations, {:.0} ms",
        image.display(),
        e.yaw,
        e.pitch,
        e.roll,
        p.pose.t_cm.length(),
        fit.fit.residual,
        fit.confidence,
        fit.fit.iterations,
        fit.timings_ms.last().map_or(0.0, |t| t.1)
    );
    let mut top: Vec<(f32, &str)> = p
        .expression
        .iter()
        .copied()
        .zip(m.expression_names.iter().map(|s| s.as_str()))
        .collect();
    top.sort_by(|x, y| y.0.total_cmp(&x.0));
    let shown: Vec<String> = top
        .iter()
        .take(4)
        .filter(|t| t.0 > 0.05)
        .map(|(w, n)| format!("{n} {w:.2}"))
        .collect();
    println!(
        "expressions: {}",
        if shown.is_empty() {
            "neutral".to_string()
        } else {
            shown.join(", ")
        }
    );
}

/// The 640x480 synthetic clip the `eval` commands measure on (made in memory, never written).
fn eval_clip(
    preset: synth::Preset,
    frames: u32,
    seed: u64,
    noise: Option<f32>,
) -> Result<synth::SynthConfig, Exit> {
    Ok(synth::SynthConfig::from_args(&synth::SynthArgs {
        out: PathBuf::new(),
        gt: PathBuf::new(),
        preset,
        frames,
        seed,
        size: "640x480".into(),
        focal_px: None,
        noise,
    })?)
}

fn cmd_eval(c: EvalCommand, quiet: bool) -> Result<(), Exit> {
    use facetrack::eval::{eval_london, eval_synth, median};
    let m = model::embedded()?;
    let db = aaaam::Database::embedded(&m)?;
    match c {
        EvalCommand::Synth {
            preset,
            seed,
            frames,
            step,
            max_yaw,
            solver,
        } => {
            let cfg = eval_clip(preset, frames, seed, None)?;
            let r = eval_synth(
                &m,
                &cfg,
                (step, max_yaw),
                solver.config(),
                !solver.no_frontend,
                db,
                &Bar::new(quiet, "fit"),
            )
            .map_err(|e| Exit(1, e.to_string()))?;
            for f in &r {
                println!(
                    "frame {:3} yaw {:6.1}: rotation error {}, landmark error {}, expression MAE {}, {:.0} ms",
                    f.frame,
                    f.yaw,
                    f.rotation_err_deg
                        .map_or("no face".into(), |v| format!("{v:.2} deg")),
                    f.landmark_err_px
                        .map_or("-".into(), |v| format!("{v:.2} px")),
                    if f.expression_abs_err.is_empty() {
                        "-".into()
                    } else {
                        format!(
                            "{:.3}",
                            f.expression_abs_err.iter().sum::<f32>()
                                / f.expression_abs_err.len() as f32
                        )
                    },
                    f.ms
                );
            }
            let found = r.iter().filter(|f| f.rotation_err_deg.is_some()).count();
            let ex: Vec<f32> = r
                .iter()
                .flat_map(|f| f.expression_abs_err.iter().copied())
                .collect();
            println!(
                "{} frames, {} with a face: median rotation error {:.2} deg, median landmark error {:.2} px, expression MAE {:.3} (over {} true weights > 0.1), median {:.0} ms per fit",
                r.len(),
                found,
                median(r.iter().filter_map(|f| f.rotation_err_deg).collect()),
                median(r.iter().filter_map(|f| f.landmark_err_px).collect()),
                ex.iter().sum::<f32>() / ex.len().max(1) as f32,
                ex.len(),
                median(r.iter().map(|f| f.ms as f32).collect())
            );
        }
        EvalCommand::Track {
            preset,
            seed,
            frames,
            noise,
            budget_ms,
            temporal_weight,
            temporal_turn_deg,
            person_frames,
            samples,
            identity,
            texture,
            expression_prior,
            gaze_step_deg,
            expression_normals,
            expression_linear,
            settle_iterations,
            settle_tolerance,
            keyframes,
            keyframe_deg,
            keyframe_iterations,
            acquire_identity,
            live_identity,
            jaw_prior_scale,
            keyframe_prior_scale,
            person_aaaams,
            no_photometric,
            reacquire_every,
            realtime,
            rate,
            fast,
        } => {
            let cfg = eval_clip(preset, frames, seed, noise)?;
            let (clip, truth) = facetrack::eval::synth_clip(&m, &cfg)?;
            let source = facetrack::eval::MemorySource::new(
                "synthetic clip",
                cfg.width,
                cfg.height,
                30.0,
                clip,
            );
            let mut tc = facetrack::pipeline::TrackConfig::from_budget(budget_ms);
            tc.temporal_weight = temporal_weight.unwrap_or(tc.temporal_weight);
            tc.temporal_turn_deg = temporal_turn_deg.unwrap_or(tc.temporal_turn_deg);
            tc.person_frames = person_frames.unwrap_or(tc.person_frames);
            tc.samples = samples.unwrap_or(tc.samples);
            tc.identity = identity.unwrap_or(tc.identity);
            tc.expression_prior = expression_prior.unwrap_or(tc.expression_prior);
            tc.gaze_step_deg = gaze_step_deg.unwrap_or(tc.gaze_step_deg);
            tc.expression_normals |= expression_normals;
            tc.expression_linear = expression_linear.unwrap_or(tc.expression_linear);
            tc.settle_iterations = settle_iterations.unwrap_or(tc.settle_iterations);
            tc.settle_tolerance = settle_tolerance.unwrap_or(tc.settle_tolerance);
            tc.keyframes = keyframes.unwrap_or(tc.keyframes);
            tc.keyframe_deg = keyframe_deg.unwrap_or(tc.keyframe_deg);
            tc.keyframe_iterations = keyframe_iterations.unwrap_or(tc.keyframe_iterations);
            tc.acquire_identity = acquire_identity.unwrap_or(tc.acquire_identity);
            tc.live_identity = live_identity.unwrap_or(tc.live_identity);
            tc.jaw_prior_scale = jaw_prior_scale.unwrap_or(tc.jaw_prior_scale);
            tc.keyframe_prior_scale = keyframe_prior_scale.unwrap_or(tc.keyframe_prior_scale);
            tc.person_aaaams = person_aaaams.unwrap_or(tc.person_aaaams);
            tc.photometric = !no_photometric;
            tc.reacquire_every = reacquire_every.unwrap_or(tc.reacquire_every);
            tc.texture = texture.unwrap_or(tc.texture);
            tc.playback_rate = rate;
            tc.validate()?;
            let records = std::sync::Mutex::new(Vec::new());
            let bar = Bar::new(quiet, "frame");
            bar.0.set_length(cfg.frames as u64);
            let summary = facetrack::pipeline::run(
                &m,
                &db,
                Box::new(source),
                &tc,
                if realtime {
                    facetrack::pipeline::Feed::Realtime
                } else if fast {
                    facetrack::pipeline::Feed::Fast
                } else {
                    facetrack::pipeline::Feed::Offline
                },
                |r| {
                    bar.0.inc(1);
                    records
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .push(r.clone());
                    Ok(())
                },
            )?;
            drop(bar);
            let records = records.into_inner().unwrap_or_else(|e| e.into_inner());
            let s = facetrack::eval::score_track(&records, &truth);
            let lat = &summary.capture_to_result_ms;
            println!(
                "{} frames, {} tracked ({:.1} %): median rotation error {:.2} deg, median NME {:.2} %, jawOpen MAE {:.3}, rotation jitter (RMS about the mean) {:.3} deg, median gaze error {:.1} deg; median capture-to-result {:.1} ms",
                s.frames,
                s.tracked,
                100.0 * s.tracked as f32 / s.frames.max(1) as f32,
                median(s.rotation_err_deg.clone()),
                100.0 * median(s.nme.clone()),
                facetrack::eval::mean(&s.jaw_abs_err),
                s.jitter_deg,
                median(s.gaze_err_deg.clone()),
                lat.percentile(50.0)
            );
        }
        EvalCommand::Peer {
            input,
            peer,
            realtime,
            no_photometric,
            gaze_search,
        } => {
            use facetrack::eval::{read_peer, score_against_peer};
            let peer_frames = read_peer(&peer).map_err(|e| Exit(1, e))?;
            let feed = if realtime {
                facetrack::pipeline::Feed::Realtime
            } else {
                facetrack::pipeline::Feed::Offline
            };
            let mut records = Vec::new();
            let bar = Bar::new(quiet, "frame");
            run_pipeline(
                (Some(&input), 0),
                (30.0, 1.0),
                (None, true, !no_photometric, gaze_search),
                feed,
                &bar,
                |r| {
                    bar.0.inc(1);
                    records.push(r.clone());
                    Ok(())
                },
            )?;
            drop(bar);
            let s = score_against_peer(&records, &peer_frames);
            let groups: Vec<String> = s
                .groups
                .iter()
                .map(|(g, raw, moving)| format!("{g} {:.1} / {:.1}", 100.0 * raw, 100.0 * moving))
                .collect();
            println!(
                "{} frames: a face in both {}, only ours {}, only the peer's {}; distance to the peer's points 17-67 over its 36-45: median {:.2} %, worst {:.2} %; by group, median (all / less each point's mean offset) %: {}",
                records.len(),
                s.both,
                s.only_ours,
                s.only_peer,
                100.0 * median(s.nme.clone()),
                100.0 * s.nme.iter().copied().fold(0.0, f32::max),
                groups.join(", ")
            );
        }
        EvalCommand::Drift {
            input,
            gt,
            step,
            solver,
        } => {
            let truth = facetrack::eval::read_truth(&gt).map_err(|e| Exit(1, e))?;
            let bar = Bar::new(quiet, "drift");
            let r =
                facetrack::eval::eval_drift(&m, &input, &truth, step, solver.config(), db, &bar)
                    .map_err(|e| Exit(1, format!("{input}: {e}")))?;
            let show = |v: Option<f32>| v.map_or("-".into(), |d| format!("{d:.2}"));
            for f in &r {
                println!(
                    "frame {:3} yaw {:6.1}: drift all free with points {}, all free {:.2}, pose and light {:.2} deg",
                    f.frame,
                    f.yaw,
                    show(f.all_with_points_deg),
                    f.all_deg,
                    f.pose_light_deg
                );
            }
            let with: Vec<f32> = r.iter().filter_map(|f| f.all_with_points_deg).collect();
            println!(
                "{} frames: median drift from the truth, every parameter free with the front-end's points {:.2} deg ({} frames with points), photometric alone {:.2} deg; pose and light alone {:.2} deg",
                r.len(),
                median(with.clone()),
                with.len(),
                median(r.iter().map(|f| f.all_deg).collect()),
                median(r.iter().map(|f| f.pose_light_deg).collect())
            );
        }
        EvalCommand::Frontend { input, gt } => {
            let truth = facetrack::eval::read_truth(&gt).map_err(|e| Exit(1, e))?;
            let bar = Bar::new(quiet, "frontend");
            let r =
                facetrack::eval::eval_frontend(&m, &input, &truth, &gt.display().to_string(), &bar)
                    .map_err(|e| Exit(1, format!("{input}: {e}")))?;
            for g in &r.groups {
                println!(
                    "{:10}: mean offset across {:+.2} %, down {:+.2} %; rms {:.2} %",
                    g.name, g.mean_pct[0], g.mean_pct[1], g.rms_pct
                );
            }
            println!(
                "{} of {} frames scored: the front-end's points 17-67 from the fit's surface points at the truth, rms {:.2} % of the outer-eye-corner distance",
                r.frames, r.clip_frames, r.rms_pct
            );
        }
        EvalCommand::Records {
            records,
            gt,
            smooth,
        } => {
            let truth = facetrack::eval::read_truth(&gt).map_err(|e| Exit(1, e))?;
            let mut recs = facetrack::eval::read_records(&records).map_err(|e| Exit(1, e))?;
            if let Some(f) = smooth {
                let mut s =
                    output::smooth::RecordSmoother::new(output::smooth::OneEuroConfig::parse(&f)?);
                recs.iter_mut().for_each(|r| s.apply(r));
            }
            println!("{}", facetrack::eval::records_report(&recs, &truth));
            if let Some(line) = facetrack::eval::identity_report(&m, &recs, &truth) {
                println!("{line}");
            }
        }
        EvalCommand::London { faces, solver } => {
            let bar = Bar::new(quiet, "fit");
            let r = eval_london(&m, &faces, solver.config(), !solver.no_frontend, db, &bar)
                .map_err(|e| Exit(1, e.to_string()))?;
            for p in &r {
                println!(
                    "{}: NME {}, smile neutral {} smiling {}",
                    p.id,
                    p.nme
                        .map_or("no face".into(), |v| format!("{:.2} %", 100.0 * v)),
                    p.smile_neutral.map_or("-".into(), |v| format!("{v:.2}")),
                    p.smile_smiling.map_or("-".into(), |v| format!("{v:.2}"))
                );
            }
            let both: Vec<_> = r
                .iter()
                .filter_map(|p| p.smile_neutral.zip(p.smile_smiling))
                .collect();
            println!(
                "{} people: median NME {:.2} % (18 README landmarks over the outer-eye-corner distance); smiling photo smiles more for {}/{}",
                r.len(),
                100.0 * median(r.iter().filter_map(|p| p.nme).collect()),
                both.iter().filter(|(n, s)| s > n).count(),
                both.len()
            );
        }
    }
    Ok(())
}

/// Opens the input (from its `start_frame`-th picture) and runs the pipeline, handing each
/// record to `sink`.
fn run_pipeline<S>(
    (input, start_frame): (Option<&str>, u64),
    (budget_ms, playback_rate): (f32, f32),
    (focal_px, fast_placement, photometric, gaze_search): (Option<f32>, bool, bool, bool),
    feed: facetrack::pipeline::Feed,
    bar: &Bar,
    sink: S,
) -> Result<facetrack::pipeline::RunSummary, Exit>
where
    S: FnMut(&output::record::FrameRecord) -> std::io::Result<()> + Send,
{
    let cfg = facetrack::pipeline::TrackConfig {
        focal_px,
        playback_rate,
        fast_placement,
        photometric,
        gaze_step_deg: if gaze_search {
            facetrack::pipeline::GAZE_STEP_DEG
        } else {
            0.0
        },
        ..facetrack::pipeline::TrackConfig::from_budget(budget_ms)
    };
    cfg.validate()?;
    let mut source = facetrack::capture::open(input.unwrap_or(DEFAULT_CLIP))?;
    if start_frame > 0 {
        source = Box::new(facetrack::capture::Skip::new(source, start_frame)?);
    }
    match source.info().frames {
        Some(n) if !source.info().live => bar.0.set_length(n as u64),
        // A camera, or a file whose length is not known: no bar.
        _ => bar
            .0
            .set_draw_target(indicatif::ProgressDrawTarget::hidden()),
    }
    let m = model::embedded()?;
    let db = aaaam::Database::embedded(&m)?;
    Ok(facetrack::pipeline::run(&m, &db, source, &cfg, feed, sink)?)
}

/// `track --overlay`: reads `input` again and writes each frame with its record (if any) drawn
/// over it to `path`, up to the last record's frame; returns the pictures written.
fn write_overlay(
    input: &str,
    records: &[output::record::FrameRecord],
    path: &std::path::Path,
) -> Result<usize, Exit> {
    let m = model::embedded()?;
    let mut src = facetrack::capture::open(input)?;
    let info = src.info().clone();
    let mut video = output::overlay::OverlayVideo::create(
        path,
        &m,
        info.width,
        info.height,
        info.fps.unwrap_or(30.0),
    )?;
    let mut frame = facetrack::capture::Frame::empty();
    let mut k = 0;
    let mut read = Ok(());
    if let Some(last) = records.last().map(|r| r.frame) {
        loop {
            match src.read(&mut frame) {
                Ok(true) => {}
                Ok(false) => break,
                // Skipped by the tracking as well (and warned about there): no picture to draw.
                Err(e) if e.is_bad_picture() => continue,
                Err(e) => {
                    read = Err(e);
                    break;
                }
            }
            while records.get(k).is_some_and(|r| r.frame < frame.seq) {
                k += 1;
            }
            let record = records.get(k).filter(|r| r.frame == frame.seq);
            video.add(&m, frame.seq, &mut frame.rgb, record)?;
            if frame.seq >= last {
                break;
            }
        }
    }
    // The pictures drawn so far are kept whatever stopped the reading.
    let n = video.finish()?;
    read?;
    Ok(n)
}

/// `track`: the pipeline's records through the requested processing ([`output::post`]) to
/// every requested output.
fn cmd_track(a: &TrackArgs, quiet: bool) -> Result<(), Exit> {
    use std::io::Write;
    let feed = if a.realtime {
        facetrack::pipeline::Feed::Realtime
    } else {
        facetrack::pipeline::Feed::Offline
    };
    let input = a.input.as_deref().unwrap_or(DEFAULT_CLIP);
    if a.overlay.is_some() && facetrack::capture::is_camera(input) {
        return Err(Exit(
            1,
            format!(
                "{input}: --overlay needs a recording (its frames are read again after \
                 tracking), not a camera"
            ),
        ));
    }
    let post_cfg = output::post::PostConfig {
        smooth: a
            .smooth
            .as_deref()
            .map(output::smooth::OneEuroConfig::parse)
            .transpose()?,
        calibrate_neutral_s: a.calibrate_neutral,
    };
    let mut post = output::post::RecordPost::new(&post_cfg)?;
    let create = |p: &std::path::Path| {
        std::fs::File::create(p)
            .map(std::io::BufWriter::new)
            .map_err(|e| Exit(1, format!("{}: cannot create: {e}", p.display())))
    };
    let mut csv = match &a.csv {
        Some(p) => {
            let m = model::embedded()?;
            Some((
                output::csv::CsvWriter::new(create(p)?, &m.expression_names)
                    .map_err(|e| format!("{}: {e}", p.display()))?,
                p,
            ))
        }
        None => None,
    };
    let mut net = output::send::NetOutputs::new(&model::embedded()?, &a.osf, &a.vmc, a.mirror)?;
    // The records the overlay draws (kept only for it).
    let mut kept = Vec::new();
    let mut out: Box<dyn Write + Send> = match &a.out {
        Some(p) => Box::new(create(p)?),
        None => Box::new(std::io::BufWriter::new(std::io::stdout())),
    };
    // No bar while records go to a terminal's stdout, nor for a camera.
    let to_terminal = a.out.is_none() && std::io::IsTerminal::is_terminal(&std::io::stdout());
    let bar = Bar::new(quiet || a.realtime || to_terminal, "frame");
    let mut csv_error = None;
    let result = run_pipeline(
        (a.input.as_deref(), a.start_frame),
        (a.budget_ms, a.rate),
        // Offline and realtime replay are never placed (`fast_placement` is for --fast).
        (a.focal_px, true, !a.no_photometric, a.gaze_search),
        feed,
        &bar,
        |r| {
            bar.0.inc(1);
            // The neutral position as of the frame before (known once the calibration ends).
            let neutral_t_cm = post.neutral_t_cm();
            let r = post.process(r);
            if a.overlay.is_some() {
                kept.push(r.clone());
            }
            net.send(r, neutral_t_cm);
            if let Some((w, _)) = csv.as_mut()
                && csv_error.is_none()
                && let Err(e) = w.write(r)
            {
                csv_error = Some(e);
            }
            serde_json::to_writer(&mut out, r)?;
            out.write_all(b"\n")
        },
    );
    drop(bar);
    net.report();
    // Whatever happened, the records produced so far are written out, and drawn.
    out.flush().map_err(|e| format!("writing records: {e}"))?;
    if let Some((w, p)) = csv.as_mut() {
        if let Some(e) = csv_error {
            return Err(Exit(1, format!("{}: writing CSV: {e}", p.display())));
        }
        w.flush()
            .map_err(|e| format!("{}: writing CSV: {e}", p.display()))?;
    }
    if let Some(path) = &a.overlay {
        let n = write_overlay(input, &kept, path)?;
        tracing::info!(frames = n, path = %path.display(), "overlay written");
    }
    let s = result?;
    tracing::info!(
        records = s.records,
        tracked = s.tracked,
        dropped = s.dropped,
        skipped = s.skipped,
        over_budget = s.over_budget,
        seconds = s.wall_s,
        "track done"
    );
    Ok(())
}

fn run(cli: Cli) -> Result<(), Exit> {
    match cli.command {
        Command::Track(a) => cmd_track(&a, cli.quiet)?,
        Command::Bench(a) => {
            let feed = if a.fast {
                facetrack::pipeline::Feed::Fast
            } else {
                facetrack::pipeline::Feed::Realtime
            };
            let s = run_pipeline(
                (a.input.as_deref(), 0),
                (a.budget_ms, a.rate),
                (a.focal_px, !a.unplaced, true, false),
                feed,
                &Bar::new(true, "frame"),
                |_| Ok(()),
            )?;
            let lat = &s.capture_to_result_ms;
            let stages: serde_json::Map<String, serde_json::Value> = s
                .stages_ms
                .iter()
                .map(|(k, v)| {
                    (
                        k.to_string(),
                        serde_json::json!({"p50": v.percentile(50.0), "p99": v.percentile(99.0)}),
                    )
                })
                .collect();
            let fps = s.records as f64 / s.wall_s.max(1e-9);
            // Frames per second after the first record: the steady state, without the first
            // frame's acquisition (which alone takes most of a second).
            let fps_after_first = s.records.saturating_sub(1) as f64 / s.after_first_s.max(1e-9);
            let report = serde_json::json!({
                "frames": s.records,
                "fps": fps,
                "fps_after_first": fps_after_first,
                "capture_to_result_ms": {
                    "p50": lat.percentile(50.0),
                    "p90": lat.percentile(90.0),
                    "p99": lat.percentile(99.0),
                    "max": lat.percentile(100.0),
                },
                "stages_ms": stages,
                "over_budget": s.over_budget,
                "dropped": s.dropped,
                "skipped": s.skipped,
                "tracked": s.tracked,
            });
            if a.json {
                println!("{report}");
            } else {
                println!(
                    "{} frames ({} tracked, {} dropped, {} skipped, {} over budget) at {:.1} fps ({:.1} after the first); capture to result p50 {:.1} ms, p90 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
                    s.records,
                    s.tracked,
                    s.dropped,
                    s.skipped,
                    s.over_budget,
                    fps,
                    fps_after_first,
                    lat.percentile(50.0),
                    lat.percentile(90.0),
                    lat.percentile(99.0),
                    lat.percentile(100.0)
                );
            }
        }
        Command::Model { command } => match command {
            ModelCommand::Info { json } => {
                let m = model::embedded()?;
                let info = serde_json::json!({
                    "vertices": m.n_vertices(),
                    "triangles": m.triangles.len(),
                    "identity_modes": m.identity.len(),
                    "expression_modes": m.expression.len(),
                    "expression_names": m.expression_names,
                    "texture_modes": m.texture.modes.len(),
                    "texture_size": [m.texture.mean.width, m.texture.mean.height],
                    "texture_explained_variance": m.texture.explained.iter().sum::<f32>(),
                    "landmarks": m.landmarks.len(),
                    "units": "cm",
                    "file_bytes": model::EMBEDDED_MODEL.len(),
                    "credits": m.credits,
                });
                if json {
                    println!("{}", serde_json::to_string_pretty(&info)?);
                } else {
                    println!(
                        "facetrack model: {} vertices, {} triangles, {} identity modes, {} expressions, {} texture modes ({}x{} texels), {} landmarks",
                        m.n_vertices(),
                        m.triangles.len(),
                        m.identity.len(),
                        m.expression.len(),
                        m.texture.modes.len(),
                        m.texture.mean.width,
                        m.texture.mean.height,
                        m.landmarks.len()
                    );
                    println!("{}", m.credits);
                }
            }
            ModelCommand::Show { out } => {
                let m = model::embedded()?;
                let (w, h, rgb) = output::sheet::render_sheet(&m)?;
                image::save_buffer(&out, &rgb, w, h, image::ExtendedColorType::Rgb8)
                    .map_err(|e| format!("{}: cannot write PNG: {e}", out.display()))?;
                tracing::info!(path = %out.display(), "wrote contact sheet");
            }
            ModelCommand::Correspond { renders, seed, out } => {
                let m = model::embedded()?;
                let c = builder::correspond::correspond(&m, renders, seed)
                    .map_err(|e| format!("model correspond: {e}"))?;
                for k in &c {
                    eprintln!(
                        "point {} (mesh {}): {} samples, spread {:.2} cm",
                        k.point, k.mesh, k.samples, k.spread_cm
                    );
                }
                let src = builder::correspond::table_source(&m, &c, renders, seed);
                std::fs::write(&out, src)
                    .map_err(|e| format!("{}: cannot write: {e}", out.display()))?;
                tracing::info!(path = %out.display(), "wrote the correspondence table");
            }
            ModelCommand::Build { ict, faces, out } => {
                let (m, report) = builder::build(&ict, &faces)?;
                let bytes = model::format::encode(&m);
                std::fs::write(&out, &bytes)
                    .map_err(|e| format!("{}: cannot write: {e}", out.display()))?;
                eprintln!(
                    "wrote {} ({} bytes): {} vertices, {} triangles; texture from {} photos ({} held out), landmark fit median rms {:.2} px",
                    out.display(),
                    bytes.len(),
                    report.vertices,
                    report.triangles,
                    report.texture.photos_used,
                    report.texture.held_out,
                    report.texture.median_fit_rms_px
                );
                for (k, e) in &report.texture.explained_cumulative {
                    eprintln!("  texture modes 1..{k}: {:.1} % of the variance", 100.0 * e);
                }
                eprintln!(
                    "  held-out photos, rms colour error over seen texels: mean only {:.4}, with the modes {:.4}",
                    report.texture.heldout_rms_mean_only, report.texture.heldout_rms_model
                );
            }
        },
        Command::Synth(args) => synth::run(&args)?,
        Command::Fit(args) => cmd_fit(&args, cli.quiet)?,
        Command::Record(args) => cmd_record(&args)?,
        Command::Eval { command } => cmd_eval(command, cli.quiet)?,
        Command::Db {
            command: DbCommand::Build { out },
        } => {
            let m = model::embedded()?;
            let t0 = std::time::Instant::now();
            let db = aaaam::Database::build(
                &m,
                &aaaam::default_states(),
                &aaaam::AaaamConfig::default(),
                2,
            )?;
            let bytes = db.encode();
            std::fs::write(&out, &bytes)
                .map_err(|e| format!("{}: cannot write: {e}", out.display()))?;
            eprintln!(
                "wrote {} ({} bytes): {} AAAAMs in {:.1} s",
                out.display(),
                bytes.len(),
                db.entries.len(),
                t0.elapsed().as_secs_f64()
            );
        }
    }
    Ok(())
}

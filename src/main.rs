//! The `facetrack` command line. Records go to stdout or files; logs go to stderr.

use clap::{Parser, Subcommand};
use facetrack::{aaaam, builder, model, output, synth};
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
}

#[derive(clap::Args)]
struct FitArgs {
    /// A JPEG or PNG image, or an MJPEG AVI (with --frame).
    image: PathBuf,
    /// Print one JSON record (the ground-truth schema plus residual, confidence, iterations,
    /// timings_ms) instead of a summary.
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
    /// AAAAM iterations (0: no AAAAM start).
    #[arg(long)]
    aaaam_iterations: Option<usize>,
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
    /// Fit the London photos held out of the texture model.
    London {
        #[arg(long, default_value = "../shared/faces-london")]
        faces: PathBuf,
        #[command(flatten)]
        solver: SolverArgs,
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

/// An error with the exit code it maps to.
struct Exit(u8, String);

impl<E: std::fmt::Display> From<E> for Exit {
    fn from(e: E) -> Self {
        Exit(1, e.to_string())
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .init();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Exit(code, msg)) => {
            eprintln!("facetrack: {msg}");
            ExitCode::from(code)
        }
    }
}

/// Loads an image file, or one frame of an MJPEG AVI, as RGB8.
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
    let img = image::open(path)
        .map_err(|e| Exit(1, format!("{}: not a readable image: {e}", path.display())))?;
    let img = img.to_rgb8();
    Ok((img.width(), img.height(), img.into_raw()))
}

fn cmd_fit(a: &FitArgs) -> Result<(), Exit> {
    use facetrack::fit::image::{ImageFitConfig, ImageFitter};
    let (w, h, mut rgb) = load_picture(&a.image, a.frame)?;
    if let Some(f) = a.focal_px
        && !(f.is_finite() && f > 0.0)
    {
        return Err(Exit(
            1,
            format!("--focal-px {f}: expected a positive focal length in pixels"),
        ));
    }
    let m = model::embedded()?;
    let db = aaaam::Database::embedded(&m)?;
    let cam = facetrack::render::Camera::new(w, h, a.focal_px);
    let mut fitter = ImageFitter::new(&m, &cam, ImageFitConfig::default(), db)?;
    let Some(fit) = fitter.fit(&m, &rgb)? else {
        return Err(Exit(2, format!("no face found in {}", a.image.display())));
    };
    let p = &fit.fit.params;
    let mut shape = Vec::new();
    m.shape_of(p, &mut shape);
    let target = fitter.pyramid_mut().finest_mut().render_full(&m, &cam, p)?;
    let mut lm = vec![glam::Vec2::ZERO; m.landmarks.len()];
    let mut vis = vec![false; m.landmarks.len()];
    facetrack::render::landmarks(&m, &shape, &p.pose, &cam, target, &mut lm, &mut vis);
    let mut rec =
        output::record::FrameRecord::from_params(a.frame as u64, 0.0, &cam, &m, p, &lm, &vis);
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
    if a.json {
        println!("{}", serde_json::to_string(&rec)?);
    } else {
        let e = p.pose.euler();
        println!(
            "{}: face at yaw {:.1}, pitch {:.1}, roll {:.1} deg, {:.1} cm away; residual {:.4}, confidence {:.2}, {} iterations, {:.0} ms",
            a.image.display(),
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
    if let Some(out) = &a.overlay {
        let mut img = output::overlay::RgbImage {
            width: w,
            height: h,
            data: &mut rgb,
        };
        for i in 0..target.len() {
            if target.covered(i) {
                img.blend(i, target.color[i], 0.5);
            }
        }
        for (k, p) in lm.iter().enumerate() {
            img.cross(*p, 2, if vis[k] { [0, 255, 0] } else { [255, 160, 0] });
        }
        image::save_buffer(out, &rgb, w, h, image::ExtendedColorType::Rgb8)
            .map_err(|e| Exit(1, format!("{}: cannot write PNG: {e}", out.display())))?;
    }
    Ok(())
}

fn cmd_eval(c: EvalCommand) -> Result<(), Exit> {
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
            let cfg = synth::SynthConfig::from_args(&synth::SynthArgs {
                out: PathBuf::new(),
                gt: PathBuf::new(),
                preset,
                frames,
                seed,
                size: "640x480".into(),
                focal_px: None,
                noise: None,
            })?;
            let r = eval_synth(&m, &cfg, step, max_yaw, solver.config(), db)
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
        EvalCommand::London { faces, solver } => {
            let r =
                eval_london(&m, &faces, solver.config(), db).map_err(|e| Exit(1, e.to_string()))?;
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

fn run(cli: Cli) -> Result<(), Exit> {
    match cli.command {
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
        Command::Fit(args) => cmd_fit(&args)?,
        Command::Eval { command } => cmd_eval(command)?,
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

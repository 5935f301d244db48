//! Ground-truth video: a random person (identity and texture drawn from the model's priors) moving,
//! talking and blinking under a moving light, rendered by our renderer over a fixed background,
//! with sensor noise, JPEG-encoded into an MJPEG AVI at 30 fps, and the exact parameters and
//! landmarks of every frame as JSON lines (see `output::record`).
//!
//! Gaze moves the eyeballs (model parameters) and, with them, ICT's lid shapes, as the fitter
//! models it too ([`crate::model::lid_weights`]): for each eye, `eyeLookOut`/`eyeLookIn` =
//! |gaze yaw| / 30 deg on the side it looks to, `eyeLookDown`/`eyeLookUp` = |gaze pitch| / 25 deg,
//! clamped to [0, 1] (+yaw looks toward the subject's left: out for the left eye, in for the
//! right eye).

mod motion;

use crate::capture::avi::AviError;
use crate::model::{self, FaceModel, FaceParams, Pose, Texture};
use crate::output::avi::{AviWriter, encode_jpeg_rgb8};
use crate::output::record::FrameRecord;
use crate::render::{Camera, RenderError, Renderer, Target};
use glam::{Vec2, Vec3};
pub use motion::Rng;
use std::io::Write;
use std::path::PathBuf;
use thiserror::Error;

/// Frames per second of the synthetic clips.
pub const FPS: u32 = 30;

#[derive(Debug, Error)]
pub enum SynthError {
    #[error("--size {0:?}: expected WIDTHxHEIGHT with both between 16 and 4096, e.g. 640x480")]
    Size(String),
    #[error("--frames must be at least 1")]
    Frames,
    #[error("--noise {0}: expected a standard deviation between 0 and 1")]
    Noise(f32),
    #[error("--focal-px {0}: expected a positive focal length in pixels")]
    Focal(f32),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Avi(#[from] AviError),
    #[error("render: {0}")]
    Render(#[from] RenderError),
    #[error("model: {0}")]
    Model(#[from] model::format::FormatError),
}

/// How much and how fast things move.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// No motion at all (for jitter tests).
    Still,
    /// Yaw +-15, pitch +-10, roll +-5 deg, slow; mild expressions; blinks.
    Easy,
    /// Yaw +-45, pitch +-20, roll +-15 deg; translation and distance change; moving light.
    Pose,
    /// Up to 8 deg per frame; strong expressions (jawOpen 0.8, winks); light changes; noise; JPEG q70.
    Hard,
}

/// `facetrack synth` arguments.
#[derive(Clone, Debug, clap::Args)]
pub struct SynthArgs {
    /// The video to write (MJPEG AVI).
    #[arg(long)]
    pub out: PathBuf,
    /// The ground truth to write (JSON lines, one per frame).
    #[arg(long)]
    pub gt: PathBuf,
    #[arg(long, value_enum, default_value = "easy")]
    pub preset: Preset,
    /// Number of frames (30 per second).
    #[arg(long, default_value_t = 90)]
    pub frames: u32,
    /// Seed of the person, the motion and the noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Image size, WIDTHxHEIGHT.
    #[arg(long, default_value = "640x480")]
    pub size: String,
    /// Focal length in pixels (default: the image width).
    #[arg(long)]
    pub focal_px: Option<f32>,
    /// Standard deviation of Gaussian noise added to colours in [0, 1] (default 0; `hard`: 0.02).
    #[arg(long)]
    pub noise: Option<f32>,
}

/// Parses `WIDTHxHEIGHT`.
pub fn parse_size(s: &str) -> Result<(u32, u32), SynthError> {
    let bad = || SynthError::Size(s.to_string());
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let w: u32 = w.trim().parse().map_err(|_| bad())?;
    let h: u32 = h.trim().parse().map_err(|_| bad())?;
    if !(16..=4096).contains(&w) || !(16..=4096).contains(&h) {
        return Err(bad());
    }
    Ok((w, h))
}

/// The resolved settings of one clip.
#[derive(Clone, Debug)]
pub struct SynthConfig {
    pub preset: Preset,
    pub frames: u32,
    pub seed: u64,
    pub width: u32,
    pub height: u32,
    pub focal_px: f32,
    pub noise: f32,
    pub jpeg_quality: u8,
}

impl SynthConfig {
    /// Checks and resolves the arguments (preset defaults for noise and JPEG quality).
    pub fn from_args(a: &SynthArgs) -> Result<SynthConfig, SynthError> {
        let (width, height) = parse_size(&a.size)?;
        if a.frames == 0 {
            return Err(SynthError::Frames);
        }
        let focal_px = a.focal_px.unwrap_or(width as f32);
        if !(focal_px.is_finite() && focal_px > 0.0) {
            return Err(SynthError::Focal(focal_px));
        }
        let noise = a
            .noise
            .unwrap_or(if a.preset == Preset::Hard { 0.02 } else { 0.0 });
        if !(0.0..=1.0).contains(&noise) {
            return Err(SynthError::Noise(noise));
        }
        Ok(SynthConfig {
            preset: a.preset,
            frames: a.frames,
            seed: a.seed,
            width,
            height,
            focal_px,
            noise,
            jpeg_quality: if a.preset == Preset::Hard { 70 } else { 90 },
        })
    }
}

/// `facetrack synth`.
pub fn run(args: &SynthArgs) -> Result<(), SynthError> {
    let cfg = SynthConfig::from_args(args)?;
    let model = model::embedded()?;
    let gt_file = std::fs::File::create(&args.gt).map_err(|e| SynthError::Io {
        path: args.gt.clone(),
        source: e,
    })?;
    let mut gt = std::io::BufWriter::new(gt_file);
    let mut avi = AviWriter::create(&args.out, cfg.width, cfg.height, FPS, 1)?;
    let mut jpeg = Vec::new();
    let mut line = Vec::new();
    generate(&model, &cfg, |rgb, rec| {
        encode_jpeg_rgb8(rgb, cfg.width, cfg.height, cfg.jpeg_quality, &mut jpeg)?;
        avi.write_jpeg(&jpeg)?;
        line.clear();
        serde_json::to_writer(&mut line, rec).map_err(|e| SynthError::Io {
            path: args.gt.clone(),
            source: e.into(),
        })?;
        line.push(b'\n');
        gt.write_all(&line).map_err(|e| SynthError::Io {
            path: args.gt.clone(),
            source: e,
        })
    })?;
    avi.finish()?;
    gt.flush().map_err(|e| SynthError::Io {
        path: args.gt.clone(),
        source: e,
    })?;
    tracing::info!(frames = cfg.frames, video = %args.out.display(), gt = %args.gt.display(), "synthesised");
    Ok(())
}

/// A random person from the model's priors (weights N(0,1), clamped to +-2.5 sd).
pub fn random_person(model: &FaceModel, rng: &mut Rng) -> (Vec<f32>, Vec<f32>) {
    let id = (0..model.identity.len())
        .map(|_| rng.normal().clamp(-2.5, 2.5))
        .collect();
    let tex = (0..model.texture.modes.len())
        .map(|_| rng.normal().clamp(-2.5, 2.5))
        .collect();
    (id, tex)
}

/// A person's neutral state (`identity`, `texture`: weights as [`random_person`] draws them) at
/// the rotation `euler`, with the face centre ([`model::FACE_CENTRE`]) at `centre_cam` (cm).
pub fn posed_person(
    model: &FaceModel,
    identity: Vec<f32>,
    texture: Vec<f32>,
    euler: model::Euler,
    centre_cam: Vec3,
) -> FaceParams {
    let mut p = model.neutral_params(0.0);
    p.identity = identity;
    p.texture = texture;
    p.pose = Pose::from_euler(euler, Vec3::ZERO);
    p.pose.t_cm = centre_cam - p.pose.rotation * model::FACE_CENTRE;
    p
}

/// Renders every frame of a clip and hands the RGB8 picture and its record to `sink`.
pub fn generate(
    model: &FaceModel,
    cfg: &SynthConfig,
    mut sink: impl FnMut(&[u8], &FrameRecord) -> Result<(), SynthError>,
) -> Result<(), SynthError> {
    let mut rng = Rng::new(cfg.seed);
    let (identity, texture_w) = random_person(model, &mut rng);
    let cam = Camera::new(cfg.width, cfg.height, Some(cfg.focal_px));
    let background = motion::background(cfg.width, cfg.height, &mut rng);
    let mut script = motion::Script::new(model, cfg.preset, cfg.frames, &mut rng);
    let mut noise_rng = Rng::new(cfg.seed ^ 0x9e37_79b9_7f4a_7c15);

    let mut texture = Texture::new(2, 2, Vec2::ZERO, Vec2::ONE);
    model.texture.instance(&texture_w, &mut texture);
    let mut renderer = Renderer::new();
    let mut target = Target::new(cfg.width, cfg.height);
    let mut shape = Vec::new();
    let mut rgb = Vec::new();
    let mut lm_px = vec![Vec2::ZERO; model.landmarks.len()];
    let mut lm_vis = vec![false; model.landmarks.len()];
    // Distance so that the face spans about 30 % of the image width at the camera's focal length.
    let distance = 15.0 * cfg.focal_px / (0.3 * cfg.width as f32);
    for f in 0..cfg.frames {
        let s = script.at(f, distance);
        let mut p = FaceParams {
            identity: identity.clone(),
            expression: s.expression,
            gaze_deg: s.gaze,
            pose: Pose::from_euler(s.euler, Vec3::ZERO),
            light: s.light,
            texture: texture_w.clone(),
        };
        // Keep the face centre where the script puts it.
        p.pose.t_cm = s.face_centre_cam - p.pose.rotation * model::FACE_CENTRE;
        renderer.render_face(
            model,
            &p,
            &mut shape,
            &texture,
            &cam,
            Vec3::ZERO,
            &mut target,
        )?;
        crate::render::composite_rgb8(&target, &background, &mut rgb);
        if cfg.noise > 0.0 {
            let s = cfg.noise * 255.0;
            for v in rgb.iter_mut() {
                *v = (*v as f32 + s * noise_rng.normal())
                    .round()
                    .clamp(0.0, 255.0) as u8;
            }
        }
        crate::render::landmarks(
            model,
            &shape,
            &p.pose,
            &cam,
            &target,
            &mut lm_px,
            &mut lm_vis,
        );
        let rec = FrameRecord::from_params(
            f as u64,
            f as f64 / FPS as f64,
            &cam,
            model,
            &p,
            &lm_px,
            &lm_vis,
        );
        sink(&rgb, &rec)?;
    }
    Ok(())
}

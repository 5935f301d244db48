//! Measuring single-image fits: on synthetic frames against their ground truth, and on the
//! London photos against their template landmarks. `facetrack eval` prints these; README quotes
//! them with the commands. Stands above `fit` and `builder` (it reads the London set through the
//! builder's loader); nothing in the tracker imports it.

use crate::aaaam::Database;
use crate::builder::london::{self, FRL_TO_IBUG};
use crate::builder::texture::{HELD_OUT, PHOTO_FOCAL_WIDTHS};
use crate::fit::image::{ImageFitConfig, ImageFitter};
use crate::model::{FaceModel, rotation_angle_deg};
use crate::output::record::FrameRecord;
use crate::render::Camera;
use crate::synth::{SynthConfig, generate};
use glam::Vec2;

/// Per-frame outcome of a synthetic evaluation.
#[derive(Clone, Debug)]
pub struct SynthFrame {
    pub frame: u64,
    pub yaw: f32,
    /// `None` when no face was found.
    pub rotation_err_deg: Option<f32>,
    pub landmark_err_px: Option<f32>,
    /// Absolute errors of the expressions whose true weight exceeds 0.1.
    pub expression_abs_err: Vec<f32>,
    pub ms: f64,
}

/// Mean pixel distance over the visible points 17-67 between the fitted and true landmarks.
pub fn landmark_error(
    model: &FaceModel,
    p: &crate::model::FaceParams,
    cam: &Camera,
    truth: &FrameRecord,
) -> Option<f32> {
    let lm = truth.landmarks68_px.as_ref()?;
    let vis = truth.landmarks68_visible.as_ref()?;
    let mut shape = Vec::new();
    model.shape_of(p, &mut shape);
    let (mut e, mut n) = (0.0, 0);
    for k in 17..68 {
        if vis[k] {
            let x = cam.project(
                p.pose
                    .apply(model.surface_point(&model.landmarks[k], &shape)),
            );
            e += (x - Vec2::from(lm[k])).length();
            n += 1;
        }
    }
    (n > 0).then(|| e / n as f32)
}

/// Fits every `step`-th frame of a synthetic clip with |yaw| <= `max_yaw`, each alone.
pub fn eval_synth(
    model: &FaceModel,
    cfg: &SynthConfig,
    step: u32,
    max_yaw: f32,
    fit_cfg: ImageFitConfig,
    db: Database,
) -> Result<Vec<SynthFrame>, Box<dyn std::error::Error>> {
    let cam = Camera::new(cfg.width, cfg.height, Some(cfg.focal_px));
    let mut fitter = ImageFitter::new(model, &cam, fit_cfg, db)?;
    let mut out = Vec::new();
    let mut failure: Option<String> = None;
    generate(model, cfg, |rgb, rec| {
        let Some(pose) = rec.pose else { return Ok(()) };
        if rec.frame % step.max(1) as u64 != 0
            || pose.euler_deg.yaw.abs() > max_yaw
            || failure.is_some()
        {
            return Ok(());
        }
        let t0 = std::time::Instant::now();
        let r = match fitter.fit(model, rgb) {
            Ok(r) => r,
            Err(e) => {
                failure = Some(e.to_string());
                return Ok(());
            }
        };
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let mut f = SynthFrame {
            frame: rec.frame,
            yaw: pose.euler_deg.yaw,
            rotation_err_deg: None,
            landmark_err_px: None,
            expression_abs_err: Vec::new(),
            ms,
        };
        if let Some(r) = r {
            let p = &r.fit.params;
            f.rotation_err_deg = Some(rotation_angle_deg(p.pose.rotation, pose.rotation()));
            f.landmark_err_px = landmark_error(model, p, &cam, rec);
            if let Some(ex) = &rec.expression {
                for (j, name) in model.expression_names.iter().enumerate() {
                    if let Some(&w) = ex.get(name)
                        && w > 0.1
                    {
                        f.expression_abs_err.push((p.expression[j] - w).abs());
                    }
                }
            }
        }
        out.push(f);
        Ok(())
    })?;
    if let Some(e) = failure {
        return Err(e.into());
    }
    Ok(out)
}

/// Per-person outcome on the London photos.
#[derive(Clone, Debug)]
pub struct LondonPerson {
    pub id: String,
    /// Normalised mean error of the 18 README landmarks (distance over the 36-45 distance).
    pub nme: Option<f32>,
    /// mouthSmile_L + mouthSmile_R of the neutral and the smiling photo.
    pub smile_neutral: Option<f32>,
    pub smile_smiling: Option<f32>,
}

/// Fits the neutral (and smiling) photos of the people held out of the texture model.
pub fn eval_london(
    model: &FaceModel,
    faces: &std::path::Path,
    fit_cfg: ImageFitConfig,
    db: Database,
) -> Result<Vec<LondonPerson>, Box<dyn std::error::Error>> {
    let people = london::people(faces)?;
    let held = &people[people.len().saturating_sub(HELD_OUT)..];
    let (sl, sr) = (
        model.expression_index("mouthSmile_L"),
        model.expression_index("mouthSmile_R"),
    );
    let mut fitter: Option<(u32, u32, ImageFitter)> = None;
    let mut out = Vec::new();
    for p in held {
        let pts = london::read_points(&p.points_file)?;
        let mut fit_photo = |path: &std::path::Path| -> Result<
            Option<(crate::model::FaceParams, Camera)>,
            Box<dyn std::error::Error>,
        > {
            let photo = london::Photo::load(path)?;
            if fitter
                .as_ref()
                .is_none_or(|f| (f.0, f.1) != (photo.width, photo.height))
            {
                let cam = Camera::new(
                    photo.width,
                    photo.height,
                    Some(PHOTO_FOCAL_WIDTHS * photo.width as f32),
                );
                fitter = Some((
                    photo.width,
                    photo.height,
                    ImageFitter::new(model, &cam, fit_cfg.clone(), db.clone())?,
                ));
            }
            let Some((_, _, f)) = fitter.as_mut() else {
                return Ok(None);
            };
            let cam = *f.camera();
            Ok(f.fit(model, &photo.rgb)?.map(|r| (r.fit.params, cam)))
        };
        let smile = |q: &crate::model::FaceParams| {
            sl.zip(sr).map(|(a, b)| q.expression[a] + q.expression[b])
        };
        let neutral = fit_photo(&p.neutral)?;
        let nme = neutral.as_ref().map(|(q, cam)| {
            let mut shape = Vec::new();
            model.shape_of(q, &mut shape);
            let proj = |ibug: usize| {
                cam.project(
                    q.pose
                        .apply(model.surface_point(&model.landmarks[ibug], &shape)),
                )
            };
            let eye = (pts[18] - pts[27]).length().max(1.0);
            let e: f32 = FRL_TO_IBUG
                .iter()
                .map(|&(frl, ibug)| (proj(ibug) - pts[frl]).length())
                .sum::<f32>()
                / FRL_TO_IBUG.len() as f32;
            e / eye
        });
        let smiling = match &p.smiling {
            Some(s) => fit_photo(s)?,
            None => None,
        };
        out.push(LondonPerson {
            id: p.id.clone(),
            nme,
            smile_neutral: neutral.as_ref().and_then(|(q, _)| smile(q)),
            smile_smiling: smiling.as_ref().and_then(|(q, _)| smile(q)),
        });
    }
    Ok(out)
}

/// The median of a sample (NaN for none).
pub fn median(mut v: Vec<f32>) -> f32 {
    if v.is_empty() {
        return f32::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

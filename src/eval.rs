//! Measuring single-image fits: on synthetic frames against their ground truth, on the
//! London photos against their template landmarks, and from the truth of the independent
//! renders (how far the fit's minimum lies from it); and the front-end's points against the
//! surface points the fit pins them to, at a clip's truth. `facetrack eval` prints these. Stands
//! above `fit` and `builder` (it reads the London set through the builder's loader); nothing
//! in the tracker imports it.

use crate::aaaam::Database;
use crate::builder::london::{self, FRL_TO_IBUG};
use crate::builder::texture::{HELD_OUT, PHOTO_FOCAL_WIDTHS};
use crate::fit::image::ImageFitConfig;
use crate::fit::params::ParamSet;
use crate::fit::pyramid::Phase;
use crate::model::{FaceModel, FaceParams, rotation_angle_deg};
use crate::output::record::{FrameRecord, PoseRecord};
use crate::pipeline::photo::PhotoFitter;
use crate::render::Camera;
use crate::synth::{SynthConfig, generate};
use glam::Vec2;
use std::collections::BTreeMap;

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
    (step, max_yaw): (u32, f32),
    fit_cfg: ImageFitConfig,
    frontend: bool,
    db: Database,
    progress: &dyn crate::progress::Progress,
) -> Result<Vec<SynthFrame>, Box<dyn std::error::Error>> {
    let cam = Camera::new(cfg.width, cfg.height, Some(cfg.focal_px));
    progress.set_total(cfg.frames as u64);
    let mut fitter = PhotoFitter::with_frontend(model, &cam, fit_cfg, db, frontend)?;
    let mut out = Vec::new();
    let mut failure: Option<String> = None;
    generate(model, cfg, |rgb, rec| {
        progress.advance(1);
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
    /// Normalised mean error of the London README's 18 landmarks (distance over the 36-45
    /// distance).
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
    frontend: bool,
    db: Database,
    progress: &dyn crate::progress::Progress,
) -> Result<Vec<LondonPerson>, Box<dyn std::error::Error>> {
    let people = london::people(faces)?;
    let held = &people[people.len().saturating_sub(HELD_OUT)..];
    progress.set_total(held.len() as u64);
    let (sl, sr) = (
        model.expression_index("mouthSmile_L"),
        model.expression_index("mouthSmile_R"),
    );
    let mut fitter: Option<(u32, u32, PhotoFitter)> = None;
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
                    PhotoFitter::with_frontend(model, &cam, fit_cfg.clone(), db.clone(), frontend)?,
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
        progress.advance(1);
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

/// Frames held in memory as a file-like source (for measuring the tracker on clips made on the
/// fly).
pub struct MemorySource {
    info: crate::capture::SourceInfo,
    frames: Vec<Vec<u8>>,
    next: usize,
}

impl MemorySource {
    /// RGB8 frames of one size at `fps`, named `name` in errors and records.
    pub fn new(name: &str, width: u32, height: u32, fps: f64, frames: Vec<Vec<u8>>) -> Self {
        MemorySource {
            info: crate::capture::SourceInfo {
                name: name.to_string(),
                width,
                height,
                fps: Some(fps),
                frames: Some(frames.len()),
                live: false,
            },
            frames,
            next: 0,
        }
    }
}

impl crate::capture::Source for MemorySource {
    fn info(&self) -> &crate::capture::SourceInfo {
        &self.info
    }

    fn read(
        &mut self,
        frame: &mut crate::capture::Frame,
    ) -> Result<bool, crate::capture::CaptureError> {
        let Some(rgb) = self.frames.get(self.next) else {
            return Ok(false);
        };
        frame.rgb.clear();
        frame.rgb.extend_from_slice(rgb);
        frame.jpeg.clear(); // RGB in memory: no JPEG
        frame.seq = self.next as u64;
        frame.stream_time_s = self.next as f64 / self.info.fps.unwrap_or(30.0);
        frame.captured = std::time::Instant::now();
        frame.width = self.info.width;
        frame.height = self.info.height;
        self.next += 1;
        Ok(true)
    }
}

/// A synthetic clip as the tracker would read it from the AVI `facetrack synth` writes: each
/// frame JPEG-encoded at the preset's quality and decoded again; with its ground truth.
pub fn synth_clip(
    model: &FaceModel,
    cfg: &SynthConfig,
) -> Result<(Vec<Vec<u8>>, Vec<FrameRecord>), crate::synth::SynthError> {
    let (mut frames, mut truth) = (Vec::new(), Vec::new());
    let mut jpeg = Vec::new();
    generate(model, cfg, |rgb, rec| {
        crate::output::avi::encode_jpeg_rgb8(
            rgb,
            cfg.width,
            cfg.height,
            cfg.jpeg_quality,
            &mut jpeg,
        )?;
        let mut out = Vec::new();
        crate::capture::avi::decode_jpeg_rgb8(&jpeg, &mut out)?;
        frames.push(out);
        truth.push(rec.clone());
        Ok(())
    })?;
    Ok((frames, truth))
}

/// How well tracker records match the ground truth of a clip.
#[derive(Clone, Debug, Default)]
pub struct TrackScore {
    pub frames: usize,
    pub tracked: usize,
    /// Per tracked frame: the angle of `R_est R_true^T`, degrees.
    pub rotation_err_deg: Vec<f32>,
    /// Per tracked frame: mean pixel distance over the visible points 17-67 over the true
    /// distance between points 36 and 45.
    pub nme: Vec<f32>,
    /// Per tracked frame: |jawOpen_est - jawOpen_true|.
    pub jaw_abs_err: Vec<f32>,
    /// Per tracked frame: the gaze error, degrees (the length of the `[yaw, pitch]` difference,
    /// averaged over the two eyes).
    pub gaze_err_deg: Vec<f32>,
    /// RMS angle between each tracked frame's rotation and their mean rotation, degrees.
    pub jitter_deg: f32,
    /// Per tracked frame: |estimate - truth| of each of [`SCORED_EXPRESSIONS`] the truth has.
    pub expression_abs_err: BTreeMap<&'static str, Vec<f32>>,
    /// Per tracked frame, in the order of `rotation_err_deg`: the record's confidence.
    pub confidence: Vec<f32>,
    /// Per tracked frame, in the same order: the true yaw, degrees (for banding by pose).
    pub true_yaw_deg: Vec<f32>,
}

/// The expressions whose error [`score_track`] reports.
pub const SCORED_EXPRESSIONS: [&str; 5] = [
    "jawOpen",
    "eyeBlink_L",
    "eyeBlink_R",
    "mouthSmile_L",
    "mouthSmile_R",
];

/// Spearman's rank correlation of two samples of equal length (ties share their mean rank);
/// NaN for fewer than 3 or a constant sample.
pub fn rank_correlation(a: &[f32], b: &[f32]) -> f32 {
    fn ranks(v: &[f32]) -> Vec<f64> {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
        let mut r = vec![0.0; v.len()];
        let mut i = 0;
        while i < idx.len() {
            let mut j = i;
            while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
                j += 1;
            }
            for k in i..=j {
                r[idx[k]] = 0.5 * (i + j) as f64;
            }
            i = j + 1;
        }
        r
    }
    if a.len() != b.len() || a.len() < 3 {
        return f32::NAN;
    }
    let (ra, rb) = (ranks(a), ranks(b));
    let n = ra.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in ra.iter().zip(&rb) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    (sab / (saa * sbb).sqrt()) as f32
}

/// The JSON lines of `path` (blank ones skipped), each with its line number; the error names the
/// file and the line.
fn json_lines<T: serde::de::DeserializeOwned>(
    path: &std::path::Path,
) -> Result<Vec<(usize, T)>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .map(|v| (i + 1, v))
                .map_err(|e| format!("{}: line {}: {e}", path.display(), i + 1))
        })
        .collect()
}

/// One line of a ground truth: `synth`'s (a record, its pose under `pose`) or the independent
/// renders' (`R` and `t_cm` at the top level).
#[derive(serde::Deserialize)]
struct TruthLine {
    #[serde(flatten)]
    record: FrameRecord,
    #[serde(rename = "R", default)]
    r: Option<[[f32; 3]; 3]>,
    #[serde(default)]
    t_cm: Option<[f32; 3]>,
}

/// Reads a ground truth's JSON lines, either schema (see [`TruthLine`]); the error names the
/// file and the line.
pub fn read_truth(path: &std::path::Path) -> Result<Vec<FrameRecord>, String> {
    json_lines::<TruthLine>(path)?
        .into_iter()
        .map(|(line, t)| {
            let mut rec = t.record;
            if rec.pose.is_none()
                && let (Some(r), Some(tc)) = (t.r, t.t_cm)
            {
                let rotation = glam::Mat3::from_cols_array_2d(&r).transpose();
                rec.pose = Some(PoseRecord::from_pose(&crate::model::Pose {
                    rotation,
                    t_cm: glam::Vec3::from(tc),
                }));
            }
            if rec.pose.is_none() {
                return Err(format!(
                    "{}: line {line}: no pose (expected `pose` or `R` and `t_cm`)",
                    path.display()
                ));
            }
            Ok(rec)
        })
        .collect()
}

/// Scores records against the ground truth, matched by frame number.
pub fn score_track(records: &[FrameRecord], truth: &[FrameRecord]) -> TrackScore {
    let mut s = TrackScore {
        frames: records.len(),
        ..TrackScore::default()
    };
    let mut rotations = Vec::new();
    for r in records {
        let tracked = r.fit.as_ref().and_then(|f| f.state.as_deref()) == Some("tracking");
        let Some(t) = truth.iter().find(|t| t.frame == r.frame) else {
            continue;
        };
        let (Some(pe), Some(pt)) = (&r.pose, &t.pose) else {
            continue;
        };
        if !tracked {
            continue;
        }
        s.tracked += 1;
        rotations.push(pe.rotation());
        s.rotation_err_deg.push(pe.angle_to(pt));
        s.confidence
            .push(r.fit.as_ref().map_or(0.0, |f| f.confidence));
        s.true_yaw_deg.push(pt.euler_deg.yaw);
        if let (Some(ee), Some(et)) = (&r.expression, &t.expression) {
            for name in SCORED_EXPRESSIONS {
                if let (Some(a), Some(b)) = (ee.get(name), et.get(name)) {
                    s.expression_abs_err
                        .entry(name)
                        .or_default()
                        .push((a - b).abs());
                }
            }
        }
        if let (Some(le), Some(lt), Some(vis)) =
            (&r.landmarks68_px, &t.landmarks68_px, &t.landmarks68_visible)
        {
            let d = Vec2::from(lt[36]).distance(Vec2::from(lt[45]));
            let (mut e, mut n) = (0.0, 0);
            for k in 17..68 {
                if vis[k] {
                    e += Vec2::from(le[k]).distance(Vec2::from(lt[k]));
                    n += 1;
                }
            }
            if n > 0 && d > 0.0 {
                s.nme.push(e / n as f32 / d);
            }
        }
        if let (Some(ee), Some(et)) = (&r.expression, &t.expression)
            && let (Some(a), Some(b)) = (ee.get("jawOpen"), et.get("jawOpen"))
        {
            s.jaw_abs_err.push((a - b).abs());
        }
        if let (Some(ge), Some(gt)) = (&r.gaze_deg, &t.gaze_deg) {
            let d = |a: [f32; 2], b: [f32; 2]| Vec2::from(a).distance(Vec2::from(b));
            s.gaze_err_deg
                .push(0.5 * (d(ge.left, gt.left) + d(ge.right, gt.right)));
        }
    }
    if !rotations.is_empty() {
        let q = rotations
            .iter()
            .map(glam::Quat::from_mat3)
            .fold(glam::Vec4::ZERO, |acc, q| {
                // Same hemisphere as the first, so the average is meaningful.
                let q0 = glam::Quat::from_mat3(&rotations[0]);
                let q = if q.dot(q0) < 0.0 { -q } else { q };
                acc + glam::Vec4::from(q)
            });
        let mean = glam::Mat3::from_quat(glam::Quat::from_vec4(q).normalize());
        let ms: f32 = rotations
            .iter()
            .map(|r| rotation_angle_deg(*r, mean).powi(2))
            .sum::<f32>()
            / rotations.len() as f32;
        s.jitter_deg = ms.sqrt();
    }
    s
}

/// The mean of a sample (NaN for none).
pub fn mean(v: &[f32]) -> f32 {
    v.iter().sum::<f32>() / v.len() as f32
}

/// One frame of another tracker's output (`../shared/recordings/mediapipe/*.jsonl`): whether
/// it found a face, and its 68 points (iBUG order) in pixels.
#[derive(Clone, Debug, serde::Deserialize)]
pub struct PeerFrame {
    pub frame: u64,
    pub found: bool,
    #[serde(default)]
    pub landmarks68_px: Option<Vec<[f32; 2]>>,
}

/// Reads a peer's JSON lines; the error names the file and the line.
pub fn read_peer(path: &std::path::Path) -> Result<Vec<PeerFrame>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let f: PeerFrame = serde_json::from_str(l)
                .map_err(|e| format!("{}: line {}: {e}", path.display(), i + 1))?;
            match &f.landmarks68_px {
                Some(p) if p.len() != 68 => Err(format!(
                    "{}: line {}: {} landmarks, expected 68",
                    path.display(),
                    i + 1,
                    p.len()
                )),
                None if f.found => Err(format!(
                    "{}: line {}: a found face without landmarks68_px",
                    path.display(),
                    i + 1
                )),
                _ => Ok(f),
            }
        })
        .collect()
}

/// The landmark groups [`PeerScore`] reports (iBUG point ranges).
pub const PEER_GROUPS: [(&str, std::ops::Range<usize>); 4] = [
    ("brows", 17..27),
    ("nose", 27..36),
    ("eyes", 36..48),
    ("mouth", 48..68),
];

/// Our tracked frames against a peer's found ones, matched by frame number; on the frames both
/// have a face, the distance between the two point sets (points 17-67: a peer's jaw line may be
/// fixed mesh vertices) over the peer's 36-45 distance, as [`TrackScore::nme`] is over the
/// truth's.
#[derive(Clone, Debug, Default)]
pub struct PeerScore {
    /// Frames both have a face on.
    pub both: usize,
    /// Frames we track and the peer finds no face on.
    pub only_ours: usize,
    /// Frames the peer finds a face on and we do not track.
    pub only_peer: usize,
    /// Per frame both have a face on: the mean point distance (17-67) over the peer's 36-45.
    pub nme: Vec<f32>,
    /// Per [`PEER_GROUPS`] group: the median of the per-frame mean distance (over the peer's
    /// 36-45), and the same after each point's mean offset over the frames is taken out. Two
    /// landmark definitions differ by a fixed offset per point (where each places the brow,
    /// the nose's sides); what is left moves from frame to frame.
    pub groups: Vec<(&'static str, f32, f32)>,
}

/// Scores `records` against a peer's frames (see [`PeerScore`]).
pub fn score_against_peer(records: &[FrameRecord], peer: &[PeerFrame]) -> PeerScore {
    let mut s = PeerScore::default();
    // Per frame both have a face on: each point's offset from the peer's, over its 36-45.
    let mut offsets: Vec<Vec<Vec2>> = Vec::new();
    for r in records {
        let tracked = r.fit.as_ref().and_then(|f| f.state.as_deref()) == Some("tracking");
        let p = peer.iter().find(|p| p.frame == r.frame);
        let peer_points = p
            .filter(|p| p.found)
            .and_then(|p| p.landmarks68_px.as_ref());
        match (
            tracked.then_some(r.landmarks68_px.as_ref()).flatten(),
            peer_points,
        ) {
            (Some(ours), Some(theirs)) => {
                let d = Vec2::from(theirs[36]).distance(Vec2::from(theirs[45]));
                if d <= 0.0 {
                    continue;
                }
                s.both += 1;
                let o: Vec<Vec2> = ours
                    .iter()
                    .zip(theirs)
                    .map(|(a, b)| (Vec2::from(*a) - Vec2::from(*b)) / d)
                    .collect();
                s.nme
                    .push(o[17..68].iter().map(|v| v.length()).sum::<f32>() / 51.0);
                offsets.push(o);
            }
            (Some(_), None) => s.only_ours += 1,
            (None, Some(_)) => s.only_peer += 1,
            (None, None) => {}
        }
    }
    if offsets.is_empty() {
        return s;
    }
    let n = offsets.len() as f32;
    let bias: Vec<Vec2> = (0..68)
        .map(|k| offsets.iter().map(|o| o[k]).sum::<Vec2>() / n)
        .collect();
    for (name, range) in PEER_GROUPS {
        let per_frame = |centre: bool| {
            median(
                offsets
                    .iter()
                    .map(|o| {
                        range
                            .clone()
                            .map(|k| (o[k] - if centre { bias[k] } else { Vec2::ZERO }).length())
                            .sum::<f32>()
                            / range.len() as f32
                    })
                    .collect(),
            )
        };
        s.groups.push((name, per_frame(false), per_frame(true)));
    }
    s
}

/// Reads tracker records (JSON lines, as `track --out` writes them); the error names the file
/// and the line. Frames without a face (`pose: null`) are kept.
pub fn read_records(path: &std::path::Path) -> Result<Vec<FrameRecord>, String> {
    Ok(json_lines(path)?.into_iter().map(|(_, r)| r).collect())
}

/// The median of a sample (NaN for none).
pub fn median_of(v: &[f32]) -> f32 {
    let mut v = v.to_vec();
    v.sort_by(f32::total_cmp);
    match v.len() {
        0 => f32::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// What `eval records` prints: [`score_track`] of the records, with the confidence's relation
/// to the rotation error (rank correlation overall and within each 15 degree band of true yaw;
/// frames more than 10 degrees off with a confidence over 0.5; frames within 3 degrees with a
/// confidence of at least 0.7).
pub fn records_report(records: &[FrameRecord], truth: &[FrameRecord]) -> String {
    let s = score_track(records, truth);
    // The truth's frames from the records' first on (`track --start-frame` starts later).
    let first = records.first().map_or(0, |r| r.frame);
    let due = truth.iter().filter(|t| t.frame >= first).count();
    let mut out = format!(
        "tracked {}/{} ({:.1} %); rotation error median {:.2} deg, p90 {:.2}; NME 17-67 median {:.2} %; jitter {:.3} deg",
        s.tracked,
        due,
        100.0 * s.tracked as f32 / due.max(1) as f32,
        median_of(&s.rotation_err_deg),
        quantile(&s.rotation_err_deg, 0.9),
        100.0 * median_of(&s.nme),
        s.jitter_deg
    );
    let exprs: Vec<String> = s
        .expression_abs_err
        .iter()
        .map(|(n, e)| format!("{n} {:.3}", mean(e)))
        .collect();
    if !exprs.is_empty() {
        out += &format!("\nexpression MAE: {}", exprs.join(", "));
    }
    if !s.gaze_err_deg.is_empty() {
        out += &format!("\ngaze error median {:.2} deg", median_of(&s.gaze_err_deg));
    }
    let (slope, lag) = follow(records, truth);
    out += &format!(
        "\nmotion: slope of estimated on true frame-to-frame rotation {slope:.2}; lag {lag} frames"
    );
    let rho = rank_correlation(&s.confidence, &s.rotation_err_deg);
    let bands: Vec<String> = (-4..4)
        .filter_map(|b| {
            let (lo, hi) = (15.0 * b as f32, 15.0 * (b + 1) as f32);
            let idx: Vec<usize> = (0..s.tracked)
                .filter(|&i| (lo..hi).contains(&s.true_yaw_deg[i]))
                .collect();
            (idx.len() >= 5).then(|| {
                let c: Vec<f32> = idx.iter().map(|&i| s.confidence[i]).collect();
                let e: Vec<f32> = idx.iter().map(|&i| s.rotation_err_deg[i]).collect();
                format!(
                    "[{lo:.0}, {hi:.0}) {:.2} (n {})",
                    rank_correlation(&c, &e),
                    idx.len()
                )
            })
        })
        .collect();
    let far = (0..s.tracked).filter(|&i| s.rotation_err_deg[i] > 10.0);
    let far_confident = far.clone().filter(|&i| s.confidence[i] > 0.5).count();
    let near: Vec<usize> = (0..s.tracked)
        .filter(|&i| s.rotation_err_deg[i] <= 3.0)
        .collect();
    let near_confident = near.iter().filter(|&&i| s.confidence[i] >= 0.7).count();
    out += &format!(
        "\nconfidence: rank correlation with rotation error {rho:.2}; by true yaw: {}; over 10 deg off with confidence > 0.5: {} of {}; within 3 deg with confidence >= 0.7: {} of {} ({:.0} %)",
        if bands.is_empty() {
            "-".to_string()
        } else {
            bands.join(", ")
        },
        far_confident,
        far.count(),
        near_confident,
        near.len(),
        100.0 * near_confident as f32 / near.len().max(1) as f32
    );
    out
}

/// How the estimate follows the head, over runs of consecutive tracked frames: the slope of
/// the estimated frame-to-frame rotation (a rotation vector, camera axes) regressed on the
/// true one through the origin (1: it moves as far as the head), and the shift, in frames, of
/// the estimated rotations against the true ones (-5 to 5) that brings them closest (the
/// estimate's lag; 0 for a clip too short to tell).
pub fn follow(records: &[FrameRecord], truth: &[FrameRecord]) -> (f32, i32) {
    let rot = |r: &FrameRecord| r.pose.as_ref().map(PoseRecord::rotation);
    let tracked = |r: &FrameRecord| {
        r.fit.as_ref().and_then(|f| f.state.as_deref()) == Some("tracking") && r.pose.is_some()
    };
    let truth_at = |frame: u64| truth.iter().find(|t| t.frame == frame).and_then(rot);
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for w in records.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        if b.frame != a.frame + 1 || !tracked(a) || !tracked(b) {
            continue;
        }
        let (Some(ea), Some(eb), Some(ta), Some(tb)) =
            (rot(a), rot(b), truth_at(a.frame), truth_at(b.frame))
        else {
            continue;
        };
        let ve = crate::fit::solve::rotation_vector(eb * ea.transpose());
        let vt = crate::fit::solve::rotation_vector(tb * ta.transpose());
        num += ve.dot(vt) as f64;
        den += vt.length_squared() as f64;
    }
    let slope = if den > 0.0 {
        (num / den) as f32
    } else {
        f32::NAN
    };
    let mut best = (f32::INFINITY, 0);
    for shift in -5i32..=5 {
        let mut errs = Vec::new();
        for r in records.iter().filter(|r| tracked(r)) {
            let f = r.frame as i64 - shift as i64;
            if let (Some(e), Ok(f)) = (rot(r), u64::try_from(f))
                && let Some(t) = truth_at(f)
            {
                errs.push(rotation_angle_deg(e, t));
            }
        }
        if errs.len() >= 10 {
            let m = mean(&errs);
            if m < best.0 {
                best = (m, shift);
            }
        }
    }
    (slope, best.1)
}

/// The turn that an identity gives the face besides its shape: the rotation part of the
/// least-squares rigid motion (`omega x (X - c) + tau`, `c` the mean face's centroid) that
/// best matches the identity's displacement of the mean face over all of the model's
/// vertices, as a small-angle rotation vector in degrees about the model's axes. ICT's modes
/// carry such a turn (docs/design.md, "The pose belongs to the identity's frame"), so a pose
/// in the model's frame is only as right as the identity's turn.
pub fn identity_tilt_deg(model: &FaceModel, identity: &[f32]) -> glam::Vec3 {
    let mut shape = Vec::new();
    model.identity_shape(identity, &mut shape);
    let n = model.mean.len().max(1);
    let c = model.mean.iter().copied().sum::<glam::Vec3>() / n as f32;
    let mut ata = nalgebra::Matrix6::<f64>::zeros();
    let mut atb = nalgebra::Vector6::<f64>::zeros();
    for (x, y) in model.mean.iter().zip(&shape) {
        let (x, d) = ((*x - c).as_dvec3(), (*y - *x).as_dvec3());
        // Row i of the 3x6 system: d_i = (omega x x)_i + tau_i.
        let rows = [
            ([0.0, x.z, -x.y, 1.0, 0.0, 0.0], d.x),
            ([-x.z, 0.0, x.x, 0.0, 1.0, 0.0], d.y),
            ([x.y, -x.x, 0.0, 0.0, 0.0, 1.0], d.z),
        ];
        for (r, di) in rows {
            let r = nalgebra::Vector6::from_row_slice(&r);
            ata += r * r.transpose();
            atb += r * di;
        }
    }
    match ata.cholesky() {
        Some(ch) => {
            let w = ch.solve(&atb);
            glam::Vec3::new(w[0] as f32, w[1] as f32, w[2] as f32) * 180.0 / std::f32::consts::PI
        }
        None => glam::Vec3::NAN,
    }
}

/// The rotation that best turns the centred points `a` onto the centred points `b` (Kabsch,
/// equal weights).
fn aligning_rotation(a: &[glam::Vec3], b: &[glam::Vec3]) -> glam::Mat3 {
    let n = a.len().max(1) as f32;
    let (ca, cb) = (
        a.iter().copied().sum::<glam::Vec3>() / n,
        b.iter().copied().sum::<glam::Vec3>() / n,
    );
    let mut h = nalgebra::Matrix3::<f64>::zeros();
    for (p, q) in a.iter().zip(b) {
        let (p, q) = ((*p - ca).as_dvec3(), (*q - cb).as_dvec3());
        h += nalgebra::Vector3::new(p.x, p.y, p.z)
            * nalgebra::Vector3::new(q.x, q.y, q.z).transpose();
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return glam::Mat3::IDENTITY;
    };
    let d = (v_t.transpose() * u.transpose()).determinant().signum();
    let r = v_t.transpose()
        * nalgebra::Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0, 1.0, d))
        * u.transpose();
    glam::Mat3::from_cols_array(&std::array::from_fn(|i| r[(i % 3, i / 3)] as f32))
}

/// Over the tracked frames whose record and truth both have an identity: the rotation error
/// once the estimate is turned by the rotation that aligns its identity's neutral shape with
/// the truth's (what is left when the identity's own turn, [`identity_tilt_deg`], is not
/// counted against the pose), and the tracked identity's turn about the model's x axis less
/// the truth's, degrees.
pub fn shape_aligned_errors(
    model: &FaceModel,
    records: &[FrameRecord],
    truth: &[FrameRecord],
) -> (Vec<f32>, Vec<f32>) {
    let (mut aligned, mut tilt) = (Vec::new(), Vec::new());
    let (mut est_shape, mut true_shape) = (Vec::new(), Vec::new());
    let mut last: Option<(Vec<f32>, Vec<f32>, glam::Mat3, f32)> = None;
    for r in records {
        let tracked = r.fit.as_ref().and_then(|f| f.state.as_deref()) == Some("tracking");
        let Some(t) = truth.iter().find(|t| t.frame == r.frame) else {
            continue;
        };
        let (Some(pe), Some(pt), Some(we), Some(wt)) = (&r.pose, &t.pose, &r.identity, &t.identity)
        else {
            continue;
        };
        if !tracked {
            continue;
        }
        let (q, dx) = match &last {
            Some((a, b, q, dx)) if a == we && b == wt => (*q, *dx),
            _ => {
                model.identity_shape(we, &mut est_shape);
                model.identity_shape(wt, &mut true_shape);
                let q = aligning_rotation(&est_shape, &true_shape);
                let dx = identity_tilt_deg(model, we).x - identity_tilt_deg(model, wt).x;
                last = Some((we.clone(), wt.clone(), q, dx));
                (q, dx)
            }
        };
        aligned.push(rotation_angle_deg(
            pe.rotation() * q.transpose(),
            pt.rotation(),
        ));
        tilt.push(dx);
    }
    (aligned, tilt)
}

/// What `eval records` adds when the truth has identities: the truth's own identity turn, the
/// tracked one's against it, and the rotation error with the tracked shape aligned to the true
/// one ([`shape_aligned_errors`]). `None` without identities.
pub fn identity_report(
    model: &FaceModel,
    records: &[FrameRecord],
    truth: &[FrameRecord],
) -> Option<String> {
    let (aligned, tilt) = shape_aligned_errors(model, records, truth);
    let first = truth.iter().find_map(|t| t.identity.as_ref())?;
    if aligned.is_empty() {
        return None;
    }
    let own = identity_tilt_deg(model, first);
    Some(format!(
        "identity: the truth's turns the face by ({:.2}, {:.2}, {:.2}) deg about the model's axes; the tracked identity's turn about x less the truth's: median {:.2} deg; rotation error with the tracked shape aligned to the true one: median {:.2} deg",
        own.x,
        own.y,
        own.z,
        median_of(&tilt),
        median_of(&aligned)
    ))
}

/// The `q` quantile (nearest rank) of a sample (NaN for none).
pub fn quantile(v: &[f32], q: f32) -> f32 {
    let mut v = v.to_vec();
    v.sort_by(f32::total_cmp);
    if v.is_empty() {
        return f32::NAN;
    }
    let k = ((q * v.len() as f32).ceil() as usize).clamp(1, v.len()) - 1;
    v[k]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::output::record::FitFields;

    fn posed(identity: Vec<f32>, rotation: glam::Mat3, state: Option<&str>) -> FrameRecord {
        FrameRecord {
            pose: Some(PoseRecord::from_pose(&crate::model::Pose {
                rotation,
                t_cm: glam::Vec3::new(0.0, 0.0, 50.0),
            })),
            identity: Some(identity),
            fit: state.map(|s| FitFields {
                state: Some(s.into()),
                ..FitFields::default()
            }),
            ..FrameRecord::default()
        }
    }

    #[test]
    fn an_identity_that_turns_the_face_is_not_counted_against_the_pose() {
        let m = crate::model::embedded().unwrap();
        let n = m.identity.len();
        assert!(identity_tilt_deg(&m, &vec![0.0; n]).length() < 1e-4);
        // ICT's identity mode 1 turns the face nose-up as well as shaping it.
        let mut w = vec![0.0; n];
        w[1] = 1.0;
        let tilt = identity_tilt_deg(&m, &w);
        assert!((-1.5..-1.0).contains(&tilt.x), "{tilt}");
        assert!(tilt.y.abs() < 0.1 && tilt.z.abs() < 0.1, "{tilt}");
        // A fit with that identity that explains the same image has the pose turned back by
        // the identity's turn: wrong by about 1.3 deg as reported, right once the shapes are
        // aligned.
        let truth_rotation = crate::model::FRONTAL * glam::Mat3::from_rotation_y(0.3);
        let back = glam::Mat3::from_quat(glam::Quat::from_scaled_axis(
            tilt * (std::f32::consts::PI / 180.0),
        ));
        let truth = vec![posed(vec![0.0; n], truth_rotation, None)];
        let turned = vec![posed(
            w.clone(),
            truth_rotation * back.transpose(),
            Some("tracking"),
        )];
        let plain = score_track(&turned, &truth).rotation_err_deg[0];
        let (aligned, dx) = shape_aligned_errors(&m, &turned, &truth);
        assert!(
            (plain - tilt.length()).abs() < 0.05,
            "{plain} against {tilt}"
        );
        assert!(aligned[0] < 0.3, "aligned {}", aligned[0]);
        assert!((dx[0] - tilt.x).abs() < 1e-4);
        // The true identity: nothing to align, the same error.
        let same = vec![posed(vec![0.0; n], truth_rotation * back, Some("tracking"))];
        let (aligned, dx) = shape_aligned_errors(&m, &same, &truth);
        assert!((aligned[0] - score_track(&same, &truth).rotation_err_deg[0]).abs() < 1e-3);
        assert_eq!(dx[0], 0.0);
        let report = identity_report(&m, &same, &truth).unwrap();
        assert!(
            report.contains("aligned to the true one: median"),
            "{report}"
        );
        // Frames not tracked are left out.
        let lost = vec![posed(w, truth_rotation, Some("acquiring"))];
        assert!(shape_aligned_errors(&m, &lost, &truth).0.is_empty());
        assert!(identity_report(&m, &lost, &truth).is_none());
    }

    fn ours(frame: u64, points: &[[f32; 2]], state: &str) -> FrameRecord {
        FrameRecord {
            frame,
            landmarks68_px: Some(points.to_vec()),
            fit: Some(FitFields {
                state: Some(state.into()),
                ..FitFields::default()
            }),
            ..FrameRecord::default()
        }
    }

    #[test]
    fn a_peer_offset_by_a_fixed_shift_per_point_differs_by_that_and_moves_by_nothing() {
        // The peer's points: a grid 100 px across its 36-45; ours the same, each point shifted
        // by its own fixed offset, and the whole face moving from frame to frame.
        let mut peer = Vec::new();
        let mut records = Vec::new();
        for f in 0..5u64 {
            let at = |k: usize| [k as f32 * 3.0 + f as f32 * 7.0, (k % 7) as f32 * 11.0];
            let mut theirs: Vec<[f32; 2]> = (0..68).map(at).collect();
            theirs[36] = [f as f32 * 7.0, 0.0];
            theirs[45] = [100.0 + f as f32 * 7.0, 0.0];
            let mine: Vec<[f32; 2]> = theirs
                .iter()
                .enumerate()
                .map(|(k, p)| [p[0] + if k % 2 == 0 { 3.0 } else { -4.0 }, p[1]])
                .collect();
            peer.push(PeerFrame {
                frame: f,
                found: f != 4,
                landmarks68_px: Some(theirs),
            });
            records.push(ours(f, &mine, if f == 3 { "lost" } else { "tracking" }));
        }
        let s = score_against_peer(&records, &peer);
        assert_eq!((s.both, s.only_ours, s.only_peer), (3, 1, 1));
        // Points 17-67: 25 even ones 3 px off, 26 odd ones 4 px, over 100 px.
        let want = (25.0 * 3.0 + 26.0 * 4.0) / 51.0 / 100.0;
        for v in &s.nme {
            assert!((v - want).abs() < 1e-5, "{v} against {want}");
        }
        for (g, all, moving) in &s.groups {
            assert!(*all > 0.029 && *moving < 1e-5, "{g}: {all} {moving}");
        }
    }

    #[test]
    fn rank_correlation_of_monotone_and_reversed_samples() {
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert!((rank_correlation(&a, &[10.0, 20.0, 25.0, 40.0, 90.0]) - 1.0).abs() < 1e-6);
        assert!((rank_correlation(&a, &[5.0, 4.0, 3.0, 2.0, 1.0]) + 1.0).abs() < 1e-6);
        assert!(rank_correlation(&a, &[1.0; 5]).is_nan());
        assert!(rank_correlation(&a[..2], &a[..2]).is_nan());
    }

    #[test]
    fn truth_in_the_independent_renders_schema_reads_its_pose() {
        let dir = std::env::temp_dir().join(format!("ft-eval-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("gt.jsonl");
        let cam = r#""camera": {"fx": 600, "fy": 600, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}"#;
        std::fs::write(
            &p,
            format!(
                "{{\"frame\": 0, \"t\": 0.0, {cam}, \"R\": [[1, 0, 0], [0, -1, 0], [0, 0, -1]], \"t_cm\": [0, 0, 50]}}\n"
            ),
        )
        .unwrap();
        let t = read_truth(&p).unwrap();
        let pose = t[0].pose.as_ref().unwrap();
        assert_eq!(
            pose.r,
            [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
        );
        assert_eq!(pose.t_cm, [0.0, 0.0, 50.0]);
        std::fs::write(&p, format!("{{\"frame\": 0, \"t\": 0.0, {cam}}}\n")).unwrap();
        let e = read_truth(&p).unwrap_err();
        assert!(e.contains("line 1: no pose"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// One frame of [`eval_drift`]: the rotation between the truth and the fit started there.
#[derive(Clone, Debug)]
pub struct DriftFrame {
    pub frame: u64,
    /// The true yaw, degrees.
    pub yaw: f32,
    /// Every parameter free, with the front-end's points (`None`: it found no face).
    pub all_with_points_deg: Option<f32>,
    /// Every parameter free, the photometric term alone.
    pub all_deg: f32,
    /// Pose and light alone free, the photometric term alone.
    pub pose_light_deg: f32,
}

/// Steps of [`eval_drift`]'s fits (at full resolution).
pub const DRIFT_STEPS: usize = 30;

/// The state of a ground-truth record: its identity, expressions, pose and light, and its
/// texture and gaze where it has them (our own renders' truth; the independent renders' has
/// neither: the mean texture and a gaze of 0, since they do not turn the eyes). `None`
/// without a pose.
pub fn truth_params(model: &FaceModel, t: &FrameRecord) -> Option<FaceParams> {
    let pose = t.pose.as_ref()?;
    let mut p = model.neutral_params(pose.t_cm[2]);
    p.pose.rotation = pose.rotation();
    p.pose.t_cm = glam::Vec3::from_array(pose.t_cm);
    if let Some(id) = &t.identity {
        for (a, b) in p.identity.iter_mut().zip(id) {
            *a = *b;
        }
    }
    if let Some(ex) = &t.expression {
        for (k, name) in model.expression_names.iter().enumerate() {
            p.expression[k] = ex.get(name).copied().unwrap_or(0.0);
        }
    }
    if let Some(tex) = &t.texture {
        for (a, b) in p.texture.iter_mut().zip(tex) {
            *a = *b;
        }
    }
    if let Some(g) = &t.gaze_deg {
        p.gaze_deg = [g.left, g.right];
    }
    if let Some(l) = &t.light {
        p.light.direction_cam = glam::Vec3::from_array(l.direction_cam).normalize_or_zero();
        p.light.ambient = l.ambient;
        p.light.diffuse = l.diffuse;
        p.light.specular = l.specular;
        p.light.shininess = l.shininess;
    }
    Some(p)
}

/// Fits started at the truth of every `step`-th frame of `clip` (the independent renders'
/// `truth`, in our conventions), [`DRIFT_STEPS`] steps at full resolution: with every
/// parameter free and the front-end's points, with every parameter free and the photometric
/// term alone, and with pose and light alone. How far each ends from the true rotation says
/// how far the energy's minimum lies from the truth (the fit never raises the energy).
pub fn eval_drift(
    model: &FaceModel,
    clip: &str,
    truth: &[FrameRecord],
    step: usize,
    fit_cfg: ImageFitConfig,
    db: Database,
    progress: &dyn crate::progress::Progress,
) -> Result<Vec<DriftFrame>, Box<dyn std::error::Error>> {
    let mut src = crate::capture::open(clip)?;
    progress.set_total(src.info().frames.unwrap_or(truth.len()) as u64);
    let (w, h) = (src.info().width, src.info().height);
    let fx = truth.first().map(|t| t.camera.fx).unwrap_or(w as f32);
    let cam = Camera::new(w, h, Some(fx));
    let all = ParamSet {
        identity: fit_cfg.identity,
        expression: true,
        gaze: true,
        pose: true,
        light: true,
        colour: true,
        texture: fit_cfg.texture,
    };
    let phase = |set: ParamSet| {
        [Phase {
            level: 0,
            set,
            iterations: DRIFT_STEPS,
        }]
    };
    let mut fitter = PhotoFitter::new(model, &cam, fit_cfg, db)?;
    let mut frame = crate::capture::Frame::empty();
    let mut out = Vec::new();
    while src.read(&mut frame)? {
        progress.advance(1);
        let k = frame.seq as usize;
        let Some(t) = truth.get(k).filter(|_| k.is_multiple_of(step.max(1))) else {
            continue;
        };
        let Some(start) = truth_params(model, t) else {
            continue;
        };
        let faces = fitter.faces(&frame.rgb)?;
        let targets: Vec<_> = faces
            .first()
            .map(|l| crate::pipeline::photo::landmark_targets(l).collect())
            .unwrap_or_default();
        let f = fitter.image_fitter_mut();
        let drift = |r: Option<crate::fit::solve::FitResult>| {
            r.map(|r| rotation_angle_deg(r.params.pose.rotation, start.pose.rotation))
        };
        let with_points = if targets.is_empty() {
            None
        } else {
            drift(f.fit_from_points(model, &frame.rgb, &start, &phase(all.clone()), &targets)?)
        };
        let alone =
            drift(f.fit_from_points(model, &frame.rgb, &start, &phase(all.clone()), &[])?);
        let pose_light = drift(f.fit_from_points(
            model,
            &frame.rgb,
            &start,
            &phase(ParamSet::pose_light()),
            &[],
        )?);
        out.push(DriftFrame {
            frame: frame.seq,
            yaw: start.pose.euler().yaw,
            all_with_points_deg: with_points,
            all_deg: alone.unwrap_or(f32::NAN),
            pose_light_deg: pose_light.unwrap_or(f32::NAN),
        });
    }
    Ok(out)
}

/// The groups of points 17-67 that [`eval_frontend`] reports on, with their 68-point ranges.
pub const POINT_GROUPS: [(&str, std::ops::RangeInclusive<usize>); 5] = [
    ("brows", 17..=26),
    ("nose", 27..=35),
    ("eyes", 36..=47),
    ("outer lips", 48..=59),
    ("inner lips", 60..=67),
];

/// One group of [`FrontendOffsets`]: its points' offsets from where the fit expects them, in
/// the face's own axes (across: from the subject's right outer eye corner toward the left one;
/// down: across turned a quarter toward the image's down), as percentages of the distance
/// between the outer eye corners (points 36 and 45).
#[derive(Clone, Debug)]
pub struct GroupOffset {
    pub name: &'static str,
    /// Mean offset `[across, down]`, %.
    pub mean_pct: [f32; 2],
    /// Root mean square distance, %.
    pub rms_pct: f32,
}

/// How the front-end's points on a clip sit against the surface points the feature term pins
/// them to ([`crate::pipeline::frontend_points::FRONTEND_POINTS`]), projected at the true
/// state: what the feature term pulls toward where the truth is, frame after frame. A mean
/// offset is a bias of the front-end on that material (the fit follows it), the rest is noise.
#[derive(Clone, Debug)]
pub struct FrontendOffsets {
    /// Frames of the clip read.
    pub clip_frames: usize,
    /// Frames scored: the landmark stage's finder found the face and the truth has the frame.
    pub frames: usize,
    /// Root mean square distance over every point of every scored frame, %.
    pub rms_pct: f32,
    /// Per group of [`POINT_GROUPS`].
    pub groups: Vec<GroupOffset>,
}

/// Runs the landmark stage's finder ([`crate::pipeline::landmarks::LandmarkFinder`], the
/// region carried from frame to frame as in tracking) over every frame of `clip` and scores
/// its points against the feature term's surface points at `truth`'s state (matched by frame
/// number). `truth_name` names the ground truth in errors.
pub fn eval_frontend(
    model: &FaceModel,
    clip: &str,
    truth: &[FrameRecord],
    truth_name: &str,
    progress: &dyn crate::progress::Progress,
) -> Result<FrontendOffsets, Box<dyn std::error::Error>> {
    use crate::pipeline::frontend_points::FRONTEND_POINTS;
    use crate::pipeline::landmarks::{FIRST_POINT, LandmarkFinder};
    let by_frame: BTreeMap<u64, &FrameRecord> = truth.iter().map(|t| (t.frame, t)).collect();
    let mut src = crate::capture::open(clip)?;
    progress.set_total(src.info().frames.unwrap_or(truth.len()) as u64);
    let (w, h) = (src.info().width, src.info().height);
    let mut finder = LandmarkFinder::new()?;
    let mut frame = crate::capture::Frame::empty();
    let mut shape = Vec::new();
    // Per group: sums of the offsets across and down, of the squared distances, and the count.
    let mut sums = vec![([0f64; 2], 0f64, 0usize); POINT_GROUPS.len()];
    let (mut clip_frames, mut with_truth, mut frames) = (0, 0, 0);
    while src.read(&mut frame)? {
        progress.advance(1);
        clip_frames += 1;
        // Every frame, as in tracking: the finder carries its region from frame to frame.
        let found = finder.find(&frame)?;
        let Some(t) = by_frame.get(&frame.seq) else {
            continue;
        };
        with_truth += 1;
        let c = t.camera;
        if (c.width, c.height) != (w, h) {
            return Err(format!(
                "{truth_name}: frame {}: a {}x{} camera, expected the clip's {w}x{h}",
                frame.seq, c.width, c.height
            )
            .into());
        }
        let (Some(l), Some(p)) = (found, truth_params(model, t)) else {
            continue;
        };
        let cam = Camera::from(c);
        model.shape_of(&p, &mut shape);
        let project = |sp: &crate::model::SurfacePoint| {
            cam.project(p.pose.apply(model.surface_point(sp, &shape)))
        };
        let (right, left) = (project(&model.landmarks[36]), project(&model.landmarks[45]));
        let eye_px = right.distance(left);
        if eye_px < 1.0 {
            continue;
        }
        let across = (left - right) / eye_px;
        let down = Vec2::new(-across.y, across.x);
        for (k, sp) in FRONTEND_POINTS.iter().enumerate() {
            let d = (Vec2::from(l.points[k]) - project(sp)) * (100.0 / eye_px);
            let Some(g) = POINT_GROUPS
                .iter()
                .position(|(_, r)| r.contains(&(FIRST_POINT + k)))
            else {
                continue;
            };
            let s = &mut sums[g];
            s.0[0] += d.dot(across) as f64;
            s.0[1] += d.dot(down) as f64;
            s.1 += d.length_squared() as f64;
            s.2 += 1;
        }
        frames += 1;
    }
    if frames == 0 {
        return Err(format!(
            "{clip}: no frame scored (the front-end found no face on the {with_truth} of its {clip_frames} frames that {truth_name} has)"
        )
        .into());
    }
    let total: (f64, usize) = sums.iter().fold((0.0, 0), |a, s| (a.0 + s.1, a.1 + s.2));
    Ok(FrontendOffsets {
        clip_frames,
        frames,
        rms_pct: (total.0 / total.1.max(1) as f64).sqrt() as f32,
        groups: POINT_GROUPS
            .iter()
            .zip(&sums)
            .map(|((name, _), (m, sq, n))| {
                let n = (*n).max(1) as f64;
                GroupOffset {
                    name,
                    mean_pct: [(m[0] / n) as f32, (m[1] / n) as f32],
                    rms_pct: (sq / n).sqrt() as f32,
                }
            })
            .collect(),
    })
}

//! The tracking pipeline's other stages, one benchmark each, on the shipped 640x480 pose clip
//! (frame 30): capture (read and decode one MJPEG frame), lookup (the AAAAM nearest a state, and
//! the detector the lookup stage runs when not tracking), output (one record, landmark
//! visibility included). The refinement stage is `benches/fit.rs`.
use criterion::{Criterion, criterion_group, criterion_main};
use facetrack::aaaam::Database;
use facetrack::capture::avi::{AviReader, decode_jpeg_rgb8};
use facetrack::fit::detect::Detector;
use facetrack::model::{self, Pose};
use facetrack::output::record::FrameRecord;
use facetrack::output::track::RecordMaker;
use facetrack::render::Camera;
use glam::Vec3;
use std::path::Path;

fn bench(c: &mut Criterion) {
    let clip = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/recordings/synth_pose_s7001.mjpeg.avi"
    ));
    let mut avi = AviReader::open(clip).expect("clip");
    let (mut jpeg, mut rgb) = (Vec::new(), Vec::new());
    c.bench_function("capture/read_and_decode_mjpeg_640x480", |b| {
        b.iter(|| {
            avi.read_frame(30, &mut jpeg).expect("read");
            decode_jpeg_rgb8(&jpeg, &mut rgb).expect("decode")
        })
    });

    let m = model::embedded().expect("model");
    let db = Database::embedded(&m).expect("db");
    let gt: FrameRecord = serde_json::from_str(
        std::fs::read_to_string(clip.with_extension("").with_extension("gt.jsonl"))
            .expect("gt")
            .lines()
            .nth(30)
            .expect("frame 30"),
    )
    .expect("record");
    let pose = gt.pose.expect("pose");
    let truth = Pose {
        rotation: pose.rotation(),
        t_cm: Vec3::from(pose.t_cm),
    };
    c.bench_function("lookup/nearest_aaaam", |b| {
        b.iter(|| db.nearest_index(truth.rotation))
    });
    let mut det = Detector::new(Default::default()).expect("detector");
    c.bench_function("lookup/detect_640x480", |b| {
        b.iter(|| det.best(&rgb, 640, 480).expect("detect"))
    });

    let cam = Camera::new(640, 480, None);
    let mut p = m.neutral_params(50.0);
    p.identity = gt.identity.clone().expect("identity");
    p.texture = gt.texture.clone().expect("texture");
    p.pose = truth;
    let mut maker = RecordMaker::new(&m);
    let mut rec = FrameRecord::default();
    c.bench_function("output/record_with_landmarks", |b| {
        b.iter(|| {
            maker
                .record_into(&m, &cam, 30, 1.0, Some(&p), &mut rec)
                .expect("record")
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);

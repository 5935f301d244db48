//! The landmark stage's front-end ([`facetrack::frontend`]), one benchmark each, on frame 30 of
//! the shipped 640x480 pose clip: the short-range face detector over the whole frame
//! (letterbox, network, decoding), and the face-mesh model in the detection's region (crop,
//! network, points back to the frame): what the landmark stage spends per frame while the face
//! is held.
use criterion::{Criterion, criterion_group, criterion_main};
use facetrack::capture::Frame;
use facetrack::capture::avi::{AviReader, decode_jpeg_rgb8};
use facetrack::frontend::{Frontend, Roi};
use std::path::Path;

fn bench(c: &mut Criterion) {
    let clip = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/recordings/synth_pose_s7001.mjpeg.avi"
    ));
    let mut avi = AviReader::open(clip).expect("clip");
    let mut jpeg = Vec::new();
    let mut frame = Frame::empty();
    avi.read_frame(30, &mut jpeg).expect("read");
    decode_jpeg_rgb8(&jpeg, &mut frame.rgb).expect("decode");
    (frame.width, frame.height) = (640, 480);

    let mut fe = Frontend::new().expect("front-end");
    let mut found = Vec::new();
    c.bench_function("frontend/detect_short_range_640x480", |b| {
        b.iter(|| fe.detect(&frame, &mut found).expect("detect"))
    });
    let d = *found.first().expect("a face in frame 30");
    let roi = Roi::from_detection(&d, fe.config().crop_scale);
    c.bench_function("frontend/face_mesh_192x192", |b| {
        b.iter(|| fe.landmarks(&frame, &roi).expect("landmarks"))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench
}
criterion_main!(benches);

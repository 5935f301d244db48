//! The OpenSeeFace packet: parsed back field by field with a parser of this file's own (the
//! layout as OpenSeeFace's `facetracker.py` writes it and its Unity receiver reads it), against
//! the ground truth of the shipped pose clip and faces made for the purpose.
mod common;
use facetrack::model::{self, FRONTAL, FaceModel, FaceParams, Pose};
use facetrack::output::osf::{
    OSF_PACKET_BYTES, OsfEncoder, OsfError, osf_euler_deg, osf_quaternion, osf_rotation,
};
use facetrack::output::record::{FitFields, FrameRecord};
use facetrack::output::track::RecordMaker;
use facetrack::render::Camera;
use glam::Vec3;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::OnceLock;

// ---- allocation counting (per thread: the harness runs tests on several) ----

struct Counting;
thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}
// SAFETY: forwards every call to the system allocator; counting touches a const-initialised
// thread-local cell only.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}
#[global_allocator]
static COUNTING: Counting = Counting;

// ---- a parser of the packet, written from OpenSeeFace's layout ----

#[derive(Debug, Clone)]
struct Osf {
    time: f64,
    id: i32,
    width: f32,
    height: f32,
    right_open: f32,
    left_open: f32,
    success: u8,
    error: f32,
    quat: [f32; 4],
    euler: [f32; 3],
    translation: [f32; 3],
    confidence: Vec<f32>,
    /// As sent: the first value of each pair, then the second.
    points: Vec<[f32; 2]>,
    points3d: Vec<[f32; 3]>,
    features: Vec<f32>,
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let v: [u8; N] = self.b[self.at..self.at + N].try_into().unwrap();
        self.at += N;
        v
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    fn f32s<const N: usize>(&mut self) -> [f32; N] {
        std::array::from_fn(|_| self.f32())
    }
}

/// Parses one face's block, which must be exactly that long.
fn parse(b: &[u8]) -> Osf {
    let mut r = Reader { b, at: 0 };
    let p = Osf {
        time: f64::from_le_bytes(r.take()),
        id: i32::from_le_bytes(r.take()),
        width: r.f32(),
        height: r.f32(),
        right_open: r.f32(),
        left_open: r.f32(),
        success: r.take::<1>()[0],
        error: r.f32(),
        quat: r.f32s(),
        euler: r.f32s(),
        translation: r.f32s(),
        confidence: (0..68).map(|_| r.f32()).collect(),
        points: (0..68).map(|_| r.f32s()).collect(),
        points3d: (0..70).map(|_| r.f32s()).collect(),
        features: (0..14).map(|_| r.f32()).collect(),
    };
    assert_eq!(r.at, b.len(), "the block is not exactly one face");
    p
}

// ---- data ----

fn model() -> &'static FaceModel {
    static M: OnceLock<FaceModel> = OnceLock::new();
    M.get_or_init(|| model::embedded().unwrap())
}

fn clip() -> &'static [FrameRecord] {
    static C: OnceLock<Vec<FrameRecord>> = OnceLock::new();
    C.get_or_init(|| {
        let text = std::fs::read_to_string(common::recording("synth_pose_s7001.gt.jsonl")).unwrap();
        text.lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    })
}

fn encoder() -> OsfEncoder {
    let mut e = OsfEncoder::new(model()).unwrap();
    e.set_time_origin(1.7e9);
    e
}

fn encode(enc: &mut OsfEncoder, rec: &FrameRecord) -> Osf {
    let mut buf = [0u8; OSF_PACKET_BYTES];
    assert!(
        enc.encode(rec, 3, &mut buf).unwrap(),
        "no packet for a face"
    );
    parse(&buf)
}

/// The record of a face made from the clip's first person: frontal at 60 cm unless changed by
/// `edit`, rest expression, eyes straight ahead.
fn made(edit: impl FnOnce(&mut FaceParams)) -> FrameRecord {
    let m = model();
    let mut p = clip()[0].params(m).unwrap();
    p.expression.fill(0.0);
    p.gaze_deg = [[0.0; 2]; 2];
    p.pose = Pose {
        rotation: FRONTAL,
        t_cm: Vec3::new(0.0, 0.0, 60.0),
    };
    edit(&mut p);
    let cam = Camera::new(640, 480, None);
    let mut rec = FrameRecord::default();
    RecordMaker::new(m)
        .record_into(m, &cam, 0, 0.5, Some(&p), &mut rec)
        .unwrap();
    rec
}

fn with_expression(pairs: &[(&str, f32)]) -> FrameRecord {
    made(|p| {
        for (n, w) in pairs {
            p.expression[model().expression_index(n).unwrap()] = *w;
        }
    })
}

/// OpenSeeFace's 66 landmarks as iBUG landmarks, written here from its landmark picture
/// (`Images/Points.png`): the same to 47, then the mouth in its own order.
fn ibug_of(osf: usize) -> usize {
    match osf {
        0..=47 => osf,
        48..=52 => osf + 1, // upper outer lip, no corners: iBUG 49-53
        53..=57 => osf + 2, // lower outer lip, no corners: iBUG 55-59
        58 => 48,           // the subject's right mouth corner
        59..=61 => osf + 2, // inner upper lip: iBUG 61-63
        62 => 54,           // the left mouth corner
        63..=65 => osf + 2, // inner lower lip: iBUG 65-67
        _ => unreachable!(),
    }
}

type M3 = [[f64; 3]; 3];

fn mul(a: &M3, b: &M3) -> M3 {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

fn transpose(a: &M3) -> M3 {
    std::array::from_fn(|i| std::array::from_fn(|j| a[j][i]))
}

fn max_diff(a: &M3, b: &M3) -> f64 {
    (0..9)
        .map(|k| (a[k / 3][k % 3] - b[k / 3][k % 3]).abs())
        .fold(0.0, f64::max)
}

/// Our `cam_from_model` from OpenSeeFace's rotation: swap back the camera's x and y and the
/// model's x sign.
fn ours_from_osf(m: &M3) -> M3 {
    let p = [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
    let s = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    mul(&mul(&p, m), &s)
}

fn rows64(r: &[[f32; 3]; 3]) -> M3 {
    r.map(|row| row.map(f64::from))
}

/// The rotation of a unit quaternion `[x, y, z, w]`.
fn quat_matrix(q: [f32; 4]) -> M3 {
    let [x, y, z, w] = q.map(f64::from);
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
        ],
        [
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// `Rz(z) Ry(y) Rx(x)`, degrees.
fn euler_matrix(e: [f32; 3]) -> M3 {
    let [x, y, z] = e.map(|v| f64::from(v).to_radians());
    let rx = [
        [1.0, 0.0, 0.0],
        [0.0, x.cos(), -x.sin()],
        [0.0, x.sin(), x.cos()],
    ];
    let ry = [
        [y.cos(), 0.0, y.sin()],
        [0.0, 1.0, 0.0],
        [-y.sin(), 0.0, y.cos()],
    ];
    let rz = [
        [z.cos(), -z.sin(), 0.0],
        [z.sin(), z.cos(), 0.0],
        [0.0, 0.0, 1.0],
    ];
    mul(&mul(&rz, &ry), &rx)
}

/// `a - b` in degrees, wrapped into [-180, 180).
fn angle_diff(a: f32, b: f32) -> f32 {
    (a - b + 180.0).rem_euclid(360.0) - 180.0
}

fn feature(p: &Osf, name: &str) -> f32 {
    let i = facetrack::output::osf::OSF_FEATURE_NAMES
        .iter()
        .position(|n| *n == name)
        .unwrap();
    p.features[i]
}

// ---- tests ----

#[test]
fn a_face_is_1785_bytes_of_time_id_size_and_the_rest() {
    // 8 + 4 + 2*4 + 2*4 + 1 + 4 + 16 + 12 + 12 + 68*4 + 68*2*4 + 70*3*4 + 14*4.
    let sum = 8 + 4 + 8 + 8 + 1 + 4 + 16 + 12 + 12 + 272 + 544 + 840 + 56;
    assert_eq!(sum, 1785);
    assert_eq!(OSF_PACKET_BYTES, sum);
    let mut enc = encoder();
    let rec = &clip()[5];
    let p = encode(&mut enc, rec);
    assert_eq!(
        p.time,
        1.7e9 + rec.t,
        "time: the origin plus the stream time"
    );
    assert_eq!(p.id, 3);
    assert_eq!((p.width, p.height), (640.0, 480.0));
    assert_eq!(
        (p.width as u32, p.height as u32),
        (rec.camera.width, rec.camera.height)
    );
    assert_eq!(p.success, 1);
    assert_eq!(p.error, 0.0, "ground truth: no fit error");
    // Ground truth: visible landmarks are certain, hidden ones less so.
    let vis = rec.landmarks68_visible.as_ref().unwrap();
    for k in 0..66 {
        let want = if vis[ibug_of(k)] { 1.0 } else { 0.25 };
        assert_eq!(p.confidence[k], want, "confidence of point {k}");
    }
    assert!(p.confidence[66..].iter().all(|c| (0.0..=1.0).contains(c)));
    // Two faces go out as two blocks, one after the other.
    let mut two = vec![0u8; 2 * OSF_PACKET_BYTES];
    for (id, block) in two.chunks_exact_mut(OSF_PACKET_BYTES).enumerate() {
        let block: &mut [u8; OSF_PACKET_BYTES] = block.try_into().unwrap();
        assert!(enc.encode(rec, id as i32, block).unwrap());
    }
    let ids: Vec<i32> = two
        .chunks_exact(OSF_PACKET_BYTES)
        .map(|b| parse(b).id)
        .collect();
    assert_eq!(ids, [0, 1]);
}

#[test]
fn a_tracked_face_carries_its_confidence_and_a_lost_one_no_pose() {
    let mut enc = encoder();
    let mut rec = clip()[10].clone();
    let mut fit = FitFields {
        confidence: 0.8,
        ..FitFields::default()
    };
    fit.set_state(Some("tracking"));
    rec.fit = Some(fit);
    let p = encode(&mut enc, &rec);
    assert_eq!(p.success, 1);
    assert!((p.error - 20.0).abs() < 1e-4, "error {}", p.error);
    let vis = rec.landmarks68_visible.as_ref().unwrap();
    assert!((0..66).all(|k| p.confidence[k] == if vis[ibug_of(k)] { 0.8 } else { 0.2 }));

    rec.fit.as_mut().unwrap().set_state(Some("lost"));
    let p = encode(&mut enc, &rec);
    assert_eq!(p.success, 0);
    assert_eq!(p.error, 99999.0);
    assert_eq!(p.quat, [0.0; 4]);
    assert_eq!(p.euler, [0.0; 3]);
    assert_eq!(p.translation, [0.0; 3]);
    assert!(p.points3d.iter().all(|v| *v == [0.0; 3]));
    assert_eq!((p.right_open, p.left_open), (1.0, 1.0));
    // The 2D points still are the record's.
    let lm = rec.landmarks68_px.as_ref().unwrap();
    assert_eq!(p.points[0], lm[0]);
}

#[test]
fn no_face_sends_nothing() {
    let mut enc = encoder();
    let cam = Camera::new(640, 480, None);
    let mut buf = [0xabu8; OSF_PACKET_BYTES];
    let rec = FrameRecord::without_face(4, 0.2, &cam);
    assert!(!enc.encode(&rec, 0, &mut buf).unwrap());
    assert!(buf.iter().all(|&b| b == 0xab), "the buffer was written");
}

#[test]
fn points_are_the_records_landmarks_as_x_then_y_in_osf_order() {
    let mut enc = encoder();
    for rec in clip() {
        let p = encode(&mut enc, rec);
        let lm = rec.landmarks68_px.as_ref().unwrap();
        for k in 0..66 {
            assert_eq!(p.points[k], lm[ibug_of(k)], "frame {} point {k}", rec.frame);
        }
        // The first value is the image x: the jaw runs from the image's left (the subject's
        // right, point 0) to its right; the second the image y: the chin is below the brows.
        assert!(p.points[0][0] < p.points[16][0]);
        assert!(p.points[8][1] > p.points[19][1]);
        // OpenSeeFace's mouth corners.
        assert_eq!(p.points[58], lm[48]);
        assert_eq!(p.points[62], lm[54]);
        // The pupils (66 right, 67 left) lie between their eye's corners.
        let blink = rec.expression.as_ref().unwrap()["eyeBlink_R"];
        if blink < 0.1 {
            for (k, a, b) in [(66, 36, 39), (67, 42, 45)] {
                let (lo, hi) = (lm[a][0].min(lm[b][0]), lm[a][0].max(lm[b][0]));
                assert!(
                    (lo..=hi).contains(&p.points[k][0]),
                    "frame {} pupil {k} at x {} outside {lo}..{hi}",
                    rec.frame,
                    p.points[k][0]
                );
                let cy = 0.5 * (lm[a][1] + lm[b][1]);
                assert!((p.points[k][1] - cy).abs() < 0.5 * (hi - lo));
            }
        }
    }
}

#[test]
fn euler_and_quaternion_are_the_ground_truth_pose_in_osf_axes() {
    let mut enc = encoder();
    let mut last_y = f32::NEG_INFINITY;
    for rec in clip() {
        let pose = rec.pose.as_ref().unwrap();
        let e = pose.euler_deg;
        let p = encode(&mut enc, rec);
        // x: 180 + pitch (nose down raises it), y: yaw (toward the subject's left raises it),
        // z: roll - 90 (the top of the head toward the image's left raises it).
        assert!(
            angle_diff(p.euler[0], 180.0 + e.pitch).abs() < 0.01,
            "{:?} {e:?}",
            p.euler
        );
        assert!((p.euler[1] - e.yaw).abs() < 0.01, "{:?} {e:?}", p.euler);
        assert!(
            (p.euler[2] - (e.roll - 90.0)).abs() < 0.01,
            "{:?} {e:?}",
            p.euler
        );
        // The yaw grows over the clip (the subject turns to their left): so does Euler y.
        assert!(p.euler[1] > last_y);
        last_y = p.euler[1];
        // Both give back our rotation: Rz Ry Rx is OpenSeeFace's rotation, the quaternion its
        // transpose.
        let truth = rows64(&pose.r);
        assert!(max_diff(&ours_from_osf(&euler_matrix(p.euler)), &truth) < 1e-4);
        let from_q = ours_from_osf(&transpose(&quat_matrix(p.quat)));
        assert!(max_diff(&from_q, &truth) < 1e-4, "frame {}", rec.frame);
    }
}

#[test]
fn turning_toward_the_subjects_left_has_the_stated_signs() {
    let mut enc = encoder();
    let turned = |yaw: f32| {
        made(|p| {
            p.pose = Pose::from_euler(
                model::Euler {
                    yaw,
                    ..Default::default()
                },
                Vec3::new(0.0, 0.0, 60.0),
            );
        })
    };
    let left = encode(&mut enc, &turned(20.0));
    let right = encode(&mut enc, &turned(-20.0));
    // Euler y is the yaw.
    assert!((left.euler[1] - 20.0).abs() < 1e-3 && (right.euler[1] + 20.0).abs() < 1e-3);
    // The quaternion: z - w = sqrt(2) sin(yaw / 2) for a pure yaw, x and y stay +-sqrt(1/2).
    let s = 2f32.sqrt() * 10f32.to_radians().sin();
    assert!(
        (left.quat[2] - left.quat[3] - s).abs() < 1e-4,
        "{:?}",
        left.quat
    );
    assert!(
        (right.quat[2] - right.quat[3] + s).abs() < 1e-4,
        "{:?}",
        right.quat
    );
    assert!(left.quat[2] > 0.0 && left.quat[3] < 0.0);
    // The nose tip moves to the image's right (the subject's left): in OpenSeeFace's camera
    // frame its second axis is the image's x.
    let nose = |p: &Osf| p.points[30][0];
    assert!(nose(&left) > nose(&right) + 20.0);
    assert!(left.translation[1] > right.translation[1]);
}

#[test]
fn a_frontal_face_gives_osf_frontal_values() {
    let mut enc = encoder();
    let p = encode(&mut enc, &made(|_| {}));
    assert!((p.euler[0] - 180.0).abs() < 1e-3, "{:?}", p.euler);
    assert!(p.euler[1].abs() < 1e-3, "{:?}", p.euler);
    assert!((p.euler[2] + 90.0).abs() < 1e-3, "{:?}", p.euler);
    let h = 0.5f32.sqrt();
    let want = [-h, h, 0.0, 0.0];
    assert!(
        p.quat.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-4),
        "{:?}",
        p.quat
    );
    // Ahead on the axis (the nose tip a little off it): about 60 cm less the nose's depth.
    assert!(
        p.translation[0].abs() < 0.1 && p.translation[1].abs() < 0.01,
        "{:?}",
        p.translation
    );
    let z_cm = p.translation[2] * enc.cm_per_unit();
    assert!((45.0..60.0).contains(&z_cm), "nose tip at {z_cm} cm");
}

#[test]
fn the_port_matches_opencv_and_osf_on_reference_rotations() {
    // Rows of our cam_from_model, then what OpenSeeFace sends for it: cv2.RQDecomp3x3 (OpenCV
    // 5.1) of P R S and its quaternion formula, run once in Python to make this table.
    // Rows of cam_from_model, Euler angles, quaternion.
    type Reference = ([[f32; 3]; 3], [f64; 3], [f64; 4]);
    let cases: [Reference; 8] = [
        (
            [
                [0.895196, -0.1927899, 0.4018161],
                [-0.36268, -0.8391141, 0.4054019],
                [0.2590122, -0.5086449, -0.8210926],
            ],
            [-148.2229, 15.01146, -67.94514],
            [0.770805, -0.562499, 0.047479, 0.295295],
        ),
        (
            [
                [0.7273603, -0.3490111, -0.5908792],
                [-0.4179852, -0.9081898, 0.0219037],
                [-0.5442751, 0.2310468, -0.8064627],
            ],
            [164.0133, -32.97514, -60.11572],
            [0.8021, -0.509771, 0.176468, -0.256179],
        ),
        (
            [
                [0.4663134, -0.7046175, -0.5348514],
                [-0.2053339, -0.674313, 0.7093236],
                [-0.860459, -0.220944, -0.4591231],
            ],
            [-154.30173, -59.36816, -66.23445],
            [0.76959, -0.370531, 0.509941, -0.101972],
        ),
        (
            [
                [0.9503765, 0.3103813, 0.0211635],
                [0.3037782, -0.9111795, -0.2783357],
                [-0.0671064, 0.2709527, -0.9602507],
            ],
            [164.24259, -3.84781, -107.72595],
            [-0.580106, 0.802248, 0.09103, 0.107648],
        ),
        (
            [
                [0.8710621, 0.0312951, -0.4901748],
                [-0.0055318, -0.9972798, -0.0735014],
                [-0.4911417, 0.0667359, -0.8685195],
            ],
            [175.6061, -29.41565, -89.63614],
            [-0.678741, 0.688165, -0.153829, 0.205126],
        ),
        (
            [
                [0.9119107, -0.2405329, 0.33251],
                [-0.3948638, -0.7350078, 0.5512224],
                [0.1118103, -0.6339618, -0.7652391],
            ],
            [-140.35998, 6.41968, -66.58705],
            [0.774699, -0.53147, 0.141801, 0.311886],
        ),
        (
            [
                [0.892007, 0.447586, -0.063169],
                [0.3745129, -0.6535498, 0.657733],
                [0.2531081, -0.61036, -0.7505977],
            ],
            [-140.88319, 14.66151, -112.7753],
            [-0.481793, 0.801981, -0.209958, -0.283935],
        ),
        // Turned away (yaw 150): another branch of the quaternion, Euler y folded into [-90, 90].
        (
            [
                [-0.75, 0.6179454, 0.2358888],
                [-0.4330127, -0.7282926, 0.5311213],
                [0.5, 0.2961981, 0.8137977],
            ],
            [20.0, 30.0, 60.0],
            [-0.017816, -0.304604, -0.436703, 0.846279],
        ),
    ];
    for (r, euler, quat) in cases {
        let m = osf_rotation(&r);
        let e = osf_euler_deg(&m);
        let q = osf_quaternion(&m);
        for k in 0..3 {
            assert!((e[k] - euler[k]).abs() < 2e-3, "euler {e:?} want {euler:?}");
        }
        for k in 0..4 {
            assert!(
                (q[k] - quat[k]).abs() < 2e-6,
                "quaternion {q:?} want {quat:?}"
            );
        }
    }
}

#[test]
fn the_pose_and_3d_points_reproject_onto_the_records_landmarks() {
    let mut enc = encoder();
    for rec in clip() {
        let p = encode(&mut enc, rec);
        let c = &rec.camera;
        let m = osf_rotation(&rec.pose.as_ref().unwrap().r);
        let lm = rec.landmarks68_px.as_ref().unwrap();
        for k in 0..66 {
            // The packet's frame back to OpenSeeFace's model frame (y up, z out of the face),
            // into its camera frame (image down, image right, forward), onto our image.
            let [x, y, z] = p.points3d[k].map(f64::from);
            let v = [x, -y, -z];
            let cam: [f64; 3] = std::array::from_fn(|i| {
                (0..3).map(|j| m[i][j] * v[j]).sum::<f64>() + f64::from(p.translation[i])
            });
            let col = f64::from(c.fx) * cam[1] / cam[2] + f64::from(c.cx);
            let row = f64::from(c.fy) * cam[0] / cam[2] + f64::from(c.cy);
            let want = lm[ibug_of(k)];
            assert!(
                (col - f64::from(want[0])).abs() < 0.05 && (row - f64::from(want[1])).abs() < 0.05,
                "frame {} point {k}: ({col}, {row}) for {want:?}",
                rec.frame
            );
        }
    }
}

#[test]
fn the_3d_points_are_head_fixed_with_osf_axes() {
    let mut enc = encoder();
    let a = &clip()[0];
    let mut b = a.clone();
    b.pose = clip()[80].pose; // another head pose, the same face
    let (pa, pb) = (encode(&mut enc, a), encode(&mut enc, &b));
    for k in 0..70 {
        for i in 0..3 {
            assert!(
                (pa.points3d[k][i] - pb.points3d[k][i]).abs() < 1e-5,
                "point {k}"
            );
        }
    }
    let p = &pa.points3d;
    assert_eq!(p[30], [0.0; 3], "the nose tip is the origin");
    // x toward the subject's right: their right eye's outer corner (36) and pupil (66).
    assert!(p[36][0] > 0.1 && p[45][0] < -0.1 && p[66][0] > 0.1 && p[67][0] < -0.1);
    // y down: the chin below the brows.
    assert!(p[8][1] > 0.3 && p[19][1] < -0.2);
    // z into the head: the jaw's ends and the eyeball centres behind the nose tip and pupils.
    assert!(p[0][2] > 0.3 && p[16][2] > 0.3);
    assert!(p[68][2] > p[66][2] && p[69][2] > p[67][2]);
    // The eyeball centres sit behind their eye's corners.
    assert!(p[68][0] < p[36][0] && p[68][0] > p[39][0]);
    // The gaze: looking toward the subject's left (+ yaw) moves the pupils toward -x, looking
    // down (+ pitch) toward +y, from where they are with the eyes at rest (the model's irises
    // sit a little outward of the eyeballs' centres then).
    let mut checked = 0;
    for rec in clip() {
        let [yaw, pitch] = rec.gaze_deg.unwrap().right;
        let mut rest = rec.clone();
        rest.gaze_deg.as_mut().unwrap().left = [0.0; 2];
        rest.gaze_deg.as_mut().unwrap().right = [0.0; 2];
        let (q, r) = (
            encode(&mut enc, rec).points3d,
            encode(&mut enc, &rest).points3d,
        );
        for (pupil, centre) in [(66, 68), (67, 69)] {
            let moved = |i: usize| (q[pupil][i] - q[centre][i]) - (r[pupil][i] - r[centre][i]);
            if yaw.abs() > 1.0 {
                assert_eq!(
                    moved(0) < 0.0,
                    yaw > 0.0,
                    "frame {} gaze yaw {yaw}",
                    rec.frame
                );
                checked += 1;
            }
            if pitch.abs() > 1.0 {
                assert_eq!(
                    moved(1) > 0.0,
                    pitch > 0.0,
                    "frame {} gaze pitch {pitch}",
                    rec.frame
                );
            }
        }
    }
    assert!(checked > 80);
}

#[test]
fn eye_openness_falls_as_the_lids_close() {
    let mut enc = encoder();
    let mut pairs = Vec::new();
    for rec in &clip()[30..44] {
        let blink = rec.expression.as_ref().unwrap()["eyeBlink_L"];
        let p = encode(&mut enc, rec);
        pairs.push((blink, p.right_open, p.left_open));
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Falling, give or take the lids' gaze shapes (eyeLookUp/Down), which move with the eyes.
    for w in pairs.windows(2) {
        assert!(
            w[1].1 <= w[0].1 + 0.03 && w[1].2 <= w[0].2 + 0.03,
            "{pairs:?}"
        );
    }
    let (open, shut) = (pairs[0], pairs[pairs.len() - 1]);
    assert!(open.0 == 0.0 && open.1 > 0.95 && open.2 > 0.95, "{open:?}");
    assert!(shut.0 == 1.0 && shut.1 < 0.1 && shut.2 < 0.1, "{shut:?}");
    // A wink of the subject's right eye: the first openness (and eye_r) only.
    let p = encode(&mut enc, &with_expression(&[("eyeBlink_R", 1.0)]));
    assert!(
        p.right_open < 0.1 && p.left_open > 0.95,
        "{} {}",
        p.right_open,
        p.left_open
    );
    assert!(feature(&p, "eye_r") < -0.9 && feature(&p, "eye_l").abs() < 0.05);
}

#[test]
fn features_rest_at_zero_and_move_the_osf_way() {
    let mut enc = encoder();
    let rest = encode(&mut enc, &made(|_| {}));
    assert!(
        rest.features.iter().all(|f| f.abs() < 0.02),
        "{:?}",
        rest.features
    );
    let with = |pairs: &[(&str, f32)]| encode(&mut encoder(), &with_expression(pairs));
    let p = with(&[("jawOpen", 1.0)]);
    assert!(feature(&p, "mouth_open") > 0.9, "{:?}", p.features);
    let p = with(&[("eyeWide_L", 1.0)]);
    assert!(feature(&p, "eye_l") > 0.3 && feature(&p, "eye_r").abs() < 0.05);
    // Raising the brows' inner ends makes them steeper (positive), their outer ends less so
    // (negative); the outer ends move the brows' height the most.
    let p = with(&[("browInnerUp_L", 1.0), ("browInnerUp_R", 1.0)]);
    assert!(feature(&p, "eyebrow_steepness_l") > 0.3, "{:?}", p.features);
    assert!(feature(&p, "eyebrow_steepness_r") > 0.3, "{:?}", p.features);
    assert!(feature(&p, "eyebrow_updown_l") >= 0.0 && feature(&p, "eyebrow_updown_r") >= 0.0);
    let p = with(&[("browOuterUp_L", 1.0)]);
    assert!(
        feature(&p, "eyebrow_steepness_l") < -0.3,
        "{:?}",
        p.features
    );
    assert!(feature(&p, "eyebrow_updown_l") > 0.9, "{:?}", p.features);
    // (browDown moves the brows' height by less than OpenSeeFace's 15 % threshold: no low side.)
    // A smile raises the corner above its rest: OpenSeeFace's up-down value falls.
    let p = with(&[("mouthSmile_L", 1.0)]);
    assert!(
        feature(&p, "mouth_corner_updown_l") < -0.3,
        "{:?}",
        p.features
    );
    assert!(
        feature(&p, "mouth_corner_updown_r").abs() < feature(&p, "mouth_corner_updown_l").abs()
    );
    let p = with(&[("mouthPucker", 1.0)]);
    assert!(feature(&p, "mouth_wide") < -0.3, "{:?}", p.features);
    let p = with(&[("mouthStretch_L", 1.0), ("mouthStretch_R", 1.0)]);
    assert!(feature(&p, "mouth_wide") > 0.3, "{:?}", p.features);
    // Over the clip every feature stays in [-1, 1].
    for rec in clip() {
        let p = encode(&mut enc, rec);
        assert!(p.features.iter().all(|f| (-1.0..=1.0).contains(f)));
    }
}

#[test]
fn bad_records_are_errors() {
    let mut enc = encoder();
    let mut buf = [0u8; OSF_PACKET_BYTES];
    let good = &clip()[0];
    let mut r = good.clone();
    r.landmarks68_px.as_mut().unwrap().truncate(10);
    assert!(matches!(
        enc.encode(&r, 0, &mut buf),
        Err(OsfError::Length { .. })
    ));
    let mut r = good.clone();
    r.pose.as_mut().unwrap().t_cm[2] = f32::NAN;
    assert!(matches!(
        enc.encode(&r, 0, &mut buf),
        Err(OsfError::NonFinite(_))
    ));
    let mut r = good.clone();
    r.pose.as_mut().unwrap().r[0] = [2.0, 0.0, 0.0];
    assert!(matches!(
        enc.encode(&r, 0, &mut buf),
        Err(OsfError::NotARotation(_))
    ));
    let mut r = good.clone();
    r.expression.as_mut().unwrap().remove("jawOpen");
    assert!(matches!(
        enc.encode(&r, 0, &mut buf),
        Err(OsfError::Expression(_))
    ));
    let mut r = good.clone();
    r.identity = None;
    assert!(matches!(
        enc.encode(&r, 0, &mut buf),
        Err(OsfError::Missing(_))
    ));
    let mut r = good.clone();
    r.camera.fx = 0.0;
    assert!(matches!(
        enc.encode(&r, 0, &mut buf),
        Err(OsfError::Camera { .. })
    ));
    let mut r = good.clone();
    r.pose.as_mut().unwrap().t_cm[2] = -60.0;
    assert!(matches!(
        enc.encode(&r, 0, &mut buf),
        Err(OsfError::BehindCamera)
    ));
    // And the encoder still works after them.
    assert!(enc.encode(good, 0, &mut buf).unwrap());
}

#[test]
fn a_warm_encoder_allocates_nothing() {
    let mut enc = encoder();
    let mut buf = [0u8; OSF_PACKET_BYTES];
    let frames = clip();
    assert!(frames.iter().all(|r| r.identity == frames[0].identity));
    assert!(enc.encode(&frames[0], 0, &mut buf).unwrap());
    let before = ALLOCATIONS.with(Cell::get);
    for rec in &frames[1..20] {
        assert!(enc.encode(rec, 0, &mut buf).unwrap());
    }
    assert_eq!(ALLOCATIONS.with(Cell::get) - before, 0);
}

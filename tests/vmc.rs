//! The VMC output's datagrams, decoded with rosc's own decoder and checked against the shipped
//! ground-truth records they came from: layout and type tags, the ARKit and VRM names and
//! values, the head's rotation and position in Unity's frame, mirroring, the frame without a
//! face, errors, buffer reuse, and a trip through a UDP socket on loopback.
mod common;
use facetrack::model::FRONTAL;
use facetrack::model::params::{Euler, rotation_from_euler};
use facetrack::output::record::{FitFields, FrameRecord};
use facetrack::output::vmc::{
    FACE_DATAGRAM_BYTES, NO_FACE_DATAGRAM_BYTES, VmcEncoder, VmcError, VmcOptions,
};
use glam::{Mat3, Quat, Vec3};
use rosc::{OscMessage, OscPacket, OscTime, OscType, decoder};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::net::UdpSocket;
use std::time::Duration;

thread_local! {
    /// Allocations made by this thread so far (tests run on several threads).
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

struct Counting;

// SAFETY: every call goes to the system allocator unchanged; counting only bumps a
// const-initialised thread-local cell (no allocation, no destructor).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

/// ARKit's 52 names as Apple's `ARFaceAnchor.BlendShapeLocation` lists them, written out here
/// independently of the library's table.
const APPLE_ORDER: [&str; 52] = [
    "eyeBlinkLeft",
    "eyeLookDownLeft",
    "eyeLookInLeft",
    "eyeLookOutLeft",
    "eyeLookUpLeft",
    "eyeSquintLeft",
    "eyeWideLeft",
    "eyeBlinkRight",
    "eyeLookDownRight",
    "eyeLookInRight",
    "eyeLookOutRight",
    "eyeLookUpRight",
    "eyeSquintRight",
    "eyeWideRight",
    "jawForward",
    "jawLeft",
    "jawRight",
    "jawOpen",
    "mouthClose",
    "mouthFunnel",
    "mouthPucker",
    "mouthLeft",
    "mouthRight",
    "mouthSmileLeft",
    "mouthSmileRight",
    "mouthFrownLeft",
    "mouthFrownRight",
    "mouthDimpleLeft",
    "mouthDimpleRight",
    "mouthStretchLeft",
    "mouthStretchRight",
    "mouthRollLower",
    "mouthRollUpper",
    "mouthShrugLower",
    "mouthShrugUpper",
    "mouthPressLeft",
    "mouthPressRight",
    "mouthLowerDownLeft",
    "mouthLowerDownRight",
    "mouthUpperUpLeft",
    "mouthUpperUpRight",
    "browDownLeft",
    "browDownRight",
    "browInnerUp",
    "browOuterUpLeft",
    "browOuterUpRight",
    "cheekPuff",
    "cheekSquintLeft",
    "cheekSquintRight",
    "noseSneerLeft",
    "noseSneerRight",
    "tongueOut",
];
const VRM_PRESETS: [&str; 7] = ["Blink_L", "Blink_R", "A", "I", "U", "E", "O"];
const CLIPS: [&str; 4] = [
    "synth_pose_s7001",
    "synth_easy_s7002",
    "synth_still_s7003",
    "synth_hard_s7004",
];

fn load(clip: &str) -> Vec<FrameRecord> {
    let path = common::recording(&format!("{clip}.gt.jsonl"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{path}: {e}")))
        .collect()
}

fn pose_clip() -> Vec<FrameRecord> {
    load("synth_pose_s7001")
}

/// The messages of a datagram, which must be one bundle, time tag "immediately", and nothing
/// after it.
fn decode(bytes: &[u8]) -> Vec<OscMessage> {
    let (rest, packet) = decoder::decode_udp(bytes).expect("an OSC packet");
    assert!(rest.is_empty(), "{} bytes after the packet", rest.len());
    let OscPacket::Bundle(b) = packet else {
        panic!("a message, not a bundle")
    };
    assert_eq!(b.timetag, OscTime::from((0, 1)));
    b.content
        .into_iter()
        .map(|p| match p {
            OscPacket::Message(m) => m,
            OscPacket::Bundle(_) => panic!("a nested bundle"),
        })
        .collect()
}

fn floats(args: &[OscType]) -> Vec<f32> {
    args.iter()
        .map(|a| match a {
            OscType::Float(v) => *v,
            other => panic!("{other:?} where a float belongs"),
        })
        .collect()
}

/// A tracked frame's parts: the OK values, T, the Head position and quaternion, and the
/// blendshapes in order.
struct Face {
    ok: Vec<i32>,
    t: f32,
    p: Vec3,
    q: Quat,
    blends: Vec<(String, f32)>,
}

impl Face {
    fn get(&self, name: &str) -> f32 {
        let found = self.blends.iter().find(|(n, _)| n == name);
        found.unwrap_or_else(|| panic!("no {name}")).1
    }
}

fn ints(args: &[OscType]) -> Vec<i32> {
    args.iter()
        .map(|a| match a {
            OscType::Int(v) => *v,
            other => panic!("{other:?} where an int belongs"),
        })
        .collect()
}

/// Checks the layout and every type tag of a tracked frame's datagram and takes it apart.
fn face(bytes: &[u8]) -> Face {
    assert_eq!(bytes.len(), FACE_DATAGRAM_BYTES);
    let msgs = decode(bytes);
    assert_eq!(msgs.len(), 63);
    assert_eq!(msgs[0].addr, "/VMC/Ext/OK");
    assert_eq!(msgs[1].addr, "/VMC/Ext/T");
    assert_eq!(msgs[2].addr, "/VMC/Ext/Bone/Pos");
    assert_eq!(msgs[62].addr, "/VMC/Ext/Blend/Apply");
    assert!(msgs[62].args.is_empty());
    let ok = ints(&msgs[0].args);
    assert_eq!(ok.len(), 4);
    let t = floats(&msgs[1].args);
    assert_eq!(t.len(), 1);
    assert_eq!(msgs[2].args.len(), 8);
    assert_eq!(msgs[2].args[0], OscType::String("Head".into()));
    let pq = floats(&msgs[2].args[1..]);
    let mut blends = Vec::new();
    for m in &msgs[3..62] {
        assert_eq!(m.addr, "/VMC/Ext/Blend/Val");
        let [OscType::String(name), OscType::Float(v)] = &m.args[..] else {
            panic!("{:?}: not (s name)(f value)", m.args)
        };
        blends.push((name.clone(), *v));
    }
    let names: Vec<&str> = blends.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names[..52], APPLE_ORDER);
    assert_eq!(names[52..], VRM_PRESETS);
    Face {
        ok,
        t: t[0],
        p: Vec3::new(pq[0], pq[1], pq[2]),
        q: Quat::from_xyzw(pq[3], pq[4], pq[5], pq[6]),
        blends,
    }
}

fn encoder(mirror: bool) -> VmcEncoder {
    VmcEncoder::new(VmcOptions { mirror })
}

fn with_rotation(rec: &FrameRecord, r: Mat3) -> FrameRecord {
    let mut rec = rec.clone();
    let pose = rec.pose.as_mut().unwrap();
    // Rows of the matrix (the record stores R row by row).
    pose.r = [0, 1, 2].map(|i| r.row(i).to_array());
    rec
}

/// The ARKit value the naming rule gives from our expressions: a name ICT shares as it is, else
/// `...Left` from `..._L`; the mean of the halves for the two combined shapes, 0 for the tongue.
fn expected_arkit(name: &str, ex: &BTreeMap<String, f32>) -> f32 {
    let at = |n: String| ex[&n].clamp(0.0, 1.0);
    match name {
        "browInnerUp" | "cheekPuff" => 0.5 * (at(format!("{name}_L")) + at(format!("{name}_R"))),
        "tongueOut" => 0.0,
        // Directional shapes keep their name (jawLeft: the jaw toward the subject's left).
        _ if ex.contains_key(name) => at(name.to_string()),
        _ => match (name.strip_suffix("Left"), name.strip_suffix("Right")) {
            (Some(stem), _) => at(format!("{stem}_L")),
            (_, Some(stem)) => at(format!("{stem}_R")),
            _ => at(name.to_string()),
        },
    }
}

fn close(a: f32, b: f32) -> bool {
    (a - b).abs() < 1e-6
}

/// Whether two unit quaternions are the same rotation.
fn same_rotation(a: Quat, b: Quat) -> bool {
    a.dot(b).abs() > 1.0 - 1e-6
}

#[test]
fn a_tracked_frame_has_the_documented_layout_and_values() {
    let recs = pose_clip();
    let mut enc = encoder(false);
    let f = face(enc.encode(&recs[5], None, None).unwrap());
    assert_eq!(f.ok, [1, 3, 0, 1]);
    assert_eq!(f.t, recs[5].t as f32);
    assert!(f.t > 0.0);
    assert!(close(f.q.length(), 1.0) && f.q.w >= 0.0);
    // The first tracked frame is the neutral position.
    assert_eq!(f.p, Vec3::ZERO);
}

#[test]
fn blendshapes_are_the_records_expressions_by_the_naming_rule() {
    let mut checked = 0;
    for clip in CLIPS {
        let mut enc = encoder(false);
        for rec in load(clip) {
            let ex = rec.expression.clone().unwrap();
            let f = face(enc.encode(&rec, None, None).unwrap());
            for (name, v) in &f.blends[..52] {
                assert_eq!(
                    *v,
                    expected_arkit(name, &ex),
                    "{clip} frame {}: {name}",
                    rec.frame
                );
            }
            assert_eq!(
                f.get("browInnerUp"),
                0.5 * (ex["browInnerUp_L"] + ex["browInnerUp_R"])
            );
            assert_eq!(f.get("tongueOut"), 0.0);
            // The presets, from the ARKit values as sent.
            let g = |n: &str| f.get(n);
            let open = g("jawOpen");
            let wide = (0.5 * (g("mouthStretchLeft") + g("mouthStretchRight")))
                .max(0.5 * (g("mouthSmileLeft") + g("mouthSmileRight")));
            let round = g("mouthFunnel").max(g("mouthPucker"));
            let want = [
                g("eyeBlinkLeft"),
                g("eyeBlinkRight"),
                open * (1.0 - round) * (1.0 - wide),
                (1.0 - open) * (1.0 - round) * wide,
                g("mouthPucker"),
                open * (1.0 - round) * wide,
                g("mouthFunnel"),
            ];
            for ((name, got), want) in f.blends[52..].iter().zip(want) {
                assert!(
                    close(*got, want),
                    "{clip} frame {}: {name} {got} vs {want}",
                    rec.frame
                );
                assert!((0.0..=1.0).contains(got));
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 300);
}

#[test]
fn the_clips_move_the_shapes_the_test_looks_at() {
    // Guards the tests above against a clip whose expressions are all 0.
    let recs = pose_clip();
    let max = |n: &str| {
        let v = recs.iter().map(|r| r.expression.as_ref().unwrap()[n]);
        v.fold(0.0f32, f32::max)
    };
    assert!(max("eyeLookIn_R") > 0.2 && max("mouthFrown_L") > 0.2 && max("jawOpen") > 0.05);
}

#[test]
fn a_frontal_upright_face_gives_the_identity_rotation() {
    let recs = pose_clip();
    let frontal = with_rotation(&recs[0], FRONTAL);
    for mirror in [false, true] {
        let f = face(encoder(mirror).encode(&frontal, None, None).unwrap());
        assert_eq!(f.q, Quat::IDENTITY, "mirror {mirror}");
    }
}

#[test]
fn the_rotation_follows_the_documented_euler_mapping() {
    // Default: R_unity = Rz(-roll) Ry(-yaw) Rx(pitch); mirrored: Rz(roll) Ry(yaw) Rx(pitch).
    for mirror in [false, true] {
        let s = if mirror { 1.0 } else { -1.0 };
        let mut enc = encoder(mirror);
        for rec in pose_clip() {
            let e = rec.pose.unwrap().euler_deg;
            let want = Quat::from_rotation_z(s * e.roll.to_radians())
                * Quat::from_rotation_y(s * e.yaw.to_radians())
                * Quat::from_rotation_x(e.pitch.to_radians());
            let f = face(enc.encode(&rec, None, None).unwrap());
            assert!(
                same_rotation(f.q, want),
                "frame {}: {} vs {want}",
                rec.frame,
                f.q
            );
            assert!(f.q.w >= 0.0);
        }
    }
}

#[test]
fn turning_to_the_subjects_left_turns_the_avatar_to_its_left() {
    let recs = pose_clip();
    let yaw = |r: &FrameRecord| r.pose.unwrap().euler_deg.yaw;
    let left = recs
        .iter()
        .max_by(|a, b| yaw(a).total_cmp(&yaw(b)))
        .unwrap();
    let right = recs
        .iter()
        .min_by(|a, b| yaw(a).total_cmp(&yaw(b)))
        .unwrap();
    assert!(yaw(left) > 5.0 && yaw(right) < -20.0);
    // The avatar faces Unity +z, its left at -x.
    let forward_x = |rec: &FrameRecord, mirror: bool| {
        let f = face(encoder(mirror).encode(rec, None, None).unwrap());
        (f.q * Vec3::Z).x
    };
    assert!(forward_x(left, false) < -0.05);
    assert!(forward_x(right, false) > 0.3);
    assert!(forward_x(left, true) > 0.05);
    assert!(forward_x(right, true) < -0.3);
    // A pure turn of 20 degrees toward the subject's left: a Unity yaw of -20 degrees.
    let turned = with_rotation(
        &recs[0],
        rotation_from_euler(Euler {
            yaw: 20.0,
            ..Default::default()
        }),
    );
    let f = face(encoder(false).encode(&turned, None, None).unwrap());
    let h = 10.0f32.to_radians();
    assert!(same_rotation(
        f.q,
        Quat::from_xyzw(0.0, -h.sin(), 0.0, h.cos())
    ));
    assert!(f.q.y < 0.0);
}

#[test]
fn mirror_swaps_left_and_right() {
    let recs = pose_clip();
    let (mut plain, mut mirrored) = (encoder(false), encoder(true));
    let mut asymmetric = 0;
    for rec in &recs {
        let a = face(plain.encode(rec, None, None).unwrap());
        let b = face(mirrored.encode(rec, None, None).unwrap());
        for (name, v) in &b.blends {
            let partner = if let Some(stem) = name.strip_suffix("Left") {
                format!("{stem}Right")
            } else if let Some(stem) = name.strip_suffix("Right") {
                format!("{stem}Left")
            } else if let Some(stem) = name.strip_suffix("_L") {
                format!("{stem}_R")
            } else if let Some(stem) = name.strip_suffix("_R") {
                format!("{stem}_L")
            } else {
                name.clone()
            };
            assert_eq!(*v, a.get(&partner), "frame {}: mirrored {name}", rec.frame);
        }
        asymmetric += (a.get("eyeLookInLeft") != a.get("eyeLookInRight")) as usize;
        // The rotation reflected through the avatar's x = 0 plane, and the position too.
        let q = Quat::from_xyzw(a.q.x, -a.q.y, -a.q.z, a.q.w);
        assert!(same_rotation(b.q, q), "frame {}", rec.frame);
        assert_eq!(b.p, Vec3::new(-a.p.x, a.p.y, a.p.z));
    }
    assert!(
        asymmetric > 30,
        "only {asymmetric} frames tell left from right"
    );
}

#[test]
fn the_position_is_the_offset_from_the_neutral_one_in_unity_metres() {
    let recs = pose_clip();
    let t = |i: usize| Vec3::from_array(recs[i].pose.unwrap().t_cm);
    // None: the first tracked frame is the neutral position, kept.
    let mut enc = encoder(false);
    assert_eq!(
        face(enc.encode(&recs[0], None, None).unwrap()).p,
        Vec3::ZERO
    );
    assert_eq!(enc.neutral_t_cm(), Some(t(0).to_array()));
    let p = face(enc.encode(&recs[89], None, None).unwrap()).p;
    // unity_from_cam = diag(-1, -1, -1): camera right, down, away = avatar left, down, back.
    let d = t(89) - t(0);
    assert_eq!(p, -d / 100.0);
    assert!(
        d.z > 5.0 && p.z < -0.05,
        "moved away from the camera: the avatar steps back"
    );
    // A given neutral position.
    let neutral = Some(t(30).to_array());
    assert_eq!(
        face(enc.encode(&recs[30], None, neutral).unwrap()).p,
        Vec3::ZERO
    );
    assert_eq!(
        face(enc.encode(&recs[0], None, neutral).unwrap()).p,
        -(t(0) - t(30)) / 100.0
    );
    // Mirrored: unity_from_cam = diag(1, -1, -1).
    let mut enc = encoder(true);
    enc.encode(&recs[0], None, None).unwrap();
    let p = face(enc.encode(&recs[89], None, None).unwrap()).p;
    assert_eq!(p, Vec3::new(d.x, -d.y, -d.z) / 100.0);
    // Forgetting the neutral position takes the next tracked frame.
    enc.reset_neutral();
    assert_eq!(
        face(enc.encode(&recs[60], None, None).unwrap()).p,
        Vec3::ZERO
    );
    assert_eq!(enc.neutral_t_cm(), Some(t(60).to_array()));
}

/// The two messages of a datagram without a face: OK's values and T.
fn no_face(bytes: &[u8]) -> (Vec<i32>, f32) {
    assert_eq!(bytes.len(), NO_FACE_DATAGRAM_BYTES);
    let msgs = decode(bytes);
    assert_eq!(msgs.len(), 2);
    assert_eq!(msgs[0].addr, "/VMC/Ext/OK");
    assert_eq!(msgs[1].addr, "/VMC/Ext/T");
    let t = floats(&msgs[1].args);
    assert_eq!(t.len(), 1);
    (ints(&msgs[0].args), t[0])
}

fn with_state(rec: &FrameRecord, state: &str) -> FrameRecord {
    let mut rec = rec.clone();
    let mut fit = FitFields::default();
    fit.set_state(Some(state));
    rec.fit = Some(fit);
    rec
}

#[test]
fn a_frame_without_a_face_sends_status_and_time_only() {
    let recs = pose_clip();
    let mut empty = recs[3].clone();
    empty.clear_face();
    let mut enc = encoder(false);
    // Before any face: not loaded; tracking status 0.
    assert_eq!(
        no_face(enc.encode(&empty, None, None).unwrap()),
        (vec![0, 3, 0, 0], recs[3].t as f32)
    );
    // The tracker's acquiring and lost frames count as no face, even with a pose.
    for state in ["acquiring", "lost"] {
        let (ok, _) = no_face(
            enc.encode(&with_state(&recs[3], state), None, None)
                .unwrap(),
        );
        assert_eq!(ok, [0, 3, 0, 0], "{state}");
    }
    let f = face(
        enc.encode(&with_state(&recs[4], "tracking"), None, None)
            .unwrap(),
    );
    assert_eq!(f.ok, [1, 3, 0, 1]);
    // After a face: loaded, tracking status 0.
    let (ok, t) = no_face(
        enc.encode(&with_state(&recs[5], "lost"), None, None)
            .unwrap(),
    );
    assert_eq!((ok, t), (vec![1, 3, 0, 0], recs[5].t as f32));
    let (ok, _) = no_face(enc.encode(&FrameRecord::default(), None, None).unwrap());
    assert_eq!(ok, [1, 3, 0, 0]);
    // The neutral position was the first tracked frame's, not a frame without a face.
    assert_eq!(enc.neutral_t_cm(), Some(recs[4].pose.unwrap().t_cm));
}

#[test]
fn bad_input_is_an_error_and_the_encoder_goes_on() {
    let recs = pose_clip();
    let mut enc = encoder(false);
    let mut nan = recs[0].clone();
    nan.pose.as_mut().unwrap().r[1][2] = f32::NAN;
    assert_eq!(
        enc.encode(&nan, None, None),
        Err(VmcError::NonFinitePose { frame: 0 })
    );
    let zero = with_rotation(&recs[0], Mat3::ZERO);
    assert!(matches!(
        enc.encode(&zero, None, None),
        Err(VmcError::NotARotation { frame: 0, .. })
    ));
    let reflected = with_rotation(&recs[0], -FRONTAL);
    assert!(matches!(
        enc.encode(&reflected, None, None),
        Err(VmcError::NotARotation { .. })
    ));
    let mut late = recs[0].clone();
    late.t = f64::INFINITY;
    assert!(matches!(
        enc.encode(&late, None, None),
        Err(VmcError::NonFiniteTime { .. })
    ));
    let bad = Some([0.0, f32::NAN, 50.0]);
    assert!(matches!(
        enc.encode(&recs[0], None, bad),
        Err(VmcError::NonFiniteNeutral { .. })
    ));
    // None of those set the neutral position; the next good frame does.
    assert_eq!(enc.neutral_t_cm(), None);
    assert_eq!(
        face(enc.encode(&recs[1], None, None).unwrap()).p,
        Vec3::ZERO
    );
}

#[test]
fn given_expressions_replace_the_records() {
    let recs = pose_clip();
    let mut calibrated = recs[0].expression.clone().unwrap();
    calibrated.values_mut().for_each(|v| *v = 0.0);
    calibrated.insert("jawOpen".into(), 0.9);
    calibrated.insert("eyeBlink_R".into(), 1.4);
    let f = face(
        encoder(false)
            .encode(&recs[0], Some(&calibrated), None)
            .unwrap(),
    );
    assert_eq!(f.get("jawOpen"), 0.9);
    assert_eq!(f.get("eyeBlinkRight"), 1.0);
    assert_eq!(f.get("Blink_R"), 1.0);
    assert_eq!(f.get("A"), 0.9);
    assert_eq!(f.get("eyeLookUpLeft"), 0.0);
    assert!(recs[0].expression.as_ref().unwrap()["eyeLookUp_L"] > 0.1);
    // A tracked record without expressions sends zeros.
    let mut bare = recs[0].clone();
    bare.expression = None;
    let f = face(encoder(false).encode(&bare, None, None).unwrap());
    assert!(f.blends.iter().all(|(_, v)| *v == 0.0));
}

#[test]
fn encoding_reuses_its_buffers() {
    let recs = pose_clip();
    let mut empty = recs[0].clone();
    empty.clear_face();
    let mut enc = encoder(false);
    let first = enc.encode(&empty, None, None).unwrap().as_ptr();
    let before = allocations();
    for (i, rec) in recs.iter().enumerate() {
        let rec = if i % 7 == 3 { &empty } else { rec };
        let bytes = enc.encode(rec, None, None).unwrap();
        assert_eq!(bytes.as_ptr(), first, "frame {i}: the buffer moved");
    }
    assert_eq!(allocations() - before, 0);
}

#[test]
fn the_datagram_crosses_a_udp_loopback() {
    let recs = pose_clip();
    let mut enc = encoder(false);
    let bytes = enc.encode(&recs[10], None, None).unwrap().to_vec();
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    assert_eq!(
        tx.send_to(&bytes, rx.local_addr().unwrap()).unwrap(),
        bytes.len()
    );
    let mut buf = [0u8; 8192];
    let (n, from) = rx.recv_from(&mut buf).unwrap();
    assert_eq!(from, tx.local_addr().unwrap());
    assert_eq!(&buf[..n], &bytes[..]);
    let f = face(&buf[..n]);
    assert_eq!(f.ok, [1, 3, 0, 1]);
    assert_eq!(f.t, recs[10].t as f32);
    let ex = recs[10].expression.as_ref().unwrap();
    assert_eq!(f.get("mouthFrownLeft"), ex["mouthFrown_L"]);
    assert!(f.get("mouthFrownLeft") > 0.3);
}

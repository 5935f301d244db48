//! The VMC protocol output: one frame's record as the bytes of one UDP datagram, an OSC 1.0
//! bundle (time tag "immediately"), for avatar programs that receive the VMC protocol
//! (VSeeFace, VNyan, Warudo, VMagicMirror, ...). facetrack is a VMC Performer: it sends the
//! avatar's head pose and face, which the receiving Marionette applies.
//!
//! A tracked frame (a record with a pose, and a tracker state of `tracking` or none, as in
//! ground truth) is one bundle of 63 messages, in this order:
//!
//! | # | address | arguments |
//! |---|---|---|
//! | 1 | `/VMC/Ext/OK` | `(i 1)(i 3)(i 0)(i 1)`: loaded, calibrated, normal mode, tracking |
//! | 2 | `/VMC/Ext/T` | `(f seconds)`: the record's `t` |
//! | 3 | `/VMC/Ext/Bone/Pos` | `(s "Head")(f px)(f py)(f pz)(f qx)(f qy)(f qz)(f qw)` |
//! | 4-55 | `/VMC/Ext/Blend/Val` | `(s name)(f value)`, the 52 [`ARKIT_NAMES`] in order |
//! | 56-62 | `/VMC/Ext/Blend/Val` | `(s name)(f value)`, the 7 [`VRM_PRESET_NAMES`] |
//! | 63 | `/VMC/Ext/Blend/Apply` | none |
//!
//! One bundle rather than separate messages because the protocol's receivers expect a frame's
//! blendshapes to be followed by their `Apply`, and a bundle keeps them in one datagram
//! ([`FACE_DATAGRAM_BYTES`] bytes: above a 1500-byte Ethernet MTU, so IP fragments it on a
//! network; on one machine loopback takes it whole).
//!
//! `/VMC/Ext/OK` as protocol version 2.7 defines it: loaded (0 before a model is loaded, 1
//! after), calibration state (0 uncalibrated, 1 waiting, 2 calibrating, 3 calibrated),
//! calibration mode (0 normal, 1 MR, 2 MR with floor correction), tracking status (1 good, 0
//! not available). We send calibration state 3 and mode 0 always: the tracker needs no
//! calibration step from the receiver, and the reference receiver (EVMC4U) can hide the avatar
//! until the state is 3 and turns its MR scaling on for a mode other than 0. Loaded is 0 until
//! the first tracked frame has been sent, then 1.
//!
//! A frame without a tracked face (no pose, or the tracker acquiring or lost) is a bundle of
//! two messages: `/VMC/Ext/OK (i loaded)(i 3)(i 0)(i 0)`, tracking status 0, and `/VMC/Ext/T`.
//! No bone and no blendshapes: receivers keep the last values they applied (EVMC4U holds its
//! last bone table) or fall back to their own idle face after a while (VMagicMirror resets
//! blendshapes it has stopped receiving), which is what they do when a tracker
//! stops; a held pose sent by us would instead tell them the face is still seen.
//!
//! # Coordinates
//!
//! Our camera frame is OpenCV's (x right in the image, y down, z forward, cm); the model frame
//! is ICT's (x to the subject's left, y up, z out of the face, cm); the record's `pose.R` is
//! `cam_from_model`, and a frontal upright face has `R = FRONTAL = diag(1, -1, -1)`
//! ([`crate::model::FRONTAL`]). VMC uses Unity's frame: left-handed, x right, y up, z forward,
//! metres, for a humanoid avatar that faces +z with its own right at +x and whose bones have
//! identity rotations at rest.
//!
//! By default the avatar moves as the subject does, side for side: when the subject turns to
//! their left, the avatar turns to its own left (and `eyeBlinkLeft` closes the avatar's left
//! eye), as a Performer sends an avatar's own pose. The subject's frontal frame maps to the
//! avatar's by `S = diag(-1, 1, 1)` (the subject's left, model +x, is the avatar's left, Unity
//! -x). [`VmcOptions::mirror`] swaps left and right instead (the avatar moves as the subject's
//! mirror image: turning to the subject's left turns it to its right): `S = I`, and the ARKit
//! weights are swapped pairwise ([`arkit::mirror_arkit`], so `eyeBlinkLeft` then carries the
//! subject's right eye and `jawLeft` the jaw's rightward movement; the VRM presets follow).
//!
//! - Head rotation, the Head bone's local rotation: `R_unity = S * FRONTAL * cam_from_model * S`
//!   (`FRONTAL * cam_from_model` is the head's rotation from the frontal pose in model axes;
//!   conjugating by `S` re-expresses it in the avatar's axes). A frontal upright face gives the
//!   identity, quaternion exactly `(0, 0, 0, 1)`. In the default mapping a turn of the face
//!   toward the subject's left by `yaw` is `(0, -sin(yaw/2), 0, cos(yaw/2))` (a negative Unity
//!   yaw, forward toward -x); nose down by `pitch` is `(sin(pitch/2), 0, 0, cos(pitch/2))`; with
//!   our Euler angles `R_unity = Rz(-roll) Ry(-yaw) Rx(pitch)` (mirror: `Rz(roll) Ry(yaw)
//!   Rx(pitch)`). The quaternion is sent with `qw >= 0`.
//! - Head position: the model origin's offset from the neutral position, in metres:
//!   `p_unity = unity_from_cam * (t_cm - neutral_t_cm) / 100` with
//!   `unity_from_cam = S * FRONTAL`, which is `diag(-1, -1, -1)` by default and
//!   `diag(1, -1, -1)` mirrored ([`unity_from_cam`]). The neutral position is the caller's, or
//!   the first tracked frame's (kept by the encoder, [`VmcEncoder::reset_neutral`]).

use super::arkit::{self, ARKIT_NAMES, VRM_PRESET_NAMES};
use super::record::{FrameRecord, PoseRecord};
use crate::model::FRONTAL;
use glam::{Mat3, Quat, Vec3};
use rosc::{OscBundle, OscMessage, OscPacket, OscTime, OscType, encoder};
use std::collections::BTreeMap;
use thiserror::Error;

/// The VMC protocol's default receiving port of a Marionette (an avatar program).
pub const DEFAULT_PORT: u16 = 39539;

pub const ADDR_OK: &str = "/VMC/Ext/OK";
pub const ADDR_TIME: &str = "/VMC/Ext/T";
pub const ADDR_BONE: &str = "/VMC/Ext/Bone/Pos";
pub const ADDR_BLEND: &str = "/VMC/Ext/Blend/Val";
pub const ADDR_APPLY: &str = "/VMC/Ext/Blend/Apply";
/// Unity's `HumanBodyBones` name of the bone we drive.
pub const HEAD_BONE: &str = "Head";

/// `/VMC/Ext/OK` calibration state "calibrated".
pub const CALIBRATED: i32 = 3;
/// `/VMC/Ext/OK` calibration mode "normal" (not MR).
pub const NORMAL_MODE: i32 = 0;

/// The size of a tracked frame's datagram, bytes (the same for every such frame: the names are
/// fixed and every value is 4 bytes).
pub const FACE_DATAGRAM_BYTES: usize = 2920;
/// The size of a datagram without a face, bytes.
pub const NO_FACE_DATAGRAM_BYTES: usize = 80;

/// The messages of a tracked frame's bundle, by position.
const MSG_OK: usize = 0;
const MSG_TIME: usize = 1;
const MSG_BONE: usize = 2;
const MSG_BLEND: usize = 3;
const N_BLEND: usize = ARKIT_NAMES.len() + VRM_PRESET_NAMES.len();
const N_FACE_MESSAGES: usize = MSG_BLEND + N_BLEND + 1;

/// The OSC time tag "immediately".
const IMMEDIATELY: (u32, u32) = (0, 1);

/// How far a rotation's determinant may be from 1 before it is refused.
const MAX_DET_ERROR: f32 = 0.05;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct VmcOptions {
    /// Send the subject's mirror image: left and right swapped in the head's rotation and
    /// position and in the left/right blendshapes (see the module doc). Off: the avatar's left
    /// is the subject's left.
    pub mirror: bool,
}

#[derive(Debug, Error, PartialEq)]
pub enum VmcError {
    #[error("frame {frame}: the head pose has a value that is not finite")]
    NonFinitePose { frame: u64 },
    #[error("frame {frame}: the head pose's R is not a rotation (determinant {det})")]
    NotARotation { frame: u64, det: f32 },
    #[error("frame {frame}: the neutral position {neutral_t_cm:?} cm is not finite")]
    NonFiniteNeutral { frame: u64, neutral_t_cm: [f32; 3] },
    #[error("frame {frame}: its time {t} s is not finite")]
    NonFiniteTime { frame: u64, t: f64 },
}

/// `S`, the avatar's axes from the subject's frontal (model) axes: the subject's left (model
/// +x) to the avatar's left (Unity -x), or mirrored to its right (Unity +x).
fn avatar_from_face(mirror: bool) -> Mat3 {
    Mat3::from_diagonal(Vec3::new(if mirror { 1.0 } else { -1.0 }, 1.0, 1.0))
}

/// `unity_from_cam = S * FRONTAL`: a displacement in our camera frame as one in the avatar's
/// Unity frame (same units): `diag(-1, -1, -1)`, or `diag(1, -1, -1)` mirrored.
pub fn unity_from_cam(mirror: bool) -> Mat3 {
    avatar_from_face(mirror) * FRONTAL
}

/// The Head bone's local rotation for a face at `cam_from_model`:
/// `S * FRONTAL * cam_from_model * S` as a unit quaternion with `w >= 0` (`q` and `-q` are the
/// same rotation; one hemisphere keeps consecutive frames' quaternions close for receivers
/// that filter them componentwise).
pub fn head_rotation_unity(cam_from_model: Mat3, mirror: bool) -> Quat {
    let s = avatar_from_face(mirror);
    let q = Quat::from_mat3(&(s * FRONTAL * cam_from_model * s)).normalize();
    if q.w < 0.0 { -q } else { q }
}

/// The head's offset from its neutral position in the avatar's Unity frame, metres.
pub fn head_offset_unity_m(t_cm: Vec3, neutral_t_cm: Vec3, mirror: bool) -> Vec3 {
    unity_from_cam(mirror) * (t_cm - neutral_t_cm) / 100.0
}

/// The pose of a record whose face is tracked: one with a pose and a tracker state of
/// `tracking`, or no state at all (ground truth). An acquiring or lost frame has none.
pub fn tracked_pose(rec: &FrameRecord) -> Option<&PoseRecord> {
    match rec.fit.as_ref().and_then(|f| f.state.as_deref()) {
        None | Some("tracking") => rec.pose.as_ref(),
        Some(_) => None,
    }
}

fn message(addr: &str, args: Vec<OscType>) -> OscPacket {
    OscPacket::Message(OscMessage {
        addr: addr.to_string(),
        args,
    })
}

fn ok_message() -> OscPacket {
    message(ADDR_OK, vec![OscType::Int(0); 4])
}

fn time_message() -> OscPacket {
    message(ADDR_TIME, vec![OscType::Float(0.0)])
}

/// Sets argument `arg` of message `msg` of `bundle` (positions this module built).
fn set(bundle: &mut OscBundle, msg: usize, arg: usize, value: OscType) {
    if let Some(OscPacket::Message(m)) = bundle.content.get_mut(msg)
        && let Some(a) = m.args.get_mut(arg)
    {
        *a = value;
    }
}

fn set_ok(bundle: &mut OscBundle, loaded: bool, tracking: bool) {
    let values = [loaded as i32, CALIBRATED, NORMAL_MODE, tracking as i32];
    for (k, v) in values.into_iter().enumerate() {
        set(bundle, MSG_OK, k, OscType::Int(v));
    }
}

/// Encodes `bundle` into `buf` (cleared first), reusing both: the bundle is lent to a packet
/// for the encoder and taken back, so no message is copied.
fn write<'a>(buf: &'a mut Vec<u8>, bundle: &mut OscBundle) -> &'a [u8] {
    let empty = OscBundle {
        timetag: OscTime::from(IMMEDIATELY),
        content: Vec::new(),
    };
    let packet = OscPacket::Bundle(std::mem::replace(bundle, empty));
    buf.clear();
    // Writing into a Vec cannot fail (its error type is `Infallible`).
    let Ok(_) = encoder::encode_into(&packet, buf);
    if let OscPacket::Bundle(b) = packet {
        *bundle = b;
    }
    buf
}

/// Turns records into VMC datagrams, reusing its messages and its byte buffer from frame to
/// frame: after construction, encoding allocates nothing.
pub struct VmcEncoder {
    opts: VmcOptions,
    /// The first tracked frame's `t_cm`, the neutral position when the caller gives none.
    neutral_t_cm: Option<Vec3>,
    /// Whether a tracked frame has been encoded (`/VMC/Ext/OK`'s "loaded").
    sent_face: bool,
    face: OscBundle,
    no_face: OscBundle,
    arkit: [f32; 52],
    buf: Vec<u8>,
}

impl VmcEncoder {
    pub fn new(opts: VmcOptions) -> Self {
        let mut face = Vec::with_capacity(N_FACE_MESSAGES);
        face.push(ok_message());
        face.push(time_message());
        let mut bone = vec![OscType::Float(0.0); 8];
        bone[0] = OscType::String(HEAD_BONE.to_string());
        bone[7] = OscType::Float(1.0);
        face.push(message(ADDR_BONE, bone));
        for name in ARKIT_NAMES.iter().chain(&VRM_PRESET_NAMES) {
            let args = vec![OscType::String(name.to_string()), OscType::Float(0.0)];
            face.push(message(ADDR_BLEND, args));
        }
        face.push(message(ADDR_APPLY, Vec::new()));
        let mut enc = VmcEncoder {
            opts,
            neutral_t_cm: None,
            sent_face: false,
            face: OscBundle {
                timetag: OscTime::from(IMMEDIATELY),
                content: face,
            },
            no_face: OscBundle {
                timetag: OscTime::from(IMMEDIATELY),
                content: vec![ok_message(), time_message()],
            },
            arkit: [0.0; 52],
            buf: Vec::new(),
        };
        // Sized once for the larger datagram, so that no later frame grows it.
        let len = write(&mut enc.buf, &mut enc.face).len();
        enc.buf = Vec::with_capacity(len);
        enc
    }

    pub fn options(&self) -> VmcOptions {
        self.opts
    }

    /// The neutral position kept from the first tracked frame, cm, if one has been encoded.
    pub fn neutral_t_cm(&self) -> Option<[f32; 3]> {
        self.neutral_t_cm.map(|n| n.to_array())
    }

    /// Forgets the kept neutral position: the next tracked frame becomes it.
    pub fn reset_neutral(&mut self) {
        self.neutral_t_cm = None;
    }

    /// The datagram of `rec` (see the module doc for its layout): a tracked frame's head pose
    /// and blendshapes from `expressions` (calibrated weights, by our model's names) or, when
    /// `None`, from the record's own `expression` (all 0 when it has none), with the head's
    /// position relative to `neutral_t_cm` or, when `None`, to the first tracked frame's. A
    /// frame without a tracked face gives the short status datagram. The bytes are valid until
    /// the next call.
    pub fn encode(
        &mut self,
        rec: &FrameRecord,
        expressions: Option<&BTreeMap<String, f32>>,
        neutral_t_cm: Option<[f32; 3]>,
    ) -> Result<&[u8], VmcError> {
        let frame = rec.frame;
        if !rec.t.is_finite() {
            return Err(VmcError::NonFiniteTime { frame, t: rec.t });
        }
        let t = OscType::Float(rec.t as f32);
        let Some(pose) = tracked_pose(rec) else {
            set_ok(&mut self.no_face, self.sent_face, false);
            set(&mut self.no_face, MSG_TIME, 0, t);
            return Ok(write(&mut self.buf, &mut self.no_face));
        };

        let cam_from_model = pose.rotation();
        let t_cm = Vec3::from_array(pose.t_cm);
        if !(cam_from_model.is_finite() && t_cm.is_finite()) {
            return Err(VmcError::NonFinitePose { frame });
        }
        let det = cam_from_model.determinant();
        if (det - 1.0).abs() > MAX_DET_ERROR {
            return Err(VmcError::NotARotation { frame, det });
        }
        let neutral = match neutral_t_cm {
            Some(n) if !Vec3::from_array(n).is_finite() => {
                return Err(VmcError::NonFiniteNeutral {
                    frame,
                    neutral_t_cm: n,
                });
            }
            Some(n) => Vec3::from_array(n),
            None => *self.neutral_t_cm.get_or_insert(t_cm),
        };
        self.neutral_t_cm.get_or_insert(t_cm);

        let mirror = self.opts.mirror;
        let q = head_rotation_unity(cam_from_model, mirror);
        let p = head_offset_unity_m(t_cm, neutral, mirror);
        match expressions.or(rec.expression.as_ref()) {
            Some(ex) => arkit::arkit_weights(ex, &mut self.arkit),
            None => self.arkit = [0.0; 52],
        }
        if mirror {
            arkit::mirror_arkit(&mut self.arkit);
        }
        let presets = arkit::vrm_presets(&self.arkit);

        let b = &mut self.face;
        set_ok(b, true, true);
        set(b, MSG_TIME, 0, t);
        for (k, v) in [p.x, p.y, p.z, q.x, q.y, q.z, q.w].into_iter().enumerate() {
            set(b, MSG_BONE, 1 + k, OscType::Float(v));
        }
        let values = self.arkit.iter().copied().chain(presets.map(|(_, v)| v));
        for (i, v) in values.enumerate() {
            set(b, MSG_BLEND + i, 1, OscType::Float(v));
        }
        self.sent_face = true;
        Ok(write(&mut self.buf, &mut self.face))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The size of one message of the bundle, its 4-byte length prefix included: address and
    /// type tags NUL-terminated and padded to 4 bytes, strings likewise, numbers 4 bytes.
    fn message_bytes(addr: &str, tags: &str, strings: &[&str]) -> usize {
        let padded = |s: &str| (s.len() + 1).div_ceil(4) * 4;
        let numbers = tags.len() - strings.len();
        4 + padded(addr)
            + padded(&format!(",{tags}"))
            + strings.iter().map(|s| padded(s)).sum::<usize>()
            + 4 * numbers
    }

    #[test]
    fn the_datagram_sizes_are_those_documented() {
        let header = 16; // "#bundle\0" and the time tag
        let ok = message_bytes(ADDR_OK, "iiii", &[]);
        let time = message_bytes(ADDR_TIME, "f", &[]);
        let bone = message_bytes(ADDR_BONE, "sfffffff", &[HEAD_BONE]);
        let blends: usize = ARKIT_NAMES
            .iter()
            .chain(&VRM_PRESET_NAMES)
            .map(|n| message_bytes(ADDR_BLEND, "sf", &[n]))
            .sum();
        let apply = message_bytes(ADDR_APPLY, "", &[]);
        assert_eq!(
            header + ok + time + bone + blends + apply,
            FACE_DATAGRAM_BYTES
        );
        assert_eq!(header + ok + time, NO_FACE_DATAGRAM_BYTES);
        let mut enc = VmcEncoder::new(VmcOptions::default());
        let rec = FrameRecord::default();
        assert_eq!(
            enc.encode(&rec, None, None).unwrap().len(),
            NO_FACE_DATAGRAM_BYTES
        );
    }

    #[test]
    fn the_conversion_matrices_are_those_documented() {
        assert_eq!(
            unity_from_cam(false),
            Mat3::from_diagonal(Vec3::splat(-1.0))
        );
        assert_eq!(
            unity_from_cam(true),
            Mat3::from_diagonal(Vec3::new(1.0, -1.0, -1.0))
        );
        assert_eq!(head_rotation_unity(FRONTAL, false), Quat::IDENTITY);
        assert_eq!(head_rotation_unity(FRONTAL, true), Quat::IDENTITY);
    }
}

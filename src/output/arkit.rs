//! Our model's expression weights as ARKit's 52 blendshape coefficients, and the seven VRM 0.x
//! presets an avatar without "Perfect Sync" clips understands. Pure functions over fixed-size
//! arrays: nothing here allocates.
//!
//! Sides. ICT-FaceKit's `_L`/`_R` are the subject's own left and right ([`crate::model`]), and
//! so are ARKit's `Left`/`Right`: Apple's `ARFaceAnchor.BlendShapeLocation` documentation says
//! the directions are relative to the face (`eyeBlinkRight` is the face's right eye). So
//! `eyeBlink_L` becomes `eyeBlinkLeft`, unswapped. Directional shapes follow the same rule:
//! ICT's `jawLeft`/`mouthLeft` move toward the subject's left, as ARKit's do.
//!
//! Combined halves. ICT splits `browInnerUp` and `cheekPuff` into a left and a right half; ARKit
//! has one symmetric coefficient for each. We send the mean of the two halves: with the halves
//! covering the two sides of the face, the symmetric shape at the mean weight is the
//! least-squares nearest symmetric shape to the two halves at their own weights, and the mean
//! halves the fitter's independent noise on the two halves instead of biasing it upward, as the
//! max would (a neutral face with noisy halves would read as a slight brow raise).
//!
//! `tongueOut`: ICT has no tongue shape; always 0.

use std::collections::BTreeMap;

/// Our model's expression names (ICT-FaceKit's 53), in the model file's order.
pub const ICT_NAMES: [&str; 53] = [
    "browDown_L",
    "browDown_R",
    "browInnerUp_L",
    "browInnerUp_R",
    "browOuterUp_L",
    "browOuterUp_R",
    "cheekPuff_L",
    "cheekPuff_R",
    "cheekSquint_L",
    "cheekSquint_R",
    "eyeBlink_L",
    "eyeBlink_R",
    "eyeLookDown_L",
    "eyeLookDown_R",
    "eyeLookIn_L",
    "eyeLookIn_R",
    "eyeLookOut_L",
    "eyeLookOut_R",
    "eyeLookUp_L",
    "eyeLookUp_R",
    "eyeSquint_L",
    "eyeSquint_R",
    "eyeWide_L",
    "eyeWide_R",
    "jawForward",
    "jawLeft",
    "jawOpen",
    "jawRight",
    "mouthClose",
    "mouthDimple_L",
    "mouthDimple_R",
    "mouthFrown_L",
    "mouthFrown_R",
    "mouthFunnel",
    "mouthLeft",
    "mouthLowerDown_L",
    "mouthLowerDown_R",
    "mouthPress_L",
    "mouthPress_R",
    "mouthPucker",
    "mouthRight",
    "mouthRollLower",
    "mouthRollUpper",
    "mouthShrugLower",
    "mouthShrugUpper",
    "mouthSmile_L",
    "mouthSmile_R",
    "mouthStretch_L",
    "mouthStretch_R",
    "mouthUpperUp_L",
    "mouthUpperUp_R",
    "noseSneer_L",
    "noseSneer_R",
];

/// ARKit's 52 blendshape names, spelt and ordered as Apple's `ARFaceAnchor.BlendShapeLocation`
/// lists them (left eye, right eye, mouth and jaw, eyebrows cheeks and nose, tongue).
pub const ARKIT_NAMES: [&str; 52] = [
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

/// Where one ARKit coefficient comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// One of our expressions, by name.
    Ict(&'static str),
    /// The mean of a left and a right half (see the module doc).
    MeanOf(&'static str, &'static str),
    /// Nothing in our model: always 0.
    Zero,
}

/// The source of each of [`ARKIT_NAMES`], index for index.
pub const ARKIT_SOURCES: [Source; 52] = {
    use Source::*;
    [
        Ict("eyeBlink_L"),
        Ict("eyeLookDown_L"),
        Ict("eyeLookIn_L"),
        Ict("eyeLookOut_L"),
        Ict("eyeLookUp_L"),
        Ict("eyeSquint_L"),
        Ict("eyeWide_L"),
        Ict("eyeBlink_R"),
        Ict("eyeLookDown_R"),
        Ict("eyeLookIn_R"),
        Ict("eyeLookOut_R"),
        Ict("eyeLookUp_R"),
        Ict("eyeSquint_R"),
        Ict("eyeWide_R"),
        Ict("jawForward"),
        Ict("jawLeft"),
        Ict("jawRight"),
        Ict("jawOpen"),
        Ict("mouthClose"),
        Ict("mouthFunnel"),
        Ict("mouthPucker"),
        Ict("mouthLeft"),
        Ict("mouthRight"),
        Ict("mouthSmile_L"),
        Ict("mouthSmile_R"),
        Ict("mouthFrown_L"),
        Ict("mouthFrown_R"),
        Ict("mouthDimple_L"),
        Ict("mouthDimple_R"),
        Ict("mouthStretch_L"),
        Ict("mouthStretch_R"),
        Ict("mouthRollLower"),
        Ict("mouthRollUpper"),
        Ict("mouthShrugLower"),
        Ict("mouthShrugUpper"),
        Ict("mouthPress_L"),
        Ict("mouthPress_R"),
        Ict("mouthLowerDown_L"),
        Ict("mouthLowerDown_R"),
        Ict("mouthUpperUp_L"),
        Ict("mouthUpperUp_R"),
        Ict("browDown_L"),
        Ict("browDown_R"),
        MeanOf("browInnerUp_L", "browInnerUp_R"),
        Ict("browOuterUp_L"),
        Ict("browOuterUp_R"),
        MeanOf("cheekPuff_L", "cheekPuff_R"),
        Ict("cheekSquint_L"),
        Ict("cheekSquint_R"),
        Ict("noseSneer_L"),
        Ict("noseSneer_R"),
        Zero,
    ]
};

/// For each ARKit index, the index of its left/right counterpart (itself for a central shape):
/// the permutation that mirrors a face.
pub const ARKIT_MIRROR: [usize; 52] = [
    7, 8, 9, 10, 11, 12, 13, // left eye <-> right eye
    0, 1, 2, 3, 4, 5, 6, //
    14, 16, 15, 17, // jawForward, jawLeft <-> jawRight, jawOpen
    18, 19, 20, 22, 21, // mouthClose, mouthFunnel, mouthPucker, mouthLeft <-> mouthRight
    24, 23, 26, 25, 28, 27, 30, 29, // smile, frown, dimple, stretch
    31, 32, 33, 34, // rolls and shrugs
    36, 35, 38, 37, 40, 39, // press, lowerDown, upperUp
    42, 41, 43, 45, 44, // browDown, browInnerUp, browOuterUp
    46, 48, 47, 50, 49, // cheekPuff, cheekSquint, noseSneer
    51, // tongueOut
];

/// The VRM 0.x preset names sent for avatars without the 52 ARKit clips, in the order
/// [`vrm_presets`] returns them.
pub const VRM_PRESET_NAMES: [&str; 7] = ["Blink_L", "Blink_R", "A", "I", "U", "E", "O"];

// ARKit indices the presets read (checked against the names by a test).
const EYE_BLINK_LEFT: usize = 0;
const EYE_BLINK_RIGHT: usize = 7;
const JAW_OPEN: usize = 17;
const MOUTH_FUNNEL: usize = 19;
const MOUTH_PUCKER: usize = 20;
const MOUTH_SMILE: [usize; 2] = [23, 24];
const MOUTH_STRETCH: [usize; 2] = [29, 30];

/// The index of an ARKit name in [`ARKIT_NAMES`] (exact spelling).
pub fn arkit_index(name: &str) -> Option<usize> {
    ARKIT_NAMES.iter().position(|n| *n == name)
}

/// A coefficient as ARKit ranges it: clamped to [0, 1], and 0 for a value that is not a number.
fn unit(w: f32) -> f32 {
    if w.is_nan() { 0.0 } else { w.clamp(0.0, 1.0) }
}

/// Fills `out` (in [`ARKIT_NAMES`] order) from our expression weights by [`ARKIT_SOURCES`]. A
/// name missing from `expr` reads as 0 (a record of another model); each half of a combined
/// pair is clamped before the mean; every value ends in [0, 1].
pub fn arkit_weights(expr: &BTreeMap<String, f32>, out: &mut [f32; 52]) {
    let get = |name: &str| unit(expr.get(name).copied().unwrap_or(0.0));
    for (o, src) in out.iter_mut().zip(&ARKIT_SOURCES) {
        *o = match *src {
            Source::Ict(n) => get(n),
            Source::MeanOf(a, b) => 0.5 * (get(a) + get(b)),
            Source::Zero => 0.0,
        };
    }
}

/// Swaps every left/right pair of `w` in place ([`ARKIT_MIRROR`]): the weights of the subject's
/// mirror image, `eyeBlinkLeft` taking the right eye's value, `jawLeft` the jaw's rightward one.
pub fn mirror_arkit(w: &mut [f32; 52]) {
    let src = *w;
    for (o, &j) in w.iter_mut().zip(&ARKIT_MIRROR) {
        *o = src[j];
    }
}

/// The seven VRM presets ([`VRM_PRESET_NAMES`]) from the ARKit weights as sent, each in [0, 1]:
///
/// - `Blink_L` = `eyeBlinkLeft`, `Blink_R` = `eyeBlinkRight`. VRM's left is the avatar's own
///   (its `leftEye` bone's side), as ARKit's is the face's own: the same side, unswapped.
/// - The vowels from the mouth's opening `open` = `jawOpen`, its spread `wide` = the larger of
///   the mean of `mouthStretch` and the mean of `mouthSmile`, and its rounding `round` = the
///   larger of `mouthFunnel` and `mouthPucker`:
///   - `A` (open, unrounded, unspread) = `open (1 - round) (1 - wide)`,
///   - `E` (open and spread) = `open (1 - round) wide`,
///   - `I` (spread, nearly closed) = `(1 - open) (1 - round) wide`,
///   - `O` (open rounded lips) = `mouthFunnel`,
///   - `U` (closed rounded lips) = `mouthPucker`.
pub fn vrm_presets(arkit: &[f32; 52]) -> [(&'static str, f32); 7] {
    let w = |i: usize| unit(arkit[i]);
    let mean = |[a, b]: [usize; 2]| 0.5 * (w(a) + w(b));
    let open = w(JAW_OPEN);
    let wide = mean(MOUTH_STRETCH).max(mean(MOUTH_SMILE));
    let round = w(MOUTH_FUNNEL).max(w(MOUTH_PUCKER));
    let values = [
        w(EYE_BLINK_LEFT),
        w(EYE_BLINK_RIGHT),
        open * (1.0 - round) * (1.0 - wide),
        (1.0 - open) * (1.0 - round) * wide,
        w(MOUTH_PUCKER),
        open * (1.0 - round) * wide,
        w(MOUTH_FUNNEL),
    ];
    let mut out = [("", 0.0); 7];
    for ((o, name), v) in out.iter_mut().zip(VRM_PRESET_NAMES).zip(values) {
        *o = (name, v);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model;
    use glam::Vec3;

    /// The ARKit name an ICT name becomes by the naming rule alone (`_L` -> `Left`).
    fn arkit_of(ict: &str) -> String {
        if let Some(stem) = ict.strip_suffix("_L") {
            format!("{stem}Left")
        } else if let Some(stem) = ict.strip_suffix("_R") {
            format!("{stem}Right")
        } else {
            ict.to_string()
        }
    }

    #[test]
    fn the_model_has_exactly_the_ict_names() {
        let m = model::embedded().unwrap();
        assert_eq!(m.expression_names, ICT_NAMES);
    }

    #[test]
    fn every_source_follows_the_naming_rule_and_uses_each_ict_name_once() {
        let mut used = Vec::new();
        for (name, src) in ARKIT_NAMES.iter().zip(&ARKIT_SOURCES) {
            match *src {
                Source::Ict(n) => {
                    assert_eq!(arkit_of(n), *name);
                    used.push(n);
                }
                Source::MeanOf(a, b) => {
                    assert_eq!(format!("{name}_L"), a);
                    assert_eq!(format!("{name}_R"), b);
                    used.extend([a, b]);
                }
                Source::Zero => assert_eq!(*name, "tongueOut"),
            }
        }
        used.sort_unstable();
        let mut all = ICT_NAMES.to_vec();
        all.sort_unstable();
        assert_eq!(used, all);
        let mut names = ARKIT_NAMES.to_vec();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), 52);
    }

    #[test]
    fn the_mirror_swaps_left_and_right_names_only() {
        for (i, &j) in ARKIT_MIRROR.iter().enumerate() {
            let swapped = ARKIT_NAMES[i]
                .replace("Left", "\u{0}")
                .replace("Right", "Left")
                .replace('\u{0}', "Right");
            assert_eq!(ARKIT_NAMES[j], swapped, "partner of {}", ARKIT_NAMES[i]);
            assert_eq!(ARKIT_MIRROR[j], i);
        }
    }

    #[test]
    fn the_preset_indices_name_what_they_say() {
        assert_eq!(ARKIT_NAMES[EYE_BLINK_LEFT], "eyeBlinkLeft");
        assert_eq!(ARKIT_NAMES[EYE_BLINK_RIGHT], "eyeBlinkRight");
        assert_eq!(ARKIT_NAMES[JAW_OPEN], "jawOpen");
        assert_eq!(ARKIT_NAMES[MOUTH_FUNNEL], "mouthFunnel");
        assert_eq!(ARKIT_NAMES[MOUTH_PUCKER], "mouthPucker");
        assert_eq!(
            MOUTH_SMILE.map(|i| ARKIT_NAMES[i]),
            ["mouthSmileLeft", "mouthSmileRight"]
        );
        assert_eq!(
            MOUTH_STRETCH.map(|i| ARKIT_NAMES[i]),
            ["mouthStretchLeft", "mouthStretchRight"]
        );
    }

    /// The mean displacement-weighted x of a mode's moving vertices, model cm (+x: the
    /// subject's left).
    fn side_of(m: &model::FaceModel, name: &str) -> (f32, f32) {
        let j = m.expression_index(name).unwrap();
        let (mut at, mut moved, mut total) = (0.0, Vec3::ZERO, 0.0);
        for (v, d) in m.mean.iter().zip(&m.expression[j]) {
            let w = d.length();
            at += w * v.x;
            moved += *d;
            total += w;
        }
        (at / total, moved.x / total)
    }

    #[test]
    fn the_models_left_shapes_are_on_and_toward_the_subjects_left() {
        // The premise of the unswapped mapping: `_L` shapes move the +x (subject's left) side
        // of the face, and jawLeft/mouthLeft move toward +x.
        let m = model::embedded().unwrap();
        for name in ["eyeBlink_L", "mouthSmile_L", "browOuterUp_L", "cheekPuff_L"] {
            let (at, _) = side_of(&m, name);
            let (at_r, _) = side_of(&m, &name.replace("_L", "_R"));
            assert!(
                at > 0.5 && at_r < -0.5,
                "{name}: at x = {at} cm, its _R at {at_r}"
            );
        }
        for name in ["jawLeft", "mouthLeft"] {
            let (_, toward) = side_of(&m, name);
            let (_, toward_r) = side_of(&m, &name.replace("Left", "Right"));
            assert!(toward > 0.0 && toward_r < 0.0, "{name} moves x by {toward}");
        }
    }

    #[test]
    fn weights_follow_the_sources_and_are_clamped() {
        let mut expr: BTreeMap<String, f32> = ICT_NAMES
            .iter()
            .enumerate()
            .map(|(i, n)| (n.to_string(), i as f32 / 60.0))
            .collect();
        expr.insert("jawOpen".into(), 1.7);
        expr.insert("mouthClose".into(), -0.2);
        expr.insert("mouthPucker".into(), f32::NAN);
        expr.remove("noseSneer_R");
        let mut w = [9.0; 52];
        arkit_weights(&expr, &mut w);
        let at = |n: &str| w[arkit_index(n).unwrap()];
        assert_eq!(at("eyeBlinkLeft"), expr["eyeBlink_L"]);
        assert_eq!(at("mouthUpperUpRight"), expr["mouthUpperUp_R"]);
        assert_eq!(at("jawOpen"), 1.0);
        assert_eq!(at("mouthClose"), 0.0);
        assert_eq!(at("mouthPucker"), 0.0);
        assert_eq!(at("noseSneerRight"), 0.0);
        assert_eq!(
            at("browInnerUp"),
            0.5 * (expr["browInnerUp_L"] + expr["browInnerUp_R"])
        );
        assert_eq!(
            at("cheekPuff"),
            0.5 * (expr["cheekPuff_L"] + expr["cheekPuff_R"])
        );
        assert_eq!(at("tongueOut"), 0.0);
        let mut mirrored = w;
        mirror_arkit(&mut mirrored);
        assert_eq!(
            mirrored[arkit_index("eyeBlinkLeft").unwrap()],
            at("eyeBlinkRight")
        );
        assert_eq!(mirrored[arkit_index("jawLeft").unwrap()], at("jawRight"));
        assert_eq!(mirrored[arkit_index("jawOpen").unwrap()], at("jawOpen"));
    }

    #[test]
    fn presets_read_the_mouth_and_the_blinks() {
        let preset = |set: &[(&str, f32)]| {
            let mut w = [0.0; 52];
            for &(n, v) in set {
                w[arkit_index(n).unwrap()] = v;
            }
            vrm_presets(&w).map(|(_, v)| v)
        };
        // [Blink_L, Blink_R, A, I, U, E, O]
        assert_eq!(preset(&[]), [0.0; 7]);
        assert_eq!(
            preset(&[("eyeBlinkLeft", 0.8), ("eyeBlinkRight", 0.3)]),
            [0.8, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0]
        );
        assert_eq!(
            preset(&[("jawOpen", 1.0)]),
            [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]
        );
        assert_eq!(
            preset(&[("mouthStretchLeft", 1.0), ("mouthStretchRight", 1.0)]),
            [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
        );
        assert_eq!(
            preset(&[
                ("jawOpen", 0.5),
                ("mouthSmileLeft", 1.0),
                ("mouthSmileRight", 1.0)
            ]),
            [0.0, 0.0, 0.0, 0.5, 0.0, 0.5, 0.0]
        );
        let rounded = preset(&[("jawOpen", 0.5), ("mouthFunnel", 0.6)]);
        let want = [0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.6];
        for (got, want) in rounded.iter().zip(want) {
            assert!((got - want).abs() < 1e-6, "{rounded:?}");
        }
        assert_eq!(
            preset(&[("mouthPucker", 0.9)]),
            [0.0, 0.0, 0.0, 0.0, 0.9, 0.0, 0.0]
        );
        assert_eq!(vrm_presets(&[0.0; 52]).map(|(n, _)| n), VRM_PRESET_NAMES);
        for v in vrm_presets(&[1.0; 52]).map(|(_, v)| v) {
            assert!((0.0..=1.0).contains(&v));
        }
    }
}

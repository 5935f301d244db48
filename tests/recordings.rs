//! The shipped synthetic recordings are exactly what `facetrack synth` makes from this checkout.
use std::path::PathBuf;
use std::process::Command;

fn check(preset: &str, frames: &str, seed: &str, extra: &[&str]) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("recordings");
    let name = format!("synth_{preset}_s{seed}");
    let dir = std::env::temp_dir().join(format!("ft-rec-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (avi, gt) = (dir.join("x.avi"), dir.join("x.gt.jsonl"));
    let out = Command::new(env!("CARGO_BIN_EXE_facetrack"))
        .args([
            "synth", "--preset", preset, "--frames", frames, "--seed", seed,
        ])
        .args(extra)
        .args(["--out", avi.to_str().unwrap(), "--gt", gt.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for (made, shipped) in [
        (avi, root.join(format!("{name}.mjpeg.avi"))),
        (gt, root.join(format!("{name}.gt.jsonl"))),
    ] {
        let a = std::fs::read(&made).unwrap();
        let b = std::fs::read(&shipped).unwrap_or_else(|e| panic!("{}: {e}", shipped.display()));
        assert!(
            a == b,
            "{} differs from a fresh `facetrack synth` ({} vs {} bytes): regenerate it (recordings/README.md)",
            shipped.display(),
            b.len(),
            a.len()
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn pose_clip_is_reproducible() {
    check("pose", "90", "7001", &[]);
}

#[test]
fn easy_clip_is_reproducible() {
    check("easy", "90", "7002", &[]);
}

#[test]
fn still_clip_is_reproducible() {
    check("still", "30", "7003", &["--noise", "0.02"]);
}

#[test]
fn hard_clip_is_reproducible() {
    check("hard", "90", "7004", &[]);
}

//! What `track` and `fit` hand to other tools, through the real command: `--smooth`,
//! `--calibrate-neutral`, `--csv`, `--vmc` and `--osf` on loopback, `fit` on a folder.
mod common;
use common::recording;
use facetrack::eval::{follow, score_track};
use facetrack::output::record::FrameRecord;
use std::path::{Path, PathBuf};
use std::process::Command;

fn facetrack(args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_facetrack"))
        .args(args)
        .output()
        .expect("run facetrack");
    assert!(
        out.status.success(),
        "facetrack {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ft-interop-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn read_records(path: &Path) -> Vec<FrameRecord> {
    facetrack::eval::read_records(path).expect("records")
}

fn truth(clip: &str) -> Vec<FrameRecord> {
    read_records(Path::new(
        &recording(clip).replace(".mjpeg.avi", ".gt.jsonl"),
    ))
}

/// Tracks a shipped clip with `extra` flags, returning its records.
fn track(clip: &str, tag: &str, extra: &[&str]) -> Vec<FrameRecord> {
    let out = tmp(&format!("{tag}.jsonl"));
    let input = recording(clip);
    let mut args = vec!["track", input.as_str(), "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    facetrack(&args);
    read_records(&out)
}

/// The floors for `--smooth one-euro` (its defaults) against the ground truth of the
/// shipped clips: the still clip's jitter at least halved, the pose clip's lag at most one
/// frame.
#[test]
fn smoothing_halves_the_still_jitter_and_keeps_up_with_the_pose_clip() {
    let still = "synth_still_s7003.mjpeg.avi";
    let raw = score_track(&track(still, "still-raw", &[]), &truth(still)).jitter_deg;
    let smoothed = score_track(
        &track(still, "still-smooth", &["--smooth", "one-euro"]),
        &truth(still),
    )
    .jitter_deg;
    assert!(
        smoothed <= 0.5 * raw,
        "still jitter {raw:.3} -> {smoothed:.3} deg: not halved"
    );
    let pose = "synth_pose_s7001.mjpeg.avi";
    let recs = track(pose, "pose-smooth", &["--smooth", "one-euro"]);
    let (slope, lag) = follow(&recs, &truth(pose));
    assert!(lag.abs() <= 1, "lag {lag} frames (slope {slope:.2})");
    assert!((0.8..=1.2).contains(&slope), "slope {slope:.2}");
}

#[test]
fn a_bad_smooth_filter_is_refused_naming_what_is_expected() {
    let out = Command::new(env!("CARGO_BIN_EXE_facetrack"))
        .args(["track", "--smooth", "kalman", "--out", "/dev/null"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("one-euro:MIN_CUTOFF,BETA"), "{err}");
}

/// The calibration frames are the first half second of tracking, flagged; every later tracked
/// record's `expression_calibrated` is its raw weight rescaled against the median of those
/// frames' weights; the raw weights stay.
#[test]
fn the_neutral_calibration_is_the_median_of_the_first_tracked_frames() {
    let recs = track(
        "synth_easy_s7002.mjpeg.avi",
        "calibrated",
        &["--calibrate-neutral", "0.5"],
    );
    let tracked =
        |r: &&FrameRecord| r.fit.as_ref().and_then(|f| f.state.as_deref()) == Some("tracking");
    let first_t = recs.iter().find(tracked).expect("a tracked frame").t;
    let calib: Vec<&FrameRecord> = recs.iter().filter(|r| r.neutral_calibration).collect();
    assert!(!calib.is_empty());
    for r in &recs {
        let inside = tracked(&r) && r.t - first_t < 0.5;
        assert_eq!(r.neutral_calibration, inside, "frame {}", r.frame);
    }
    let names: Vec<String> = calib[0]
        .expression
        .as_ref()
        .unwrap()
        .keys()
        .cloned()
        .collect();
    let rest = |name: &str| {
        let mut v: Vec<f32> = calib
            .iter()
            .map(|r| r.expression.as_ref().unwrap()[name])
            .collect();
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    let later: Vec<&FrameRecord> = recs
        .iter()
        .filter(|r| tracked(r) && !r.neutral_calibration)
        .collect();
    assert!(later.len() > 30);
    let mut moved = 0;
    for r in &later {
        let cal = r
            .expression_calibrated
            .as_ref()
            .expect("calibrated weights");
        for n in &names {
            let (w, c) = (r.expression.as_ref().unwrap()[n], cal[n]);
            let want = facetrack::output::neutral::calibrated(w, rest(n));
            assert!(
                (c - want).abs() < 1e-6,
                "frame {} {n}: {c} for {want}",
                r.frame
            );
            moved += usize::from((c - w).abs() > 1e-3);
        }
    }
    assert!(moved > 0, "the calibration changed no weight");
}

/// `--csv`: the documented header, one row per JSON record, the same values.
#[test]
fn csv_rows_are_the_json_records() {
    let csv_path = tmp("records.csv");
    let recs = track(
        "synth_pose_s7001.mjpeg.avi",
        "csv",
        &["--csv", csv_path.to_str().unwrap()],
    );
    let m = facetrack::model::embedded().unwrap();
    let mut rd = csv::Reader::from_path(&csv_path).unwrap();
    let header: Vec<String> = rd.headers().unwrap().iter().map(str::to_string).collect();
    assert_eq!(header, facetrack::output::csv::header(&m.expression_names));
    assert_eq!(
        &header[..6],
        ["frame", "t", "state", "confidence", "residual", "yaw_deg"]
    );
    assert!(header.contains(&"jawOpen".to_string()) && header.contains(&"lm67_y".to_string()));
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let rows: Vec<csv::StringRecord> = rd.records().map(|r| r.unwrap()).collect();
    assert_eq!(rows.len(), recs.len());
    let num = |row: &csv::StringRecord, name: &str| row[col(name)].parse::<f64>().ok();
    for (row, rec) in rows.iter().zip(&recs) {
        assert_eq!(num(row, "frame"), Some(rec.frame as f64));
        assert_eq!(
            num(row, "yaw_deg"),
            rec.pose.as_ref().map(|p| p.euler_deg.yaw as f64)
        );
        assert_eq!(
            num(row, "jawOpen"),
            rec.expression.as_ref().map(|e| e["jawOpen"] as f64)
        );
        assert_eq!(
            num(row, "lm30_x"),
            rec.landmarks68_px.as_ref().map(|l| l[30][0] as f64)
        );
        assert_eq!(num(row, "r12"), rec.pose.as_ref().map(|p| p.r[1][2] as f64));
    }
}

/// `fit DIR --out`: one record per image in name order, each naming its image; a file that is
/// not an image gets a record with its error, the others are fitted, and the exit code is 1.
#[test]
fn fit_on_a_folder_fits_every_image_and_reports_the_bad_one() {
    let dir = tmp("folder");
    std::fs::create_dir_all(&dir).unwrap();
    let clip = recording("synth_pose_s7001.mjpeg.avi");
    let mut avi = facetrack::capture::avi::AviReader::open(Path::new(&clip)).unwrap();
    let (mut jpeg, mut rgb) = (Vec::new(), Vec::new());
    for (k, name) in [(0, "b_frame0.png"), (45, "a_frame45.jpg")] {
        avi.read_frame(k, &mut jpeg).unwrap();
        let (w, h) = facetrack::capture::avi::decode_jpeg_rgb8(&jpeg, &mut rgb).unwrap();
        image::save_buffer(dir.join(name), &rgb, w, h, image::ExtendedColorType::Rgb8).unwrap();
    }
    std::fs::write(dir.join("c_broken.png"), b"not a picture").unwrap();
    std::fs::write(dir.join("notes.txt"), b"not an image file name").unwrap();
    let out = tmp("folder.jsonl");
    let run = Command::new(env!("CARGO_BIN_EXE_facetrack"))
        .args(["fit", dir.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(1));
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        err.contains("c_broken.png") && err.contains("1 of 3 images"),
        "{err}"
    );
    let recs = read_records(&out);
    let names: Vec<_> = recs.iter().map(|r| r.image.clone().unwrap()).collect();
    assert_eq!(names, ["a_frame45.jpg", "b_frame0.png", "c_broken.png"]);
    let gt = truth("synth_pose_s7001.mjpeg.avi");
    for (r, k) in recs[..2].iter().zip([45, 0]) {
        let err = r.pose.unwrap().angle_to(&gt[k].pose.unwrap());
        assert!(err < 5.0, "{:?}: {err:.1} deg off", r.image);
        assert!(r.error.is_none());
    }
    assert!(recs[2].pose.is_none());
    assert!(recs[2].error.as_ref().unwrap().contains("c_broken.png"));
}

/// The progress bar: on a terminal (a pseudo-terminal by `script`), frames done and rate;
/// with `--quiet`, or with stderr not a terminal, nothing.
#[test]
fn the_progress_bar_shows_on_a_terminal_only() {
    let bin = env!("CARGO_BIN_EXE_facetrack");
    let clip = recording("synth_still_s7003.mjpeg.avi");
    let out = tmp("progress.jsonl");
    let run_in_terminal = |extra: &str| {
        let cmd = format!("{bin} track {clip} --out {} {extra}", out.display());
        let o = Command::new("script")
            .args(["-qec", &cmd, "/dev/null"])
            .output()
            .expect("script(1), from util-linux, runs the command on a pseudo-terminal");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let shown = run_in_terminal("");
    assert!(shown.contains("/30 frames"), "{shown}");
    assert!(shown.contains("left"), "no time left: {shown}");
    assert!(shown.contains("/s"), "no rate: {shown}");
    let quiet = run_in_terminal("--quiet");
    assert!(!quiet.contains("frames,"), "{quiet}");
    let piped = Command::new(bin)
        .args(["track", &clip, "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!String::from_utf8_lossy(&piped.stderr).contains("frames,"));
}

/// Binds a receiver on loopback and collects every datagram until `done` is set and the
/// socket has been quiet for a while.
fn receiver() -> (
    String,
    std::thread::JoinHandle<Vec<Vec<u8>>>,
    std::sync::Arc<std::sync::atomic::AtomicBool>,
) {
    use std::sync::atomic::{AtomicBool, Ordering};
    let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    socket
        .set_read_timeout(Some(std::time::Duration::from_millis(200)))
        .unwrap();
    let addr = socket.local_addr().unwrap().to_string();
    let done = std::sync::Arc::new(AtomicBool::new(false));
    let flag = done.clone();
    let handle = std::thread::spawn(move || {
        let mut got = Vec::new();
        let mut buf = vec![0u8; 65536];
        loop {
            match socket.recv(&mut buf) {
                Ok(n) => got.push(buf[..n].to_vec()),
                Err(_) if flag.load(Ordering::SeqCst) => break,
                Err(_) => {}
            }
        }
        got
    });
    (addr, handle, done)
}

/// `track --vmc --osf` on loopback, with the neutral calibration: one VMC bundle per record and
/// one OpenSeeFace packet per record with a face, each decoded and checked against the record
/// of its frame (the calibrated weights once there are any, the raw ones before).
#[test]
fn vmc_and_osf_send_the_records_of_the_same_frames() {
    use facetrack::output::{arkit, osf, vmc};
    use rosc::{OscPacket, OscType, decoder};
    let (vmc_addr, vmc_rx, vmc_done) = receiver();
    let (osf_addr, osf_rx, osf_done) = receiver();
    let recs = track(
        "synth_pose_s7001.mjpeg.avi",
        "net",
        &[
            "--vmc",
            &vmc_addr,
            "--osf",
            &osf_addr,
            "--calibrate-neutral",
            "0.5",
        ],
    );
    vmc_done.store(true, std::sync::atomic::Ordering::SeqCst);
    osf_done.store(true, std::sync::atomic::Ordering::SeqCst);
    let (bundles, packets) = (vmc_rx.join().unwrap(), osf_rx.join().unwrap());
    assert_eq!(bundles.len(), recs.len(), "one VMC bundle per record");
    let with_face: Vec<&FrameRecord> = recs.iter().filter(|r| r.pose.is_some()).collect();
    assert_eq!(packets.len(), with_face.len(), "one OSF packet per face");
    let mut calibrated_frames = 0;
    for (bytes, rec) in bundles.iter().zip(&recs) {
        let (_, packet) = decoder::decode_udp(bytes).unwrap();
        let OscPacket::Bundle(b) = packet else {
            panic!("frame {}: not a bundle", rec.frame)
        };
        let msgs: Vec<rosc::OscMessage> = b
            .content
            .into_iter()
            .map(|p| match p {
                OscPacket::Message(m) => m,
                OscPacket::Bundle(_) => panic!("nested bundle"),
            })
            .collect();
        let t = msgs.iter().find(|m| m.addr == "/VMC/Ext/T").unwrap();
        assert_eq!(t.args, [OscType::Float(rec.t as f32)]);
        let Some(pose) = vmc::tracked_pose(rec) else {
            assert_eq!(msgs.len(), 2, "frame {}: no face, OK and T only", rec.frame);
            continue;
        };
        let head = msgs.iter().find(|m| m.addr == "/VMC/Ext/Bone/Pos").unwrap();
        let f: Vec<f32> = head.args[1..]
            .iter()
            .map(|a| match a {
                OscType::Float(v) => *v,
                _ => panic!("not a float"),
            })
            .collect();
        let q = glam::Quat::from_xyzw(f[3], f[4], f[5], f[6]);
        let want = vmc::head_rotation_unity(pose.rotation(), false);
        assert!(
            q.angle_between(want) < 1e-3,
            "frame {}: {q} for {want}",
            rec.frame
        );
        let weights = rec
            .expression_calibrated
            .as_ref()
            .or(rec.expression.as_ref())
            .unwrap();
        calibrated_frames += usize::from(rec.expression_calibrated.is_some());
        let mut ar = [0.0f32; 52];
        arkit::arkit_weights(weights, &mut ar);
        let blends: Vec<(String, f32)> = msgs
            .iter()
            .filter(|m| m.addr == "/VMC/Ext/Blend/Val")
            .map(|m| match (&m.args[0], &m.args[1]) {
                (OscType::String(n), OscType::Float(v)) => (n.clone(), *v),
                _ => panic!("Blend/Val (s)(f)"),
            })
            .collect();
        assert_eq!(blends.len(), 52 + 7);
        for (k, name) in arkit::ARKIT_NAMES.iter().enumerate() {
            assert_eq!(&blends[k].0, name);
            assert_eq!(blends[k].1, ar[k], "frame {} {name}", rec.frame);
        }
        assert_eq!(msgs.last().unwrap().addr, "/VMC/Ext/Blend/Apply");
    }
    assert!(
        calibrated_frames > 30,
        "{calibrated_frames} frames sent calibrated weights"
    );
    for (bytes, rec) in packets.iter().zip(&with_face) {
        assert_eq!(bytes.len(), osf::OSF_PACKET_BYTES);
        let f32_at = |o: usize| f32::from_le_bytes(bytes[o..o + 4].try_into().unwrap());
        // After the f64 time: i32 face id, f32 width, f32 height.
        assert_eq!(i32::from_le_bytes(bytes[8..12].try_into().unwrap()), 0);
        assert_eq!(f32_at(12), rec.camera.width as f32);
        assert_eq!(f32_at(16), rec.camera.height as f32);
        // Points from byte 345: (image x, image y) per point, in OpenSeeFace's order.
        let lm = rec.landmarks68_px.as_ref().unwrap();
        for (k, &ibug) in osf::OSF_FROM_IBUG.iter().enumerate() {
            let (x, y) = (f32_at(345 + 8 * k), f32_at(349 + 8 * k));
            assert_eq!([x, y], lm[ibug], "frame {} point {k}", rec.frame);
        }
    }
}

/// With nobody listening, every record is still written and the run succeeds: sends do not
/// block and their failures are counted, not fatal.
#[test]
fn an_absent_receiver_does_not_stop_the_run() {
    // A port just released: nobody listens there.
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let addr = format!("127.0.0.1:{port}");
    let recs = track(
        "synth_still_s7003.mjpeg.avi",
        "absent",
        &["--vmc", &addr, "--osf", &addr],
    );
    assert_eq!(recs.len(), 30);
}

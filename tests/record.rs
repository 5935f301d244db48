//! `facetrack record` and `capture::record`: the pictures stored as they came, the timestamp
//! sidecar, a replay timed by it, malformed sidecars, damaged pictures, source errors, the stop
//! flag and Ctrl-C on the binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use facetrack::capture::avi::AviReader;
use facetrack::capture::record::{self, RecordEnd, RecordError, RecordOptions};
use facetrack::capture::{self, CaptureError, Frame, Source, SourceInfo};
use facetrack::output::avi::encode_jpeg_rgb8;

const BIN: &str = env!("CARGO_BIN_EXE_facetrack");
/// The shipped clip's frames (30 fps).
const SHIPPED_FRAMES: usize = 90;

fn shipped() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/synth_pose_s7001.mjpeg.avi")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

/// A fresh scratch folder for one test.
fn scratch(test: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("record")
        .join(test);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Every stored picture of an AVI, as stored.
fn jpegs(path: &Path) -> Vec<Vec<u8>> {
    let mut r = AviReader::open(path).unwrap_or_else(|e| panic!("{e}"));
    (0..r.frame_count())
        .map(|i| {
            let mut buf = Vec::new();
            r.read_frame(i, &mut buf).unwrap();
            buf
        })
        .collect()
}

/// The sidecar's lines as JSON, checked against the schema: `frame` counts from 0; returns `t`.
fn sidecar_times(path: &Path) -> Vec<f64> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .enumerate()
        .map(|(i, line)| {
            let v: serde_json::Value = serde_json::from_str(line)
                .unwrap_or_else(|e| panic!("{} line {}: {e}: {line}", path.display(), i + 1));
            assert_eq!(
                v["frame"].as_u64(),
                Some(i as u64),
                "line {}: {line}",
                i + 1
            );
            v["t"]
                .as_f64()
                .unwrap_or_else(|| panic!("line {}: no t: {line}", i + 1))
        })
        .collect()
}

fn write_sidecar(path: &Path, times: &[f64]) {
    let text: String = times
        .iter()
        .enumerate()
        .map(|(i, t)| format!("{{\"frame\": {i}, \"t\": {t}}}\n"))
        .collect();
    std::fs::write(path, text).unwrap();
}

fn facetrack(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Records the first `n` pictures of the shipped clip with the library.
fn record_shipped(out: &Path, n: u64) -> record::RecordSummary {
    let mut src = capture::open(s(&shipped())).unwrap();
    let options = RecordOptions {
        max_frames: Some(n),
        ..RecordOptions::default()
    };
    record::record(src.as_mut(), out, &AtomicBool::new(false), &options).unwrap()
}

#[test]
fn records_the_shipped_clip_byte_for_byte_with_its_timing() {
    let dir = scratch("shipped");
    let out = dir.join("copy.mjpeg.avi");
    let run = facetrack(&["record", s(&shipped()), s(&out)]);
    assert!(run.status.success(), "record failed: {}", stderr(&run));

    let (original, copy) = (jpegs(&shipped()), jpegs(&out));
    assert_eq!(original.len(), SHIPPED_FRAMES);
    assert_eq!(copy.len(), original.len(), "frame count");
    for (i, (a, b)) in original.iter().zip(&copy).enumerate() {
        assert!(a == b, "frame {i}: stored bytes differ from the source's");
    }
    let reader = AviReader::open(&out).unwrap();
    assert_eq!(reader.fps(), 30.0);
    assert_eq!((reader.width(), reader.height()), (640, 480));

    // The sidecar is named from OUT, one line per stored picture, times since the first.
    let times = sidecar_times(&dir.join("copy.ts.jsonl"));
    assert_eq!(times.len(), SHIPPED_FRAMES);
    assert_eq!(times[0], 0.0);
    let source = AviReader::open(&shipped()).unwrap();
    for k in 1..times.len() {
        let dt = times[k] - times[k - 1];
        let want = source.timestamp(k) - source.timestamp(k - 1);
        assert!(
            (dt - want).abs() < 1e-3 && (dt - 1.0 / 30.0).abs() < 1e-3,
            "interval {k}: {dt} s, expected {want} s"
        );
    }
    assert_eq!(
        record::read_timestamps(&dir.join("copy.ts.jsonl")).unwrap(),
        times
    );
}

#[test]
fn a_replay_takes_its_times_from_the_sidecar() {
    let dir = scratch("replay");
    let avi = dir.join("uneven.mjpeg.avi");
    let summary = record_shipped(&avi, 8);
    assert_eq!((summary.frames, summary.as_received), (8, 8));
    assert_eq!(summary.end, RecordEnd::FrameLimit);
    assert_eq!(summary.timestamps, dir.join("uneven.ts.jsonl"));
    // Times no constant rate gives: bursts and a long gap.
    let times = [0.0, 0.01, 0.25, 0.26, 0.9, 0.95, 1.6, 1.601];
    write_sidecar(&summary.timestamps, &times);

    // The source opened by `capture::open` (as `track` and `bench` open it) times by it.
    let stored = jpegs(&avi);
    let mut src = capture::open(s(&avi)).unwrap();
    let mut frame = Frame::empty();
    let mut k = 0;
    while src.read(&mut frame).unwrap() {
        assert_eq!(frame.seq, k as u64);
        assert_eq!(frame.stream_time_s, times[k], "frame {k}");
        assert!(
            frame.has_jpeg() && frame.jpeg == stored[k],
            "frame {k}: jpeg"
        );
        k += 1;
    }
    assert_eq!(k, times.len());

    // `record --realtime` paces by the same times (so it takes their span) and keeps them.
    let again = dir.join("again.mjpeg.avi");
    let t0 = Instant::now();
    let run = facetrack(&["record", "--realtime", s(&avi), s(&again)]);
    let took = t0.elapsed().as_secs_f64();
    assert!(run.status.success(), "record failed: {}", stderr(&run));
    assert!(took >= 1.6, "a paced recording of 1.6 s took {took:.3} s");
    let kept = sidecar_times(&dir.join("again.ts.jsonl"));
    assert_eq!(kept.len(), times.len());
    for (a, b) in kept.iter().zip(times) {
        assert!((a - b).abs() < 1e-9, "{kept:?} vs {times:?}");
    }

    // `track --realtime` feeds the pipeline the sidecar's times: its records carry them.
    let records = dir.join("track.jsonl");
    let run = facetrack(&["track", "--realtime", s(&avi), "--out", s(&records)]);
    assert!(run.status.success(), "track failed: {}", stderr(&run));
    let text = std::fs::read_to_string(&records).unwrap();
    let mut n = 0;
    for line in text.lines() {
        let r: serde_json::Value = serde_json::from_str(line).unwrap();
        let f = r["frame"].as_u64().unwrap() as usize;
        let t = r["t"].as_f64().unwrap();
        assert!(
            (t - times[f]).abs() < 1e-9,
            "record of frame {f}: t {t}, expected {}",
            times[f]
        );
        n += 1;
    }
    assert!(n > 0, "track wrote no record");
}

#[test]
fn a_malformed_sidecar_is_an_error_naming_it_and_the_line() {
    let dir = scratch("malformed");
    let avi = dir.join("bad.mjpeg.avi");
    let summary = record_shipped(&avi, 3);
    let sidecar = summary.timestamps;
    let open_err = || match capture::open(s(&avi)) {
        Ok(_) => panic!("{}: opened despite a malformed sidecar", avi.display()),
        Err(e) => e.to_string(),
    };

    std::fs::write(
        &sidecar,
        "{\"frame\": 0, \"t\": 0}\n{\"frame\": 1, \"t\": \"x\"}\n",
    )
    .unwrap();
    let msg = open_err();
    assert!(
        msg.contains(s(&sidecar)) && msg.contains("line 2"),
        "message lacks the sidecar or the line: {msg}"
    );
    // The command line says so too, with exit code 1.
    let run = facetrack(&["track", "--realtime", s(&avi)]);
    assert_eq!(run.status.code(), Some(1), "{}", stderr(&run));
    assert!(
        stderr(&run).contains(&format!("{}: line 2", sidecar.display())),
        "{}",
        stderr(&run)
    );

    std::fs::write(
        &sidecar,
        "{\"frame\": 0, \"t\": 0}\n{\"frame\": 1, \"t\": 0.1}\n{\"frame\": 2, \"t\": 0.05}\n",
    )
    .unwrap();
    let msg = open_err();
    assert!(msg.contains("line 3") && msg.contains("before"), "{msg}");
    std::fs::write(
        &sidecar,
        "{\"frame\": 0, \"t\": 0}\n{\"frame\": 5, \"t\": 0.1}\n",
    )
    .unwrap();
    assert!(open_err().contains("line 2"));
    std::fs::write(&sidecar, "not json\n").unwrap();
    assert!(open_err().contains("line 1: not JSON"));
}

#[test]
fn a_sidecar_of_another_length_is_used_where_it_matches() {
    let dir = scratch("length");
    let avi = dir.join("len.mjpeg.avi");
    let summary = record_shipped(&avi, 3);
    let times_of = |avi: &Path| {
        let mut src = capture::open(s(avi)).unwrap();
        let mut frame = Frame::empty();
        let mut t = Vec::new();
        while src.read(&mut frame).unwrap() {
            t.push(frame.stream_time_s);
        }
        t
    };
    // Short: the pictures past its end follow its last time at the file's rate.
    write_sidecar(&summary.timestamps, &[0.0, 0.5]);
    let t = times_of(&avi);
    assert_eq!(t.len(), 3);
    assert_eq!(&t[..2], &[0.0, 0.5]);
    assert!((t[2] - (0.5 + 1.0 / 30.0)).abs() < 1e-9, "{t:?}");
    // Long: its lines past the pictures are ignored.
    write_sidecar(&summary.timestamps, &[0.0, 0.2, 0.4, 0.6, 0.8]);
    assert_eq!(times_of(&avi), vec![0.0, 0.2, 0.4]);
    // None: the file's own time slots.
    std::fs::remove_file(&summary.timestamps).unwrap();
    assert_eq!(times_of(&avi), vec![0.0, 1.0 / 30.0, 2.0 / 30.0]);
}

/// A source that sets `stop` once it has delivered `after` frames of `inner`.
struct StopAfter<'a> {
    inner: Box<dyn Source>,
    stop: &'a AtomicBool,
    after: usize,
    delivered: usize,
}

impl Source for StopAfter<'_> {
    fn info(&self) -> &SourceInfo {
        self.inner.info()
    }

    fn read(&mut self, frame: &mut Frame) -> Result<bool, CaptureError> {
        let more = self.inner.read(frame)?;
        self.delivered += 1;
        if self.delivered >= self.after {
            self.stop.store(true, Ordering::Relaxed);
        }
        Ok(more)
    }
}

#[test]
fn the_stop_flag_ends_the_recording_with_a_finished_file() {
    let dir = scratch("stop");
    let out = dir.join("stopped.mjpeg.avi");
    let stop = AtomicBool::new(false);
    let mut src = StopAfter {
        inner: capture::open(s(&shipped())).unwrap(),
        stop: &stop,
        after: 5,
        delivered: 0,
    };
    let summary = record::record(&mut src, &out, &stop, &RecordOptions::default()).unwrap();
    assert_eq!((summary.frames, summary.end), (5, RecordEnd::Stopped));
    assert_eq!(jpegs(&out), jpegs(&shipped())[..5].to_vec());
    assert_eq!(sidecar_times(&summary.timestamps).len(), 5);

    // Raised before the start: a valid, empty recording.
    let empty = dir.join("empty.mjpeg.avi");
    let mut src = capture::open(s(&shipped())).unwrap();
    let summary = record::record(
        src.as_mut(),
        &empty,
        &AtomicBool::new(true),
        &RecordOptions::default(),
    )
    .unwrap();
    assert_eq!(summary.frames, 0);
    assert_eq!(AviReader::open(&empty).unwrap().frame_count(), 0);
}

#[cfg(target_os = "linux")]
#[test]
fn ctrl_c_finishes_the_recording() {
    let dir = scratch("sigint");
    let out = dir.join("session.mjpeg.avi");
    // Paced at 30 fps, the 90-frame clip takes 3 s: the interrupt comes in the middle.
    let mut child = Command::new(BIN)
        .args(["record", "--realtime", s(&shipped()), s(&out)])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The AVI's writer buffers 256 KiB: once that much is on disk, a dozen pictures are stored.
    let t0 = Instant::now();
    while std::fs::metadata(&out).map_or(0, |m| m.len()) < 256 << 10 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "record ended before it could be interrupted"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "record wrote nothing in 30 s"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(
        child.try_wait().unwrap().is_none(),
        "record ended before the interrupt"
    );
    // SAFETY: kill(2) on our own child's pid, which has not been waited for yet.
    let sent = unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    assert_eq!(sent, 0, "kill failed");
    let out_of_child = child.wait_with_output().unwrap();
    let log = stderr(&out_of_child);
    assert!(
        out_of_child.status.success(),
        "record after SIGINT: {:?}: {log}",
        out_of_child.status
    );
    assert!(log.contains("interrupted"), "{log}");

    let stored = jpegs(&out);
    let n = stored.len();
    assert!(
        n > 0 && n < SHIPPED_FRAMES,
        "{n} frames stored: the interrupt should have cut the recording"
    );
    assert_eq!(stored, jpegs(&shipped())[..n].to_vec());
    let times = sidecar_times(&dir.join("session.ts.jsonl"));
    assert_eq!(times.len(), n, "one sidecar line per stored picture");
    // And `track` reads it back.
    let mut src = capture::open(s(&out)).unwrap();
    assert_eq!(src.info().frames, Some(n));
    assert!(src.read(&mut Frame::empty()).unwrap());
}

/// Small RGB frames with a gradient, as a source without JPEG delivers them.
fn gradient(w: u32, h: u32, k: u32) -> Vec<u8> {
    (0..w * h)
        .flat_map(|i| {
            let (x, y) = (i % w, i / w);
            [(4 * x + k) as u8, (4 * y) as u8, 128]
        })
        .collect()
}

#[test]
fn pictures_without_jpeg_are_encoded() {
    let dir = scratch("encoded");
    let (w, h) = (64, 48);
    let frames: Vec<Vec<u8>> = (0..4).map(|k| gradient(w, h, 10 * k)).collect();
    let mut src = facetrack::eval::MemorySource::new("memory", w, h, 25.0, frames.clone());
    let out = dir.join("rgb.mjpeg.avi");
    let summary = record::record(
        &mut src,
        &out,
        &AtomicBool::new(false),
        &RecordOptions::default(),
    )
    .unwrap();
    assert_eq!(
        (summary.frames, summary.encoded, summary.as_received),
        (4, 4, 0)
    );
    assert_eq!(summary.end, RecordEnd::EndOfInput);
    assert_eq!(AviReader::open(&out).unwrap().fps(), 25.0);
    let times = sidecar_times(&summary.timestamps);
    for (k, t) in times.iter().enumerate() {
        assert!((t - k as f64 / 25.0).abs() < 1e-9, "{times:?}");
    }
    let mut replay = capture::open(s(&out)).unwrap();
    let mut frame = Frame::empty();
    for rgb in &frames {
        assert!(replay.read(&mut frame).unwrap());
        let err: f64 = rgb
            .iter()
            .zip(&frame.rgb)
            .map(|(&a, &b)| (f64::from(a) - f64::from(b)).abs())
            .sum::<f64>()
            / rgb.len() as f64;
        assert!(err < 3.0, "frame {}: mean error {err}", frame.seq);
    }
    assert!(!replay.read(&mut frame).unwrap());
}

/// What a scripted source delivers next.
enum Step {
    /// A picture received as this JPEG.
    Good(Vec<u8>),
    /// A damaged picture, with the bytes the source received (empty: none).
    Damaged(Vec<u8>),
    /// An error that ends the stream.
    Fail,
}

struct Scripted {
    info: SourceInfo,
    steps: std::vec::IntoIter<Step>,
    seq: u64,
}

impl Scripted {
    fn new(steps: Vec<Step>) -> Scripted {
        Scripted {
            info: SourceInfo {
                name: "scripted camera".into(),
                width: 16,
                height: 16,
                fps: Some(30.0),
                frames: None,
                live: true,
            },
            steps: steps.into_iter(),
            seq: 0,
        }
    }
}

impl Source for Scripted {
    fn info(&self) -> &SourceInfo {
        &self.info
    }

    fn read(&mut self, frame: &mut Frame) -> Result<bool, CaptureError> {
        let Some(step) = self.steps.next() else {
            return Ok(false);
        };
        let seq = self.seq;
        self.seq += 1;
        frame.seq = seq;
        frame.stream_time_s = seq as f64 * 0.04;
        frame.captured = Instant::now();
        (frame.width, frame.height) = (16, 16);
        frame.rgb = vec![100; 16 * 16 * 3];
        match step {
            Step::Good(jpeg) => {
                frame.jpeg = jpeg;
                Ok(true)
            }
            Step::Damaged(bytes) => {
                frame.jpeg = bytes;
                Err(CaptureError::BadPicture {
                    name: self.info.name.clone(),
                    index: seq,
                    reason: "damaged on purpose".into(),
                })
            }
            Step::Fail => Err(CaptureError::Frame {
                name: self.info.name.clone(),
                index: seq,
                reason: "unplugged on purpose".into(),
            }),
        }
    }
}

fn small_jpeg(k: u32) -> Vec<u8> {
    let mut out = Vec::new();
    encode_jpeg_rgb8(&gradient(16, 16, k), 16, 16, 90, &mut out).unwrap();
    out
}

#[test]
fn damaged_pictures_are_stored_as_they_came_or_skipped() {
    let dir = scratch("damaged");
    let damaged = vec![0xff, 0xd8, 0xff, 0xe0, 1, 2, 3];
    let script = || {
        vec![
            Step::Good(small_jpeg(0)),
            Step::Damaged(damaged.clone()),
            Step::Damaged(Vec::new()),
            Step::Good(small_jpeg(1)),
        ]
    };
    let out = dir.join("cam.mjpeg.avi");
    let summary = record::record(
        &mut Scripted::new(script()),
        &out,
        &AtomicBool::new(false),
        &RecordOptions::default(),
    )
    .unwrap();
    assert_eq!(
        (
            summary.frames,
            summary.as_received,
            summary.bad_stored,
            summary.bad_skipped
        ),
        (3, 3, 1, 1)
    );
    assert_eq!(
        jpegs(&out),
        vec![small_jpeg(0), damaged.clone(), small_jpeg(1)]
    );
    // The skipped picture leaves its gap in the times: 0, 1 and 3 frames in.
    let times = sidecar_times(&summary.timestamps);
    assert_eq!(times.len(), 3);
    for (t, want) in times.iter().zip([0.0, 0.04, 0.12]) {
        assert!((t - want).abs() < 1e-9, "{times:?}");
    }
    // The replay meets the damaged picture as the live tracker did.
    let mut replay = capture::open(s(&out)).unwrap();
    let mut frame = Frame::empty();
    assert!(replay.read(&mut frame).unwrap());
    let e = replay.read(&mut frame).unwrap_err();
    assert!(e.is_bad_picture(), "{e}");
    assert_eq!(
        frame.jpeg, damaged,
        "a damaged picture's bytes are handed out"
    );
    assert!(replay.read(&mut frame).unwrap());
    assert!(!replay.read(&mut frame).unwrap());

    // A source error ends the recording with an error naming the file, the files finished.
    let mut steps = script();
    steps.push(Step::Fail);
    steps.push(Step::Good(small_jpeg(2)));
    let out = dir.join("unplugged.mjpeg.avi");
    let err = record::record(
        &mut Scripted::new(steps),
        &out,
        &AtomicBool::new(false),
        &RecordOptions::default(),
    )
    .unwrap_err();
    assert!(
        matches!(err, RecordError::Source { frames: 3, .. }),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains(s(&out)) && msg.contains("kept") && msg.contains("unplugged on purpose"),
        "{msg}"
    );
    assert_eq!(jpegs(&out).len(), 3);
    assert_eq!(sidecar_times(&dir.join("unplugged.ts.jsonl")).len(), 3);
}

#[test]
fn limits_and_bad_outputs() {
    let dir = scratch("limits");
    let out = dir.join("ten.mjpeg.avi");
    let run = facetrack(&["record", "--frames", "10", s(&shipped()), s(&out)]);
    assert!(run.status.success(), "{}", stderr(&run));
    assert_eq!(jpegs(&out).len(), 10);
    // The pictures captured in the first half second: 0/30 .. 14/30.
    let run = facetrack(&["record", "--seconds", "0.5", s(&shipped()), s(&out)]);
    assert!(run.status.success(), "{}", stderr(&run));
    assert_eq!(jpegs(&out).len(), 15);
    assert_eq!(sidecar_times(&dir.join("ten.ts.jsonl")).len(), 15);

    let fails = |args: &[&str], parts: &[&str]| {
        let run = facetrack(args);
        assert_eq!(run.status.code(), Some(1), "{args:?}: {}", stderr(&run));
        for p in parts {
            assert!(
                stderr(&run).contains(p),
                "{args:?}: message lacks {p:?}: {}",
                stderr(&run)
            );
        }
    };
    let mp4 = dir.join("x.mp4");
    fails(&["record", s(&shipped()), s(&mp4)], &[s(&mp4), ".avi"]);
    assert!(!mp4.exists());
    fails(
        &["record", "--seconds", "0", s(&shipped()), s(&out)],
        &["--seconds 0"],
    );
    let missing = dir.join("missing.avi");
    let never = dir.join("never.mjpeg.avi");
    fails(&["record", s(&missing), s(&never)], &[s(&missing)]);
    assert!(!never.exists() && !dir.join("never.ts.jsonl").exists());

    // Never over the input (a copy: the shipped clip stays out of harm's way), nor its sidecar.
    let input = dir.join("input.mjpeg.avi");
    std::fs::copy(shipped(), &input).unwrap();
    fails(
        &["record", s(&input), s(&input)],
        &[s(&input), "input's own file"],
    );
    // Its sidecar's name is refused even before there is one.
    fails(
        &["record", s(&input), s(&dir.join("input.avi"))],
        &["input.ts.jsonl", "input's own timestamp sidecar"],
    );
    assert_eq!(jpegs(&input), jpegs(&shipped()));
    assert!(!dir.join("input.ts.jsonl").exists());
}

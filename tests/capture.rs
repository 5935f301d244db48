//! The frame sources behind `capture::open`: the shipped MJPEG AVIs, image folders, Y4M files,
//! ffmpeg-decoded files, and the errors for missing inputs, devices and features.
//!
//! The ffmpeg tests need `ffmpeg` and `ffprobe` (on PATH, or `FACETRACK_FFMPEG` /
//! `FACETRACK_FFPROBE`), some also the shared recordings (`FACETRACK_SHARED`, default
//! `../shared`): they are `#[ignore]`d with what they need, and fail without it when run with
//! `--ignored`.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::require_ffmpeg;
use facetrack::capture::avi::{AviReader, decode_jpeg_rgb8};
use facetrack::capture::{self, CaptureError, CaptureOptions, Frame, Source};

fn recordings() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings")
}

/// A file of the shared recordings (`recordings/` of [`common::shared`]), which must exist.
fn shared(file: &str) -> String {
    let p = common::shared_file(&format!("recordings/{file}"));
    p.to_str().expect("UTF-8 path").to_string()
}

/// A fresh scratch folder for one test.
fn scratch(test: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("capture")
        .join(test);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

fn ffmpeg(args: &[&str]) {
    require_ffmpeg();
    let out = Command::new(common::ffmpeg())
        .args(["-v", "error", "-y", "-nostdin"])
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "ffmpeg {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Every picture of an AVI decoded by AviReader directly.
fn avi_pictures(path: &Path) -> (AviReader, Vec<Vec<u8>>) {
    let mut r = AviReader::open(path).unwrap();
    let mut jpeg = Vec::new();
    let mut out = Vec::new();
    for i in 0..r.frame_count() {
        r.read_frame(i, &mut jpeg).unwrap();
        let mut rgb = Vec::new();
        let (w, h) = decode_jpeg_rgb8(&jpeg, &mut rgb).unwrap();
        assert_eq!((w, h), (r.width(), r.height()));
        out.push(rgb);
    }
    (r, out)
}

/// Reads a source to its end, checking the frame invariants and that the buffer is reused.
fn read_all(src: &mut dyn Source) -> Vec<Frame> {
    let mut frames = Vec::new();
    let mut frame = Frame::empty();
    let mut buffer: Option<*const u8> = None;
    while src
        .read(&mut frame)
        .unwrap_or_else(|e| panic!("{}: read failed: {e}", src.info().name))
    {
        let info = src.info();
        assert_eq!(frame.seq, frames.len() as u64, "seq counts stored pictures");
        assert_eq!((frame.width, frame.height), (info.width, info.height));
        assert_eq!(
            frame.rgb.len(),
            3 * frame.width as usize * frame.height as usize
        );
        // Same-size frames reuse the buffer: no allocation per frame after the first.
        let ptr = frame.rgb.as_ptr();
        assert_eq!(*buffer.get_or_insert(ptr), ptr, "frame buffer reallocated");
        frames.push(frame.clone());
    }
    // The end is sticky.
    assert!(!src.read(&mut frame).unwrap());
    frames
}

fn expect_err(result: Result<Box<dyn Source>, CaptureError>) -> String {
    match result {
        Ok(s) => panic!("{}: expected an error, the input opened", s.info().name),
        Err(e) => e.to_string(),
    }
}

fn assert_has(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "error message lacks {p:?}: {msg}");
    }
}

#[test]
fn shipped_avis_match_avi_reader() {
    let mut avis: Vec<PathBuf> = std::fs::read_dir(recordings())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "avi"))
        .collect();
    avis.sort();
    assert_eq!(avis.len(), 4, "expected the four shipped clips: {avis:?}");
    for path in &avis {
        let (reader, pictures) = avi_pictures(path);
        let mut src = capture::open(s(path)).unwrap();
        let info = src.info().clone();
        assert_eq!(info.name, s(path));
        assert_eq!((info.width, info.height), (reader.width(), reader.height()));
        assert_eq!(info.frames, Some(reader.frame_count()));
        assert_eq!(info.fps, Some(reader.fps()));
        assert!(!info.live);
        let frames = read_all(src.as_mut());
        assert_eq!(frames.len(), reader.frame_count(), "{}", path.display());
        for (i, (f, rgb)) in frames.iter().zip(&pictures).enumerate() {
            assert!(
                f.rgb == *rgb,
                "{}: frame {i} pixels differ from AviReader's",
                path.display()
            );
            assert_eq!(f.stream_time_s, reader.timestamp(i));
        }
    }
}

fn write_png(path: &Path, w: u32, h: u32, rgb: &[u8]) {
    image::save_buffer(path, rgb, w, h, image::ExtendedColorType::Rgb8).unwrap();
}

#[test]
fn image_folder_in_name_order() {
    let avi = recordings().join("synth_pose_s7001.mjpeg.avi");
    let (reader, pictures) = avi_pictures(&avi);
    let (w, h) = (reader.width(), reader.height());
    let dir = scratch("folder");
    let n = 6;
    // Written in reverse order, and with a file that is not an image, to check the sorting and
    // the filter; one gray PNG to check the conversion.
    for i in (0..n).rev() {
        write_png(&dir.join(format!("{i:04}.png")), w, h, &pictures[i]);
    }
    let gray: Vec<u8> = pictures[n].chunks_exact(3).map(|p| p[1]).collect();
    image::save_buffer(
        dir.join(format!("{n:04}.PNG")),
        &gray,
        w,
        h,
        image::ExtendedColorType::L8,
    )
    .unwrap();
    std::fs::write(dir.join("notes.txt"), "not an image").unwrap();

    let mut src = capture::open(s(&dir)).unwrap();
    assert_eq!(src.info().frames, Some(n + 1));
    assert_eq!((src.info().width, src.info().height), (w, h));
    assert_eq!(src.info().fps, None);
    let frames = read_all(src.as_mut());
    assert_eq!(frames.len(), n + 1);
    for i in 0..n {
        assert!(
            frames[i].rgb == pictures[i],
            "frame {i} differs from the PNG written"
        );
        assert!((frames[i].stream_time_s - i as f64 / 30.0).abs() < 1e-9);
    }
    let expanded: Vec<u8> = gray.iter().flat_map(|&g| [g, g, g]).collect();
    assert!(frames[n].rgb == expanded, "gray PNG not expanded to RGB");

    // A picture of another size is an error naming it.
    let odd = dir.join("0003.png");
    write_png(&odd, 320, 240, &pictures[3][..320 * 240 * 3]);
    let mut src = capture::open(s(&dir)).unwrap();
    let mut frame = Frame::empty();
    for _ in 0..3 {
        assert!(src.read(&mut frame).unwrap());
    }
    let msg = src.read(&mut frame).unwrap_err().to_string();
    assert_eq!(
        msg,
        format!(
            "{}: size 320x240, expected {w}x{h} like the first readable image",
            odd.display()
        )
    );

    // A folder without images.
    let empty = scratch("folder_empty");
    std::fs::write(empty.join("readme.md"), "x").unwrap();
    let msg = expect_err(capture::open(s(&empty)));
    assert_has(
        &msg,
        &[
            s(&empty),
            "no images in this folder (expected PNG, JPEG, PNM",
        ],
    );
}

/// An image folder may mix every format read (PNM, PNG, BMP, TIFF, WebP, JPEG), grey, 16-bit
/// and alpha: each becomes RGB8. A damaged image is a `BadPicture` naming it and its frame,
/// and the folder goes on with the next; a damaged first image does not stop it opening.
#[test]
fn image_folder_of_every_format_skips_a_damaged_image() {
    use image::codecs::pnm::{PnmEncoder, PnmSubtype, SampleEncoding};
    use image::{ExtendedColorType as C, ImageEncoder, ImageFormat as F};
    let avi = recordings().join("synth_pose_s7001.mjpeg.avi");
    let (reader, pictures) = avi_pictures(&avi);
    let (w, h) = (reader.width(), reader.height());
    let dir = scratch("folder_formats");
    let grey: Vec<u8> = pictures[0].chunks_exact(3).map(|p| p[1]).collect();
    PnmEncoder::new(std::fs::File::create(dir.join("0000.pgm")).unwrap())
        .with_subtype(PnmSubtype::Graymap(SampleEncoding::Binary))
        .write_image(&grey, w, h, C::L8)
        .unwrap();
    let deep: Vec<u8> = pictures[1]
        .iter()
        .flat_map(|&v| (v as u16 * 257).to_ne_bytes())
        .collect();
    let save = |name: &str, px: &[u8], color: C, format: F| {
        image::save_buffer_with_format(dir.join(name), px, w, h, color, format).unwrap();
    };
    save("0001.png", &deep, C::Rgb16, F::Png);
    save("0002.BMP", &pictures[2], C::Rgb8, F::Bmp);
    let rgba: Vec<u8> = pictures[3]
        .chunks_exact(3)
        .flat_map(|p| [p[0], p[1], p[2], 7])
        .collect();
    save("0003.tif", &rgba, C::Rgba8, F::Tiff);
    save("0004.webp", &pictures[4], C::Rgb8, F::WebP);
    // A JPEG damaged after its start marker.
    let mut bad = vec![0xFF, 0xD8, 0xFF, 0x01];
    bad.extend([0u8; 400]);
    std::fs::write(dir.join("0005.jpg"), &bad).unwrap();
    save("0006.pam", &pictures[6], C::Rgb8, F::Pnm); // PAM (P7)

    let mut src = capture::open(s(&dir)).unwrap();
    assert_eq!(src.info().frames, Some(7));
    assert_eq!((src.info().width, src.info().height), (w, h));
    let mut frame = Frame::empty();
    let expanded: Vec<u8> = grey.iter().flat_map(|&g| [g, g, g]).collect();
    for (i, want) in [
        &expanded,
        &pictures[1],
        &pictures[2],
        &pictures[3],
        &pictures[4],
    ]
    .into_iter()
    .enumerate()
    {
        assert!(src.read(&mut frame).unwrap(), "frame {i}");
        assert_eq!(frame.seq, i as u64);
        assert!(
            frame.rgb == *want,
            "frame {i}: pixels differ from those written"
        );
    }
    let e = src.read(&mut frame).unwrap_err();
    assert!(e.is_bad_picture(), "{e}");
    assert_has(
        &e.to_string(),
        &[
            s(&dir.join("0005.jpg")),
            ": frame 5: damaged or unreadable JPEG image: ",
        ],
    );
    assert!(src.read(&mut frame).unwrap());
    assert_eq!(frame.seq, 6);
    assert!(frame.rgb == pictures[6]);
    assert!(!src.read(&mut frame).unwrap());

    // A damaged first image: the size comes from the next, the first is skipped in its turn.
    std::fs::write(dir.join("0000.pgm"), b"P5 x").unwrap();
    let mut src = capture::open(s(&dir)).unwrap();
    assert_eq!((src.info().width, src.info().height), (w, h));
    let e = src.read(&mut frame).unwrap_err();
    assert!(e.is_bad_picture(), "{e}");
    assert_has(
        &e.to_string(),
        &[": frame 0: damaged or unreadable PNM image"],
    );
    assert!(src.read(&mut frame).unwrap());
    assert_eq!(frame.seq, 1);
}

/// BT.601 RGB -> YCbCr, limited (studio) or full range, rounded; the inverse of the reader's.
fn ycbcr(rgb: &[u8], full: bool) -> (u8, u8, u8) {
    let [r, g, b] = [rgb[0], rgb[1], rgb[2]].map(f64::from);
    let y = 0.299 * r + 0.587 * g + 0.114 * b;
    let cb = (b - y) / 1.772;
    let cr = (r - y) / 1.402;
    let (ys, cs, yo) = if full {
        (1.0, 1.0, 0.0)
    } else {
        (219.0 / 255.0, 224.0 / 255.0, 16.0)
    };
    let q = |v: f64| v.round().clamp(0.0, 255.0) as u8;
    (q(yo + ys * y), q(128.0 + cs * cb), q(128.0 + cs * cr))
}

/// A Y4M file of `frames` (RGB8 w x h), in 4:4:4 or 4:2:0 (taking the top-left pixel's chroma
/// of each 2x2 block), limited or full range.
fn write_y4m(
    path: &Path,
    header: &str,
    w: usize,
    h: usize,
    frames: &[Vec<u8>],
    c444: bool,
    full: bool,
) {
    let mut out = format!("{header}\n").into_bytes();
    for rgb in frames {
        out.extend_from_slice(b"FRAME\n");
        let px = |x: usize, y: usize| ycbcr(&rgb[3 * (y * w + x)..], full);
        out.extend(
            (0..h)
                .flat_map(|y| (0..w).map(move |x| (y, x)))
                .map(|(y, x)| px(x, y).0),
        );
        let (cw, ch, step) = if c444 {
            (w, h, 1)
        } else {
            (w.div_ceil(2), h.div_ceil(2), 2)
        };
        for plane in [1, 2] {
            for cy in 0..ch {
                for cx in 0..cw {
                    let (_, cb, cr) = px(cx * step, cy * step);
                    out.push(if plane == 1 { cb } else { cr });
                }
            }
        }
    }
    std::fs::write(path, out).unwrap();
}

#[test]
fn y4m_round_trip_and_errors() {
    let avi = recordings().join("synth_hard_s7004.mjpeg.avi");
    let (reader, pictures) = avi_pictures(&avi);
    let (w, h) = (reader.width() as usize, reader.height() as usize);
    let dir = scratch("y4m");
    // Natural pictures for 4:4:4; for 4:2:0 the same pictures with each 2x2 block given its
    // top-left pixel's colour, so that subsampling loses nothing and the test measures the
    // conversion alone.
    let full_res: Vec<Vec<u8>> = pictures[..4].to_vec();
    let blocky: Vec<Vec<u8>> = full_res
        .iter()
        .map(|rgb| {
            let mut out = rgb.clone();
            for y in 0..h {
                for x in 0..w {
                    let src = 3 * ((y & !1) * w + (x & !1));
                    out.copy_within(src..src + 3, 3 * (y * w + x));
                }
            }
            out
        })
        .collect();
    // Tolerance 2: Y and Cb/Cr are rounded to integers on writing (error <= 0.5 each); the
    // reader scales them by 255/219 ~ 1.16 (Y) and at most 1.772 * 255/224 ~ 2.02 (Cb into
    // blue), so a channel moves by at most 0.5 * (1.16 + 2.02) ~ 1.6, plus 0.5 for the reader's
    // own rounding: below 2.1, so at most 2 in integers (full range, gains 1 and 1.772: 1.9).
    let cases = [
        (
            "c444",
            format!("YUV4MPEG2 W{w} H{h} F25:1 Ip A1:1 C444"),
            &full_res,
            true,
            false,
            Some(25.0),
        ),
        (
            "c420",
            format!("YUV4MPEG2 W{w} H{h} F30000:1001 Ip"),
            &blocky,
            false,
            false,
            Some(30000.0 / 1001.0),
        ),
        (
            "full",
            format!("YUV4MPEG2 W{w} H{h} F0:0 C420mpeg2 XCOLORRANGE=FULL"),
            &blocky,
            false,
            true,
            None,
        ),
    ];
    for (tag, header, frames, c444, full, fps) in cases {
        let path = dir.join(format!("{tag}.y4m"));
        write_y4m(&path, &header, w, h, frames, c444, full);
        let mut src = capture::open(s(&path)).unwrap();
        assert_eq!(src.info().frames, Some(frames.len()), "{tag}");
        assert_eq!(src.info().fps, fps, "{tag}");
        let got = read_all(src.as_mut());
        assert_eq!(got.len(), frames.len(), "{tag}");
        let period = 1.0 / fps.unwrap_or(30.0);
        for (i, (f, want)) in got.iter().zip(frames.iter()).enumerate() {
            let worst = f
                .rgb
                .iter()
                .zip(want)
                .map(|(a, b)| a.abs_diff(*b))
                .max()
                .unwrap();
            assert!(worst <= 2, "{tag} frame {i}: channel off by {worst} (> 2)");
            assert!(
                (f.stream_time_s - i as f64 * period).abs() < 1e-9,
                "{tag} frame {i}"
            );
        }
    }

    // A truncated last frame: the earlier frames read, then an error naming file and frame.
    let path = dir.join("cut.y4m");
    write_y4m(
        &path,
        &format!("YUV4MPEG2 W{w} H{h} F30:1"),
        w,
        h,
        &blocky[..3],
        false,
        false,
    );
    let len = std::fs::metadata(&path).unwrap().len();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&path)
        .unwrap()
        .set_len(len - 1000)
        .unwrap();
    let mut src = capture::open(s(&path)).unwrap();
    assert_eq!(src.info().frames, None, "count of a defective file");
    let mut frame = Frame::empty();
    assert!(src.read(&mut frame).unwrap());
    assert!(src.read(&mut frame).unwrap());
    let msg = src.read(&mut frame).unwrap_err().to_string();
    assert_has(&msg, &[&format!("{}: frame 2: truncated", path.display())]);

    // Unsupported colour space, not a Y4M at all.
    let path = dir.join("x.y4m");
    std::fs::write(&path, "YUV4MPEG2 W4 H4 F30:1 C422\nFRAME\n").unwrap();
    assert_eq!(
        expect_err(capture::open(s(&path))),
        format!(
            "{}: unsupported colour space C422; expected 420, 420jpeg, 420mpeg2, 420paldv or 444",
            path.display()
        )
    );
    std::fs::write(&path, "RIFF....").unwrap();
    assert_has(
        &expect_err(capture::open(s(&path))),
        &[s(&path), "not a YUV4MPEG2 file"],
    );
}

#[test]
#[ignore = "needs ../shared and ffmpeg"]
fn ffmpeg_decodes_mp4_with_passthrough_count() {
    require_ffmpeg();
    let mp4 = shared("single_face.mp4");
    let mut src = capture::open(&mp4).unwrap();
    let info = src.info().clone();
    assert_eq!((info.width, info.height), (640, 360));
    assert_eq!(info.fps, Some(30.0));
    assert_eq!(info.frames, None);
    assert!(!info.live);
    let frames = read_all(src.as_mut());
    assert_eq!(frames.len(), 72);
    for (i, f) in frames.iter().enumerate() {
        assert!(
            (f.stream_time_s - i as f64 / 30.0).abs() < 1e-6,
            "frame {i}: {}",
            f.stream_time_s
        );
    }
    // Same pictures as the AVI conversion, up to its JPEG coding (this also catches a swapped
    // channel order or a flipped picture).
    let (_, pictures) = avi_pictures(Path::new(&shared("single_face.mjpeg.avi")));
    assert_eq!(pictures.len(), 72);
    for (i, (f, jpeg)) in frames.iter().zip(&pictures).enumerate() {
        let mean = f
            .rgb
            .iter()
            .zip(jpeg)
            .map(|(a, b)| f64::from(a.abs_diff(*b)))
            .sum::<f64>()
            / f.rgb.len() as f64;
        assert!(
            mean < 3.0,
            "frame {i}: mean abs difference {mean:.2} to the MJPEG AVI"
        );
    }

    // The header claims 98 pictures; 95 decode, and they are what counts.
    let mut src = capture::open(&shared("no_face.mp4")).unwrap();
    assert_eq!((src.info().width, src.info().height), (960, 540));
    assert_eq!(read_all(src.as_mut()).len(), 95);
}

#[test]
#[ignore = "needs ../shared and ffmpeg"]
fn ffmpeg_keeps_variable_frame_rate_timing() {
    require_ffmpeg();
    // The MediaPipe records carry the original's timestamps (variable rate: 30 then 24 fps).
    let text = std::fs::read_to_string(shared("mediapipe/face_noface.mediapipe.jsonl")).unwrap();
    let want: Vec<f64> = text
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["t"]
                .as_f64()
                .unwrap()
        })
        .collect();
    let mut src = capture::open(&shared("face_noface.mov")).unwrap();
    let frames = read_all(src.as_mut());
    assert_eq!(frames.len(), 169);
    assert_eq!(frames.len(), want.len());
    for (i, (f, t)) in frames.iter().zip(&want).enumerate() {
        assert!(
            (f.stream_time_s - t).abs() < 1e-5,
            "frame {i}: {} vs {t}",
            f.stream_time_s
        );
    }
}

#[test]
#[ignore = "needs ffmpeg"]
fn ffmpeg_handles_non_mjpeg_avi_and_rotation() {
    let dir = scratch("ffmpeg_made");
    let avi = dir.join("mpeg4.avi");
    let src_arg = "testsrc=size=64x48:rate=10";
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        src_arg,
        "-frames:v",
        "7",
        "-c:v",
        "mpeg4",
        s(&avi),
    ]);
    // Not MJPEG: AviReader refuses it, so open() hands it to ffmpeg.
    assert!(AviReader::open(&avi).is_err());
    let mut src = capture::open(s(&avi)).unwrap();
    assert_eq!(
        (src.info().width, src.info().height, src.info().frames),
        (64, 48, None)
    );
    assert_eq!(read_all(src.as_mut()).len(), 7);

    // A portrait phone video: rotation metadata turns the picture upright.
    let flat = dir.join("flat.mp4");
    let rotated = dir.join("rotated.mp4");
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        src_arg,
        "-frames:v",
        "5",
        "-c:v",
        "mpeg4",
        s(&flat),
    ]);
    ffmpeg(&[
        "-i",
        s(&flat),
        "-c",
        "copy",
        "-metadata:s:v:0",
        "rotate=90",
        s(&rotated),
    ]);
    let mut src = capture::open(s(&rotated)).unwrap();
    assert_eq!((src.info().width, src.info().height), (48, 64));
    assert_eq!(read_all(src.as_mut()).len(), 5);
}

/// A missing ffmpeg is reported as such, naming the input (ffmpeg is started before anything
/// reads the file, so any file stands in for a video).
#[test]
fn ffmpeg_missing_is_reported() {
    let dir = scratch("ffmpeg_missing");
    let stand_in = dir.join("clip.mp4");
    std::fs::write(&stand_in, "not read: ffmpeg is not found first").unwrap();
    let mp4 = s(&stand_in).to_string();
    let options = CaptureOptions {
        ffmpeg: PathBuf::from("/nonexistent"),
        ..CaptureOptions::from_env()
    };
    let msg = expect_err(capture::open_with(&mp4, &options));
    assert_has(&msg, &[&mp4, "ffmpeg not found", "install ffmpeg"]);
    let options = CaptureOptions {
        ffmpeg: PathBuf::from("facetrack-no-such-ffmpeg"),
        ..CaptureOptions::from_env()
    };
    let msg = expect_err(capture::open_with(&mp4, &options));
    assert_eq!(
        msg,
        format!("{mp4}: ffmpeg not found on PATH (needed to decode this file; install ffmpeg)")
    );
}

/// An executable shell script at `path`, runnable when this returns: a child that another
/// test's thread forked while the script's file was open for writing holds it open until that
/// child execs, and running the script meanwhile fails with ETXTBSY ("Text file busy"), so this
/// runs it once (output discarded) until that has passed.
fn write_script(path: &Path, text: &str) {
    std::fs::write(path, text).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755)).unwrap();
        const ETXTBSY: i32 = 26;
        for _ in 0..100 {
            let run = std::process::Command::new(path)
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null())
                .status();
            match run {
                Err(e) if e.raw_os_error() == Some(ETXTBSY) => {
                    std::thread::sleep(std::time::Duration::from_millis(10))
                }
                _ => return,
            }
        }
        panic!("{} stayed busy (ETXTBSY) for a second", path.display());
    }
}

/// An ffmpeg that dies after two pictures: the error names the file and carries its stderr.
/// Stand-ins for both programs (ffprobe reporting a 640x360 stream), so no ffmpeg is needed.
#[test]
fn ffmpeg_failing_mid_stream_is_reported() {
    let dir = scratch("ffmpeg_fails");
    let stand_in = dir.join("clip.mp4");
    std::fs::write(&stand_in, "not read: both programs are stand-ins").unwrap();
    let mp4 = s(&stand_in).to_string();
    let (fake_ffmpeg, fake_ffprobe) = (dir.join("fake-ffmpeg"), dir.join("fake-ffprobe"));
    let frame_bytes = 640 * 360 * 3;
    write_script(
        &fake_ffmpeg,
        &format!(
            "#!/bin/sh\nhead -c {} /dev/zero\necho '[h264 @ 0x1] [error] simulated decoding failure' >&2\nexit 1\n",
            2 * frame_bytes
        ),
    );
    write_script(
        &fake_ffprobe,
        "#!/bin/sh\necho '{\"streams\": [{\"width\": 640, \"height\": 360, \"avg_frame_rate\": \"30/1\"}]}'\n",
    );
    let options = CaptureOptions {
        ffmpeg: fake_ffmpeg,
        ffprobe: fake_ffprobe,
        ..CaptureOptions::from_env()
    };
    let mut src = capture::open_with(&mp4, &options).unwrap();
    assert_eq!((src.info().width, src.info().height), (640, 360));
    let mut frame = Frame::empty();
    assert!(src.read(&mut frame).unwrap());
    assert!(src.read(&mut frame).unwrap());
    let err = src.read(&mut frame).unwrap_err();
    assert!(matches!(err, CaptureError::ToolFailed { .. }), "{err:?}");
    assert_has(
        &err.to_string(),
        &[&mp4, "after 2 frames", "simulated decoding failure"],
    );
}

/// A file the real ffprobe cannot read.
#[test]
#[ignore = "needs ffmpeg"]
fn ffprobe_failing_on_a_non_video_is_reported() {
    require_ffmpeg();
    let dir = scratch("ffprobe_fails");
    let junk = dir.join("junk.mp4");
    std::fs::write(&junk, "this is not a video").unwrap();
    let msg = expect_err(capture::open(s(&junk)));
    assert_has(&msg, &[s(&junk), "ffprobe could not read it"]);
}

#[test]
fn missing_inputs_devices_and_features() {
    let missing = recordings().join("no_such_clip.mp4");
    let msg = expect_err(capture::open(s(&missing)));
    assert_has(&msg, &[s(&missing), "no such file or directory"]);

    assert_eq!(
        expect_err(capture::open("/dev/video99")),
        "/dev/video99: no such device"
    );
    // A device node that is not a camera.
    let msg = expect_err(capture::open("/dev/null"));
    assert_has(
        &msg,
        &["/dev/null: not a V4L2 video device", "expected a camera"],
    );

    let msg = expect_err(capture::open("camera:x"));
    assert_has(&msg, &["camera:x", "expected camera:N"]);

    #[cfg(not(feature = "nokhwa"))]
    {
        let msg = expect_err(capture::open("camera:0"));
        assert_has(&msg, &["camera:0", "--features nokhwa"]);
    }
    #[cfg(feature = "nokhwa")]
    {
        assert_eq!(
            expect_err(capture::open("camera:99")),
            "camera:99: no such device"
        );
    }

    assert_has(&expect_err(capture::open("")), &["no input named"]);
}

#[test]
fn sources_are_send() {
    fn send<T: Send>(_: &T) {}
    let src = capture::open(s(&recordings().join("synth_still_s7003.mjpeg.avi"))).unwrap();
    send(&src);
}

#[test]
fn a_recording_read_from_a_later_frame_keeps_its_frame_numbers() {
    let clip = recordings().join("synth_easy_s7002.mjpeg.avi");
    let all = read_all(&mut *capture::open(s(&clip)).unwrap());
    let mut later = capture::Skip::new(capture::open(s(&clip)).unwrap(), 30).unwrap();
    assert_eq!(later.info().frames, Some(all.len() - 30));
    let mut frame = Frame::empty();
    let mut seqs = Vec::new();
    while later.read(&mut frame).unwrap() {
        assert_eq!(
            frame.rgb, all[frame.seq as usize].rgb,
            "frame {}",
            frame.seq
        );
        seqs.push(frame.seq);
    }
    assert_eq!(seqs, (30..all.len() as u64).collect::<Vec<_>>());
    // At or past the end: refused, naming the file and its length.
    let e = capture::Skip::new(capture::open(s(&clip)).unwrap(), 90)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.starts_with(s(&clip)) && e.contains("has 90 frames"),
        "{e}"
    );
}

//! Recording against the real binary: the files are read by ffprobe, ffmpeg and GStreamer,
//! the frames compared with what HTTP serves for the same frame numbers; a kill -9 in the
//! middle, a full disk, a read-only filesystem, a removed directory and hostile requests.

mod common;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::{Value, json};

use camd::control::client::Client;
use common::control::{ControlRig, call, call_err};
use common::{PATIENCE, run_bounded};

const CAMD: &str = env!("CARGO_BIN_EXE_camd");

/// Frames recorded and of pre-trigger: the acceptance's 100 and 30 natively; fewer under qemu,
/// where the simulated camera runs at a tenth of the rate.
const FRAMES: u32 = if cfg!(target_arch = "arm") { 20 } else { 100 };
const PRE_TRIGGER: u32 = if cfg!(target_arch = "arm") { 6 } else { 30 };

/// camd with the roots `main` (and any others given) in a fresh directory.
fn rig(ports: &str, fps: f64, extra_roots: &[(&str, &Path)]) -> (ControlRig, tempfile::TempDir) {
    rig_with(ports, fps, extra_roots, "")
}

/// [`rig`] with further config sections.
fn rig_with(
    ports: &str,
    fps: f64,
    extra_roots: &[(&str, &Path)],
    extra_config: &str,
) -> (ControlRig, tempfile::TempDir) {
    let roots = tempfile::tempdir().expect("temporary directory");
    let main = roots.path().join("main");
    std::fs::create_dir(&main).expect("root");
    let mut config = format!(
        "[record]\ndefault_root = \"main\"\nfsync_clusters = 1\n[record.roots]\nmain = \"{}\"\n",
        main.display()
    );
    for (name, path) in extra_roots {
        config.push_str(&format!("{name} = \"{}\"\n", path.display()));
    }
    config.push_str(extra_config);
    let fps = common::sim_fps(fps).to_string();
    let rig = ControlRig::start(&["--ports", ports, "--fps", &fps], Some(&config));
    (rig, roots)
}

/// Waits for recording events until `done` says enough; returns them all.
fn events_until(events: &mut Client, mut done: impl FnMut(&[Value]) -> bool) -> Vec<Value> {
    let mut seen = Vec::new();
    let deadline = std::time::Instant::now() + PATIENCE * 3;
    while !done(&seen) {
        assert!(
            std::time::Instant::now() < deadline,
            "events so far: {seen:?}"
        );
        let event = events.next_message().expect("a recording event");
        if event["event"] == "record" {
            seen.push(event);
        }
    }
    seen
}

fn finished_ports(events: &[Value], kind: &str) -> BTreeSet<u64> {
    events
        .iter()
        .filter(|e| e["kind"] == kind)
        .filter_map(|e| e["port"].as_u64())
        .collect()
}

fn subscribe_record(rig: &ControlRig) -> Client {
    let mut client = rig.client();
    call(&mut client, "subscribe", json!({"events": ["record"]}));
    client
}

/// Waits, one frame at a time, until port `port` has compressed frame `frame` or a later one.
fn wait_frame(rig: &ControlRig, client: &mut Client, port: usize, frame: u32) {
    common::control::poll_per_frame(client, "a compressed frame", |_| {
        let newest = rig.http_get(&format!("/ports/{port}/meta")).json()["frame"].as_u64()?;
        (newest >= frame as u64).then_some(())
    });
}

fn ffprobe_frames(file: &Path) -> u64 {
    let (ok, out, err) = run_bounded(
        "ffprobe",
        &[
            "-v",
            "error",
            "-count_frames",
            "-select_streams",
            "v:0",
            "-show_entries",
            "stream=nb_read_frames",
            "-of",
            "csv=p=0",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([file.display().to_string()])
        .collect::<Vec<_>>(),
        None,
    );
    assert!(ok, "ffprobe {}: {err}", file.display());
    out.trim()
        .parse()
        .unwrap_or_else(|_| panic!("ffprobe said {out:?} ({err})"))
}

/// The packets' presentation times (s), by ffprobe.
fn ffprobe_times(file: &Path) -> Vec<f64> {
    let args: Vec<String> = [
        "-v",
        "error",
        "-select_streams",
        "v:0",
        "-show_entries",
        "packet=pts_time",
        "-of",
        "csv=p=0",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([file.display().to_string()])
    .collect();
    let (ok, out, err) = run_bounded("ffprobe", &args, None);
    assert!(ok, "ffprobe: {err}");
    out.lines().filter_map(|l| l.trim().parse().ok()).collect()
}

/// The JPEGs of a file as ffmpeg demuxes them (stream copy, one file per packet).
fn ffmpeg_frames(file: &Path, out: &Path) -> Vec<Vec<u8>> {
    std::fs::create_dir_all(out).expect("dir");
    let pattern = out.join("f%05d.jpg");
    let args: Vec<String> = vec![
        "-v".into(),
        "error".into(),
        "-i".into(),
        file.display().to_string(),
        "-c:v".into(),
        "copy".into(),
        "-f".into(),
        "image2".into(),
        pattern.display().to_string(),
    ];
    let (ok, _, err) = run_bounded("ffmpeg", &args, None);
    assert!(ok, "ffmpeg: {err}");
    let mut names: Vec<PathBuf> = std::fs::read_dir(out)
        .expect("read dir")
        .map(|e| e.expect("entry").path())
        .collect();
    names.sort();
    names
        .iter()
        .map(|p| std::fs::read(p).expect("frame"))
        .collect()
}

/// The frames of `start..start + count` that a port's status does not list as skipped (all
/// of them in an unloaded run).
fn expected_frames(start: u32, count: u32, port_status: &Value) -> Vec<u32> {
    let skipped: BTreeSet<u64> = port_status["skipped"]["frames"]
        .as_array()
        .expect("skipped frames")
        .iter()
        .filter_map(Value::as_u64)
        .collect();
    if !skipped.is_empty() {
        eprintln!("the compressor skipped {skipped:?} (machine load): checking the rest");
    }
    (start..start + count)
        .filter(|f| !skipped.contains(&(*f as u64)))
        .collect()
}

/// Frames GStreamer's `matroskademux ! jpegdec` decodes from a file.
fn gstreamer_frames(file: &Path) -> u64 {
    let args: Vec<String> = vec![
        "filesrc".into(),
        format!("location={}", file.display()),
        "!".into(),
        "matroskademux".into(),
        "!".into(),
        "jpegdec".into(),
        "!".into(),
        "fakesink".into(),
        "silent=false".into(),
        "-v".into(),
    ];
    let (ok, out, err) = run_bounded("gst-launch-1.0", &args, None);
    assert!(ok, "GStreamer: {err}");
    out.lines().filter(|l| l.contains("chain")).count() as u64
}

fn camd_record(args: &[&str]) -> (bool, String) {
    let out = Command::new(CAMD)
        .arg("record")
        .args(args)
        .output()
        .expect("run camd record");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn records_exactly_the_frames_asked_for_from_the_past() {
    let (rig, roots) = rig("4", 5.0, &[]);
    let mut client = rig.client();
    let mut events = subscribe_record(&rig);
    // 30 frames of pre-trigger must be in the ring first.
    wait_frame(&rig, &mut client, 0, PRE_TRIGGER + 10);
    let started = call(
        &mut client,
        "record_start",
        json!({"ports": [0, 1, 2, 3], "from": format!("-{PRE_TRIGGER}"), "frames": FRAMES, "dir": "exact"}),
    );
    let starts: Vec<u32> = started["ports"]
        .as_array()
        .expect("ports")
        .iter()
        .map(|p| p["start_frame"].as_u64().expect("start") as u32)
        .collect();
    let done = events_until(&mut events, |seen| {
        finished_ports(seen, "finished").len() == 4
    });
    assert!(finished_ports(&done, "failed").is_empty(), "{done:?}");
    let status = call(
        &mut client,
        "record_status",
        json!({"recording": started["recording"]}),
    );
    assert_eq!(status["state"], "finished", "{status}");
    let dir = roots.path().join("main/exact");
    let epoch_us = status["epoch_us"].as_u64().expect("epoch");
    for port in 0..4usize {
        let port_status = &status["ports"][port];
        assert_eq!(port_status["dropped"]["count"], 0, "{port_status}");
        // Exactly the frames asked for: all of them, unless the simulated compressor skipped
        // some under the machine's load — then exactly the others, and the skipped ones named.
        let expected = expected_frames(starts[port], FRAMES, port_status);
        let file = dir.join(format!("port{port}.mkv"));
        assert_eq!(
            ffprobe_frames(&file),
            expected.len() as u64,
            "{}",
            file.display()
        );
        let frames = ffmpeg_frames(&file, &roots.path().join(format!("out{port}")));
        assert_eq!(frames.len(), expected.len());
        let times = ffprobe_times(&file);
        assert_eq!(times.len(), expected.len());
        for (i, jpeg) in frames.iter().enumerate() {
            let expected = expected[i];
            let exif = common::exif::read(jpeg).expect("camd's Exif");
            assert_eq!((exif.port, exif.frame), (port, expected));
            let served = rig.http_get(&format!("/ports/{port}/img?frame={expected}"));
            assert_eq!(
                served.status, 200,
                "frame {expected} of port {port} left the ring"
            );
            assert!(
                served.body == *jpeg,
                "port {port} frame {expected} differs from /img (Exif {:?} there, {:?} here; {} vs {} bytes)",
                common::exif::read(&served.body),
                exif,
                served.body.len(),
                jpeg.len()
            );
            // The block time is the FPGA timestamp, counted from the recording's epoch.
            let meta = rig
                .http_get(&format!("/ports/{port}/meta?frame={expected}"))
                .json();
            let ts = meta["timestamp_us"].as_u64().expect("timestamp");
            let want = (ts - epoch_us) as f64 / 1e6;
            assert!(
                (times[i] - want).abs() < 2e-4,
                "frame {expected}: pts {} vs {want}",
                times[i]
            );
        }
        let decoded = gstreamer_frames(&file);
        assert_eq!(
            decoded,
            expected.len() as u64,
            "GStreamer decoded {decoded} frames of {}",
            file.display()
        );
        let (ok, text) = camd_record(&["check", &file.display().to_string()]);
        assert!(
            ok && text.contains("closed") && !text.contains("gaps"),
            "{text}"
        );
    }
}

#[test]
fn kill_9_leaves_a_file_that_plays_and_repairs() {
    let (mut rig, roots) = rig("1", 10.0, &[]);
    let mut client = rig.client();
    wait_frame(&rig, &mut client, 0, 3);
    // Started by camctl, as an operator would.
    let out = Command::new(env!("CARGO_BIN_EXE_camctl"))
        .args(["--socket", &rig.socket.display().to_string(), "--json"])
        .args(["record", "start", "--port", "0", "--dir", "killed"])
        .output()
        .expect("run camctl");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let started: Value = serde_json::from_slice(&out.stdout).expect("camctl --json");
    let id = started["recording"].clone();
    let written = common::control::poll_per_frame(&mut client, "15 frames recorded", |c| {
        let status = call(c, "record_status", json!({"recording": id}));
        let n = status["ports"][0]["frames_written"].as_u64()?;
        (n >= 15).then_some(n)
    });
    rig.camd.child.kill().expect("kill -9");
    rig.camd.child.wait().expect("reaped");
    let file = roots.path().join("main/killed/port0.mkv");
    // Every block written before the kill is in the file (each went out with its own write).
    let playable = ffprobe_frames(&file);
    assert!(
        playable >= written,
        "{playable} frames play, {written} were reported written"
    );
    assert_eq!(gstreamer_frames(&file), playable);
    // Cut inside its last block (as a power cut may leave it): both players still play every
    // complete block, and so many check finds.
    let cut = roots.path().join("cut.mkv");
    let bytes = std::fs::read(&file).expect("read");
    std::fs::write(&cut, &bytes[..bytes.len() - 5000]).expect("write");
    let (_, text) = camd_record(&["check", &cut.display().to_string()]);
    let blocks = ffprobe_frames(&cut);
    assert!(
        text.contains(&format!("{blocks} blocks")) && text.contains("cut-off"),
        "{text}"
    );
    assert_eq!(gstreamer_frames(&cut), blocks);
    let (ok, text) = camd_record(&["check", &file.display().to_string()]);
    assert!(!ok && text.contains("NOT closed"), "{text}");
    let (ok, text) = camd_record(&["check", "--repair", &file.display().to_string()]);
    assert!(ok && text.contains("repaired"), "{text}");
    assert!(text.contains(&format!("{playable} blocks")), "{text}");
    // Closed: ffprobe reads it without a warning, with its duration and every frame.
    let (ok, out, err) = run_bounded(
        "ffprobe",
        &[
            "-v".into(),
            "warning".into(),
            "-count_frames".into(),
            "-show_entries".into(),
            "stream=nb_read_frames:format=duration".into(),
            "-of".into(),
            "json".into(),
            file.display().to_string(),
        ],
        None,
    );
    assert!(ok && err.trim().is_empty(), "ffprobe warned: {err}");
    let probe: Value = serde_json::from_str(&out).expect("ffprobe json");
    assert_eq!(probe["streams"][0]["nb_read_frames"], playable.to_string());
    assert!(probe["format"]["duration"].as_str().is_some(), "{probe}");
    let (ok, text) = camd_record(&["check", &file.display().to_string()]);
    assert!(ok, "{text}");
}

/// A tmpfs of `size` at `dir` (`ro` for read-only), unmounted on drop; `None` without root.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, options: &str) -> Option<Tmpfs> {
        std::fs::create_dir_all(dir).expect("mount point");
        let status = Command::new("mount")
            .args([
                "-t",
                "tmpfs",
                "-o",
                options,
                "camd-record-test",
                &dir.display().to_string(),
            ])
            .status()
            .ok()?;
        status.success().then(|| Tmpfs(dir.to_owned()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_a_read_only_root_and_a_removed_directory_end_recordings_cleanly() {
    let scratch = tempfile::tempdir().expect("temporary directory");
    let small = scratch.path().join("small");
    let readonly = scratch.path().join("ro");
    let Some(small_fs) = Tmpfs::mount(&small, "size=1m") else {
        eprintln!("skipped: mounting a tmpfs needs root");
        return;
    };
    let ro_fs = Tmpfs::mount(&readonly, "ro,size=1m").expect("read-only tmpfs");
    let (rig, roots) = rig("1", 10.0, &[("small", &small), ("ro", &readonly)]);
    let mut client = rig.client();
    let mut events = subscribe_record(&rig);
    wait_frame(&rig, &mut client, 0, 3);

    // Disk full: the recording ends with a typed event; what was written plays.
    call(
        &mut client,
        "record_start",
        json!({"port": 0, "root": "small", "dir": "full"}),
    );
    let seen = events_until(&mut events, |seen| {
        seen.iter().any(|e| e["kind"] == "failed")
    });
    let failed = seen.iter().find(|e| e["kind"] == "failed").expect("failed");
    assert_eq!(failed["code"], "disk_full", "{failed}");
    let file = small.join("full/port0.mkv");
    let frames = ffprobe_frames(&file);
    assert!(
        frames > 0 && frames == failed["frames_written"].as_u64().unwrap(),
        "{failed}"
    );
    let (ok, text) = camd_record(&["check", &file.display().to_string()]);
    assert!(text.contains(&format!("{frames} blocks")), "{text} ({ok})");
    // camd is up and serving, and records on another root.
    assert_eq!(rig.http_get("/ports/0/img").status, 200);
    call(
        &mut client,
        "record_start",
        json!({"port": 0, "dir": "after", "frames": 5}),
    );
    events_until(&mut events, |seen| {
        seen.iter().any(|e| e["kind"] == "finished")
    });
    assert_eq!(
        ffprobe_frames(&roots.path().join("main/after/port0.mkv")),
        5
    );

    // A read-only root: refused at the start, nothing created.
    call_err(
        &mut client,
        "record_start",
        json!({"port": 0, "root": "ro", "dir": "x"}),
        "read_only_filesystem",
    );

    // The directory removed while recording: a typed event at the next cluster.
    call(
        &mut client,
        "record_start",
        json!({"port": 0, "dir": "doomed"}),
    );
    let dir = roots.path().join("main/doomed");
    common::control::poll_per_frame(&mut client, "the first frame written", |_| {
        dir.join("port0.mkv")
            .metadata()
            .ok()
            .filter(|m| m.len() > 1000)
    });
    std::fs::remove_dir_all(&dir).expect("remove the directory");
    let seen = events_until(&mut events, |seen| {
        seen.iter().any(|e| e["kind"] == "failed")
    });
    let failed = seen.iter().find(|e| e["kind"] == "failed").expect("failed");
    assert_eq!(failed["code"], "directory_removed", "{failed}");
    assert_eq!(rig.http_get("/api/v1/status").status, 200);
    drop((small_fs, ro_fs));
}

/// An ext4 image loop-mounted at a directory, so that it can be frozen (`fsfreeze`: every
/// write blocks until it is thawed); thawed and unmounted on drop. `None` without root.
struct FreezableFs(PathBuf);

impl FreezableFs {
    fn mount(image: &Path, dir: &Path) -> Option<FreezableFs> {
        std::fs::create_dir_all(dir).expect("mount point");
        let made = Command::new("truncate")
            .args(["-s", "64M", &image.display().to_string()])
            .status()
            .ok()?
            .success()
            && Command::new("mkfs.ext4")
                .args(["-q", "-F", &image.display().to_string()])
                .status()
                .ok()?
                .success();
        let mounted = made
            && Command::new("mount")
                .args([
                    "-o",
                    "loop",
                    &image.display().to_string(),
                    &dir.display().to_string(),
                ])
                .status()
                .ok()?
                .success();
        mounted.then(|| FreezableFs(dir.to_owned()))
    }

    fn freeze(&self, on: bool) {
        let flag = if on { "-f" } else { "-u" };
        let status = Command::new("fsfreeze")
            .args([flag, &self.0.display().to_string()])
            .status()
            .expect("fsfreeze");
        assert!(status.success(), "fsfreeze {flag}");
    }
}

impl Drop for FreezableFs {
    fn drop(&mut self) {
        let _ = Command::new("fsfreeze")
            .args(["-u", &self.0.display().to_string()])
            .status();
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_disk_that_stalls_costs_counted_dropped_frames_and_holds_up_nothing() {
    let scratch = tempfile::tempdir().expect("temporary directory");
    let slow = scratch.path().join("slow");
    let Some(fs) = FreezableFs::mount(&scratch.path().join("slow.img"), &slow) else {
        eprintln!("skipped: a loop-mounted ext4 needs root");
        return;
    };
    // A 1 MiB ring holds ≈ 15 frames: a writer stalled for longer loses frames to it.
    let (rig, _roots) = rig_with(
        "1",
        10.0,
        &[("slow", &slow)],
        "[sim]\ncircbuf_bytes = 1048576\n",
    );
    let mut client = rig.client();
    let mut events = subscribe_record(&rig);
    wait_frame(&rig, &mut client, 0, 3);
    let started = call(
        &mut client,
        "record_start",
        json!({"port": 0, "root": "slow", "dir": "stall"}),
    );
    let id = started["recording"].clone();
    common::control::poll_per_frame(&mut client, "3 frames recorded", |c| {
        let status = call(c, "record_status", json!({"recording": id}));
        (status["ports"][0]["frames_written"].as_u64()? >= 3).then_some(())
    });
    fs.freeze(true);
    // The disk takes nothing for 40 frames; camd goes on compressing and serving meanwhile.
    let frozen_at = common::control::frame_now(&mut client, 0);
    wait_frame(&rig, &mut client, 0, frozen_at + 40);
    assert_eq!(rig.http_get("/ports/0/img").status, 200);
    fs.freeze(false);
    let seen = events_until(&mut events, |seen| {
        seen.iter().any(|e| e["kind"] == "dropped")
    });
    let dropped = seen
        .iter()
        .find(|e| e["kind"] == "dropped")
        .expect("dropped");
    assert!(dropped["frame"].as_u64().is_some(), "{dropped}");
    let status = call(
        &mut client,
        "record_stop",
        json!({"recording": id, "wait": true}),
    );
    let port = &status["ports"][0];
    assert_eq!(port["state"], "finished", "{status}");
    let lost = port["dropped"]["count"].as_u64().expect("count");
    assert!(lost > 0, "{port}");
    // The file holds every frame written, and its gaps are exactly the frames reported
    // dropped or skipped.
    let file = slow.join("stall/port0.mkv");
    let written = port["frames_written"].as_u64().expect("written");
    assert_eq!(ffprobe_frames(&file), written);
    let (ok, text) = camd_record(&["check", "--json", &file.display().to_string()]);
    assert!(ok, "{text}");
    let report: Value = serde_json::from_str(text.trim()).expect("check --json");
    let gaps: BTreeSet<u64> = report["gaps"]
        .as_array()
        .expect("gaps")
        .iter()
        .flat_map(|g| g[0].as_u64().unwrap()..=g[1].as_u64().unwrap())
        .collect();
    let (first, last) = (
        report["first_frame"].as_u64().unwrap(),
        report["last_frame"].as_u64().unwrap(),
    );
    let reported: BTreeSet<u64> = ["dropped", "skipped"]
        .iter()
        .flat_map(|k| port[k]["frames"].as_array().expect("frames").iter())
        .filter_map(Value::as_u64)
        .filter(|f| (first..=last).contains(f))
        .collect();
    assert_eq!(gaps, reported, "{text} {port}");
    drop(fs);
}

/// Every path under `dir` (a listing to compare).
fn tree(dir: &Path) -> BTreeSet<PathBuf> {
    let mut out = BTreeSet::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).expect("read dir") {
            let entry = entry.expect("entry");
            let path = entry.path();
            if entry.file_type().expect("type").is_dir() {
                stack.push(path.clone());
            }
            out.insert(path);
        }
    }
    out
}

#[test]
fn hostile_record_requests_get_typed_errors_and_touch_nothing() {
    let (rig, roots) = rig("2", 10.0, &[]);
    let main = roots.path().join("main");
    let outside = roots.path().join("outside");
    std::fs::create_dir(&outside).expect("outside");
    std::os::unix::fs::symlink(&outside, main.join("link")).expect("symlink");
    std::os::unix::fs::symlink("/etc", main.join("etc")).expect("symlink");
    std::fs::write(main.join("file"), b"x").expect("file");
    std::fs::create_dir_all(main.join("taken")).expect("taken");
    std::fs::write(main.join("taken/port0.mkv"), b"mine").expect("existing recording");
    let mut client = rig.client();
    wait_frame(&rig, &mut client, 0, 5);
    let newest = rig.http_get("/ports/0/meta").json()["frame"]
        .as_u64()
        .expect("a frame") as u32;
    let before = tree(roots.path());
    let cases: Vec<(Value, &str)> = vec![
        (json!({"port": 0, "dir": "../escape"}), "path_not_allowed"),
        (
            json!({"port": 0, "dir": "a/../../escape"}),
            "path_not_allowed",
        ),
        (
            json!({"port": 0, "dir": "/tmp/elsewhere"}),
            "path_not_allowed",
        ),
        (json!({"port": 0, "dir": "./x"}), "path_not_allowed"),
        (json!({"port": 0, "dir": "a//b"}), "path_not_allowed"),
        (json!({"port": 0, "dir": "link"}), "path_not_allowed"),
        (json!({"port": 0, "dir": "link/inside"}), "path_not_allowed"),
        (json!({"port": 0, "dir": "etc"}), "path_not_allowed"),
        (json!({"port": 0, "dir": "file/x"}), "path_not_allowed"),
        (json!({"port": 0, "dir": "x\u{0}y"}), "path_not_allowed"),
        (json!({"port": 0, "dir": "taken"}), "exists"),
        (json!({"port": 0, "dir": "n", "frames": 0}), "bad_request"),
        (
            json!({"port": 0, "dir": "n", "frames": 4_000_000_000u64}),
            "bad_request",
        ),
        (
            json!({"port": 0, "dir": "n", "frames": 5, "duration_ms": 5}),
            "bad_request",
        ),
        (
            json!({"port": 0, "dir": "n", "from": newest.wrapping_sub(5000)}),
            "no_longer_available",
        ),
        (
            json!({"port": 0, "dir": "n", "from": "-3000"}),
            "no_longer_available",
        ),
        (
            json!({"port": 0, "dir": "n", "from": "-80000s"}),
            "no_longer_available",
        ),
        (
            json!({"port": 0, "dir": "n", "from": "+200000"}),
            "out_of_range",
        ),
        (
            json!({"port": 0, "dir": "n", "from": "asap"}),
            "bad_request",
        ),
        (
            json!({"port": 0, "dir": "n", "from": "-1.2345s"}),
            "bad_request",
        ),
        (
            json!({"port": 0, "dir": "n", "last_frame": 1}),
            "out_of_range",
        ),
        (json!({"port": 7, "dir": "n"}), "no_such_port"),
        (json!({"ports": [0, 0], "dir": "n"}), "bad_request"),
        (
            json!({"port": 0, "root": "nope", "dir": "n"}),
            "no_such_root",
        ),
        (
            json!({"port": 0, "root": "../main", "dir": "n"}),
            "bad_request",
        ),
        (
            json!({"port": 0, "dir": "n", "max_file_bytes": 10}),
            "bad_request",
        ),
        (json!({"port": 0, "dir": 5}), "bad_request"),
        (json!({"port": 0, "dir": "x".repeat(2000)}), "bad_request"),
        (json!({"port": 0, "dir": "n", "bogus": true}), "bad_request"),
    ];
    for (fields, code) in &cases {
        call_err(&mut client, "record_start", fields.clone(), code);
    }
    call_err(
        &mut client,
        "record_stop",
        json!({"recording": "rec-99"}),
        "no_such_recording",
    );
    call_err(
        &mut client,
        "record_status",
        json!({"recording": "../x"}),
        "bad_request",
    );
    assert_eq!(
        tree(roots.path()),
        before,
        "a refused request changed the disk"
    );
    // Over HTTP the same request, and the body must be a recording op.
    let reply = common::http(
        rig.camd.addr,
        "POST",
        "/api/v1/record",
        Some(br#"{"op":"record_start","port":0,"dir":"../x"}"#),
    );
    assert_eq!(
        (reply.status, reply.json()["error"].as_str()),
        (403, Some("path_not_allowed"))
    );
    let reply = common::http(
        rig.camd.addr,
        "POST",
        "/api/v1/record",
        Some(br#"{"op":"set"}"#),
    );
    assert_eq!(reply.status, 400);
    assert_eq!(tree(roots.path()), before);
    // And camd still records.
    let ok = common::http(
        rig.camd.addr,
        "POST",
        "/api/v1/record",
        Some(br#"{"op":"record_start","port":1,"dir":"fine","frames":3}"#),
    );
    assert_eq!(ok.status, 200, "{}", String::from_utf8_lossy(&ok.body));
}

#[test]
fn jp4_frames_and_roll_over_are_recorded_and_exported() {
    let (rig, roots) = rig("1", 10.0, &[]);
    let mut client = rig.client();
    wait_frame(&rig, &mut client, 0, 3);
    // Small files: frames of ~50-70 KB roll over every ~15 frames.
    let count = if cfg!(target_arch = "arm") { 24 } else { 40 };
    call(
        &mut client,
        "set",
        json!({"port": 0, "params": {"COLOR": 5}}),
    );
    let now = common::control::frame_now(&mut client, 0);
    let jp4_from = now + 4;
    wait_frame(&rig, &mut client, 0, jp4_from);
    let mut events = subscribe_record(&rig);
    let started = call(
        &mut client,
        "record_start",
        json!({"port": 0, "dir": "jp4", "from": jp4_from, "frames": count, "max_file_bytes": 1 << 20}),
    );
    let seen = events_until(&mut events, |seen| {
        seen.iter().any(|e| e["kind"] == "finished")
    });
    assert!(seen.iter().any(|e| e["kind"] == "rolled"), "{seen:?}");
    let status = call(
        &mut client,
        "record_status",
        json!({"recording": started["recording"]}),
    );
    let files: Vec<PathBuf> = status["ports"][0]["files"]
        .as_array()
        .expect("files")
        .iter()
        .map(|f| PathBuf::from(f.as_str().expect("path")))
        .collect();
    assert!(files.len() >= 2, "{status}");
    let expected = expected_frames(jp4_from, count, &status["ports"][0]);
    let mut next = expected.iter();
    for file in &files {
        assert!(std::fs::metadata(file).expect("file").len() <= 1 << 20);
        let out = roots.path().join(format!(
            "export-{}",
            file.file_stem().unwrap().to_string_lossy()
        ));
        let (ok, text) = camd_record(&[
            "export",
            &file.display().to_string(),
            "--out",
            &out.display().to_string(),
        ]);
        assert!(ok, "{text}");
        let index: Value =
            serde_json::from_slice(&std::fs::read(out.join("frames.json")).expect("index"))
                .expect("json");
        for entry in index.as_array().expect("frames") {
            let frame = *next.next().expect("no more frames than asked for");
            assert_eq!(entry["frame"], frame);
            assert!(
                entry["bayer"].as_str().is_some_and(|b| b.len() == 4),
                "{entry}"
            );
            // The PNG is the JP4 frame HTTP serves, decoded and put back in Bayer order.
            let served = rig.http_get(&format!("/ports/0/img?frame={frame}"));
            assert_eq!(served.status, 200);
            let mut decoder = jpeg_decoder::Decoder::new(&served.body[..]);
            let pixels = decoder.decode().expect("JP4 decodes as monochrome JPEG");
            let info = decoder.info().expect("info");
            let (w, h) = (info.width as usize, info.height as usize);
            let mut mosaic = Vec::new();
            camd::hw::cmprs::jp4_unshuffle(&pixels, w, h, &mut mosaic);
            let png = std::fs::read(out.join(entry["file"].as_str().expect("name"))).expect("png");
            let mut reader = png::Decoder::new(std::io::Cursor::new(png))
                .read_info()
                .expect("png");
            let mut buf = vec![0; reader.output_buffer_size().expect("size")];
            let got = reader.next_frame(&mut buf).expect("frame");
            assert_eq!(
                (got.width as usize, got.height as usize, got.bit_depth),
                (w, h, png::BitDepth::Sixteen)
            );
            let samples: Vec<u16> = buf
                .chunks(2)
                .map(|b| u16::from_be_bytes([b[0], b[1]]))
                .collect();
            assert!(
                samples
                    .iter()
                    .zip(&mosaic)
                    .all(|(&s, &m)| s == m as u16 * 257),
                "frame {frame}"
            );
        }
    }
    assert!(next.next().is_none(), "every frame in exactly one file");
}

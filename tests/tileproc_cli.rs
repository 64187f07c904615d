//! `camd process` end to end: rendered binocular images written as 16-bit PNGs, the binary run on
//! them, and its PFM compared with the library API on the same decoded images.

#![allow(clippy::needless_range_loop)] // pixel-grid loops over several arrays

use std::path::Path;
use std::process::Command;

use camd::sim::scene::{Scene, Window};
use camd::tileproc::cli::{self, ProcessArgs};
use camd::tileproc::dsi;
use camd::tileproc::geometry::Rig;

fn write_png16_gray(path: &Path, width: u32, height: u32, values: &[f32]) {
    let file = std::fs::File::create(path).expect("create png");
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Sixteen);
    let mut w = enc.write_header().expect("header");
    let data: Vec<u8> = values
        .iter()
        .flat_map(|v| (((v.clamp(0.0, 1.0)) * 65535.0).round() as u16).to_be_bytes())
        .collect();
    w.write_image_data(&data).expect("data");
}

#[test]
fn camd_process_writes_the_same_dsi_as_the_library() {
    let dir = tempfile::tempdir().expect("tempdir");
    // A small binocular rig looking at the default scene's near box and post.
    let (w, h) = (160u32, 96u32);
    let focal = 4.5 / 0.0022;
    let full = Rig::binocular(0.15, focal, 2592, 1936);
    let scene = Scene::default_scene();
    let (left, top) = (1800u32, 1300u32);
    let mut paths = Vec::new();
    for cam in 0..2 {
        let img = scene.render(
            &full,
            cam,
            Window {
                left,
                top,
                width: w,
                height: h,
                decimation: 1,
            },
        );
        let path = dir.path().join(format!("view{cam}.png"));
        write_png16_gray(&path, w, h, &img.to_gray());
        paths.push(path);
    }
    let out = dir.path().join("out");
    let status = Command::new(env!("CARGO_BIN_EXE_camd"))
        .args([
            "process",
            "--rig",
            "binocular",
            "--baseline-mm",
            "150",
            "--focal-px",
            &format!("{focal}"),
        ])
        .arg("--images")
        .args(&paths)
        .args(["--disparity-range", "0:32", "--out"])
        .arg(&out)
        .args(["--threads", "2"])
        .output()
        .expect("run camd process");
    assert!(
        status.status.success(),
        "camd process failed: {}",
        String::from_utf8_lossy(&status.stderr)
    );
    for f in [
        "disparity.pfm",
        "strength.pfm",
        "preview.png",
        "summary.json",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(summary["tiles_x"], 20);
    assert_eq!(summary["tiles_y"], 12);
    assert!(summary["process_seconds"].as_f64().is_some());

    // Library API on the same files.
    let args = ProcessArgs {
        rig: cli::RigKind::Binocular,
        baseline_mm: 150.0,
        focal_px: focal,
        images: paths.clone(),
        disparity_range: (0.0, 32.0),
        out: out.clone(),
        reference: None,
        bayer: None,
        input: cli::InputKind::Auto,
        distortion: None,
        refine: 3,
        step: 4.0,
        min_strength: 0.2,
        threads: 1,
    };
    let frames = cli::load_frames(&args).expect("frames");
    let (lib, _, _) = cli::compute(&args, &frames).expect("compute");
    let (pw, ph, from_cli) = dsi::read_pfm(&out.join("disparity.pfm")).expect("pfm");
    assert_eq!((pw, ph), (lib.tiles_x, lib.tiles_y));
    let expected = lib.disparity_map(0.2);
    let mut finite = 0;
    for (a, b) in from_cli.iter().zip(&expected) {
        assert!(a == b || (a.is_infinite() && b.is_infinite()), "{a} vs {b}");
        finite += a.is_finite() as usize;
    }
    assert!(finite > 100, "only {finite} tiles measured");
    // Tiles well inside the near box (29.3 px on the left view's grid) came out right.
    let centre = from_cli[6 * pw + 8];
    assert!((centre - 29.3).abs() < 0.3, "near box tile: {centre}");
}

#[test]
fn camd_process_reports_bad_arguments_in_one_line() {
    let out = Command::new(env!("CARGO_BIN_EXE_camd"))
        .args([
            "process",
            "--rig",
            "quad",
            "--baseline-mm",
            "150",
            "--focal-px",
            "2000",
            "--images",
            "a.png",
            "b.png",
        ])
        .args(["--disparity-range", "0:8", "--out", "/nonexistent/x"])
        .output()
        .expect("run");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("needs 4 images"), "{err}");
    let out = Command::new(env!("CARGO_BIN_EXE_camd"))
        .args([
            "process",
            "--rig",
            "binocular",
            "--baseline-mm",
            "150",
            "--focal-px",
            "2000",
            "--images",
            "a.png",
            "b.png",
        ])
        .args(["--disparity-range", "9:1", "--out", "/tmp/x"])
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("MIN"));
}

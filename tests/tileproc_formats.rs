//! File and list formats of the tile processor: task lists (round trip and every validation
//! error), aberration kernel files, PFM; backend input checks; textures; follow mode.

#![allow(clippy::needless_range_loop)] // pixel-grid loops over several arrays

use camd::sim::scene::{Scene, Window};
use camd::tileproc::BayerPattern;
use camd::tileproc::aberration::{AberrationKernels, KernelError};
use camd::tileproc::backend::{BackendError, ProcessorConfig, SoftwareBackend};
use camd::tileproc::dsi;
use camd::tileproc::geometry::Rig;
use camd::tileproc::image::{Frame, ImageError};
use camd::tileproc::kernels::mclt;
use camd::tileproc::planner::{self, PlanConfig};
use camd::tileproc::tasks::{Task, TaskError, TaskList, ops};
use camd::tileproc::texture;

fn task(ops: u32, x: u16, y: u16, d: f32) -> Task {
    Task {
        ops,
        tile_x: x,
        tile_y: y,
        disparity: d,
        centres: Vec::new(),
    }
}

#[test]
fn task_list_round_trips_with_and_without_overrides() {
    let mut list = TaskList::new(4, 10, 8).expect("list");
    list.push(task(ops::CORRELATE, 0, 0, 1.5)).expect("push");
    list.push(task(ops::CORRELATE | ops::TEXTURE, 9, 7, 30.25))
        .expect("push");
    let bytes = list.to_bytes().expect("bytes");
    assert_eq!(bytes.len(), 24 + 2 * 12);
    assert_eq!(TaskList::from_bytes(&bytes).expect("parse"), list);

    let mut with = list.clone();
    with.push(Task {
        centres: vec![[10.0, 20.0], [f32::NAN, f32::NAN], [1.0, 2.0], [3.0, 4.0]],
        ..task(ops::CORRELATE, 3, 3, 2.0)
    })
    .expect("push");
    let bytes = with.to_bytes().expect("bytes");
    assert_eq!(bytes.len(), 24 + 3 * (12 + 32));
    let back = TaskList::from_bytes(&bytes).expect("parse");
    assert_eq!(back.tasks[2].centres[0], [10.0, 20.0]);
    assert!(back.tasks[2].centres[1][0].is_nan());
    // Tasks without overrides come back with NaN (= from geometry) for every camera.
    assert!(back.tasks[0].centres.iter().all(|c| c[0].is_nan()));
}

#[test]
fn task_list_validation_reports_each_problem() {
    let mut list = TaskList::new(2, 4, 3).expect("list");
    assert_eq!(
        list.push(task(0x100, 0, 0, 0.0)),
        Err(TaskError::UnknownOps {
            index: 0,
            bits: 0x100
        })
    );
    assert_eq!(
        list.push(task(0, 0, 0, 0.0)),
        Err(TaskError::NoOps { index: 0 })
    );
    assert!(matches!(
        list.push(task(ops::CORRELATE, 4, 0, 0.0)),
        Err(TaskError::TileOutOfBounds { x: 4, .. })
    ));
    assert!(matches!(
        list.push(task(ops::CORRELATE, 0, 0, f32::NAN)),
        Err(TaskError::BadDisparity { .. })
    ));
    assert!(matches!(
        list.push(Task {
            centres: vec![[0.0, 0.0]],
            ..task(ops::CORRELATE, 0, 0, 0.0)
        }),
        Err(TaskError::OverrideCount {
            got: 1,
            cameras: 2,
            ..
        })
    ));
    list.push(task(ops::CORRELATE, 1, 1, 3.0)).expect("valid");
    let good = list.to_bytes().expect("bytes");

    assert!(matches!(
        TaskList::from_bytes(&good[..10]),
        Err(TaskError::TruncatedHeader { .. })
    ));
    let mut bad = good.clone();
    bad[0] = b'X';
    assert_eq!(TaskList::from_bytes(&bad), Err(TaskError::BadMagic));
    let mut bad = good.clone();
    bad[8] = 9;
    assert_eq!(
        TaskList::from_bytes(&bad),
        Err(TaskError::UnsupportedVersion(9))
    );
    let mut bad = good.clone();
    bad[10] = 13;
    assert!(matches!(
        TaskList::from_bytes(&bad),
        Err(TaskError::RecordSize { got: 13, .. })
    ));
    let mut bad = good.clone();
    bad[14] = 0x4;
    assert_eq!(
        TaskList::from_bytes(&bad),
        Err(TaskError::UnknownFlags(0x4))
    );
    let mut bad = good.clone();
    bad[20] = 5;
    assert!(matches!(
        TaskList::from_bytes(&bad),
        Err(TaskError::CountMismatch {
            declared: 5,
            present: 1,
            ..
        })
    ));
    let mut bad = good.clone();
    bad.truncate(bad.len() - 1);
    assert!(matches!(
        TaskList::from_bytes(&bad),
        Err(TaskError::CountMismatch { .. })
    ));
    let mut bad = good.clone();
    bad[24 + 4] = 200; // tile x
    assert!(matches!(
        TaskList::from_bytes(&bad),
        Err(TaskError::TileOutOfBounds { x: 200, .. })
    ));
    let mut bad = good;
    bad[24] = 0x40; // op bits
    assert!(matches!(
        TaskList::from_bytes(&bad),
        Err(TaskError::UnknownOps { bits: 0x40, .. })
    ));
    // Every error has a message a user can act on.
    assert!(TaskError::BadMagic.to_string().contains("magic"));
}

#[test]
fn kernel_file_round_trips_and_rejects_damage() {
    let mut h = [[0.0f32; 8]; 8];
    h[0][0] = 0.5;
    h[0][1] = 0.125;
    h[1][0] = 0.125;
    let set = AberrationKernels::uniform(2, 3, 2, 3, mclt::symmetric_kernel(&h));
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("k.bin");
    set.save(&path).expect("save");
    assert_eq!(AberrationKernels::load(&path).expect("load"), set);
    let bytes = set.to_bytes();
    assert!(matches!(
        AberrationKernels::from_bytes(&bytes[..20]),
        Err(KernelError::BadHeader)
    ));
    assert!(matches!(
        AberrationKernels::from_bytes(&bytes[..bytes.len() - 4]),
        Err(KernelError::SizeMismatch { .. })
    ));
    let mut bad = bytes.clone();
    bad[8] = 2;
    assert!(matches!(
        AberrationKernels::from_bytes(&bad),
        Err(KernelError::UnsupportedVersion(2))
    ));
    let mut bad = bytes;
    let nan = f32::NAN.to_le_bytes();
    bad[28..32].copy_from_slice(&nan);
    assert!(matches!(
        AberrationKernels::from_bytes(&bad),
        Err(KernelError::NotFinite(0))
    ));
    assert!(matches!(
        AberrationKernels::load(&dir.path().join("missing")),
        Err(KernelError::Io { .. })
    ));
}

#[test]
fn pfm_round_trips_in_middlebury_conventions() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("d.pfm");
    let values = vec![1.0, 2.0, 3.0, f32::INFINITY, 5.5, -1.0];
    dsi::write_pfm(&path, 3, 2, &values).expect("write");
    let bytes = std::fs::read(&path).expect("read");
    assert!(bytes.starts_with(b"Pf\n3 2\n-1\n"));
    // Bottom row first: the first stored value is values[3].
    assert_eq!(&bytes[10..14], &f32::INFINITY.to_le_bytes());
    let (w, h, back) = dsi::read_pfm(&path).expect("read back");
    assert_eq!((w, h), (3, 2));
    assert_eq!(back, values);
}

#[test]
fn frames_and_backend_reject_bad_inputs() {
    assert!(matches!(
        Frame::mono(4, 4, vec![0.0; 15]),
        Err(ImageError::SizeMismatch { .. })
    ));
    assert!(matches!(
        Frame::bayer(3, 4, BayerPattern::Rggb, &[0.0; 12]),
        Err(ImageError::OddBayerSize { .. })
    ));
    assert!(matches!(
        Frame::mono(0, 4, vec![]),
        Err(ImageError::Empty { .. })
    ));
    let rig = Rig::binocular(0.1, 500.0, 64, 48);
    let backend = SoftwareBackend::new(rig, ProcessorConfig::default());
    let list = planner::full_pass(&backend, 0.0, ops::CORRELATE).expect("list");
    let mono = Frame::mono(64, 48, vec![0.5; 64 * 48]).expect("frame");
    let rgb = Frame::rgb(64, 48, &vec![[0.5; 3]; 64 * 48]).expect("frame");
    assert_eq!(
        backend.run(&list, std::slice::from_ref(&mono)).err(),
        Some(BackendError::ImageCount { got: 1, cameras: 2 })
    );
    assert!(matches!(
        backend.run(&list, &[mono.clone(), rgb]),
        Err(BackendError::MixedKinds { index: 1, .. })
    ));
    let wrong_grid = TaskList::full(2, 3, 3, ops::CORRELATE, 0.0).expect("list");
    assert!(matches!(
        backend.run(&wrong_grid, &[mono.clone(), mono]),
        Err(BackendError::Tasks(TaskError::GridMismatch { .. }))
    ));
}

#[test]
fn texture_of_matching_views_reproduces_the_image_and_is_opaque() {
    // Binocular rig at infinity on a distant textured plane: both views see the same image, so
    // the overlap-added texture equals the (mono) image in the interior and alpha is ~1.
    let rig = Rig::binocular(0.1, 400.0, 96, 64);
    let img: Vec<f32> = (0..96 * 64)
        .map(|i| {
            let (x, y) = ((i % 96) as f32, (i / 96) as f32);
            0.5 + 0.2 * (0.7 * x + 0.3 * y).sin() + 0.1 * (0.4 * x - 0.9 * y).cos()
        })
        .collect();
    let frame = Frame::mono(96, 64, img.clone()).expect("frame");
    let backend = SoftwareBackend::new(rig, ProcessorConfig::default());
    let list = planner::full_pass(&backend, 0.0, ops::TEXTURE).expect("list");
    let out = backend.run(&list, &[frame.clone(), frame]).expect("run");
    let tiles: Vec<_> = out
        .tiles
        .iter()
        .filter_map(|t| {
            t.texture
                .as_deref()
                .map(|tex| (t.tile_x as usize, t.tile_y as usize, tex))
        })
        .collect();
    let full = texture::overlap_add(96, 64, &tiles);
    for y in 8..56 {
        for x in 8..88 {
            let p = full.data[y * 96 + x];
            assert!(
                (p[0] - img[y * 96 + x]).abs() < 1e-3,
                "({x},{y}): {} vs {}",
                p[0],
                img[y * 96 + x]
            );
            assert!((p[3] - 1.0).abs() < 1e-3, "alpha {}", p[3]);
        }
    }
}

#[test]
fn follow_mode_refines_from_the_previous_dsi_without_sweeping() {
    let rig = Rig::default_quad();
    let scene = Scene::default_scene();
    let backend = SoftwareBackend::new(rig.clone(), ProcessorConfig::default());
    let (x0, y0, w, h) = (1600u32, 200u32, 128u32, 96u32);
    let frames: Vec<Frame> = (0..4)
        .map(|c| {
            let img = scene.render(
                &rig,
                c,
                Window {
                    left: x0 - 24,
                    top: y0 - 24,
                    width: w + 48,
                    height: h + 48,
                    decimation: 1,
                },
            );
            Frame::bayer(
                img.width,
                img.height,
                BayerPattern::Rggb,
                &img.to_bayer(BayerPattern::Rggb),
            )
            .expect("frame")
            .with_origin((x0 - 24) as i64, (y0 - 24) as i64)
        })
        .collect();
    let tiles = (
        (x0 / 8 + 1) as u16..((x0 + w) / 8 - 1) as u16,
        (y0 / 8 + 1) as u16..((y0 + h) / 8 - 1) as u16,
    );
    let plan = PlanConfig {
        tiles: Some(tiles.clone()),
        ..PlanConfig::default()
    };
    let (first, report) = planner::sweep_and_refine(&backend, &frames, &plan).expect("sweep");
    assert!(report.passes.iter().any(|p| p.kind == "sweep"));
    let (followed, report) = planner::follow(&backend, &frames, &first, &plan).expect("follow");
    assert!(
        report.passes.iter().all(|p| p.kind == "follow"),
        "{:?}",
        report.passes
    );
    let mut compared = 0;
    for ty in tiles.1.clone() {
        for tx in tiles.0.clone() {
            let (a, b) = (
                first.at(tx as usize, ty as usize),
                followed.at(tx as usize, ty as usize),
            );
            if a.strength >= plan.min_strength {
                assert!(
                    (a.disparity - b.disparity).abs() < 0.05,
                    "tile {tx},{ty}: {} vs {}",
                    a.disparity,
                    b.disparity
                );
                compared += 1;
            }
        }
    }
    assert!(compared > 50);
}

//! camd's CDR encoding of the ROS 2 messages it publishes, checked against the ecosystem's own
//! implementation: rosbags (pure-Python ROS 2 CDR with the Jazzy type store) must compute the
//! same type hashes, encode the same values to the same bytes, and decode camd's bytes to those
//! values (tests/ros2/cdr_check.py).

use std::path::Path;
use std::process::Command;

use camd::formats::ply::Vertex;
use camd::ros2::msgs::{
    CameraInfo, CompressedImage, DisparityImage, Header, Image, Message, RegionOfInterest, Time,
};
use camd::ros2::points::{encode_points, point_cloud};
use serde_json::{Value, json};

fn header_json(h: &Header) -> Value {
    json!({"stamp": {"sec": h.stamp.sec, "nanosec": h.stamp.nanosec}, "frame_id": h.frame_id})
}

fn roi_json(r: &RegionOfInterest) -> Value {
    json!({"x_offset": r.x_offset, "y_offset": r.y_offset, "height": r.height,
           "width": r.width, "do_rectify": r.do_rectify})
}

fn image_json(i: &Image) -> Value {
    json!({"header": header_json(&i.header), "height": i.height, "width": i.width,
           "encoding": i.encoding, "is_bigendian": u8::from(i.is_bigendian), "step": i.step,
           "data": i.data})
}

fn write_case<M: Message>(dir: &Path, name: &str, message: &M, fields: Value) {
    let mut cdr = Vec::new();
    message.to_cdr(&mut cdr);
    std::fs::write(dir.join(format!("{name}.cdr")), &cdr).unwrap();
    let spec = json!({"type": M::NAME, "hash": M::HASH, "fields": fields});
    std::fs::write(dir.join(format!("{name}.json")), spec.to_string()).unwrap();
}

fn floats(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

#[test]
fn rosbags_encodes_and_decodes_what_camd_encodes() {
    let dir = tempfile::tempdir().unwrap();
    let stamp = Time::from_us(1_766_000_000_123_457);
    let optical = Header {
        stamp,
        frame_id: "camd_port0_optical",
    };
    let rig = Header {
        stamp,
        frame_id: "rig",
    };

    let jpeg: Vec<u8> = (0..=250).collect();
    let m = CompressedImage {
        header: optical,
        format: "bgr8; jpeg compressed bgr8",
        data: &[&jpeg[..2], &jpeg[2..100], &jpeg[100..]],
    };
    write_case(
        dir.path(),
        "compressed_image",
        &m,
        json!({"header": header_json(&m.header), "format": m.format, "data": jpeg}),
    );
    let m = CompressedImage {
        header: Header {
            stamp: Time::default(),
            frame_id: "",
        },
        format: "",
        data: &[],
    };
    write_case(
        dir.path(),
        "compressed_image_empty",
        &m,
        json!({"header": header_json(&m.header), "format": "", "data": []}),
    );

    let rgb: Vec<u8> = (0..18).map(|i| i * 13).collect();
    let m = Image {
        header: rig,
        height: 2,
        width: 3,
        encoding: "rgb8",
        is_bigendian: false,
        step: 9,
        data: &rgb,
    };
    write_case(dir.path(), "image", &m, image_json(&m));

    let d = [-0.21, 0.034, 0.0007, -0.0003, 0.0];
    let m = CameraInfo {
        header: optical,
        height: 1936,
        width: 2592,
        distortion_model: "plumb_bob",
        d: &d,
        k: [2900.5, 0.0, 1296.25, 0.0, 2900.5, 968.75, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            2900.5, 0.0, 1296.25, -0.1, 0.0, 2900.5, 968.75, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
        binning_x: 2,
        binning_y: 2,
        roi: RegionOfInterest {
            x_offset: 8,
            y_offset: 16,
            height: 1088,
            width: 1920,
            do_rectify: true,
        },
    };
    write_case(
        dir.path(),
        "camera_info",
        &m,
        json!({"header": header_json(&m.header), "height": m.height, "width": m.width,
               "distortion_model": m.distortion_model, "d": m.d, "k": m.k, "r": m.r,
               "p": m.p, "binning_x": m.binning_x, "binning_y": m.binning_y,
               "roi": roi_json(&m.roi)}),
    );

    // The cloud as camd lays it out (camd::ros2::points), over points as the DSI's PLY has them.
    let vertices = [
        ([0.5, -0.25, 3.0], [255, 128, 1], 12.5, 0.75),
        ([1.0, 0.125, 7.5], [10, 20, 30], 4.25, 0.5),
        ([-2.0, 1.0, 12.0], [0, 0, 0], 2.5, 0.25),
    ]
    .map(|(position, colour, disparity, strength)| Vertex {
        position,
        colour,
        tile: [0, 0],
        disparity,
        strength,
    });
    let mut points = Vec::new();
    encode_points(&vertices, &mut points);
    let m = point_cloud(rig, &points);
    let fields = m.fields;
    write_case(
        dir.path(),
        "point_cloud",
        &m,
        json!({"header": header_json(&m.header), "height": m.height, "width": m.width,
               "fields": fields.iter().map(|f| json!({"name": f.name, "offset": f.offset,
                   "datatype": f.datatype, "count": f.count})).collect::<Vec<_>>(),
               "is_bigendian": m.is_bigendian, "point_step": m.point_step,
               "row_step": m.row_step, "data": m.data, "is_dense": m.is_dense}),
    );

    let disparities = floats(&[0.0, 1.5, 2.25, 63.5, 8.0, 0.0625]);
    let image = Image {
        header: rig,
        height: 2,
        width: 3,
        encoding: "32FC1",
        is_bigendian: false,
        step: 12,
        data: &disparities,
    };
    let m = DisparityImage {
        header: rig,
        image,
        f: 1234.5,
        t: 0.25,
        valid_window: RegionOfInterest {
            x_offset: 0,
            y_offset: 0,
            height: 2,
            width: 3,
            do_rectify: false,
        },
        min_disparity: 0.0,
        max_disparity: 64.0,
        delta_d: 0.0625,
    };
    write_case(
        dir.path(),
        "disparity",
        &m,
        json!({"header": header_json(&m.header), "image": image_json(&image), "f": m.f,
               "t": m.t, "valid_window": roi_json(&m.valid_window),
               "min_disparity": m.min_disparity, "max_disparity": m.max_disparity,
               "delta_d": m.delta_d}),
    );

    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/ros2/cdr_check.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(dir.path())
        .output()
        .expect("python3");
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{report}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        report.lines().filter(|l| l.ends_with("bytes")).count(),
        6,
        "{report}"
    );
}

//! The ROS 2 messages camd publishes, as borrowed views of camd's own data, each with its
//! type name, its RIHS01 type hash and its CDR encoding (fields in the order of the `.msg`
//! definitions of ROS 2 Jazzy; the hashes are the same in later distributions).

use super::cdr::CdrWriter;

/// A message type camd can publish.
pub trait Message {
    /// The ROS name, `package/msg/Type`.
    const NAME: &'static str;
    /// The RIHS01 hash of the type description, as `RIHS01_<64 hex digits>` (what rmw_zenoh
    /// puts in the key expression; a subscriber matches it exactly).
    const HASH: &'static str;
    /// Writes the message's fields (after the encapsulation header [`CdrWriter::new`] wrote).
    fn encode(&self, w: &mut CdrWriter<'_>);

    /// The whole message: encapsulation header and fields, in `out` (cleared first).
    fn to_cdr(&self, out: &mut Vec<u8>) {
        let mut w = CdrWriter::new(out);
        self.encode(&mut w);
    }
}

/// `builtin_interfaces/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// From µs since the epoch (the FPGA's frame timestamps). ROS 2's `int32` seconds end in
    /// 2038; later times saturate.
    pub fn from_us(us: u64) -> Self {
        Time {
            sec: i32::try_from(us / 1_000_000).unwrap_or(i32::MAX),
            nanosec: (us % 1_000_000) as u32 * 1_000,
        }
    }

    fn encode(&self, w: &mut CdrWriter<'_>) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Header<'a> {
    pub stamp: Time,
    pub frame_id: &'a str,
}

impl Header<'_> {
    fn encode(&self, w: &mut CdrWriter<'_>) {
        self.stamp.encode(w);
        w.string(self.frame_id);
    }
}

/// `sensor_msgs/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

impl RegionOfInterest {
    fn encode(&self, w: &mut CdrWriter<'_>) {
        w.u32(self.x_offset);
        w.u32(self.y_offset);
        w.u32(self.height);
        w.u32(self.width);
        w.bool(self.do_rectify);
    }
}

/// `sensor_msgs/CompressedImage`: a JPEG as camd serves it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompressedImage<'a> {
    pub header: Header<'a>,
    /// `"bgr8; jpeg compressed bgr8"` for camd's colour JPEG (what image_transport's
    /// compressed plugin writes and reads).
    pub format: &'a str,
    /// The file in pieces, written as one `uint8[]`: a snapshot's SOI, Exif, tables and
    /// entropy-coded data go into the message without being joined first.
    pub data: &'a [&'a [u8]],
}

impl Message for CompressedImage<'_> {
    const NAME: &'static str = "sensor_msgs/msg/CompressedImage";
    const HASH: &'static str =
        "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a";
    fn encode(&self, w: &mut CdrWriter<'_>) {
        self.header.encode(w);
        w.string(self.format);
        w.byte_pieces(self.data);
    }
}

/// `sensor_msgs/Image`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Image<'a> {
    pub header: Header<'a>,
    pub height: u32,
    pub width: u32,
    /// e.g. `"32FC1"`, `"rgb8"` (sensor_msgs/image_encodings).
    pub encoding: &'a str,
    pub is_bigendian: bool,
    /// Bytes per row.
    pub step: u32,
    pub data: &'a [u8],
}

impl Image<'_> {
    fn encode_fields(&self, w: &mut CdrWriter<'_>) {
        self.header.encode(w);
        w.u32(self.height);
        w.u32(self.width);
        w.string(self.encoding);
        // `uint8 is_bigendian` in the definition (not a bool).
        w.u8(u8::from(self.is_bigendian));
        w.u32(self.step);
        w.bytes(self.data);
    }
}

impl Message for Image<'_> {
    const NAME: &'static str = "sensor_msgs/msg/Image";
    const HASH: &'static str =
        "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47";
    fn encode(&self, w: &mut CdrWriter<'_>) {
        self.encode_fields(w);
    }
}

/// `sensor_msgs/CameraInfo`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraInfo<'a> {
    pub header: Header<'a>,
    pub height: u32,
    pub width: u32,
    /// `"plumb_bob"` (k1, k2, t1, t2, k3), `"rational_polynomial"` or `"equidistant"`.
    pub distortion_model: &'a str,
    pub d: &'a [f64],
    /// Intrinsics, row-major 3×3.
    pub k: [f64; 9],
    /// Rectification rotation, row-major 3×3.
    pub r: [f64; 9],
    /// Projection, row-major 3×4.
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

impl Message for CameraInfo<'_> {
    const NAME: &'static str = "sensor_msgs/msg/CameraInfo";
    const HASH: &'static str =
        "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275";
    fn encode(&self, w: &mut CdrWriter<'_>) {
        self.header.encode(w);
        w.u32(self.height);
        w.u32(self.width);
        w.string(self.distortion_model);
        w.f64_sequence(self.d);
        w.f64_array(&self.k);
        w.f64_array(&self.r);
        w.f64_array(&self.p);
        w.u32(self.binning_x);
        w.u32(self.binning_y);
        self.roi.encode(w);
    }
}

/// `sensor_msgs/PointField` datatypes.
pub mod datatype {
    pub const INT8: u8 = 1;
    pub const UINT8: u8 = 2;
    pub const INT16: u8 = 3;
    pub const UINT16: u8 = 4;
    pub const INT32: u8 = 5;
    pub const UINT32: u8 = 6;
    pub const FLOAT32: u8 = 7;
    pub const FLOAT64: u8 = 8;
}

/// `sensor_msgs/PointField`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PointField<'a> {
    pub name: &'a str,
    /// Byte offset in a point.
    pub offset: u32,
    /// One of [`datatype`].
    pub datatype: u8,
    pub count: u32,
}

impl PointField<'_> {
    fn encode(&self, w: &mut CdrWriter<'_>) {
        w.string(self.name);
        w.u32(self.offset);
        w.u8(self.datatype);
        w.u32(self.count);
    }
}

/// `sensor_msgs/PointCloud2`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointCloud2<'a> {
    pub header: Header<'a>,
    pub height: u32,
    pub width: u32,
    pub fields: &'a [PointField<'a>],
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    pub data: &'a [u8],
    /// No invalid points.
    pub is_dense: bool,
}

impl Message for PointCloud2<'_> {
    const NAME: &'static str = "sensor_msgs/msg/PointCloud2";
    const HASH: &'static str =
        "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5";
    fn encode(&self, w: &mut CdrWriter<'_>) {
        self.header.encode(w);
        w.u32(self.height);
        w.u32(self.width);
        w.count(self.fields.len());
        for field in self.fields {
            field.encode(w);
        }
        w.bool(self.is_bigendian);
        w.u32(self.point_step);
        w.u32(self.row_step);
        w.bytes(self.data);
        w.bool(self.is_dense);
    }
}

/// `stereo_msgs/DisparityImage`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisparityImage<'a> {
    pub header: Header<'a>,
    /// `32FC1` disparities.
    pub image: Image<'a>,
    /// Focal length, pixels.
    pub f: f32,
    /// Baseline, metres.
    pub t: f32,
    pub valid_window: RegionOfInterest,
    pub min_disparity: f32,
    pub max_disparity: f32,
    /// Smallest disparity step.
    pub delta_d: f32,
}

impl Message for DisparityImage<'_> {
    const NAME: &'static str = "stereo_msgs/msg/DisparityImage";
    const HASH: &'static str =
        "RIHS01_1ec1ff6b5bace919e4544a37f2d96ead9f81783701b7b7a4d97a09325ecf2711";
    fn encode(&self, w: &mut CdrWriter<'_>) {
        self.header.encode(w);
        self.image.encode_fields(w);
        w.f32(self.f);
        w.f32(self.t);
        self.valid_window.encode(w);
        w.f32(self.min_disparity);
        w.f32(self.max_disparity);
        w.f32(self.delta_d);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: Header<'static> = Header {
        stamp: Time { sec: 1, nanosec: 2 },
        frame_id: "ab",
    };

    fn cdr(m: &impl Message) -> Vec<u8> {
        let mut out = Vec::new();
        m.to_cdr(&mut out);
        out
    }

    #[test]
    fn compressed_image_lays_out_as_the_definition_says() {
        let m = CompressedImage {
            header: HEADER,
            format: "jpeg",
            data: &[&[1, 2], &[], &[3]],
        };
        // encapsulation | sec nanosec | "ab\0" pad | "jpeg\0" pad | data
        let want = "00010000 01000000 02000000 03000000 61620000 \
                    05000000 6a706567 00000000 03000000 010203";
        assert_eq!(hex(&cdr(&m)), want.replace(' ', ""));
    }

    #[test]
    fn camera_info_aligns_its_doubles_to_eight() {
        let m = CameraInfo {
            header: HEADER,
            height: 4,
            width: 5,
            distortion_model: "plumb_bob",
            d: &[0.5],
            k: [1.0; 9],
            r: [0.0; 9],
            p: [2.0; 12],
            binning_x: 1,
            binning_y: 2,
            roi: RegionOfInterest::default(),
        };
        let bytes = cdr(&m);
        // header 4 + stamp 8 + "ab" 4+3 → 19, pad 1 → 20; height, width → 28;
        // "plumb_bob" 4+10 → 42, pad 2 → 44; d count → 48 (offset 44 from the body, pad 4
        // to 48 body = 52 absolute); then 31 doubles, 2 u32 and the ROI (4 u32 + bool).
        assert_eq!(&bytes[44..48], &1u32.to_le_bytes());
        assert_eq!(&bytes[52..60], &0.5f64.to_le_bytes());
        assert_eq!(bytes.len(), 60 + 8 * 30 + 8 + 17);
        assert_eq!(&bytes[60..68], &1.0f64.to_le_bytes());
    }

    #[test]
    fn time_from_microseconds() {
        assert_eq!(
            Time::from_us(1_700_000_000_123_456),
            Time {
                sec: 1_700_000_000,
                nanosec: 123_456_000
            }
        );
        assert_eq!(Time::from_us(u64::MAX).sec, i32::MAX);
    }

    fn hex(bytes: &[u8]) -> String {
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }
}

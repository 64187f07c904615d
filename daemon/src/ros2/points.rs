//! The DSI's point cloud as `sensor_msgs/PointCloud2`: the same points, in the same order, as
//! `/api/v1/dsi/latest/points.ply` serves ([`crate::formats::ply::Vertex`], metres in the rig's
//! reference frame: x right, y down, z forward — ROS's optical frame).
//!
//! One unorganised row (`height` 1) of dense points, each 24 bytes: `x`, `y`, `z`, `rgb`,
//! `strength`, `disparity`, all `float32` little-endian. `rgb` is packed as PCL and rviz2 read
//! it: the bits of `0x00RRGGBB` stored in a `float32` field.

use super::msgs::{Header, PointCloud2, PointField, datatype};
use crate::formats::ply::Vertex;

/// Bytes per point.
pub const POINT_STEP: u32 = 24;

/// The fields of a point, in order.
pub const FIELDS: [PointField<'static>; 6] = [
    float32("x", 0),
    float32("y", 4),
    float32("z", 8),
    float32("rgb", 12),
    float32("strength", 16),
    float32("disparity", 20),
];

const fn float32(name: &'static str, offset: u32) -> PointField<'static> {
    PointField {
        name,
        offset,
        datatype: datatype::FLOAT32,
        count: 1,
    }
}

/// PCL's packed colour: the bits of `0x00RRGGBB` as an `f32`.
pub fn packed_rgb([r, g, b]: [u8; 3]) -> f32 {
    f32::from_bits(u32::from(r) << 16 | u32::from(g) << 8 | u32::from(b))
}

/// Writes the points' data into `out` (cleared first; its capacity is kept).
pub fn encode_points(points: &[Vertex], out: &mut Vec<u8>) {
    out.clear();
    out.reserve(points.len() * POINT_STEP as usize);
    for p in points {
        let [x, y, z] = p.position.map(|v| v as f32);
        for value in [x, y, z, packed_rgb(p.colour), p.strength, p.disparity] {
            out.extend_from_slice(&value.to_le_bytes());
        }
    }
}

/// The cloud message over data [`encode_points`] wrote.
pub fn point_cloud<'a>(header: Header<'a>, data: &'a [u8]) -> PointCloud2<'a> {
    let width = (data.len() / POINT_STEP as usize) as u32;
    PointCloud2 {
        header,
        height: 1,
        width,
        fields: &FIELDS,
        is_bigendian: false,
        point_step: POINT_STEP,
        row_step: POINT_STEP * width,
        data,
        is_dense: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::msgs::Time;

    fn field(data: &[u8], point: usize, name: &str) -> f32 {
        let f = FIELDS.iter().find(|f| f.name == name).unwrap();
        let at = point * POINT_STEP as usize + f.offset as usize;
        f32::from_le_bytes(data[at..at + 4].try_into().unwrap())
    }

    #[test]
    fn each_point_reads_back_through_its_fields() {
        let points = [
            Vertex {
                position: [0.5, -0.25, 3.0],
                colour: [255, 128, 1],
                tile: [3, 4],
                disparity: 12.5,
                strength: 0.75,
            },
            Vertex {
                position: [-1.0, 2.0, 40.0],
                colour: [0, 0, 0],
                tile: [0, 0],
                disparity: 0.9,
                strength: 0.2,
            },
        ];
        let mut data = vec![1, 2, 3];
        encode_points(&points, &mut data);
        let header = Header {
            stamp: Time::default(),
            frame_id: "camd_rig",
        };
        let cloud = point_cloud(header, &data);
        assert_eq!((cloud.height, cloud.width, cloud.row_step), (1, 2, 48));
        assert_eq!(data.len(), 48);
        for (i, p) in points.iter().enumerate() {
            let xyz = [
                field(&data, i, "x"),
                field(&data, i, "y"),
                field(&data, i, "z"),
            ];
            assert_eq!(xyz, p.position.map(|v| v as f32));
            assert_eq!(field(&data, i, "strength"), p.strength);
            assert_eq!(field(&data, i, "disparity"), p.disparity);
            let rgb = field(&data, i, "rgb").to_bits();
            assert_eq!(
                [(rgb >> 16) as u8, (rgb >> 8) as u8, rgb as u8],
                p.colour,
                "rgb {rgb:08x}"
            );
        }
    }
}

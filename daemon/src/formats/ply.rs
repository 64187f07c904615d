//! ASCII PLY point clouds (what MeshLab, CloudCompare and Open3D read): per vertex a position,
//! an 8-bit colour and the tile and measurement it came from.

use std::fmt::Write;

/// One point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vertex {
    /// x, y, z (written with five decimals).
    pub position: [f64; 3],
    pub colour: [u8; 3],
    /// The tile (column, row) the point was measured in.
    pub tile: [usize; 2],
    pub disparity: f32,
    pub strength: f32,
}

/// The cloud as an ASCII PLY file, with `comment` in its header.
pub fn encode(comment: &str, vertices: &[Vertex]) -> Vec<u8> {
    let mut out = format!(
        "ply\nformat ascii 1.0\ncomment {comment}\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\n\
         property ushort tile_x\nproperty ushort tile_y\n\
         property float disparity\nproperty float strength\nend_header\n",
        vertices.len()
    );
    for v in vertices {
        let ([x, y, z], [r, g, b], [tx, ty]) = (v.position, v.colour, v.tile);
        // Writing into a String cannot fail.
        let _ = writeln!(
            out,
            "{x:.5} {y:.5} {z:.5} {r} {g} {b} {tx} {ty} {:.4} {:.4}",
            v.disparity, v.strength
        );
    }
    out.into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_counts_the_vertices() {
        let v = Vertex {
            position: [1.0, -2.5, 10.0],
            colour: [1, 2, 3],
            tile: [4, 5],
            disparity: 1.25,
            strength: 0.5,
        };
        let text = String::from_utf8(encode("test", &[v, v])).expect("utf8");
        assert!(text.contains("comment test\nelement vertex 2\n"));
        assert!(text.ends_with(
            "end_header\n1.00000 -2.50000 10.00000 1 2 3 4 5 1.2500 0.5000\n\
             1.00000 -2.50000 10.00000 1 2 3 4 5 1.2500 0.5000\n"
        ));
    }
}

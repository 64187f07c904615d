//! What makes a Zenoh publication a ROS 2 topic to rmw_zenoh: the data key expression, the
//! attachment every sample carries, and the liveliness tokens through which the ROS graph
//! (`ros2 topic list`, rviz2, `ros2 bag`) discovers nodes and publishers.
//!
//! Formats as rmw_zenoh (Jazzy and later) writes and parses them (its
//! `liveliness_utils.cpp` and design document; docs/zenoh.md lists the sources):
//! - data: `<domain>/<topic without leading or trailing '/'>/<dds type>/<RIHS01 hash>`, where
//!   the DDS type of `pkg/msg/Type` is `pkg::msg::dds_::Type_`;
//! - liveliness: `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/
//!   <node>[/<topic>/<dds type>/<hash>/<qos>]`, each name with '/' written as '%' (so the
//!   default enclave and namespace `/` are a lone `%`), kind `NN` for a node and `MP` for a
//!   publisher;
//! - QoS: `<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
//!   <liveliness>,<lease s>,<ns>`, each field empty where it is rmw's default (reliable,
//!   volatile, keep last, depth 10, no deadline, lifespan or lease);
//! - attachment (33 bytes): sequence number (`i64` LE, from 1, per publisher), source
//!   timestamp (`i64` LE, ns since the epoch), `0x10` (the length of what follows), the
//!   publisher's 16-byte GID. rmw_zenoh drops samples without it.
//! - GID: the XXH3-128 hash of the publisher's liveliness key expression, low 64 bits first
//!   (rmw_zenoh derives its entities' GIDs the same way, so the GID a subscriber sees in a
//!   sample matches the one the graph shows for the token).

use std::fmt::Write as _;

use super::msgs::Message;

/// The DDS type name of a ROS message name: `sensor_msgs/msg/Image` →
/// `sensor_msgs::msg::dds_::Image_`.
pub fn dds_type_name(ros_name: &str) -> String {
    match ros_name.rsplit_once('/') {
        Some((package, name)) => format!("{}::dds_::{name}_", package.replace('/', "::")),
        None => format!("dds_::{ros_name}_"),
    }
}

/// The key expression a message of type `M` on `topic` is published under.
pub fn data_key<M: Message>(domain: u32, topic: &str) -> String {
    format!(
        "{domain}/{}/{}/{}",
        topic.trim_matches('/'),
        dds_type_name(M::NAME),
        M::HASH
    )
}

/// A name in a liveliness token: '/' written as '%'.
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// rmw's reliability policy values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reliability {
    Reliable = 1,
    BestEffort = 2,
}

/// The QoS camd's publishers declare: volatile, keep-last, no deadline, lifespan or lease.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    pub reliability: Reliability,
    pub depth: u32,
}

impl Qos {
    /// rmw's default profile (what an empty field stands for).
    const DEFAULT: Qos = Qos {
        reliability: Reliability::Reliable,
        depth: 10,
    };

    /// Images: a slow subscriber loses frames, it never backs up the camera.
    pub const SENSOR_DATA: Qos = Qos {
        reliability: Reliability::BestEffort,
        depth: 5,
    };

    /// The liveliness token's QoS field.
    pub fn keyexpr(&self) -> String {
        let mut out = String::new();
        if self.reliability != Self::DEFAULT.reliability {
            let _ = write!(out, "{}", self.reliability as u8);
        }
        // Durability and history are rmw's defaults (volatile, keep last).
        out.push_str("::,");
        if self.depth != Self::DEFAULT.depth {
            let _ = write!(out, "{}", self.depth);
        }
        // Deadline, lifespan, liveliness and lease: defaults.
        out.push_str(":,:,:,,");
        out
    }
}

/// The node camd appears as in the ROS graph.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Node {
    pub domain: u32,
    /// The Zenoh session's id, as Zenoh prints it.
    pub zid: String,
    /// The node's id in its session.
    pub id: u32,
    /// `/` unless configured.
    pub enclave: String,
    /// e.g. `/` or `/rig1`.
    pub namespace: String,
    pub name: String,
}

impl Node {
    fn prefix(&self, entity: u32, kind: &str) -> String {
        format!(
            "@ros2_lv/{}/{}/{}/{entity}/{kind}/{}/{}/{}",
            self.domain,
            self.zid,
            self.id,
            mangle(&self.enclave),
            mangle(&self.namespace),
            mangle(&self.name)
        )
    }

    /// The node's liveliness token.
    pub fn token(&self) -> String {
        self.prefix(self.id, "NN")
    }

    /// The liveliness token of publisher `entity` (an id unique in the session) of `M` on
    /// `topic` (absolute, e.g. `/camd/port0/image/compressed`).
    pub fn publisher_token<M: Message>(&self, entity: u32, topic: &str, qos: Qos) -> String {
        format!(
            "{}/{}/{}/{}/{}",
            self.prefix(entity, "MP"),
            mangle(topic),
            dds_type_name(M::NAME),
            M::HASH,
            qos.keyexpr()
        )
    }
}

/// A publisher's GID: XXH3-128 of its liveliness token, low half first.
pub fn gid(token: &str) -> [u8; 16] {
    xxhash_rust::xxh3::xxh3_128(token.as_bytes()).to_le_bytes()
}

/// Bytes of [`attachment`].
pub const ATTACHMENT_BYTES: usize = 33;

/// The attachment of a publisher's `sequence`-th sample (from 1), sent at `stamp_ns`.
pub fn attachment(sequence: i64, stamp_ns: i64, gid: &[u8; 16]) -> [u8; ATTACHMENT_BYTES] {
    let mut out = [0u8; ATTACHMENT_BYTES];
    out[..8].copy_from_slice(&sequence.to_le_bytes());
    out[8..16].copy_from_slice(&stamp_ns.to_le_bytes());
    out[16] = 16;
    out[17..].copy_from_slice(gid);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::msgs::CompressedImage;

    fn node() -> Node {
        Node {
            domain: 0,
            zid: "a1b2c3".into(),
            id: 0,
            enclave: "/".into(),
            namespace: "/".into(),
            name: "camd".into(),
        }
    }

    #[test]
    fn data_keys_name_the_dds_type_and_its_hash() {
        assert_eq!(
            data_key::<CompressedImage>(0, "/camd/port0/image/compressed"),
            "0/camd/port0/image/compressed/sensor_msgs::msg::dds_::CompressedImage_/\
             RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a"
        );
        assert_eq!(
            dds_type_name("stereo_msgs/msg/DisparityImage"),
            "stereo_msgs::msg::dds_::DisparityImage_"
        );
    }

    #[test]
    fn qos_lists_only_what_differs_from_rmw_defaults() {
        assert_eq!(Qos::SENSOR_DATA.keyexpr(), "2::,5:,:,:,,");
        assert_eq!(Qos::DEFAULT.keyexpr(), "::,:,:,:,,");
    }

    #[test]
    fn tokens_write_slashes_as_percent() {
        let n = node();
        assert_eq!(n.token(), "@ros2_lv/0/a1b2c3/0/0/NN/%/%/camd");
        assert_eq!(
            n.publisher_token::<CompressedImage>(
                3,
                "/camd/port0/image/compressed",
                Qos::SENSOR_DATA
            ),
            "@ros2_lv/0/a1b2c3/0/3/MP/%/%/camd/%camd%port0%image%compressed/\
             sensor_msgs::msg::dds_::CompressedImage_/\
             RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a/2::,5:,:,:,,"
        );
    }

    #[test]
    fn attachment_is_sequence_stamp_and_gid() {
        let gid = gid("@ros2_lv/0/a1b2c3/0/3/MP");
        let a = attachment(1, 1_700_000_000_000_000_000, &gid);
        assert_eq!(&a[..8], &1i64.to_le_bytes());
        assert_eq!(&a[8..16], &1_700_000_000_000_000_000i64.to_le_bytes());
        assert_eq!(a[16], 16);
        assert_eq!(&a[17..], &gid);
        assert_ne!(gid, super::gid("@ros2_lv/0/a1b2c3/0/4/MP"));
    }

    #[test]
    fn gid_is_xxh3_128_low_half_first() {
        // XXH3-128 of the empty input (the reference implementation's test vector):
        // 0x99aa06d3014798d86001c324468d497f.
        assert_eq!(
            gid(""),
            0x99aa_06d3_0147_98d8_6001_c324_468d_497fu128.to_le_bytes()
        );
    }
}

//! ROS 2 as rmw_zenoh puts it on Zenoh: the messages camd publishes in CDR ([`msgs`] over
//! [`cdr`]), and the key expressions, sample attachments and liveliness tokens that make a
//! Zenoh publication a ROS 2 topic ([`rmw`]), a rig camera's calibration as `CameraInfo`
//! ([`camera_info`]) and the DSI's points as `PointCloud2` ([`points`]). Encoding only: no
//! session, no I/O; the publisher builds on it.

pub mod camera_info;
pub mod cdr;
pub mod msgs;
pub mod points;
pub mod rmw;

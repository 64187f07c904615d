//! ROS 2 as rmw_zenoh puts it on Zenoh: the messages camd publishes in CDR ([`msgs`] over
//! [`cdr`]), and the key expressions, sample attachments and liveliness tokens that make a
//! Zenoh publication a ROS 2 topic ([`rmw`]). Pure encoding: no session, no I/O, nothing of
//! the camera; the publisher builds on it.

pub mod cdr;
pub mod msgs;
pub mod rmw;

//! What camd publishes of each frame: per port the JPEG as `CompressedImage` and the port's
//! calibration as `CameraInfo`; per DSI the disparities as `DisparityImage` and the points as
//! `PointCloud2`. Everything of one frame carries the FPGA's timestamp of that frame as its
//! header stamp.
//!
//! A topic nobody subscribes to costs nothing but the look at its matching status: its
//! message is not encoded.
//!
//! Each source is a `watch` that keeps only the newest value (the image path's per-port
//! fan-out; the tile processor's results), so the image and tile-processor threads never wait
//! on a publisher: a task still busy with one frame finds the newest one next and counts what
//! it skipped.

use std::sync::Arc;
use std::time::Instant;

use tokio::sync::watch;

use super::publish::{RateLimit, RosPublisher};
use crate::circbuf::store::{FrameSnapshot, PortStore};
use crate::images::{ImageService, NewestFrame};
use crate::ros2::camera_info::{Calibration, SensorWindow};
use crate::ros2::msgs::{
    CompressedImage, DisparityImage, Header, Image, Message, RegionOfInterest, Time,
};
use crate::ros2::points;
use crate::tileproc::export;
use crate::tileproc::live::DsiFrame;

/// The `format` of camd's `CompressedImage`s (what image_transport's compressed plugin
/// writes for a colour JPEG).
pub const JPEG_FORMAT: &str = "bgr8; jpeg compressed bgr8";

/// One port's publishers.
pub struct PortTopics {
    pub port: usize,
    pub image: Option<RosPublisher>,
    pub camera_info: Option<(RosPublisher, Calibration)>,
    /// The port's optical frame, e.g. `camd_port0_optical_frame`.
    pub frame_id: String,
    pub limit: RateLimit,
}

/// Frames the image path delivered between the last one handled (`last`: its count of
/// delivered frames then) and this one (`now`): those the task never saw. Frame numbers would
/// also count the frames the compressor skipped.
fn frames_between(last: Option<u64>, now: u64) -> u64 {
    match last {
        Some(last) => now.saturating_sub(last).saturating_sub(1),
        None => 0,
    }
}

/// Publishes the port's frames until the image path stops or `stop` fires.
pub async fn publish_port(
    mut topics: PortTopics,
    mut newest: NewestFrame,
    store: Arc<PortStore>,
    stop: watch::Receiver<bool>,
) {
    let mut last: Option<u64> = None;
    loop {
        tokio::select! {
            changed = newest.changed() => if changed.is_err() { return },
            () = super::stopped(stop.clone()) => return,
        }
        let Some(snapshot) = newest.borrow_and_update().clone() else {
            continue;
        };
        let delivered = store.stats().frames;
        let gap = frames_between(last, delivered);
        last = Some(delivered);
        if let Some(image) = &topics.image {
            image.stats.skipped(gap);
        }
        if !topics.limit.admit(Instant::now()) {
            if let Some(image) = &topics.image {
                image.stats.rate_limited();
            }
            continue;
        }
        publish_frame(&mut topics, &snapshot);
    }
}

fn publish_frame(topics: &mut PortTopics, snapshot: &FrameSnapshot) {
    let header = Header {
        stamp: Time::from_us(snapshot.info.timestamp_us),
        frame_id: &topics.frame_id,
    };
    if let Some(image) = topics.image.as_mut().filter(|p| p.matched()) {
        // The file `/ports/N/img` serves, Exif included (frame number, timestamp, settings),
        // copied once: from the snapshot's pieces into the message.
        let parts = snapshot.parts(true);
        let pieces = parts.each_ref().map(|p| &p[..]);
        let mut cdr = Vec::with_capacity(parts.iter().map(|p| p.len()).sum::<usize>() + 128);
        CompressedImage {
            header,
            format: JPEG_FORMAT,
            data: &pieces,
        }
        .to_cdr(&mut cdr);
        image.put(cdr);
    }
    if let Some((info, calibration)) = topics.camera_info.as_mut().filter(|(p, _)| p.matched()) {
        let window = match &snapshot.settings {
            Some(s) => SensorWindow {
                left: s.window.left,
                top: s.window.top,
                width: s.window.width,
                height: s.window.height,
                binning_x: s.window.decimation_x.max(1),
                binning_y: s.window.decimation_y.max(1),
            },
            // Settings unknown (the past ring no longer had them): the full sensor.
            None => SensorWindow {
                left: 0,
                top: 0,
                width: calibration.width,
                height: calibration.height,
                binning_x: 1,
                binning_y: 1,
            },
        };
        let mut cdr = Vec::new();
        calibration.message(header, &window).to_cdr(&mut cdr);
        info.put(cdr);
    }
}

/// The rig's publishers.
pub struct DsiTopics {
    pub disparity: Option<RosPublisher>,
    pub points: Option<RosPublisher>,
    /// The rig's frame (the reference view's optical frame), e.g. `camd_rig`.
    pub frame_id: String,
    /// Points weaker than this are left out; `None`: the DSI's own threshold (as
    /// `points.ply`).
    pub min_strength: Option<f32>,
    pub limit: RateLimit,
}

/// Publishes each new DSI until `stop` fires. The stamp is the FPGA timestamp of the DSI's
/// frame on port 0 (all ports of a frame share it).
pub async fn publish_dsi(
    mut topics: DsiTopics,
    mut dsis: watch::Receiver<Option<Arc<DsiFrame>>>,
    images: Arc<ImageService>,
    stop: watch::Receiver<bool>,
) {
    loop {
        tokio::select! {
            changed = dsis.changed() => if changed.is_err() { return },
            () = super::stopped(stop.clone()) => return,
        }
        let Some(dsi) = dsis.borrow_and_update().clone() else {
            continue;
        };
        let stats = topics
            .disparity
            .as_ref()
            .or(topics.points.as_ref())
            .map(|p| p.stats.clone());
        let Some(timestamp_us) = images
            .store(0)
            .and_then(|store| store.info(dsi.frame))
            .map(|info| info.timestamp_us)
        else {
            // The frame's record is gone from the ring: without its stamp the DSI cannot be
            // put on the ROS time line with the images.
            if let Some(stats) = &stats {
                stats.skipped(1);
            }
            continue;
        };
        if !topics.limit.admit(Instant::now()) {
            if let Some(stats) = &stats {
                stats.rate_limited();
            }
            continue;
        }
        let header = Header {
            stamp: Time::from_us(timestamp_us),
            frame_id: &topics.frame_id,
        };
        if let Some(disparity) = topics.disparity.as_mut().filter(|p| p.matched()) {
            let mut cdr = Vec::new();
            disparity_message(&dsi, header, &mut cdr);
            disparity.put(cdr);
        }
        if let Some(publisher) = topics.points.as_mut().filter(|p| p.matched()) {
            let min = topics.min_strength.unwrap_or(dsi.min_strength);
            let mut data = Vec::new();
            points::encode_points(&export::points(&dsi, min), &mut data);
            let mut cdr = Vec::new();
            points::point_cloud(header, &data).to_cdr(&mut cdr);
            publisher.put(cdr);
        }
    }
}

/// The DSI as `DisparityImage`: one `32FC1` pixel per tile, in the sensor's pixels (as `f`
/// is, so `Z = f·t/d` holds); tiles without a usable disparity (weaker than the DSI's
/// threshold, or none) read `min_disparity − 1`, below the valid range as the message
/// definition wants.
pub fn disparity_message(dsi: &DsiFrame, header: Header<'_>, out: &mut Vec<u8>) {
    let [min_disparity, max_disparity] = dsi.disparity_range;
    let invalid = min_disparity - 1.0;
    let (width, height) = (dsi.dsi.tiles_x, dsi.dsi.tiles_y);
    let mut pixels = Vec::with_capacity(width * height * 4);
    for ty in 0..height {
        for tx in 0..width {
            let e = dsi.dsi.at(tx, ty);
            let usable = e.disparity.is_finite() && e.strength >= dsi.min_strength;
            let value = if usable { e.disparity } else { invalid };
            pixels.extend_from_slice(&value.to_le_bytes());
        }
    }
    let full = RegionOfInterest {
        x_offset: 0,
        y_offset: 0,
        height: height as u32,
        width: width as u32,
        do_rectify: false,
    };
    DisparityImage {
        header,
        image: Image {
            header,
            height: height as u32,
            width: width as u32,
            encoding: "32FC1",
            is_bigendian: false,
            step: width as u32 * 4,
            data: &pixels,
        },
        f: dsi.rig.focal_px() as f32,
        t: dsi.rig.baseline_m as f32,
        valid_window: full,
        min_disparity,
        max_disparity,
        // Disparities are continuous (sub-pixel from the correlation's peak).
        delta_d: 0.0,
    }
    .to_cdr(out);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_count_the_frames_between() {
        assert_eq!(frames_between(None, 7), 0);
        assert_eq!(frames_between(Some(7), 8), 0);
        assert_eq!(frames_between(Some(7), 10), 2);
        // A count read just before the previous frame's own update.
        assert_eq!(frames_between(Some(8), 8), 0);
    }
}

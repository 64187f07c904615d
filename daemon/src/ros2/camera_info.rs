//! A rig camera's calibration as `sensor_msgs/CameraInfo` states it, and the window a port reads
//! out as the message's binning and region of interest.
//!
//! ROS's conventions (sensor_msgs/CameraInfo.msg, REP 104): `width`/`height`, `K`, `D`, `R` and
//! `P` describe the camera at its full calibrated resolution; `binning_x`/`binning_y` and `roi`
//! say which part of it the image shows and how decimated. In camd's terms:
//! - `K` holds the camera's focal length in pixels and its principal point (pixel centres at
//!   integers, x right, y down, z forward: the optical frame both use);
//! - `D` is `plumb_bob` with camd's radial terms and no tangential ones: `[k1, k2, 0, 0, k3]`
//!   (camd's `r_d = r_u (1 + k1 r² + k2 r⁴ + k3 r⁶)` in units of the focal length is the same
//!   polynomial). A camera's residual correction table has no place in the message;
//! - `R` turns the camera's frame into the rig's reference orientation (where the tile
//!   processor's disparities are measured), and `P` projects points given in the reference
//!   view's frame with the reference view's intrinsics, its fourth column `-f · (the camera's
//!   position − the reference view's)` in x and y, as ROS writes a stereo camera's baseline.

use super::msgs::{CameraInfo, Header, RegionOfInterest};
use crate::tileproc::geometry::Rig;

/// What a port reads out of its sensor: a window in full-resolution pixels and its decimation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SensorWindow {
    pub left: u32,
    pub top: u32,
    pub width: u32,
    pub height: u32,
    /// Decimation (1: none).
    pub binning_x: u32,
    pub binning_y: u32,
}

/// One rig camera's calibration in ROS's terms; [`Calibration::message`] lends it to a
/// `CameraInfo` for each frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    pub width: u32,
    pub height: u32,
    pub d: [f64; 5],
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
}

impl Calibration {
    /// Camera `camera` of `rig`, or `None` if the rig has no such camera.
    pub fn of(rig: &Rig, camera: usize) -> Option<Calibration> {
        let model = rig.cameras.get(camera)?;
        let f = model.focal_px();
        let [cx, cy] = model.principal_point;
        let [k1, k2, k3] = model.distortion.k;
        let reference = &rig.reference;
        let fr = reference.focal_px();
        let [rcx, rcy] = reference.principal_point;
        let offset = |axis: usize| model.position_m[axis] - reference.position_m[axis];
        Some(Calibration {
            width: model.width,
            height: model.height,
            d: [k1, k2, 0.0, 0.0, k3],
            k: [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0],
            r: model.rotation().concat().try_into().ok()?,
            p: [
                fr,
                0.0,
                rcx,
                -fr * offset(0),
                0.0,
                fr,
                rcy,
                -fr * offset(1),
                0.0,
                0.0,
                1.0,
                0.0,
            ],
        })
    }

    /// The camera's `CameraInfo` for a frame read out through `window`.
    pub fn message<'a>(&'a self, header: Header<'a>, window: &SensorWindow) -> CameraInfo<'a> {
        CameraInfo {
            header,
            height: self.height,
            width: self.width,
            distortion_model: "plumb_bob",
            d: &self.d,
            k: self.k,
            r: self.r,
            p: self.p,
            binning_x: window.binning_x,
            binning_y: window.binning_y,
            roi: RegionOfInterest {
                x_offset: window.left,
                y_offset: window.top,
                height: window.height,
                width: window.width,
                do_rectify: false,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::msgs::Time;

    /// Points a few metres in front of the rig, off-axis in every direction.
    const POINTS: [[f64; 3]; 5] = [
        [0.0, 0.0, 5.0],
        [1.2, -0.8, 4.0],
        [-2.0, 1.1, 6.5],
        [0.3, 0.9, 2.0],
        [-0.7, -1.3, 9.0],
    ];

    fn mat(m: &[f64], rows: usize, v: &[f64]) -> Vec<f64> {
        let cols = v.len();
        (0..rows)
            .map(|r| (0..cols).map(|c| m[r * cols + c] * v[c]).sum())
            .collect()
    }

    /// The raw image's pixel of a camera-frame point, as ROS's pinhole + plumb_bob model
    /// (image_geometry, OpenCV) computes it from K and D alone.
    fn ros_raw_pixel(cal: &Calibration, x: [f64; 3]) -> [f64; 2] {
        let (a, b) = (x[0] / x[2], x[1] / x[2]);
        let r2 = a * a + b * b;
        let [k1, k2, p1, p2, k3] = cal.d;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let xd = a * radial + 2.0 * p1 * a * b + p2 * (r2 + 2.0 * a * a);
        let yd = b * radial + p1 * (r2 + 2.0 * b * b) + 2.0 * p2 * a * b;
        let k = &cal.k;
        [k[0] * xd + k[1] * yd + k[2], k[4] * yd + k[5]]
    }

    #[test]
    fn k_and_d_project_as_camds_own_model_does() {
        let rig = Rig::default_quad();
        for camera in 0..rig.cameras.len() {
            // Without the residual table (which the message cannot carry) the models agree
            // exactly; with it, by the table's few tenths of a pixel.
            let with_residual = &rig.cameras[camera];
            let mut model = with_residual.clone();
            model.residual = None;
            let model = &model;
            let cal = Calibration::of(&rig, camera).unwrap();
            for p in POINTS {
                let rel: Vec<f64> = (0..3).map(|i| p[i] - model.position_m[i]).collect();
                // Rig → camera frame: the transpose of R (camera → rig).
                let rt: Vec<f64> = (0..9).map(|i| cal.r[(i % 3) * 3 + i / 3]).collect();
                let x = mat(&rt, 3, &rel);
                let ros = ros_raw_pixel(&cal, [x[0], x[1], x[2]]);
                let camd = model.project(p).unwrap();
                let full = with_residual.project(p).unwrap();
                for axis in 0..2 {
                    assert!(
                        (ros[axis] - camd[axis]).abs() < 1e-6,
                        "camera {camera}, point {p:?}: ROS {ros:?}, camd {camd:?}"
                    );
                    assert!((ros[axis] - full[axis]).abs() < 0.5, "{ros:?} vs {full:?}");
                }
            }
        }
    }

    #[test]
    fn p_projects_reference_frame_points_into_each_rectified_view() {
        let mut rig = Rig::default_quad();
        // ROS's P has no z translation: with the cameras in one plane it is exact.
        for camera in &mut rig.cameras {
            camera.position_m[2] = 0.0;
        }
        rig.set_reference(rig.reference_view);
        let reference = rig.reference.clone();
        for camera in 0..rig.cameras.len() {
            let cal = Calibration::of(&rig, camera).unwrap();
            let position = rig.cameras[camera].position_m;
            for p in POINTS {
                let in_reference: Vec<f64> =
                    (0..3).map(|i| p[i] - reference.position_m[i]).collect();
                let uvw = mat(
                    &cal.p,
                    3,
                    &[in_reference[0], in_reference[1], in_reference[2], 1.0],
                );
                let got = [uvw[0] / uvw[2], uvw[1] / uvw[2]];
                // An ideal camera at this camera's position, facing the reference direction.
                let rel: Vec<f64> = (0..3).map(|i| p[i] - position[i]).collect();
                let f = reference.focal_px();
                let want = [
                    f * rel[0] / rel[2] + reference.principal_point[0],
                    f * rel[1] / rel[2] + reference.principal_point[1],
                ];
                for axis in 0..2 {
                    assert!(
                        (got[axis] - want[axis]).abs() < 1e-6,
                        "camera {camera}, point {p:?}: P gives {got:?}, want {want:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_window_is_the_roi_and_decimation_the_binning() {
        let rig = Rig::default_quad();
        let cal = Calibration::of(&rig, 1).unwrap();
        let window = SensorWindow {
            left: 336,
            top: 424,
            width: 1920,
            height: 1088,
            binning_x: 2,
            binning_y: 2,
        };
        let header = Header {
            stamp: Time::default(),
            frame_id: "camd_port1_optical",
        };
        let m = cal.message(header, &window);
        assert_eq!((m.width, m.height), (2592, 1936));
        assert_eq!((m.binning_x, m.binning_y), (2, 2));
        assert_eq!(
            (m.roi.x_offset, m.roi.y_offset, m.roi.width, m.roi.height),
            (336, 424, 1920, 1088)
        );
        assert_eq!(m.distortion_model, "plumb_bob");
        assert!(Calibration::of(&rig, 4).is_none());
    }
}

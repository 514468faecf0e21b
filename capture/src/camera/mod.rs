//! The overhead camera over the cage (section 3): where its images come
//! from ([`source`]), how the emulator draws them ([`render`]), and how the
//! red marker ball is found in them ([`tracker`]). The fitness of a
//! hardware trial is the marker's displacement in camera pixels between the
//! image before and the image after it.

pub mod render;
pub mod source;
pub mod tracker;
#[cfg(target_os = "linux")]
pub mod v4l2;

use nonaped_schemas::proto;
use serde::{Deserialize, Serialize};

/// The paper's cage: 3.05 m by 1.22 m.
pub const CAGE_LENGTH_M: f64 = 3.05;
pub const CAGE_WIDTH_M: f64 = 1.22;

/// How camera pixels map onto the cage, and what the marker looks like:
/// the camera's configuration file (TOML), all keys optional.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// The cage's corners in the image: left, top, right, bottom pixel
    /// edges (x right, y down). The cage's +x (the robot's forward) is the
    /// image's +x; its +y (left) is the image's -y.
    pub cage_px: [f64; 4],
    /// The cage's size in metres.
    pub cage_m: [f64; 2],
    /// The marker ball's radius.
    pub marker_radius_m: f64,
    /// A pixel is red when its red channel exceeds the larger of green and
    /// blue by this much (0–255).
    pub red_threshold: f64,
    /// A red blob is the marker when its area is within these factors of
    /// the ball's area in pixels.
    pub area_range: [f64; 2],
    /// When the marker is within this distance of the cage's wall the run
    /// pauses for the robot to be carried back.
    pub edge_margin_m: f64,
    /// The quality (1–100) the host records camera images at, as JPEG
    /// (frames that come as JPEG are recorded as they came). The marker is
    /// found in the image as recorded.
    pub jpeg_quality: u8,
}

/// The default JPEG quality: both images of an evaluation in about 80 KiB
/// (PNG: 1.1 MiB), the tracker within 0.06 px on the emulator's images.
pub const DEFAULT_JPEG_QUALITY: u8 = 85;

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            cage_px: [20.0, 20.0, 820.0, 340.0],
            cage_m: [CAGE_LENGTH_M, CAGE_WIDTH_M],
            marker_radius_m: 0.03,
            red_threshold: 45.0,
            area_range: [0.35, 2.5],
            edge_margin_m: 0.25,
            jpeg_quality: DEFAULT_JPEG_QUALITY,
        }
    }
}

/// A camera configuration that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CameraConfigError {
    #[error("cannot read {path}")]
    Read {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a camera configuration")]
    Parse {
        path: std::path::PathBuf,
        source: Box<toml::de::Error>,
    },
    #[error("camera configuration: {0}")]
    Invalid(String),
}

impl CameraConfig {
    pub fn from_toml_file(path: &std::path::Path) -> Result<CameraConfig, CameraConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| CameraConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        let config: CameraConfig =
            toml::from_str(&text).map_err(|source| CameraConfigError::Parse {
                path: path.to_owned(),
                source: Box::new(source),
            })?;
        config.validate()?;
        Ok(config)
    }

    pub fn validate(&self) -> Result<(), CameraConfigError> {
        let [l, t, r, b] = self.cage_px;
        if !(r > l && b > t && l >= 0.0 && t >= 0.0) {
            return Err(CameraConfigError::Invalid(format!(
                "cage_px {:?} is not a rectangle (left < right, top < bottom, not negative)",
                self.cage_px
            )));
        }
        if !(self.cage_m[0] > 0.0 && self.cage_m[1] > 0.0 && self.marker_radius_m > 0.0) {
            return Err(CameraConfigError::Invalid(
                "cage_m and marker_radius_m must be positive".to_owned(),
            ));
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err(CameraConfigError::Invalid(format!(
                "jpeg_quality {} must be 1 to 100",
                self.jpeg_quality
            )));
        }
        if !(self.area_range[0] > 0.0 && self.area_range[1] > self.area_range[0]) {
            return Err(CameraConfigError::Invalid(
                "area_range must be two increasing positive factors".to_owned(),
            ));
        }
        Ok(())
    }

    /// Pixels per metre along x and y.
    pub fn scale(&self) -> (f64, f64) {
        let [l, t, r, b] = self.cage_px;
        ((r - l) / self.cage_m[0], (b - t) / self.cage_m[1])
    }

    /// The marker's radius in pixels.
    pub fn marker_radius_px(&self) -> f64 {
        let (sx, sy) = self.scale();
        self.marker_radius_m * (sx * sy).sqrt()
    }

    /// The image size the calibration implies: the cage plus its margin on every side.
    pub fn image_size(&self) -> (u32, u32) {
        let [l, t, r, b] = self.cage_px;
        ((r + l).ceil() as u32, (b + t).ceil() as u32)
    }

    /// Where a point of the cage (metres from its centre, x forward, y
    /// left) is in the image.
    pub fn to_pixel(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        let [l, t, r, b] = self.cage_px;
        let (sx, sy) = self.scale();
        ((l + r) / 2.0 + x_m * sx, (t + b) / 2.0 - y_m * sy)
    }

    /// Where a pixel is in the cage.
    pub fn to_cage(&self, u_px: f64, v_px: f64) -> (f64, f64) {
        let [l, t, r, b] = self.cage_px;
        let (sx, sy) = self.scale();
        ((u_px - (l + r) / 2.0) / sx, ((t + b) / 2.0 - v_px) / sy)
    }

    /// The cage, as a record keeps it (`/run`'s `cage`).
    pub fn cage(&self) -> proto::Cage {
        let [length_m, width_m] = self.cage_m;
        proto::Cage {
            length_m,
            width_m,
            edge_margin_m: self.edge_margin_m,
        }
    }

    /// Whether a point of the cage is within the edge margin of a wall.
    pub fn near_edge(&self, x_m: f64, y_m: f64) -> bool {
        self.cage().wall_distance_m(x_m, y_m) < self.edge_margin_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixels_and_cage_positions_map_both_ways() {
        let config = CameraConfig::default();
        let (sx, sy) = config.scale();
        assert!((sx - 800.0 / 3.05).abs() < 1e-9 && (sy - 320.0 / 1.22).abs() < 1e-9);
        assert_eq!(config.to_pixel(0.0, 0.0), (420.0, 180.0));
        // Forward is right, left is up.
        let (u, v) = config.to_pixel(1.0, 0.5);
        assert!(u > 420.0 && v < 180.0);
        let (x, y) = config.to_cage(u, v);
        assert!((x - 1.0).abs() < 1e-12 && (y - 0.5).abs() < 1e-12);
        assert!(config.near_edge(1.4, 0.0) && !config.near_edge(0.5, 0.2));
        assert_eq!(config.image_size(), (840, 360));
    }
}

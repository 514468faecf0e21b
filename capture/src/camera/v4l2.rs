//! A Video4Linux capture device as the overhead camera (`--camera
//! v4l2:/dev/videoN`), through linuxvideo (the kernel's V4L2 ioctls, no C
//! library). Each capture opens the device, lets a few frames pass (a
//! camera hands out frames it buffered before it was asked) and keeps the
//! next, converted to RGB and encoded as PNG for the record.

use std::path::{Path, PathBuf};

use image::RgbImage;
use linuxvideo::format::{PixFormat, PixelFormat};
use linuxvideo::{BufType, Device};

use super::source::Frame;

/// Frames dropped before the one kept.
const STALE_FRAMES: usize = 3;

/// The camera at a V4L2 device node.
#[derive(Debug, Clone)]
pub struct V4l2Camera {
    pub device: PathBuf,
}

/// The pixel formats converted here, in order of preference.
const FORMATS: [PixelFormat; 3] = [PixelFormat::RGB3, PixelFormat::ABGR32, PixelFormat::YUYV];

impl V4l2Camera {
    pub fn capture(&self) -> Result<Frame, String> {
        let at =
            |what: &str, err: std::io::Error| format!("{}: {what}: {err}", self.device.display());
        let device = Device::open(&self.device).map_err(|e| at("cannot open", e))?;
        let offered: Vec<PixelFormat> = device
            .formats(BufType::VIDEO_CAPTURE)
            .filter_map(|f| f.ok().map(|f| f.pixel_format()))
            .collect();
        let format = FORMATS
            .into_iter()
            .find(|f| offered.contains(f))
            .ok_or_else(|| {
                format!(
                    "{}: offers none of RGB3, AR24, YUYV (it offers {offered:?})",
                    self.device.display()
                )
            })?;
        let capture = device
            .video_capture(PixFormat::new(u32::MAX, u32::MAX, format))
            .map_err(|e| at("cannot start capturing", e))?;
        let (width, height) = (capture.format().width(), capture.format().height());
        let stride = capture.format().bytes_per_line() as usize;
        let mut stream = capture.into_stream().map_err(|e| at("cannot stream", e))?;
        for _ in 0..STALE_FRAMES {
            stream
                .dequeue(|_| Ok(()))
                .map_err(|e| at("cannot read a frame", e))?;
        }
        let unix_ns = crate::link::unix_now_ns();
        let image = stream
            .dequeue(|buffer| Ok(to_rgb(&buffer, format, width, height, stride)))
            .map_err(|e| at("cannot read a frame", e))?
            .ok_or_else(|| format!("{}: a frame shorter than its format", self.device.display()))?;
        let data = super::render::encode_png(&image).map_err(|e| e.to_string())?;
        Ok(Frame {
            unix_ns,
            format: "png".to_owned(),
            data,
            frame_id: frame_id(&self.device),
        })
    }
}

fn frame_id(device: &Path) -> String {
    device
        .file_name()
        .map_or_else(|| "v4l2".to_owned(), |n| n.to_string_lossy().into_owned())
}

/// One frame as RGB; `None` when the buffer is too short for its format.
fn to_rgb(
    data: &[u8],
    format: PixelFormat,
    width: u32,
    height: u32,
    stride: usize,
) -> Option<RgbImage> {
    let row = |y: u32| data.get(y as usize * stride..);
    let mut image = RgbImage::new(width, height);
    for y in 0..height {
        let line = row(y)?;
        for x in 0..width {
            let xi = x as usize;
            let rgb = match format {
                f if f == PixelFormat::RGB3 => {
                    let p = line.get(3 * xi..3 * xi + 3)?;
                    [p[0], p[1], p[2]]
                }
                f if f == PixelFormat::ABGR32 => {
                    // Bytes B G R A.
                    let p = line.get(4 * xi..4 * xi + 4)?;
                    [p[2], p[1], p[0]]
                }
                _ => {
                    // YUYV: two pixels share U and V.
                    let pair = line.get(4 * (xi / 2)..4 * (xi / 2) + 4)?;
                    let luma = if xi.is_multiple_of(2) {
                        pair[0]
                    } else {
                        pair[2]
                    };
                    yuv_to_rgb(luma, pair[1], pair[3])
                }
            };
            image.put_pixel(x, y, image::Rgb(rgb));
        }
    }
    Some(image)
}

/// BT.601 limited range, as webcams send.
fn yuv_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let c = (f64::from(y) - 16.0) * 1.164;
    let d = f64::from(u) - 128.0;
    let e = f64::from(v) - 128.0;
    let clamp = |x: f64| x.round().clamp(0.0, 255.0) as u8;
    [
        clamp(c + 1.596 * e),
        clamp(c - 0.392 * d - 0.813 * e),
        clamp(c + 2.017 * d),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_convert_to_rgb_whatever_the_pixel_format() {
        // Pure red in each format, 2 × 1 pixels.
        let rgb = to_rgb(&[255, 0, 0, 255, 0, 0], PixelFormat::RGB3, 2, 1, 6).expect("rgb");
        assert_eq!(rgb.get_pixel(1, 0).0, [255, 0, 0]);
        let bgra = to_rgb(
            &[0, 0, 255, 255, 0, 0, 255, 255],
            PixelFormat::ABGR32,
            2,
            1,
            8,
        )
        .expect("bgra");
        assert_eq!(bgra.get_pixel(0, 0).0, [255, 0, 0]);
        // BT.601 red: Y 81, U 90, V 240.
        let yuyv = to_rgb(&[81, 90, 81, 240], PixelFormat::YUYV, 2, 1, 4).expect("yuyv");
        let [r, g, b] = yuyv.get_pixel(1, 0).0;
        assert!(r > 250 && g < 5 && b < 5, "{r} {g} {b}");
        assert!(to_rgb(&[0; 5], PixelFormat::RGB3, 2, 1, 6).is_none());
    }
}

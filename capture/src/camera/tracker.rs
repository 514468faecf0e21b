//! Finding the red marker ball in an overhead image: the pixels markedly
//! redder than they are green or blue, their 8-connected blobs, the blobs
//! of the ball's size and round shape, and the redness-weighted centroid
//! of the one that is left, to a fraction of a pixel.
//!
//! No blob like the ball, or more than one, is not a position: the trial is
//! failed, never scored 0.

use image::RgbImage;
use nonaped_schemas::proto;

use super::CameraConfig;

/// The marker found in one image, or why not.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// The weighted centroid, pixels (x right, y down, the top-left
    /// corner of the image at (0, 0)).
    pub position_px: Option<(f64, f64)>,
    pub area_px: u32,
    /// Red blobs seen, and those shaped like the ball.
    pub blobs: u32,
    pub candidates: u32,
    pub error: Option<String>,
}

impl Detection {
    /// The `/camera/marker` message of this detection (without its
    /// evaluation, attempt and image).
    pub fn to_message(
        &self,
        config: &CameraConfig,
        phase: proto::CameraPhase,
    ) -> proto::MarkerDetection {
        let (u, v) = self.position_px.unwrap_or((f64::NAN, f64::NAN));
        let (x, y) = config.to_cage(u, v);
        proto::MarkerDetection {
            phase: phase as i32,
            found: self.position_px.is_some(),
            u_px: u,
            v_px: v,
            area_px: self.area_px,
            blobs: self.blobs,
            candidates: self.candidates,
            error: self.error.clone().unwrap_or_default(),
            x_m: x,
            y_m: y,
            ..Default::default()
        }
    }
}

/// One 8-connected blob of red pixels.
#[derive(Debug, Clone)]
struct Blob {
    area: u32,
    min: (u32, u32),
    max: (u32, u32),
}

impl Blob {
    fn width(&self) -> u32 {
        self.max.0 - self.min.0 + 1
    }

    fn height(&self) -> u32 {
        self.max.1 - self.min.1 + 1
    }
}

/// How much redder than green and blue a pixel is.
fn redness(image: &RgbImage, x: u32, y: u32) -> f64 {
    let [r, g, b] = image.get_pixel(x, y).0.map(f64::from);
    r - g.max(b)
}

/// Finds the marker in `image`.
pub fn find_marker(image: &RgbImage, config: &CameraConfig) -> Detection {
    let threshold = config.red_threshold;
    let blobs = red_blobs(image, threshold);
    let radius = config.marker_radius_px();
    let ball_area = std::f64::consts::PI * radius * radius;
    let [low, high] = config.area_range;
    let round: Vec<&Blob> = blobs
        .iter()
        .filter(|blob| {
            let area = f64::from(blob.area);
            let (w, h) = (f64::from(blob.width()), f64::from(blob.height()));
            let aspect = w.max(h) / w.min(h);
            let fill = area / (w * h);
            area >= low * ball_area && area <= high * ball_area && aspect <= 1.5 && fill >= 0.55
        })
        .collect();
    let mut detection = Detection {
        position_px: None,
        area_px: 0,
        blobs: blobs.len() as u32,
        candidates: round.len() as u32,
        error: None,
    };
    match round.as_slice() {
        [] => {
            detection.error = Some(format!(
                "no marker: none of the {} red blobs is a ball of about {:.0} px²",
                blobs.len(),
                ball_area
            ))
        }
        [blob] => {
            detection.area_px = blob.area;
            detection.position_px = Some(centroid(image, blob, threshold));
        }
        many => {
            detection.error = Some(format!(
                "{} marker-like blobs: the marker is ambiguous",
                many.len()
            ))
        }
    }
    detection
}

/// The image's red blobs (8-connected pixels redder than `threshold`).
fn red_blobs(image: &RgbImage, threshold: f64) -> Vec<Blob> {
    let (width, height) = image.dimensions();
    let mut labels = vec![0u32; (width * height) as usize];
    let mut blobs: Vec<Blob> = Vec::new();
    let mut stack = Vec::new();
    for y in 0..height {
        for x in 0..width {
            let index = (y * width + x) as usize;
            if labels[index] != 0 || redness(image, x, y) <= threshold {
                continue;
            }
            let label = blobs.len() as u32 + 1;
            let mut blob = Blob {
                area: 0,
                min: (x, y),
                max: (x, y),
            };
            labels[index] = label;
            stack.push((x, y));
            while let Some((px, py)) = stack.pop() {
                blob.area += 1;
                blob.min = (blob.min.0.min(px), blob.min.1.min(py));
                blob.max = (blob.max.0.max(px), blob.max.1.max(py));
                for (dx, dy) in [
                    (-1i64, -1i64),
                    (0, -1),
                    (1, -1),
                    (-1, 0),
                    (1, 0),
                    (-1, 1),
                    (0, 1),
                    (1, 1),
                ] {
                    let (nx, ny) = (i64::from(px) + dx, i64::from(py) + dy);
                    if nx < 0 || ny < 0 || nx >= i64::from(width) || ny >= i64::from(height) {
                        continue;
                    }
                    let (nx, ny) = (nx as u32, ny as u32);
                    let n = (ny * width + nx) as usize;
                    if labels[n] == 0 && redness(image, nx, ny) > threshold {
                        labels[n] = label;
                        stack.push((nx, ny));
                    }
                }
            }
            blobs.push(blob);
        }
    }
    blobs
}

/// The redness-weighted centroid around a blob: every pixel of its box,
/// grown by two pixels to take in its partly covered edge, weighs its
/// redness above the floor's (pixel centres at +0.5).
fn centroid(image: &RgbImage, blob: &Blob, threshold: f64) -> (f64, f64) {
    let (width, height) = image.dimensions();
    let floor = threshold * 0.3;
    let (x0, y0) = (blob.min.0.saturating_sub(2), blob.min.1.saturating_sub(2));
    let (x1, y1) = (
        (blob.max.0 + 2).min(width - 1),
        (blob.max.1 + 2).min(height - 1),
    );
    let (mut sum, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let w = (redness(image, x, y) - floor).max(0.0);
            sum += w;
            sx += w * (f64::from(x) + 0.5);
            sy += w * (f64::from(y) + 0.5);
        }
    }
    (sx / sum, sy / sum)
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::camera::render::{Scene, Strip, render};

    #[test]
    fn the_marker_is_found_within_half_a_pixel_whatever_the_noise_lighting_and_place() {
        let config = CameraConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let [l, t, r, b] = config.cage_px;
        let mut worst = 0.0f64;
        for i in 0..60 {
            let mut scene = Scene::random(&config, &mut rng);
            scene.noise = [0.0, 3.0, 6.0, 10.0][i % 4];
            scene.unevenness = [0.0, 0.2, 0.4, 0.55][i / 4 % 4];
            let truth = loop {
                let p = (
                    rng.random_range(l + 15.0..r - 15.0),
                    rng.random_range(t + 15.0..b - 15.0),
                );
                let clear = scene.distractor.is_none_or(|s: Strip| {
                    (p.0 - s.center_px.0).hypot(p.1 - s.center_px.1) > s.length_px / 2.0 + 20.0
                });
                if clear {
                    break p;
                }
            };
            let image = render(&config, &scene, Some(truth), &mut rng);
            let found = find_marker(&image, &config);
            let (u, v) = found
                .position_px
                .unwrap_or_else(|| panic!("image {i}: {found:?}"));
            let error = (u - truth.0).hypot(v - truth.1);
            worst = worst.max(error);
            assert!(
                error < 0.5,
                "image {i}: {error} px off (noise {}, unevenness {})",
                scene.noise,
                scene.unevenness
            );
            // The distractor is seen and rejected.
            assert!(found.blobs >= 2 && found.candidates == 1);
        }
        println!("marker tracker: worst error {worst:.3} px over 60 images");
    }

    #[test]
    fn on_the_recorded_jpeg_the_marker_is_still_within_half_a_pixel_at_a_tenth_of_the_size() {
        // What the host records (JPEG at the default quality) and tracks
        // on: 40 random scenes as JPEG (and 4 of them as PNG, for the size).
        let config = CameraConfig::default();
        let quality = crate::camera::DEFAULT_JPEG_QUALITY;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let [l, t, r, b] = config.cage_px;
        let (mut worst, mut jpeg_bytes, mut png_bytes) = (0.0f64, 0, 0);
        for i in 0..40 {
            let scene = Scene::random(&config, &mut rng);
            let truth = (
                rng.random_range(l + 60.0..r - 60.0),
                rng.random_range(t + 60.0..b - 60.0),
            );
            let image = render(&config, &scene, Some(truth), &mut rng);
            let jpeg = crate::camera::render::encode_jpeg(&image, quality).expect("encodes");
            jpeg_bytes += jpeg.len();
            if i < 4 {
                png_bytes += 10
                    * crate::camera::render::encode_png(&image)
                        .expect("encodes")
                        .len();
            }
            let back = image::load_from_memory_with_format(&jpeg, image::ImageFormat::Jpeg)
                .expect("decodes")
                .to_rgb8();
            let found = find_marker(&back, &config);
            let (u, v) = found
                .position_px
                .unwrap_or_else(|| panic!("image {i}: {found:?}"));
            worst = worst.max((u - truth.0).hypot(v - truth.1));
        }
        println!(
            "JPEG at quality {quality}: {} KiB an image (PNG {} KiB), worst error {worst:.3} px",
            jpeg_bytes / 40 / 1024,
            png_bytes / 40 / 1024
        );
        assert!(worst < 0.5, "{worst} px");
        // Both images of an evaluation within 150 KiB.
        assert!(
            2 * jpeg_bytes / 40 <= 150 * 1024,
            "{} bytes an image",
            jpeg_bytes / 40
        );
        assert!(jpeg_bytes * 10 < png_bytes);
    }

    #[test]
    fn no_ball_or_two_balls_is_no_position() {
        let config = CameraConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..8 {
            let scene = Scene::random(&config, &mut rng);
            let hidden = find_marker(&render(&config, &scene, None, &mut rng), &config);
            assert_eq!(hidden.position_px, None);
            assert!(
                hidden
                    .error
                    .as_deref()
                    .is_some_and(|e| e.starts_with("no marker")),
                "{hidden:?}"
            );
        }
        // Two balls: ambiguous.
        let scene = Scene {
            distractor: None,
            ..Scene::random(&config, &mut rng)
        };
        let mut image = render(&config, &scene, Some((200.0, 100.0)), &mut rng);
        let other = render(&config, &scene, Some((600.0, 250.0)), &mut rng);
        for (x, y, p) in other.enumerate_pixels() {
            if (f64::from(x) - 600.0).hypot(f64::from(y) - 250.0) < 15.0 {
                image.put_pixel(x, y, *p);
            }
        }
        let two = find_marker(&image, &config);
        assert_eq!(two.position_px, None);
        assert_eq!(two.candidates, 2);
    }
}

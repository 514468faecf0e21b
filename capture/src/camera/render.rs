//! The emulator's overhead camera: the cage from above, as the real camera
//! sees it, with what makes tracking hard: sensor noise, uneven lighting
//! (a bright spot and dark corners) and a red distractor (a strip of red
//! tape) somewhere in the cage. The ball is drawn with its edge pixels
//! partly covered, so its true centre is known to a fraction of a pixel.

use image::{Rgb, RgbImage};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::CameraConfig;

/// What the camera sees besides the ball.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Standard deviation of the sensor noise per channel (0–255).
    pub noise: f64,
    /// How uneven the lighting is: 0 flat, 0.5 the corners at half the
    /// brightness of the brightest spot.
    pub unevenness: f64,
    /// Where the bright spot is, as fractions of the image's width and height.
    pub light_at: (f64, f64),
    /// A red strip: centre (pixels), length and width (pixels), angle (radians).
    pub distractor: Option<Strip>,
}

/// A red rectangle: tape on the floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Strip {
    pub center_px: (f64, f64),
    pub length_px: f64,
    pub width_px: f64,
    pub angle: f64,
}

impl Scene {
    /// A scene drawn from `rng`: moderate noise and lighting, a strip of
    /// tape along one of the cage's long walls, inside the edge margin: the
    /// run carries the robot back from there after a trial, but a trial
    /// can end with the marker on the tape (one red blob, not a ball: a
    /// failed attempt, as with a real cage's clutter).
    pub fn random(config: &CameraConfig, rng: &mut ChaCha8Rng) -> Scene {
        let [l, t, r, b] = config.cage_px;
        let (_, sy) = config.scale();
        let inset = (config.edge_margin_m * sy / 2.0).max(6.0);
        let y = if rng.random_bool(0.5) {
            t + inset
        } else {
            b - inset
        };
        Scene {
            noise: 4.0,
            unevenness: 0.35,
            light_at: (rng.random_range(0.3..0.7), rng.random_range(0.3..0.7)),
            distractor: Some(Strip {
                center_px: (rng.random_range(l + 60.0..r - 60.0), y),
                length_px: 70.0,
                width_px: 7.0,
                angle: rng.random_range(-0.2..0.2),
            }),
        }
    }
}

const FLOOR: [f64; 3] = [118.0, 116.0, 110.0];
const WALL: [f64; 3] = [60.0, 62.0, 66.0];
const BALL: [f64; 3] = [205.0, 38.0, 34.0];
const TAPE: [f64; 3] = [190.0, 40.0, 45.0];

/// Draws the cage with the ball centred at `marker_px` (none: hidden).
pub fn render(
    config: &CameraConfig,
    scene: &Scene,
    marker_px: Option<(f64, f64)>,
    rng: &mut ChaCha8Rng,
) -> RgbImage {
    let (width, height) = config.image_size();
    let [l, t, r, b] = config.cage_px;
    let radius = config.marker_radius_px();
    let (lx, ly) = (
        scene.light_at.0 * f64::from(width),
        scene.light_at.1 * f64::from(height),
    );
    let reach = f64::from(width.max(height));
    let normal = rand_distr_normal;
    RgbImage::from_fn(width, height, |u, v| {
        let (x, y) = (f64::from(u) + 0.5, f64::from(v) + 0.5);
        let inside = x >= l && x < r && y >= t && y < b;
        let mut colour = if inside { FLOOR } else { WALL };
        if let Some(strip) = scene.distractor {
            let c = coverage(|sx, sy| in_strip(&strip, sx, sy), x, y);
            colour = mix(colour, TAPE, c);
        }
        if let Some((mu, mv)) = marker_px {
            let c = coverage(
                |sx, sy| (sx - mu).powi(2) + (sy - mv).powi(2) <= radius * radius,
                x,
                y,
            );
            colour = mix(colour, BALL, c);
        }
        let d = ((x - lx).powi(2) + (y - ly).powi(2)).sqrt() / reach;
        let light = 1.0 - scene.unevenness * d.min(1.0);
        let px = colour.map(|c| {
            (c * light + normal(rng) * scene.noise)
                .round()
                .clamp(0.0, 255.0) as u8
        });
        Rgb(px)
    })
}

/// Encodes an image as PNG.
pub fn encode_png(image: &RgbImage) -> Result<Vec<u8>, image::ImageError> {
    let mut out = std::io::Cursor::new(Vec::new());
    image.write_to(&mut out, image::ImageFormat::Png)?;
    Ok(out.into_inner())
}

/// Encodes an image as baseline JPEG at `quality` (1 to 100).
pub fn encode_jpeg(image: &RgbImage, quality: u8) -> Result<Vec<u8>, image::ImageError> {
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100))
        .encode_image(image)?;
    Ok(out)
}

/// The fraction of pixel (x, y)'s area (centre coordinates) where `inside`
/// holds, on an 8×8 grid, computed only near an edge.
fn coverage(inside: impl Fn(f64, f64) -> bool, x: f64, y: f64) -> f64 {
    let corners = [(-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)];
    let n = corners
        .iter()
        .filter(|(dx, dy)| inside(x + dx, y + dy))
        .count();
    // All four corners agree: the pixel is (almost always) all in or all
    // out; objects here are several pixels across.
    if n == 0 && !inside(x, y) {
        return 0.0;
    }
    if n == 4 {
        return 1.0;
    }
    let mut hits = 0;
    for i in 0..8 {
        for j in 0..8 {
            let sx = x - 0.5 + (f64::from(i) + 0.5) / 8.0;
            let sy = y - 0.5 + (f64::from(j) + 0.5) / 8.0;
            hits += u32::from(inside(sx, sy));
        }
    }
    f64::from(hits) / 64.0
}

fn in_strip(strip: &Strip, x: f64, y: f64) -> bool {
    let (dx, dy) = (x - strip.center_px.0, y - strip.center_px.1);
    let (s, c) = strip.angle.sin_cos();
    let along = dx * c + dy * s;
    let across = -dx * s + dy * c;
    along.abs() <= strip.length_px / 2.0 && across.abs() <= strip.width_px / 2.0
}

fn mix(a: [f64; 3], b: [f64; 3], c: f64) -> [f64; 3] {
    [0, 1, 2].map(|i| a[i] * (1.0 - c) + b[i] * c)
}

/// A standard normal draw (Box–Muller).
fn rand_distr_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

//! A Video4Linux capture device as the overhead camera (`--camera
//! v4l2:/dev/videoN`), through linuxvideo (the kernel's V4L2 ioctls, no C
//! library). The device is opened once, on a thread of its own that keeps
//! it streaming: the first frames are let pass while the camera's exposure
//! settles, then the newest frame is always at hand, and a capture takes
//! the first frame taken after it was asked for. MJPEG frames (what most
//! webcams give at full size) are kept as the JPEG they are; RGB, BGRA and
//! YUYV frames are converted to RGB and recorded as the host records
//! images.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use image::RgbImage;
use linuxvideo::format::{PixFormat, PixelFormat};
use linuxvideo::{BufType, Device};

use super::source::Frame;

/// Frames let pass after the device starts streaming, for its exposure
/// and white balance to settle (about a second at 30 frames/s).
pub const WARM_UP_FRAMES: usize = 30;

/// The camera at a V4L2 device node.
#[derive(Debug, Clone)]
pub struct V4l2Camera {
    pub device: PathBuf,
}

/// The pixel formats taken, in order of preference.
const FORMATS: [PixelFormat; 4] = [
    PixelFormat::RGB3,
    PixelFormat::ABGR32,
    PixelFormat::YUYV,
    PixelFormat::MJPG,
];

/// Where frames come from, one at a time, blocking: a streaming device (or
/// a test's fake).
pub trait FrameSource: Send + 'static {
    fn next_frame(&mut self) -> Result<Frame, String>;
}

/// A device streaming in one of [`FORMATS`].
pub struct DeviceStream {
    stream: linuxvideo::stream::ReadStream,
    format: PixelFormat,
    width: u32,
    height: u32,
    stride: usize,
    frame_id: String,
    device: PathBuf,
}

impl std::fmt::Debug for DeviceStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DeviceStream")
            .field("device", &self.device)
            .field("width", &self.width)
            .field("height", &self.height)
            .finish_non_exhaustive()
    }
}

impl V4l2Camera {
    /// Opens the device and starts it streaming.
    pub fn open(&self) -> Result<DeviceStream, String> {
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
                    "{}: offers none of RGB3, AR24, YUYV, MJPG (it offers {offered:?})",
                    self.device.display()
                )
            })?;
        let capture = device
            .video_capture(PixFormat::new(u32::MAX, u32::MAX, format))
            .map_err(|e| at("cannot start capturing", e))?;
        let (width, height) = (capture.format().width(), capture.format().height());
        let stride = capture.format().bytes_per_line() as usize;
        let stream = capture.into_stream().map_err(|e| at("cannot stream", e))?;
        Ok(DeviceStream {
            stream,
            format,
            width,
            height,
            stride,
            frame_id: frame_id(&self.device),
            device: self.device.clone(),
        })
    }
}

impl FrameSource for DeviceStream {
    fn next_frame(&mut self) -> Result<Frame, String> {
        let (format, width, height, stride) = (self.format, self.width, self.height, self.stride);
        let frame = self
            .stream
            .dequeue(|buffer| {
                let unix_ns = crate::link::unix_now_ns();
                if format == PixelFormat::MJPG {
                    return Ok(Some((unix_ns, "jpeg", buffer.to_vec())));
                }
                let Some(image) = to_rgb(&buffer, format, width, height, stride) else {
                    return Ok(None);
                };
                // Kept lossless until the host records it.
                let png = super::render::encode_png(&image).map_err(std::io::Error::other)?;
                Ok(Some((unix_ns, "png", png)))
            })
            .map_err(|e| format!("{}: cannot read a frame: {e}", self.device.display()))?
            .ok_or_else(|| format!("{}: a frame shorter than its format", self.device.display()))?;
        let (unix_ns, format, data) = frame;
        Ok(Frame {
            unix_ns,
            format: format.to_owned(),
            data,
            frame_id: self.frame_id.clone(),
        })
    }
}

/// What the streaming thread shares: the newest frame, or why it stopped.
#[derive(Default)]
struct Latest {
    frame: Option<Frame>,
    failed: Option<String>,
    /// Frames taken since warm-up.
    count: u64,
    /// While a trial is followed: the frames kept, one per period at most.
    track: Option<Track>,
}

/// Frames kept for a track: at most one each `period_ns`.
struct Track {
    period_ns: u64,
    next_ns: u64,
    frames: Vec<Frame>,
}

/// A camera kept streaming on a thread of its own.
pub struct LiveCamera {
    latest: Arc<(Mutex<Latest>, Condvar)>,
}

impl std::fmt::Debug for LiveCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LiveCamera")
    }
}

impl LiveCamera {
    /// Streams from `open`'s source on a thread of its own, letting
    /// `warm_up` frames pass first.
    pub fn start<S: FrameSource>(
        open: impl FnOnce() -> Result<S, String> + Send + 'static,
        warm_up: usize,
    ) -> Result<LiveCamera, String> {
        let latest: Arc<(Mutex<Latest>, Condvar)> = Arc::default();
        let shared = Arc::clone(&latest);
        std::thread::Builder::new()
            .name("camera".to_owned())
            .spawn(move || {
                let (state, fresh) = &*shared;
                let fail = |why: String| {
                    if let Ok(mut latest) = state.lock() {
                        latest.failed = Some(why);
                    }
                    fresh.notify_all();
                };
                let mut source = match open() {
                    Ok(source) => source,
                    Err(why) => return fail(why),
                };
                for _ in 0..warm_up {
                    if let Err(why) = source.next_frame() {
                        return fail(why);
                    }
                }
                loop {
                    match source.next_frame() {
                        Ok(frame) => {
                            if let Ok(mut latest) = state.lock() {
                                if let Some(track) = latest.track.as_mut()
                                    && frame.unix_ns >= track.next_ns
                                {
                                    track.next_ns = frame.unix_ns + track.period_ns;
                                    track.frames.push(frame.clone());
                                }
                                latest.frame = Some(frame);
                                latest.count += 1;
                            }
                            fresh.notify_all();
                        }
                        Err(why) => return fail(why),
                    }
                }
            })
            .map_err(|err| format!("cannot start the camera's thread: {err}"))?;
        Ok(LiveCamera { latest })
    }

    /// Keeps the frames streamed from now on, at most `hz` a second, until
    /// [`LiveCamera::take_track`].
    pub fn start_track(&self, hz: f64) {
        if let Ok(mut latest) = self.latest.0.lock() {
            latest.track = Some(Track {
                period_ns: (1e9 / hz) as u64,
                next_ns: 0,
                frames: Vec::new(),
            });
        }
    }

    /// The frames kept since [`LiveCamera::start_track`], and no more kept.
    pub fn take_track(&self) -> Vec<Frame> {
        self.latest
            .0
            .lock()
            .ok()
            .and_then(|mut latest| latest.track.take())
            .map_or_else(Vec::new, |t| t.frames)
    }

    /// The first frame taken after now, within `timeout`.
    pub fn capture(&self, timeout: Duration) -> Result<Frame, String> {
        let (state, fresh) = &*self.latest;
        let asked = crate::link::unix_now_ns();
        let deadline = Instant::now() + timeout;
        let mut latest = state
            .lock()
            .map_err(|_| "the camera's thread panicked".to_owned())?;
        loop {
            if let Some(why) = &latest.failed {
                return Err(why.clone());
            }
            if let Some(frame) = latest.frame.as_ref().filter(|f| f.unix_ns >= asked) {
                return Ok(frame.clone());
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(format!(
                    "the camera gave no image within {} s",
                    timeout.as_secs()
                ));
            }
            latest = fresh
                .wait_timeout(latest, left)
                .map_err(|_| "the camera's thread panicked".to_owned())?
                .0;
        }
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
    use std::sync::atomic::{AtomicUsize, Ordering};

    use super::*;

    /// A camera that makes a frame every `period`, numbered, or stops.
    struct Fake {
        made: Arc<AtomicUsize>,
        period: Duration,
        stop_after: usize,
    }

    impl FrameSource for Fake {
        fn next_frame(&mut self) -> Result<Frame, String> {
            let n = self.made.fetch_add(1, Ordering::SeqCst);
            if n >= self.stop_after {
                // A device that stops delivering: its read blocks.
                std::thread::sleep(Duration::from_secs(3600));
            }
            std::thread::sleep(self.period);
            Ok(Frame {
                unix_ns: crate::link::unix_now_ns(),
                format: "jpeg".to_owned(),
                data: vec![n as u8],
                frame_id: "fake".to_owned(),
            })
        }
    }

    #[test]
    fn a_live_camera_opens_once_lets_the_warm_up_pass_and_gives_a_frame_newer_than_the_ask() {
        let opened = Arc::new(AtomicUsize::new(0));
        let made = Arc::new(AtomicUsize::new(0));
        let (o, m) = (Arc::clone(&opened), Arc::clone(&made));
        let camera = LiveCamera::start(
            move || {
                o.fetch_add(1, Ordering::SeqCst);
                Ok(Fake {
                    made: m,
                    period: Duration::from_millis(5),
                    stop_after: 60,
                })
            },
            10,
        )
        .expect("starts");
        let mut seen = Vec::new();
        for _ in 0..3 {
            let asked = crate::link::unix_now_ns();
            let frame = camera.capture(Duration::from_secs(2)).expect("a frame");
            assert!(frame.unix_ns >= asked, "an old frame");
            seen.push(frame.data[0]);
        }
        // Never a warm-up frame (0 to 9); newer each time; the device
        // opened once for all of them.
        assert!(seen.iter().all(|&n| n >= 10), "{seen:?}");
        assert!(seen.windows(2).all(|w| w[1] > w[0]), "{seen:?}");
        assert_eq!(opened.load(Ordering::SeqCst), 1);
        // A device that stops delivering: a timeout, not a hang.
        while made.load(Ordering::SeqCst) <= 60 {
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_millis(20));
        let late = camera
            .capture(Duration::from_millis(300))
            .expect_err("no frame");
        assert!(late.contains("no image within"), "{late}");
    }

    #[test]
    fn a_camera_that_cannot_open_says_why() {
        let camera = LiveCamera::start(|| Err::<Fake, _>("no such device".to_owned()), 0)
            .expect("the thread starts");
        let err = camera.capture(Duration::from_secs(2)).expect_err("fails");
        assert_eq!(err, "no such device");
    }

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

//! Where the host's overhead images come from: the emulator's camera
//! service (`emulator`), a directory a camera program writes frames into
//! (`dir:PATH`), or a Video4Linux device (`v4l2:/dev/videoN`).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

use nonaped_schemas::proto;

/// One image as the camera gave it.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// When it was taken, ns since the Unix epoch.
    pub unix_ns: u64,
    /// "png" or "jpeg".
    pub format: String,
    pub data: Vec<u8>,
    pub frame_id: String,
}

impl From<proto::CameraFrame> for Frame {
    fn from(frame: proto::CameraFrame) -> Frame {
        Frame {
            unix_ns: frame.unix_ns,
            format: frame.format,
            data: frame.data.to_vec(),
            frame_id: frame.frame_id,
        }
    }
}

/// Which camera `--camera` names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CameraSpec {
    /// The camera service of the `capture emulate` the robot link goes to.
    Emulator,
    /// The newest image a camera program writes into this directory.
    Dir(PathBuf),
    /// A Video4Linux capture device.
    V4l2(PathBuf),
}

impl std::str::FromStr for CameraSpec {
    type Err = String;

    fn from_str(text: &str) -> Result<CameraSpec, String> {
        if text == "emulator" {
            return Ok(CameraSpec::Emulator);
        }
        if let Some(dir) = text.strip_prefix("dir:") {
            return Ok(CameraSpec::Dir(PathBuf::from(dir)));
        }
        if let Some(device) = text.strip_prefix("v4l2:") {
            return Ok(CameraSpec::V4l2(PathBuf::from(device)));
        }
        Err(format!(
            "{text:?} is not a camera: use emulator, dir:PATH or v4l2:/dev/videoN"
        ))
    }
}

/// Images from a directory: each capture waits for a file newer than the
/// request (a camera program writes one per trigger, or continuously) and
/// takes the newest whole one.
#[derive(Debug, Clone)]
pub struct DirCamera {
    pub dir: PathBuf,
    pub timeout: Duration,
}

fn image_format(path: &Path) -> Option<&'static str> {
    match path.extension()?.to_str()?.to_ascii_lowercase().as_str() {
        "png" => Some("png"),
        "jpg" | "jpeg" => Some("jpeg"),
        _ => None,
    }
}

impl DirCamera {
    pub fn capture(&self) -> Result<Frame, String> {
        let asked = SystemTime::now();
        let deadline = Instant::now() + self.timeout;
        loop {
            if let Some((modified, path)) = self.newest(asked)? {
                // A file still being written has grown since: wait for it.
                let len = std::fs::metadata(&path).map_or(0, |m| m.len());
                std::thread::sleep(Duration::from_millis(20));
                if std::fs::metadata(&path).map_or(0, |m| m.len()) == len && len > 0 {
                    let data = std::fs::read(&path)
                        .map_err(|err| format!("cannot read {}: {err}", path.display()))?;
                    let unix_ns = modified
                        .duration_since(SystemTime::UNIX_EPOCH)
                        .map_or(0, |d| d.as_nanos() as u64);
                    return Ok(Frame {
                        unix_ns,
                        format: image_format(&path).unwrap_or("png").to_owned(),
                        data,
                        frame_id: path
                            .file_name()
                            .map(|n| n.to_string_lossy().into_owned())
                            .unwrap_or_default(),
                    });
                }
            }
            if Instant::now() > deadline {
                return Err(format!(
                    "no new image in {} within {:.1} s",
                    self.dir.display(),
                    self.timeout.as_secs_f64()
                ));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn newest(&self, after: SystemTime) -> Result<Option<(SystemTime, PathBuf)>, String> {
        let entries = std::fs::read_dir(&self.dir)
            .map_err(|err| format!("cannot list {}: {err}", self.dir.display()))?;
        Ok(entries
            .flatten()
            .filter(|e| image_format(&e.path()).is_some())
            .filter_map(|e| Some((e.metadata().ok()?.modified().ok()?, e.path())))
            .filter(|(modified, _)| *modified >= after)
            .max())
    }
}

/// Decodes a frame to RGB.
pub fn decode(frame: &Frame) -> Result<image::RgbImage, String> {
    let format = match frame.format.as_str() {
        "png" => image::ImageFormat::Png,
        "jpeg" => image::ImageFormat::Jpeg,
        other => {
            return Err(format!(
                "cannot decode a {other} image: frames are read as PNG or JPEG (set the camera program to write one)"
            ));
        }
    };
    image::load_from_memory_with_format(&frame.data, format)
        .map(|image| image.to_rgb8())
        .map_err(|err| format!("cannot decode the camera's image: {err}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_specs_parse() {
        assert_eq!("emulator".parse(), Ok(CameraSpec::Emulator));
        assert_eq!(
            "dir:/tmp/x".parse(),
            Ok(CameraSpec::Dir(PathBuf::from("/tmp/x")))
        );
        assert_eq!(
            "v4l2:/dev/video0".parse(),
            Ok(CameraSpec::V4l2(PathBuf::from("/dev/video0")))
        );
        assert!("webcam".parse::<CameraSpec>().is_err());
    }

    #[test]
    fn a_directory_camera_takes_the_image_written_after_it_was_asked() {
        let dir = tempfile::tempdir().expect("dir");
        std::fs::write(dir.path().join("old.png"), b"old").expect("write");
        let camera = DirCamera {
            dir: dir.path().to_owned(),
            timeout: Duration::from_secs(5),
        };
        let path = dir.path().join("new.png");
        let writer = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(200));
            std::fs::write(path, b"new").expect("write");
        });
        let frame = camera.capture().expect("a frame");
        writer.join().expect("writer");
        assert_eq!(frame.data, b"new");
        assert_eq!(frame.format, "png");
        let none = DirCamera {
            dir: dir.path().to_owned(),
            timeout: Duration::from_millis(200),
        };
        assert!(
            none.capture()
                .expect_err("nothing new")
                .contains("no new image")
        );
    }
}

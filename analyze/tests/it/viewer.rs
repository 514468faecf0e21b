//! `analyze view` and raw records against the real Rerun CLI and viewer
//! (`rerun-sdk==0.36.3`, which `scripts/test` installs beside the Python
//! MCAP reader): `rerun rrd verify`, `rerun rrd print`, `rerun mcap
//! convert`, and headless screenshots compared with one of an empty
//! recording.

use std::net::TcpListener;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use image::RgbaImage;

use crate::{analyze, python, record_run, s};

/// The `rerun` executable of the test environment.
fn rerun_cli() -> PathBuf {
    let python = python();
    let bin = python.parent().expect("python's folder");
    bin.join("rerun")
}

/// The viewer binary itself: `rerun` is a Python wrapper that starts it as
/// a child and would leave it running when killed.
fn rerun_viewer() -> PathBuf {
    let output = Command::new(python())
        .args([
            "-c",
            "import os, rerun_cli; print(os.path.join(os.path.dirname(rerun_cli.__file__), 'rerun'))",
        ])
        .output()
        .expect("python runs");
    assert!(output.status.success(), "{}", text(&output));
    let path = PathBuf::from(String::from_utf8_lossy(&output.stdout).trim());
    assert!(path.is_file(), "no viewer binary at {}", path.display());
    path
}

/// Processes whose process group is `group`, from /proc.
fn processes_in_group(group: u32) -> Vec<u32> {
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    entries
        .filter_map(|entry| {
            let pid: u32 = entry.ok()?.file_name().to_str()?.parse().ok()?;
            let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
            // pid (comm) state ppid pgrp …; comm may hold spaces and parentheses.
            let after = &stat[stat.rfind(')')? + 1..];
            let pgrp: u32 = after.split_whitespace().nth(2)?.parse().ok()?;
            (pgrp == group).then_some(pid)
        })
        .collect()
}

fn rerun(args: &[&str]) -> Output {
    Command::new(rerun_cli())
        .args(args)
        .env("RERUN_PANIC_ON_WARN", "1")
        .output()
        .expect("rerun runs")
}

fn text(output: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

/// `rerun rrd verify` exits 0 on an empty file too, so its verdict line
/// is checked as well.
fn assert_verified(rrd: &Path) {
    let output = rerun(&["rrd", "verify", s(rrd)]);
    let said = text(&output);
    assert!(output.status.success(), "rrd verify failed: {said}");
    assert!(
        said.contains("1 file verified without error"),
        "rrd verify did not verify {}: {said}",
        rrd.display()
    );
}

#[test]
fn view_saves_recordings_rerun_verifies_with_every_part_of_the_robot() {
    let dir = tempfile::tempdir().expect("dir");
    let path = record_run(dir.path(), "run.mcap", 21);
    let all = dir.path().join("all.rrd");
    let output = analyze(&["view", s(&path), "--save", s(&all)]);
    assert!(output.status.success(), "{}", text(&output));
    assert_verified(&all);

    let best = dir.path().join("best.rrd");
    let output = analyze(&["view", s(&path), "--best", "--save", s(&best)]);
    assert!(output.status.success(), "{}", text(&output));
    assert!(
        text(&output).contains("(1 evaluations, 210 steps)"),
        "{}",
        text(&output)
    );
    assert_verified(&best);

    // What the recording holds, as the real CLI lists it.
    // -vv: chunk headers too, timelines among them.
    let printed = rerun(&["rrd", "print", "-vv", s(&best)]);
    assert!(printed.status.success(), "{}", text(&printed));
    let listing = text(&printed);
    for entity in [
        "/robot/front",
        "/robot/center",
        "/robot/back",
        "/robot/front/feet",
        "/robot/actuators",
        "/robot/center_of_mass",
        "/robot/support_polygon",
        "/robot/marker_trail",
        "/contacts/LF",
        "/contacts/UB",
        "/contacts/stability",
        "/valves/a01",
        "/valves/a12",
        "/plots/extension_mm",
        "/plots/valve_bits",
        "/plots/fitness_m",
        "/evaluation",
    ] {
        assert!(
            listing.contains(entity),
            "{entity} missing from the recording"
        );
    }
    for timeline in ["sim_time", "evaluation"] {
        assert!(listing.contains(timeline), "timeline {timeline} missing");
    }
    assert!(
        std::fs::metadata(&best).expect("best.rrd").len()
            < std::fs::metadata(&all).expect("all.rrd").len()
    );

    // A record whose writer was killed: played up to the cut, exit 3.
    let bytes = std::fs::read(&path).expect("record");
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("cut record");
    let cut_rrd = dir.path().join("cut.rrd");
    let output = analyze(&["view", s(&cut), "--save", s(&cut_rrd)]);
    assert_eq!(output.status.code(), Some(3), "{}", text(&output));
    assert!(text(&output).contains("was not finished by its writer"));
    assert_verified(&cut_rrd);
}

#[test]
fn view_refuses_bad_requests_clearly() {
    let dir = tempfile::tempdir().expect("dir");
    let path = record_run(dir.path(), "run.mcap", 22);
    let out = dir.path().join("x.rrd");
    let unknown = analyze(&[
        "view",
        s(&path),
        "--evaluation",
        "999999",
        "--save",
        s(&out),
    ]);
    assert_eq!(unknown.status.code(), Some(1));
    assert!(
        text(&unknown).contains("no evaluation 999999"),
        "{}",
        text(&unknown)
    );
    let both = analyze(&["view", s(&path), "--save", s(&out), "--connect"]);
    assert_eq!(both.status.code(), Some(2), "{}", text(&both));
    let not_mcap = dir.path().join("notes.txt");
    std::fs::write(&not_mcap, "not a record").expect("write");
    let refused = analyze(&["view", s(&not_mcap), "--save", s(&out)]);
    assert_eq!(refused.status.code(), Some(1));
    assert!(text(&refused).contains("not an MCAP"), "{}", text(&refused));
    // No viewer there: a clear error after the timeout, not a hang.
    let port = TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
        .port();
    let url = format!("rerun+http://127.0.0.1:{port}/proxy");
    let nobody = analyze(&[
        "view",
        s(&path),
        "--best",
        "--connect",
        &url,
        "--timeout",
        "2",
    ]);
    assert_eq!(nobody.status.code(), Some(1), "{}", text(&nobody));
    assert!(
        text(&nobody).contains("did not take the recording within 2s"),
        "{}",
        text(&nobody)
    );
    let bad_url = analyze(&["view", s(&path), "--connect", "localhost:9876"]);
    assert_eq!(bad_url.status.code(), Some(1), "{}", text(&bad_url));
    assert!(
        text(&bad_url).contains("looks like rerun+http://127.0.0.1:9876/proxy"),
        "{}",
        text(&bad_url)
    );
}

#[test]
fn rerun_converts_the_raw_record_without_a_warning() {
    let dir = tempfile::tempdir().expect("dir");
    let path = record_run(dir.path(), "run.mcap", 23);
    let rrd = dir.path().join("raw.rrd");
    let output = rerun(&[
        "mcap",
        "convert",
        "--application-id",
        "nonaped",
        s(&path),
        "-o",
        s(&rrd),
    ]);
    assert!(output.status.success(), "mcap convert: {}", text(&output));
    assert_verified(&rrd);
    let printed = rerun(&["rrd", "print", s(&rrd)]);
    let listing = text(&printed);
    for topic in ["/robot_description", "/tf", "/robot/points", "/sensors"] {
        assert!(listing.contains(topic), "{topic} missing: {listing}");
    }
}

/// A headless viewer on a free port, in a process group of its own,
/// stopped (the whole group) when closed or dropped.
struct Viewer {
    child: Child,
    url: String,
    stopped: bool,
}

impl Viewer {
    /// A viewer showing `file`, or waiting for a connection.
    fn open(file: Option<&Path>) -> Viewer {
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("free port")
            .port();
        let child = Command::new(rerun_viewer())
            .process_group(0)
            .args([
                "--headless",
                "--port",
                &port.to_string(),
                "--window-size",
                "1280x800",
            ])
            .args(file.map(s))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("rerun viewer starts");
        Viewer {
            child,
            url: format!("rerun+http://127.0.0.1:{port}/proxy"),
            stopped: false,
        }
    }

    /// Screenshots every few seconds until `done` accepts one (the file
    /// has loaded and drawn) or two minutes pass.
    fn screenshot_when(
        &mut self,
        out: &Path,
        done: impl Fn(&RgbaImage) -> Result<(), String>,
    ) -> RgbaImage {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/screenshot.py");
        let start = Instant::now();
        let mut last = String::from("no screenshot taken");
        while start.elapsed() < Duration::from_secs(120) {
            std::thread::sleep(Duration::from_secs(3));
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!("the viewer exited: {status}");
            }
            let output = Command::new(python())
                .arg(&script)
                .arg(&self.url)
                .arg(out)
                .output()
                .expect("python runs");
            if !output.status.success() {
                last = text(&output);
                continue;
            }
            match image::open(out) {
                Ok(shot) => {
                    let shot = shot.to_rgba8();
                    match done(&shot) {
                        Ok(()) => return shot,
                        Err(why) => last = format!("{}: {why}", out.display()),
                    }
                }
                Err(err) => last = err.to_string(),
            }
        }
        panic!("no acceptable screenshot within two minutes: {last}");
    }

    fn kill(&mut self) {
        if std::mem::replace(&mut self.stopped, true) {
            return;
        }
        // The group's id is the viewer's pid; `kill -- -PGID` ends every
        // process the viewer started too.
        let group = self.child.id();
        let _ = Command::new("kill")
            .args(["-KILL", "--", &format!("-{group}")])
            .stderr(Stdio::null())
            .status();
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Stops the viewer and checks that nothing it started lives on.
    fn close(mut self) {
        let group = self.child.id();
        self.kill();
        let start = Instant::now();
        let mut left = processes_in_group(group);
        while !left.is_empty() && start.elapsed() < Duration::from_secs(10) {
            std::thread::sleep(Duration::from_millis(100));
            left = processes_in_group(group);
        }
        assert!(
            left.is_empty(),
            "the viewer's processes {left:?} outlived it"
        );
    }
}

impl Drop for Viewer {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Pixels of the viewer's main area (below the top bar, above the time
/// panel), in the given share of its width from the left, that pass `is`.
fn count(shot: &RgbaImage, width_share: f64, is: impl Fn([u8; 3]) -> bool) -> usize {
    let (w, h) = (f64::from(shot.width()), f64::from(shot.height()));
    let (right, top, bottom) = (w * width_share, h * 0.075, h * 0.7);
    shot.enumerate_pixels()
        .filter(|(x, y, _)| f64::from(*x) < right && f64::from(*y) > top && f64::from(*y) < bottom)
        .filter(|(_, _, p)| is([p.0[0], p.0[1], p.0[2]]))
        .count()
}

/// The 3D view's background, green-tinted where its grid fades out.
fn view_background([r, g, b]: [u8; 3]) -> bool {
    g > r.saturating_add(8) && g > b.saturating_add(8)
}

/// Whether `analyze view`'s layout is in force: its 3D view fills the left
/// of the window, where the viewer's own layout has its side panels.
fn blueprint_applied(shot: &RgbaImage) -> bool {
    let strip = count(shot, 0.15, |_| true);
    count(shot, 0.15, view_background) * 2 > strip
}

/// `analyze view`'s orange of pushing actuators, shaded.
fn push_orange([r, g, b]: [u8; 3]) -> bool {
    let (r, g, b) = (i32::from(r), i32::from(g), i32::from(b));
    r > 120 && r - b > 90 && g > 35 && g < r - 50 && b < 60
}

/// The red of the marker ball and its trail, shaded.
fn marker_red([r, g, b]: [u8; 3]) -> bool {
    let (r, g, b) = (i32::from(r), i32::from(g), i32::from(b));
    r > 90 && r - g > 60 && r - b > 50 && g < 80
}

/// The URDF's blue cylinders, shaded (darker and less saturated than the
/// viewer's own selection blue, 24 106 221).
fn cylinder_blue([r, g, b]: [u8; 3]) -> bool {
    let (r, g, b) = (i32::from(r), i32::from(g), i32::from(b));
    b > 60 && b < 200 && b - r > 40 && b - g > 30 && r > 10
}

#[test]
fn headless_screenshots_show_the_robot_in_rich_and_raw_playback() {
    let dir = tempfile::tempdir().expect("dir");
    let path = record_run(dir.path(), "run.mcap", 24);
    let rich = dir.path().join("best.rrd");
    let output = analyze(&["view", s(&path), "--best", "--save", s(&rich)]);
    assert!(output.status.success(), "{}", text(&output));
    let empty = dir.path().join("empty.rrd");
    {
        let rec = re_sdk::RecordingStreamBuilder::new("nonaped")
            .save(&empty)
            .expect("empty recording");
        rec.flush_blocking().expect("flushed");
    }

    let shots = std::env::var_os("NONAPED_SCREENSHOTS").map(PathBuf::from);
    let shot_path = |name: &str| match &shots {
        Some(folder) => {
            std::fs::create_dir_all(folder).expect("screenshot folder");
            folder.join(name)
        }
        None => dir.path().join(name),
    };

    let mut viewer = Viewer::open(Some(&empty));
    let started = Instant::now();
    let baseline = viewer.screenshot_when(&shot_path("empty.png"), |_| {
        if started.elapsed() > Duration::from_secs(8) {
            Ok(())
        } else {
            Err("still starting".into())
        }
    });
    viewer.close();
    let (empty_orange, empty_red, empty_blue) = (
        count(&baseline, 1.0, push_orange),
        count(&baseline, 1.0, marker_red),
        count(&baseline, 1.0, cylinder_blue),
    );
    // The colours looked for are not the viewer's own, nor its layout ours.
    assert!(
        empty_orange < 20 && empty_red < 20 && empty_blue < 20,
        "an empty recording shows {empty_orange} orange, {empty_red} red, {empty_blue} blue pixels"
    );
    assert!(
        !blueprint_applied(&baseline),
        "the empty recording has our layout"
    );

    // The rich playback: the 3D view fills the left 55 % of the window.
    let mut viewer = Viewer::open(Some(&rich));
    viewer.screenshot_when(&shot_path("view.png"), |shot| {
        let (orange, red) = (count(shot, 0.5, push_orange), count(shot, 0.5, marker_red));
        let layout = blueprint_applied(shot);
        if shot.dimensions() == baseline.dimensions() && orange > 150 && red > 150 && layout {
            Ok(())
        } else {
            Err(format!(
                "{orange} orange (pushing actuators) and {red} red (marker) pixels in the 3D view; layout applied: {layout}"
            ))
        }
    });
    viewer.close();

    // The raw record, as `rerun run.mcap` shows it: the URDF placed by /tf.
    let mut viewer = Viewer::open(Some(&path));
    viewer.screenshot_when(&shot_path("raw.png"), |shot| {
        let (blue, red) = (
            count(shot, 1.0, cylinder_blue),
            count(shot, 1.0, marker_red),
        );
        if shot.dimensions() == baseline.dimensions() && blue > 150 && red > 30 {
            Ok(())
        } else {
            Err(format!(
                "{blue} blue (actuator cylinders) and {red} red (marker) pixels"
            ))
        }
    });
    viewer.close();
}

#[test]
fn view_streams_to_a_running_viewer() {
    let dir = tempfile::tempdir().expect("dir");
    let path = record_run(dir.path(), "run.mcap", 25);
    let mut viewer = Viewer::open(None);
    // The viewer's gRPC server takes a moment to listen; the SDK retries.
    std::thread::sleep(Duration::from_secs(3));
    let output = analyze(&["view", s(&path), "--best", "--connect", &viewer.url]);
    assert!(output.status.success(), "{}", text(&output));
    assert!(
        text(&output).contains(&format!("sent 1 evaluations (210 steps) to {}", viewer.url)),
        "{}",
        text(&output)
    );
    viewer.screenshot_when(&dir.path().join("connected.png"), |shot| {
        let (orange, red) = (count(shot, 0.5, push_orange), count(shot, 0.5, marker_red));
        let layout = blueprint_applied(shot);
        if orange > 150 && red > 150 && layout {
            Ok(())
        } else {
            Err(format!(
                "{orange} orange and {red} red pixels in the 3D view; layout applied: {layout}"
            ))
        }
    });
    viewer.close();
}

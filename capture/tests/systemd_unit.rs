//! The daemon's systemd unit, checked by systemd's own parser
//! (`systemd-analyze verify`) with the binary this build made: no unknown
//! key, no value it cannot parse, and the settings the daemon's safety and
//! timing rely on.

use std::process::Command;

const UNIT: &str = include_str!("../systemd/nonaped-capture.service");

#[test]
fn the_systemd_unit_parses_cleanly_and_restarts_a_real_time_daemon() {
    for setting in [
        "Restart=always",
        "LimitRTPRIO=80",
        "LimitMEMLOCK=infinity",
        "CPUAffinity=",
        "KillSignal=SIGTERM",
        "ExecStart=/usr/local/bin/capture serve ",
    ] {
        assert!(
            UNIT.lines().any(|line| line.starts_with(setting)),
            "the unit has no {setting}"
        );
    }
    let dir = tempfile::tempdir().expect("dir");
    let unit = dir.path().join("nonaped-capture.service");
    std::fs::write(
        &unit,
        UNIT.replace("/usr/local/bin/capture", env!("CARGO_BIN_EXE_capture")),
    )
    .expect("unit written");
    let output = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&unit)
        .output()
        .expect("systemd-analyze runs (Debian's systemd; scripts/test installs it)");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    // Warnings (unknown keys, bad values) are printed, not failed on.
    let unit_path = unit.display().to_string();
    let about_unit: Vec<&str> = stderr
        .lines()
        .filter(|line| line.contains(&unit_path))
        .collect();
    assert!(about_unit.is_empty(), "{stderr}");
}

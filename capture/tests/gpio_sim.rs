//! The real GPIO backend against the kernel's simulated GPIO chip
//! (`gpio-sim`, configured through configfs), where the machine has it:
//! valve words come out on the lines, contacts and the e-stop are read back
//! with the polarity the configuration gives. On a kernel without gpio-sim
//! (these build machines) the test says so and checks nothing.

#![cfg(target_os = "linux")]

use std::fs;
use std::path::{Path, PathBuf};

use nonaped_capture::daemon::config::GpioConfig;
use nonaped_capture::daemon::gpio::GpioIo;
use nonaped_capture::daemon::io::{RETRACT_ALL, RobotIo};

const CONFIGFS: &str = "/sys/kernel/config/gpio-sim";

/// A simulated chip of 32 lines, removed when dropped.
struct SimChip {
    dir: PathBuf,
    device: String,
    lines: PathBuf,
}

impl SimChip {
    fn create() -> std::io::Result<SimChip> {
        let dir = Path::new(CONFIGFS).join(format!("nonaped-test-{}", std::process::id()));
        let bank = dir.join("bank0");
        fs::create_dir(&dir)?;
        fs::create_dir(&bank)?;
        fs::write(bank.join("num_lines"), "32")?;
        fs::write(dir.join("live"), "1")?;
        let platform = fs::read_to_string(dir.join("dev_name"))?.trim().to_owned();
        let chip = fs::read_to_string(bank.join("chip_name"))?
            .trim()
            .to_owned();
        Ok(SimChip {
            device: format!("/dev/{chip}"),
            lines: Path::new("/sys/devices/platform").join(platform).join(chip),
            dir,
        })
    }

    fn output(&self, line: u32) -> bool {
        fs::read_to_string(self.lines.join(format!("sim_gpio{line}/value")))
            .expect("the line's value")
            .trim()
            == "1"
    }

    fn pull(&self, line: u32, up: bool) {
        let pull = if up { "pull-up" } else { "pull-down" };
        fs::write(self.lines.join(format!("sim_gpio{line}/pull")), pull).expect("pull");
    }
}

impl Drop for SimChip {
    fn drop(&mut self) {
        let _ = fs::write(self.dir.join("live"), "0");
        let _ = fs::remove_dir(self.dir.join("bank0"));
        let _ = fs::remove_dir(&self.dir);
    }
}

#[test]
fn the_gpio_backend_drives_and_reads_simulated_kernel_lines() {
    if !Path::new(CONFIGFS).exists() {
        eprintln!(
            "gpio-sim is not available ({CONFIGFS} is missing: `modprobe gpio-sim` as root on a kernel built with it); the GPIO backend was compiled, not exercised"
        );
        return;
    }
    let chip = SimChip::create().expect("a simulated chip");
    let config = GpioConfig {
        chip: chip.device.clone(),
        valves: (0..24).collect(),
        contacts: (24..30).collect(),
        valves_active_low: false,
        contacts_active_low: true,
        estop: Some(30),
        estop_active_low: false,
        watchdog: Some(31),
        contact_range_mm: None,
    };
    let mut io = GpioIo::open(&config).expect("the lines are granted");
    io.apply(RETRACT_ALL).expect("applied");
    for line in 0..24 {
        assert_eq!(
            chip.output(line),
            RETRACT_ALL >> line & 1 == 1,
            "valve line {line}"
        );
    }
    let word = 0x00A5_5A3C;
    io.apply(word).expect("applied");
    for line in 0..24 {
        assert_eq!(
            chip.output(line),
            word >> line & 1 == 1,
            "valve line {line}"
        );
    }
    // Contacts are active low here: a line pulled down reads "contact".
    for line in 24..30 {
        chip.pull(line, line % 2 == 1);
    }
    assert_eq!(io.contacts().expect("read"), 0b01_0101);
    chip.pull(30, false);
    assert!(!io.estop().expect("read"));
    chip.pull(30, true);
    assert!(io.estop().expect("read"));
    // The watchdog line starts low and flips at every toggle.
    assert!(!chip.output(31));
    for k in 1..=4 {
        io.toggle_watchdog().expect("flipped");
        assert_eq!(chip.output(31), k % 2 == 1, "after toggle {k}");
    }
}

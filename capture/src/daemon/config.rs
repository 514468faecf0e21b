//! The daemon's configuration file (TOML): which GPIO lines the valves,
//! contact sensors and e-stop are on, the loop's timing limits and the
//! session lease. Every key has a default but the line offsets, which
//! only the lab that wired the robot knows.

use std::path::Path;
use std::time::Duration;

use nonaped_schemas::contract::{TRIAL_STEPS, VALVE_COUNT};
use serde::{Deserialize, Serialize};

use super::control::LoopConfig;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct DaemonConfig {
    pub gpio: Option<GpioConfig>,
    #[serde(rename = "loop")]
    pub timing: TimingConfig,
    pub session: SessionConfig,
}

/// The robot's lines on one GPIO chip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GpioConfig {
    /// The chip's character device, e.g. /dev/gpiochip0.
    pub chip: String,
    /// Line offsets of valves 1 to 24.
    pub valves: Vec<u32>,
    /// Line offsets of the contact sensors of the lower feet, LF RF LC RC LB RB.
    pub contacts: Vec<u32>,
    /// A valve opens when its line is low.
    #[serde(default)]
    pub valves_active_low: bool,
    /// A sensor reads "contact" when its line is low.
    #[serde(default)]
    pub contacts_active_low: bool,
    /// Line offset of the e-stop input, if the robot has one.
    #[serde(default)]
    pub estop: Option<u32>,
    /// The e-stop reads "pressed" when its line is low (a normally closed
    /// switch to ground opens when pressed: false).
    #[serde(default)]
    pub estop_active_low: bool,
    /// Line offset of the hardware watchdog output, if the valve supply
    /// has one: the loop flips it every step (20 Hz square wave), and a
    /// charge pump or relay keeps the supply on only while it flips.
    #[serde(default)]
    pub watchdog: Option<u32>,
    /// The contact sensors' range, mm: a foot reads contact when its
    /// lowest point is within it of the ground. Only reported to the host,
    /// whose record keeps it so that a simulation of the robot's trials
    /// senses as the robot did (`evolve replay`, `evolve calibrate`).
    #[serde(default)]
    pub contact_range_mm: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TimingConfig {
    pub heartbeat_timeout_ms: u64,
    pub late_threshold_ms: f64,
    pub miss_window: u32,
    pub max_misses: u32,
    pub max_trial_steps: u32,
    /// A trial with a step this late, or a skipped one, is a failed attempt.
    pub max_late_ms: f64,
    /// The robot rests this long after a trial before the after-image.
    pub settle_ms: u64,
}

impl Default for TimingConfig {
    fn default() -> Self {
        let defaults = LoopConfig::default();
        TimingConfig {
            heartbeat_timeout_ms: defaults.heartbeat_timeout_ns / 1_000_000,
            late_threshold_ms: defaults.late_threshold_ns as f64 / 1e6,
            miss_window: defaults.miss_window,
            max_misses: defaults.max_misses,
            max_trial_steps: defaults.max_trial_steps,
            max_late_ms: defaults.max_late_ns as f64 / 1e6,
            settle_ms: defaults.settle_ns / 1_000_000,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SessionConfig {
    /// A client that sends nothing for this long loses the robot.
    pub lease_s: f64,
}

impl Default for SessionConfig {
    fn default() -> Self {
        SessionConfig { lease_s: 10.0 }
    }
}

/// A configuration that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read {path}")]
    Read {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a daemon configuration")]
    Parse {
        path: std::path::PathBuf,
        source: Box<toml::de::Error>,
    },
    #[error("daemon configuration: {0}")]
    Invalid(String),
}

impl DaemonConfig {
    pub fn from_toml_file(path: &Path) -> Result<DaemonConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        let config: DaemonConfig = toml::from_str(&text).map_err(|source| ConfigError::Parse {
            path: path.to_owned(),
            source: Box::new(source),
        })?;
        config.validate()?;
        Ok(config)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |why: String| Err(ConfigError::Invalid(why));
        if let Some(gpio) = &self.gpio {
            if gpio.valves.len() != VALVE_COUNT {
                return invalid(format!(
                    "gpio.valves lists {} lines, the robot has {VALVE_COUNT} valves",
                    gpio.valves.len()
                ));
            }
            if gpio.contacts.len() != 6 {
                return invalid(format!(
                    "gpio.contacts lists {} lines, the robot has 6 contact sensors (LF RF LC RC LB RB)",
                    gpio.contacts.len()
                ));
            }
            let mut all: Vec<u32> = gpio.valves.iter().chain(&gpio.contacts).copied().collect();
            all.extend(gpio.estop);
            all.extend(gpio.watchdog);
            all.sort_unstable();
            if let Some(w) = all.windows(2).find(|w| w[0] == w[1]) {
                return invalid(format!("line {} is given twice", w[0]));
            }
            if gpio
                .contact_range_mm
                .is_some_and(|mm| !positive(mm) || mm > 100.0)
            {
                return invalid("gpio.contact_range_mm must be above 0 and at most 100".to_owned());
            }
        }
        let t = &self.timing;
        if t.heartbeat_timeout_ms == 0 || !positive(t.late_threshold_ms) {
            return invalid(
                "loop.heartbeat_timeout_ms and loop.late_threshold_ms must be positive".to_owned(),
            );
        }
        if !(1..=64).contains(&t.miss_window) || t.max_misses >= t.miss_window {
            return invalid(
                "loop.miss_window must be 1 to 64, loop.max_misses below it".to_owned(),
            );
        }
        if !(1..=10 * TRIAL_STEPS).contains(&t.max_trial_steps) {
            return invalid(format!(
                "loop.max_trial_steps must be 1 to {}",
                10 * TRIAL_STEPS
            ));
        }
        if !positive(t.max_late_ms) {
            return invalid("loop.max_late_ms must be positive".to_owned());
        }
        if t.settle_ms > 10_000 {
            return invalid("loop.settle_ms must be 0 to 10000".to_owned());
        }
        if !positive(self.session.lease_s) {
            return invalid("session.lease_s must be positive".to_owned());
        }
        Ok(())
    }

    /// The control loop's settings.
    pub fn loop_config(&self, realtime: bool) -> LoopConfig {
        let t = &self.timing;
        LoopConfig {
            heartbeat_timeout_ns: t.heartbeat_timeout_ms * 1_000_000,
            late_threshold_ns: (t.late_threshold_ms * 1e6) as u64,
            miss_window: t.miss_window,
            max_misses: t.max_misses,
            max_trial_steps: t.max_trial_steps,
            max_late_ns: (t.max_late_ms * 1e6) as u64,
            settle_ns: t.settle_ms * 1_000_000,
            realtime,
            ..LoopConfig::default()
        }
    }

    pub fn lease(&self) -> Duration {
        Duration::from_secs_f64(self.session.lease_s)
    }
}

/// A finite number above 0.
fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lab_configuration_reads_and_bad_ones_are_refused() {
        let text = r#"
            [gpio]
            chip = "/dev/gpiochip0"
            valves = [0,1,2,3,4,5,6,7,8,9,10,11,12,13,14,15,16,17,18,19,20,21,22,23]
            contacts = [24,25,26,27,28,29]
            contacts_active_low = true
            estop = 30
            [loop]
            heartbeat_timeout_ms = 150
        "#;
        let config: DaemonConfig = toml::from_str(text).expect("parses");
        config.validate().expect("valid");
        assert_eq!(config.loop_config(false).heartbeat_timeout_ns, 150_000_000);
        let twice = text.replace("estop = 30", "estop = 3");
        let config: DaemonConfig = toml::from_str(&twice).expect("parses");
        assert!(
            config
                .validate()
                .expect_err("duplicate")
                .to_string()
                .contains("line 3 is given twice")
        );
        assert!(toml::from_str::<DaemonConfig>("[loop]\nheartbeat = 3").is_err());
    }
}

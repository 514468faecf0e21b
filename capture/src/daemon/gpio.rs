//! The robot's lines on the Linux GPIO character device (gpiocdev, uAPI v2):
//! 24 valve outputs, 6 contact inputs and an optional e-stop input, with
//! the polarity the configuration gives, and an optional watchdog output
//! the loop flips every step. All outputs start inactive (valves closed)
//! and the loop retracts at once.

use super::config::GpioConfig;
use super::io::{IoError, RobotIo};

#[cfg(target_os = "linux")]
pub use linux::GpioIo;

#[cfg(target_os = "linux")]
mod linux {
    use gpiocdev::line::{Value, Values};

    use super::*;

    /// The robot's lines, requested from the kernel for as long as it lives.
    #[derive(Debug)]
    pub struct GpioIo {
        valves: gpiocdev::Request,
        inputs: gpiocdev::Request,
        valve_lines: Vec<u32>,
        contact_lines: Vec<u32>,
        estop_line: Option<u32>,
        /// The watchdog output and the level it was last set to.
        watchdog: Option<(gpiocdev::Request, u32, bool)>,
        /// Reused for every write and read: no allocation in the loop.
        out: Values,
        contacts_in: Values,
        estop_in: Values,
    }

    fn io_err(what: &str) -> impl Fn(gpiocdev::Error) -> IoError + '_ {
        move |err| IoError(format!("{what}: {err}"))
    }

    impl GpioIo {
        /// Requests the lines of `config`.
        pub fn open(config: &GpioConfig) -> Result<GpioIo, IoError> {
            let mut builder = gpiocdev::Request::builder();
            builder
                .on_chip(&config.chip)
                .with_consumer("nonaped-valves")
                .with_lines(&config.valves)
                .as_output(Value::Inactive);
            if config.valves_active_low {
                builder.as_active_low();
            }
            let valves = builder.request().map_err(io_err(&format!(
                "cannot request the valve lines on {}",
                config.chip
            )))?;
            let mut builder = gpiocdev::Request::builder();
            builder
                .on_chip(&config.chip)
                .with_consumer("nonaped-sensors")
                .with_lines(&config.contacts)
                .as_input();
            if config.contacts_active_low {
                builder.as_active_low();
            }
            if let Some(estop) = config.estop {
                builder.with_line(estop).as_input();
                if config.estop_active_low {
                    builder.as_active_low();
                } else {
                    builder.as_active_high();
                }
            }
            let inputs = builder.request().map_err(io_err(&format!(
                "cannot request the input lines on {}",
                config.chip
            )))?;
            let watchdog = match config.watchdog {
                Some(line) => Some((
                    gpiocdev::Request::builder()
                        .on_chip(&config.chip)
                        .with_consumer("nonaped-watchdog")
                        .with_line(line)
                        .as_output(Value::Inactive)
                        .request()
                        .map_err(io_err(&format!(
                            "cannot request the watchdog line on {}",
                            config.chip
                        )))?,
                    line,
                    false,
                )),
                None => None,
            };
            Ok(GpioIo {
                valves,
                watchdog,
                inputs,
                out: Values::from_offsets(&config.valves),
                contacts_in: Values::from_offsets(&config.contacts),
                estop_in: Values::from_offsets(&config.estop.into_iter().collect::<Vec<_>>()),
                valve_lines: config.valves.clone(),
                contact_lines: config.contacts.clone(),
                estop_line: config.estop,
            })
        }
    }

    impl RobotIo for GpioIo {
        fn apply(&mut self, valves: u32) -> Result<(), IoError> {
            for (i, &line) in self.valve_lines.iter().enumerate() {
                let value = if valves >> i & 1 == 1 {
                    Value::Active
                } else {
                    Value::Inactive
                };
                self.out.set(line, value);
            }
            self.valves
                .set_values(&self.out)
                .map_err(io_err("cannot set the valve lines"))
        }

        fn contacts(&mut self) -> Result<u16, IoError> {
            self.inputs
                .values(&mut self.contacts_in)
                .map_err(io_err("cannot read the contact lines"))?;
            Ok(self
                .contact_lines
                .iter()
                .enumerate()
                .fold(0, |bits, (i, &line)| {
                    bits | (u16::from(self.contacts_in.get(line) == Some(Value::Active)) << i)
                }))
        }

        fn estop(&mut self) -> Result<bool, IoError> {
            let Some(line) = self.estop_line else {
                return Ok(false);
            };
            self.inputs
                .values(&mut self.estop_in)
                .map_err(io_err("cannot read the e-stop line"))?;
            Ok(self.estop_in.get(line) == Some(Value::Active))
        }

        fn toggle_watchdog(&mut self) -> Result<(), IoError> {
            let Some((request, line, level)) = &mut self.watchdog else {
                return Ok(());
            };
            *level = !*level;
            let value = if *level {
                Value::Active
            } else {
                Value::Inactive
            };
            request
                .set_value(*line, value)
                .map_err(io_err("cannot set the watchdog line"))
        }
    }
}

/// Opens the robot's lines; on a system without the GPIO character device
/// it says so.
pub fn open(config: &GpioConfig) -> Result<Box<dyn RobotIo>, IoError> {
    #[cfg(target_os = "linux")]
    {
        Ok(Box::new(GpioIo::open(config)?))
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = config;
        Err(IoError(
            "the GPIO character device exists on Linux only".to_owned(),
        ))
    }
}

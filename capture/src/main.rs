//! `capture`: the programs on the robot's side of the link.
//!
//! - `capture serve`: the controller daemon a lab installs on the robot's
//!   computer (GPIO valves and contact sensors, real-time loop, gRPC);
//! - `capture emulate`: the same daemon backed by the simulation, with an
//!   overhead camera and injectable faults;
//! - `capture check`: bring-up of a robot's wiring.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use nonaped_capture::daemon::clock::MonotonicClock;
use nonaped_capture::daemon::config::DaemonConfig;
use nonaped_capture::daemon::control::Controller;
use nonaped_capture::daemon::service::{RobotService, ServiceConfig};
use nonaped_capture::daemon::{gpio, server};
use nonaped_capture::link::{DEFAULT_PORT, read_token};
use nonaped_schemas::params::RobotParams;
use nonaped_schemas::proto;

/// The robot's side of the Nonaped link.
///
/// Exit codes: 0 success (a daemon stopped by a signal included), 1 error
/// (a daemon whose control loop died included, a check stopped by the
/// e-stop), 2 bad arguments, 130 a check stopped by a signal.
#[derive(Debug, Parser)]
#[command(name = "capture", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the controller daemon on the robot's computer: trials from the
    /// host over gRPC, run on the robot's own 25 ms clock on its GPIO lines.
    ///
    /// Every actuator is retracted at start-up, before and after every
    /// trial, on any error, on EStop or the e-stop input, when the host
    /// disconnects or its heartbeats stop. Ctrl-C, SIGTERM, SIGHUP or
    /// SIGQUIT stop it, retracting at once (a second one skips waiting for
    /// the streams to end); when its control loop dies (it retracts as it
    /// dies) it exits with status 1, for systemd to restart it
    /// (capture/systemd/nonaped-capture.service).
    Serve(ServeArgs),
    /// Run the same daemon on the simulated robot, with an overhead camera
    /// and faults, to test the whole hardware path without hardware.
    ///
    /// A step whose physics the simulation does not hold (an actuator
    /// through its end stop, a state not finite) breaks the emulated robot:
    /// the journal says so, its feet touch nothing and the camera sees no
    /// marker until the host carries it back, so that the trial is a failed
    /// attempt.
    #[cfg(feature = "sim")]
    Emulate(EmulateArgs),
    /// Bring-up: open each valve in turn and print the contact inputs live.
    ///
    /// Every actuator is retracted before, between valves and at the end,
    /// and the check stops retracted when the e-stop input is pressed
    /// (exit 1), on Ctrl-C, SIGTERM, SIGHUP or SIGQUIT (exit 130) and on
    /// any I/O error (exit 1). It flips the `[gpio] watchdog` line as the
    /// daemon does.
    Check(CheckArgs),
}

#[derive(Debug, Args)]
struct LinkArgs {
    /// Address to listen on; port 0 picks a free port and prints it.
    #[arg(long, value_name = "ADDR:PORT", default_value_t = SocketAddr::from(([127, 0, 0, 1], DEFAULT_PORT)))]
    listen: SocketAddr,
    /// A file whose first line is the token clients must present (mode
    /// 600: one readable by others is refused).
    #[arg(long, value_name = "FILE")]
    token_file: PathBuf,
    /// TLS on the link: the daemon's certificate (PEM); with --tls-key.
    /// Hosts then use grpcs://HOST:PORT and --tls-ca.
    #[arg(long, value_name = "CERT.pem", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// The certificate's private key (PEM).
    #[arg(long, value_name = "KEY.pem", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Listen beyond loopback without TLS (refused otherwise): the token
    /// then crosses the network in clear.
    #[arg(long)]
    insecure: bool,
    /// The daemon's configuration: GPIO lines, loop limits, session lease (TOML).
    #[arg(long, value_name = "DAEMON.toml")]
    config: Option<PathBuf>,
    /// The robot's parameters (TOML, as `evolve --config`), for the robot
    /// description clients record.
    #[arg(long, value_name = "PARAMS.toml")]
    robot: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct ServeArgs {
    #[command(flatten)]
    link: LinkArgs,
}

#[cfg(feature = "sim")]
#[derive(Debug, Args)]
#[command(after_help = nonaped_capture::emulator::FAULT_HELP)]
struct EmulateArgs {
    #[command(flatten)]
    link: LinkArgs,
    /// `realtime` (25 ms a step, as the robot) or `max` (as fast as the
    /// simulation steps; heartbeats are still judged in real time).
    #[arg(long, default_value = "realtime", value_parser = ["realtime", "max"])]
    speed: String,
    /// A lower foot reads "contact" within this height of the ground.
    #[arg(long, value_name = "MM", default_value_t = 6.0)]
    contact_threshold_mm: f64,
    /// The camera's calibration (TOML: `cage_px`, `marker_radius_m`, …; see the README).
    #[arg(long, value_name = "CAMERA.toml")]
    camera_config: Option<PathBuf>,
    /// Seed of the camera's noise and its scene (lighting, distractor).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Vary the robot from trial to trial, as a real one does: as each
    /// trial starts, turn it by up to YAW degrees either way and move it by
    /// up to SHIFT metres along each axis, and draw the ground's friction
    /// within FRICTION (a share) of its value; uniformly, from --seed, each
    /// draw told on stderr. `default` is yaw=5,shift=0.01,friction=0.15.
    #[arg(long, value_name = "default|yaw=DEG,shift=M,friction=SHARE")]
    variation: Option<nonaped_capture::emulator::Variation>,
    /// A fault to inject, KIND@trial=N[,step=S][,ms=M] (listed below).
    #[arg(long = "fault", value_name = "FAULT")]
    faults: Vec<nonaped_capture::emulator::Fault>,
    /// Simulate with these robot parameters (TOML, as `evolve --config`)
    /// while the daemon still describes the nominal robot (`--robot`, or
    /// the defaults) to its clients: a robot that is not its model, whose
    /// truth is known, for measuring the reality gap and calibrating.
    #[arg(long, value_name = "HIDDEN.toml")]
    true_params: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct CheckArgs {
    /// The daemon's configuration with the [gpio] table.
    #[arg(long, value_name = "DAEMON.toml")]
    config: PathBuf,
    /// How long each valve stays open.
    #[arg(long, value_name = "MS", default_value_t = 500)]
    hold_ms: u64,
    /// Cycles through the valves; 0 repeats until Ctrl-C.
    #[arg(long, default_value_t = 1)]
    rounds: u32,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Serve(args) => serve(args).map(|()| ExitCode::SUCCESS),
        #[cfg(feature = "sim")]
        Command::Emulate(args) => emulate::run(args).map(|()| ExitCode::SUCCESS),
        Command::Check(args) => check(args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

fn daemon_config(path: Option<&PathBuf>) -> anyhow::Result<DaemonConfig> {
    Ok(match path {
        Some(path) => DaemonConfig::from_toml_file(path)?,
        None => DaemonConfig::default(),
    })
}

fn robot_params(path: Option<&PathBuf>) -> anyhow::Result<RobotParams> {
    Ok(match path {
        Some(path) => RobotParams::from_toml_file(path)?,
        None => RobotParams::default(),
    })
}

/// The runtime the service runs on: the control loop has its own thread.
fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the service's runtime")
}

/// The link's TLS identity, if asked for; refuses to listen beyond
/// loopback without one unless `--insecure`.
fn link_tls(link: &LinkArgs) -> anyhow::Result<Option<tonic::transport::ServerTlsConfig>> {
    let tls = match (&link.tls_cert, &link.tls_key) {
        (Some(cert), Some(key)) => Some(server::tls_config(cert, key).map_err(anyhow::Error::msg)?),
        _ => None,
    };
    server::check_exposure(link.listen, tls.is_some(), link.insecure)
        .map_err(anyhow::Error::msg)?;
    if tls.is_none() && !link.listen.ip().is_loopback() {
        eprintln!(
            "warning: listening on {} without TLS (--insecure): the token crosses the network in clear",
            link.listen
        );
    }
    Ok(tls)
}

fn serve(args: ServeArgs) -> anyhow::Result<()> {
    let tls = link_tls(&args.link)?;
    let token = read_token(&args.link.token_file).map_err(anyhow::Error::msg)?;
    let config = daemon_config(args.link.config.as_ref())?;
    let Some(gpio_config) = config.gpio.as_ref() else {
        anyhow::bail!(
            "no [gpio] table in the daemon's configuration (--config): the daemon needs the robot's valve and sensor lines; `capture emulate` runs without a robot"
        );
    };
    let params = robot_params(args.link.robot.as_ref())?;
    let io = gpio::open(gpio_config)?;
    let controller = Controller::spawn(io, MonotonicClock::new(), config.loop_config(true))?;
    if let Some(warning) = &controller.realtime_warning {
        eprintln!("warning: {warning}");
    }
    let model = nonaped_capture::model::RobotModel::new(&params);
    let service = RobotService::new(
        controller,
        ServiceConfig {
            token,
            lease: config.lease(),
            robot: model.description(),
            robot_kind: proto::RobotKind::Hardware,
            parameters_toml: params.to_toml_string(),
            contact_threshold_m: gpio_config.contact_range_mm.map_or(0.0, |mm| mm / 1000.0),
            faults: Vec::new(),
        },
    );
    runtime()?.block_on(async {
        let listener = server::bind(args.link.listen).await?;
        server::serve(listener, tls, server::routes(service.clone()), service).await?;
        anyhow::Ok(())
    })
}

fn check(args: CheckArgs) -> anyhow::Result<ExitCode> {
    use nonaped_capture::daemon::check::{self, CheckEnd, CheckPlan};
    let config = DaemonConfig::from_toml_file(&args.config)?;
    let Some(gpio_config) = config.gpio.as_ref() else {
        anyhow::bail!("no [gpio] table in {}", args.config.display());
    };
    let io = gpio::open(gpio_config)?;
    // Ctrl-C and the signals that stop the daemon stop the check, retracted.
    let stop = Arc::new(AtomicBool::new(false));
    let runtime = runtime()?;
    {
        let stop = Arc::clone(&stop);
        runtime.spawn(async move {
            let name = nonaped_capture::daemon::server::signal_named().await;
            eprintln!("\n{name}: stopping");
            stop.store(true, Ordering::SeqCst);
        });
    }
    let plan = CheckPlan::new(Duration::from_millis(args.hold_ms), args.rounds);
    let end = check::run(io, plan, &stop, |line| eprint!("\r{line}   "));
    eprintln!();
    match end? {
        CheckEnd::Done => {
            eprintln!("done: every actuator retracted");
            Ok(ExitCode::SUCCESS)
        }
        CheckEnd::EStop { valve } => {
            eprintln!(
                "the e-stop was pressed while valve {valve} was open: every actuator retracted"
            );
            Ok(ExitCode::FAILURE)
        }
        CheckEnd::Stopped { valve } => {
            eprintln!("stopped while valve {valve} was open: every actuator retracted");
            Ok(ExitCode::from(130))
        }
    }
}

#[cfg(feature = "sim")]
mod emulate {
    use std::sync::{Arc, Mutex};

    use nonaped_capture::camera::CameraConfig;
    use nonaped_capture::daemon::clock::{MonotonicClock, VirtualClock};
    use nonaped_capture::daemon::control::{Controller, LoopConfig};
    use nonaped_capture::daemon::service::LinkFault;
    use nonaped_capture::emulator::{EmulatedCamera, EmulatedRobot, EmulatorControl, Fault, SimIo};
    use nonaped_capture::faults::{Faults, LoopFault};
    use nonaped_capture::link::services::emulator_server::EmulatorServer;
    use nonaped_capture::link::services::overhead_camera_server::OverheadCameraServer;
    use nonaped_capture::sim::SimRobot;

    use super::*;

    /// The faults the loop's I/O and clock inject, and the link's.
    fn split_faults(faults: &[Fault]) -> (Vec<LoopFault>, Vec<LinkFault>) {
        let mut out = (Vec::new(), Vec::new());
        for fault in faults {
            match fault {
                Fault::Loop(f) => out.0.push(*f),
                Fault::Link(f) => out.1.push(*f),
                _ => {}
            }
        }
        out
    }

    pub fn run(args: EmulateArgs) -> anyhow::Result<()> {
        let tls = link_tls(&args.link)?;
        let token = read_token(&args.link.token_file).map_err(anyhow::Error::msg)?;
        let config = daemon_config(args.link.config.as_ref())?;
        let params = robot_params(args.link.robot.as_ref())?;
        let camera_config = match &args.camera_config {
            Some(path) => CameraConfig::from_toml_file(path)?,
            None => CameraConfig::default(),
        };
        if !(args.contact_threshold_mm.is_finite() && args.contact_threshold_mm >= 0.0) {
            anyhow::bail!("--contact-threshold-mm must be a height, 0 or more");
        }
        // What clients are told (the nominal robot), and what the physics
        // runs (the hidden truth, when given).
        let robot = SimRobot::new(params.clone())?;
        let truth = match &args.true_params {
            Some(path) => SimRobot::new(robot_params(Some(path))?)?,
            None => robot.clone(),
        };
        let world = Arc::new(Mutex::new(EmulatedRobot::new(
            &truth,
            args.contact_threshold_mm / 1000.0,
            camera_config.cage_m,
        )));
        let loop_config: LoopConfig = config.loop_config(false);
        let (loop_faults, link_faults) = split_faults(&args.faults);
        // The loop's faults act through its I/O and its clock, never in it.
        let faults = Faults::new(loop_faults);
        let io = faults.io(SimIo::new(Arc::clone(&world)));
        let controller = if args.speed == "max" {
            // The stall of a virtual clock is virtual too: misses are
            // counted the same.
            Controller::spawn(
                io,
                faults.clock(VirtualClock::with_real_link()),
                loop_config,
            )?
        } else {
            Controller::spawn(io, faults.clock(MonotonicClock::new()), loop_config)?
        };
        let service = RobotService::new(
            controller,
            ServiceConfig {
                token,
                lease: config.lease(),
                robot: robot.model().description(),
                robot_kind: proto::RobotKind::Emulator,
                parameters_toml: params.to_toml_string(),
                contact_threshold_m: args.contact_threshold_mm / 1000.0,
                faults: link_faults,
            },
        );
        // The world is the loop's I/O: it must not hold the service (and
        // through it the controller), only the count.
        let trials: Arc<dyn Fn() -> u64 + Send + Sync> = Arc::new(service.trial_counter());
        world
            .lock()
            .map_err(|_| anyhow::anyhow!("the emulated robot's world is poisoned"))?
            .keep_paths(trials.clone());
        if let Some(variation) = args.variation {
            world
                .lock()
                .map_err(|_| anyhow::anyhow!("the emulated robot's world is poisoned"))?
                .vary(
                    variation,
                    args.seed,
                    truth.model().params.contact.ground_friction,
                    trials.clone(),
                );
        }
        let session_ok = {
            let service = service.clone();
            Arc::new(move |session: &str| service.session_ok(session))
        };
        let camera = Arc::new(EmulatedCamera::new(
            Arc::clone(&world),
            camera_config,
            args.seed,
            &args.faults,
            trials,
            session_ok,
        ));
        let emulator = EmulatorControl::new(world, service.clone(), &args.faults);
        let routes = server::routes(service.clone())
            .add_service(OverheadCameraServer::new(camera))
            .add_service(EmulatorServer::new(emulator));
        runtime()?.block_on(async {
            let listener = server::bind(args.link.listen).await?;
            server::serve(listener, tls, routes, service).await?;
            anyhow::Ok(())
        })
    }
}

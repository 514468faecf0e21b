//! The robot a run evolves on, from the options that name it: `sim` (the
//! rapier3d model, built from the run's robot parameters) or a daemon at
//! `grpc://HOST:PORT` / `grpcs://HOST:PORT` (a robot's `capture serve` or a
//! `capture emulate`), whose own parameters become the run's.

use std::path::PathBuf;
use std::time::Duration;

use nonaped_capture::camera::CameraConfig;
use nonaped_capture::camera::source::CameraSpec;
use nonaped_capture::client::{HardwareRobot, LinkOptions, OperatorPrompt};
use nonaped_capture::link::read_token;
use nonaped_capture::robot::Robot;
use nonaped_capture::sim::SimRobot;
use nonaped_schemas::params::RobotParams;

use crate::session::RunPlan;

/// What names a run's robot (`evolve --robot …`).
#[derive(Debug, Clone, PartialEq)]
pub struct RobotOptions {
    /// `sim`, `grpc://HOST:PORT` or `grpcs://HOST:PORT`.
    pub robot: String,
    /// The daemon's token file (a daemon only).
    pub token_file: Option<PathBuf>,
    /// The certificate the daemon's is signed by (`grpcs://` only).
    pub tls_ca: Option<PathBuf>,
    /// The overhead camera (`emulator`, `dir:PATH`, `v4l2:/dev/videoN`).
    pub camera: String,
    pub camera_config: Option<PathBuf>,
    /// Follow the marker during each trial at this rate (Hz).
    pub camera_track_hz: Option<f64>,
}

impl RobotOptions {
    /// The simulation.
    pub fn sim() -> RobotOptions {
        RobotOptions {
            robot: "sim".to_owned(),
            token_file: None,
            tls_ca: None,
            camera: "emulator".to_owned(),
            camera_config: None,
            camera_track_hz: None,
        }
    }

    pub fn is_sim(&self) -> bool {
        self.robot == "sim"
    }
}

/// Errors of naming a robot.
#[derive(Debug, thiserror::Error)]
pub enum RobotOptionsError {
    #[error("--robot {0:?}: use sim, grpc://HOST:PORT or grpcs://HOST:PORT (TLS)")]
    Unknown(String),
    #[error("--robot {0} needs --token-file FILE: the daemon's token")]
    NoToken(String),
    #[error("{0}")]
    Token(String),
    #[error("--camera: {0}")]
    Camera(String),
    #[error(transparent)]
    CameraConfig(#[from] nonaped_capture::camera::CameraConfigError),
    #[error(transparent)]
    Link(#[from] nonaped_capture::client::LinkError),
    #[error("the robot's parameters: {0}")]
    Params(#[from] nonaped_schemas::params::ParamsError),
}

/// The robot `options` name, for `plan` (whose robot parameters a
/// daemon's replace). `client` is how the daemon is told who asks;
/// `on_edge`, on hardware, is asked to have the robot carried back when it
/// reaches the cage's edge. With a daemon, the reply to its Hello is
/// returned too (what it says of its last trial).
pub fn connect(
    options: &RobotOptions,
    plan: &mut RunPlan,
    client: &str,
    on_edge: Option<OperatorPrompt>,
) -> Result<(Box<dyn Robot>, Option<nonaped_schemas::proto::HelloReply>), RobotOptionsError> {
    if options.is_sim() {
        return Ok((Box::new(SimRobot::new(plan.settings.robot.clone())?), None));
    }
    if !options.robot.starts_with("grpc://") && !options.robot.starts_with("grpcs://") {
        return Err(RobotOptionsError::Unknown(options.robot.clone()));
    }
    let Some(token_file) = &options.token_file else {
        return Err(RobotOptionsError::NoToken(options.robot.clone()));
    };
    let token = read_token(token_file).map_err(RobotOptionsError::Token)?;
    let camera: CameraSpec = options.camera.parse().map_err(RobotOptionsError::Camera)?;
    let camera_config = match &options.camera_config {
        Some(path) => CameraConfig::from_toml_file(path)?,
        None => CameraConfig::default(),
    };
    let mut robot = HardwareRobot::connect(LinkOptions {
        url: options.robot.clone(),
        tls_ca: options.tls_ca.clone(),
        token,
        camera,
        camera_config,
        client: client.to_owned(),
        // Long enough for the lease of a killed run's client to lapse.
        wait_in_use: Duration::from_secs(15),
        camera_track_hz: options.camera_track_hz,
    })?;
    let hello = robot.hello().clone();
    if !hello.robot_parameters_toml.is_empty() {
        plan.settings.robot = RobotParams::from_toml_str(&hello.robot_parameters_toml)?;
    }
    robot.on_edge = on_edge;
    Ok((Box::new(robot), Some(hello)))
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::PermissionsExt;

    use super::*;
    use crate::settings::RunSettings;

    fn plan() -> RunPlan {
        let mut settings = RunSettings::default();
        settings.robot.contact.ground_friction = 0.7;
        RunPlan::new(settings)
    }

    fn daemon(url: &str, token_file: Option<PathBuf>, camera: &str) -> RobotOptions {
        RobotOptions {
            robot: url.to_owned(),
            token_file,
            camera: camera.to_owned(),
            ..RobotOptions::sim()
        }
    }

    #[test]
    fn sim_is_the_model_of_the_plan_s_parameters() {
        let mut plan = plan();
        let (robot, hello) = connect(&RobotOptions::sim(), &mut plan, "test", None).expect("sim");
        assert!(hello.is_none());
        assert_eq!(
            robot.fitness_kind(),
            nonaped_schemas::proto::FitnessKind::ComDisplacementM
        );
        // The plan's parameters are the robot's and stay the plan's.
        assert_eq!(plan.settings.robot.contact.ground_friction, 0.7);
        let mut bad = plan.clone();
        bad.settings.robot.contact.ground_friction = -1.0;
        let err = connect(&RobotOptions::sim(), &mut bad, "test", None)
            .err()
            .expect("refused");
        assert!(err.to_string().contains("contact.ground_friction"), "{err}");
    }

    #[test]
    fn a_daemon_is_named_with_its_scheme_its_token_and_a_camera() {
        let mut plan = plan();
        let refused = |options: &RobotOptions, plan: &mut RunPlan| {
            connect(options, plan, "test", None)
                .err()
                .expect("refused")
                .to_string()
        };
        let err = refused(&daemon("http://robot:50051", None, "emulator"), &mut plan);
        assert!(
            err.contains("use sim, grpc://HOST:PORT or grpcs://HOST:PORT"),
            "{err}"
        );
        let err = refused(&daemon("grpc://robot:50051", None, "emulator"), &mut plan);
        assert!(err.contains("needs --token-file FILE"), "{err}");
        let dir = tempfile::tempdir().expect("dir");
        let missing = dir.path().join("missing");
        let err = refused(
            &daemon("grpc://robot:50051", Some(missing), "emulator"),
            &mut plan,
        );
        assert!(err.contains("missing"), "{err}");
        // A token others can read is refused; then a camera that is none.
        let token = dir.path().join("token");
        std::fs::write(&token, "secret\n").expect("token");
        std::fs::set_permissions(&token, std::fs::Permissions::from_mode(0o644)).expect("mode");
        let err = refused(
            &daemon("grpc://robot:50051", Some(token.clone()), "emulator"),
            &mut plan,
        );
        assert!(err.contains("is open to others (mode 0644)"), "{err}");
        std::fs::set_permissions(&token, std::fs::Permissions::from_mode(0o600)).expect("mode");
        let err = refused(
            &daemon("grpc://robot:50051", Some(token), "a-camera"),
            &mut plan,
        );
        assert!(err.starts_with("--camera: "), "{err}");
        // Nothing of the plan changed on the way.
        assert_eq!(plan.settings.robot.contact.ground_friction, 0.7);
    }
}

//! The host's side of the robot link: [`HardwareRobot`] runs trials on a
//! `capture serve` (or `capture emulate`) daemon through the same
//! [`Robot`] trait as the simulation, one trial at a time, and measures
//! their fitness with the overhead camera: the marker's displacement in
//! pixels between the image before and the image after.

use std::path::PathBuf;
use std::time::Duration;

use nonaped_schemas::contract::{
    CameraShot, Fitness, Observation, StepSample, StepTiming, Trial, TrialEvidence, ValveSchedule,
    timestamp,
};
use nonaped_schemas::foxglove_messages as fox;
use nonaped_schemas::proto;
use tokio::runtime::Runtime;
use tonic::transport::Channel;

use crate::camera::CameraConfig;
use crate::camera::source::{CameraSpec, DirCamera, Frame, decode};
use crate::camera::tracker::find_marker;
use crate::link::PROTOCOL_VERSION;
use crate::link::services::emulator_client::EmulatorClient;
use crate::link::services::overhead_camera_client::OverheadCameraClient;
use crate::link::services::robot_control_client::RobotControlClient;
use crate::robot::{Robot, RobotError};

mod trial;

use trial::RobotRun;

/// How to reach the robot and its camera.
#[derive(Debug, Clone)]
pub struct LinkOptions {
    /// `grpc://HOST:PORT`, or `grpcs://HOST:PORT` for TLS.
    pub url: String,
    /// With grpcs://: the certificate (PEM) the daemon's is signed by, or
    /// the daemon's own; the daemon's certificate must name HOST.
    pub tls_ca: Option<std::path::PathBuf>,
    pub token: String,
    pub camera: CameraSpec,
    pub camera_config: CameraConfig,
    /// Who this host is, for the daemon's log and other clients.
    pub client: String,
    /// How long to wait for a robot in use by another session (say, of a
    /// host process that was killed: its lease lapses within seconds).
    pub wait_in_use: Duration,
    /// Follow the marker during each trial at this rate (Hz): the
    /// emulator's camera projects it, a V4L2 camera's frames are tracked.
    pub camera_track_hz: Option<f64>,
}

/// What went wrong opening the link.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("{0:?} is not a robot address: use grpc://HOST:PORT or grpcs://HOST:PORT (TLS)")]
    Url(String),
    #[error("{0}")]
    Tls(String),
    #[error("cannot start the link's runtime")]
    Runtime(#[source] std::io::Error),
    #[error("cannot reach the robot at {url}")]
    Connect {
        url: String,
        #[source]
        source: tonic::transport::Error,
    },
    #[error("the robot at {url} refused the session: {message}")]
    Refused { url: String, message: String },
    #[error("{0}")]
    Camera(String),
}

/// The largest frame the emulator's camera may send: its PNG of a 9 m
/// arena at 200 px/m (1820 px square) is about 6 MB, of a 12 m one 11 MB,
/// past gRPC's default limit of 4 MiB.
const CAMERA_FRAME_LIMIT_BYTES: usize = 64 << 20;

enum Camera {
    Emulator(OverheadCameraClient<Channel>),
    Dir(DirCamera),
    #[cfg(target_os = "linux")]
    V4l2(PathBuf, crate::camera::v4l2::LiveCamera),
}

impl std::fmt::Debug for Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Camera::Emulator(_) => f.write_str("Camera::Emulator"),
            Camera::Dir(dir) => write!(f, "Camera::Dir({})", dir.dir.display()),
            #[cfg(target_os = "linux")]
            Camera::V4l2(device, _) => write!(f, "Camera::V4l2({})", device.display()),
        }
    }
}

/// How long the host waits for a camera image.
pub const CAMERA_TIMEOUT: Duration = Duration::from_secs(5);

/// How long the robot waits after the operator says it is back, counted
/// down, before it moves.
const COUNTDOWN_S: u64 = 3;

/// Asks a person to act (carry the robot back) and returns once they have.
pub type OperatorPrompt = Box<dyn FnMut(&str) + Send>;

/// A robot on the other end of the link.
pub struct HardwareRobot {
    runtime: Runtime,
    control: RobotControlClient<Channel>,
    emulator: Option<EmulatorClient<Channel>>,
    camera: Camera,
    camera_config: CameraConfig,
    session: String,
    /// Sent with every call that moves the robot, beside the session.
    token: tonic::metadata::MetadataValue<tonic::metadata::Ascii>,
    hello: proto::HelloReply,
    url: String,
    trials: u64,
    keepalive: tokio::task::JoinHandle<()>,
    /// Operator prompts go here (the emulator carries itself back).
    pub on_edge: Option<OperatorPrompt>,
    /// Why the run must stop before the next trial: the last one was
    /// measured and kept, but the robot could not be put back after it;
    /// or its stream broke and the robot said it is faulted.
    stop_before_next: Option<String>,
    camera_track_hz: Option<f64>,
}

impl std::fmt::Debug for HardwareRobot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HardwareRobot")
            .field("url", &self.url)
            .field("camera", &self.camera)
            .field("trials", &self.trials)
            .finish_non_exhaustive()
    }
}

/// The endpoint of a robot's URL, and its TLS settings for grpcs://.
fn endpoint(
    options: &LinkOptions,
) -> Result<(String, Option<tonic::transport::ClientTlsConfig>), LinkError> {
    let url = &options.url;
    let bad = || LinkError::Url(url.clone());
    if let Some(address) = url.strip_prefix("grpc://") {
        if address.is_empty() {
            return Err(bad());
        }
        if options.tls_ca.is_some() {
            return Err(LinkError::Tls(format!(
                "--tls-ca is for a grpcs:// robot; {url} is plaintext"
            )));
        }
        return Ok((format!("http://{address}"), None));
    }
    let address = url
        .strip_prefix("grpcs://")
        .filter(|a| !a.is_empty())
        .ok_or_else(bad)?;
    let Some(ca) = &options.tls_ca else {
        return Err(LinkError::Tls(format!(
            "{url} needs --tls-ca CA.pem: the certificate the daemon's is signed by (or the daemon's own)"
        )));
    };
    let pem = std::fs::read(ca)
        .map_err(|err| LinkError::Tls(format!("cannot read {}: {err}", ca.display())))?;
    let tls = tonic::transport::ClientTlsConfig::new()
        .ca_certificate(tonic::transport::Certificate::from_pem(pem));
    Ok((format!("https://{address}"), Some(tls)))
}

/// The connection to the robot's daemon (TLS for grpcs://).
fn open_channel(runtime: &Runtime, options: &LinkOptions) -> Result<Channel, LinkError> {
    let (endpoint, tls) = endpoint(options)?;
    runtime.block_on(async {
        let mut endpoint =
            Channel::from_shared(endpoint).map_err(|_| LinkError::Url(options.url.clone()))?;
        if let Some(tls) = tls {
            endpoint = endpoint
                .tls_config(tls)
                .map_err(|err| LinkError::Tls(format!("TLS to {}: {err}", options.url)))?;
        }
        endpoint
            .connect_timeout(Duration::from_secs(5))
            .tcp_nodelay(true)
            .connect()
            .await
            .map_err(|source| LinkError::Connect {
                url: options.url.clone(),
                source,
            })
    })
}

/// The session: `Hello` with the token, waiting up to `wait_in_use` for a
/// robot another session holds (a killed host's lapses within seconds).
fn say_hello(
    runtime: &Runtime,
    control: &mut RobotControlClient<Channel>,
    options: &LinkOptions,
) -> Result<proto::HelloReply, LinkError> {
    let asked = std::time::Instant::now();
    loop {
        let reply = runtime.block_on(control.hello(proto::HelloRequest {
            protocol_version: PROTOCOL_VERSION,
            token: options.token.clone(),
            client: options.client.clone(),
        }));
        match reply {
            Err(status)
                if status.code() == tonic::Code::ResourceExhausted
                    && asked.elapsed() < options.wait_in_use =>
            {
                std::thread::sleep(Duration::from_millis(250));
            }
            Err(status) => {
                return Err(LinkError::Refused {
                    url: options.url.clone(),
                    message: status_message(&status),
                });
            }
            Ok(reply) => return Ok(reply.into_inner()),
        }
    }
}

/// The overhead camera `options` names.
fn open_camera(
    options: &LinkOptions,
    emulator: bool,
    channel: &Channel,
) -> Result<Camera, LinkError> {
    Ok(match &options.camera {
        CameraSpec::Emulator => {
            if !emulator {
                return Err(LinkError::Camera(format!(
                    "--camera emulator needs a `capture emulate` daemon; {} is a physical robot: use dir:PATH",
                    options.url
                )));
            }
            Camera::Emulator(
                OverheadCameraClient::new(channel.clone())
                    .max_decoding_message_size(CAMERA_FRAME_LIMIT_BYTES),
            )
        }
        CameraSpec::Dir(dir) => Camera::Dir(DirCamera {
            dir: dir.clone(),
            timeout: Duration::from_secs(10),
        }),
        #[cfg(target_os = "linux")]
        CameraSpec::V4l2(device) => {
            // Opened now and kept streaming for the whole run.
            use crate::camera::v4l2::{LiveCamera, V4l2Camera, WARM_UP_FRAMES};
            let camera = V4l2Camera {
                device: device.clone(),
            };
            let live = LiveCamera::start(move || camera.open(), WARM_UP_FRAMES)
                .map_err(LinkError::Camera)?;
            Camera::V4l2(device.clone(), live)
        }
        #[cfg(not(target_os = "linux"))]
        CameraSpec::V4l2(device) => {
            return Err(LinkError::Camera(format!(
                "{}: V4L2 devices exist on Linux only; use --camera dir:PATH",
                device.display()
            )));
        }
    })
}

/// Keeps the session's lease while the host thinks between trials.
fn keep_alive(
    runtime: &Runtime,
    control: &RobotControlClient<Channel>,
    hello: &proto::HelloReply,
) -> tokio::task::JoinHandle<()> {
    let lease = hello.limits.as_ref().map_or(Duration::from_secs(10), |l| {
        Duration::from_nanos(l.session_lease_ns)
    });
    let mut control = control.clone();
    let session = hello.session.clone();
    runtime.spawn(async move {
        let mut every = tokio::time::interval((lease / 4).max(Duration::from_millis(100)));
        loop {
            every.tick().await;
            let _ = control
                .status(proto::SessionRequest {
                    session: session.clone(),
                })
                .await;
        }
    })
}

fn status_message(status: &tonic::Status) -> String {
    status.message().to_owned()
}

impl HardwareRobot {
    /// Opens a session on the robot at `options.url`.
    pub fn connect(options: LinkOptions) -> Result<HardwareRobot, LinkError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(LinkError::Runtime)?;
        let channel = open_channel(&runtime, &options)?;
        let mut control = RobotControlClient::new(channel.clone());
        let hello = say_hello(&runtime, &mut control, &options)?;
        let session = hello.session.clone();
        let emulator = (hello.robot_kind() == proto::RobotKind::Emulator)
            .then(|| EmulatorClient::new(channel.clone()));
        let camera = open_camera(&options, emulator.is_some(), &channel)?;
        if let Some(hz) = options.camera_track_hz {
            if !(hz.is_finite() && hz > 0.0 && hz <= 1000.0) {
                return Err(LinkError::Camera(format!(
                    "--camera-track {hz}: a rate of 0 to 1000 Hz"
                )));
            }
            if matches!(camera, Camera::Dir(_)) {
                return Err(LinkError::Camera(
                    "--camera-track needs a camera that streams: the emulator's or v4l2:/dev/videoN (a dir: camera writes an image when asked)".to_owned(),
                ));
            }
        }
        let keepalive = keep_alive(&runtime, &control, &hello);
        let token = options
            .token
            .parse()
            .map_err(|_| LinkError::Url("the token is not printable ASCII".to_owned()))?;
        Ok(HardwareRobot {
            runtime,
            control,
            emulator,
            camera,
            camera_config: options.camera_config,
            session,
            token,
            hello,
            url: options.url,
            trials: 0,
            keepalive,
            on_edge: None,
            stop_before_next: None,
            camera_track_hz: options.camera_track_hz,
        })
    }

    /// A request that moves the robot: with the token on its metadata.
    fn moving<T>(&self, message: T) -> tonic::Request<T> {
        let mut request = tonic::Request::new(message);
        request
            .metadata_mut()
            .insert(crate::link::TOKEN_METADATA, self.token.clone());
        request
    }

    /// What the daemon said when the session opened.
    pub fn hello(&self) -> &proto::HelloReply {
        &self.hello
    }

    /// The daemon's status now.
    pub fn status(&mut self) -> Result<proto::ControllerStatus, RobotError> {
        let request = proto::SessionRequest {
            session: self.session.clone(),
        };
        self.runtime
            .block_on(self.control.status(request))
            .map(tonic::Response::into_inner)
            .map_err(|status| RobotError::Stopped(status_message(&status)))
    }

    /// A frame from the camera, within [`CAMERA_TIMEOUT`]: a camera that
    /// gives none is a failed attempt, never a host that hangs.
    fn capture(&mut self) -> Result<Frame, String> {
        let late = || {
            format!(
                "the camera gave no image within {} s",
                CAMERA_TIMEOUT.as_secs()
            )
        };
        match &mut self.camera {
            Camera::Emulator(client) => {
                let request = proto::CaptureRequest {
                    session: self.session.clone(),
                };
                self.runtime
                    .block_on(async {
                        tokio::time::timeout(CAMERA_TIMEOUT, client.capture(request)).await
                    })
                    .map_err(|_| late())?
                    .map(|r| Frame::from(r.into_inner()))
                    .map_err(|status| format!("the camera failed: {}", status.message()))
            }
            Camera::Dir(dir) => dir.capture(),
            #[cfg(target_os = "linux")]
            Camera::V4l2(_, live) => live.capture(CAMERA_TIMEOUT),
        }
    }

    /// An image and the marker in it.
    fn shot(
        &mut self,
        phase: proto::CameraPhase,
    ) -> Result<(CameraShot, Option<(f64, f64)>), String> {
        let mut frame = self.capture()?;
        // Recorded as JPEG (a JPEG frame as it came), and the marker found
        // in the image as recorded, so that the record tells the same.
        if frame.format != "jpeg" {
            let image = decode(&frame)?;
            frame.data =
                crate::camera::render::encode_jpeg(&image, self.camera_config.jpeg_quality)
                    .map_err(|err| format!("cannot encode the camera's image: {err}"))?;
            frame.format = "jpeg".to_owned();
        }
        let image = decode(&frame)?;
        let found = find_marker(&image, &self.camera_config);
        let mut detection = found.to_message(&self.camera_config, phase);
        detection.frame_id.clone_from(&frame.frame_id);
        detection.image_unix_ns = frame.unix_ns;
        let shot = CameraShot {
            image: fox::CompressedImage {
                timestamp: Some(timestamp(frame.unix_ns)),
                frame_id: frame.frame_id,
                data: frame.data.into(),
                format: frame.format,
            },
            detection,
        };
        Ok((shot, found.position_px))
    }

    /// Starts following the marker, where the camera streams its frames.
    fn start_track(&mut self) {
        #[cfg(target_os = "linux")]
        if let (Some(hz), Camera::V4l2(_, live)) = (self.camera_track_hz, &self.camera) {
            live.start_track(hz);
        }
    }

    /// The marker over the trial just run, at the track's rate: the
    /// emulator's projection of it, or the streamed frames tracked.
    fn track(&mut self, evidence: &TrialEvidence) -> Result<Vec<proto::MarkerDetection>, String> {
        let Some(hz) = self.camera_track_hz else {
            return Ok(Vec::new());
        };
        let start = evidence.start_unix_ns;
        match &mut self.camera {
            Camera::Emulator(client) => {
                let request = proto::TrackRequest {
                    session: self.session.clone(),
                    hz,
                };
                let track = self
                    .runtime
                    .block_on(async {
                        tokio::time::timeout(CAMERA_TIMEOUT, client.track(request)).await
                    })
                    .map_err(|_| "the camera gave no track in time".to_owned())?
                    .map_err(|status| format!("the camera's track failed: {}", status.message()))?
                    .into_inner();
                Ok(track
                    .points
                    .iter()
                    .map(|p| {
                        let (x_m, y_m) = self.camera_config.to_cage(p.u_px, p.v_px);
                        proto::MarkerDetection {
                            phase: proto::CameraPhase::During as i32,
                            found: true,
                            u_px: p.u_px,
                            v_px: p.v_px,
                            x_m,
                            y_m,
                            frame_id: "overhead_camera".to_owned(),
                            image_unix_ns: start + p.trial_time_ns,
                            trial_time_ns: p.trial_time_ns,
                            ..proto::MarkerDetection::default()
                        }
                    })
                    .collect())
            }
            Camera::Dir(_) => Ok(Vec::new()),
            #[cfg(target_os = "linux")]
            Camera::V4l2(_, live) => {
                let frames = live.take_track();
                let end = evidence.end_unix_ns;
                frames
                    .iter()
                    .filter(|f| f.unix_ns >= start && f.unix_ns <= end.max(start))
                    .map(|frame| {
                        let image = decode(frame)?;
                        let found = find_marker(&image, &self.camera_config);
                        let mut detection =
                            found.to_message(&self.camera_config, proto::CameraPhase::During);
                        detection.frame_id.clone_from(&frame.frame_id);
                        detection.image_unix_ns = frame.unix_ns;
                        detection.trial_time_ns = frame.unix_ns - start;
                        Ok(detection)
                    })
                    .collect()
            }
        }
    }

    /// The image before a trial and the marker in it (into `evidence`);
    /// out of the camera's sight, the robot is carried back (by the
    /// emulator, or by a person when one is asked) and looked at again.
    fn before_image(&mut self, evidence: &mut TrialEvidence) -> Result<(f64, f64), RobotError> {
        let before = self.shot(proto::CameraPhase::Before);
        let (mut shot, mut before_px) = before.map_err(|err| attempt(err, 0, evidence.clone()))?;
        if before_px.is_none() {
            let why = shot.detection.error.clone();
            self.carry_back(&format!("the camera cannot find the marker ({why})"))?;
            let again = self.shot(proto::CameraPhase::Before);
            (shot, before_px) = again.map_err(|err| attempt(err, 0, evidence.clone()))?;
        }
        let why = shot.detection.error.clone();
        evidence.camera.push(shot);
        before_px.ok_or_else(|| {
            evidence.finish_unix_ns = crate::link::unix_now_ns();
            attempt(format!("before the trial: {why}"), 0, evidence.clone())
        })
    }

    /// The samples of a trial's reports: what a hardware robot measures.
    fn samples(&self, reports: &[proto::StepReport]) -> Vec<StepSample> {
        let sensed = self
            .hello
            .limits
            .as_ref()
            .map_or(0x3f, |l| l.sensed_feet as u16);
        reports
            .iter()
            .map(|r| {
                let mut sample = StepSample::sensed(
                    r.step,
                    r.time_ns,
                    r.contacts as u16,
                    sensed,
                    r.valves,
                    StepTiming {
                        applied_unix_ns: r.applied_unix_ns,
                        lateness_ns: r.lateness_ns,
                        skipped: r.skipped,
                    },
                );
                sample.contacts_missing = r.contacts_missing;
                sample
            })
            .collect()
    }

    /// The fitness of a marker seen at `before` and then `after` (pixels):
    /// its displacement, as the paper measures it, and in metres.
    fn fitness(&self, before: (f64, f64), after: (f64, f64)) -> Fitness {
        let (du, dv) = (after.0 - before.0, after.1 - before.1);
        let (sx, sy) = self.camera_config.scale();
        // Image y runs down, the cage's y left.
        let moved = glam::DVec3::new(du / sx, -dv / sy, 0.0);
        Fitness {
            value: du.hypot(dv),
            kind: proto::FitnessKind::MarkerDisplacementPx,
            displacement_m: None,
            marker_displacement_m: Some(moved),
            settled_marker_displacement_m: Some(moved),
        }
    }

    /// After a trial that left the marker near a wall: the emulator puts
    /// the robot back itself; a person carries the physical one.
    fn keep_in_cage(&mut self, x_m: f64, y_m: f64) -> Result<(), RobotError> {
        if !self.camera_config.near_edge(x_m, y_m) {
            return Ok(());
        }
        let message = format!(
            "the marker is at ({x_m:.2}, {y_m:.2}) m, within {:.2} m of the cage's wall",
            self.camera_config.edge_margin_m
        );
        self.carry_back(&message)
    }

    /// The robot back in the middle of the cage: the emulator does it; a
    /// person is asked for the physical robot (or the run stops when no one
    /// can be asked).
    fn carry_back(&mut self, message: &str) -> Result<(), RobotError> {
        let request = self.moving(proto::SessionRequest {
            session: self.session.clone(),
        });
        if let Some(emulator) = self.emulator.as_mut() {
            self.runtime
                .block_on(emulator.return_to_start(request))
                .map_err(|status| {
                    RobotError::Stopped(format!(
                        "{message}; the emulator could not carry it back: {}",
                        status.message()
                    ))
                })?;
            return Ok(());
        }
        match self.on_edge.as_mut() {
            Some(prompt) => {
                prompt(message);
                // Hands off the robot: it moves after a countdown.
                for left in (1..=COUNTDOWN_S).rev() {
                    eprint!("\rthe robot moves in {left} s ");
                    std::thread::sleep(Duration::from_secs(1));
                }
                eprintln!("\rthe robot moves now  ");
                Ok(())
            }
            None => Err(RobotError::Stopped(format!(
                "{message}: carry the robot back to the middle and resume the run"
            ))),
        }
    }
}

impl Drop for HardwareRobot {
    fn drop(&mut self) {
        self.keepalive.abort();
        let request = proto::SessionRequest {
            session: self.session.clone(),
        };
        let mut control = self.control.clone();
        let _ = self.runtime.block_on(async move {
            tokio::time::timeout(Duration::from_secs(2), control.goodbye(request)).await
        });
    }
}

/// Why an outcome gives no fitness, if it does not: `Ok` a failed
/// attempt's reason (tried again), `Err` why the run must stop (a fault the
/// robot latched).
fn unscored(outcome: &proto::TrialOutcome) -> Option<Result<String, String>> {
    if outcome.completed {
        return None;
    }
    let reason = proto::AbortReason::try_from(outcome.reason).unwrap_or_default();
    let why = format!(
        "the robot aborted the trial after {} steps ({}): {}",
        outcome.steps,
        reason.as_str_name(),
        outcome.detail
    );
    let latched = matches!(
        reason,
        proto::AbortReason::EstopCommand
            | proto::AbortReason::EstopInput
            | proto::AbortReason::MissedSteps
            | proto::AbortReason::IoError
    );
    Some(if latched {
        Err(format!(
            "{why}; the fault is latched until someone resets the robot"
        ))
    } else {
        Ok(why)
    })
}

fn attempt(reason: String, steps: u32, evidence: TrialEvidence) -> RobotError {
    RobotError::Attempt {
        reason,
        steps,
        evidence: Some(Box::new(evidence)),
    }
}

impl Robot for HardwareRobot {
    fn kind(&self) -> proto::RobotKind {
        self.hello.robot_kind()
    }

    fn fitness_kind(&self) -> proto::FitnessKind {
        proto::FitnessKind::MarkerDisplacementPx
    }

    fn description(&self) -> proto::RobotDescription {
        self.hello.robot.clone().unwrap_or_default()
    }

    fn observation(&self) -> Option<Observation> {
        Some(
            self.hello
                .limits
                .as_ref()
                .map_or(Observation::DEFAULT, Observation::of_limits),
        )
    }

    fn cage(&self) -> Option<proto::Cage> {
        Some(self.camera_config.cage())
    }

    fn run_trial(&mut self, schedule: &ValveSchedule) -> Result<Trial, RobotError> {
        if let Some(why) = self.stop_before_next.take() {
            return Err(RobotError::Stopped(why));
        }
        let mut waits = 0;
        // The before-image, then the trial; a robot busy with an earlier
        // client's trial is waited for and looked at again (it moved).
        let (mut evidence, before_px, run) = loop {
            let mut evidence = TrialEvidence {
                begin_unix_ns: crate::link::unix_now_ns(),
                ..TrialEvidence::default()
            };
            let before_px = self.before_image(&mut evidence)?;
            self.start_track();
            if let Some(run) = self.run_once(schedule, &mut waits)? {
                break (evidence, before_px, run);
            }
        };
        let RobotRun {
            started,
            reports,
            outcome,
            broken,
        } = run;
        evidence.start_unix_ns = started
            .as_ref()
            .map_or(evidence.begin_unix_ns, |s| s.start_unix_ns);
        let applied = reports.iter().filter(|r| !r.skipped).count() as u32;
        let fail = |mut evidence: TrialEvidence, why: String| {
            evidence.finish_unix_ns = crate::link::unix_now_ns();
            attempt(why, applied, evidence)
        };
        if let Some(why) = broken {
            return Err(fail(evidence, why));
        }
        let Some(outcome) = outcome else {
            return Err(fail(evidence, "no outcome".to_owned()));
        };
        evidence.end_unix_ns = outcome.end_unix_ns;
        evidence.skipped_steps = outcome.skipped_steps;
        evidence.max_lateness_ns = outcome.max_lateness_ns;
        match unscored(&outcome) {
            None => {}
            Some(Err(stop)) => return Err(RobotError::Stopped(stop)),
            Some(Ok(why)) => return Err(fail(evidence, why)),
        }
        if reports.len() != schedule.steps().len() {
            return Err(fail(
                evidence,
                format!(
                    "the robot reported {} of {} steps",
                    reports.len(),
                    schedule.steps().len()
                ),
            ));
        }
        // The marker during the trial: a track that fails leaves the
        // trial, measured by its two images, without one.
        match self.track(&evidence) {
            Ok(track) => evidence.track = track,
            Err(why) => eprintln!("warning: no camera track of this trial: {why}"),
        }
        let after = self.shot(proto::CameraPhase::After);
        let (shot, after_px) = match after {
            Ok(found) => found,
            Err(err) => return Err(fail(evidence, err)),
        };
        evidence.camera.push(shot);
        evidence.finish_unix_ns = crate::link::unix_now_ns();
        let Some(after_px) = after_px else {
            let why = evidence.camera[1].detection.error.clone();
            return Err(fail(evidence, format!("after the trial: {why}")));
        };
        let samples = self.samples(&reports);
        let fitness = self.fitness(before_px, after_px);
        let (x_m, y_m) = self.camera_config.to_cage(after_px.0, after_px.1);
        // The trial is measured: kept even when the robot cannot be put
        // back, and the run stops before the next one moves it.
        if let Err(err) = self.keep_in_cage(x_m, y_m) {
            self.stop_before_next = Some(err.to_string());
        }
        Ok(Trial {
            samples,
            fitness,
            evidence: Some(Box::new(evidence)),
        })
    }

    fn try_clone(&self) -> Option<Box<dyn Robot>> {
        None
    }
}

//! `capture emulate`: the daemon's own service and control loop, with the
//! robot's lines replaced by the rapier3d robot in one persistent world
//! (it stays where its last trial left it, as the physical robot does), an
//! overhead camera drawn from that world, and faults injected on demand.
//!
//! The contact sensors read as the paper's do: "contact" when a lower
//! foot's lowest point is within a threshold (6 mm) of the ground.

use std::str::FromStr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use nonaped_schemas::contract::{CONTROL_STEP_NS, LOWER_FEET, StepSample, TRIAL_STEPS};
use nonaped_schemas::proto;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tonic::{Request, Response, Status};

use crate::camera::CameraConfig;
use crate::camera::render::{Scene, encode_png, render};
use crate::daemon::io::{IoError, RobotIo};
use crate::daemon::service::LinkFault;
use crate::faults::LoopFault;
use crate::link::services::emulator_server::Emulator;
use crate::link::services::overhead_camera_server::OverheadCamera;
use crate::link::unix_now_ns;
use crate::sim::{LiveWorld, SimRobot};

/// The emulated robot's world, shared by its lines and its camera.
#[derive(Debug)]
pub struct EmulatedRobot {
    world: LiveWorld,
    last: StepSample,
    threshold_m: f64,
    varying: Option<Varying>,
    path: MarkerPath,
    /// Where the hidden world's physics broke, if it has since the robot
    /// was last carried back: what the journal told.
    broke: Option<String>,
}

/// The marker's path over the current trial, for the camera's track: where
/// it was as the trial started and after each of its steps.
#[derive(Default)]
struct MarkerPath {
    trials: Option<Arc<dyn Fn() -> u64 + Send + Sync>>,
    /// The trial (as `trials` counts them) the points are of.
    trial: u64,
    points: Vec<glam::DVec3>,
}

impl std::fmt::Debug for MarkerPath {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MarkerPath")
            .field("trial", &self.trial)
            .field("points", &self.points.len())
            .finish_non_exhaustive()
    }
}

/// How the emulated robot varies from trial to trial (`capture emulate
/// --variation`): as each trial starts, the robot is turned by up to
/// `yaw_deg` either way about its centre of mass and moved by up to
/// `shift_m` along each axis, and the ground's friction is drawn within
/// `friction` (a share) of its nominal value, each uniformly, from the
/// emulator's seed. A real robot never starts two trials alike, nor on
/// quite the same floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Variation {
    pub yaw_deg: f64,
    pub shift_m: f64,
    pub friction: f64,
}

impl Default for Variation {
    fn default() -> Self {
        Variation {
            yaw_deg: 5.0,
            shift_m: 0.01,
            friction: 0.15,
        }
    }
}

impl FromStr for Variation {
    type Err = String;

    /// `default`, or `yaw=DEG,shift=M,friction=SHARE` (any of them; the
    /// others keep their defaults).
    fn from_str(text: &str) -> Result<Variation, String> {
        let mut variation = Variation::default();
        if text == "default" {
            return Ok(variation);
        }
        for part in text.split(',') {
            let (key, value) = part
                .split_once('=')
                .ok_or_else(|| format!("{part:?}: expected KEY=VALUE (yaw, shift, friction)"))?;
            let value: f64 = value
                .parse()
                .ok()
                .filter(|v: &f64| v.is_finite() && *v >= 0.0)
                .ok_or_else(|| format!("{part:?}: the value must be a number, 0 or more"))?;
            match key {
                "yaw" => variation.yaw_deg = value,
                "shift" => variation.shift_m = value,
                "friction" if value < 1.0 => variation.friction = value,
                "friction" => return Err("friction is a share of the nominal, below 1".to_owned()),
                other => return Err(format!("{other:?}: not yaw, shift or friction")),
            }
        }
        Ok(variation)
    }
}

/// A variation being drawn: its generator and the trial last varied for.
struct Varying {
    variation: Variation,
    rng: ChaCha8Rng,
    trials: Arc<dyn Fn() -> u64 + Send + Sync>,
    varied_for: u64,
    nominal_friction: f64,
}

impl std::fmt::Debug for Varying {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Varying")
            .field("variation", &self.variation)
            .field("varied_for", &self.varied_for)
            .finish_non_exhaustive()
    }
}

impl EmulatedRobot {
    /// The robot at rest in the middle of a cage of `cage_m` (length,
    /// width): the camera's, so that it stays on the images.
    pub fn new(robot: &SimRobot, contact_threshold_m: f64, cage_m: [f64; 2]) -> EmulatedRobot {
        let world = LiveWorld::new(robot, cage_m);
        EmulatedRobot {
            last: world.sample(),
            world,
            threshold_m: contact_threshold_m,
            varying: None,
            path: MarkerPath::default(),
            broke: None,
        }
    }

    /// From now on, keeps the marker's path over each trial (as `trials`
    /// counts them) for the camera's track.
    pub fn keep_paths(&mut self, trials: Arc<dyn Fn() -> u64 + Send + Sync>) {
        self.path = MarkerPath {
            trial: trials(),
            trials: Some(trials),
            points: Vec::new(),
        };
    }

    /// Starts the path anew if a trial has started since it last did.
    fn path_for_new_trial(&mut self) {
        let Some(trials) = &self.path.trials else {
            return;
        };
        let trial = trials();
        if trial != self.path.trial {
            self.path.trial = trial;
            self.path.points = vec![self.last.marker_m];
        }
    }

    /// The last trial's marker path: at its start and after each of its
    /// steps (none before the first trial).
    pub fn last_path(&self) -> &[glam::DVec3] {
        &self.path.points
    }

    /// From now on, each trial (as `trials` counts them) starts varied as
    /// `variation` says, drawn from `seed`; the journal (stderr) tells
    /// each draw. `nominal_friction` is the hidden robot's.
    pub fn vary(
        &mut self,
        variation: Variation,
        seed: u64,
        nominal_friction: f64,
        trials: Arc<dyn Fn() -> u64 + Send + Sync>,
    ) {
        self.varying = Some(Varying {
            variation,
            // Its own stream: the camera's noise draws from the same seed.
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x7661_7279),
            varied_for: trials(),
            trials,
            nominal_friction,
        });
    }

    /// Varies the robot if a trial has started since it last did.
    fn vary_for_new_trial(&mut self) {
        let Some(varying) = self.varying.as_mut() else {
            return;
        };
        let trial = (varying.trials)();
        if trial == varying.varied_for {
            return;
        }
        varying.varied_for = trial;
        let v = varying.variation;
        let mut within = |half: f64| {
            if half > 0.0 {
                varying.rng.random_range(-half..=half)
            } else {
                0.0
            }
        };
        let yaw_deg = within(v.yaw_deg);
        let shift = [within(v.shift_m), within(v.shift_m)];
        let friction = varying.nominal_friction * (1.0 + within(v.friction));
        if self.broke.is_some() {
            // Drawn all the same, so that later trials' draws stay theirs.
            return;
        }
        self.world.nudge(yaw_deg.to_radians(), shift);
        self.world.set_ground_friction(friction);
        self.last = self.world.sample();
        eprintln!(
            "variation: trial {trial} starts turned {yaw_deg:+.2} deg, moved ({:+.1}, {:+.1}) mm, ground friction {friction:.4}",
            shift[0] * 1e3,
            shift[1] * 1e3
        );
    }

    /// The marker's position now, world metres; none while the robot is
    /// broken (out of the cage until it is carried back).
    pub fn marker_m(&self) -> Option<glam::DVec3> {
        self.broke.is_none().then_some(self.last.marker_m)
    }

    /// Back at rest in the middle of the cage, whole again.
    pub fn return_to_start(&mut self) {
        self.world.return_to_start();
        self.last = self.world.sample();
        self.broke = None;
    }

    /// One control step of the hidden world's physics, the marker's path
    /// kept. A step the physics does not hold (an actuator through its end
    /// stop, a state not finite: where the solver gives way, as against a
    /// wall it may) breaks the robot: a physical robot's rods do not pass
    /// their stops, so nothing after it is a measurement. The journal
    /// (stderr) tells it; the robot is then out of the cage, its world not
    /// stepped, its feet touching nothing and the camera seeing no marker,
    /// so that the trial is a failed attempt, until it is carried back.
    fn step(&mut self) {
        if self.broke.is_some() {
            return;
        }
        self.world.step();
        let sample = self.world.sample();
        if !self.world.physics_held(&sample) {
            let when = match &self.path.trials {
                Some(_) if !self.path.points.is_empty() => format!(
                    "in trial {} after {} of its steps",
                    self.path.trial,
                    self.path.points.len() - 1
                ),
                _ => format!("at its step {}", sample.step),
            };
            let why = format!(
                "the hidden world's physics broke {when}: an actuator through its end stop or a state not finite; the robot is out of the cage until carried back"
            );
            eprintln!("physics: {why}");
            self.broke = Some(why);
            return;
        }
        self.last = sample;
        let path = &mut self.path.points;
        if !path.is_empty() && path.len() <= TRIAL_STEPS as usize {
            path.push(self.last.marker_m);
        }
    }

    /// The contact sensors now: none while the robot is broken.
    fn feet(&self) -> u16 {
        if self.broke.is_some() {
            return 0;
        }
        self.world.feet_within(&self.last, self.threshold_m) & LOWER_FEET
    }
}

/// The emulated robot's lines: valves set the motors; reading the sensors
/// at the end of a control step runs that step's physics.
#[derive(Debug, Clone)]
pub struct SimIo {
    robot: Arc<Mutex<EmulatedRobot>>,
}

impl SimIo {
    pub fn new(robot: Arc<Mutex<EmulatedRobot>>) -> SimIo {
        SimIo { robot }
    }

    fn robot(&self) -> Result<std::sync::MutexGuard<'_, EmulatedRobot>, IoError> {
        self.robot
            .lock()
            .map_err(|_| IoError("the emulated robot's world is poisoned".to_owned()))
    }
}

impl RobotIo for SimIo {
    fn apply(&mut self, valves: u32) -> Result<(), IoError> {
        let mut robot = self.robot()?;
        robot.vary_for_new_trial();
        robot.path_for_new_trial();
        robot.world.set_valves(valves);
        Ok(())
    }

    fn contacts(&mut self) -> Result<u16, IoError> {
        let mut robot = self.robot()?;
        robot.step();
        Ok(robot.feet())
    }

    fn estop(&mut self) -> Result<bool, IoError> {
        Ok(false)
    }
}

/// A fault `capture emulate --fault KIND@trial=N[,step=S][,ms=M]` injects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    Loop(LoopFault),
    Link(LinkFault),
    /// The camera's first image after trial `trial` starts shows no ball.
    HideMarker {
        trial: u64,
    },
    /// The camera's first image after trial `trial` starts takes `ms`.
    StallCamera {
        trial: u64,
        ms: u64,
    },
    /// Carrying the robot back fails once after trial `trial` started.
    NoCarry {
        trial: u64,
    },
}

/// Faults that fire once, at the first chance after their trial started.
#[derive(Debug, Default)]
struct OnceAfter(Vec<(u64, AtomicBool)>);

impl OnceAfter {
    fn new(trials: impl Iterator<Item = u64>) -> OnceAfter {
        OnceAfter(trials.map(|t| (t, AtomicBool::new(false))).collect())
    }

    /// Whether one fires now, the daemon's trial count being `started`.
    fn fires(&self, started: u64) -> bool {
        self.0
            .iter()
            .any(|(trial, done)| *trial == started && !done.swap(true, Ordering::SeqCst))
    }
}

/// The faults `--fault` knows, for `--help`.
pub const FAULT_HELP: &str = "\
drop-link@trial=N,step=S     the link drops as step S's report of trial N goes out
delay@trial=N,step=S,ms=M    every report of trial N from step S on is held back M ms
stall@trial=N,step=S,ms=M    the control loop stops M ms at step S of trial N
drop-contacts@trial=N,step=S[,steps=K]  no contact readings for K steps (default 1) from S
hide-marker@trial=N          the camera's first image after trial N starts shows no marker
stall-camera@trial=N,ms=M    the camera's first image after trial N starts takes M ms
no-carry@trial=N             carrying the robot back fails once after trial N started
refuse-start@trial=N         the robot refuses to start trial N
panic@trial=N,step=S         the control loop panics after applying step S of trial N
(trials are counted from 1 as the daemon receives them, retries included)";

impl FromStr for Fault {
    type Err = String;

    fn from_str(text: &str) -> Result<Fault, String> {
        let (kind, args) = text.split_once('@').ok_or_else(|| {
            format!("{text:?}: a fault is KIND@trial=N[,step=S][,ms=M]; see --help")
        })?;
        let mut trial = None;
        let mut step = None;
        let mut ms = None;
        let mut steps = None;
        for arg in args.split(',') {
            let (key, value) = arg
                .split_once('=')
                .ok_or_else(|| format!("{text:?}: {arg:?} is not KEY=VALUE"))?;
            let value: u64 = value
                .parse()
                .map_err(|_| format!("{text:?}: {key}={value:?} is not a whole number"))?;
            match key {
                "trial" if value >= 1 => trial = Some(value),
                "trial" => return Err(format!("{text:?}: trials count from 1")),
                "step" => step = Some(value as u32),
                "ms" => ms = Some(value),
                "steps" => steps = Some(value as u32),
                _ => {
                    return Err(format!(
                        "{text:?}: unknown key {key:?} (trial, step, ms, steps)"
                    ));
                }
            }
        }
        let trial = trial.ok_or_else(|| format!("{text:?}: which trial? add trial=N"))?;
        let need_step = || step.ok_or_else(|| format!("{text:?}: which step? add step=S"));
        let need_ms = || ms.ok_or_else(|| format!("{text:?}: how long? add ms=M"));
        Ok(match kind {
            "drop-link" => Fault::Link(LinkFault::DropLink {
                trial,
                step: need_step()?,
            }),
            "delay" => Fault::Link(LinkFault::Delay {
                trial,
                step: need_step()?,
                ms: need_ms()?,
            }),
            "refuse-start" => Fault::Link(LinkFault::RefuseStart { trial }),
            "stall" => Fault::Loop(LoopFault::Stall {
                trial,
                step: need_step()?,
                ns: need_ms()? * 1_000_000,
            }),
            "drop-contacts" => Fault::Loop(LoopFault::DropContacts {
                trial,
                step: need_step()?,
                steps: steps.unwrap_or(1),
            }),
            "hide-marker" => Fault::HideMarker { trial },
            "stall-camera" => Fault::StallCamera {
                trial,
                ms: need_ms()?,
            },
            "no-carry" => Fault::NoCarry { trial },
            "panic" => Fault::Loop(LoopFault::Panic {
                trial,
                step: need_step()?,
            }),
            other => {
                return Err(format!(
                    "{text:?}: unknown fault {other:?}; the faults are drop-link, delay, stall, drop-contacts, hide-marker, stall-camera, no-carry, refuse-start, panic"
                ));
            }
        })
    }
}

/// The emulated overhead camera.
pub struct EmulatedCamera {
    robot: Arc<Mutex<EmulatedRobot>>,
    config: CameraConfig,
    scene: Scene,
    rng: Mutex<ChaCha8Rng>,
    /// Trials whose first later image hides the marker.
    hide: OnceAfter,
    /// Trials whose first later image is late, and by how much.
    stall: Vec<(u64, u64)>,
    stalled: OnceAfter,
    trials: Arc<dyn Fn() -> u64 + Send + Sync>,
    token_check: Arc<dyn Fn(&str) -> bool + Send + Sync>,
}

impl std::fmt::Debug for EmulatedCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmulatedCamera")
            .field("config", &self.config)
            .field("scene", &self.scene)
            .finish_non_exhaustive()
    }
}

impl EmulatedCamera {
    /// A camera over `robot`'s cage; `trials` counts the trials started so
    /// far and `session_ok` accepts the owner's session.
    pub fn new(
        robot: Arc<Mutex<EmulatedRobot>>,
        config: CameraConfig,
        seed: u64,
        faults: &[Fault],
        trials: Arc<dyn Fn() -> u64 + Send + Sync>,
        session_ok: Arc<dyn Fn(&str) -> bool + Send + Sync>,
    ) -> EmulatedCamera {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let scene = Scene::random(&config, &mut rng);
        EmulatedCamera {
            robot,
            config,
            scene,
            rng: Mutex::new(rng),
            hide: OnceAfter::new(faults.iter().filter_map(|f| match f {
                Fault::HideMarker { trial } => Some(*trial),
                _ => None,
            })),
            stall: faults
                .iter()
                .filter_map(|f| match f {
                    Fault::StallCamera { trial, ms } => Some((*trial, *ms)),
                    _ => None,
                })
                .collect(),
            stalled: OnceAfter::new(faults.iter().filter_map(|f| match f {
                Fault::StallCamera { trial, .. } => Some(*trial),
                _ => None,
            })),
            trials,
            token_check: session_ok,
        }
    }

    /// The marker over the last trial at `hz` of trial time, from its step
    /// 0 to its last step's end: pixels, projected through the camera's
    /// calibration from the path the world kept (linear between steps).
    /// The journal (stderr) tells the points.
    pub fn track_points(&self, hz: f64) -> Result<Vec<proto::TrackPoint>, String> {
        if !(hz.is_finite() && hz > 0.0 && hz <= 1000.0) {
            return Err(format!("a track at {hz} Hz: 0 to 1000 Hz"));
        }
        let robot = self
            .robot
            .lock()
            .map_err(|_| "the emulated robot's world is poisoned".to_owned())?;
        let path = robot.last_path();
        if path.len() < 2 {
            return Err("no trial to track yet".to_owned());
        }
        let step_s = CONTROL_STEP_NS as f64 / 1e9;
        let end_s = (path.len() - 1) as f64 * step_s;
        let points: Vec<proto::TrackPoint> = (0..)
            .map(|k| k as f64 / hz)
            .take_while(|&t| t <= end_s + 1e-12)
            .map(|t| {
                let at = t / step_s;
                let i = (at.floor() as usize).min(path.len() - 2);
                let marker = path[i].lerp(path[i + 1], at - i as f64);
                let (u, v) = self.config.to_pixel(marker.x, marker.y);
                proto::TrackPoint {
                    trial_time_ns: (t * 1e9).round() as u64,
                    u_px: u,
                    v_px: v,
                }
            })
            .collect();
        let listed: Vec<String> = points
            .iter()
            .map(|p| format!("{:.3},{:.3}", p.u_px, p.v_px))
            .collect();
        eprintln!(
            "camera track: trial {}, {} points at {hz} Hz (px): {}",
            (self.trials)(),
            points.len(),
            listed.join(" ")
        );
        Ok(points)
    }

    /// An image now: PNG bytes.
    pub fn take_image(&self) -> Result<Vec<u8>, String> {
        let marker = self
            .robot
            .lock()
            .map_err(|_| "the emulated robot's world is poisoned".to_owned())?
            .marker_m()
            .filter(|m| m.is_finite());
        let started = (self.trials)();
        let hidden = self.hide.fires(started);
        if self.stalled.fires(started) {
            let ms = self
                .stall
                .iter()
                .find(|(trial, _)| *trial == started)
                .map_or(0, |(_, ms)| *ms);
            std::thread::sleep(std::time::Duration::from_millis(ms));
        }
        let at = marker
            .filter(|_| !hidden)
            .map(|m| self.config.to_pixel(m.x, m.y));
        let mut rng = self
            .rng
            .lock()
            .map_err(|_| "the camera's noise is poisoned".to_owned())?;
        let image = render(&self.config, &self.scene, at, &mut rng);
        encode_png(&image).map_err(|err| err.to_string())
    }
}

impl EmulatedCamera {
    /// Refuses a caller that does not own the robot's session.
    fn owner(&self, session: &str) -> Result<(), Status> {
        if (self.token_check)(session) {
            Ok(())
        } else {
            Err(Status::permission_denied(
                "not the robot's owner: open a session with Hello first",
            ))
        }
    }
}

#[tonic::async_trait]
impl OverheadCamera for Arc<EmulatedCamera> {
    async fn capture(
        &self,
        request: Request<proto::CaptureRequest>,
    ) -> Result<Response<proto::CameraFrame>, Status> {
        self.owner(&request.get_ref().session)?;
        let camera = Arc::clone(self);
        let unix_ns = unix_now_ns();
        let data = tokio::task::spawn_blocking(move || camera.take_image())
            .await
            .map_err(|err| Status::internal(err.to_string()))?
            .map_err(Status::internal)?;
        Ok(Response::new(proto::CameraFrame {
            unix_ns,
            format: "png".to_owned(),
            data,
            frame_id: "overhead_camera".to_owned(),
        }))
    }

    async fn track(
        &self,
        request: Request<proto::TrackRequest>,
    ) -> Result<Response<proto::MarkerTrack>, Status> {
        self.owner(&request.get_ref().session)?;
        let points = self
            .track_points(request.get_ref().hz)
            .map_err(Status::failed_precondition)?;
        Ok(Response::new(proto::MarkerTrack { points }))
    }
}

/// The emulator's own RPCs.
#[derive(Debug, Clone)]
pub struct EmulatorControl {
    pub robot: Arc<Mutex<EmulatedRobot>>,
    pub service: crate::daemon::service::RobotService,
    /// Trials after which carrying back fails once (the `no-carry` fault).
    no_carry: Arc<OnceAfter>,
}

impl EmulatorControl {
    pub fn new(
        robot: Arc<Mutex<EmulatedRobot>>,
        service: crate::daemon::service::RobotService,
        faults: &[Fault],
    ) -> EmulatorControl {
        EmulatorControl {
            robot,
            service,
            no_carry: Arc::new(OnceAfter::new(faults.iter().filter_map(|f| match f {
                Fault::NoCarry { trial } => Some(*trial),
                _ => None,
            }))),
        }
    }
}

#[tonic::async_trait]
impl Emulator for EmulatorControl {
    async fn return_to_start(
        &self,
        request: Request<proto::SessionRequest>,
    ) -> Result<Response<proto::ControllerStatus>, Status> {
        self.service.mover(&request, &request.get_ref().session)?;
        let status = self.service.owned_status(&request.get_ref().session)?;
        if status.state == proto::ControllerState::Running as i32 {
            return Err(Status::failed_precondition("a trial is running"));
        }
        if self.no_carry.fires(self.service.trials_requested()) {
            return Err(Status::unavailable(
                "the robot could not be carried back (injected fault)",
            ));
        }
        self.robot
            .lock()
            .map_err(|_| Status::internal("the emulated robot's world is poisoned"))?
            .return_to_start();
        Ok(Response::new(status))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The marker's position when the outcome of a gait ending extended
    /// arrives (what the camera draws for the after-image), and 2 s later.
    fn marker_at_outcome_and_at_rest(settle_ns: u64) -> (glam::DVec3, glam::DVec3) {
        use crate::daemon::clock::VirtualClock;
        use crate::daemon::control::{Controller, LinkWatch, LoopConfig, LoopEvent, TrialJob};
        use nonaped_schemas::contract::ValvePair;
        let sim = SimRobot::new(nonaped_schemas::params::RobotParams::default()).expect("robot");
        let robot = Arc::new(Mutex::new(EmulatedRobot::new(&sim, 0.006, [3.05, 1.22])));
        let clock = VirtualClock::new();
        let config = LoopConfig {
            heartbeat_timeout_ns: u64::MAX,
            settle_ns,
            ..LoopConfig::default()
        };
        let mut controller =
            Controller::spawn(SimIo::new(Arc::clone(&robot)), clock.clone(), config)
                .expect("the loop starts");
        // Push and pull in turn, every actuator pushed at the end.
        let valves: Vec<u32> = (0..TRIAL_STEPS)
            .map(|k| {
                let pair = if (k / 15) % 2 == 0 {
                    ValvePair::Pull
                } else {
                    ValvePair::Push
                };
                if k >= TRIAL_STEPS - 20 {
                    ValvePair::Push.everywhere()
                } else {
                    pair.everywhere()
                }
            })
            .collect();
        let (events, received) = Controller::event_queue(valves.len());
        controller
            .run_trial(TrialJob {
                trial_id: 1,
                valves,
                watch: Arc::new(LinkWatch::new(clock.reader())),
                sink: Box::new(events),
            })
            .expect("queued");
        let outcome = received
            .iter()
            .find_map(|event| match event {
                LoopEvent::Outcome(outcome) => Some(outcome),
                _ => None,
            })
            .expect("an outcome");
        assert!(outcome.completed, "{outcome:?}");
        let at_outcome = robot.lock().expect("world").marker_m().expect("whole");
        controller.shutdown();
        let mut io = SimIo::new(Arc::clone(&robot));
        for _ in 0..80 {
            io.contacts().expect("a step");
        }
        let at_rest = robot.lock().expect("world").marker_m().expect("whole");
        (at_outcome, at_rest)
    }

    #[test]
    fn a_robot_whose_hidden_physics_breaks_is_out_of_the_cage_until_carried_back() {
        use nonaped_schemas::contract::ValvePair;
        let sim = SimRobot::new(nonaped_schemas::params::RobotParams::default()).expect("robot");
        let robot = Arc::new(Mutex::new(EmulatedRobot::new(&sim, 0.006, [4.0, 4.0])));
        let rest = robot.lock().expect("world").marker_m().expect("whole");
        let camera = EmulatedCamera::new(
            Arc::clone(&robot),
            CameraConfig {
                cage_px: [20.0, 20.0, 420.0, 420.0],
                cage_m: [4.0, 4.0],
                ..CameraConfig::default()
            },
            1,
            &[],
            Arc::new(|| 1),
            Arc::new(|_| true),
        );
        let sees_marker = |camera: &EmulatedCamera| {
            let png = camera.take_image().expect("an image");
            let image = image::load_from_memory(&png).expect("a PNG").to_rgb8();
            crate::camera::tracker::find_marker(&image, &camera.config)
                .position_px
                .is_some()
        };
        assert!(sees_marker(&camera), "the camera sees the whole robot");
        // Turned to face away from the wall 2 m out and moved so that its
        // marker is 0.2 m from it: its hind half is through the wall, and
        // pushing, the solver throws it out through its end stops (as
        // the calibration's caged simulation of the same start breaks).
        robot
            .lock()
            .expect("world")
            .world
            .nudge(std::f64::consts::PI, [1.8 + rest.x, rest.y]);
        let mut io = SimIo::new(Arc::clone(&robot));
        io.apply(ValvePair::Push.everywhere()).expect("valves");
        let mut feet = Vec::new();
        for _ in 0..TRIAL_STEPS {
            feet.push(io.contacts().expect("a step"));
        }
        let broke = robot.lock().expect("world").broke.clone();
        let why = broke.expect("the physics broke");
        assert!(why.contains("end stop"), "{why}");
        let at = feet.iter().position(|&f| f == 0).expect("the feet lifted");
        assert!(
            feet[at..].iter().all(|&f| f == 0),
            "no foot touches once broken"
        );
        assert_eq!(robot.lock().expect("world").marker_m(), None);
        assert!(!sees_marker(&camera), "no marker on the image");
        robot.lock().expect("world").return_to_start();
        let back = robot
            .lock()
            .expect("world")
            .marker_m()
            .expect("whole again");
        assert!((back - rest).length() < 1e-9, "{back} against {rest}");
        assert!(sees_marker(&camera));
        assert_ne!(io.contacts().expect("a step"), 0, "standing again");
    }

    #[test]
    fn the_after_image_sees_the_robot_at_rest() {
        let (shot, rest) = marker_at_outcome_and_at_rest(500_000_000);
        let moved = (shot - rest).length();
        assert!(
            moved < 0.001,
            "the marker moved {:.2} mm after the shot",
            moved * 1e3
        );
        // Without the settle time the shot catches it moving.
        let (shot, rest) = marker_at_outcome_and_at_rest(0);
        let moved = (shot - rest).length();
        assert!(moved > 0.001, "only {:.2} mm without settling", moved * 1e3);
    }

    #[test]
    fn variations_parse_as_the_help_says() {
        assert_eq!("default".parse::<Variation>(), Ok(Variation::default()));
        assert_eq!(
            "yaw=2,friction=0.3".parse::<Variation>(),
            Ok(Variation {
                yaw_deg: 2.0,
                friction: 0.3,
                ..Variation::default()
            })
        );
        for bad in ["yaw", "yaw=-1", "pitch=2", "friction=1.5", "shift=x"] {
            assert!(bad.parse::<Variation>().is_err(), "{bad}");
        }
    }

    #[test]
    fn each_trial_starts_varied_and_the_draws_repeat_with_the_seed() {
        use std::sync::atomic::AtomicU64;
        let sim = SimRobot::new(nonaped_schemas::params::RobotParams::default()).expect("robot");
        let started = |seed: u64| {
            let trials = Arc::new(AtomicU64::new(0));
            let robot = Arc::new(Mutex::new(EmulatedRobot::new(&sim, 0.006, [3.05, 1.22])));
            let count = Arc::clone(&trials);
            robot.lock().expect("world").vary(
                Variation::default(),
                seed,
                0.8,
                Arc::new(move || count.load(Ordering::SeqCst)),
            );
            let mut io = SimIo::new(Arc::clone(&robot));
            let rest = robot.lock().expect("world").marker_m().expect("whole");
            io.apply(0).expect("applied");
            let same_trial = robot.lock().expect("world").marker_m().expect("whole");
            trials.store(1, Ordering::SeqCst);
            io.apply(0).expect("applied");
            let first = robot.lock().expect("world").marker_m().expect("whole");
            io.apply(0).expect("applied");
            let again = robot.lock().expect("world").marker_m().expect("whole");
            (rest, same_trial, first, again)
        };
        let (rest, same_trial, first, again) = started(3);
        assert_eq!(rest, same_trial, "no trial started: not moved");
        assert_ne!(rest, first, "a new trial: turned and moved");
        assert_eq!(first, again, "once per trial");
        // The marker is 0.34 m from the centre: 5 degrees and 1 cm move it
        // by at most 3 cm + 1.5 cm, and it stays on the ground.
        let moved = (first - rest).truncate().length();
        assert!(moved <= 0.045, "{moved}");
        assert!((first.z - rest.z).abs() < 1e-6);
        assert_eq!(started(3).2, first, "the same seed draws the same");
        assert_ne!(started(4).2, first, "another seed another");
    }

    #[test]
    fn faults_parse_as_the_help_says() {
        assert_eq!(
            "drop-link@trial=3,step=100".parse::<Fault>(),
            Ok(Fault::Link(LinkFault::DropLink {
                trial: 3,
                step: 100
            }))
        );
        assert_eq!(
            "stall@trial=2,step=5,ms=40".parse::<Fault>(),
            Ok(Fault::Loop(LoopFault::Stall {
                trial: 2,
                step: 5,
                ns: 40_000_000
            }))
        );
        assert_eq!(
            "panic@trial=2,step=50".parse::<Fault>(),
            Ok(Fault::Loop(LoopFault::Panic { trial: 2, step: 50 }))
        );
        assert_eq!(
            "hide-marker@trial=1".parse::<Fault>(),
            Ok(Fault::HideMarker { trial: 1 })
        );
        for bad in [
            "drop-link",
            "drop-link@step=3",
            "stall@trial=1,step=2",
            "panic@trial=1",
            "nap@trial=1",
            "delay@trial=0,step=1,ms=2",
        ] {
            assert!(bad.parse::<Fault>().is_err(), "{bad}");
        }
    }

    #[test]
    fn the_emulated_robot_rests_on_its_six_lower_feet() {
        let robot =
            SimRobot::new(nonaped_schemas::params::RobotParams::default()).expect("defaults");
        let mut io = SimIo::new(Arc::new(Mutex::new(EmulatedRobot::new(
            &robot,
            0.006,
            CameraConfig::default().cage_m,
        ))));
        io.apply(crate::daemon::io::RETRACT_ALL).expect("apply");
        let mut contacts = 0;
        for _ in 0..40 {
            contacts = io.contacts().expect("contacts");
        }
        assert_eq!(contacts, LOWER_FEET);
    }
}

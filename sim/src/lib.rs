//! The simulator: a world loaded from a scenario file and the robot's hardware in it, so that the
//! whole system runs on one machine without Gazebo or the real robot. It implements
//! `../shared/scenario-format.md` to the letter.
//!
//! [`Simulator`] owns the [`world::World`] and advances everything with an explicit clock
//! ([`Simulator::step`]). The robot agent receives only [`SimHardware`] (as `&mut dyn
//! hardware::DepthCamera`, `&mut dyn hardware::ProbeArm`, `&mut dyn hardware::LeggedBase`): it
//! holds buffered sensor outputs and commands, never a reference to the world, so perception
//! cannot take a shortcut to the truth. Frames and probe readings are produced inside `step`,
//! which has the world. [`GroundTruth`] (outcome, true pose, oracle traversability) is for
//! evaluation only and is never handed to the agent.
//!
//! Invariant: the same scenario and seed give the same frames, probe readings and outcomes bit
//! for bit (every random draw comes from [`rng`] streams derived from the seed).
//!
//! ```
//! use hardware::{DepthCamera, LeggedBase, ProbeArm, VelocityCommand};
//! use sim::{scenario::Scenario, Simulator};
//!
//! let text = "name = \"demo\"\nsize_m = [10.0, 10.0]\n[robot]\nstart_m = [1.0, 5.0]\ngoal_m = [3.0, 5.0]\n\
//!             [sensors.camera]\nwidth = 64\nheight = 36\n";
//! let scenario = Scenario::from_toml_str(text, "demo.toml".as_ref(), ".".as_ref()).unwrap();
//! let mut sim = Simulator::new(scenario, None);
//! // The agent's side: only the hardware traits.
//! fn agent_step(camera: &mut dyn DepthCamera, _arm: &mut dyn ProbeArm, base: &mut dyn LeggedBase) {
//!     if let Some(frame) = camera.poll_frame() {
//!         assert_eq!(frame.depth_m.len(), 64 * 36);
//!     }
//!     base.command_velocity(VelocityCommand { forward_mps: 0.4, yaw_rate_radps: 0.0 });
//! }
//! while sim.outcome().is_none() {
//!     let (camera, arm, base) = sim.hardware().parts();
//!     agent_step(camera, arm, base);
//!     sim.step(0.1);
//! }
//! assert_eq!(sim.outcome().unwrap().kind, sim::outcome::OutcomeKind::ReachedGoal);
//! ```
//!
//! Modules:
//! - [`scenario`]: the file format, defaults, validation and its errors.
//! - [`world`]: terrain queries (surface, visible height, support, water depth) and the camera's raster.
//! - [`camera`]: ray-marched RGB-D frames with the contract's noise model.
//! - [`probe`]: the probe's contact physics and force profile.
//! - [`base`]: the kinematic legged base and its odometry.
//! - [`outcome`]: the contract's outcome checks.
//! - [`render`]: top-view and camera PNGs for people.
//! - [`rng`]: seeded, version-independent randomness.

pub mod base;
pub mod camera;
pub mod files;
pub mod outcome;
pub mod probe;
pub mod render;
pub mod rng;
pub mod scenario;
pub mod world;

use hardware::{
    ArmError, ArmGeometry, ArmJoints, BaseLimits, CameraIntrinsics, CameraMount, DepthCamera,
    LeggedBase, Nanos, Odometry, ProbeArm, ProbeReading, ProbeStatus, RgbdFrame, VelocityCommand,
};

use crate::base::{BaseModel, BaseState};
use crate::camera::CameraModel;
use crate::outcome::{Outcome, OutcomeKind};
use crate::rng::{Rng, stream};
use crate::scenario::{Scenario, Surface};
use crate::world::World;

/// Internal tick: the probe's sample period, and short enough that a walking foot (0.4 m/s)
/// moves 4 mm between outcome checks. The clock counts whole ticks ([`Simulator::ticks`]), so
/// simulated time is exact and never a sum of floating-point steps.
pub const TICK_S: f64 = 0.01;
/// [`TICK_S`] in nanoseconds.
pub const TICK: Nanos = Nanos::from_millis(10);
/// Ticks per simulated second.
pub const TICKS_PER_S: u64 = 100;

/// Options that change what is simulated, not the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimOptions {
    /// Render camera frames. Turn off in tests that only need the base and the probe: a full
    /// frame takes ~8 ms optimised and ~70 ms unoptimised (the workspace optimises `sim` in the
    /// test profile too, see the root `Cargo.toml`).
    pub render_camera: bool,
    /// Reaching the scenario's goal does not end the run (a soak: the operator sends the robot
    /// back and forth until the time limit); falls and collisions still do.
    pub ignore_goal: bool,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            render_camera: true,
            ignore_goal: false,
        }
    }
}

/// The probe as the hardware sees it.
#[derive(Debug, Clone, PartialEq)]
enum ProbeSlot {
    Idle,
    Requested(ArmJoints),
    /// Samples are computed when the probe starts (the robot stands still throughout) and
    /// released when it ends.
    Running {
        start_tick: u64,
        joints: ArmJoints,
        samples: Vec<f32>,
        /// How far the tip travelled along its line before it stopped (None: it met nothing).
        tip_travel_m: Option<f64>,
    },
    Done(ProbeReading),
}

/// The simulated RGB-D camera as the agent sees it: the newest frame, nothing else.
pub struct SimCamera {
    intrinsics: CameraIntrinsics,
    mount: CameraMount,
    frame: Option<RgbdFrame>,
}

impl DepthCamera for SimCamera {
    fn intrinsics(&self) -> CameraIntrinsics {
        self.intrinsics
    }

    fn mount(&self) -> CameraMount {
        self.mount
    }

    fn poll_frame(&mut self) -> Option<RgbdFrame> {
        self.frame.take()
    }
}

/// The simulated probing arm as the agent sees it.
pub struct SimArm {
    geometry: ArmGeometry,
    probe: ProbeSlot,
    /// Whether the base stood still at the last tick (from its odometry).
    base_still: bool,
    now_tick: u64,
}

impl SimArm {
    fn busy(&self) -> bool {
        matches!(
            self.probe,
            ProbeSlot::Requested(_) | ProbeSlot::Running { .. }
        )
    }
}

impl ProbeArm for SimArm {
    fn geometry(&self) -> ArmGeometry {
        self.geometry
    }

    /// Refused while the base moved at the last tick: command zero velocity and step once first.
    fn start_probe(&mut self, joints: ArmJoints) -> Result<(), ArmError> {
        self.geometry.check_joints(joints)?;
        if self.busy() {
            return Err(ArmError::Busy);
        }
        if !self.base_still {
            return Err(ArmError::BaseMoving);
        }
        self.probe = ProbeSlot::Requested(joints);
        Ok(())
    }

    fn poll(&mut self) -> ProbeStatus {
        match &self.probe {
            ProbeSlot::Idle => ProbeStatus::Idle,
            ProbeSlot::Requested(_) => ProbeStatus::Probing { elapsed_s: 0.0 },
            ProbeSlot::Running { start_tick, .. } => ProbeStatus::Probing {
                elapsed_s: (self.now_tick - start_tick) as f64 * TICK_S,
            },
            ProbeSlot::Done(_) => match std::mem::replace(&mut self.probe, ProbeSlot::Idle) {
                ProbeSlot::Done(reading) => ProbeStatus::Done(reading),
                _ => ProbeStatus::Idle,
            },
        }
    }
}

/// The simulated legged base as the agent sees it: its odometry, feet and last command.
pub struct SimBase {
    limits: BaseLimits,
    command: VelocityCommand,
    odometry: Odometry,
    /// The odometry of the last ticks, oldest first (see [`LeggedBase::odometry_at`]).
    history: std::collections::VecDeque<Odometry>,
    feet: [[f64; 3]; 4],
    /// A probe runs: the base stands still and discards commands.
    probing: bool,
}

impl LeggedBase for SimBase {
    fn limits(&self) -> BaseLimits {
        self.limits
    }

    fn command_velocity(&mut self, cmd: VelocityCommand) {
        // The robot stands still while it probes (contract): commands meanwhile are discarded.
        self.command = if self.probing {
            VelocityCommand::STOP
        } else {
            cmd.clamped(&self.limits)
        };
    }

    fn odometry(&self) -> Odometry {
        self.odometry
    }

    fn odometry_at(&self, stamp_s: f64) -> Option<Odometry> {
        self.history
            .iter()
            .rev()
            .find(|o| (o.stamp_s - stamp_s).abs() <= TICK_S / 2.0)
            .copied()
    }

    fn feet_in_world(&self) -> [[f64; 3]; 4] {
        self.feet
    }
}

impl SimBase {
    /// How many ticks of odometry the base keeps (one second).
    const HISTORY: usize = 100;

    fn set_odometry(&mut self, odometry: Odometry) {
        self.odometry = odometry;
        if self.history.len() == Self::HISTORY {
            self.history.pop_front();
        }
        self.history.push_back(odometry);
    }
}

/// The robot's hardware as the agent sees it: sensor outputs and the last commands, nothing
/// else. Use the parts (`camera`, `arm`, `base`) as separate trait objects, or the whole, which
/// implements the three traits too.
pub struct SimHardware {
    pub camera: SimCamera,
    pub arm: SimArm,
    pub base: SimBase,
    now_tick: u64,
}

impl SimHardware {
    /// The robot's clock.
    pub fn now(&self) -> Nanos {
        Nanos(self.now_tick * TICK.0)
    }

    /// The robot's clock in seconds (for messages; compare [`SimHardware::now`]).
    pub fn now_s(&self) -> f64 {
        self.now().as_secs_f64()
    }

    /// The three devices at once, for an agent that holds them separately.
    pub fn parts(&mut self) -> (&mut dyn DepthCamera, &mut dyn ProbeArm, &mut dyn LeggedBase) {
        (&mut self.camera, &mut self.arm, &mut self.base)
    }
}

impl DepthCamera for SimHardware {
    fn intrinsics(&self) -> CameraIntrinsics {
        self.camera.intrinsics()
    }

    fn mount(&self) -> CameraMount {
        self.camera.mount()
    }

    fn poll_frame(&mut self) -> Option<RgbdFrame> {
        self.camera.poll_frame()
    }
}

impl ProbeArm for SimHardware {
    fn geometry(&self) -> ArmGeometry {
        self.arm.geometry()
    }

    fn start_probe(&mut self, joints: ArmJoints) -> Result<(), ArmError> {
        // With the whole hardware at hand, a pending non-zero command also counts as moving.
        if self.base.command != VelocityCommand::STOP && !self.arm.busy() {
            self.arm.geometry.check_joints(joints)?;
            return Err(ArmError::BaseMoving);
        }
        self.arm.start_probe(joints)
    }

    fn poll(&mut self) -> ProbeStatus {
        self.arm.poll()
    }
}

impl LeggedBase for SimHardware {
    fn limits(&self) -> BaseLimits {
        self.base.limits()
    }

    fn command_velocity(&mut self, cmd: VelocityCommand) {
        let probing = self.arm.busy();
        self.base.probing |= probing;
        self.base.command_velocity(cmd);
    }

    fn odometry_at(&self, stamp_s: f64) -> Option<Odometry> {
        self.base.odometry_at(stamp_s)
    }

    fn odometry(&self) -> Odometry {
        self.base.odometry()
    }

    fn feet_in_world(&self) -> [[f64; 3]; 4] {
        self.base.feet_in_world()
    }
}

/// The simulated robot's body and limits, as the scenario's `[robot]` states them: what its
/// hardware reports to the agent, and what a base station running the scenario plans for. The
/// support a foot needs is expressed as what the probe reads there (stiffness times its push).
pub fn body_limits(scenario: &Scenario) -> BaseLimits {
    let robot = &scenario.robot;
    BaseLimits {
        max_forward_mps: robot.max_speed_mps,
        max_backward_mps: robot.max_speed_mps / 2.0,
        body_length_m: robot.body_length_m,
        body_width_m: robot.body_width_m,
        max_wade_depth_m: robot.max_wade_depth_m,
        max_slope_deg: robot.max_slope_rad.to_degrees(),
        min_support_force_n: robot.min_support_stiffness_n_per_m * scenario.sensors.probe.push_m,
        ..BaseLimits::default()
    }
}

/// One simulated run.
pub struct Simulator {
    scenario: Scenario,
    seed: u64,
    options: SimOptions,
    world: World,
    camera: CameraModel,
    base: BaseModel,
    hw: SimHardware,
    /// Simulated time in whole ticks of [`TICK_S`].
    tick: u64,
    /// Index of the next camera frame; frame `k` is captured at `k / rate_hz`.
    next_frame: u64,
    probes_started: u64,
    probe_contacts: Vec<ProbeContact>,
    no_path_reported: bool,
    outcome: Option<Outcome>,
}

impl Simulator {
    /// A run of a validated scenario; `seed_override` replaces the file's seed.
    pub fn new(scenario: Scenario, seed_override: Option<u64>) -> Simulator {
        Simulator::with_options(scenario, seed_override, SimOptions::default())
    }

    pub fn with_options(
        scenario: Scenario,
        seed_override: Option<u64>,
        options: SimOptions,
    ) -> Simulator {
        let seed = seed_override.unwrap_or(scenario.seed);
        let world = World::new(&scenario, seed);
        let robot = &scenario.robot;
        let limits = body_limits(&scenario);
        let camera = CameraModel::new(&scenario.sensors.camera, limits.body_height_m);
        let base = BaseModel::new(
            &world,
            limits,
            robot.start_m,
            robot.start_heading_rad,
            scenario.sensors.odometry.clone(),
            Rng::derive(seed, stream::ODOMETRY, 0),
        );
        let hw = SimHardware {
            camera: SimCamera {
                intrinsics: camera.intrinsics,
                mount: camera.mount,
                frame: None,
            },
            arm: SimArm {
                geometry: ArmGeometry::default(),
                probe: ProbeSlot::Idle,
                base_still: true,
                now_tick: 0,
            },
            base: SimBase {
                limits,
                command: VelocityCommand::STOP,
                odometry: base.odometry(),
                history: std::collections::VecDeque::from([base.odometry()]),
                feet: base.feet_in_odometry(),
                probing: false,
            },
            now_tick: 0,
        };
        let mut sim = Simulator {
            scenario,
            seed,
            options,
            world,
            camera,
            base,
            hw,
            tick: 0,
            next_frame: 0,
            probes_started: 0,
            probe_contacts: Vec::new(),
            no_path_reported: false,
            outcome: None,
        };
        sim.capture_frames();
        sim
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Simulated time in seconds (for messages and reports; compare [`Simulator::time`]).
    pub fn time_s(&self) -> f64 {
        self.time().as_secs_f64()
    }

    /// Simulated time.
    pub fn time(&self) -> Nanos {
        Nanos(self.tick * TICK.0)
    }

    /// Simulated time in whole ticks of [`TICK_S`].
    pub fn ticks(&self) -> u64 {
        self.tick
    }

    /// The hardware, for the agent.
    pub fn hardware(&mut self) -> &mut SimHardware {
        &mut self.hw
    }

    /// The truth, for evaluation only.
    pub fn ground_truth(&self) -> GroundTruth<'_> {
        GroundTruth { sim: self }
    }

    /// How the run ended, once it has.
    pub fn outcome(&self) -> Option<&Outcome> {
        self.outcome.as_ref()
    }

    /// The base station found no safe path: the run ends as `no_path` once the robot stands still.
    pub fn report_no_path(&mut self) {
        self.no_path_reported = true;
    }

    /// Advances the simulation by `dt_s` rounded to whole ticks of [`TICK_S`] and returns the
    /// outcome if the run has ended. After the end, nothing moves any more.
    pub fn step(&mut self, dt_s: f64) -> Option<&Outcome> {
        let ticks = if dt_s.is_finite() && dt_s > 0.0 {
            (dt_s / TICK_S).round() as u64
        } else {
            0
        };
        self.step_ticks(ticks)
    }

    /// Advances the simulation by `dt`, rounded down to whole ticks.
    pub fn step_for(&mut self, dt: Nanos) -> Option<&Outcome> {
        self.step_ticks(dt.0 / TICK.0)
    }

    /// Advances the simulation by `ticks` ticks of [`TICK_S`].
    pub fn step_ticks(&mut self, ticks: u64) -> Option<&Outcome> {
        for _ in 0..ticks {
            if self.outcome.is_some() {
                break;
            }
            self.tick();
        }
        self.outcome.as_ref()
    }

    fn tick(&mut self) {
        let dt_s = TICK_S;
        if let ProbeSlot::Requested(joints) = self.hw.arm.probe {
            self.start_probe(joints);
        }
        // A probe holds the base still: a command given since it was requested is dropped.
        let probing = matches!(self.hw.arm.probe, ProbeSlot::Running { .. });
        if probing {
            self.hw.base.command = VelocityCommand::STOP;
        }
        let cmd = self.hw.base.command;
        self.tick += 1;
        let now_s = self.time_s();
        self.base.step(&self.world, cmd, dt_s, now_s);
        self.hw.now_tick = self.tick;
        self.hw.arm.now_tick = self.tick;
        self.hw.base.set_odometry(self.base.odometry());
        self.hw.base.feet = self.base.feet_in_odometry();
        self.hw.arm.base_still = self.hw.base.odometry.is_still();

        if let ProbeSlot::Running {
            start_tick,
            joints,
            samples,
            tip_travel_m,
        } = &self.hw.arm.probe
            && self.tick - start_tick >= self.probe_ticks()
        {
            let reading = ProbeReading {
                stamp_s: Nanos(start_tick * TICK.0).as_secs_f64(),
                sample_rate_hz: self.scenario.sensors.probe.sample_rate_hz,
                force_samples_n: samples.clone(),
                joints: *joints,
                tip_travel_m: *tip_travel_m,
            };
            self.hw.arm.probe = ProbeSlot::Done(reading);
        }
        self.hw.base.probing = self.hw.arm.busy();
        self.capture_frames();
        self.check_outcome();
    }

    /// How many ticks one probe takes (at least one).
    fn probe_ticks(&self) -> u64 {
        ((self.scenario.sensors.probe.duration_s / TICK_S).round() as u64).max(1)
    }

    fn start_probe(&mut self, joints: ArmJoints) {
        let world_from_body = self.base.state.world_from_body();
        let arm = self.hw.arm.geometry;
        let origin = world_from_body.transform_point(arm.shoulder_in_body_m);
        let dir = world_from_body.transform_vector(arm.tip_direction_in_body(joints));
        let spec = &self.scenario.sensors.probe;
        let contact = probe::find_contact(&self.world, spec, origin, dir, arm.max_tip_travel_m);
        let mut rng = Rng::derive(self.seed, stream::PROBE, self.probes_started);
        self.probes_started += 1;
        self.probe_contacts.push(ProbeContact {
            start_s: self.time_s(),
            contact,
            expected_force_n: probe::hold_force_n(&contact, spec),
        });
        let samples = probe::force_profile(&contact, spec, &mut rng);
        // What the arm's encoders report: where along its line the tip stopped.
        let tip_travel_m = match contact {
            probe::Contact::Support { point_m, .. } | probe::Contact::Stopped { point_m, .. } => {
                Some(
                    ((point_m[0] - origin[0]).powi(2)
                        + (point_m[1] - origin[1]).powi(2)
                        + (point_m[2] - origin[2]).powi(2))
                    .sqrt(),
                )
            }
            probe::Contact::Nothing => None,
        };
        self.hw.arm.probe = ProbeSlot::Running {
            start_tick: self.tick,
            joints,
            samples,
            tip_travel_m,
        };
    }

    /// Renders the newest due frame (frames that fell due within one long step are dropped, as a
    /// stream that was not read in time would; `seq` shows the gap).
    fn capture_frames(&mut self) {
        // Frame k is due at k / rate: the newest due is floor(ticks * TICK_S * rate), computed
        // from the whole tick count (exact for integer rates, and never a sum of steps).
        let rate = self.scenario.sensors.camera.rate_hz;
        let due = ((self.tick as f64 * rate) / TICKS_PER_S as f64).floor() as u64;
        if due < self.next_frame {
            return;
        }
        self.next_frame = due + 1;
        if !self.options.render_camera {
            return;
        }
        let world_from_camera = self
            .base
            .state
            .world_from_body()
            .compose(&self.camera.mount.body_from_camera);
        let frame = self.camera.render(
            &self.world,
            &world_from_camera,
            self.seed,
            due,
            self.time_s(),
        );
        self.hw.camera.frame = Some(frame);
    }

    fn check_outcome(&mut self) {
        let found = outcome::check_terrain(&self.world, &self.scenario.robot, &self.base.state)
            .filter(|(kind, _)| !(self.options.ignore_goal && *kind == OutcomeKind::ReachedGoal))
            .or_else(|| {
                let still =
                    self.base.state.forward_mps == 0.0 && self.base.state.yaw_rate_radps == 0.0;
                (self.no_path_reported && still).then(|| {
                    (
                        OutcomeKind::NoPath,
                        "the base station found no safe path".to_string(),
                    )
                })
            })
            .or_else(|| {
                (self.time() >= Nanos::from_secs_f64(self.scenario.time_limit_s)).then(|| {
                    (
                        OutcomeKind::Timeout,
                        format!("{} s of simulated time passed", self.scenario.time_limit_s),
                    )
                })
            });
        if let Some((kind, reason)) = found {
            self.outcome = Some(Outcome {
                kind,
                time_s: self.time_s(),
                reason,
            });
        }
    }

    /// Renders a frame as the robot would see it standing at `(x, y)` with the given heading
    /// (its feet settled on the terrain there), without moving it; for pictures, not for the agent.
    pub fn render_frame_at(&self, x_m: f64, y_m: f64, heading_rad: f64) -> RgbdFrame {
        let mut base = self.base.clone();
        base.state.x_m = x_m;
        base.state.y_m = y_m;
        base.state.heading_rad = heading_rad;
        base.settle(&self.world);
        self.render_from(&base.state)
    }

    /// Renders a frame from the current pose now, outside the 6 Hz schedule (for pictures and
    /// benchmarks); it does not reach the agent.
    pub fn render_frame_now(&self) -> RgbdFrame {
        self.render_from(&self.base.state)
    }

    /// An out-of-schedule frame from the body pose `state` (frame number `u64::MAX`, so its
    /// noise never repeats a frame the agent received).
    fn render_from(&self, state: &BaseState) -> RgbdFrame {
        let world_from_camera = state
            .world_from_body()
            .compose(&self.camera.mount.body_from_camera);
        self.camera.render(
            &self.world,
            &world_from_camera,
            self.seed,
            u64::MAX,
            self.time_s(),
        )
    }
}

/// Where a probe really touched, for evaluation (the agent only gets the force profile).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProbeContact {
    pub start_s: f64,
    pub contact: probe::Contact,
    /// The hold phase's mean force without noise.
    pub expected_force_n: f64,
}

/// The truth about a run, for evaluation only: never give it to the agent.
pub struct GroundTruth<'a> {
    sim: &'a Simulator,
}

impl<'a> GroundTruth<'a> {
    pub fn outcome(&self) -> Option<&'a Outcome> {
        self.sim.outcome.as_ref()
    }

    pub fn base(&self) -> &'a BaseState {
        &self.sim.base.state
    }

    pub fn world(&self) -> &'a World {
        &self.sim.world
    }

    /// Every probe of the run, in order.
    pub fn probe_contacts(&self) -> &'a [ProbeContact] {
        &self.sim.probe_contacts
    }

    pub fn distance_walked_m(&self) -> f64 {
        self.sim.base.state.distance_m
    }

    /// Whether a foot is safe at a point: not on an obstacle, not in water deeper than the robot
    /// wades, not on support softer than it needs.
    pub fn foot_is_safe(&self, x: f64, y: f64) -> bool {
        let c = self.sim.world.column_at(x, y);
        let robot = &self.sim.scenario.robot;
        self.sim.world.contains(x, y)
            && c.surface != Surface::Obstacle
            && c.water_depth_m <= robot.max_wade_depth_m
            && c.stiffness_n_per_m >= robot.min_support_stiffness_n_per_m
    }

    /// Whether a foot is safe at a point and a probe could show it: safe, and where the ground
    /// is questionable (plants, water), its support lies within the probe's reach below the
    /// visible surface (`max_below_surface_m`). Plants on firm soil under a canopy deeper than
    /// that read like a hole: a robot that probes before it steps cannot take them.
    pub fn foot_is_verifiably_safe(&self, x: f64, y: f64) -> bool {
        if !self.foot_is_safe(x, y) {
            return false;
        }
        let c = self.sim.world.column_at(x, y);
        match c.surface {
            Surface::Plants | Surface::Water => {
                c.visible_m - c.support_m
                    <= self.sim.scenario.sensors.probe.max_below_surface_m + 1e-6
            }
            _ => true,
        }
    }

    /// [`GroundTruth::oracle_traversability`] with [`GroundTruth::foot_is_verifiably_safe`]
    /// for the feet: where a robot that probes questionable ground before stepping on it can
    /// go. A scenario's fair expectation for such a robot is `reached_goal` when this grid has a
    /// path, `no_path` otherwise.
    pub fn verifiable_oracle_traversability(&self, resolution_m: f64) -> (usize, usize, Vec<f32>) {
        self.oracle_grid(resolution_m, &|x, y| self.foot_is_verifiably_safe(x, y))
    }

    /// A grid over the world, `(width, height, values)` row-major with row 0 at `y = 0`, cell
    /// `(col, row)` centred at `((col + 0.5) * res, (row + 0.5) * res)`: 1 where the robot can
    /// safely stand, 0 where it would fall or collide. A cell is safe when every cell within half
    /// the body's width is safe for a foot and the ground's slope under the body (the outcome
    /// check's plane fit, facing x and facing y) is within `max_slope_deg`. The half-width disk is lenient on
    /// purpose: it is the narrowest passage the robot can take walking straight through, which is
    /// what a shortest-path comparison needs.
    pub fn oracle_traversability(&self, resolution_m: f64) -> (usize, usize, Vec<f32>) {
        self.oracle_grid(resolution_m, &|x, y| self.foot_is_safe(x, y))
    }

    fn oracle_grid(
        &self,
        resolution_m: f64,
        foot_is_safe: &dyn Fn(f64, f64) -> bool,
    ) -> (usize, usize, Vec<f32>) {
        let res = if resolution_m.is_finite() && resolution_m > 0.0 {
            resolution_m
        } else {
            0.1
        };
        let [sx, sy] = self.sim.world.size_m();
        let (w, h) = ((sx / res).ceil() as usize, (sy / res).ceil() as usize);
        let robot = &self.sim.scenario.robot;
        let world = &self.sim.world;
        let mut foot_ok = vec![false; w * h];
        for row in 0..h {
            for col in 0..w {
                let (x, y) = ((col as f64 + 0.5) * res, (row as f64 + 0.5) * res);
                // The outcome check's slope, facing along x and along y.
                let slope = outcome::ground_slope_rad(world, robot, x, y, 0.0).max(
                    outcome::ground_slope_rad(world, robot, x, y, std::f64::consts::FRAC_PI_2),
                );
                let slope_ok = slope <= robot.max_slope_rad;
                foot_ok[row * w + col] = slope_ok && foot_is_safe(x, y);
            }
        }
        let radius_m = robot.body_width_m / 2.0;
        let r_cells = (radius_m / res).ceil() as i64;
        let mut out = vec![0f32; w * h];
        for row in 0..h as i64 {
            for col in 0..w as i64 {
                let (x, y) = ((col as f64 + 0.5) * res, (row as f64 + 0.5) * res);
                // The disk must lie in the world, and its rim is checked exactly (the cells may
                // be coarser than the disk).
                let mut ok =
                    x >= radius_m && y >= radius_m && x <= sx - radius_m && y <= sy - radius_m;
                ok = ok
                    && (0..8).all(|k| {
                        let a = f64::from(k) * std::f64::consts::FRAC_PI_4;
                        foot_is_safe(x + radius_m * a.cos(), y + radius_m * a.sin())
                    });
                'disk: for dr in -r_cells..=r_cells {
                    if !ok {
                        break;
                    }
                    for dc in -r_cells..=r_cells {
                        if (dr * dr + dc * dc) as f64 * res * res > radius_m * radius_m + 1e-12 {
                            continue;
                        }
                        let (rr, cc) = (row + dr, col + dc);
                        if rr < 0
                            || cc < 0
                            || rr >= h as i64
                            || cc >= w as i64
                            || !foot_ok[rr as usize * w + cc as usize]
                        {
                            ok = false;
                            break 'disk;
                        }
                    }
                }
                out[row as usize * w + col as usize] = if ok { 1.0 } else { 0.0 };
            }
        }
        (w, h, out)
    }
}

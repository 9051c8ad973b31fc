//! uav-landing: land a small quadrotor on a pad, in the mould of AirSim's
//! generic quad flown by its SimpleFlight firmware.
//!
//! The craft is a rigid body (mass, diagonal inertia, four rotors whose thrust
//! and reaction torque are proportional to speed squared, i.e. linear in the
//! motor signal, behind a first-order motor lag; quadratic body drag on six
//! faces; gravity), integrated every 3 ms as AirSim's physics loop runs. The
//! constants are AirSim's (`QuadParams::generic`); docs/ENVIRONMENTS.md lists
//! where each comes from and where this model departs from AirSim's.
//!
//! A cascaded controller in the spirit of SimpleFlight runs every physics
//! step: the agent's two actions are roll-rate and pitch-rate goals in
//! [-1, 1] times the rate limit (2.5 rad/s); a P rate loop turns rate errors
//! into torque commands; the tilt is held inside SimpleFlight's angle limit
//! (π/5.5) by narrowing the rate goals near it; yaw is held at 0; and a
//! descent controller (a PI loop on vertical speed, SimpleFlight's velocity
//! gains) brings the craft down, slowing near the ground. So the agent steers
//! only where it touches down. A quad-X mixer turns throttle and torques into
//! the four motor signals.
//!
//! Frames: world x forward, y left, z up (height above the ground); body
//! x forward, y left, z up. Roll is about x (positive: right side down, the
//! craft drifts to -y), pitch about y (positive: nose down, drifts to +x).
//!
//! Observation (15): position x, y, z; velocity; roll, pitch, yaw; body
//! rates; the pad's position relative to the craft (x, y); the pad's radius.
//! Episodes start at rest-ish (small random velocity) at a random point above
//! the start region and end on touchdown (z reaches 0: a success inside the
//! pad radius below the speed and tilt limits, else a crash), on leaving the
//! bounding box, or at the time limit. Reward per step: minus the horizontal
//! distance to the pad centre times the step's length in seconds; +10 on a
//! successful touchdown, -10 on a crash or leaving the box. Episode metrics:
//! `success` (0 or 1) and `touchdown_error` (horizontal distance from the
//! pad centre when the episode ended, in metres).

use std::time::Duration;

use nalgebra::{UnitQuaternion, Vector3};

use crate::env::{Env, EnvError, StepOutcome};
use crate::envs::uav_camera::{CameraSpec, Ground, Scene};
use crate::np_random::NpRandom;
use crate::space::Space;

/// The id this environment is registered under (job files' `[env] id`).
pub const ID: &str = "uav-landing";
/// Observation length; the components are [`OBSERVATION_NAMES`].
pub const OBS_DIM: usize = 15;
/// The observation's components, in order (also the CSV log columns).
pub const OBSERVATION_NAMES: [&str; OBS_DIM] =
    ["x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate", "pad_dx", "pad_dy", "pad_radius"];
/// With `camera`, the observation is a dict: the camera's frame, and this
/// part of the state (no position and no pad: those only the pixels show).
pub const CAMERA_STATE_NAMES: [&str; 10] = ["z", "vx", "vy", "vz", "roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate"];
/// The indices of [`CAMERA_STATE_NAMES`] in the full observation.
const CAMERA_STATE: [usize; 10] = [2, 3, 4, 5, 6, 7, 8, 9, 10, 11];
/// The actions: roll- and pitch-rate commands in [-1, 1].
pub const ACTION_NAMES: [&str; 2] = ["roll_rate_command", "pitch_rate_command"];
/// The physics (and firmware) step, as AirSim's physics loop.
pub const PHYSICS_DT: f64 = 0.003;
/// Physics steps per agent action: 33 x 3 ms = 99 ms, about 10 Hz.
pub const PHYSICS_STEPS_PER_ACTION: u32 = 33;
/// The rate loop's limit (SimpleFlight's), rad/s: a command of 1 asks for it.
pub const MAX_RATE: f64 = 2.5;
/// Standard gravity, m/s² (AirSim's): the generic quad's `gravity`, and what the pilot leans against.
pub const GRAVITY: f64 = 9.80665;
/// The range of a real-time clock's speed: from a hundred times slower
/// than real time (a step of 10 s) to a thousand
/// times faster.
pub const MIN_CLOCK_SPEED: f64 = 0.01;
/// The fastest `clock_speed` accepted: a thousand times real time (a step every 99 µs).
pub const MAX_CLOCK_SPEED: f64 = 1000.0;

/// Simulated seconds per action: 33 physics steps of 3 ms, 0.099 s.
pub const ACTION_SECONDS: f64 = PHYSICS_DT * PHYSICS_STEPS_PER_ACTION as f64;
/// 300 actions, 29.7 s: longer than any descent from the start region.
pub const MAX_EPISODE_STEPS: u32 = 300;

/// The airframe and its rotors: AirSim's generic quad (MultiRotorParams
/// `setupFrameGenericQuad`, RotorParams defaults).
#[derive(Clone, Debug, PartialEq)]
pub struct QuadParams {
    /// Total mass, kg.
    pub mass: f64,
    /// Centre to rotor, m (F450 frame).
    pub arm_length: f64,
    /// Each motor assembly, kg; the rest of the mass is the central box.
    pub motor_mass: f64,
    /// How far the rotors sit below the centre of gravity, m.
    pub rotor_drop: f64,
    /// The central box (x, y, z), m.
    pub body_box: [f64; 3],
    /// Rotor thrust and power coefficients (GWS 9x5 propeller).
    pub thrust_coefficient: f64,
    /// C_P of the rotors: a rotor's reaction torque is C_P ρ n² D⁵ / 2π (see [`QuadParams::max_torque`]).
    pub power_coefficient: f64,
    /// Air density ρ, kg/m³ (1.225, sea level): it scales rotor thrust and torque and the body's drag.
    pub air_density: f64,
    /// Rotor speed at full signal, revolutions per minute.
    pub max_rpm: f64,
    /// Propeller diameter D, m (9 in): in the thrust and torque laws, and the discs' drag area.
    pub propeller_diameter: f64,
    /// Propeller thickness h, m: each propeller edge's sideways drag area is π D h.
    pub propeller_height: f64,
    /// Motor lag, s: the signal reaches the rotor through a first-order filter.
    pub motor_time_constant: f64,
    /// Scales the drag of every face; 0 turns drag off.
    pub linear_drag_coefficient: f64,
    /// Gravitational acceleration, m/s², along world -z.
    pub gravity: f64,
}

impl QuadParams {
    /// AirSim's generic quad: 1 kg on an F450 frame, GWS 9x5 propellers,
    /// hovering at a motor signal of 0.587.
    pub fn generic() -> Self {
        Self {
            mass: 1.0,
            arm_length: 0.2275,
            motor_mass: 0.055,
            rotor_drop: 0.025,
            body_box: [0.180, 0.11, 0.040],
            thrust_coefficient: 0.109919,
            power_coefficient: 0.040164,
            air_density: 1.225,
            max_rpm: 6396.667,
            propeller_diameter: 0.2286,
            propeller_height: 0.01,
            motor_time_constant: 0.005,
            linear_drag_coefficient: 1.3 / 4.0,
            gravity: GRAVITY,
        }
    }

    fn revolutions_per_second(&self) -> f64 {
        self.max_rpm / 60.0
    }

    /// One rotor's thrust at full signal: C_T ρ n² D⁴ with n in rev/s (4.18 N).
    pub fn max_thrust(&self) -> f64 {
        self.thrust_coefficient * self.air_density * self.revolutions_per_second().powi(2) * self.propeller_diameter.powi(4)
    }

    /// One rotor's reaction torque at full signal: C_P ρ n² D⁵ / 2π (0.0556 N m).
    pub fn max_torque(&self) -> f64 {
        self.power_coefficient * self.air_density * self.revolutions_per_second().powi(2) * self.propeller_diameter.powi(5)
            / (2.0 * std::f64::consts::PI)
    }

    /// The motor signal at which four rotors carry the weight (0.587).
    pub fn hover_signal(&self) -> f64 {
        self.mass * self.gravity / (4.0 * self.max_thrust())
    }

    /// Rotor positions in the body frame, in mixer order: front-right,
    /// rear-left, front-left, rear-right (AirSim's quad-X order).
    fn rotor_positions(&self) -> [Vector3<f64>; 4] {
        let (c, z) = (self.arm_length / 2f64.sqrt(), -self.rotor_drop);
        [Vector3::new(c, -c, z), Vector3::new(-c, c, z), Vector3::new(c, c, z), Vector3::new(-c, -c, z)]
    }

    /// The diagonal of the inertia tensor: the box's plus each motor as a
    /// point mass at its rotor (AirSim's computeInertiaMatrix).
    pub fn inertia(&self) -> Vector3<f64> {
        let box_mass = self.mass - 4.0 * self.motor_mass;
        let [bx, by, bz] = self.body_box;
        let mut inertia = Vector3::new(by * by + bz * bz, bx * bx + bz * bz, bx * bx + by * by) * (box_mass / 12.0);
        for p in self.rotor_positions() {
            inertia += Vector3::new(p.y * p.y + p.z * p.z, p.x * p.x + p.z * p.z, p.x * p.x + p.y * p.y) * self.motor_mass;
        }
        inertia
    }

    /// The six drag faces: (outward normal, position, drag factor). As in
    /// AirSim, the factor of a face is the box's cross-section plus the
    /// rotors' (four propeller discs, π D² as AirSim writes it, facing up and
    /// down; four propeller edges, π D h, facing sideways), times half the
    /// drag coefficient.
    fn drag_faces(&self) -> [(Vector3<f64>, Vector3<f64>, f64); 6] {
        let [bx, by, bz] = self.body_box;
        let disc = std::f64::consts::PI * self.propeller_diameter.powi(2);
        let edge = std::f64::consts::PI * self.propeller_diameter * self.propeller_height;
        let k = self.linear_drag_coefficient / 2.0;
        let (fx, fy, fz) = ((by * bz + 4.0 * edge) * k, (bx * bz + 4.0 * edge) * k, (bx * by + 4.0 * disc) * k);
        [
            (Vector3::x(), Vector3::new(bx, 0.0, 0.0), fx),
            (-Vector3::x(), Vector3::new(-bx, 0.0, 0.0), fx),
            (Vector3::y(), Vector3::new(0.0, by, 0.0), fy),
            (-Vector3::y(), Vector3::new(0.0, -by, 0.0), fy),
            (Vector3::z(), Vector3::new(0.0, 0.0, bz), fz),
            (-Vector3::z(), Vector3::new(0.0, 0.0, -bz), fz),
        ]
    }
}

/// Reaction torque direction of each rotor about body z, mixer order.
const ROTOR_SPIN: [f64; 4] = [-1.0, -1.0, 1.0, 1.0];
/// Faces slower than this through the air feel no drag (AirSim's threshold).
const DRAG_MIN_SPEED: f64 = 0.1;

/// The rigid body and its rotors.
#[derive(Clone, Debug)]
pub struct Quadrotor {
    /// The airframe. `new` derives the inertia, rotor layout, drag faces and
    /// full-signal thrust and torque from it: a change reaches those only through
    /// a new `Quadrotor`, as each `UavLanding` reset builds.
    pub params: QuadParams,
    /// World frame, m: z is the height above the ground (touchdown at 0).
    pub position: Vector3<f64>,
    /// World frame, m/s.
    pub velocity: Vector3<f64>,
    /// Body to world.
    pub attitude: UnitQuaternion<f64>,
    /// Body frame, rad/s.
    pub body_rates: Vector3<f64>,
    /// The rotors' signals after the motor lag, in [0, 1].
    pub rotor_signals: [f64; 4],
    inertia: Vector3<f64>,
    rotor_positions: [Vector3<f64>; 4],
    drag_faces: [(Vector3<f64>, Vector3<f64>, f64); 6],
    max_thrust: f64,
    max_torque: f64,
}

impl Quadrotor {
    /// The craft `params` describe, at rest and level at the origin with its rotors stopped.
    pub fn new(params: QuadParams) -> Self {
        Self {
            inertia: params.inertia(),
            rotor_positions: params.rotor_positions(),
            drag_faces: params.drag_faces(),
            max_thrust: params.max_thrust(),
            max_torque: params.max_torque(),
            position: Vector3::zeros(),
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            body_rates: Vector3::zeros(),
            rotor_signals: [0.0; 4],
            params,
        }
    }

    /// Body-frame force and torque of the rotors.
    fn rotor_wrench(&self) -> (Vector3<f64>, Vector3<f64>) {
        let mut force = Vector3::zeros();
        let mut torque = Vector3::zeros();
        for ((signal, position), spin) in self.rotor_signals.iter().zip(&self.rotor_positions).zip(ROTOR_SPIN) {
            let thrust = Vector3::new(0.0, 0.0, signal * self.max_thrust);
            force += thrust;
            torque += position.cross(&thrust);
            torque.z += spin * signal * self.max_torque;
        }
        (force, torque)
    }

    /// Body-frame drag force and torque: each face moving into the air at
    /// speed v along its normal is pushed back by factor ρ v².
    fn drag_wrench(&self, wind: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let air_velocity_body = self.attitude.inverse_transform_vector(&(self.velocity - wind));
        let mut force = Vector3::zeros();
        let mut torque = Vector3::zeros();
        for (normal, position, factor) in &self.drag_faces {
            let face_velocity = air_velocity_body + self.body_rates.cross(position);
            let speed = normal.dot(&face_velocity);
            if speed > DRAG_MIN_SPEED {
                let f = -normal * (factor * self.params.air_density * speed * speed);
                force += f;
                torque += position.cross(&f);
            }
        }
        (force, torque)
    }

    /// One physics step of `dt` with motor signals `commands` (clipped to
    /// [0, 1]) in `wind` (world frame, m/s): the motor lag, then semi-implicit
    /// Euler on the translational and Euler's rotational equations.
    pub fn step(&mut self, commands: &[f64; 4], wind: &Vector3<f64>, dt: f64) {
        let alpha = (-dt / self.params.motor_time_constant).exp();
        for (signal, command) in self.rotor_signals.iter_mut().zip(commands) {
            *signal = *signal * alpha + command.clamp(0.0, 1.0) * (1.0 - alpha);
        }
        let (rotor_force, rotor_torque) = self.rotor_wrench();
        let (drag_force, drag_torque) = self.drag_wrench(wind);
        let acceleration =
            self.attitude.transform_vector(&(rotor_force + drag_force)) / self.params.mass - Vector3::new(0.0, 0.0, self.params.gravity);
        let torque = rotor_torque + drag_torque;
        let w = self.body_rates;
        let angular_momentum = self.inertia.component_mul(&w);
        let angular_acceleration = (torque - w.cross(&angular_momentum)).component_div(&self.inertia);
        self.velocity += acceleration * dt;
        self.body_rates += angular_acceleration * dt;
        self.position += self.velocity * dt;
        self.attitude *= UnitQuaternion::from_scaled_axis(self.body_rates * dt);
        self.attitude.renormalize();
    }

    /// (roll, pitch, yaw), ZYX Euler angles.
    pub fn euler(&self) -> (f64, f64, f64) {
        self.attitude.euler_angles()
    }

    /// Angle between the body's z axis and the vertical.
    pub fn tilt(&self) -> f64 {
        self.attitude.transform_vector(&Vector3::z()).z.clamp(-1.0, 1.0).acos()
    }
}

/// The firmware's limits and gains (SimpleFlight's Params defaults where it
/// has them).
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerParams {
    /// Rate goals at full command, rad/s.
    pub max_rate: f64,
    /// P gain of the rate loop (torque command per rad/s of error).
    pub rate_p: f64,
    /// Largest tilt the angle loop allows, rad.
    pub max_tilt: f64,
    /// P gain of the angle loop (used to hold yaw and the tilt limit).
    pub angle_p: f64,
    /// PI gains of the vertical-speed loop.
    pub climb_p: f64,
    /// I gain of the vertical-speed loop (integral per m/s of error per second);
    /// the integral, clamped to [-1, 1], carries the hover throttle (default 2).
    pub climb_i: f64,
    /// Throttle floor (SimpleFlight's min_throttle).
    pub min_throttle: f64,
    /// Descent speed goal: `descent_rate_per_metre` times the height, kept
    /// within [min_descent_speed, max_descent_speed] m/s.
    pub descent_rate_per_metre: f64,
    /// The slowest descent asked for, m/s (default 0.3): the goal below 1 m, so the
    /// touchdown speed the controller aims for.
    pub min_descent_speed: f64,
    /// The fastest descent asked for, m/s (default 1).
    pub max_descent_speed: f64,
    /// Below this throttle the mixer gives every motor the throttle alone.
    pub min_angling_throttle: f64,
}

impl Default for ControllerParams {
    fn default() -> Self {
        Self {
            max_rate: MAX_RATE,
            rate_p: 0.25,
            max_tilt: std::f64::consts::PI / 5.5,
            angle_p: 2.5,
            climb_p: 2.0,
            climb_i: 2.0,
            min_throttle: 0.3,
            descent_rate_per_metre: 0.3,
            min_descent_speed: 0.3,
            max_descent_speed: 1.0,
            min_angling_throttle: 0.05,
        }
    }
}

/// The cascaded controller's state.
#[derive(Clone, Debug)]
pub struct FlightController {
    /// The limits and gains it flies with.
    pub params: ControllerParams,
    /// The vertical-speed loop's integral.
    climb_integral: f64,
}

impl FlightController {
    /// A controller flying by `params`. Call `reset` before the first step: until
    /// then the vertical-speed integral is 0 instead of the hover throttle, and
    /// the craft sags at first.
    pub fn new(params: ControllerParams) -> Self {
        Self { params, climb_integral: 0.0 }
    }

    /// Starts in steady hover: the integral holds the throttle that carries
    /// the weight, so an episode does not begin with a sag.
    pub fn reset(&mut self, hover_signal: f64) {
        self.climb_integral = 2.0 * hover_signal - 1.0;
    }

    /// A rate goal kept inside the tilt limit: near ±max_tilt the angle loop's
    /// output bounds it, so the craft can roll back but not past the limit.
    fn limited_rate(&self, command: f64, angle: f64) -> f64 {
        let p = &self.params;
        let hi = p.max_rate * (p.angle_p * (p.max_tilt - angle)).clamp(-1.0, 1.0);
        let lo = p.max_rate * (p.angle_p * (-p.max_tilt - angle)).clamp(-1.0, 1.0);
        (command.clamp(-1.0, 1.0) * p.max_rate).clamp(lo, hi)
    }

    /// The vertical speed the descent controller asks for at `height`.
    pub fn descent_goal(&self, height: f64) -> f64 {
        let p = &self.params;
        -(p.descent_rate_per_metre * height.max(0.0)).clamp(p.min_descent_speed, p.max_descent_speed)
    }

    /// Motor signals for roll- and pitch-rate commands in [-1, 1], with the
    /// descent controller flying the height, over one step of `dt`.
    pub fn motor_commands(&mut self, quad: &Quadrotor, roll_command: f64, pitch_command: f64, dt: f64) -> [f64; 4] {
        let (roll, pitch, yaw) = quad.euler();
        let rate_goal = Vector3::new(
            self.limited_rate(roll_command, roll),
            self.limited_rate(pitch_command, pitch),
            self.params.max_rate * (self.params.angle_p * -yaw).clamp(-1.0, 1.0),
        );
        let torque = (rate_goal - quad.body_rates).map(|e| (self.params.rate_p * e).clamp(-1.0, 1.0));
        let climb_error = self.descent_goal(quad.position.z) - quad.velocity.z;
        self.climb_integral = (self.climb_integral + self.params.climb_i * climb_error * dt).clamp(-1.0, 1.0);
        let climb = (self.params.climb_p * climb_error + self.climb_integral).clamp(-1.0, 1.0);
        let throttle = ((climb + 1.0) / 2.0).max(self.params.min_throttle);
        mix_quad_x(throttle, torque.x, torque.y, torque.z, self.params.min_angling_throttle)
    }
}

/// SimpleFlight's quad-X mixer: motor = throttle + r·roll + p·pitch + y·yaw,
/// shifted up if any motor would go below 0, scaled down if any exceeds 1.
/// Order as `QuadParams::rotor_positions`.
pub fn mix_quad_x(throttle: f64, roll: f64, pitch: f64, yaw: f64, min_angling_throttle: f64) -> [f64; 4] {
    // Roll torque (about +x) comes from the left rotors (y > 0), pitch torque
    // (about +y) from the rear ones (x < 0), yaw torque from the rotors that
    // spin to push the body +z.
    const MIX: [[f64; 3]; 4] = [[-1.0, -1.0, -1.0], [1.0, 1.0, -1.0], [1.0, -1.0, 1.0], [-1.0, 1.0, 1.0]];
    if throttle < min_angling_throttle {
        return [throttle; 4];
    }
    let mut out = MIX.map(|[r, p, y]| throttle + r * roll + p * pitch + y * yaw);
    let min = out.iter().cloned().fold(f64::INFINITY, f64::min);
    if min < 0.0 {
        out.iter_mut().for_each(|m| *m -= min);
    }
    let max = out.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    if max > 1.0 {
        out.iter_mut().for_each(|m| *m /= max);
    }
    out.map(|m| m.clamp(0.0, 1.0))
}

/// `[env]` options of uav-landing.
#[derive(Clone, Debug, PartialEq)]
pub struct UavLandingOptions {
    /// Pad radius, m.
    pub pad_radius: f64,
    /// Starts are drawn within ±start_region (m) of the pad in x and y.
    pub start_region: f64,
    /// Start height range, m.
    pub min_start_height: f64,
    /// Top of the start height range, m: at least `min_start_height`, at most 50
    /// (default 5). The bounding box's ceiling is 5 m above it.
    pub max_start_height: f64,
    /// Wind gusts: the wind is an Ornstein-Uhlenbeck process per horizontal
    /// axis with this standard deviation (m/s) and a 2 s correlation time.
    pub wind: f64,
    /// A steady wind, m/s along x (forward) and y (left) in the world frame,
    /// blowing under the gusts (default 0, 0; each at most 10 in size): a
    /// changed world to transfer a learned reward to. It draws no random
    /// numbers, so an episode's start is the same with or without it.
    pub steady_wind: [f64; 2],
    /// A payload carried in the central box, kg (default 0, at most
    /// [`MAX_PAYLOAD`]): the mass and the box's inertia grow, and the flight
    /// controller is not told (its hover thrust stays the empty craft's, as
    /// firmware tuned for the airframe would; its climb loop makes up the
    /// rest).
    pub payload: f64,
    /// Standard deviation of Gaussian noise on every observed quantity but
    /// the pad radius (metres, m/s, rad, rad/s alike).
    pub sensor_noise: f64,
    /// AirSim's ClockSpeed: simulated seconds per wall second. 1 paces every
    /// step to wall time, 2 runs twice as fast, 0 as fast as the CPU goes.
    pub clock_speed: f64,
    /// Touchdown limits for a success.
    pub max_touchdown_speed: f64,
    /// Largest tilt from vertical at a successful touchdown, rad (default 0.35, about 20°).
    pub max_touchdown_tilt: f64,
    /// A downward camera (default none): the observation becomes
    /// Dict{camera: its HWC uint8 frame, state: [`CAMERA_STATE_NAMES`]},
    /// flat as camera then state. The dynamics, the reward and the random
    /// numbers drawn are those of the same episode without it.
    pub camera: Option<CameraSpec>,
}

impl Default for UavLandingOptions {
    fn default() -> Self {
        Self {
            pad_radius: 0.5,
            start_region: 3.0,
            min_start_height: 3.0,
            max_start_height: 5.0,
            wind: 0.0,
            steady_wind: [0.0, 0.0],
            payload: 0.0,
            sensor_noise: 0.0,
            clock_speed: 1.0,
            max_touchdown_speed: 1.0,
            max_touchdown_tilt: 0.35,
            camera: None,
        }
    }
}

impl UavLandingOptions {
    /// The first option out of range: (name, message).
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let positive = [
            ("pad_radius", self.pad_radius),
            ("max_touchdown_speed", self.max_touchdown_speed),
            ("max_touchdown_tilt", self.max_touchdown_tilt),
            ("min_start_height", self.min_start_height),
        ];
        for (name, value) in positive {
            if value <= 0.0 {
                return Err((name, format!("must be positive, got {value}")));
            }
        }
        let non_negative = [
            ("start_region", self.start_region),
            ("wind", self.wind),
            ("payload", self.payload),
            ("sensor_noise", self.sensor_noise),
            ("clock_speed", self.clock_speed),
        ];
        for (name, value) in non_negative {
            if value < 0.0 {
                return Err((name, format!("must be >= 0, got {value}")));
            }
        }
        // A step sleeps ACTION_SECONDS / clock_speed: 1e-300 would overflow
        // the sleep, 1e-9 would sleep for years.
        if self.clock_speed > 0.0 && !(MIN_CLOCK_SPEED..=MAX_CLOCK_SPEED).contains(&self.clock_speed) {
            return Err((
                "clock_speed",
                format!("0 (no clock) or from {MIN_CLOCK_SPEED} to {MAX_CLOCK_SPEED} times real time, got {}", self.clock_speed),
            ));
        }
        if self.max_start_height < self.min_start_height {
            return Err((
                "max_start_height",
                format!("must be >= min_start_height ({}), got {}", self.min_start_height, self.max_start_height),
            ));
        }
        if self.max_start_height > 50.0 {
            return Err(("max_start_height", format!("at most 50 m, got {}", self.max_start_height)));
        }
        if !(0.0..=MAX_PAYLOAD).contains(&self.payload) {
            return Err((
                "payload",
                format!("at most {MAX_PAYLOAD} kg (the rotors' thrust must keep a margin over its weight), got {}", self.payload),
            ));
        }
        if self.steady_wind.iter().any(|w| !(-MAX_STEADY_WIND..=MAX_STEADY_WIND).contains(w)) {
            return Err(("steady_wind", format!("each component at most {MAX_STEADY_WIND} m/s in size, got {:?}", self.steady_wind)));
        }
        if let Some(camera) = &self.camera {
            camera.validate().map_err(|message| ("camera", message))?;
        }
        Ok(())
    }
}

/// How an episode ended, for the metrics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Outcome {
    /// The episode is still running.
    Flying,
    /// Touched down on the pad, below the speed and tilt limits: a success.
    Landed,
    /// Touched down too fast, too tilted, or off the pad.
    Crashed,
    /// Left the bounding box around the pad and the starts before touching down.
    OutOfBounds,
}

/// Reward added on the step that ends in [`Outcome::Landed`].
pub const SUCCESS_BONUS: f64 = 10.0;
/// Reward subtracted on the step that ends in a crash or out of bounds.
pub const CRASH_PENALTY: f64 = 10.0;
/// The box is the start region plus this margin (m) around the pad, and
/// this much above the highest start.
const BOUNDS_MARGIN: f64 = 5.0;
/// Wind gusts' correlation time, s.
const GUST_TIME: f64 = 2.0;
/// The heaviest payload, kg: with it the generic quad hovers at about 0.8
/// of its rotors' full thrust.
pub const MAX_PAYLOAD: f64 = 1.0;
/// The strongest steady wind component, m/s.
pub const MAX_STEADY_WIND: f64 = 10.0;

/// The uav-landing environment (see the module doc), without its TimeLimit:
/// `make` adds the 300-step one.
pub struct UavLanding {
    /// The options it was made with.
    pub options: UavLandingOptions,
    /// The craft being flown; `reset` rebuilds it from its params.
    pub quad: Quadrotor,
    /// The firmware turning the agent's rate commands into motor signals, with the descent flown for it.
    pub controller: FlightController,
    pad: Vector3<f64>,
    /// The gusts' part of the wind (the steady part is the options').
    wind: Vector3<f64>,
    rng: NpRandom,
    outcome: Outcome,
    observation_space: Space,
    action_space: Space,
    /// With a camera: what it sees.
    view: Option<CameraView>,
}

/// A camera's scene (the episode's ground and the pad) and its last frame.
struct CameraView {
    camera: CameraSpec,
    scene: Scene,
    frame: Vec<u8>,
}

impl CameraView {
    /// The frame from the craft's pose, then the part of `state` kept
    /// beside it, into `obs` (flat: camera, then state).
    fn observe(&mut self, quad: &Quadrotor, state: &[f32; OBS_DIM], obs: &mut [f32]) {
        self.camera.render(&quad.position, &quad.attitude, &self.scene, &mut self.frame);
        let (pixels, kept) = obs.split_at_mut(self.frame.len());
        pixels.iter_mut().zip(&self.frame).for_each(|(o, p)| *o = f32::from(*p));
        kept.iter_mut().zip(CAMERA_STATE).for_each(|(o, i)| *o = state[i]);
    }
}

impl UavLanding {
    /// An environment with `options` (which must have passed
    /// [`UavLandingOptions::validate`]), AirSim's generic quad, SimpleFlight's
    /// default gains and the pad at the origin. The observation bounds follow the
    /// options. Call `reset` before stepping.
    pub fn new(options: UavLandingOptions) -> Self {
        let bound = (options.start_region + BOUNDS_MARGIN) as f32;
        let top = (options.max_start_height + BOUNDS_MARGIN) as f32;
        // Unbounded quantities as gymnasium declares them (CartPole's velocities):
        // float32 max, which JSON (demo files' metadata) can hold and infinity cannot.
        let big = f32::MAX;
        let low = vec![
            -bound,
            -bound,
            0.0,
            -big,
            -big,
            -big,
            -std::f32::consts::PI,
            -std::f32::consts::PI,
            -std::f32::consts::PI,
            -big,
            -big,
            -big,
            -2.0 * bound,
            -2.0 * bound,
            0.0,
        ];
        let high = vec![
            bound,
            bound,
            top,
            big,
            big,
            big,
            std::f32::consts::PI,
            std::f32::consts::PI,
            std::f32::consts::PI,
            big,
            big,
            big,
            2.0 * bound,
            2.0 * bound,
            big,
        ];
        let mut airframe = QuadParams::generic();
        airframe.mass += options.payload;
        Self {
            quad: Quadrotor::new(airframe),
            controller: FlightController::new(ControllerParams::default()),
            pad: Vector3::zeros(),
            wind: Vector3::zeros(),
            rng: NpRandom::new(0),
            outcome: Outcome::Flying,
            observation_space: camera_space(&options, Space::vector(low, high)),
            action_space: Space::uniform_box(2, -1.0, 1.0),
            view: options.camera.clone().map(|camera| CameraView {
                scene: Scene { pad: (0.0, 0.0), pad_radius: options.pad_radius, ground: Ground::from_seed(0) },
                frame: vec![0; camera.frame_bytes()],
                camera,
            }),
            options,
        }
    }

    /// How the current episode stands: `Flying` until a step ends it, then how
    /// it ended, until the next reset.
    pub fn outcome(&self) -> Outcome {
        self.outcome
    }

    /// Horizontal distance from the pad centre, m.
    pub fn pad_distance(&self) -> f64 {
        (self.quad.position - self.pad).xy().norm()
    }

    /// Writes the observation: the state vector, or with a camera its frame
    /// and the part of the state it keeps. Every quantity's noise is drawn
    /// either way, so that both draw the same random numbers.
    fn write_obs(&mut self, obs: &mut [f32]) {
        if self.view.is_none() {
            return self.write_state(obs);
        }
        let mut state = [0f32; OBS_DIM];
        self.write_state(&mut state);
        if let Some(view) = self.view.as_mut() {
            view.observe(&self.quad, &state, obs);
        }
    }

    fn write_state(&mut self, obs: &mut [f32]) {
        let q = &self.quad;
        let (roll, pitch, yaw) = q.euler();
        let values = [
            q.position.x,
            q.position.y,
            q.position.z,
            q.velocity.x,
            q.velocity.y,
            q.velocity.z,
            roll,
            pitch,
            yaw,
            q.body_rates.x,
            q.body_rates.y,
            q.body_rates.z,
            self.pad.x - q.position.x,
            self.pad.y - q.position.y,
        ];
        for (slot, value) in obs.iter_mut().zip(values) {
            let noise = if self.options.sensor_noise > 0.0 { self.options.sensor_noise * self.rng.box_muller_normal() } else { 0.0 };
            *slot = (value + noise) as f32;
        }
        obs[14] = self.options.pad_radius as f32;
    }

    fn out_of_bounds(&self) -> bool {
        let offset = self.quad.position - self.pad;
        let bound = self.options.start_region + BOUNDS_MARGIN;
        offset.x.abs() > bound || offset.y.abs() > bound || self.quad.position.z > self.options.max_start_height + BOUNDS_MARGIN
    }

    /// Ornstein-Uhlenbeck gusts, advanced once per action.
    fn advance_wind(&mut self, dt: f64) {
        if self.options.wind == 0.0 {
            return;
        }
        let decay = (-dt / GUST_TIME).exp();
        let spread = self.options.wind * (1.0 - decay * decay).sqrt();
        self.wind.x = self.wind.x * decay + spread * self.rng.box_muller_normal();
        self.wind.y = self.wind.y * decay + spread * self.rng.box_muller_normal();
    }
}

/// The observation space: `state` as it is, or with a camera
/// Dict{camera: the frame, state: the part of `state` it keeps}.
fn camera_space(options: &UavLandingOptions, state: Space) -> Space {
    let (Some(camera), Some((low, high))) = (&options.camera, state.flat_bounds()) else { return state };
    let kept = |bounds: &[f32]| CAMERA_STATE.iter().map(|i| bounds[*i]).collect::<Vec<f32>>();
    let spaces = [
        ("camera".to_string(), Space::image(camera.height, camera.width, crate::envs::uav_camera::CHANNELS)),
        ("state".to_string(), Space::vector(kept(&low), kept(&high))),
    ];
    Space::Dict { spaces: spaces.into_iter().collect() }
}

impl Env for UavLanding {
    fn id(&self) -> &str {
        ID
    }
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        if let Some(seed) = seed {
            self.rng = NpRandom::new(seed);
        }
        // The ground follows the episode's seed (or, unseeded, the next
        // ground after the last one), drawing nothing from `rng`.
        if let Some(view) = self.view.as_mut() {
            view.scene.ground = Ground::from_seed(seed.unwrap_or_else(|| view.scene.ground.seed().wrapping_add(1)));
        }
        let o = &self.options;
        let (region, low, high) = (o.start_region, o.min_start_height, o.max_start_height);
        let mut quad = Quadrotor::new(self.quad.params.clone());
        quad.position = Vector3::new(self.rng.uniform(-region, region), self.rng.uniform(-region, region), self.rng.uniform(low, high));
        quad.velocity = Vector3::new(self.rng.uniform(-0.5, 0.5), self.rng.uniform(-0.5, 0.5), 0.0);
        // The firmware's hover thrust is the empty craft's: a payload is not
        // something it was told of.
        let hover = QuadParams::generic().hover_signal();
        quad.rotor_signals = [hover; 4];
        self.quad = quad;
        self.controller.reset(hover);
        self.wind = if self.options.wind > 0.0 {
            Vector3::new(self.rng.box_muller_normal(), self.rng.box_muller_normal(), 0.0) * self.options.wind
        } else {
            Vector3::zeros()
        };
        self.outcome = Outcome::Flying;
        self.write_obs(obs);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        self.action_space.check_action(action).map_err(|e| EnvError::InvalidAction { env: ID.into(), message: e.0 })?;
        if self.outcome != Outcome::Flying {
            return Err(EnvError::NeedsReset { env: ID.into() });
        }
        let (roll_command, pitch_command) = (action[0] as f64, action[1] as f64);
        self.advance_wind(ACTION_SECONDS);
        let [steady_x, steady_y] = self.options.steady_wind;
        let wind = self.wind + Vector3::new(steady_x, steady_y, 0.0);
        let mut reward = 0.0;
        for _ in 0..PHYSICS_STEPS_PER_ACTION {
            let commands = self.controller.motor_commands(&self.quad, roll_command, pitch_command, PHYSICS_DT);
            self.quad.step(&commands, &wind, PHYSICS_DT);
            reward -= self.pad_distance() * PHYSICS_DT;
            if self.quad.position.z <= 0.0 {
                let v = self.quad.velocity;
                let soft = v.norm() <= self.options.max_touchdown_speed && self.quad.tilt() <= self.options.max_touchdown_tilt;
                let on_pad = self.pad_distance() <= self.options.pad_radius;
                self.outcome = if soft && on_pad { Outcome::Landed } else { Outcome::Crashed };
                self.quad.position.z = 0.0;
                break;
            }
            if self.out_of_bounds() {
                self.outcome = Outcome::OutOfBounds;
                break;
            }
        }
        reward += match self.outcome {
            Outcome::Landed => SUCCESS_BONUS,
            Outcome::Crashed | Outcome::OutOfBounds => -CRASH_PENALTY,
            Outcome::Flying => 0.0,
        };
        self.write_obs(obs);
        Ok(StepOutcome { reward, terminated: self.outcome != Outcome::Flying, truncated: false })
    }

    fn real_time_step(&self) -> Option<Duration> {
        (self.options.clock_speed > 0.0).then(|| Duration::from_secs_f64(ACTION_SECONDS / self.options.clock_speed))
    }

    fn episode_metrics(&self) -> Vec<(&'static str, f64)> {
        vec![("success", (self.outcome == Outcome::Landed) as u8 as f64), ("touchdown_error", self.pad_distance())]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hovering_quad(height: f64) -> Quadrotor {
        let mut quad = Quadrotor::new(QuadParams::generic());
        quad.position.z = height;
        quad.rotor_signals = [quad.params.hover_signal(); 4];
        quad
    }

    #[test]
    fn rotor_constants_match_airsim() {
        let p = QuadParams::generic();
        assert!((p.max_thrust() - 4.179446268).abs() < 1e-6, "{}", p.max_thrust());
        assert!((p.max_torque() - 0.055562).abs() < 1e-6, "{}", p.max_torque());
        let i = p.inertia();
        assert!((i.x - 0.0067212).abs() < 1e-6 && (i.y - 0.0080407).abs() < 1e-6 && (i.z - 0.0142789).abs() < 1e-6, "{i}");
    }

    #[test]
    fn hover_thrust_balances_gravity_within_one_percent() {
        let mut quad = hovering_quad(10.0);
        let hover = [quad.params.hover_signal(); 4];
        let seconds = 1.0;
        for _ in 0..(seconds / PHYSICS_DT) as usize {
            quad.step(&hover, &Vector3::zeros(), PHYSICS_DT);
        }
        // Net vertical acceleration under 1% of g.
        let net = quad.velocity.z / seconds;
        assert!(net.abs() < 0.01 * quad.params.gravity, "net acceleration {net}");
        assert!(quad.body_rates.norm() < 1e-9 && quad.tilt() < 1e-9);
    }

    #[test]
    fn free_fall_matches_half_g_t_squared() {
        let params = QuadParams { linear_drag_coefficient: 0.0, ..QuadParams::generic() };
        let mut quad = Quadrotor::new(params);
        quad.position.z = 100.0;
        let t = 2.0;
        for _ in 0..(t / PHYSICS_DT).round() as usize {
            quad.step(&[0.0; 4], &Vector3::zeros(), PHYSICS_DT);
        }
        let fallen = 100.0 - quad.position.z;
        let want = quad.params.gravity * t * t / 2.0;
        assert!((fallen - want).abs() / want < 0.005, "fell {fallen} m, g t²/2 = {want}");
        // With AirSim's drag the same fall is slower: the up face's discs.
        let mut dragged = Quadrotor::new(QuadParams::generic());
        dragged.position.z = 100.0;
        for _ in 0..(t / PHYSICS_DT).round() as usize {
            dragged.step(&[0.0; 4], &Vector3::zeros(), PHYSICS_DT);
        }
        assert!(100.0 - dragged.position.z < 0.9 * want);
    }

    #[test]
    fn roll_rate_command_is_tracked_within_the_settling_time() {
        let mut quad = hovering_quad(50.0);
        let mut controller = FlightController::new(ControllerParams::default());
        controller.reset(quad.params.hover_signal());
        // 0.4 of the 2.5 rad/s limit: 1 rad/s, for 0.3 s (0.3 rad, inside the tilt limit).
        let goal = 0.4 * controller.params.max_rate;
        let mut settled_at = None;
        for step in 0..100 {
            let commands = controller.motor_commands(&quad, 0.4, 0.0, PHYSICS_DT);
            quad.step(&commands, &Vector3::zeros(), PHYSICS_DT);
            // Settled: inside a 5% band from here on (the motor lag gives a
            // few percent of overshoot).
            let error = (quad.body_rates.x - goal).abs() / goal;
            if error < 0.05 && settled_at.is_none() {
                settled_at = Some(step as f64 * PHYSICS_DT);
            }
            if settled_at.is_some() {
                assert!(error < 0.05, "left the band at {} s: rate {}", step as f64 * PHYSICS_DT, quad.body_rates.x);
            }
        }
        let settled_at = settled_at.expect("never within 5% of the commanded rate");
        assert!((quad.body_rates.x - goal).abs() / goal < 0.01, "final rate {}", quad.body_rates.x);
        // The rate loop's time constant is about 10 ms, the motors' 5 ms.
        assert!(settled_at < 0.1, "settled after {settled_at} s");
        assert!(quad.body_rates.y.abs() < 0.02 && quad.body_rates.z.abs() < 0.02, "{}", quad.body_rates);
    }

    #[test]
    fn ten_minutes_of_random_commands_stay_finite_and_inside_the_tilt_limit() {
        let mut quad = hovering_quad(1000.0);
        let mut controller = FlightController::new(ControllerParams::default());
        controller.reset(quad.params.hover_signal());
        let mut rng = NpRandom::new(3);
        let (mut roll, mut pitch) = (0.0, 0.0);
        let steps = (600.0 / PHYSICS_DT) as usize;
        let (mut max_tilt, mut max_angle): (f64, f64) = (0.0, 0.0);
        for step in 0..steps {
            if step % PHYSICS_STEPS_PER_ACTION as usize == 0 {
                roll = rng.uniform(-1.0, 1.0);
                pitch = rng.uniform(-1.0, 1.0);
            }
            let commands = controller.motor_commands(&quad, roll, pitch, PHYSICS_DT);
            quad.step(&commands, &Vector3::zeros(), PHYSICS_DT);
            max_tilt = max_tilt.max(quad.tilt());
            let (r, p, _) = quad.euler();
            max_angle = max_angle.max(r.abs()).max(p.abs());
        }
        let energy = 0.5 * quad.velocity.norm_squared() + 0.5 * quad.params.inertia().dot(&quad.body_rates.component_mul(&quad.body_rates));
        assert!(energy.is_finite() && quad.position.iter().all(|x| x.is_finite()), "energy {energy}, position {}", quad.position);
        assert!(quad.velocity.norm() < 20.0, "speed {}", quad.velocity.norm());
        // Roll and pitch each stay at their limit (with a little overshoot);
        // both at the limit tilt the craft by acos(cos² limit).
        let limit = controller.params.max_tilt;
        assert!(max_angle < limit + 0.05, "max roll or pitch {max_angle}");
        assert!(max_tilt < (limit.cos() * limit.cos()).acos() + 0.05, "max tilt {max_tilt}");
        // The descent controller held close to its 1 m/s (600 m in 10
        // minutes; hard manoeuvres saturate the mixer and cost some lift).
        let descent = (1000.0 - quad.position.z) / 600.0;
        assert!((0.9..1.3).contains(&descent), "descended at {descent} m/s");
    }

    #[test]
    fn mixer_on_hand_computed_cases() {
        // Roll 0.1: the left rotors (rear-left, front-left) up, the right down.
        assert_eq!(mix_quad_x(0.5, 0.1, 0.0, 0.0, 0.05).map(|m| (m * 1e9).round() / 1e9), [0.4, 0.6, 0.6, 0.4]);
        // Pitch 0.1 at throttle 0.95: (0.85, 1.05, 0.85, 1.05), scaled by 1/1.05.
        let m = mix_quad_x(0.95, 0.0, 0.1, 0.0, 0.05);
        let want = [0.85 / 1.05, 1.0, 0.85 / 1.05, 1.0];
        assert!(m.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12), "{m:?}");
        // Yaw -0.2 at throttle 0.1: (0.3, 0.3, -0.1, -0.1) shifted up by 0.1.
        let m = mix_quad_x(0.1, 0.0, 0.0, -0.2, 0.05);
        assert!(m.iter().zip([0.4, 0.4, 0.0, 0.0]).all(|(a, b)| (a - b).abs() < 1e-12), "{m:?}");
        assert_eq!(mix_quad_x(0.01, 0.5, 0.5, 0.5, 0.05), [0.01; 4]);
    }

    fn landing_from(x: f64, y: f64) -> (UavLanding, f64, u32) {
        let mut env = UavLanding::new(UavLandingOptions { clock_speed: 0.0, ..Default::default() });
        let mut obs = [0f32; OBS_DIM];
        env.reset(Some(0), &mut obs);
        env.quad.position = Vector3::new(x, y, 3.0);
        env.quad.velocity = Vector3::zeros();
        let (mut total, mut steps) = (0.0, 0);
        loop {
            let out = env.step(&[0.0, 0.0], &mut obs).unwrap();
            total += out.reward;
            steps += 1;
            assert!(obs.iter().all(|v| v.is_finite()));
            if out.terminated {
                return (env, total, steps);
            }
            assert!(steps < MAX_EPISODE_STEPS);
        }
    }

    #[test]
    fn a_vertical_descent_over_the_pad_lands_and_one_beside_it_crashes() {
        let (env, total, steps) = landing_from(0.1, 0.0);
        assert_eq!(env.outcome(), Outcome::Landed);
        assert!(env.quad.velocity.norm() < 0.5, "touchdown speed {}", env.quad.velocity.norm());
        // 3 m at 0.3-0.9 m/s: 5-10 s.
        let seconds = steps as f64 * ACTION_SECONDS;
        assert!((4.0..10.0).contains(&seconds), "{seconds} s");
        assert!(total > SUCCESS_BONUS - 0.1 * seconds, "return {total}");
        let metrics = env.episode_metrics();
        assert_eq!(metrics[0], ("success", 1.0));
        assert!((metrics[1].1 - 0.1).abs() < 0.02, "{metrics:?}");

        let (env, total, _) = landing_from(2.0, 0.0);
        assert_eq!(env.outcome(), Outcome::Crashed);
        assert!(total < -CRASH_PENALTY, "return {total}");
        assert_eq!(env.episode_metrics()[0], ("success", 0.0));
    }

    #[test]
    fn steering_moves_the_touchdown_point() {
        // Pitching nose-down drifts the craft to +x.
        let mut env = UavLanding::new(UavLandingOptions { clock_speed: 0.0, ..Default::default() });
        let mut obs = [0f32; OBS_DIM];
        env.reset(Some(1), &mut obs);
        env.quad.position = Vector3::new(0.0, 0.0, 4.0);
        env.quad.velocity = Vector3::zeros();
        for _ in 0..3 {
            env.step(&[0.0, 0.5], &mut obs).unwrap();
        }
        for _ in 0..10 {
            env.step(&[0.0, 0.0], &mut obs).unwrap();
        }
        assert!(obs[3] > 0.3 && obs[0] > 0.05, "vx {} x {}", obs[3], obs[0]);
        assert!(obs[4].abs() < 0.05, "vy {}", obs[4]);
        assert!(env.step(&[f32::NAN, 0.0], &mut obs).is_err());
    }

    #[test]
    fn wind_pushes_the_craft_and_sensor_noise_blurs_what_it_sees() {
        let drift = |options: UavLandingOptions| {
            let mut env = UavLanding::new(UavLandingOptions { clock_speed: 0.0, ..options });
            let mut obs = [0f32; OBS_DIM];
            env.reset(Some(4), &mut obs);
            env.quad.velocity = Vector3::zeros();
            let start = env.quad.position;
            let mut seen_error: f64 = 0.0;
            for _ in 0..30 {
                env.step(&[0.0, 0.0], &mut obs).unwrap();
                seen_error = seen_error.max((obs[0] as f64 - env.quad.position.x).abs());
            }
            ((env.quad.position - start).xy().norm(), seen_error)
        };
        let (calm, calm_error) = drift(UavLandingOptions::default());
        let (windy, _) = drift(UavLandingOptions { wind: 3.0, ..Default::default() });
        // AirSim's side faces are small: a 3 m/s gust moves the craft by decimetres in 3 s.
        assert!(calm < 0.01 && windy > 0.1, "drift {calm} m calm, {windy} m in wind");
        let (_, noisy_error) = drift(UavLandingOptions { sensor_noise: 0.2, ..Default::default() });
        assert!(calm_error < 1e-6 && noisy_error > 0.1, "observation error {calm_error} calm, {noisy_error} with noise");
        // Options out of range name themselves.
        assert_eq!(UavLandingOptions { pad_radius: 0.0, ..Default::default() }.validate().unwrap_err().0, "pad_radius");
        assert_eq!(UavLandingOptions { clock_speed: -1.0, ..Default::default() }.validate().unwrap_err().0, "clock_speed");
    }

    /// Observations of 30 steps with no rate commands from seed 7's start.
    fn flight(options: UavLandingOptions) -> Vec<[f32; OBS_DIM]> {
        let mut env = UavLanding::new(UavLandingOptions { clock_speed: 0.0, ..options });
        let mut obs = [0f32; OBS_DIM];
        env.reset(Some(7), &mut obs);
        let mut seen = vec![obs];
        for _ in 0..30 {
            env.step(&[0.0, 0.0], &mut obs).unwrap();
            seen.push(obs);
        }
        seen
    }

    #[test]
    fn a_payload_and_a_steady_wind_change_the_flight_and_nothing_else() {
        let calm = flight(UavLandingOptions::default());
        let loaded = flight(UavLandingOptions { payload: 0.5, ..Default::default() });
        let windy = flight(UavLandingOptions { steady_wind: [2.0, 0.0], ..Default::default() });
        // The same start (no option draws a random number), the same pad.
        assert_eq!(calm[0], loaded[0]);
        assert_eq!(calm[0], windy[0]);
        let pad = |o: &[f32; OBS_DIM]| (o[0] + o[12], o[1] + o[13]);
        assert!([&loaded, &windy].iter().all(|f| f.iter().zip(&calm).all(|(a, b)| pad(a) == pad(b) && a[14] == b[14])));
        // 0.5 kg more, and a controller that was not told: it sinks faster.
        assert!(loaded[5][5] < calm[5][5] - 0.1, "vertical speed after 0.5 s: {} loaded, {} empty", loaded[5][5], calm[5][5]);
        assert!(loaded[10][2] < calm[10][2], "height after 1 s: {} loaded, {} empty", loaded[10][2], calm[10][2]);
        // Level flight's horizontal drift barely changes with the load.
        assert!((loaded[30][0] - calm[30][0]).abs() < 0.05 && (loaded[30][1] - calm[30][1]).abs() < 0.05);
        // A steady 2 m/s along x pushes it along x, not along y.
        let (dx, dy) = (windy[30][0] - calm[30][0], windy[30][1] - calm[30][1]);
        assert!(dx > 0.1 && dy.abs() < 0.01, "3 s of a 2 m/s wind along x moved it {dx} m along x, {dy} m along y");
        // Out of range, named.
        assert_eq!(UavLandingOptions { payload: 1.5, ..Default::default() }.validate().unwrap_err().0, "payload");
        assert_eq!(UavLandingOptions { payload: -0.1, ..Default::default() }.validate().unwrap_err().0, "payload");
        assert_eq!(UavLandingOptions { steady_wind: [0.0, f64::NAN], ..Default::default() }.validate().unwrap_err().0, "steady_wind");
    }

    #[test]
    fn a_camera_changes_the_observation_and_nothing_else() {
        let camera = CameraSpec::default();
        let frame = camera.frame_bytes();
        let options = UavLandingOptions { clock_speed: 0.0, sensor_noise: 0.02, wind: 1.0, ..Default::default() };
        let mut plain = UavLanding::new(options.clone());
        let mut seeing = UavLanding::new(UavLandingOptions { camera: Some(camera.clone()), ..options });
        assert_eq!(seeing.observation_space().describe(), "Dict(camera: Box(64x64x3, uint8), state: Box(10))");
        let (mut state, mut seen) = ([0f32; OBS_DIM], vec![0f32; seeing.observation_space().flat_dim()]);
        assert_eq!(seen.len(), frame + 10);
        plain.reset(Some(3), &mut state);
        seeing.reset(Some(3), &mut seen);
        for step in 0.. {
            // The same dynamics, noise and ending; the state part is the full
            // state's without position and pad.
            let kept: Vec<f32> = CAMERA_STATE.iter().map(|i| state[*i]).collect();
            assert_eq!(&seen[frame..], kept.as_slice(), "step {step}");
            // The pad is where the camera projects its centre (a pixel's
            // ray may miss the centre mark, a few cm across, but not the pad).
            if let Some((col, row)) = camera.project(&seeing.quad.position, &seeing.quad.attitude, &Vector3::zeros()) {
                let (col, row) = (col.floor() as usize, row.floor() as usize);
                if col < camera.width && row < camera.height {
                    let at = (row * camera.width + col) * 3;
                    let pad = [[225.0, 225.0, 220.0], [40.0, 40.0, 45.0]];
                    assert!(pad.iter().any(|c| seen[at..at + 3] == c[..]), "step {step}: pixel ({col}, {row}) is not the pad's");
                }
            }
            let action = [0.3 * (step as f32 * 0.1).sin(), -0.2];
            let (a, b) = (plain.step(&action, &mut state).unwrap(), seeing.step(&action, &mut seen).unwrap());
            assert_eq!((a.reward, a.terminated), (b.reward, b.terminated), "step {step}");
            if a.terminated {
                break;
            }
        }
        // The ground follows the episode's seed.
        let first = |env: &mut UavLanding, seed| {
            let mut obs = vec![0f32; frame + 10];
            env.reset(Some(seed), &mut obs);
            obs
        };
        assert_eq!(first(&mut seeing, 5), first(&mut seeing, 5));
        assert_ne!(first(&mut seeing, 5)[..frame], first(&mut seeing, 6)[..frame]);
        let small = CameraSpec { width: 7, ..CameraSpec::default() };
        let refused = UavLandingOptions { camera: Some(small), ..Default::default() }.validate().unwrap_err();
        assert_eq!(refused, ("camera", "width: 8 to 128 pixels, got 7".to_string()));
    }
}

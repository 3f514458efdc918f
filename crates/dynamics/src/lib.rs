//! Crazyflie 2.x simulator with the physics of gym-pybullet-drones, exact to round-off.
//!
//! A port of the flight physics of gym-pybullet-drones 2.1.0 (`BaseAviary` with PyBullet
//! 3.2.7, double precision) for the Crazyflie 2.x (`cf2x.urdf`, [`DroneParams::cf2x`]), with
//! RPMs as input. A [`World`] holds drones ([`DroneState`]) and a [`SimConfig`];
//! [`World::step_physics`] advances one physics step (dt = 1/`pyb_hz`, 1/240 s by default),
//! [`World::step_control`] holds one set of RPMs for `pyb_hz / ctrl_hz` physics steps (8 by
//! default), as the env's `step` does.
//!
//! ```
//! use cppo_dynamics::{DroneParams, DroneState, Physics, SimConfig, World, HOVER_RPM};
//!
//! assert_eq!(DroneParams::cf2x().hover_rpm(), 14468.429183500699);
//! assert_eq!(HOVER_RPM, 14468.429183500699);
//! let mut world = World::new(DroneParams::cf2x(), SimConfig::new(Physics::Pyb)).unwrap();
//! let i = world.add_drone(DroneState::at_rest([0.0, 0.0, 1.0]));
//! for _ in 0..30 {
//!     world.step_control(&[[HOVER_RPM; 4]]); // one second
//! }
//! assert_eq!(world.drone(i).pos, [0.0, 0.0, 1.0]); // exact hover, as in the reference
//! assert_eq!(world.drone(i).contact, 0);
//! ```
//!
//! # Physics modes ([`Physics`])
//!
//! - [`Physics::Dyn`]: the env's explicit model (`_dynamics`). Thrust R(q)·(0, 0, Σ kf ω²)
//!   minus weight; torques with moment arm L/√2; body-rate Euler equations; semi-implicit
//!   Euler (v, ω first, then p); quaternion by the exponential map with the *new* body rate,
//!   right multiplication q ⊗ (ω, 0), skipped when |ω| ≤ 1e-8 (`np.isclose`). No damping and
//!   no collisions (the drone falls through the floor, as in the reference). The state keeps
//!   the body rates ([`DroneState::body_rates`]); the reported angular velocity is
//!   R(q_n)·ω_{n+1}, rotated with the orientation *before* the step, as the env does.
//! - [`Physics::Pyb`]: the env applies the rotor forces and the yaw torque to the links and
//!   Bullet (`btMultiBody`) integrates, with Bullet's articulated-body arithmetic: damping
//!   k (1 + |v|) v and k (1 + |ω_b|) J ω_b with k = `0.04f` = [`BULLET_DAMPING`], the gyroscopic
//!   term, semi-implicit Euler in the world frame, each velocity component clamped to ±100
//!   ([`BULLET_MAX_COORDINATE_VELOCITY`]), and Bullet's exponential map (q ← normalise(δq ⊗ q),
//!   Taylor form of the axis factor below |ω| = 0.001 with Bullet's constant 0.020833333333,
//!   |ω| dt capped at π/4).
//! - [`Physics::PybGnd`], [`Physics::PybDrag`], [`Physics::PybDw`],
//!   [`Physics::PybGndDragDw`]: plus ground effect, rotor drag and/or downwash, in the order
//!   the env applies them.
//!
//! # Quirks reproduced
//!
//! - **Force-direction lag** (PYB): forces given in a link frame are rotated to the world
//!   with Bullet's cached link transform, which is one step old, so thrust and yaw torque act
//!   along R(q_{n−1}) ([`DroneState::prev_quat`]; R(q_0) after a reset), while the moment arms
//!   use the current pose. `_groundEffect` refreshes the cache, so ground effect acts along
//!   R(q_n), and so do drag and downwash in `PybGndDragDw`. In `PybDrag` the drag force is
//!   R(q_{n−1}) R(q_n)ᵀ F_drag; in `PybDw` the downwash is along −z_body of R(q_{n−1}).
//! - **Drag** is −(Σ 2π ω_i/60) diag(c_xy, c_xy, c_z) v in *world* axes, with the RPMs of the
//!   previous physics step ([`DroneState::last_rpm`], zeros right after a reset).
//! - **Ground effect** per rotor kf ω² C_gnd (r_prop / 4h)², h = world height of the prop
//!   point clipped below at [`DroneParams::gnd_eff_h_clip`], applied at every height, only
//!   while |roll| < π/2 and |pitch| < π/2 of the current (reported) Euler angles.
//! - **Downwash** from every drone above within 10 m: C_dw1 (r_prop/4Δz)² exp(−½(Δxy/β)²),
//!   β = C_dw2 Δz + C_dw3 (negative below Δz = 0.6875 m), along −z_body; one drone alone
//!   feels nothing.
//! - **Reported orientation**: PyBullet reports the orientation through a rotation-matrix
//!   round trip, which makes the quaternion's sign canonical and can change its last bit
//!   ([`reported_quat`], [`DroneState::reported_quat`]). DYN reads it back every step, so its
//!   state is the reported value; the PYB modes keep Bullet's continuous quaternion in
//!   [`DroneState::quat`]. Euler angles ([`DroneState::rpy`], [`euler_from_quat`]) use
//!   PyBullet's formula, including its gimbal-lock branches and `pitch = -0.0` at identity.
//! - The constants are derived with the env's expressions: [`HOVER_RPM`] =
//!   14468.429183500699, [`MAX_RPM`], [`MAX_THRUST`], [`GND_EFF_H_CLIP`]; g = 9.8.
//!
//! Accuracy: replaying the 45 reference trajectories recorded from gym-pybullet-drones up to
//! the first floor contact, all four PYB-family modes reproduce every airborne row bit for bit
//! (position, velocity, quaternion, Euler angles and angular velocity: error 0, 30 and 240 Hz
//! control); DYN stays within 4e-14 m, 5e-14 m/s, 4e-15 (quaternion), 1.2e-14 rad and 6e-14
//! rad/s (NumPy's BLAS and transcendental functions round differently in the last bit).
//!
//! # Floor
//!
//! The PYB modes have a floor (the plane z = 0) by default, DYN has none
//! ([`SimConfig::floor`]; either can be switched). PyBullet's contact solver is not
//! reproduced; instead a simple model with the parameters of [`FloorParams`]:
//!
//! - The collision body is the one PyBullet builds from the URDF cylinder (r 0.06 m, h 0.025 m,
//!   centred at the COM): a 32-sided prism, whose 64 vertices are tested against the floor
//!   expanded by a 1 mm collision margin. Tilted or upside down, the lowest vertices of either
//!   rim are the ones that touch.
//! - Contact is **inelastic and speculative**: after the forces have updated the velocities
//!   and before the positions are integrated, impulses (non-negative along z, Coulomb friction
//!   μ = 0.5 tangentially) make every touching vertex end the step exactly at its resting depth
//!   (`rest_penetration` = 11 µm inside the margin) instead of passing through it; a vertex
//!   already deeper is pushed out by the fraction `erp` of the excess per step. The touching
//!   vertices are reduced to at most four spanning the largest support area (as a Bullet
//!   contact manifold), and the impulses are solved by up to 32 sweeps of projected
//!   Gauss–Seidel (fewer once a sweep changes nothing).
//! - [`DroneState::contact`] counts the vertices that carried a normal impulse during the step
//!   or end it inside the margin, capped at 4; 0 = airborne.
//!
//! Compared with the reference drop from 0.5 m (`g_drop_pyb*`): PyBullet detects the contact
//! only after the body has crossed the floor, so the COM sinks to 0.000235 m (12 mm deep),
//! springs back at 0.28 m/s, is pushed out over ≈ 0.4 s with a spurious spin of 3–4 rad/s, and
//! rests at 0.013489 m from ≈ 0.75 s with jitter of 1e-5 m/s and 1e-3 rad/s, reporting 2–4
//! contacts. This model stops the drone at the surface in the impact step (t = 0.3125 s):
//! lowest COM 0.0134890 m, highest after impact 0.0134890 m (the reference's is 0.0134895 m),
//! at rest at 0.013489 m (= h/2 + margin − rest_penetration, PyBullet's resting height) with
//! residual velocities below 1e-13, no spin, 4 contacts. Airborne rows are unaffected: the
//! floor costs one comparison per step unless a vertex can reach it within the step.
//!
//! # Disturbances (all off by default)
//!
//! Three effects that gym-pybullet-drones does not have, for robustness studies. Off, the
//! code paths above run unchanged (the reference trajectories replay bit for bit).
//!
//! - **Motor dynamics** ([`SimConfig::motor`], [`MotorParams`]): a first-order lag from the
//!   commanded to the actual rotor speed with time constant τ, discretised exactly per physics
//!   step, and an optional rate limit. The actual speeds are [`DroneState::last_rpm`], so
//!   they start from that field after a reset (zeros unless the caller sets them).
//! - **External force** ([`World::set_external_force`]): a world-frame force at the centre of
//!   mass (wind), held until changed, in every physics mode: in the PYB modes it is added to
//!   the force on the centre-of-mass link after drag and downwash, in DYN to the thrust minus
//!   the weight.
//! - **Airframe per drone** ([`World::set_params`]): worlds with different parameters but
//!   the same settings still share kernel calls (every lane has its own constants).
//!
//! ```
//! use cppo_dynamics::{DroneParams, DroneState, Physics, SimConfig, World, HOVER_RPM};
//!
//! let mut world = World::new(DroneParams::cf2x(), SimConfig::new(Physics::Pyb)).unwrap();
//! world.add_drone(DroneState::at_rest([0.0, 0.0, 1.0]));
//! world.set_external_force(0, Some([0.0027, 0.0, 0.0])); // 1 % of the weight, along +x
//! world.step_physics(&[[HOVER_RPM; 4]]);
//! let a = world.drone(0).vel[0] * 240.0; // one step of 1/240 s
//! assert!((a - 0.1).abs() < 1e-9); // F/m = 0.0027 / 0.027 m/s²
//! ```
//!
//! # Performance
//!
//! One drone's physics step is a chain of dependent operations: the next step needs the new
//! quaternion, which needs the new angular velocity, which needs R(q). In PYB that chain holds
//! a division (R(q)), a square root (the damping |ω_b|), and in the orientation update a square
//! root (|ω|), a `sincos` call, two divisions (sin/|ω|, 1/|q|) and a square root, plus about 40
//! dependent multiplications and additions: ≈ 250 cycles, 75–90 ns per physics step on the
//! development machine (2.7 GHz; div ≈ 14, sqrt ≈ 18, sincos ≈ 40 cycles of latency), so one
//! drone runs at ≈ 1.4–1.7 M control steps/s however few instructions it executes, and the
//! processor stays mostly idle. (DYN's chain is shorter, ≈ 40 ns per physics step: its body
//! rates do not depend on the orientation.) The arithmetic cannot be reordered without
//! changing results, so the step keeps only what bit-exactness needs: values that do not
//! change within a control step (rotor forces, the drag model's rotor-speed sum, integrator
//! constants) are computed once per [`World::step_control`], R(q) of one step is the next
//! step's lagged rotation, DYN's reported angular velocity is formed after the last step only,
//! and the floor costs a comparison unless a vertex can reach it within the step.
//!
//! Independent drones are stepped together: several drones of one [`World`] (without
//! downwash, which couples them) and several one-drone worlds of one setup
//! ([`World::step_control_each`], e.g. the environments of a vectorised env) run four per
//! kernel call, every operation applied to all four lanes, which overlaps their chains: ≈ 3.3 M
//! control steps/s per core in PYB and ≈ 5.5 M in DYN on the Intel Xeon of the first
//! measurements (x86-64 baseline, two lanes per SIMD instruction; 1.1 M and 1.8 M on a 2.0 GHz
//! AMD EPYC). Where the CPU has AVX2 and FMA the PYB kernels run compiled for them (four
//! lanes per instruction, `mul_add` one instruction; chosen at run time, see
//! [`set_portable_kernels`]; DYN measured slower that way and keeps the baseline). Each lane performs exactly the operations of one drone alone, so
//! the results are bit-identical to stepping the drones one by one, on either path. Worlds
//! whose rotor models differ (a lag drawn per episode) share kernel calls too.
//!
//! In contact, the floor's Gauss–Seidel sweeps stop early once a sweep leaves the velocities
//! and impulses unchanged bit for bit (every later sweep would repeat it exactly), and a
//! bound on the prism's lowest vertex at the current attitude skips the vertex loop of a body
//! whose enclosing sphere is close to the floor but whose prism is not.
//!
//! # Determinism
//!
//! Pure `f64` arithmetic in a fixed order, no random numbers, no threads, no global state
//! that changes a result ([`set_portable_kernels`] only changes the speed):
//! the same parameters, configuration, initial states and RPMs give bit-identical states on
//! every run (the transcendental functions come from the platform's libm, so bit-identity
//! across platforms holds as far as their `sin`, `cos`, `atan2`, `asin` agree). The step
//! functions allocate nothing.

mod config;
mod floor;
mod kernel;
mod lanes;
mod math;
mod params;
mod state;
mod world;

pub use config::{
    FloorParams, InvalidSetting, MotorParams, Physics, SimConfig, SimConfigError,
    FLOOR_RIM_SEGMENTS,
};
pub use kernel::set_portable_kernels;
pub use math::{euler_from_quat, quat_from_matrix, quat_from_rpy, reported_quat, rotation_matrix};
pub use params::{DroneParams, GND_EFF_H_CLIP, HOVER_RPM, MAX_RPM, MAX_THRUST};
pub use state::DroneState;
pub use world::{World, BULLET_DAMPING, BULLET_MAX_COORDINATE_VELOCITY};

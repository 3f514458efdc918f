//! Robustness perturbations (`[env.perturb]`): rotor lag, action delay, a randomised
//! airframe, wind with gusts, and observation noise — every one off by default.
//!
//! Each effect is drawn per episode from the episode's own seed (stream 1 of
//! `ChaCha8Rng::seed_from_u64(episode_seed)`, so the layout and start-noise draws of stream 0
//! are unchanged), and its state is part of the environment snapshot, so a resumed run is
//! byte-exact. With every effect off, nothing here runs, draws or is stored: physics,
//! observations, checkpoints and resolved configs are bit-identical to a build without it.
//!
//! Per episode, in this order: the airframe factors (mass, inertia, KF, KM, arm), the wind
//! (speed, azimuth, the gusts' start), the observation biases, the first observation's
//! noise, then — only when configured — the latency ranges (the rotor time constant from
//! [`tau`, `tau_max`], the delay from `action_delay..=action_delay_max`) and the curriculum's
//! delay draw. Per control step: the gusts (before the physics), the observation noise
//! (after it).
//!
//! The controller does not know the true airframe: the action mapping and the hover RPM
//! stay those of the nominal Crazyflie 2.x, as on a real drone whose firmware assumes the
//! nominal mass.
//!
//! **Difficulty** (a training curriculum, see [`Perturber::reset`]): an episode started at
//! difficulty d ∈ [0, 1] scales every magnitude by d — the lag τ·d, the rate limit
//! `rate_limit`/d (off at d = 0), the airframe spreads `*_spread`·d (the `*_scale` centres
//! stay), the wind `speed`·d, `speed_spread`·d and `gust_sigma`·d, the noise and bias σ's ·d —
//! and has the action delay with probability d (one extra uniform draw after the episode's
//! other reset draws, made only when d < 1). An effect scaled to nothing is off for the
//! episode (no force, no noise, no rotor model), so d = 0 with unit `*_scale`s is the nominal
//! physics to the bit; d = 1 (the default) draws and computes exactly what it did before
//! difficulties existed.

use crate::config::{check, EnvConfigError};
use crate::vec_env::RngState;
use cppo_dynamics::{DroneParams, DroneState, MotorParams, World};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Stream of the episode seed from which the perturbations are drawn (stream 0 draws the
/// layout and the start noise).
pub const STREAM_PERTURB: u64 = 1;

/// Rotor drag of the Crazyflie 2.x at hover, as gym-pybullet-drones models it (`pyb_drag`:
/// c_xy · Σ ω_i with c_xy = 9.1785e-7 N s/m per rad/s, four rotors at 14468 RPM = 1515 rad/s):
/// the force of 1 m/s of wind, N s/m. From Förster's system identification of the Crazyflie 2.0.
pub const WIND_COEFF_XY: f64 =
    9.1785e-7 * 4.0 * (2.0 * std::f64::consts::PI * 14468.429183500699 / 60.0);
/// The same along z (c_z = 10.311e-7 N s/m per rad/s), N s/m.
pub const WIND_COEFF_Z: f64 =
    10.311e-7 * 4.0 * (2.0 * std::f64::consts::PI * 14468.429183500699 / 60.0);

/// How a relative spread is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SpreadKind {
    /// factor = scale · (1 + spread · u), u uniform in [−1, 1].
    #[default]
    Uniform,
    /// factor = scale · (1 + spread · u), u standard normal clipped to [−3, 3].
    Normal,
}

/// Rotor dynamics (`[env.perturb.motor]`), see [`MotorParams`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct MotorConfig {
    /// Time constant of the first-order lag from commanded to actual rotor speed, s; 0 = off
    /// (default: 0).
    pub tau: f64,
    /// Largest rotor acceleration, RPM/s; 0 = no limit (default: 0).
    pub rate_limit: f64,
    /// Upper end of a per-episode lag: with `tau_max` > `tau`, each episode draws its time
    /// constant uniformly from [`tau`, `tau_max`], s; 0 = every episode has `tau` (default: 0).
    pub tau_max: f64,
}

impl MotorConfig {
    /// The simulator's motor model, `None` when off.
    pub fn sim(&self) -> Option<MotorParams> {
        let m = MotorParams {
            tau: self.tau,
            rate_limit: if self.rate_limit > 0.0 {
                self.rate_limit
            } else {
                f64::INFINITY
            },
        };
        m.is_active().then_some(m)
    }

    /// True when each episode draws its own time constant.
    pub fn tau_varies(&self) -> bool {
        self.tau_max > self.tau
    }

    /// The rotor model with time constant `tau` (the configured rate limit), `None` when it
    /// changes nothing.
    pub fn sim_with_tau(&self, tau: f64) -> Option<MotorParams> {
        MotorConfig { tau, ..*self }.sim()
    }
}

/// Airframe spread per episode (`[env.perturb.airframe]`): each parameter is the nominal
/// value times `<name>_scale · (1 + <name>_spread · u)` (see [`SpreadKind`]). `*_scale` moves
/// the centre (a sweep's fixed offset), `*_spread` is the relative half-width (uniform) or σ
/// (normal). The arm factor scales the DYN arm length and the PYB rotor positions alike.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AirframeConfig {
    /// Distribution of u (default: uniform).
    pub distribution: SpreadKind,
    /// Mass factor centre (default: 1).
    pub mass_scale: f64,
    /// Mass relative spread (default: 0).
    pub mass_spread: f64,
    /// Inertia factor centre, all three axes (default: 1).
    pub inertia_scale: f64,
    /// Inertia relative spread (default: 0).
    pub inertia_spread: f64,
    /// Thrust coefficient KF factor centre (default: 1).
    pub kf_scale: f64,
    /// KF relative spread (default: 0).
    pub kf_spread: f64,
    /// Torque coefficient KM factor centre (default: 1).
    pub km_scale: f64,
    /// KM relative spread (default: 0).
    pub km_spread: f64,
    /// Arm length factor centre (default: 1).
    pub arm_scale: f64,
    /// Arm relative spread (default: 0).
    pub arm_spread: f64,
}

impl Default for AirframeConfig {
    fn default() -> Self {
        Self {
            distribution: SpreadKind::Uniform,
            mass_scale: 1.0,
            mass_spread: 0.0,
            inertia_scale: 1.0,
            inertia_spread: 0.0,
            kf_scale: 1.0,
            kf_spread: 0.0,
            km_scale: 1.0,
            km_spread: 0.0,
            arm_scale: 1.0,
            arm_spread: 0.0,
        }
    }
}

impl AirframeConfig {
    fn pairs(&self) -> [(&'static str, &'static str, f64, f64); 5] {
        [
            (
                "mass_scale",
                "mass_spread",
                self.mass_scale,
                self.mass_spread,
            ),
            (
                "inertia_scale",
                "inertia_spread",
                self.inertia_scale,
                self.inertia_spread,
            ),
            ("kf_scale", "kf_spread", self.kf_scale, self.kf_spread),
            ("km_scale", "km_spread", self.km_scale, self.km_spread),
            ("arm_scale", "arm_spread", self.arm_scale, self.arm_spread),
        ]
    }

    fn is_off(&self) -> bool {
        self.pairs()
            .iter()
            .all(|&(_, _, s, w)| s == 1.0 && w == 0.0)
    }
}

/// Wind (`[env.perturb.wind]`): per episode a horizontal wind of speed `speed ± speed_spread`
/// (uniform) from a uniform random azimuth, plus 3-D gusts, an Ornstein–Uhlenbeck process per
/// axis (stationary σ `gust_sigma`, correlation time `gust_tau`; the first-order Dryden
/// model's form), stepped exactly at the control rate and started from its stationary law.
/// The wind velocity w becomes a force at the centre of mass F = (c_xy w_x, c_xy w_y, c_z w_z),
/// in every physics mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WindConfig {
    /// Mean wind speed, m/s (default: 0).
    pub speed: f64,
    /// Half-width of the per-episode uniform spread of the speed, m/s (default: 0).
    pub speed_spread: f64,
    /// Stationary standard deviation of the gusts per axis, m/s (default: 0).
    pub gust_sigma: f64,
    /// Correlation time of the gusts, s (default: 0.5).
    pub gust_tau: f64,
    /// Horizontal force per m/s of wind, N s/m (default: [`WIND_COEFF_XY`] ≈ 5.56e-3, the
    /// Crazyflie's rotor drag at hover).
    pub coeff_xy: f64,
    /// Vertical force per m/s of wind, N s/m (default: [`WIND_COEFF_Z`] ≈ 6.25e-3).
    pub coeff_z: f64,
}

impl Default for WindConfig {
    fn default() -> Self {
        Self {
            speed: 0.0,
            speed_spread: 0.0,
            gust_sigma: 0.0,
            gust_tau: 0.5,
            coeff_xy: WIND_COEFF_XY,
            coeff_z: WIND_COEFF_Z,
        }
    }
}

impl WindConfig {
    fn is_off(&self) -> bool {
        self.speed == 0.0 && self.speed_spread == 0.0 && self.gust_sigma == 0.0
    }
}

/// Observation noise (`[env.perturb.obs_noise]`): Gaussian white noise of standard deviation
/// σ per group on every observation, plus a Gaussian bias per episode. Position noise moves
/// the position the policy believes in, so the goal-relative and obstacle entries are
/// computed from the noisy position too.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ObsNoiseConfig {
    /// Position σ, m (default: 0).
    pub pos: f64,
    /// Roll, pitch, yaw σ, rad (default: 0).
    pub rpy: f64,
    /// Linear velocity σ, m/s (default: 0).
    pub vel: f64,
    /// Angular velocity σ, rad/s (default: 0).
    pub rate: f64,
    /// Per-episode position bias σ, m (default: 0).
    pub bias_pos: f64,
    /// Per-episode attitude bias σ, rad (default: 0).
    pub bias_rpy: f64,
    /// Per-episode velocity bias σ, m/s (default: 0).
    pub bias_vel: f64,
    /// Per-episode angular velocity bias σ, rad/s (default: 0).
    pub bias_rate: f64,
}

impl ObsNoiseConfig {
    fn sigmas(&self) -> [f64; 4] {
        [self.pos, self.rpy, self.vel, self.rate]
    }
    fn bias_sigmas(&self) -> [f64; 4] {
        [self.bias_pos, self.bias_rpy, self.bias_vel, self.bias_rate]
    }
    fn is_off(&self) -> bool {
        *self == Self::default()
    }
}

/// Every perturbation (`[env.perturb]`); the default is all off.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct PerturbConfig {
    /// Rotor dynamics.
    pub motor: MotorConfig,
    /// Control steps between the policy's action and the rotors receiving it; the first
    /// steps of an episode replay the nominal hover command (default: 0).
    pub action_delay: u32,
    /// Upper end of a per-episode delay: with `action_delay_max` > `action_delay`, each
    /// episode draws its delay uniformly from `action_delay..=action_delay_max` control steps;
    /// 0 = every episode has `action_delay` (default: 0).
    pub action_delay_max: u32,
    /// Airframe spread.
    pub airframe: AirframeConfig,
    /// Wind and gusts.
    pub wind: WindConfig,
    /// Observation noise.
    pub obs_noise: ObsNoiseConfig,
}

impl PerturbConfig {
    /// True when every effect is off (the default): nothing is drawn or stored.
    pub fn is_off(&self) -> bool {
        self.motor.sim().is_none()
            && !self.motor.tau_varies()
            && self.action_delay == 0
            && self.action_delay_max == 0
            && self.airframe.is_off()
            && self.wind.is_off()
            && self.obs_noise.is_off()
    }

    /// Checks every field; errors name the key under `env.`.
    pub fn validate(&self) -> Result<(), EnvConfigError> {
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        let m = &self.motor;
        check(
            "perturb.motor.tau",
            m.tau,
            nonneg(m.tau) && m.tau <= 10.0,
            "a time constant in [0, 10] s",
        )?;
        check(
            "perturb.motor.rate_limit",
            m.rate_limit,
            nonneg(m.rate_limit),
            "a finite number >= 0 RPM/s (0 = no limit)",
        )?;
        check(
            "perturb.motor.tau_max",
            m.tau_max,
            m.tau_max == 0.0 || (m.tau_max.is_finite() && m.tau_max >= m.tau && m.tau_max <= 10.0),
            "0 (off) or a time constant in [perturb.motor.tau, 10] s",
        )?;
        check(
            "perturb.action_delay",
            f64::from(self.action_delay),
            self.action_delay <= 100,
            "an integer in 0..=100 control steps",
        )?;
        check(
            "perturb.action_delay_max",
            f64::from(self.action_delay_max),
            self.action_delay_max == 0
                || (self.action_delay_max >= self.action_delay && self.action_delay_max <= 100),
            "0 (off) or an integer in perturb.action_delay..=100 control steps",
        )?;
        let a = &self.airframe;
        let limit = match a.distribution {
            SpreadKind::Uniform => 1.0,
            SpreadKind::Normal => 1.0 / 3.0,
        };
        let keys = [
            (
                "perturb.airframe.mass_scale",
                "perturb.airframe.mass_spread",
            ),
            (
                "perturb.airframe.inertia_scale",
                "perturb.airframe.inertia_spread",
            ),
            ("perturb.airframe.kf_scale", "perturb.airframe.kf_spread"),
            ("perturb.airframe.km_scale", "perturb.airframe.km_spread"),
            ("perturb.airframe.arm_scale", "perturb.airframe.arm_spread"),
        ];
        for ((ks, kw), (_, _, s, w)) in keys.into_iter().zip(a.pairs()) {
            check(
                ks,
                s,
                s.is_finite() && s > 0.0 && s <= 10.0,
                "a factor in (0, 10]",
            )?;
            check(
                kw,
                w,
                nonneg(w) && w < limit,
                "a relative spread >= 0 and < 1 (uniform) or < 1/3 (normal)",
            )?;
        }
        let w = &self.wind;
        check(
            "perturb.wind.speed",
            w.speed,
            nonneg(w.speed),
            "a finite speed >= 0 m/s",
        )?;
        check(
            "perturb.wind.speed_spread",
            w.speed_spread,
            nonneg(w.speed_spread) && w.speed_spread <= w.speed,
            "a finite number >= 0 and <= perturb.wind.speed",
        )?;
        check(
            "perturb.wind.gust_sigma",
            w.gust_sigma,
            nonneg(w.gust_sigma),
            "a finite σ >= 0 m/s",
        )?;
        check(
            "perturb.wind.gust_tau",
            w.gust_tau,
            w.gust_tau.is_finite() && w.gust_tau > 0.0,
            "a finite time > 0 s",
        )?;
        check(
            "perturb.wind.coeff_xy",
            w.coeff_xy,
            nonneg(w.coeff_xy),
            "a finite number >= 0 N s/m",
        )?;
        check(
            "perturb.wind.coeff_z",
            w.coeff_z,
            nonneg(w.coeff_z),
            "a finite number >= 0 N s/m",
        )?;
        let o = &self.obs_noise;
        for (key, v) in [
            ("perturb.obs_noise.pos", o.pos),
            ("perturb.obs_noise.rpy", o.rpy),
            ("perturb.obs_noise.vel", o.vel),
            ("perturb.obs_noise.rate", o.rate),
            ("perturb.obs_noise.bias_pos", o.bias_pos),
            ("perturb.obs_noise.bias_rpy", o.bias_rpy),
            ("perturb.obs_noise.bias_vel", o.bias_vel),
            ("perturb.obs_noise.bias_rate", o.bias_rate),
        ] {
            check(key, v, nonneg(v), "a finite σ >= 0")?;
        }
        Ok(())
    }
}

/// A standard normal sample: Marsaglia and Tsang's ziggurat ("The Ziggurat Method for
/// Generating Random Variables", J. Stat. Softw. 5(8), 2000; their `RNOR` with 128 layers),
/// one `u32` of the stream per sample except in the rare wedge (about 1 in 80) and tail draws.
/// The 32-bit draw sets the layer (its low 7 bits) and the value (all 32), so a sample has
/// 31 bits of resolution: ample for sensor noise and gusts. It replaced `rand_distr`'s f64
/// ziggurat (one `u64` and a 256-layer table per sample; in `perf` of a hovering perturbed
/// environment the 12 noise normals of a step took 49 ns with it and 27 ns in one
/// [`fill_standard_normal`] block), which replaced Box–Muller (two uniforms, a `ln` and a
/// `cos` per sample).
#[inline]
pub fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let hz = rng.next_u32() as i32;
    ziggurat_sample(&ZIGGURAT, rng, hz)
}

/// The sample of a first 32-bit draw `hz`: its layer's rectangle in the common case, else
/// the wedge or tail draws of [`ziggurat_slow`].
#[inline]
fn ziggurat_sample(z: &Ziggurat, rng: &mut ChaCha8Rng, hz: i32) -> f64 {
    let iz = (hz & 127) as usize;
    if hz.unsigned_abs() < z.k[iz] {
        f64::from(hz) * z.w[iz]
    } else {
        ziggurat_slow(rng, hz)
    }
}

/// Fills `out` with [`standard_normal`] samples: the 32-bit draws of each block of up to 16
/// are taken from the stream first, then each is turned into a sample (a draw that
/// falls in a wedge or the tail draws more, after the block). Not the same values as
/// `out.len()` calls of [`standard_normal`]; the same distribution, cheaper per sample.
#[inline]
pub fn fill_standard_normal(rng: &mut ChaCha8Rng, out: &mut [f64]) {
    // The table's initialisation check once per call, not once per sample.
    let z = &*ZIGGURAT;
    // Longer slices go in blocks of 16 (the perturbations never ask for more than 12).
    for out in out.chunks_mut(16) {
        fill_block(z, rng, out);
    }
}

/// [`fill_standard_normal`] of a block whose length is known where it is called (the
/// perturbations' 3 gust and 12 noise samples a step): the same draws, the loops unrolled.
#[inline]
pub(crate) fn fill_standard_normal_n<const N: usize>(rng: &mut ChaCha8Rng, out: &mut [f64; N]) {
    const { assert!(N <= 16, "one block of at most 16") };
    fill_block(&ZIGGURAT, rng, out);
}

/// One block of [`fill_standard_normal`] (`out.len()` ≤ 16).
#[inline(always)]
fn fill_block(z: &Ziggurat, rng: &mut ChaCha8Rng, out: &mut [f64]) {
    let mut bits = [0u32; 16];
    let bits = &mut bits[..out.len()];
    // The words `rng.fill(bits)` would give, in the same order (`fill` goes through the
    // byte-wise `fill_bytes`: a `memcpy` call and a loop over the words, measured at about
    // twice the instructions of these loads). A `u64` of the stream is its next two words,
    // the first in the low half (`BlockRng::next_u64`, across a block boundary too): half
    // the calls.
    let mut pairs = bits.chunks_exact_mut(2);
    for p in pairs.by_ref() {
        let x = rng.next_u64();
        p[0] = x as u32;
        p[1] = (x >> 32) as u32;
    }
    for b in pairs.into_remainder() {
        *b = rng.next_u32();
    }
    for (o, &b) in out.iter_mut().zip(bits.iter()) {
        *o = ziggurat_sample(z, rng, b as i32);
    }
}

/// [`standard_normal`] after a first draw `hz` that missed its layer's rectangle.
#[cold]
fn ziggurat_slow(rng: &mut ChaCha8Rng, mut hz: i32) -> f64 {
    let z = &*ZIGGURAT;
    loop {
        let iz = (hz & 127) as usize;
        let x = f64::from(hz) * z.w[iz];
        if hz.unsigned_abs() < z.k[iz] {
            return x;
        }
        if iz == 0 {
            return ziggurat_tail(rng, hz > 0);
        }
        if z.f[iz] + uniform_open(rng) * (z.f[iz - 1] - z.f[iz]) < (-0.5 * x * x).exp() {
            return x;
        }
        hz = rng.next_u32() as i32;
    }
}

/// The ziggurat's right edge of the base layer, where the tail starts (Marsaglia and Tsang).
const ZIGGURAT_R: f64 = 3.442619855899;
/// Area of each of the 128 layers (Marsaglia and Tsang).
const ZIGGURAT_V: f64 = 9.91256303526217e-3;

/// The ziggurat's tables: `k[i]` the rectangle part of layer `i` as a bound on |hz|, `w[i]`
/// its width per unit of hz, `f[i]` the density at its right edge.
struct Ziggurat {
    k: [u32; 128],
    w: [f64; 128],
    f: [f64; 128],
}

static ZIGGURAT: std::sync::LazyLock<Ziggurat> = std::sync::LazyLock::new(|| {
    let m1 = 2147483648.0;
    let (mut k, mut w, mut f) = ([0u32; 128], [0.0; 128], [0.0; 128]);
    let mut dn = ZIGGURAT_R;
    let mut tn = dn;
    let q = ZIGGURAT_V / (-0.5 * dn * dn).exp();
    k[0] = ((dn / q) * m1) as u32;
    k[1] = 0;
    w[0] = q / m1;
    w[127] = dn / m1;
    f[0] = 1.0;
    f[127] = (-0.5 * dn * dn).exp();
    for i in (1..=126).rev() {
        dn = (-2.0 * (ZIGGURAT_V / dn + (-0.5 * dn * dn).exp()).ln()).sqrt();
        k[i + 1] = ((dn / tn) * m1) as u32;
        tn = dn;
        f[i] = (-0.5 * dn * dn).exp();
        w[i] = dn / m1;
    }
    Ziggurat { k, w, f }
});

/// A sample of the normal tail beyond [`ZIGGURAT_R`] (Marsaglia's method), on the side `positive`.
#[cold]
fn ziggurat_tail(rng: &mut ChaCha8Rng, positive: bool) -> f64 {
    loop {
        let x = -uniform_open(rng).ln() / ZIGGURAT_R;
        let y = -uniform_open(rng).ln();
        if y + y >= x * x {
            return if positive {
                ZIGGURAT_R + x
            } else {
                -ZIGGURAT_R - x
            };
        }
    }
}

/// A uniform sample in the open interval (0, 1) from one `u32`.
#[inline]
fn uniform_open(rng: &mut ChaCha8Rng) -> f64 {
    (f64::from(rng.next_u32()) + 0.5) / 4294967296.0
}

/// Snapshot of a [`Perturber`] (absent from checkpoints when every effect is off).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerturbSnapshot {
    /// The episode's perturbation stream.
    pub rng: RngState,
    /// Airframe factors: mass, inertia, KF, KM, arm.
    pub factors: Vec<f64>,
    /// Mean wind of the episode, m/s.
    pub wind: Vec<f64>,
    /// Current gust, m/s.
    pub gust: Vec<f64>,
    /// Observation bias of the episode (12 kinematic entries).
    pub bias: Vec<f64>,
    /// Bias plus noise of the current observation (12).
    pub offset: Vec<f64>,
    /// Delayed rotor commands, oldest first (4 per step).
    pub delayed: Vec<f64>,
    /// Difficulty the episode started with (absent: 1, the full perturbations).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub difficulty: Option<f64>,
    /// Whether the episode has the action delay, when its difficulty drew it (absent: as
    /// configured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_delay_on: Option<bool>,
    /// The episode's rotor time constant before the difficulty scaling, s, when it is drawn
    /// per episode (`perturb.motor.tau_max`; absent: `perturb.motor.tau`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau: Option<f64>,
    /// How the stream's normal variates are drawn ([`NORMAL_SAMPLER`]; absent: Box–Muller, the
    /// sampler of checkpoints written before 22 December 2026; `"ziggurat"`: `rand_distr`'s
    /// f64 ziggurat, of checkpoints of that day. Neither can be resumed without changing the
    /// rest of their run).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normals: Option<String>,
}

/// The normal sampler of [`standard_normal`], as checkpoints name it.
pub const NORMAL_SAMPLER: &str = "ziggurat32";

/// The per-environment state of the perturbations.
#[derive(Debug, Clone)]
pub struct Perturber {
    cfg: PerturbConfig,
    nominal: DroneParams,
    active: bool,
    airframe: bool,
    wind_on: bool,
    noise: bool,
    /// A rotor model is configured (a fixed or a per-episode time constant, or a rate
    /// limit).
    motor_on: bool,
    /// e^(−dt/τ) and σ √(1 − e^(−2dt/τ)) of the gust process at the control rate (σ scaled
    /// by the episode's difficulty); `gust_root` = √(1 − e^(−2dt/τ)).
    gust_keep: f64,
    gust_kick: f64,
    gust_root: f64,
    /// Difficulty of the current episode, and what it leaves on: the wind force, the
    /// observation noise (with its σ's scaled), the rotor model, the action delay.
    difficulty: f64,
    wind_ep: bool,
    noise_ep: bool,
    noise_sigma: [f64; 4],
    motor_ep: bool,
    delay_ep: bool,
    /// The episode's rotor time constant before the difficulty scaling, s.
    tau_ep: f64,
    rng: ChaCha8Rng,
    factors: [f64; 5],
    wind: [f64; 3],
    gust: [f64; 3],
    bias: [f64; 12],
    offset: [f64; 12],
    /// Ring buffer of delayed commands; `head` is the oldest.
    delayed: Vec<[f64; 4]>,
    head: usize,
}

impl Perturber {
    /// The perturbations of `cfg` (already validated) for the nominal airframe `nominal` at
    /// control rate `ctrl_hz`.
    pub fn new(cfg: &PerturbConfig, nominal: DroneParams, ctrl_hz: u32) -> Self {
        let dt = 1.0 / f64::from(ctrl_hz.max(1));
        let keep = (-dt / cfg.wind.gust_tau).exp();
        let root = (1.0 - keep * keep).sqrt();
        Self {
            cfg: *cfg,
            nominal,
            active: !cfg.is_off(),
            airframe: !cfg.airframe.is_off(),
            wind_on: !cfg.wind.is_off(),
            noise: !cfg.obs_noise.is_off(),
            motor_on: cfg.motor.sim().is_some() || cfg.motor.tau_varies(),
            gust_keep: keep,
            gust_kick: cfg.wind.gust_sigma * root,
            gust_root: root,
            difficulty: 1.0,
            wind_ep: !cfg.wind.is_off(),
            noise_ep: !cfg.obs_noise.is_off(),
            noise_sigma: cfg.obs_noise.sigmas(),
            motor_ep: cfg.motor.sim().is_some(),
            delay_ep: cfg.action_delay > 0,
            tau_ep: cfg.motor.tau,
            rng: ChaCha8Rng::seed_from_u64(0),
            factors: [1.0; 5],
            wind: [0.0; 3],
            gust: [0.0; 3],
            bias: [0.0; 12],
            offset: [0.0; 12],
            delayed: {
                // Room for the longest delay an episode can draw: no allocation per episode.
                let most = cfg.action_delay.max(cfg.action_delay_max) as usize;
                let mut d = Vec::with_capacity(most);
                d.resize(cfg.action_delay as usize, [nominal.hover_rpm(); 4]);
                d
            },
            head: 0,
        }
    }

    /// True if any effect is on.
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// True if the current episode's observations are perturbed.
    pub fn perturbs_observations(&self) -> bool {
        self.noise_ep
    }

    /// Difficulty the current episode started with (1 = the configured perturbations).
    pub fn difficulty(&self) -> f64 {
        self.difficulty
    }

    /// The current episode's rotor time constant before the difficulty scaling, s (the
    /// configured `tau`, or the episode's draw from [`tau`, `tau_max`]).
    pub fn episode_tau(&self) -> f64 {
        self.tau_ep
    }

    /// The current episode's action delay, control steps (0 when its difficulty left the
    /// delay off).
    pub fn episode_delay(&self) -> usize {
        if self.delay_ep {
            self.delayed.len()
        } else {
            0
        }
    }

    /// Whether the current episode has the configured action delay.
    pub fn delays_actions(&self) -> bool {
        self.delay_ep
    }

    /// The airframe factors of the episode: mass, inertia, KF, KM, arm.
    pub fn factors(&self) -> [f64; 5] {
        self.factors
    }

    /// Mean wind of the episode plus the current gust, m/s.
    pub fn wind_velocity(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.wind[i] + self.gust[i])
    }

    /// Bias plus noise of the current observation's 12 kinematic entries.
    pub fn obs_offset(&self) -> &[f64; 12] {
        &self.offset
    }

    fn airframe_params(&self) -> DroneParams {
        let [m, j, kf, km, arm] = self.factors;
        let mut p = self.nominal;
        p.mass *= m;
        p.inertia = p.inertia.map(|x| x * j);
        p.kf *= kf;
        p.km *= km;
        p.arm *= arm;
        p.prop_pos = p.prop_pos.map(|v| v.map(|x| x * arm));
        p
    }

    fn wind_force(&self) -> [f64; 3] {
        let w = self.wind_velocity();
        let c = &self.cfg.wind;
        [c.coeff_xy * w[0], c.coeff_xy * w[1], c.coeff_z * w[2]]
    }

    fn draw_noise(&mut self) {
        if !self.noise_ep {
            return;
        }
        let s = self.noise_sigma;
        let n = &mut self.offset;
        fill_standard_normal_n(&mut self.rng, n);
        for i in 0..12 {
            n[i] = self.bias[i] + s[i / 3] * n[i];
        }
    }

    /// What difficulty `d` leaves on and how strong, for the episode (no draws): the flags,
    /// the scaled noise σ's and gust kick, and the scaled rotor model of `world`.
    fn set_episode_difficulty(&mut self, d: f64, world: &mut World) {
        self.difficulty = d;
        self.wind_ep = self.wind_on && d > 0.0;
        self.noise_ep = self.noise && d > 0.0;
        self.noise_sigma = self.cfg.obs_noise.sigmas().map(|s| s * d);
        self.gust_kick = (self.cfg.wind.gust_sigma * d) * self.gust_root;
        self.apply_motor(d, world);
    }

    /// Sets the rotor model of the episode (time constant `tau_ep`) scaled by difficulty `d`
    /// on `world`: τ·d and rate_limit/d, exactly the configured model at d = 1, none at d = 0.
    fn apply_motor(&mut self, d: f64, world: &mut World) {
        if !self.motor_on {
            return;
        }
        let m = self
            .cfg
            .motor
            .sim_with_tau(self.tau_ep)
            .unwrap_or(MotorParams {
                tau: 0.0,
                rate_limit: f64::INFINITY,
            });
        let scaled = MotorParams {
            tau: m.tau * d,
            rate_limit: m.rate_limit / d,
        };
        self.motor_ep = scaled.is_active();
        world
            .set_motor(Some(scaled))
            .expect("a validated rotor model scaled by a difficulty in [0, 1] is valid");
    }

    /// Starts an episode at difficulty `difficulty` ∈ [0, 1] (1: the configured
    /// perturbations; see the module docs for the scaling): draws the airframe, wind and
    /// biases from `episode_seed` and applies them to drone 0 of `world` (already reset);
    /// draws the first observation's noise, then (only when `difficulty` < 1 and an action
    /// delay is configured) whether the episode has the delay.
    pub fn reset(&mut self, episode_seed: u64, difficulty: f64, world: &mut World) {
        if !self.active {
            return;
        }
        let d = difficulty;
        self.tau_ep = self.cfg.motor.tau;
        self.set_episode_difficulty(d, world);
        self.rng = ChaCha8Rng::seed_from_u64(episode_seed);
        self.rng.set_stream(STREAM_PERTURB);
        if self.airframe {
            let a = self.cfg.airframe;
            for (f, (_, _, scale, spread)) in self.factors.iter_mut().zip(a.pairs()) {
                let u = match a.distribution {
                    SpreadKind::Uniform => 2.0 * self.rng.random::<f64>() - 1.0,
                    SpreadKind::Normal => standard_normal(&mut self.rng).clamp(-3.0, 3.0),
                };
                *f = scale * (1.0 + (spread * d) * u);
            }
            world.set_params(self.airframe_params());
        }
        if self.wind_on {
            let w = self.cfg.wind;
            let speed = w.speed * d + (w.speed_spread * d) * (2.0 * self.rng.random::<f64>() - 1.0);
            let az = 2.0 * std::f64::consts::PI * self.rng.random::<f64>();
            self.wind = [speed * az.cos(), speed * az.sin(), 0.0];
            for g in self.gust.iter_mut() {
                *g = (w.gust_sigma * d) * standard_normal(&mut self.rng);
            }
            if !self.wind_ep {
                self.wind = [0.0; 3];
                self.gust = [0.0; 3];
            }
            world.set_external_force(0, self.wind_ep.then(|| self.wind_force()));
        }
        if self.noise {
            let b = self.cfg.obs_noise.bias_sigmas();
            for i in 0..12 {
                self.bias[i] = (b[i / 3] * d) * standard_normal(&mut self.rng);
            }
            if !self.noise_ep {
                self.bias = [0.0; 12];
                self.offset = [0.0; 12];
            }
        }
        self.delayed.fill([self.nominal.hover_rpm(); 4]);
        self.head = 0;
        self.draw_noise();
        // Per-episode latency (drawn only when a range is configured, after every other
        // draw, so configurations without one draw exactly as before).
        if self.cfg.motor.tau_varies() {
            let (lo, hi) = (self.cfg.motor.tau, self.cfg.motor.tau_max);
            self.tau_ep = lo + (hi - lo) * self.rng.random::<f64>();
            self.apply_motor(d, world);
        }
        if self.cfg.action_delay_max > self.cfg.action_delay {
            let k = self
                .rng
                .random_range(self.cfg.action_delay..=self.cfg.action_delay_max);
            self.delayed.clear();
            self.delayed
                .resize(k as usize, [self.nominal.hover_rpm(); 4]);
        }
        self.delay_ep = !self.delayed.is_empty() && (d >= 1.0 || self.rng.random::<f64>() < d);
        if self.motor_ep {
            // The rotors already spin at the (nominal) hover command: a drone that starts in
            // the air does not start with its motors stopped.
            let mut s = *world.drone(0);
            s.last_rpm = [self.nominal.hover_rpm(); 4];
            world.set_drone(0, s);
        }
    }

    /// Before the physics of a step: advances the gusts (setting the wind force of drone 0)
    /// and returns the rotor command that reaches the rotors now (`rpm` delayed).
    #[inline]
    pub fn command(&mut self, rpm: [f64; 4], world: &mut World) -> [f64; 4] {
        if !self.active {
            return rpm;
        }
        if self.wind_ep {
            if self.cfg.wind.gust_sigma > 0.0 {
                let mut n = [0.0; 3];
                fill_standard_normal_n(&mut self.rng, &mut n);
                for i in 0..3 {
                    self.gust[i] = self.gust[i] * self.gust_keep + self.gust_kick * n[i];
                }
            }
            world.set_external_force(0, Some(self.wind_force()));
        }
        if !self.delay_ep {
            return rpm;
        }
        let out = std::mem::replace(&mut self.delayed[self.head], rpm);
        // The ring's next slot without a division (`%` by a length known only at run time).
        self.head += 1;
        if self.head == self.delayed.len() {
            self.head = 0;
        }
        out
    }

    /// After the physics of a step: draws the noise of the next observation.
    #[inline]
    pub fn after_step(&mut self) {
        if self.active {
            self.draw_noise();
        }
    }

    /// The state and Euler angles as the policy observes them (bias and noise added).
    pub fn observe(&self, st: &DroneState, rpy: [f64; 3]) -> (DroneState, [f64; 3]) {
        let o = &self.offset;
        let mut s = *st;
        let mut r = rpy;
        for i in 0..3 {
            s.pos[i] += o[i];
            r[i] += o[3 + i];
            s.vel[i] += o[6 + i];
            s.ang_vel[i] += o[9 + i];
        }
        (s, r)
    }

    /// Checkpoint state; `None` when every effect is off.
    pub fn snapshot(&self) -> Option<PerturbSnapshot> {
        if !self.active {
            return None;
        }
        let n = self.delayed.len();
        Some(PerturbSnapshot {
            rng: RngState::capture(&self.rng),
            factors: self.factors.to_vec(),
            wind: self.wind.to_vec(),
            gust: self.gust.to_vec(),
            bias: self.bias.to_vec(),
            offset: self.offset.to_vec(),
            delayed: (0..n)
                .flat_map(|k| self.delayed[(self.head + k) % n])
                .collect(),
            difficulty: (self.difficulty != 1.0).then_some(self.difficulty),
            action_delay_on: (self.difficulty < 1.0 && n > 0).then_some(self.delay_ep),
            tau: self.cfg.motor.tau_varies().then_some(self.tau_ep),
            normals: Some(NORMAL_SAMPLER.into()),
        })
    }

    /// Whether an episode can have a delay of `steps` control steps.
    fn delay_len_ok(&self, steps: usize) -> bool {
        let (lo, hi) = (
            self.cfg.action_delay as usize,
            self.cfg.action_delay_max as usize,
        );
        steps == lo || (hi > lo && (lo..=hi).contains(&steps))
    }

    /// Restores a [`Perturber::snapshot`] and applies the airframe and wind to `world`.
    pub fn restore(
        &mut self,
        snap: Option<&PerturbSnapshot>,
        world: &mut World,
    ) -> Result<(), String> {
        let snap = match (self.active, snap) {
            (false, None) => return Ok(()),
            (true, Some(s)) => s,
            (false, Some(_)) => {
                return Err("the snapshot has perturbation state but env.perturb is off".into())
            }
            (true, None) => {
                return Err("the snapshot has no perturbation state but env.perturb is on".into())
            }
        };
        if snap.factors.len() != 5
            || snap.wind.len() != 3
            || snap.gust.len() != 3
            || snap.bias.len() != 12
            || snap.offset.len() != 12
            || snap.delayed.len() % 4 != 0
            || !self.delay_len_ok(snap.delayed.len() / 4)
            || snap.tau.is_some() != self.cfg.motor.tau_varies()
        {
            return Err("the perturbation snapshot does not match env.perturb".into());
        }
        if snap.normals.as_deref() != Some(NORMAL_SAMPLER) {
            return Err(format!(
                "the perturbation snapshot's normal variates were drawn by {} (expected \"{NORMAL_SAMPLER}\"): \
                 a checkpoint of an older cppo (Box–Muller until 22 December 2026, then \
                 \"ziggurat\", rand_distr's, that day), resume it with that version or retrain",
                snap.normals.as_deref().map_or("Box–Muller".to_string(), |n| format!("\"{n}\""))
            ));
        }
        let d = snap.difficulty.unwrap_or(1.0);
        let delay_steps = snap.delayed.len() / 4;
        if !(0.0..=1.0).contains(&d)
            || (snap.action_delay_on.is_some() != (d < 1.0 && delay_steps > 0))
        {
            return Err("the perturbation snapshot's difficulty does not match env.perturb".into());
        }
        self.delayed.clear();
        self.delayed
            .resize(snap.delayed.len() / 4, [self.nominal.hover_rpm(); 4]);
        self.tau_ep = snap.tau.unwrap_or(self.cfg.motor.tau);
        self.set_episode_difficulty(d, world);
        self.delay_ep = snap.action_delay_on.unwrap_or(!self.delayed.is_empty());
        self.rng = snap.rng.restore()?;
        self.factors.copy_from_slice(&snap.factors);
        self.wind.copy_from_slice(&snap.wind);
        self.gust.copy_from_slice(&snap.gust);
        self.bias.copy_from_slice(&snap.bias);
        self.offset.copy_from_slice(&snap.offset);
        for (d, c) in self.delayed.iter_mut().zip(snap.delayed.chunks_exact(4)) {
            d.copy_from_slice(c);
        }
        self.head = 0;
        if self.airframe {
            world.set_params(self.airframe_params());
        }
        if self.wind_on {
            world.set_external_force(0, self.wind_ep.then(|| self.wind_force()));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// [`fill_standard_normal`] as it was written first: the words through `Rng::fill`.
    fn fill_through_fill_bytes(rng: &mut ChaCha8Rng, out: &mut [f64]) {
        for out in out.chunks_mut(16) {
            let mut bits = [0u32; 16];
            let bits = &mut bits[..out.len()];
            rng.fill(bits);
            for (o, &b) in out.iter_mut().zip(bits.iter()) {
                *o = ziggurat_sample(&ZIGGURAT, rng, b as i32);
            }
        }
    }

    /// The word loads of `fill_standard_normal` read the stream exactly as `fill` does: the
    /// same samples and the same stream position after blocks of every length the
    /// perturbations use and odd ones, across ChaCha's 64-word block boundaries at every
    /// offset (odd lengths shift the pairs of `next_u64` by one word).
    #[test]
    fn the_block_sampler_reads_the_stream_as_fill_does() {
        let mut a = ChaCha8Rng::seed_from_u64(11);
        a.set_stream(STREAM_PERTURB);
        let mut b = a.clone();
        let lengths = [12, 3, 1, 5, 16, 2, 7, 12, 20, 3];
        let (mut x, mut y) = ([0.0; 20], [0.0; 20]);
        for i in 0..20_000 {
            let n = lengths[i % lengths.len()];
            fill_standard_normal(&mut a, &mut x[..n]);
            fill_through_fill_bytes(&mut b, &mut y[..n]);
            assert_eq!(x[..n], y[..n], "block {i} of {n}");
        }
        assert_eq!(a.get_word_pos(), b.get_word_pos());
        assert_eq!(a.next_u32(), b.next_u32());
    }

    /// The fixed-length blocks of the per-step draws (3 gust and 12 noise normals) are the
    /// slice sampler's values and leave the stream where it does, wedge and tail draws
    /// included (20 000 blocks of 15 normals reach them thousands of times).
    #[test]
    fn fixed_length_blocks_are_the_slice_blocks() {
        let mut a = ChaCha8Rng::seed_from_u64(11);
        a.set_stream(STREAM_PERTURB);
        let mut b = a.clone();
        let (mut g, mut n) = ([0.0; 3], [0.0; 12]);
        let mut y = [0.0; 12];
        for i in 0..20_000 {
            fill_standard_normal_n(&mut a, &mut g);
            fill_standard_normal(&mut b, &mut y[..3]);
            assert_eq!(g[..], y[..3], "gust block {i}");
            fill_standard_normal_n(&mut a, &mut n);
            fill_standard_normal(&mut b, &mut y);
            assert_eq!(n, y, "noise block {i}");
        }
        assert_eq!(a.get_word_pos(), b.get_word_pos());
    }
}

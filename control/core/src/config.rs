//! Controller parameters, their defaults and their validation.
//!
//! Every field has a default (see each `Default` impl); a scenario or config file may set any subset
//! (`#[serde(default)]`), unknown keys are rejected. [`ControllerConfig::validate`] names the first
//! bad parameter by its dotted key, e.g. `admittance.linear_mass`.

use serde::{Deserialize, Serialize};

/// Which supervision runs on top of the nominal admittance controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Policy {
    /// No supervision: the admittance output is applied as is (the paper's dashed "nominal" lines).
    Nominal,
    /// Classical invariance switching, paper eq. (20): corrective while `h_i >= 0` and the nominal
    /// input would increase `h_i`.
    Classical,
    /// Modified switching, paper eq. (21): once corrective, return to nominal only when the
    /// nominal input points inward, is changing inward, and is within `supervisor.epsilon` of the
    /// corrective input (or the state is inside and the nominal input points inward).
    Modified,
    /// Smooth control-barrier form (this crate's own): `dh_i/dt <= -alpha * h_i` is imposed on
    /// every constraint at every cycle (with a wheel lag, its second-order form) and solved as a
    /// minimum-change problem, so there is no hard switch; `alpha` is `supervisor.barrier_rate`.
    ///
    /// The default: over the robustness sweep (`docs/simulation.md`) it kept the band as well as
    /// the modified policy, never left it by more than 1.5 mm, and never stepped the command
    /// by more than a fifth of what the modified policy's switch into correction does.
    #[default]
    Barrier,
}

/// What the controller does when the active constraints cannot all be met at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ConflictResponse {
    /// Apply the priority-resolved correction only for this cycle's report and command a
    /// controlled stop (decelerate at `limits.stop_deceleration`). The default: a constraint we
    /// cannot keep means we no longer know the user is safe.
    #[default]
    ControlledStop,
    /// Apply the priority-resolved correction (higher-priority constraints kept, conflicting lower
    /// ones dropped) and keep moving. Only for experiments.
    BestEffort,
}

/// Virtual mass-damper parameters of the admittance (paper eqs. 16-17), per user.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdmittanceConfig {
    /// Virtual mass along the heading `M_d,rxr` \[kg\]; allowed 10..=30.
    pub linear_mass: f64,
    /// Virtual damping along the heading `D_d,rxr` \[N s/m\]; allowed 20..=40.
    pub linear_damping: f64,
    /// Virtual rotational inertia about the vertical axis `M_d,z` \[kg m^2\]; allowed 2..=5.
    pub angular_inertia: f64,
    /// Virtual rotational damping `D_d,theta` \[N m s/rad\]; allowed 5..=20.
    pub angular_damping: f64,
}

impl Default for AdmittanceConfig {
    fn default() -> Self {
        Self {
            linear_mass: 20.0,
            linear_damping: 40.0,
            angular_inertia: 3.0,
            angular_damping: 10.0,
        }
    }
}

/// Allowed ranges of the admittance parameters (the per-user tuning envelope).
pub mod admittance_ranges {
    /// Virtual mass \[kg\].
    pub const LINEAR_MASS: (f64, f64) = (10.0, 30.0);
    /// Virtual damping \[N s/m\].
    pub const LINEAR_DAMPING: (f64, f64) = (20.0, 40.0);
    /// Rotational inertia \[kg m^2\].
    pub const ANGULAR_INERTIA: (f64, f64) = (2.0, 5.0);
    /// Rotational damping \[N m s/rad\].
    pub const ANGULAR_DAMPING: (f64, f64) = (5.0, 20.0);
}

/// Motion limits applied after the admittance (with anti-windup) and to the final command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionLimits {
    /// Largest forward or backward speed \[m/s\].
    pub max_speed: f64,
    /// Largest linear acceleration of the nominal (admittance) velocity \[m/s^2\].
    pub max_acceleration: f64,
    /// Largest yaw rate \[rad/s\].
    pub max_yaw_rate: f64,
    /// Largest yaw acceleration of the nominal velocity \[rad/s^2\].
    pub max_yaw_acceleration: f64,
    /// Linear deceleration during a controlled stop \[m/s^2\].
    pub stop_deceleration: f64,
    /// Yaw deceleration during a controlled stop \[rad/s^2\].
    pub stop_yaw_deceleration: f64,
}

impl Default for MotionLimits {
    fn default() -> Self {
        Self {
            max_speed: 0.5,
            max_acceleration: 1.0,
            max_yaw_rate: 1.0,
            max_yaw_acceleration: 2.0,
            stop_deceleration: 1.0,
            stop_yaw_deceleration: 2.0,
        }
    }
}

/// Differential-drive geometry (paper eq. 15) and wheel speed limit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriveGeometry {
    /// Radius of the driven wheels \[m\].
    pub wheel_radius: f64,
    /// Distance between the two driven wheels' contact points \[m\].
    pub track_width: f64,
    /// Largest wheel angular speed \[rad/s\]; exceeded commands are scaled down on both wheels
    /// together so the path curvature is kept.
    pub max_wheel_speed: f64,
    /// Time constant of the drives' velocity loops \[s\]: each wheel answers a velocity command
    /// as a first-order lag with it. The supervisor models it, so the distance constraints get
    /// their true relative degree 2 with respect to the command (the measured wheel velocities
    /// are state). 0 means wheels that follow the command at once (relative degree 1, the
    /// paper's eq. 19 rows). The default is identified from the drive emulator's step response
    /// (`rollator-sim`'s `identify` module).
    pub velocity_time_constant: f64,
}

impl Default for DriveGeometry {
    fn default() -> Self {
        Self {
            wheel_radius: 0.1,
            track_width: 0.5,
            max_wheel_speed: 6.0,
            // Identified from the drive emulator's velocity loop (its default 24 V DC motor
            // under PI control, half a loaded rollator on the wheel): 24-29 ms for steps of a
            // walker's speeds (rollator-sim's `wheel_identification` test).
            velocity_time_constant: 0.026,
        }
    }
}

/// Human-robot distance bounds (paper eq. 19).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DistanceLimits {
    /// Smallest safe distance `d_min` \[m\] (collision constraint h2).
    pub d_min: f64,
    /// Largest safe distance `d_max` \[m\] (forward-fall constraint h1).
    pub d_max: f64,
}

impl Default for DistanceLimits {
    fn default() -> Self {
        Self {
            d_min: 0.1,
            d_max: 0.8,
        }
    }
}

/// Feet estimation (latency compensation, filtering) and the paper's Butterworth filters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorConfig {
    /// Cutoff of the third-order Butterworth low-pass filters (paper Sec. III-F) of the measured
    /// output rate and of the nominal input's rate of change (eq. 21) \[rad/s\].
    pub cutoff: f64,
    /// A feet measurement whose stamp is older than this, or whose sequence has not changed for
    /// this long, is stale: the supervised policies then command a controlled stop \[s\]. Must
    /// cover the sensor's period plus its latency (0.1 s: 120 Hz; a 10 Hz laser needs ~0.25 s).
    pub feet_timeout: f64,
    /// Standard deviation of one feet measurement along each axis \[m\] (the tracker's noise).
    pub measurement_noise: f64,
    /// White-acceleration spectral density of the feet midpoint while the user walks or stands
    /// steadily (the feet filter's steady model) \[m^2/s^3\]: small values average the noise
    /// over longer.
    pub process_noise: f64,
    /// Spectral density of the feet filter's manoeuvring model, which takes over while the user
    /// changes their motion (stops dead, starts off) \[m^2/s^3\].
    pub maneuver_process_noise: f64,
    /// The distance bounds are tightened by this many standard deviations of the feet estimate
    /// (0: use the estimate as if exact).
    pub confidence: f64,
    /// Each measurement's correction of the feet estimate is handed to the controller over
    /// this many measurement spacings (the measured average), so the feet it sees move
    /// continuously instead of jumping at every scan; 0: at once. Default 0.5: the smooth
    /// policy's largest velocity step at a 10 Hz laser falls from 0.21 to 0.03 m/s, and the
    /// classical policy, which has no margin for the correction not yet shown, stays within
    /// the band's 5 mm (a whole spacing took it to 5.1 mm in the forward fall at 40 Hz;
    /// `docs/simulation.md`).
    pub correction_blend: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            cutoff: 15.0,
            feet_timeout: 0.1,
            measurement_noise: 0.005,
            process_noise: 0.01,
            maneuver_process_noise: 0.3,
            confidence: 2.0,
            correction_blend: 0.5,
        }
    }
}

/// Invariance supervisor parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorConfig {
    /// `epsilon` of eq. (21): largest `|u_nom - u_corr|` (Euclidean, in (m/s, rad/s)) at which the
    /// modified policy hands back to the nominal controller.
    pub epsilon: f64,
    /// `alpha` of the barrier policy \[1/s\]: `dh_i/dt <= -alpha * h_i` for relative degree 1.
    /// For relative degree 2 the barrier is of second order, `Phi_i = dh_i/dt + 2 alpha h_i`
    /// held by `dPhi_i/dt <= -2 alpha Phi_i`: critically damped, and on a steady approach the
    /// same `dh_i/dt ~ -alpha h_i` (the two stages in series), so the robot is slowed as far
    /// before the bound as without the wheel model.
    pub barrier_rate: f64,
    /// `k` of the switching policies' corrective target `dh_i/dt = -k max(h_i, 0)` for
    /// relative degree 1 (no wheel lag configured) \[1/s\]: holds the state on the boundary and
    /// brings a sampled-time overshoot back inside (paper Sec. II-A: "keep the system on the
    /// boundary ... or bring the states again inside").
    pub recovery_rate: f64,
    /// `lambda` of the switching policies' invariance function for relative degree 2,
    /// `Phi_i = dh_i/dt + lambda h_i` \[1/s\]: the invariant set `Phi_i <= 0` keeps `h_i <= 0`,
    /// and on its boundary the approach to the bound slows with time constant `1 / lambda`.
    pub braking_rate: f64,
    /// `beta` of the switching policies' corrective target for relative degree 2,
    /// `dPhi_i/dt = -beta max(Phi_i, 0)` \[1/s\]: how fast an overshoot of the invariant set
    /// is taken back. Left out (`None`), it is [`RESPONSE_PER_TIME_CONSTANT`] divided by
    /// `drive.velocity_time_constant` (40/s for 30 ms wheels): faster than the wheels can
    /// follow only asks for commands beyond the speed limit.
    pub response_rate: Option<f64>,
    /// Weights `(w_v, w_omega)` of the minimum-change cost `w_v dv^2 + w_omega domega^2`
    /// (weighted pseudoinverse; `(1, 1)` is the plain pseudoinverse of eq. 13).
    pub input_weights: [f64; 2],
    /// Slack allowed when checking that a correction satisfies its constraints, relative to the
    /// constraint's scale.
    pub feasibility_tolerance: f64,
    /// What happens when the active constraints conflict.
    pub conflict_response: ConflictResponse,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            epsilon: 0.01,
            barrier_rate: 4.0,
            recovery_rate: 2.0,
            braking_rate: 10.0,
            response_rate: None,
            input_weights: [1.0, 1.0],
            feasibility_tolerance: 1e-9,
            conflict_response: ConflictResponse::ControlledStop,
        }
    }
}

/// `beta * tau` of the switching policies when `supervisor.response_rate` is left out: an
/// overshoot of the invariant set is taken back within about one wheel time constant.
pub const RESPONSE_PER_TIME_CONSTANT: f64 = 1.2;

impl SupervisorConfig {
    /// The switching policies' `beta` for wheels of time constant `tau` \[1/s\] (`tau > 0`).
    pub fn response_rate_for(&self, tau: f64) -> f64 {
        self.response_rate
            .unwrap_or(RESPONSE_PER_TIME_CONSTANT / tau)
    }
}

/// All controller parameters. `ControllerConfig::default()` is a working configuration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    /// Nominal control period \[s\] (default 0.001, 1 kHz); the filters are designed for it.
    pub control_period: f64,
    /// A cycle whose `dt` exceeds this is a missed deadline: controlled stop for that cycle \[s\].
    pub max_time_step: f64,
    /// Supervision policy.
    pub policy: Policy,
    /// Admittance (nominal controller).
    pub admittance: AdmittanceConfig,
    /// Speed and acceleration limits.
    pub limits: MotionLimits,
    /// Wheel geometry.
    pub drive: DriveGeometry,
    /// Distance constraints.
    pub distance: DistanceLimits,
    /// Human velocity estimation.
    pub estimator: EstimatorConfig,
    /// Invariance supervisor.
    pub supervisor: SupervisorConfig,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self::new()
    }
}

impl ControllerConfig {
    /// The default configuration (same as `Default::default()`).
    pub fn new() -> Self {
        Self {
            control_period: 0.001,
            max_time_step: 0.01,
            policy: Policy::default(),
            admittance: AdmittanceConfig::default(),
            limits: MotionLimits::default(),
            drive: DriveGeometry::default(),
            distance: DistanceLimits::default(),
            estimator: EstimatorConfig::default(),
            supervisor: SupervisorConfig::default(),
        }
    }

    /// Checks every parameter; the error names the first bad one by its dotted key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        use admittance_ranges as r;
        positive("control_period", self.control_period)?;
        positive("max_time_step", self.max_time_step)?;
        if self.max_time_step < self.control_period {
            return Err(ConfigError::new(
                "max_time_step",
                self.max_time_step,
                "must be at least control_period",
            ));
        }
        let a = &self.admittance;
        in_range("admittance.linear_mass", a.linear_mass, r::LINEAR_MASS)?;
        in_range(
            "admittance.linear_damping",
            a.linear_damping,
            r::LINEAR_DAMPING,
        )?;
        in_range(
            "admittance.angular_inertia",
            a.angular_inertia,
            r::ANGULAR_INERTIA,
        )?;
        in_range(
            "admittance.angular_damping",
            a.angular_damping,
            r::ANGULAR_DAMPING,
        )?;
        let l = &self.limits;
        positive("limits.max_speed", l.max_speed)?;
        positive("limits.max_acceleration", l.max_acceleration)?;
        positive("limits.max_yaw_rate", l.max_yaw_rate)?;
        positive("limits.max_yaw_acceleration", l.max_yaw_acceleration)?;
        positive("limits.stop_deceleration", l.stop_deceleration)?;
        positive("limits.stop_yaw_deceleration", l.stop_yaw_deceleration)?;
        let g = &self.drive;
        positive("drive.wheel_radius", g.wheel_radius)?;
        positive("drive.track_width", g.track_width)?;
        positive("drive.max_wheel_speed", g.max_wheel_speed)?;
        non_negative("drive.velocity_time_constant", g.velocity_time_constant)?;
        let d = &self.distance;
        positive("distance.d_min", d.d_min)?;
        positive("distance.d_max", d.d_max)?;
        if d.d_max <= d.d_min {
            return Err(ConfigError::new(
                "distance.d_max",
                d.d_max,
                "must be greater than distance.d_min",
            ));
        }
        let e = &self.estimator;
        positive("estimator.cutoff", e.cutoff)?;
        // The bilinear transform maps the cutoff below Nyquist only.
        let nyquist = std::f64::consts::PI / self.control_period;
        if e.cutoff >= 0.5 * nyquist {
            return Err(ConfigError::new(
                "estimator.cutoff",
                e.cutoff,
                "must be below half the Nyquist rate pi/control_period",
            ));
        }
        positive("estimator.feet_timeout", e.feet_timeout)?;
        positive("estimator.measurement_noise", e.measurement_noise)?;
        positive("estimator.process_noise", e.process_noise)?;
        positive("estimator.maneuver_process_noise", e.maneuver_process_noise)?;
        non_negative("estimator.confidence", e.confidence)?;
        non_negative("estimator.correction_blend", e.correction_blend)?;
        let s = &self.supervisor;
        positive("supervisor.epsilon", s.epsilon)?;
        positive("supervisor.barrier_rate", s.barrier_rate)?;
        positive("supervisor.recovery_rate", s.recovery_rate)?;
        positive("supervisor.braking_rate", s.braking_rate)?;
        if let Some(rate) = s.response_rate {
            positive("supervisor.response_rate", rate)?;
        }
        positive("supervisor.input_weights[0]", s.input_weights[0])?;
        positive("supervisor.input_weights[1]", s.input_weights[1])?;
        if !(s.feasibility_tolerance.is_finite() && s.feasibility_tolerance >= 0.0) {
            return Err(ConfigError::new(
                "supervisor.feasibility_tolerance",
                s.feasibility_tolerance,
                "must be finite and not negative",
            ));
        }
        Ok(())
    }
}

fn positive(parameter: &'static str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(
            parameter,
            value,
            "must be finite and greater than zero",
        ))
    }
}

fn non_negative(parameter: &'static str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(
            parameter,
            value,
            "must be finite and not negative",
        ))
    }
}

fn in_range(parameter: &'static str, value: f64, (lo, hi): (f64, f64)) -> Result<(), ConfigError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(ConfigError {
            parameter,
            value,
            reason: format!("must lie in {lo}..={hi}").into(),
        })
    }
}

/// A controller parameter is out of its allowed range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid controller parameter `{parameter}` = {value}: {reason}")]
pub struct ConfigError {
    /// Dotted key of the parameter, e.g. `admittance.linear_mass`.
    pub parameter: &'static str,
    /// The rejected value.
    pub value: f64,
    /// Why it was rejected.
    pub reason: std::borrow::Cow<'static, str>,
}

impl ConfigError {
    fn new(parameter: &'static str, value: f64, reason: &'static str) -> Self {
        Self {
            parameter,
            value,
            reason: reason.into(),
        }
    }
}

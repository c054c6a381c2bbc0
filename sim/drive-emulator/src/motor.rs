//! The physical side of the emulated drive: a brushed DC motor with gearbox and wheel, under a
//! cascaded PI velocity loop and PI current loop, integrated with a small fixed step.
//!
//! Equations (motor side, SI units):
//!
//! ```text
//! L di/dt = u - R i - k_e w             armature, u clamped to +-U_bus
//! J dw/dt = k_t i - b w - T_c sgn(w) - T_load / N
//! ```
//!
//! with `J` the rotor inertia plus everything behind the gearbox reflected through `1/N^2`. The
//! current equation is integrated exactly over one step (the back-EMF and voltage held), so the
//! sub-millisecond electrical time constant stays stable; the mechanics use semi-implicit Euler
//! with a stiction rule (the shaft stays at rest while the drive torque is below `T_c`).
//!
//! The velocity loop (PI, output = current reference clamped to the current limit, integrator
//! frozen while clamped) and the current loop (PI with back-EMF feed-forward, output clamped to
//! the bus voltage) run at every step, as a drive's inner loops run at the PWM rate. While the
//! drive runs a ramp of its own profile generator (quick stop, fault reaction, halt, profile
//! velocity) the velocity loop gets the ramp's acceleration as a current feed-forward
//! (`J a / k_t`), as servo drives do for their own profiles: without it the PI loop lags the
//! start of a ramp and then catches up, decelerating the wheel ~12 % harder than the ramp.
//!
//! A spring-applied holding brake on the motor shaft ([`MotorParams::brake_torque`]) acts as
//! extra Coulomb friction while engaged; the drive engages it when its power stage is off.

use std::f64::consts::PI;

/// Mechanical, electrical and control parameters of one wheel drive.
///
/// [`MotorParams::default`] is a typical 24 V, ~100-150 W graphite-brushed DC motor with a
/// ~1:30 planetary gearbox, a 500-line encoder read x4 and a 0.1 m wheel carrying half of a
/// loaded active rollator. Electrical figures are those of a maxon RE 40 24 V winding
/// (catalogue values: R 0.299 ohm, L 0.082 mH, k_t 30.2 mNm/A, rotor 142 g cm^2, nominal
/// current ~5.8 A; recalled from the maxon catalogue, treat as typical rather than exact); the
/// rest are engineering estimates stated next to each field.
#[derive(Debug, Clone, PartialEq)]
pub struct MotorParams {
    /// Supply (DC link) voltage, V. 24 V battery.
    pub bus_voltage: f64,
    /// Armature (terminal) resistance, ohm.
    pub armature_resistance: f64,
    /// Armature inductance, H.
    pub armature_inductance: f64,
    /// Torque constant k_t, N m / A (equal to the back-EMF constant k_e in V s / rad).
    pub torque_constant: f64,
    /// Rotor inertia, kg m^2.
    pub rotor_inertia: f64,
    /// Gearbox inertia seen at the motor shaft, kg m^2 (typical planetary head: ~1 g cm^2).
    pub gearbox_inertia: f64,
    /// Gear ratio N (motor turns per wheel turn).
    pub gear_ratio: f64,
    /// Wheel radius, m.
    pub wheel_radius: f64,
    /// Wheel inertia about its axle, kg m^2 (0.2 m, ~0.5 kg wheel: ~2.5e-3).
    pub wheel_inertia: f64,
    /// Mass carried by this wheel, kg, seen as `m r^2` at the axle (half of a ~20 kg active
    /// rollator: 10 kg). Set 0 for a wheel turning in the air.
    pub carried_mass: f64,
    /// Viscous friction at the motor shaft, N m s / rad (bearings, brushes, gearbox churning).
    pub viscous_friction: f64,
    /// Coulomb friction at the motor shaft, N m: motor no-load torque (~4 mNm) plus gearbox
    /// losses and the wheel's rolling resistance (c_rr 0.01 x 98 N x 0.1 m / 30 ~ 3.3 mNm).
    pub coulomb_friction: f64,
    /// Drive current limit, A (peak current of a small 24 V servo amplifier).
    pub current_limit: f64,
    /// Rated (nominal continuous) current, A; 0x6078 is in per mille of it.
    pub rated_current: f64,
    /// Encoder counts per motor revolution after quadrature (500 lines x 4).
    pub counts_per_motor_rev: u32,
    /// Velocity loop proportional gain, A per rad/s at the motor shaft.
    pub velocity_kp: f64,
    /// Velocity loop integral gain, A per rad.
    pub velocity_ki: f64,
    /// Current loop bandwidth, rad/s (gains follow as L w_c and R w_c).
    pub current_loop_bandwidth: f64,
    /// Holding brake torque at the motor shaft, N m (0: no brake). Spring-applied, engaged
    /// whenever the power stage is off (a fault, disabled, power lost). Sized to hold, not to
    /// lock: 0.1 N m is 3 N m at the wheel, 30 N at each rim, so the brakes hold the rollator
    /// against 60 N at the handles and stop a rolling one whose drives lost power at about
    /// 2.6 m/s^2 (this wheel's share of the mass, no push), below the quick stop's 3.14 m/s^2:
    /// a brake that locks the wheels at walking speed would throw a frail user forward.
    pub brake_torque: f64,
    /// Time from the power stage going off to the brake holding, s (the armature releasing the
    /// spring: ~10-30 ms for small motor brakes). The wheel coasts meanwhile.
    pub brake_engage_time: f64,
    /// Integration step, s. Also the rate of both control loops.
    pub step: f64,
}

impl Default for MotorParams {
    fn default() -> Self {
        let mut p = MotorParams {
            bus_voltage: 24.0,
            armature_resistance: 0.299,
            armature_inductance: 0.082e-3,
            torque_constant: 30.2e-3,
            rotor_inertia: 142e-7,
            gearbox_inertia: 1.0e-7,
            gear_ratio: 30.0,
            wheel_radius: 0.1,
            wheel_inertia: 2.5e-3,
            carried_mass: 10.0,
            viscous_friction: 2.0e-6,
            coulomb_friction: 9.0e-3,
            current_limit: 10.0,
            rated_current: 5.8,
            counts_per_motor_rev: 2000,
            velocity_kp: 0.0,
            velocity_ki: 0.0,
            current_loop_bandwidth: 2.0 * PI * 500.0,
            brake_torque: 0.1,
            brake_engage_time: 0.02,
            step: 50e-6,
        };
        p.tune_velocity_loop(40.0);
        p
    }
}

impl MotorParams {
    /// Total inertia at the motor shaft, kg m^2: rotor + gearbox + (wheel + m r^2) / N^2.
    pub fn total_inertia(&self) -> f64 {
        self.rotor_inertia
            + self.gearbox_inertia
            + (self.wheel_inertia + self.carried_mass * self.wheel_radius * self.wheel_radius)
                / (self.gear_ratio * self.gear_ratio)
    }

    /// Sets the velocity PI gains for a crossover of `bandwidth` rad/s on the inertia:
    /// `kp = w J / k_t`, integral corner at `w / 5` (little overshoot, removes the friction
    /// offset). The default uses 40 rad/s, a closed-loop time constant of roughly 25 ms.
    pub fn tune_velocity_loop(&mut self, bandwidth: f64) {
        self.velocity_kp = bandwidth * self.total_inertia() / self.torque_constant;
        self.velocity_ki = self.velocity_kp * bandwidth / 5.0;
    }

    /// Rated torque at the motor shaft, N m (k_t x rated current); 0x6077 is per mille of it.
    pub fn rated_torque(&self) -> f64 {
        self.torque_constant * self.rated_current
    }

    /// Encoder counts per radian of the motor shaft.
    pub fn counts_per_radian(&self) -> f64 {
        self.counts_per_motor_rev as f64 / (2.0 * PI)
    }

    /// Motor shaft rad/s for a wheel rim speed in m/s.
    pub fn motor_speed_for_wheel_speed(&self, metres_per_second: f64) -> f64 {
        metres_per_second / self.wheel_radius * self.gear_ratio
    }

    /// Encoder counts/s (the unit of 0x60FF and 0x606C) for a wheel rim speed in m/s.
    pub fn counts_per_second_for_wheel_speed(&self, metres_per_second: f64) -> f64 {
        self.motor_speed_for_wheel_speed(metres_per_second) * self.counts_per_radian()
    }

    /// Checks that the parameters describe a motor that can be simulated; names the field.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("bus_voltage", self.bus_voltage),
            ("armature_resistance", self.armature_resistance),
            ("armature_inductance", self.armature_inductance),
            ("torque_constant", self.torque_constant),
            ("rotor_inertia", self.rotor_inertia),
            ("gear_ratio", self.gear_ratio),
            ("wheel_radius", self.wheel_radius),
            ("current_limit", self.current_limit),
            ("rated_current", self.rated_current),
            ("step", self.step),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("motor parameter {name} must be > 0, got {v}"));
            }
        }
        let non_negative = [
            ("gearbox_inertia", self.gearbox_inertia),
            ("wheel_inertia", self.wheel_inertia),
            ("carried_mass", self.carried_mass),
            ("viscous_friction", self.viscous_friction),
            ("coulomb_friction", self.coulomb_friction),
            ("velocity_kp", self.velocity_kp),
            ("velocity_ki", self.velocity_ki),
            ("current_loop_bandwidth", self.current_loop_bandwidth),
            ("brake_torque", self.brake_torque),
            ("brake_engage_time", self.brake_engage_time),
        ];
        for (name, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("motor parameter {name} must be >= 0, got {v}"));
            }
        }
        if self.counts_per_motor_rev == 0 {
            return Err("motor parameter counts_per_motor_rev must be > 0".into());
        }
        if self.step > 1e-3 {
            return Err(format!(
                "motor parameter step must be at most 1 ms, got {} s",
                self.step
            ));
        }
        Ok(())
    }
}

/// What the power stage does this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PowerStage {
    /// Bridge off: no current can flow, the shaft coasts against friction.
    Off,
    /// Velocity control towards this motor-shaft reference, rad/s (a set point from outside:
    /// the cyclic synchronous target).
    Velocity(f64),
    /// Velocity control along a ramp of the drive's own profile generator: the reference,
    /// rad/s, and the ramp's acceleration, rad/s^2, fed forward as current.
    Ramp {
        /// Motor-shaft reference, rad/s.
        reference: f64,
        /// The ramp's acceleration at the motor shaft, rad/s^2.
        acceleration: f64,
    },
}

/// The simulated motor, gearbox and wheel with the drive's inner loops.
#[derive(Debug, Clone)]
pub struct DcMotor {
    params: MotorParams,
    inertia: f64,
    current: f64,
    speed: f64,
    angle: f64,
    velocity_integral: f64,
    current_integral: f64,
    voltage: f64,
    current_limited: bool,
    load_torque: f64,
    brake_engaged: bool,
}

impl DcMotor {
    /// A motor at rest with these parameters (validate them first).
    pub fn new(params: MotorParams) -> Self {
        DcMotor {
            inertia: params.total_inertia(),
            params,
            current: 0.0,
            speed: 0.0,
            angle: 0.0,
            velocity_integral: 0.0,
            current_integral: 0.0,
            voltage: 0.0,
            current_limited: false,
            load_torque: 0.0,
            brake_engaged: false,
        }
    }

    /// Engages (true) or releases the holding brake; the drive decides when.
    pub fn set_brake(&mut self, engaged: bool) {
        self.brake_engaged = engaged;
    }

    /// Whether the holding brake is engaged.
    pub fn brake_engaged(&self) -> bool {
        self.brake_engaged
    }

    /// The parameters.
    pub fn params(&self) -> &MotorParams {
        &self.params
    }

    /// An external torque at the wheel axle, N m, opposing positive rotation when positive
    /// (a slope, a user holding the rollator back).
    pub fn set_load_torque(&mut self, wheel_torque: f64) {
        self.load_torque = wheel_torque;
    }

    /// Advances one integration step ([`MotorParams::step`]).
    pub fn step(&mut self, stage: PowerStage) {
        let p = &self.params;
        let dt = p.step;
        let back_emf = p.torque_constant * self.speed;
        let drive = match stage {
            PowerStage::Off => None,
            PowerStage::Velocity(reference) => Some((reference, 0.0)),
            // The feed-forward reaches the shaft through the current loop, one of its time
            // constants late; the velocity loop's reference is delayed as much, so that it
            // does not see (and integrate) that lag as an error.
            PowerStage::Ramp {
                reference,
                acceleration,
            } => Some((
                reference - acceleration / p.current_loop_bandwidth,
                self.inertia * acceleration / p.torque_constant,
            )),
        };
        match drive {
            None => {
                // Freewheeling diodes clamp the winding; with the bridge off the current decays
                // fast and no torque is produced. Model it as zero current at once.
                self.current = 0.0;
                self.voltage = 0.0;
                self.velocity_integral = 0.0;
                self.current_integral = 0.0;
                self.current_limited = false;
            }
            Some((reference, feedforward)) => {
                let error = reference - self.speed;
                let unclamped = p.velocity_kp * error + self.velocity_integral + feedforward;
                let current_ref = unclamped.clamp(-p.current_limit, p.current_limit);
                self.current_limited = unclamped != current_ref;
                // Conditional integration: freeze while clamped and the error pushes further.
                if !self.current_limited || error.signum() != unclamped.signum() {
                    self.velocity_integral += p.velocity_ki * error * dt;
                    self.velocity_integral = self
                        .velocity_integral
                        .clamp(-p.current_limit, p.current_limit);
                }
                let wc = p.current_loop_bandwidth;
                let current_error = current_ref - self.current;
                let unclamped_u =
                    p.armature_inductance * wc * current_error + self.current_integral + back_emf;
                let u = unclamped_u.clamp(-p.bus_voltage, p.bus_voltage);
                if u == unclamped_u {
                    self.current_integral += p.armature_resistance * wc * current_error * dt;
                }
                self.voltage = u;
                // Exact solution of L di/dt = u - R i - e over dt with u and e held.
                let steady = (u - back_emf) / p.armature_resistance;
                let decay = (-dt * p.armature_resistance / p.armature_inductance).exp();
                self.current = steady + (self.current - steady) * decay;
            }
        }
        let drive_torque = p.torque_constant * self.current - self.load_torque / p.gear_ratio;
        let coulomb = if self.brake_engaged {
            p.coulomb_friction + p.brake_torque
        } else {
            p.coulomb_friction
        };
        if self.speed == 0.0 {
            if drive_torque.abs() > coulomb {
                let net = drive_torque - coulomb * drive_torque.signum();
                self.speed = net / self.inertia * dt;
            }
        } else {
            let net =
                drive_torque - p.viscous_friction * self.speed - coulomb * self.speed.signum();
            let next = self.speed + net / self.inertia * dt;
            // Friction alone cannot reverse the shaft: stop at the zero crossing.
            self.speed = if next.signum() != self.speed.signum() && drive_torque.abs() <= coulomb {
                0.0
            } else {
                next
            };
        }
        self.angle += self.speed * dt;
    }

    /// Motor shaft speed, rad/s.
    pub fn motor_speed(&self) -> f64 {
        self.speed
    }

    /// Motor shaft angle since start, rad.
    pub fn motor_angle(&self) -> f64 {
        self.angle
    }

    /// Wheel angular velocity, rad/s.
    pub fn wheel_speed(&self) -> f64 {
        self.speed / self.params.gear_ratio
    }

    /// Wheel rim speed, m/s.
    pub fn wheel_rim_speed(&self) -> f64 {
        self.wheel_speed() * self.params.wheel_radius
    }

    /// Wheel angle since start, rad.
    pub fn wheel_angle(&self) -> f64 {
        self.angle / self.params.gear_ratio
    }

    /// Armature current, A.
    pub fn current(&self) -> f64 {
        self.current
    }

    /// Motor torque k_t i, N m at the motor shaft.
    pub fn torque(&self) -> f64 {
        self.params.torque_constant * self.current
    }

    /// Terminal voltage the bridge applies, V.
    pub fn voltage(&self) -> f64 {
        self.voltage
    }

    /// Whether the velocity loop asked for more than the current limit in the last step.
    pub fn current_limited(&self) -> bool {
        self.current_limited
    }

    /// Encoder position, counts (wraps like a 32-bit position counter).
    pub fn encoder_counts(&self) -> i32 {
        (self.angle * self.params.counts_per_radian()).round() as i64 as i32
    }

    /// Shifts the encoder so that it reads `counts` now (a position preset).
    pub fn preset_encoder(&mut self, counts: i32) {
        self.angle = counts as f64 / self.params.counts_per_radian();
    }

    /// Motor speed in encoder counts/s, rounded.
    pub fn speed_counts_per_second(&self) -> i32 {
        (self.speed * self.params.counts_per_radian()).round() as i32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(m: &mut DcMotor, stage: PowerStage, seconds: f64) {
        let n = (seconds / m.params().step).round() as usize;
        for _ in 0..n {
            m.step(stage);
        }
    }

    #[test]
    fn default_parameters_are_valid_and_plausible() {
        let p = MotorParams::default();
        p.validate().unwrap();
        // No-load speed U / k_e ~ 795 rad/s ~ 7600 rpm, 2.6 m/s at the rim: above walking pace.
        let no_load_rim = p.bus_voltage / p.torque_constant / p.gear_ratio * p.wheel_radius;
        assert!((2.0..3.5).contains(&no_load_rim), "{no_load_rim}");
        // 1 m/s is ~95 500 counts/s: well inside i32.
        let c = p.counts_per_second_for_wheel_speed(1.0);
        assert!((95_000.0..96_000.0).contains(&c), "{c}");
        let mut bad = p.clone();
        bad.armature_inductance = 0.0;
        assert!(bad.validate().unwrap_err().contains("armature_inductance"));
    }

    #[test]
    fn velocity_loop_reaches_the_reference_without_offset() {
        let mut m = DcMotor::new(MotorParams::default());
        let reference = m.params().motor_speed_for_wheel_speed(0.5);
        run(&mut m, PowerStage::Velocity(reference), 1.0);
        assert!(
            (m.motor_speed() - reference).abs() < 0.01 * reference,
            "{}",
            m.motor_speed()
        );
        assert!((m.wheel_rim_speed() - 0.5).abs() < 0.005);
        assert!(m.current().abs() < m.params().current_limit);
    }

    #[test]
    fn current_never_exceeds_the_limit_by_much_on_a_large_step() {
        let mut m = DcMotor::new(MotorParams::default());
        let reference = m.params().motor_speed_for_wheel_speed(1.5);
        let limit = m.params().current_limit;
        let mut saw_limit = false;
        for _ in 0..20_000 {
            m.step(PowerStage::Velocity(reference));
            assert!(m.current().abs() <= limit * 1.05, "current {}", m.current());
            saw_limit |= m.current_limited();
        }
        assert!(
            saw_limit,
            "a 1.5 m/s step from rest must hit the current limit"
        );
    }

    #[test]
    fn a_coasting_wheel_stops_by_friction_and_stays_stopped() {
        let mut m = DcMotor::new(MotorParams::default());
        run(&mut m, PowerStage::Velocity(100.0), 0.5);
        run(&mut m, PowerStage::Off, 10.0);
        assert_eq!(m.motor_speed(), 0.0);
        let angle = m.motor_angle();
        run(&mut m, PowerStage::Off, 1.0);
        assert_eq!(m.motor_angle(), angle);
    }

    #[test]
    fn encoder_counts_follow_the_shaft() {
        let mut m = DcMotor::new(MotorParams::default());
        // One wheel revolution = 30 motor revolutions = 60 000 counts.
        let w = 2.0 * PI * 30.0; // motor rad/s for one wheel rev per second
        run(&mut m, PowerStage::Velocity(w), 3.0);
        let before = m.encoder_counts();
        run(&mut m, PowerStage::Velocity(w), 1.0);
        let delta = m.encoder_counts() - before;
        assert!((delta - 60_000).abs() < 100, "{delta}");
        m.preset_encoder(-5);
        assert_eq!(m.encoder_counts(), -5);
    }
}

//! The drive function: the CiA 402 state machine driving the motor through set-point ramps.
//!
//! Velocities here are in encoder counts/s and accelerations in counts/s^2 (the units of
//! 0x60FF, 0x606C, 0x6083..0x6085); the motor model works in rad/s.

use rollator_canopen::cia402::{Controlword, DriveState, Statusword};

use crate::cia402::{PowerStateMachine, QuickStopOption, Transition, voltage_enabled};
use crate::motor::{DcMotor, MotorParams, PowerStage};

/// Mode of operation 3: profile velocity.
pub const MODE_PROFILE_VELOCITY: i8 = 3;
/// Mode of operation 9: cyclic synchronous velocity.
pub const MODE_CYCLIC_SYNC_VELOCITY: i8 = 9;

/// The drive settings the servo reads every step (mirrors of object dictionary entries).
#[derive(Debug, Clone, PartialEq)]
pub struct ServoSettings {
    /// 0x6060 modes of operation.
    pub mode: i8,
    /// 0x60FF target velocity, counts/s.
    pub target_velocity: i32,
    /// 0x6083 profile acceleration, counts/s^2 (PV mode; 0 = unlimited).
    pub profile_acceleration: u32,
    /// 0x6084 profile deceleration, counts/s^2 (PV mode, halt, option codes 1/5; 0 = unlimited).
    pub profile_deceleration: u32,
    /// 0x6085 quick stop deceleration, counts/s^2 (option codes 2/6; 0 = unlimited).
    pub quick_stop_deceleration: u32,
    /// 0x605A quick stop option code.
    pub quick_stop_option: i16,
    /// 0x605E fault reaction option code (0 coast, 1 profile ramp, 2 quick stop ramp, 3 current limit).
    pub fault_reaction_option: i16,
    /// 0x606D velocity window, counts/s: target reached when |actual - target| is within it.
    pub velocity_window: u16,
    /// 0x606F velocity threshold, counts/s: below it the drive counts as standing still.
    pub velocity_threshold: u16,
}

impl Default for ServoSettings {
    fn default() -> Self {
        ServoSettings {
            mode: 0,
            target_velocity: 0,
            // ~1 m/s^2 at the rim with the default motor (95 500 counts/s per m/s).
            profile_acceleration: 100_000,
            profile_deceleration: 100_000,
            // ~3 m/s^2: firm but not wheel-locking for a walker.
            quick_stop_deceleration: 300_000,
            quick_stop_option: 2,
            fault_reaction_option: 2,
            velocity_window: 500,
            velocity_threshold: 200,
        }
    }
}

/// How a stop decelerates.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Stop {
    /// Power off at once; the wheel coasts.
    Coast,
    /// Ramp the set-point down at this rate (counts/s^2; `None` = at once).
    Ramp(Option<f64>),
}

fn ramp_rate(v: u32) -> Option<f64> {
    (v != 0).then_some(v as f64)
}

/// The drive function of one axis.
#[derive(Debug, Clone)]
pub struct Servo {
    machine: PowerStateMachine,
    motor: DcMotor,
    /// Velocity set-point after ramps, counts/s.
    reference: f64,
    controlword: u16,
    mode_display: i8,
    fault_code: Option<u16>,
    /// How long the power stage has been off, s (the brake engages after its engage time).
    unpowered_for: f64,
}

impl Servo {
    /// A drive with the power stage off, not yet initialised.
    pub fn new(params: MotorParams) -> Self {
        Servo {
            machine: PowerStateMachine::new(),
            motor: DcMotor::new(params),
            reference: 0.0,
            controlword: 0,
            mode_display: 0,
            fault_code: None,
            unpowered_for: 0.0,
        }
    }

    /// The power state.
    pub fn state(&self) -> DriveState {
        self.machine.state()
    }

    /// The motor.
    pub fn motor(&self) -> &DcMotor {
        &self.motor
    }

    /// The motor, for load torques and encoder presets.
    pub fn motor_mut(&mut self) -> &mut DcMotor {
        &mut self.motor
    }

    /// 0x6061 modes of operation display.
    pub fn mode_display(&self) -> i8 {
        self.mode_display
    }

    /// The velocity set-point after ramps, counts/s.
    #[cfg(test)]
    pub fn reference(&self) -> f64 {
        self.reference
    }

    /// The code of the fault being reacted to or held (0x603F), if any.
    pub fn fault_code(&self) -> Option<u16> {
        self.fault_code
    }

    /// Switches the active mode of operation (0x6060 written); 0x6061 follows at once. The
    /// caller only passes supported modes (0, 3, 9).
    pub fn select_mode(&mut self, mode: i8) {
        self.mode_display = mode;
    }

    /// Transition 1, at the end of the (re)boot.
    pub fn initialised(&mut self) -> Option<Transition> {
        self.machine.initialised()
    }

    /// Reset of the application: power off, state machine back to not ready, fault forgotten.
    /// The wheel keeps its momentum and position (it is physics, not configuration).
    pub fn reset(&mut self) {
        self.machine.reset();
        self.reference = 0.0;
        self.controlword = 0;
        self.mode_display = 0;
        self.fault_code = None;
    }

    /// Applies a new controlword (0x6040).
    pub fn set_controlword(&mut self, cw: u16, settings: &ServoSettings) -> Option<Transition> {
        self.controlword = cw;
        let t = self
            .machine
            .controlword(cw, QuickStopOption(settings.quick_stop_option), true);
        if let Some(t) = t {
            if t.to == DriveState::OperationEnabled {
                // Take over a wheel that may be turning: start the ramps at the actual speed.
                self.reference = self.motor.speed_counts_per_second() as f64;
            }
            if t.to == DriveState::QuickStopActive {
                self.start_stop_ramp();
            }
            if t.number == 15 {
                self.fault_code = None;
            }
        }
        t
    }

    /// Transition 13 with an error code (becomes 0x603F). Ignored while already faulted.
    pub fn raise_fault(&mut self, code: u16) -> Option<Transition> {
        let t = self.machine.fault();
        if t.is_some() {
            self.fault_code = Some(code);
            self.start_stop_ramp();
        }
        t
    }

    /// Where a quick stop's or fault reaction's ramp starts: at the set point or the wheel's
    /// speed, whichever is nearer zero. A wheel short of its set point (speeding up) is not
    /// sped up further by its own stop; one past it (slowing down, or pushed) is not given back
    /// the speed the set point already took away.
    fn start_stop_ramp(&mut self) {
        let actual = self.motor.speed_counts_per_second() as f64;
        self.reference = if self.reference * actual <= 0.0 {
            0.0
        } else if actual.abs() < self.reference.abs() {
            actual
        } else {
            self.reference
        };
    }

    fn stop_for_quick_stop(settings: &ServoSettings) -> Stop {
        match settings.quick_stop_option {
            1 | 5 => Stop::Ramp(ramp_rate(settings.profile_deceleration)),
            2 | 6 => Stop::Ramp(ramp_rate(settings.quick_stop_deceleration)),
            3 | 4 | 7 | 8 => Stop::Ramp(None),
            _ => Stop::Coast,
        }
    }

    fn stop_for_fault(settings: &ServoSettings) -> Stop {
        match settings.fault_reaction_option {
            1 => Stop::Ramp(ramp_rate(settings.profile_deceleration)),
            2 => Stop::Ramp(ramp_rate(settings.quick_stop_deceleration)),
            3 | 4 => Stop::Ramp(None),
            _ => Stop::Coast,
        }
    }

    /// Moves the set point towards `desired` at the profile's rate (`None`: at once) and
    /// returns the power stage that follows the ramp, with its acceleration fed forward.
    fn ramp_towards(
        &mut self,
        desired: f64,
        accel: Option<f64>,
        decel: Option<f64>,
        dt: f64,
    ) -> PowerStage {
        let speeding_up = desired.abs() > self.reference.abs()
            && (desired.signum() == self.reference.signum() || self.reference == 0.0);
        let rate = if speeding_up { accel } else { decel };
        let to_rad = 1.0 / self.motor.params().counts_per_radian();
        let acceleration = match rate {
            // A jump: nothing to feed forward.
            None => {
                self.reference = desired;
                0.0
            }
            Some(rate) => {
                let max_change = rate * dt;
                let change = (desired - self.reference).clamp(-max_change, max_change);
                self.reference += change;
                change / dt
            }
        };
        PowerStage::Ramp {
            reference: self.reference * to_rad,
            acceleration: acceleration * to_rad,
        }
    }

    fn standing_still(&self, settings: &ServoSettings) -> bool {
        self.reference == 0.0
            && self.motor.speed_counts_per_second().unsigned_abs()
                <= settings.velocity_threshold as u32
    }

    /// Runs one motor step; returns an automatic transition (12 or 14) when one happened.
    pub fn step(&mut self, settings: &ServoSettings) -> Option<Transition> {
        let dt = self.motor.params().step;
        let to_rad = 1.0 / self.motor.params().counts_per_radian();
        let mut transition = None;
        let stage = match self.machine.state() {
            DriveState::OperationEnabled => {
                let halt = Controlword(self.controlword).halt();
                let target = settings.target_velocity as f64;
                let profile_decel = ramp_rate(settings.profile_deceleration);
                match self.mode_display {
                    MODE_PROFILE_VELOCITY if !halt => self.ramp_towards(
                        target,
                        ramp_rate(settings.profile_acceleration),
                        profile_decel,
                        dt,
                    ),
                    MODE_CYCLIC_SYNC_VELOCITY if !halt => {
                        self.reference = target;
                        PowerStage::Velocity(self.reference * to_rad)
                    }
                    // Halt, or no velocity mode selected: hold zero.
                    _ => self.ramp_towards(0.0, profile_decel, profile_decel, dt),
                }
            }
            DriveState::QuickStopActive | DriveState::FaultReactionActive => {
                let quick = self.machine.state() == DriveState::QuickStopActive;
                let stop = if quick {
                    Self::stop_for_quick_stop(settings)
                } else {
                    Self::stop_for_fault(settings)
                };
                match stop {
                    Stop::Coast => {
                        self.reference = 0.0;
                        transition = if quick {
                            // Option 0: disable the drive function at once.
                            self.machine.controlword(0x0000, QuickStopOption(0), true)
                        } else {
                            self.machine.fault_reaction_finished()
                        };
                        PowerStage::Off
                    }
                    Stop::Ramp(rate) => {
                        let stage = self.ramp_towards(0.0, rate, rate, dt);
                        if self.standing_still(settings) {
                            transition = if quick {
                                self.machine.quick_stop_finished(QuickStopOption(
                                    settings.quick_stop_option,
                                ))
                            } else {
                                self.machine.fault_reaction_finished()
                            };
                        }
                        stage
                    }
                }
            }
            _ => {
                self.reference = 0.0;
                PowerStage::Off
            }
        };
        // A stop that just finished has already left the powered states: no torque this step.
        let powered = self.machine.state().is_power_on();
        let stage = if powered { stage } else { PowerStage::Off };
        if stage == PowerStage::Off {
            self.unpowered_for += dt;
        } else {
            self.unpowered_for = 0.0;
        }
        let engaged = self.motor.params().brake_torque > 0.0
            && self.unpowered_for >= self.motor.params().brake_engage_time;
        self.motor.set_brake(engaged);
        self.motor.step(stage);
        transition
    }

    /// The statusword (0x6041) for the current state and motion.
    pub fn statusword(&self, settings: &ServoSettings) -> u16 {
        let state = self.machine.state();
        let mut sw = state.statusword_bits();
        if voltage_enabled(state) {
            sw |= Statusword::VOLTAGE_ENABLED;
        }
        sw |= Statusword::REMOTE; // the controlword is obeyed
        let actual = self.motor.speed_counts_per_second() as i64;
        let still = actual.unsigned_abs() <= settings.velocity_threshold as u64;
        if state == DriveState::OperationEnabled {
            let halt = Controlword(self.controlword).halt();
            let goal = if halt || !matches!(self.mode_display, 3 | 9) {
                0
            } else {
                settings.target_velocity as i64
            };
            if (actual - goal).unsigned_abs() <= settings.velocity_window as u64 {
                sw |= Statusword::TARGET_REACHED;
            }
            if self.motor.current_limited() {
                sw |= Statusword::INTERNAL_LIMIT;
            }
            match self.mode_display {
                MODE_PROFILE_VELOCITY if still => sw |= Statusword::OPERATION_MODE_SPECIFIC_12,
                MODE_CYCLIC_SYNC_VELOCITY if !halt => sw |= Statusword::OPERATION_MODE_SPECIFIC_12,
                _ => {}
            }
        } else if state == DriveState::QuickStopActive && still && self.reference == 0.0 {
            sw |= Statusword::TARGET_REACHED;
        }
        sw
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(servo: &mut Servo, settings: &ServoSettings, seconds: f64) {
        let n = (seconds / servo.motor().params().step).round() as usize;
        for _ in 0..n {
            servo.step(settings);
        }
    }

    fn enabled(settings: &ServoSettings) -> Servo {
        let mut s = Servo::new(MotorParams::default());
        s.select_mode(settings.mode);
        s.initialised();
        for cw in [0x06, 0x07, 0x0F] {
            s.set_controlword(cw, settings);
        }
        assert_eq!(s.state(), DriveState::OperationEnabled);
        s
    }

    #[test]
    fn profile_velocity_ramps_at_the_profile_acceleration() {
        let settings = ServoSettings {
            mode: MODE_PROFILE_VELOCITY,
            target_velocity: 50_000,
            ..Default::default()
        };
        let mut s = enabled(&settings);
        run(&mut s, &settings, 0.25);
        // 100 000 counts/s^2 for 0.25 s: the set-point is half way.
        assert!(
            (s.reference() - 25_000.0).abs() < 100.0,
            "{}",
            s.reference()
        );
        run(&mut s, &settings, 1.0);
        assert_eq!(s.reference(), 50_000.0);
        let sw = s.statusword(&settings);
        assert_eq!(sw & 0x6F, 0x27);
        assert_ne!(sw & (1 << 10), 0, "target reached");
        assert_eq!(s.mode_display(), 3);
    }

    #[test]
    fn halt_stops_and_release_resumes() {
        let mut settings = ServoSettings {
            mode: MODE_CYCLIC_SYNC_VELOCITY,
            target_velocity: 30_000,
            ..Default::default()
        };
        let mut s = enabled(&settings);
        run(&mut s, &settings, 0.5);
        s.set_controlword(0x010F, &settings);
        run(&mut s, &settings, 1.0);
        assert_eq!(s.state(), DriveState::OperationEnabled);
        assert!(s.motor().speed_counts_per_second().abs() <= 200);
        settings.target_velocity = 30_000;
        s.set_controlword(0x000F, &settings);
        run(&mut s, &settings, 0.5);
        assert!((s.motor().speed_counts_per_second() - 30_000).abs() < 500);
    }

    #[test]
    fn fault_reaction_brakes_then_faults_and_reset_recovers() {
        let settings = ServoSettings {
            mode: MODE_CYCLIC_SYNC_VELOCITY,
            target_velocity: 60_000,
            ..Default::default()
        };
        let mut s = enabled(&settings);
        run(&mut s, &settings, 0.5);
        assert_eq!(s.raise_fault(0x2310).unwrap().number, 13);
        assert_eq!(s.fault_code(), Some(0x2310));
        let mut finished = None;
        for i in 0..40_000 {
            if let Some(t) = s.step(&settings) {
                finished = Some((i, t));
                break;
            }
        }
        let (steps, t) = finished.expect("fault reaction must finish");
        assert_eq!(t.number, 14);
        // 60 000 counts/s at 300 000 counts/s^2 is a 0.2 s ramp; with the ramp's acceleration
        // fed forward the wheel follows it without lag (standing still below 200 counts/s).
        let seconds = steps as f64 * 50e-6;
        assert!((0.195..0.25).contains(&seconds), "{seconds}");
        assert_eq!(s.state(), DriveState::Fault);
        s.set_controlword(0x0080, &settings);
        assert_eq!(s.state(), DriveState::SwitchOnDisabled);
        assert_eq!(s.fault_code(), None);
    }

    /// The wheel's speed at every servo step for `seconds` (counts/s), and the step (s).
    fn speeds_over(s: &mut Servo, settings: &ServoSettings, seconds: f64) -> (Vec<f64>, f64) {
        let step = s.motor().params().step;
        let speeds = (0..(seconds / step) as usize)
            .map(|_| {
                s.step(settings);
                s.motor().speed_counts_per_second() as f64
            })
            .collect();
        (speeds, step)
    }

    /// The largest drop of the wheel's speed over any 20 ms window, counts/s^2.
    fn largest_deceleration(speeds: &[f64], step: f64) -> f64 {
        let window = (0.02 / step).round() as usize;
        speeds
            .windows(window + 1)
            .map(|w| (w[0] - w[window]) / 0.02)
            .fold(0.0, f64::max)
    }

    #[test]
    fn quick_stop_decelerates_no_harder_than_its_ramp_under_a_push() {
        let settings = ServoSettings {
            mode: MODE_CYCLIC_SYNC_VELOCITY,
            target_velocity: 50_000,
            ..Default::default()
        };
        let mut s = enabled(&settings);
        // A user pushing forward with 10 N at this wheel's rim while it stops.
        s.motor_mut().set_load_torque(-10.0 * 0.1);
        run(&mut s, &settings, 0.5);
        s.set_controlword(0x0002, &settings);
        assert_eq!(s.state(), DriveState::QuickStopActive);
        let (speeds, step) = speeds_over(&mut s, &settings, 0.6);
        let largest = largest_deceleration(&speeds, step);
        // Without the feed-forward the PI loop lags the ramp's start and then catches up:
        // 3.4e5 counts/s^2 and more against the ramp's 3e5.
        assert!(
            largest <= 300_000.0 * 1.02,
            "largest deceleration {largest} counts/s^2 against the 300 000 ramp"
        );
        assert!(largest >= 300_000.0 * 0.9, "it did ramp: {largest}");
        assert!(speeds.last().unwrap().abs() <= 200.0, "stopped and held");
    }

    #[test]
    fn a_quick_stop_of_an_accelerating_wheel_decelerates_no_harder_than_its_ramp() {
        let mut settings = ServoSettings {
            mode: MODE_CYCLIC_SYNC_VELOCITY,
            target_velocity: 20_000,
            ..Default::default()
        };
        let mut s = enabled(&settings);
        s.motor_mut().set_load_torque(-10.0 * 0.1);
        run(&mut s, &settings, 0.5);
        // The set point rising at 50 000 counts/s^2 (~0.5 m/s^2, the admittance speeding up),
        // then the quick stop mid-way.
        for k in 0..300 {
            settings.target_velocity = 20_000 + 50 * k;
            run(&mut s, &settings, 0.001);
        }
        s.set_controlword(0x0002, &settings);
        let (speeds, step) = speeds_over(&mut s, &settings, 0.5);
        let largest = largest_deceleration(&speeds, step);
        // The velocity integrator still holds the current that was accelerating the wheel and
        // gives it back during the ramp: within 2.5 % of the ramp (1.8 % here; a steady wheel
        // stays within 0.4 %, the test above).
        assert!(
            largest <= 300_000.0 * 1.025,
            "largest deceleration {largest} counts/s^2 against the 300 000 ramp"
        );
    }

    #[test]
    fn the_brake_holds_a_wheel_whose_drive_faulted_against_a_push() {
        let settings = ServoSettings {
            mode: MODE_CYCLIC_SYNC_VELOCITY,
            target_velocity: 50_000,
            ..Default::default()
        };
        let mut s = enabled(&settings);
        s.motor_mut().set_load_torque(-20.0 * 0.1);
        run(&mut s, &settings, 0.5);
        s.raise_fault(0x2310);
        run(&mut s, &settings, 0.5);
        assert_eq!(s.state(), DriveState::Fault);
        assert!(s.motor().brake_engaged());
        let angle = s.motor().wheel_angle();
        run(&mut s, &settings, 2.0);
        assert_eq!(
            s.motor().wheel_angle(),
            angle,
            "20 N at the rim must not turn it"
        );

        // Without a brake the same push rolls the unpowered wheel away.
        let mut s = Servo::new(MotorParams {
            brake_torque: 0.0,
            ..Default::default()
        });
        s.motor_mut().set_load_torque(-20.0 * 0.1);
        run(&mut s, &settings, 1.0);
        assert!(
            s.motor().wheel_rim_speed() > 0.5,
            "{}",
            s.motor().wheel_rim_speed()
        );
    }

    #[test]
    fn a_wheel_losing_power_at_walking_speed_is_braked_gently() {
        let settings = ServoSettings {
            mode: MODE_CYCLIC_SYNC_VELOCITY,
            target_velocity: 50_000,
            ..Default::default()
        };
        let mut s = enabled(&settings);
        run(&mut s, &settings, 0.5);
        // A reboot: the power stage off at once, no ramp.
        s.reset();
        let (speeds, step) = speeds_over(&mut s, &settings, 0.5);
        let to_rim = 1.0 / MotorParams::default().counts_per_second_for_wheel_speed(1.0);
        let largest = largest_deceleration(&speeds, step) * to_rim;
        assert!(*speeds.last().unwrap() == 0.0, "stopped by the brake");
        // Below the quick stop's 3.14 m/s^2: a brake must not throw the user.
        assert!((1.5..3.0).contains(&largest), "{largest} m/s^2");
    }
}

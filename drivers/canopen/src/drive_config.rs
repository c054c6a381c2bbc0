//! Configuration of one CiA 402 wheel drive: node, mode, units, watchdog, PDO layout, timing.

use std::f64::consts::TAU;
use std::time::Duration;

use crate::cia402::{self, OperationMode, quick_stop_option};
use crate::master::pdo::{PdoConfig, PdoDirection, SdoWrite};
use crate::master::sdo_client::SdoClientConfig;
use crate::node::NodeId;
use crate::object::{PdoMapping, TransmissionType};

/// The velocity modes this driver runs a wheel in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum VelocityMode {
    /// Profile velocity (3): the drive ramps to each target with 0x6083 / 0x6084.
    ProfileVelocity,
    /// Cyclic synchronous velocity (9): the master's target every SYNC, no drive ramp.
    CyclicSyncVelocity,
}

impl VelocityMode {
    /// The CiA 402 mode of operation.
    pub const fn operation_mode(self) -> OperationMode {
        match self {
            VelocityMode::ProfileVelocity => OperationMode::ProfileVelocity,
            VelocityMode::CyclicSyncVelocity => OperationMode::CyclicSyncVelocity,
        }
    }
}

/// The unit of the drive's velocity objects (0x60FF, 0x606C).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VelocityUnit {
    /// Encoder counts per second (the CiA 402 default with factor group 1).
    CountsPerSecond,
    /// Motor revolutions per minute.
    MotorRpm,
    /// Any other unit: drive units per motor rad/s.
    PerMotorRadPerSecond(f64),
}

/// How SI wheel quantities map to drive units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveUnits {
    /// Motor turns per wheel turn.
    pub gear_ratio: f64,
    /// Encoder counts per motor turn (after quadrature: 4 x lines).
    pub counts_per_motor_rev: f64,
    /// Unit of 0x60FF / 0x606C.
    pub velocity_unit: VelocityUnit,
    /// +1, or -1 for the mirrored side, so that positive wheel speed drives the rollator
    /// forward on both sides.
    pub sign: f64,
    /// Motor rated torque in N m, the reference of 0x6077 (per mille); `None` leaves torque
    /// feedback in per mille only.
    pub motor_rated_torque: Option<f64>,
}

impl Default for DriveUnits {
    /// The defaults of the drive emulator's motor: 1:30 gear, 500-line encoder read x4.
    fn default() -> Self {
        DriveUnits {
            gear_ratio: 30.0,
            counts_per_motor_rev: 2000.0,
            velocity_unit: VelocityUnit::CountsPerSecond,
            sign: 1.0,
            motor_rated_torque: None,
        }
    }
}

impl DriveUnits {
    /// Drive velocity units per wheel rad/s (sign included).
    pub fn velocity_scale(&self) -> f64 {
        let per_motor_rad = match self.velocity_unit {
            VelocityUnit::CountsPerSecond => self.counts_per_motor_rev / TAU,
            VelocityUnit::MotorRpm => 60.0 / TAU,
            VelocityUnit::PerMotorRadPerSecond(k) => k,
        };
        per_motor_rad * self.gear_ratio * self.sign
    }

    /// Wheel rad/s to drive velocity units, rounded and saturated to i32.
    pub fn wheel_velocity_to_drive(&self, wheel_rad_per_s: f64) -> i32 {
        let v = (wheel_rad_per_s * self.velocity_scale()).round();
        v.clamp(i32::MIN as f64, i32::MAX as f64) as i32
    }

    /// Drive velocity units to wheel rad/s.
    pub fn drive_velocity_to_wheel(&self, raw: i32) -> f64 {
        raw as f64 / self.velocity_scale()
    }

    /// Encoder counts to wheel rad.
    pub fn counts_to_wheel_angle(&self, counts: i32) -> f64 {
        counts as f64 * TAU / (self.counts_per_motor_rev * self.gear_ratio * self.sign)
    }

    /// Torque actual (per mille of rated motor torque) to wheel torque in N m.
    pub fn torque_to_wheel(&self, per_mille: i16) -> Option<f64> {
        self.motor_rated_torque
            .map(|rated| per_mille as f64 / 1000.0 * rated * self.gear_ratio * self.sign)
    }

    /// Checks the figures are usable; the error names the field.
    pub fn validate(&self) -> Result<(), &'static str> {
        if !(self.gear_ratio.is_finite() && self.gear_ratio > 0.0) {
            return Err("units.gear_ratio must be a positive number");
        }
        if !(self.counts_per_motor_rev.is_finite() && self.counts_per_motor_rev > 0.0) {
            return Err("units.counts_per_motor_rev must be a positive number");
        }
        if self.sign != 1.0 && self.sign != -1.0 {
            return Err("units.sign must be +1 or -1");
        }
        if let VelocityUnit::PerMotorRadPerSecond(k) = self.velocity_unit
            && !(k.is_finite() && k > 0.0)
        {
            return Err("units.velocity_unit factor must be a positive number");
        }
        Ok(())
    }
}

/// The drive-side watchdog: what the drive does on its own when the master goes silent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveWatchdog {
    /// Configure the drive to consume the master's heartbeat (0x1016) with this timeout, and
    /// to quick stop on a lost connection (0x6007 = 3, 0x605A); boot fails when the drive
    /// refuses any of these writes.
    Required {
        /// The drive's heartbeat consumer time for the master.
        timeout: Duration,
    },
    /// Do not configure a drive-side watchdog. A drive in velocity mode then keeps running
    /// when the master dies: choose this only for a drive that cannot do it, knowingly.
    Waived,
}

/// Everything the driver needs to know about one wheel drive.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveConfig {
    /// A name for logs and errors ("left", "right").
    pub name: String,
    /// The drive's node id.
    pub node: NodeId,
    /// Velocity mode.
    pub mode: VelocityMode,
    /// Unit conversions.
    pub units: DriveUnits,
    /// Wheel speed limit in rad/s; targets beyond are clamped.
    pub max_wheel_speed: f64,
    /// Drive-side watchdog.
    pub watchdog: DriveWatchdog,
    /// 0x605A quick stop option code.
    pub quick_stop_option: i16,
    /// 0x6007 abort connection option code written with the watchdog: 3 (quick stop) in
    /// CiA 402; vendors differ, so check the drive's manual.
    pub abort_connection_option: i16,
    /// 0x6085 quick stop deceleration, drive units/s (None: leave the drive's value).
    pub quick_stop_deceleration: Option<u32>,
    /// 0x6083 / 0x6084 profile acceleration and deceleration (PV mode; None: leave).
    pub profile_acceleration: Option<u32>,
    /// See `profile_acceleration`.
    pub profile_deceleration: Option<u32>,
    /// The drive's heartbeat period (0x1017).
    pub heartbeat_period: Duration,
    /// The master declares the drive lost after this long without its heartbeat.
    pub heartbeat_timeout: Duration,
    /// How long to wait for the boot-up message (after the NMT reset).
    pub boot_timeout: Duration,
    /// Send NMT reset node first, so that the drive boots into a known state.
    pub reset_at_start: bool,
    /// Check 0x1000 device type says CiA 402.
    pub check_device_type: bool,
    /// How long the 402 state machine may take to reach Operation enabled.
    pub enable_timeout: Duration,
    /// Zero the target when the application has not set one for this long.
    pub command_timeout: Duration,
    /// Zero the target and flag the feedback stale after this long without TPDO1.
    pub feedback_timeout: Duration,
    /// SDO timing.
    pub sdo: SdoClientConfig,
    /// RPDO 1..=4 (master to drive); index k is PDO k+1.
    pub rpdos: [PdoConfig; 4],
    /// TPDO 1..=4 (drive to master).
    pub tpdos: [PdoConfig; 4],
    /// Extra vendor-specific writes done after the standard ones (and verified).
    pub extra_writes: Vec<SdoWrite>,
    /// Wheel speed in rad/s under which the drive counts as standing still, for the master's
    /// own disabling of a drive (lost heartbeat, left *Operational*): a drive that may be
    /// moving is held in its quick stop until its measured speed is below this, and only
    /// then switched off, so that its holding brake does not drop onto a rolling wheel.
    pub standstill_wheel_speed: f64,
    /// How long the master holds such a drive in its quick stop waiting for the standstill
    /// before it switches it off anyway.
    pub standstill_timeout: Duration,
}

/// The default RPDO layout: RPDO1 = controlword + target velocity, every SYNC; 2..4 off.
pub fn default_rpdos() -> [PdoConfig; 4] {
    [
        PdoConfig::new(
            PdoDirection::Receive,
            1,
            TransmissionType::SyncEvery(1),
            vec![
                PdoMapping::new(cia402::CONTROLWORD, 16),
                PdoMapping::new(cia402::TARGET_VELOCITY, 32),
            ],
        ),
        PdoConfig::disabled(PdoDirection::Receive, 2),
        PdoConfig::disabled(PdoDirection::Receive, 3),
        PdoConfig::disabled(PdoDirection::Receive, 4),
    ]
}

/// The default TPDO layout: TPDO1 = statusword + velocity actual + torque actual every SYNC
/// (8 bytes), TPDO2 = position actual every 10th SYNC (odometry does not need 1 kHz, and the
/// bus budget is tight); 3..4 off.
pub fn default_tpdos() -> [PdoConfig; 4] {
    [
        PdoConfig::new(
            PdoDirection::Transmit,
            1,
            TransmissionType::SyncEvery(1),
            vec![
                PdoMapping::new(cia402::STATUSWORD, 16),
                PdoMapping::new(cia402::VELOCITY_ACTUAL, 32),
                PdoMapping::new(cia402::TORQUE_ACTUAL, 16),
            ],
        ),
        PdoConfig::new(
            PdoDirection::Transmit,
            2,
            TransmissionType::SyncEvery(10),
            vec![PdoMapping::new(cia402::POSITION_ACTUAL, 32)],
        ),
        PdoConfig::disabled(PdoDirection::Transmit, 3),
        PdoConfig::disabled(PdoDirection::Transmit, 4),
    ]
}

impl DriveConfig {
    /// A drive with the defaults: cyclic synchronous velocity, the emulator's units,
    /// watchdog required with a 100 ms timeout, quick stop and stay (0x605A = 6).
    pub fn new(name: &str, node: NodeId) -> Self {
        DriveConfig {
            name: name.to_string(),
            node,
            mode: VelocityMode::CyclicSyncVelocity,
            units: DriveUnits::default(),
            // ~1.5 m/s at a 0.1 m wheel: faster than a rollator should go.
            max_wheel_speed: 15.0,
            watchdog: DriveWatchdog::Required {
                timeout: Duration::from_millis(100),
            },
            // Ramp down and hold zero speed with the power stage on: a rollator on a slope
            // must not roll away after a stop; a fault reset or a disable releases it.
            quick_stop_option: quick_stop_option::QUICK_RAMP_AND_STAY,
            abort_connection_option: cia402::abort_connection::QUICK_STOP,
            quick_stop_deceleration: None,
            profile_acceleration: None,
            profile_deceleration: None,
            heartbeat_period: Duration::from_millis(20),
            heartbeat_timeout: Duration::from_millis(100),
            boot_timeout: Duration::from_secs(5),
            reset_at_start: true,
            check_device_type: true,
            enable_timeout: Duration::from_secs(1),
            command_timeout: Duration::from_millis(100),
            feedback_timeout: Duration::from_millis(20),
            sdo: SdoClientConfig::default(),
            rpdos: default_rpdos(),
            tpdos: default_tpdos(),
            extra_writes: Vec::new(),
            // 5 mm/s at a 0.1 m wheel, the safety monitor's standstill: a brake that engages
            // there stops the wheel in a few milliseconds, well under the quick stop's
            // deceleration. Zero cannot be used: a drive holding zero against a push
            // oscillates about it.
            standstill_wheel_speed: 0.05,
            // The quick stop from the top speed (15 rad/s at 3.14 m/s^2 on a 0.1 m wheel,
            // 31.4 rad/s^2) takes 0.48 s, and the velocity loop settles into the standstill
            // band within about 0.25 s more: 1 s covers both. A drive that is not still by
            // then is not stopping by itself (it takes no quick stop, or the wheel is
            // pushed), and its brake is what is left.
            standstill_timeout: Duration::from_secs(1),
        }
    }

    /// The same drive with the mirrored sign (the other side of the rollator).
    pub fn mirrored(mut self) -> Self {
        self.units.sign = -self.units.sign;
        self
    }

    /// Checks the configuration; the error names the drive and the key.
    pub fn validate(&self) -> Result<(), crate::drive::DriveError> {
        let bad = |key: &'static str, reason: String| crate::drive::DriveError::Config {
            node: self.node,
            name: self.name.clone(),
            key,
            reason,
        };
        self.units
            .validate()
            .map_err(|e| bad("units", e.to_string()))?;
        if !(self.max_wheel_speed.is_finite() && self.max_wheel_speed > 0.0) {
            return Err(bad("max_wheel_speed", "must be a positive number".into()));
        }
        if !(self.standstill_wheel_speed.is_finite() && self.standstill_wheel_speed > 0.0) {
            return Err(bad(
                "standstill_wheel_speed",
                "must be a positive number".into(),
            ));
        }
        for p in self.rpdos.iter().chain(self.tpdos.iter()) {
            p.validate().map_err(|e| bad("pdos", e.to_string()))?;
        }
        for (k, p) in self.rpdos.iter().enumerate() {
            if p.direction != PdoDirection::Receive || p.number as usize != k + 1 {
                return Err(bad("rpdos", format!("entry {k} must be RPDO {}", k + 1)));
            }
        }
        for (k, p) in self.tpdos.iter().enumerate() {
            if p.direction != PdoDirection::Transmit || p.number as usize != k + 1 {
                return Err(bad("tpdos", format!("entry {k} must be TPDO {}", k + 1)));
            }
        }
        let maps = |a| {
            self.rpdos
                .iter()
                .any(|p| p.mapping.iter().any(|m| m.object == a))
        };
        if !maps(cia402::CONTROLWORD) || !maps(cia402::TARGET_VELOCITY) {
            return Err(bad(
                "rpdos",
                "an RPDO must map the controlword 0x6040 and the target velocity 0x60FF".into(),
            ));
        }
        let tpdo1_status = self.tpdos[0]
            .mapping
            .iter()
            .any(|m| m.object == cia402::STATUSWORD);
        if !tpdo1_status {
            return Err(bad("tpdos", "TPDO1 must map the statusword 0x6041".into()));
        }
        let ms = |d: Duration| d.as_millis();
        if ms(self.heartbeat_period) == 0 || ms(self.heartbeat_period) > u16::MAX as u128 {
            return Err(bad("heartbeat_period", "must be 1..=65535 ms".into()));
        }
        if self.heartbeat_timeout <= self.heartbeat_period {
            return Err(bad(
                "heartbeat_timeout",
                format!(
                    "{:?} must exceed the drive's heartbeat period {:?}",
                    self.heartbeat_timeout, self.heartbeat_period
                ),
            ));
        }
        if let DriveWatchdog::Required { timeout } = self.watchdog
            && (ms(timeout) == 0 || ms(timeout) > u16::MAX as u128)
        {
            return Err(bad("watchdog.timeout", "must be 1..=65535 ms".into()));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_conversions_round_trip_with_sign() {
        let u = DriveUnits::default();
        // 1 wheel rad/s = 30 motor rad/s = 30 * 2000 / 2pi counts/s.
        let raw = u.wheel_velocity_to_drive(1.0);
        assert_eq!(raw, (30.0 * 2000.0 / TAU).round() as i32);
        assert!((u.drive_velocity_to_wheel(raw) - 1.0).abs() < 1e-3);
        let m = DriveUnits { sign: -1.0, ..u };
        assert_eq!(m.wheel_velocity_to_drive(1.0), -raw);
        assert!((m.counts_to_wheel_angle(-60_000) - TAU).abs() < 1e-9);
        let rpm = DriveUnits {
            velocity_unit: VelocityUnit::MotorRpm,
            ..u
        };
        // 1 wheel rad/s = 30 motor rad/s = 286.5 rpm.
        assert_eq!(rpm.wheel_velocity_to_drive(1.0), 286);
        assert_eq!(u.wheel_velocity_to_drive(1e12), i32::MAX);
        assert_eq!(u.torque_to_wheel(100), None);
        let t = DriveUnits {
            motor_rated_torque: Some(0.2),
            ..u
        };
        assert!((t.torque_to_wheel(500).unwrap() - 3.0).abs() < 1e-12);
    }

    #[test]
    fn bad_configurations_name_the_key() {
        let n = NodeId::new(1).unwrap();
        let mut c = DriveConfig::new("left", n);
        c.validate().unwrap();
        c.units.gear_ratio = 0.0;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("left") && e.contains("gear_ratio"), "{e}");
        let mut c = DriveConfig::new("left", n);
        c.tpdos[0].mapping.clear();
        assert!(c.validate().unwrap_err().to_string().contains("statusword"));
        let mut c = DriveConfig::new("left", n);
        c.heartbeat_timeout = Duration::from_millis(10);
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("heartbeat_timeout")
        );
    }
}

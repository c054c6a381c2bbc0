//! The safety monitor's input: a plain snapshot of the devices' health, filled by the program
//! from the drivers and the control thread's cycle reports (the monitor knows no driver type).

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::summary::ControllerMode;

/// Which side of the robot (a wheel drive or a handle sensor).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    /// Left, seen from the user walking behind the robot.
    Left,
    /// Right.
    Right,
}

impl Side {
    /// Both sides, left first (the order of the snapshot's arrays).
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// Index into the snapshot's per-side arrays.
    pub const fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }

    /// `"left"` or `"right"`.
    pub const fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

/// Which CAN bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Bus {
    /// The drive bus (CANopen).
    Drives,
    /// The sensor bus (JR3).
    Sensors,
}

impl Bus {
    /// `"drive bus"` or `"sensor bus"`.
    pub const fn name(self) -> &'static str {
        match self {
            Bus::Drives => "drive bus",
            Bus::Sensors => "sensor bus",
        }
    }
}

/// The CAN controller's error state, as the kernel's error frames report it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BusState {
    /// Normal operation.
    #[default]
    ErrorActive,
    /// An error counter passed the warning level (96): still working, reported only.
    Warning,
    /// An error counter passed 127: the node can no longer signal errors; a fault.
    ErrorPassive,
    /// The controller left the bus: nothing is sent or received; a fault.
    BusOff,
}

/// One bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BusHealth {
    /// Its error state.
    pub state: BusState,
}

/// One wheel drive, as the CANopen master sees it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DriveHealth {
    /// CiA 402 *Operation enabled*: the power stage is on and the drive follows its target
    /// (or holds zero with the halt bit).
    pub enabled: bool,
    /// CiA 402 *Fault* or *Fault reaction active*.
    pub fault: bool,
    /// The newest EMCY: its error code and when it arrived. A new arrival with a code other
    /// than 0x0000 ("error reset") is a fault.
    pub last_emcy: Option<(u16, Instant)>,
    /// The master still receives the drive's heartbeat (within
    /// `drives.<side>.heartbeat_timeout_ms`).
    pub heartbeat_alive: bool,
    /// When the newest feedback (TPDO1) arrived; `None`: never.
    pub last_feedback: Option<Instant>,
    /// Measured wheel speed, rad/s (forward positive).
    pub wheel_speed_rad_s: f64,
}

/// One handle sensor, after the driver and the handle force estimator.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Jr3Health {
    /// Initialised and its offsets zeroed (with hands off) since its last (re)start.
    pub zeroed: bool,
    /// When the newest complete sample arrived; `None`: never.
    pub last_sample: Option<Instant>,
    /// The newest sample is clipped on some axis.
    pub saturated: bool,
    /// Sample pairs lost so far (SYNCs answered by no pair, or steps of the frame counter;
    /// a pair dropped because its FORCES and MOMENTS frames do not match is one of them,
    /// counted once); a decrease is taken as a driver restart.
    pub counter_gaps: u64,
    /// Vertical force on this handle in the robot frame, N (the sign does not matter).
    pub vertical_force_n: f64,
}

/// The laser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LaserHealth {
    /// When the newest scan arrived; `None`: never.
    pub last_scan: Option<Instant>,
}

/// The feet tracker.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FeetHealth {
    /// The tracker holds a track of both legs (not reported lost).
    pub tracked: bool,
    /// When the newest estimate was made; `None`: never.
    pub last_estimate: Option<Instant>,
    /// The newest distance `d` between robot and feet midpoint, m.
    pub distance_m: Option<f64>,
}

/// The control thread, from its newest cycle report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ControlThreadHealth {
    /// When the newest reported cycle ran; `None`: no cycle yet.
    pub last_cycle: Option<Instant>,
    /// Missed deadlines so far.
    pub overruns: u64,
    /// Consecutive missed deadlines up to the newest cycle.
    pub consecutive_overruns: u32,
    /// The controller is stopping because its constraints conflict.
    pub conflict_stop: bool,
    /// What the controller is doing.
    pub mode: ControllerMode,
}

/// Everything the safety monitor looks at, at one instant. Plain data: the program fills it
/// from the drivers (see [`crate::convert`] for the control thread's part).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HealthSnapshot {
    /// The drive bus.
    pub drive_bus: BusHealth,
    /// The sensor bus (the same values as `drive_bus` when the two are one).
    pub sensor_bus: BusHealth,
    /// The drives, indexed by [`Side::index`].
    pub drives: [DriveHealth; 2],
    /// The handle sensors, indexed by [`Side::index`].
    pub jr3: [Jr3Health; 2],
    /// The laser.
    pub laser: LaserHealth,
    /// The feet tracker.
    pub feet: FeetHealth,
    /// The control thread.
    pub control: ControlThreadHealth,
}

impl HealthSnapshot {
    /// One drive.
    pub fn drive(&self, side: Side) -> &DriveHealth {
        &self.drives[side.index()]
    }

    /// One drive, to fill in.
    pub fn drive_mut(&mut self, side: Side) -> &mut DriveHealth {
        &mut self.drives[side.index()]
    }

    /// One handle sensor.
    pub fn jr3(&self, side: Side) -> &Jr3Health {
        &self.jr3[side.index()]
    }

    /// One handle sensor, to fill in.
    pub fn jr3_mut(&mut self, side: Side) -> &mut Jr3Health {
        &mut self.jr3[side.index()]
    }

    /// One bus.
    pub fn bus(&self, bus: Bus) -> &BusHealth {
        match bus {
            Bus::Drives => &self.drive_bus,
            Bus::Sensors => &self.sensor_bus,
        }
    }
}

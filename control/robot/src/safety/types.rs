//! The safety monitor's states, faults, events and requests.

use std::fmt;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::snapshot::{Bus, Side};

/// Where the robot stands, as far as safety goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SafetyState {
    /// Devices are being brought up; the drives are off.
    #[default]
    Starting,
    /// Ready, not moving; arms when the user grips both handles (and everything else is ready).
    Disarmed,
    /// The controller's commands reach the wheels.
    Armed,
    /// A controlled stop after the user let go: the control thread ramps to zero at the
    /// controller's stop deceleration, then the drives quick-stop and hold.
    Stopping,
    /// The controlled stop is complete; arms again like [`SafetyState::Disarmed`].
    Stopped,
    /// A fault stop, latched: nothing arms until the fault is cleared
    /// ([`super::SafetyMonitor::clear_fault`]).
    Fault,
}

impl SafetyState {
    /// The name used in logs and the status document.
    pub const fn name(self) -> &'static str {
        match self {
            SafetyState::Starting => "starting",
            SafetyState::Disarmed => "disarmed",
            SafetyState::Armed => "armed",
            SafetyState::Stopping => "stopping",
            SafetyState::Stopped => "stopped",
            SafetyState::Fault => "fault",
        }
    }
}

impl fmt::Display for SafetyState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// How a fault stops the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopKind {
    /// The control thread ramps to zero at the controller's stop deceleration, then the drives
    /// quick-stop (at standstill, or at `safety.stop_timeout_ms`): for faults of the sensors and
    /// the controller, where the drives and the control thread still work.
    Controlled,
    /// The drives quick-stop at once on their own ramp: for faults of the drives, the drive bus
    /// and the control thread, which can no longer be trusted to ramp.
    Quick,
}

/// A fault the safety monitor latches, with its cause.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Fault {
    /// A drive is in its CiA 402 fault state.
    DriveFault {
        /// Which drive.
        drive: Side,
    },
    /// A drive sent an EMCY.
    DriveEmcy {
        /// Which drive.
        drive: Side,
        /// Its error code (CiA 301 / 402, e.g. 0x8130 heartbeat lost).
        code: u16,
    },
    /// The master lost a drive's heartbeat.
    HeartbeatLost {
        /// Which drive.
        drive: Side,
    },
    /// No feedback from a drive within its `feedback_timeout_ms`.
    DriveFeedbackStale {
        /// Which drive.
        drive: Side,
    },
    /// A drive left *Operation enabled* while armed.
    DriveDisabled {
        /// Which drive.
        drive: Side,
    },
    /// A bus went bus-off.
    BusOff {
        /// Which bus.
        bus: Bus,
    },
    /// A bus went error-passive.
    BusErrorPassive {
        /// Which bus.
        bus: Bus,
    },
    /// No JR3 sample within `safety.jr3_stale_ms`.
    Jr3Stale {
        /// Which handle.
        handle: Side,
    },
    /// A JR3 sample is clipped while armed.
    Jr3Saturated {
        /// Which handle.
        handle: Side,
    },
    /// Too many lost JR3 sample pairs within the window.
    Jr3CounterGaps {
        /// Which handle.
        handle: Side,
        /// Pairs lost within `safety.jr3_counter_gap_window_ms`.
        gaps: u32,
    },
    /// A JR3 sensor lost its zero while armed (it restarted).
    Jr3NotZeroed {
        /// Which handle.
        handle: Side,
    },
    /// No laser scan within `safety.laser_stale_ms`.
    LaserStale,
    /// The tracker lost the user's feet while armed.
    FeetLost,
    /// No feet estimate within `safety.feet_stale_ms` while armed.
    FeetStale,
    /// No cycle report from the control thread within `safety.control_stale_ms`.
    ControlThreadStalled,
    /// Consecutive missed deadlines reached `safety.max_consecutive_overruns`.
    Overruns {
        /// How many in a row.
        consecutive: u32,
    },
    /// The controller stopped because its constraints conflict.
    ControllerConflict,
}

impl Fault {
    /// How this fault stops the robot.
    pub const fn stop_kind(&self) -> StopKind {
        match self {
            Fault::DriveFault { .. }
            | Fault::DriveEmcy { .. }
            | Fault::HeartbeatLost { .. }
            | Fault::DriveFeedbackStale { .. }
            | Fault::DriveDisabled { .. }
            | Fault::BusOff { bus: Bus::Drives }
            | Fault::BusErrorPassive { bus: Bus::Drives }
            | Fault::ControlThreadStalled
            | Fault::Overruns { .. } => StopKind::Quick,
            Fault::BusOff { bus: Bus::Sensors }
            | Fault::BusErrorPassive { bus: Bus::Sensors }
            | Fault::Jr3Stale { .. }
            | Fault::Jr3Saturated { .. }
            | Fault::Jr3CounterGaps { .. }
            | Fault::Jr3NotZeroed { .. }
            | Fault::LaserStale
            | Fault::FeetLost
            | Fault::FeetStale
            | Fault::ControllerConflict => StopKind::Controlled,
        }
    }

    /// The same kind of fault (ignoring its figures), to report each kind once.
    pub(crate) fn same_kind(&self, other: &Fault) -> bool {
        use Fault::*;
        match (self, other) {
            (DriveEmcy { drive: a, .. }, DriveEmcy { drive: b, .. }) => a == b,
            (Jr3CounterGaps { handle: a, .. }, Jr3CounterGaps { handle: b, .. }) => a == b,
            (Overruns { .. }, Overruns { .. }) => true,
            (a, b) => a == b,
        }
    }
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Fault::DriveFault { drive } => write!(f, "{} drive: in fault state", drive.name()),
            Fault::DriveEmcy { drive, code } => {
                write!(f, "{} drive: EMCY 0x{code:04X}", drive.name())
            }
            Fault::HeartbeatLost { drive } => {
                write!(f, "{} drive: heartbeat lost", drive.name())
            }
            Fault::DriveFeedbackStale { drive } => {
                write!(f, "{} drive: no feedback (TPDO1)", drive.name())
            }
            Fault::DriveDisabled { drive } => {
                write!(
                    f,
                    "{} drive: left operation enabled while armed",
                    drive.name()
                )
            }
            Fault::BusOff { bus } => write!(f, "{}: bus-off", bus.name()),
            Fault::BusErrorPassive { bus } => write!(f, "{}: error-passive", bus.name()),
            Fault::Jr3Stale { handle } => write!(f, "{} handle JR3: samples stale", handle.name()),
            Fault::Jr3Saturated { handle } => {
                write!(f, "{} handle JR3: saturated", handle.name())
            }
            Fault::Jr3CounterGaps { handle, gaps } => {
                write!(f, "{} handle JR3: {gaps} sample pairs lost", handle.name())
            }
            Fault::Jr3NotZeroed { handle } => {
                write!(
                    f,
                    "{} handle JR3: restarted, offsets not zeroed",
                    handle.name()
                )
            }
            Fault::LaserStale => f.write_str("laser: scans stale"),
            Fault::FeetLost => f.write_str("feet tracker: user's feet lost"),
            Fault::FeetStale => f.write_str("feet tracker: estimate stale"),
            Fault::ControlThreadStalled => f.write_str("control thread: no cycle reports"),
            Fault::Overruns { consecutive } => write!(
                f,
                "control thread: {consecutive} consecutive missed deadlines"
            ),
            Fault::ControllerConflict => {
                f.write_str("controller: constraints conflict (controlled stop)")
            }
        }
    }
}

/// A detected fault with when and in which state it was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FaultReport {
    /// The fault and its cause.
    pub fault: Fault,
    /// When the monitor detected it.
    pub detected_at: Instant,
    /// The state it was detected in.
    pub state: SafetyState,
    /// How the robot is stopped for it.
    pub stop: StopKind,
}

/// Why a controlled stop (hands off) or a fault stop began.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopCause {
    /// The user let go of a handle while armed.
    HandsOff,
    /// The program asked for it (shutdown).
    Requested,
    /// A fault.
    Fault(Fault),
}

/// What the monitor reports, for the program to log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SafetyEvent {
    /// The state changed.
    StateChanged {
        /// Before.
        from: SafetyState,
        /// After.
        to: SafetyState,
        /// When.
        at: Instant,
    },
    /// A new fault (the first one of a fault stop is its cause; later ones are reported too).
    FaultDetected(FaultReport),
    /// A stop handed over to the drives' quick stop: at standstill, or because it did not reach
    /// standstill within `safety.stop_timeout_ms`.
    StopFinished {
        /// Why the stop began.
        cause: StopCause,
        /// Measured standstill was reached (false: timed out).
        standstill: bool,
        /// From the start of the stop.
        took: Duration,
    },
    /// The fault was cleared by request; the robot is disarmed.
    FaultCleared {
        /// When.
        at: Instant,
    },
}

/// A request to the control thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlRequest {
    /// Follow the controller (the runtime resets it to rest first).
    Arm,
    /// Ramp to zero at the controller's stop deceleration and disarm.
    Disarm,
    /// Ramp to zero and latch the stop, for this fault (sticky: a later arm is refused until
    /// [`ControlRequest::ClearFaultStop`]).
    FaultStop(Fault),
    /// Leave the latched fault stop (to disarmed).
    ClearFaultStop,
}

/// A request to both drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveRequest {
    /// Power stage on, *Operation enabled*, following the control thread's targets (zero
    /// while it is disarmed).
    Enable,
    /// Powered at zero speed, not following targets (halt): the robot waits without rolling.
    Hold,
    /// The drives' own quick stop ramp, then stay in *Quick stop active* holding zero speed.
    QuickStop,
    /// Power stage off; the wheels roll freely.
    Disable,
    /// Reset the drives' fault state (rising edge of controlword bit 7).
    ResetFaults,
}

/// A request from the monitor: to the control thread or to the drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// For the control thread (`RuntimeControl`).
    Control(ControlRequest),
    /// For both drives (the CANopen bus handle).
    Drives(DriveRequest),
}

impl Request {
    /// A request that lets the robot move (arm, enable).
    pub(crate) fn allows_motion(&self) -> bool {
        matches!(
            self,
            Request::Control(ControlRequest::Arm) | Request::Drives(DriveRequest::Enable)
        )
    }

    /// A request that stops or keeps the robot still.
    pub(crate) fn stops(&self) -> bool {
        matches!(
            self,
            Request::Control(ControlRequest::Disarm | ControlRequest::FaultStop(_))
                | Request::Drives(
                    DriveRequest::Hold | DriveRequest::QuickStop | DriveRequest::Disable
                )
        )
    }
}

/// Which arming conditions hold now (for the status display and the program's log).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ArmingReadiness {
    /// Both drives are in *Operation enabled* with no fault.
    pub drives_enabled: bool,
    /// Both JR3 sensors are zeroed, fresh and not saturated.
    pub jr3_ready: bool,
    /// The feet are tracked with a fresh estimate.
    pub feet_tracked: bool,
    /// Both handles are held.
    pub hands_on: bool,
    /// For how long both handles have been held by a grip that can arm (a grip that was already
    /// there when the monitor became ready does not count until it is let go), ms.
    pub held_for_ms: u64,
    /// No fault is latched and no device fault is present.
    pub no_fault: bool,
}

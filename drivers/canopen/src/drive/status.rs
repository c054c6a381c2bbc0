//! What the driver tells the application about one drive: phase, goal, events, feedback and
//! the status snapshot.

use std::time::Instant;

use crate::cia402::{DriveState, Statusword};
use crate::emcy::Emcy;
use crate::master::heartbeat::Liveness;
use crate::nmt::NmtState;
use crate::node::NodeId;

use super::DriveError;

/// Where the driver is with this drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DrivePhase {
    /// Waiting for the boot-up message.
    WaitingBootUp,
    /// Writing the configuration.
    Configuring,
    /// Reading the configuration back.
    Verifying,
    /// Started (NMT start sent); PDOs flow.
    Running,
    /// Boot failed; waits for the next boot-up to try again.
    Failed,
}

/// What the application asks of the power state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Goal {
    /// Power off (Switch on disabled).
    Disabled,
    /// Operation enabled, following velocity targets.
    Enabled,
    /// Quick stop (and, with 0x605A = 5..8, hold in Quick stop active).
    QuickStop,
}

/// Something the driver noticed about the drive.
#[derive(Debug, Clone, PartialEq)]
pub enum DriveEvent {
    /// Configured, verified and started.
    Started,
    /// The power state changed (from the statusword).
    StateChanged {
        /// Before.
        from: Option<DriveState>,
        /// Now.
        to: Option<DriveState>,
    },
    /// An EMCY arrived.
    Emcy(Emcy),
    /// The drive's NMT state changed (from its heartbeat).
    NmtChanged(NmtState),
    /// The drive's heartbeat came back.
    HeartbeatRecovered,
    /// An error: boot failure, lost heartbeat, enable timeout, reboot, fault.
    Error(DriveError),
    /// The drive's watchdog is not configured (configuration waived it).
    WatchdogWaived,
    /// A TPDO whose length does not match its mapping.
    BadPdo {
        /// PDO number.
        number: u8,
        /// Its length.
        len: usize,
    },
}

/// Feedback from the drive's TPDOs, in SI at the wheel, with receive timestamps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveFeedback {
    /// The statusword.
    pub statusword: Statusword,
    /// The power state it encodes.
    pub state: Option<DriveState>,
    /// Velocity actual in drive units.
    pub velocity_raw: i32,
    /// Wheel velocity, rad/s (positive = forward on either side).
    pub wheel_velocity: f64,
    /// Position actual in encoder counts, when mapped.
    pub position_counts: Option<i32>,
    /// Wheel angle, rad, when mapped.
    pub wheel_position: Option<f64>,
    /// Torque actual, per mille of rated torque, when mapped.
    pub torque_per_mille: Option<i16>,
    /// Wheel torque, N m, when mapped and the rated torque is configured.
    pub wheel_torque: Option<f64>,
    /// When the statusword (TPDO1) arrived.
    pub received: Instant,
    /// When the position arrived.
    pub position_received: Option<Instant>,
}

/// A snapshot of one drive for the application.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveStatus {
    /// The drive's name.
    pub name: String,
    /// Its node id.
    pub node: NodeId,
    /// Where the driver is.
    pub phase: DrivePhase,
    /// The last NMT state heard in a heartbeat.
    pub nmt: Option<NmtState>,
    /// Whether its heartbeat is heard.
    pub heartbeat: Liveness,
    /// The power state from the last statusword.
    pub state: Option<DriveState>,
    /// What the application asks for.
    pub goal: Goal,
    /// Halt bit requested.
    pub halt: bool,
    /// The last EMCY and when it arrived.
    pub last_emcy: Option<(Emcy, Instant)>,
    /// The last error.
    pub error: Option<DriveError>,
    /// How many times the drive rebooted while in use.
    pub reboots: u32,
    /// Whether TPDO1 arrived within the feedback timeout at the last SYNC.
    pub feedback_fresh: bool,
    /// Whether the master holds the drive in its quick stop until standstill before it
    /// disables it (its heartbeat lost, or it left *Operational*): `goal` is already
    /// *disabled*, the controlword still quick stop.
    pub disabling_at_standstill: bool,
}

/// The parts of [`DriveStatus`] that change, cheap to compare: the bus driver publishes a
/// new status only when this differs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct StatusKey {
    pub(super) phase: DrivePhase,
    pub(super) nmt: Option<NmtState>,
    pub(super) heartbeat: Liveness,
    pub(super) state: Option<DriveState>,
    pub(super) goal: Goal,
    pub(super) halt: bool,
    pub(super) last_emcy: Option<Instant>,
    pub(super) errors: u32,
    pub(super) reboots: u32,
    pub(super) feedback_fresh: bool,
    pub(super) disabling_at_standstill: bool,
}

//! The configuration of one bus: master node, cycle, heartbeat, bitrate and load limit, who
//! sends the cycle, and the drives.

use std::time::Duration;

use crate::budget::{self, BudgetError, BusBudget};
use crate::drive::DriveError;
use crate::drive_config::{DriveConfig, DriveWatchdog};
use crate::node::NodeId;

/// Who sends SYNC and the RPDOs each cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CycleSource {
    /// The bus task does, on tokio's timer (millisecond resolution). Simple; for tests, tools
    /// and setups without a real-time control thread.
    Task,
    /// The application's real-time control thread does, through a [`crate::CyclicWriter`]
    /// ([`crate::BusHandle::cyclic_writer`]) right after it computed the cycle's command:
    /// one clock owns the cycle. The bus task keeps everything else (boot, SDO, NMT,
    /// heartbeats, EMCY, TPDO feedback) and supervises the writer.
    External(ExternalCycle),
}

/// How the bus task and an external cyclic writer watch each other.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExternalCycle {
    /// When the writer has sent no cycle for this long (once it has started), the bus task
    /// declares it stalled and quick-stops every running drive over SDO: a drive in a velocity
    /// mode would hold its last target otherwise. The drives stay in quick stop until the
    /// application enables them again.
    pub writer_timeout: Duration,
    /// When the bus task has not run its supervision for this long (it checks the feedback
    /// every cycle), the writer takes the targets to zero: the decision that a drive may move
    /// must be fresh.
    pub supervision_timeout: Duration,
    /// The wheel deceleration, rad/s², at which the writer takes a drive's target to zero when
    /// the drive may not move (no fresh supervision, the bus task gone, its feedback stale),
    /// from the last target it sent. In cyclic synchronous velocity mode the drive follows
    /// each target as hard as its current limit allows: a step to zero is its hardest stop,
    /// on a wheel a user walks behind. Infinite (the default): a step, for a drive that ramps
    /// on its own (profile velocity) or a setup without a stop deceleration of its own.
    pub stop_ramp_rad_s2: f64,
}

impl Default for ExternalCycle {
    /// 20 ms each: twenty cycles at 1 kHz, the drives' feedback timeout.
    fn default() -> Self {
        ExternalCycle {
            writer_timeout: Duration::from_millis(20),
            supervision_timeout: Duration::from_millis(20),
            stop_ramp_rad_s2: f64::INFINITY,
        }
    }
}

/// Configuration of one bus and its drives.
#[derive(Debug, Clone, PartialEq)]
pub struct BusConfig {
    /// The master's node id (the drives watch its heartbeat).
    pub master_node: NodeId,
    /// Control period: SYNC and PDO exchange.
    pub sync_period: Duration,
    /// SYNC counter overflow value (2..=240), or `None` for empty SYNCs.
    pub sync_counter: Option<u8>,
    /// The master's heartbeat period.
    pub master_heartbeat_period: Duration,
    /// Bitrate, for the bus budget.
    pub bitrate: u32,
    /// Largest acceptable average bus load (fraction, 0.70 = 70 %).
    pub max_bus_load: f64,
    /// Who sends SYNC and the RPDOs.
    pub cycle: CycleSource,
    /// The drives.
    pub drives: Vec<DriveConfig>,
}

impl BusConfig {
    /// The rollator's default: master node 127, 1 kHz, 1 Mbit/s, master heartbeat every
    /// 20 ms (the drives' 100 ms consumer timeout tolerates four lost ones), 70 % load limit,
    /// the cycle sent by the bus task.
    pub fn new(drives: Vec<DriveConfig>) -> Self {
        BusConfig {
            master_node: NodeId::new(127).expect("valid"),
            sync_period: Duration::from_millis(1),
            sync_counter: None,
            master_heartbeat_period: Duration::from_millis(20),
            bitrate: 1_000_000,
            max_bus_load: 0.70,
            cycle: CycleSource::Task,
            drives,
        }
    }

    /// The same bus with the cycle sent by the application's real-time thread
    /// ([`CycleSource::External`] with the default timeouts).
    pub fn external_cycle(mut self) -> Self {
        self.cycle = CycleSource::External(ExternalCycle::default());
        self
    }

    /// Checks node ids, each drive, the cycle's timeouts and the bus budget.
    pub fn validate(&self) -> Result<BusBudget, BusConfigError> {
        if self.drives.is_empty() {
            return Err(BusConfigError::NoDrives);
        }
        if self.drives.len() > usize::from(u8::MAX) {
            return Err(BusConfigError::Invalid("at most 255 drives on one bus"));
        }
        for (k, d) in self.drives.iter().enumerate() {
            if d.node == self.master_node {
                return Err(BusConfigError::NodeCollision {
                    node: d.node,
                    what: format!("drive {} and the master (`master_node`)", d.name),
                });
            }
            if let Some(other) = self.drives[..k].iter().find(|o| o.node == d.node) {
                return Err(BusConfigError::NodeCollision {
                    node: d.node,
                    what: format!("drives {} and {}", other.name, d.name),
                });
            }
            if let Some(other) = self.drives[..k].iter().find(|o| o.name == d.name) {
                return Err(BusConfigError::NameCollision {
                    name: d.name.clone(),
                    nodes: (other.node, d.node),
                });
            }
            d.validate().map_err(BusConfigError::Drive)?;
            if let DriveWatchdog::Required { timeout } = d.watchdog
                && timeout <= self.master_heartbeat_period
            {
                return Err(BusConfigError::Drive(DriveError::Config {
                    node: d.node,
                    name: d.name.clone(),
                    key: "watchdog.timeout",
                    reason: format!(
                        "{timeout:?} must exceed the master heartbeat period {:?}",
                        self.master_heartbeat_period
                    ),
                }));
            }
        }
        if self.sync_period.is_zero() {
            return Err(BusConfigError::Invalid("sync_period must be above zero"));
        }
        if let CycleSource::External(e) = self.cycle {
            if e.writer_timeout <= self.sync_period {
                return Err(BusConfigError::Invalid(
                    "cycle.writer_timeout must exceed sync_period",
                ));
            }
            if e.supervision_timeout <= self.sync_period {
                return Err(BusConfigError::Invalid(
                    "cycle.supervision_timeout must exceed sync_period",
                ));
            }
            if e.stop_ramp_rad_s2.is_nan() || e.stop_ramp_rad_s2 <= 0.0 {
                return Err(BusConfigError::Invalid(
                    "cycle.stop_ramp_rad_s2 must be above zero (infinite: a step)",
                ));
            }
        }
        budget::check(
            &self.drives,
            self.sync_period,
            self.sync_counter.is_some(),
            self.master_heartbeat_period,
            self.bitrate,
            self.max_bus_load,
        )
        .map_err(BusConfigError::Budget)
    }
}

/// A bus configuration that cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BusConfigError {
    /// No drive configured.
    #[error("no drives configured")]
    NoDrives,
    /// Two nodes with one id.
    #[error("node id {node} used twice: {what}")]
    NodeCollision {
        /// The id.
        node: NodeId,
        /// Who collides.
        what: String,
    },
    /// Two drives with one name (drives are looked up by name).
    #[error("drive name {name:?} used twice: {} and {}", nodes.0, nodes.1)]
    NameCollision {
        /// The name.
        name: String,
        /// The two drives' nodes.
        nodes: (NodeId, NodeId),
    },
    /// A drive's configuration.
    #[error(transparent)]
    Drive(DriveError),
    /// The bus budget.
    #[error(transparent)]
    Budget(BudgetError),
    /// Another bad value.
    #[error("bus configuration: {0}")]
    Invalid(&'static str),
}

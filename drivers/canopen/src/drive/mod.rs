//! The CiA 402 wheel drive driver, without I/O: boot (boot-up, configuration over SDO with
//! read-back, NMT start), the power state machine toward the application's goal, velocity
//! targets in SI, typed feedback, EMCY, heartbeat supervision, reconfiguration after a reboot.
//!
//! [`Drive`] is a [`Machine`] fed the drive's decoded messages ([`Message`]) and the clock;
//! the bus core ([`crate::BusCore`]) routes each drive its own messages, calls
//! [`Drive::on_sync`] every SYNC it sends (or [`Drive::run_cycle`] when the cycle is
//! external) and sends whatever `poll_transmit` gives.
//!
//! The parts: [`boot`] (the configuration plan and its steps), [`cycle`] (the per-SYNC
//! command), [`status`] (what the application sees), [`error`].

mod boot;
mod cycle;
mod error;
mod status;
#[cfg(test)]
mod tests;

use std::collections::VecDeque;
use std::time::Instant;

use rollator_can::CanFrame;
use rollator_time::Machine;

use crate::Message;
use crate::cia402::{self, Controlword, DriveState, Statusword};
use crate::drive_config::DriveConfig;
use crate::emcy::Emcy;
use crate::master::heartbeat::{HeartbeatConsumer, HeartbeatEvent};
use crate::master::sdo_client::{SdoClient, SdoOutcome, SdoTransfer, TransferId};
use crate::nmt::{Heartbeat, NmtCommand, NmtFrame, NmtState, NmtTarget};
use crate::node::NodeId;
use crate::sdo::SdoResponse;

use boot::{Action, Step, build_plan};
pub use cycle::CycleCommand;
pub use error::DriveError;
pub(crate) use status::StatusKey;
pub use status::{DriveEvent, DriveFeedback, DrivePhase, DriveStatus, Goal};

#[derive(Debug)]
enum Phase {
    NotStarted,
    WaitingBootUp { deadline: Instant },
    Configuring { step: usize, transfer: TransferId },
    Running,
    Failed,
}

/// The driver of one CiA 402 drive.
#[derive(Debug)]
pub struct Drive {
    config: DriveConfig,
    master: NodeId,
    plan: Vec<Step>,
    sdo: SdoClient,
    heartbeat: HeartbeatConsumer,
    phase: Phase,
    goal: Goal,
    halt: bool,
    fault_reset_requested: bool,
    target: f64,
    target_set_at: Option<Instant>,
    last_controlword: Controlword,
    statusword: Option<Statusword>,
    feedback: Option<DriveFeedback>,
    last_emcy: Option<(Emcy, Instant)>,
    error: Option<DriveError>,
    errors: u32,
    reboots: u32,
    enable_since: Option<Instant>,
    /// The master decided to disable a drive that may be moving (lost heartbeat, left
    /// *Operational*): since when it is held in its quick stop until standstill.
    disable_at_standstill: Option<Instant>,
    feedback_fresh: bool,
    transmit: VecDeque<CanFrame>,
    events: VecDeque<DriveEvent>,
    foreign: VecDeque<SdoOutcome>,
    /// Transfers the driver started itself outside the boot (the emergency quick stop).
    internal: Vec<TransferId>,
    /// Raw values of the last TPDO, reused to avoid allocating per frame.
    scratch: [u64; 8],
}

impl Drive {
    /// A driver for the drive in `config`, supervised by master node `master` (whose
    /// heartbeat the drive watches). Call [`Drive::start`] to begin.
    pub fn new(config: DriveConfig, master: NodeId) -> Result<Self, DriveError> {
        config.validate()?;
        let plan = build_plan(&config, master);
        Ok(Drive {
            sdo: SdoClient::new(config.node, config.sdo),
            heartbeat: HeartbeatConsumer::new(config.node, config.heartbeat_timeout),
            plan,
            master,
            phase: Phase::NotStarted,
            goal: Goal::Disabled,
            halt: false,
            fault_reset_requested: false,
            target: 0.0,
            target_set_at: None,
            last_controlword: Controlword(0),
            statusword: None,
            feedback: None,
            last_emcy: None,
            error: None,
            errors: 0,
            reboots: 0,
            enable_since: None,
            disable_at_standstill: None,
            feedback_fresh: false,
            transmit: VecDeque::new(),
            events: VecDeque::new(),
            foreign: VecDeque::new(),
            internal: Vec::new(),
            scratch: [0; 8],
            config,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DriveConfig {
        &self.config
    }

    /// The node id.
    pub fn node(&self) -> NodeId {
        self.config.node
    }

    /// The master node id this drive is told to watch.
    pub fn master(&self) -> NodeId {
        self.master
    }

    /// Starts the boot: NMT reset node (when configured), then wait for the boot-up.
    pub fn start(&mut self, now: Instant) {
        if self.config.reset_at_start {
            self.transmit.push_back(
                NmtFrame {
                    command: NmtCommand::ResetNode,
                    target: NmtTarget::Node(self.config.node),
                }
                .encode(),
            );
        }
        self.phase = Phase::WaitingBootUp {
            deadline: now + self.config.boot_timeout,
        };
    }

    /// Where the driver is.
    pub fn phase(&self) -> DrivePhase {
        match self.phase {
            Phase::NotStarted | Phase::WaitingBootUp { .. } => DrivePhase::WaitingBootUp,
            Phase::Configuring { step, .. } => {
                if matches!(self.plan[step].action, Action::Verify(_)) {
                    DrivePhase::Verifying
                } else {
                    DrivePhase::Configuring
                }
            }
            Phase::Running => DrivePhase::Running,
            Phase::Failed => DrivePhase::Failed,
        }
    }

    /// Asks for Operation enabled. It also ends the master's own stop before a disable
    /// (see [`Drive::disabling_at_standstill`]): the application has its say.
    pub fn enable(&mut self) {
        if self.goal != Goal::Enabled {
            self.enable_since = None;
        }
        self.goal = Goal::Enabled;
        self.disable_at_standstill = None;
    }

    /// Asks for Switch on disabled (power off). While the master holds the drive in its
    /// quick stop before disabling it ([`Drive::disabling_at_standstill`]), the power goes off
    /// at standstill as the master's decision has it, not earlier.
    pub fn disable(&mut self) {
        self.goal = Goal::Disabled;
    }

    /// Asks for a quick stop. While the master holds the drive in its quick stop before
    /// disabling it, this changes nothing: the drive is switched off at standstill.
    pub fn quick_stop(&mut self) {
        self.goal = Goal::QuickStop;
    }

    /// Whether the master, having decided to disable the drive (its heartbeat lost, or it
    /// left *Operational*), holds it in its quick stop (controlword 0x0002, which a drive in
    /// *Quick stop active* keeps, and a drive in *Fault reaction active* ignores) until its
    /// measured speed is under [`DriveConfig::standstill_wheel_speed`], for at most
    /// [`DriveConfig::standstill_timeout`]: cutting the power of a rolling wheel drops its
    /// holding brake onto it. Then the drive is disabled, and stays so until the application
    /// enables it.
    pub fn disabling_at_standstill(&self) -> bool {
        self.disable_at_standstill.is_some()
    }

    /// Sets or clears the halt bit (stop on the halt ramp, stay enabled).
    pub fn set_halt(&mut self, halt: bool) {
        self.halt = halt;
    }

    /// Asks for a fault reset (sent as a rising edge of controlword bit 7 while in Fault).
    pub fn fault_reset(&mut self) {
        self.fault_reset_requested = true;
        if self.goal != Goal::Enabled {
            return;
        }
        self.enable_since = None;
    }

    /// Sets the wheel velocity target in rad/s (clamped to the configured limit).
    pub fn set_target(&mut self, wheel_rad_per_s: f64, now: Instant) -> Result<(), DriveError> {
        if !wheel_rad_per_s.is_finite() {
            self.target = 0.0;
            return Err(DriveError::InvalidTarget {
                node: self.config.node,
                name: self.config.name.clone(),
                value: wheel_rad_per_s,
            });
        }
        let max = self.config.max_wheel_speed;
        self.target = wheel_rad_per_s.clamp(-max, max);
        self.target_set_at = Some(now);
        Ok(())
    }

    /// The latest feedback.
    pub fn feedback(&self) -> Option<DriveFeedback> {
        self.feedback
    }

    /// A status snapshot.
    pub fn status(&self) -> DriveStatus {
        DriveStatus {
            name: self.config.name.clone(),
            node: self.config.node,
            phase: self.phase(),
            nmt: self.heartbeat.last_state(),
            heartbeat: self.heartbeat.liveness(),
            state: self.statusword.and_then(|s| s.state()),
            goal: self.goal,
            halt: self.halt,
            last_emcy: self.last_emcy,
            error: self.error.clone(),
            reboots: self.reboots,
            feedback_fresh: self.feedback_fresh,
            disabling_at_standstill: self.disabling_at_standstill(),
        }
    }

    /// A cheap fingerprint of [`Drive::status`].
    pub(crate) fn status_key(&self) -> StatusKey {
        StatusKey {
            phase: self.phase(),
            nmt: self.heartbeat.last_state(),
            heartbeat: self.heartbeat.liveness(),
            state: self.statusword.and_then(|s| s.state()),
            goal: self.goal,
            halt: self.halt,
            last_emcy: self.last_emcy.map(|(_, t)| t),
            errors: self.errors,
            reboots: self.reboots,
            feedback_fresh: self.feedback_fresh,
            disabling_at_standstill: self.disabling_at_standstill(),
        }
    }

    /// Queues an application SDO transfer (it shares the drive's one SDO channel with the
    /// configuration); its outcome comes from [`Drive::poll_sdo_outcome`].
    pub fn submit_sdo(&mut self, transfer: SdoTransfer, now: Instant) -> TransferId {
        let id = self.sdo.submit(transfer, now);
        self.drain_sdo(now);
        id
    }

    /// The next finished application SDO transfer.
    pub fn poll_sdo_outcome(&mut self) -> Option<SdoOutcome> {
        self.foreign.pop_front()
    }

    /// Handles an SDO response from the drive.
    pub fn handle_sdo_response(&mut self, response: &SdoResponse, now: Instant) {
        self.sdo.handle_input(response, now);
        self.drain_sdo(now);
    }

    /// Handles a heartbeat or boot-up from the drive.
    pub fn handle_heartbeat(&mut self, heartbeat: &Heartbeat, now: Instant) {
        self.heartbeat.handle_heartbeat(heartbeat, now);
        self.drain_heartbeat(now);
        // Without a reset at start, a drive that is already up counts as booted.
        if !self.config.reset_at_start
            && !heartbeat.is_boot_up()
            && matches!(self.phase, Phase::WaitingBootUp { .. })
        {
            self.begin_configuration(now);
        }
        self.drain_sdo(now);
    }

    /// Handles an EMCY from the drive.
    pub fn handle_emcy(&mut self, emcy: &Emcy, now: Instant) {
        self.last_emcy = Some((*emcy, now));
        self.events.push_back(DriveEvent::Emcy(*emcy));
    }

    /// Handles TPDO `number` from the drive, received at `timestamp`.
    pub fn handle_tpdo(&mut self, number: u8, payload: &[u8], timestamp: Instant) {
        let Some(pdo) = self.config.tpdos.get(number as usize - 1) else {
            return;
        };
        if !pdo.is_enabled() {
            return;
        }
        if pdo.unpack(payload, &mut self.scratch).is_none() {
            self.events.push_back(DriveEvent::BadPdo {
                number,
                len: payload.len(),
            });
            return;
        }
        let units = self.config.units;
        let previous_state = self.statusword.and_then(|s| s.state());
        let mut fb = self.feedback.unwrap_or(DriveFeedback {
            statusword: Statusword(0),
            state: None,
            velocity_raw: 0,
            wheel_velocity: 0.0,
            position_counts: None,
            wheel_position: None,
            torque_per_mille: None,
            wheel_torque: None,
            received: timestamp,
            position_received: None,
        });
        for (m, raw) in pdo.mapping.iter().zip(self.scratch) {
            match m.object {
                a if a == cia402::STATUSWORD => {
                    let sw = Statusword(raw as u16);
                    fb.statusword = sw;
                    fb.state = sw.state();
                    fb.received = timestamp;
                    self.statusword = Some(sw);
                }
                a if a == cia402::VELOCITY_ACTUAL => {
                    fb.velocity_raw = raw as u32 as i32;
                    fb.wheel_velocity = units.drive_velocity_to_wheel(fb.velocity_raw);
                }
                a if a == cia402::POSITION_ACTUAL => {
                    let counts = raw as u32 as i32;
                    fb.position_counts = Some(counts);
                    fb.wheel_position = Some(units.counts_to_wheel_angle(counts));
                    fb.position_received = Some(timestamp);
                }
                a if a == cia402::TORQUE_ACTUAL => {
                    let t = raw as u16 as i16;
                    fb.torque_per_mille = Some(t);
                    fb.wheel_torque = units.torque_to_wheel(t);
                }
                _ => {}
            }
        }
        self.feedback = Some(fb);
        let state = self.statusword.and_then(|s| s.state());
        if state != previous_state {
            self.on_state_change(previous_state, state);
        }
    }

    /// Stops the drive without the cyclic writer: the goal becomes quick stop, and the
    /// quick-stop controlword (0x0002) is written to 0x6040 over SDO, ahead of nothing but the
    /// transfer in flight. For a cycle that stopped: a drive in a velocity mode would hold its
    /// last target otherwise.
    pub fn emergency_quick_stop(&mut self, now: Instant) {
        self.goal = Goal::QuickStop;
        if !matches!(self.phase, Phase::Running) {
            return;
        }
        let write = SdoTransfer::Download(
            cia402::CONTROLWORD,
            crate::cia402::Command::QuickStop
                .controlword()
                .0
                .to_le_bytes()
                .to_vec(),
        );
        let id = self.sdo.submit(write, now);
        self.internal.push(id);
        self.drain_sdo(now);
    }

    fn drain_heartbeat(&mut self, now: Instant) {
        while let Some(event) = self.heartbeat.poll_event() {
            match event {
                HeartbeatEvent::BootUp => self.on_boot_up(now),
                HeartbeatEvent::StateChanged { from, to } => {
                    self.events.push_back(DriveEvent::NmtChanged(to));
                    let running = matches!(self.phase, Phase::Running);
                    if to == NmtState::Operational && running && self.error_is_boot_related() {
                        self.error = None;
                        self.errors += 1;
                    }
                    if running
                        && from == Some(NmtState::Operational)
                        && matches!(to, NmtState::PreOperational | NmtState::Stopped)
                    {
                        self.on_left_operational(to, now);
                    }
                }
                HeartbeatEvent::Recovered => self.events.push_back(DriveEvent::HeartbeatRecovered),
                HeartbeatEvent::Lost { last_state, .. } => {
                    // The drive is gone: whatever it does now, it must not be re-enabled
                    // without the application's say; it is disabled once it stands still.
                    self.disable_once_still(now);
                    self.feedback_fresh = false;
                    self.report(DriveError::HeartbeatLost {
                        node: self.config.node,
                        name: self.config.name.clone(),
                        timeout: self.config.heartbeat_timeout,
                        last_state,
                    });
                }
            }
        }
    }

    /// The master's own decision to switch the drive off, on a lost heartbeat or when it
    /// left *Operational*: at once if it cannot be moving (its power stage off, in *Fault*,
    /// nothing heard of its state) or its fresh feedback says it stands still; otherwise it
    /// is held in its quick stop until it does ([`Drive::disabling_at_standstill`]). The goal
    /// is *disabled* from now on either way.
    fn disable_once_still(&mut self, now: Instant) {
        self.goal = Goal::Disabled;
        if self.disable_at_standstill.is_none() && self.may_be_moving(now) {
            tracing::info!(
                drive = %self.config.name,
                node = self.config.node.raw(),
                "holding the drive in its quick stop until standstill before disabling it"
            );
            self.disable_at_standstill = Some(now);
        }
    }

    /// Whether the drive may be turning its wheel: in *Operation enabled*, *Quick stop
    /// active* or *Fault reaction active* (the power stage on), unless its feedback, fresh,
    /// says it stands still.
    fn may_be_moving(&self, now: Instant) -> bool {
        let powered = matches!(
            self.statusword.and_then(|s| s.state()),
            Some(
                DriveState::OperationEnabled
                    | DriveState::QuickStopActive
                    | DriveState::FaultReactionActive
            )
        );
        powered && !self.measured_standstill(now)
    }

    /// Fresh feedback (within the feedback timeout) under the standstill speed.
    fn measured_standstill(&self, now: Instant) -> bool {
        self.feedback.is_some_and(|f| {
            now.saturating_duration_since(f.received) <= self.config.feedback_timeout
                && f.wheel_velocity.abs() < self.config.standstill_wheel_speed
        })
    }

    /// Once a cycle while the drive is held in its quick stop before the master disables it:
    /// ends the hold at standstill, when the drive's power stage is off by itself (a fault,
    /// *Switch on disabled*), or after the timeout.
    fn progress_disable_at_standstill(&mut self, now: Instant) {
        let Some(since) = self.disable_at_standstill else {
            return;
        };
        let waited = now.saturating_duration_since(since);
        let timed_out = waited >= self.config.standstill_timeout;
        if self.may_be_moving(now) && !timed_out {
            return;
        }
        self.disable_at_standstill = None;
        self.goal = Goal::Disabled;
        if timed_out && self.may_be_moving(now) {
            tracing::warn!(
                drive = %self.config.name,
                node = self.config.node.raw(),
                "no standstill within {:?} of the quick stop: disabling the drive anyway",
                self.config.standstill_timeout
            );
        } else {
            tracing::info!(
                drive = %self.config.name,
                node = self.config.node.raw(),
                "disabling the drive {waited:?} after its quick stop began"
            );
        }
    }

    /// Without PDOs the drive gets no controlword: start it again, to be powered off (once it
    /// stands still), so that it moves only when the application enables it.
    fn on_left_operational(&mut self, state: NmtState, now: Instant) {
        self.disable_once_still(now);
        self.feedback_fresh = false;
        self.report(DriveError::LeftOperational {
            node: self.config.node,
            name: self.config.name.clone(),
            state,
        });
        self.transmit.push_back(
            NmtFrame {
                command: NmtCommand::Start,
                target: NmtTarget::Node(self.config.node),
            }
            .encode(),
        );
    }

    fn on_state_change(&mut self, from: Option<DriveState>, to: Option<DriveState>) {
        self.events.push_back(DriveEvent::StateChanged { from, to });
        if to == Some(DriveState::Fault) {
            self.report(DriveError::Fault {
                node: self.config.node,
                name: self.config.name.clone(),
                emcy: self.last_emcy.map(|(e, _)| e),
            });
        }
        if to == Some(DriveState::OperationEnabled) {
            self.enable_since = None;
        }
    }

    fn error_is_boot_related(&self) -> bool {
        matches!(
            self.error,
            Some(
                DriveError::Rebooted { .. }
                    | DriveError::HeartbeatLost { .. }
                    | DriveError::LeftOperational { .. }
            )
        )
    }

    fn report(&mut self, error: DriveError) {
        tracing::warn!(drive = %self.config.name, node = self.config.node.raw(), "{error}");
        self.error = Some(error.clone());
        self.errors += 1;
        self.events.push_back(DriveEvent::Error(error));
    }

    fn on_boot_up(&mut self, now: Instant) {
        // A boot-up before the drive runs (the power-on one crossing the reset, or one after a
        // failed boot) just restarts the configuration; only one while running is a reboot.
        let unexpected = matches!(self.phase, Phase::Running);
        // The drive lost its configuration and its state: start over, powered off.
        self.phase = Phase::Failed;
        self.sdo.cancel_all("the drive rebooted");
        self.drain_sdo(now);
        self.statusword = None;
        self.feedback = None;
        self.feedback_fresh = false;
        self.goal = Goal::Disabled;
        // Its power stage went off with the reboot.
        self.disable_at_standstill = None;
        self.fault_reset_requested = false;
        self.last_controlword = Controlword(0);
        if unexpected {
            self.reboots += 1;
            self.report(DriveError::Rebooted {
                node: self.config.node,
                name: self.config.name.clone(),
            });
        }
        self.begin_configuration(now);
    }

    fn drain_sdo(&mut self, now: Instant) {
        while let Some(outcome) = self.sdo.poll_event() {
            if let Some(k) = self.internal.iter().position(|id| *id == outcome.id) {
                self.internal.swap_remove(k);
                if let Err(e) = outcome.result {
                    tracing::warn!(drive = %self.config.name, "emergency quick stop over SDO failed: {e}");
                }
                continue;
            }
            match self.phase {
                Phase::Configuring { step, transfer } if transfer == outcome.id => {
                    self.on_step_done(step, outcome, now)
                }
                // The application's transfers (and configuration transfers cancelled by a
                // reboot, which the bus driver does not know and drops).
                _ => self.foreign.push_back(outcome),
            }
        }
        while let Some(f) = self.sdo.poll_transmit() {
            self.transmit.push_back(f);
        }
    }
}

impl Machine for Drive {
    /// A decoded frame; messages about other nodes are ignored.
    type Input = Message;
    type Transmit = CanFrame;
    type Event = DriveEvent;

    fn handle_input(&mut self, message: &Message, now: Instant) {
        let node = self.config.node;
        match message {
            Message::Heartbeat(hb) if hb.node == node => self.handle_heartbeat(hb, now),
            Message::SdoResponse { node: n, response } if *n == node => {
                self.handle_sdo_response(response, now)
            }
            Message::Tpdo {
                node: n,
                number,
                data,
            } if *n == node => self.handle_tpdo(*number, data.data(), now),
            Message::Emcy { node: n, emcy } if *n == node => self.handle_emcy(emcy, now),
            _ => {}
        }
    }

    fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.transmit.pop_front()
    }

    /// The boot timeout, the SDO answer in flight and the heartbeat timeout, whichever is first.
    fn poll_timeout(&self) -> Option<Instant> {
        let boot = match self.phase {
            Phase::WaitingBootUp { deadline } => Some(deadline),
            _ => None,
        };
        [boot, self.sdo.poll_timeout(), self.heartbeat.poll_timeout()]
            .into_iter()
            .flatten()
            .min()
    }

    /// SDO timeouts, heartbeat loss, boot timeout.
    fn handle_timeout(&mut self, now: Instant) {
        self.sdo.handle_timeout(now);
        self.drain_sdo(now);
        self.heartbeat.handle_timeout(now);
        self.drain_heartbeat(now);
        if let Phase::WaitingBootUp { deadline } = self.phase
            && now >= deadline
        {
            self.phase = Phase::Failed;
            self.report(DriveError::BootUpTimeout {
                node: self.config.node,
                name: self.config.name.clone(),
                waited: self.config.boot_timeout,
            });
        }
    }

    fn poll_event(&mut self) -> Option<DriveEvent> {
        self.events.pop_front()
    }
}

//! The cyclic part of the drive driver: once per SYNC period, the checks (fresh feedback,
//! enable timeout) and the command that goes into the RPDO.

use std::time::Instant;

use rollator_can::{CanFrame, DataFrame};

use crate::cia402::{self, Command, Controlword, DriveState};

use super::{Drive, DriveError, Goal, Phase};

/// What one drive gets in one cycle, from the driver's power state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleCommand {
    /// The controlword of the cycle's RPDO.
    pub controlword: Controlword,
    /// Whether the target velocity may be non-zero: the application wants the drive enabled,
    /// it is Operation enabled, and its feedback is fresh.
    pub motion_allowed: bool,
}

impl Drive {
    /// The cycle's checks and command, for a bus whose RPDOs are packed elsewhere (the
    /// external cyclic writer); [`Drive::on_sync`] is the same with the RPDOs queued here.
    /// `None` while the drive is not running (no RPDOs then). `delivered` says whether the
    /// controlword returned last time has reached the drive: the fault reset's rising edge
    /// advances only then, so that the drive sees both levels.
    pub fn run_cycle(&mut self, now: Instant, delivered: bool) -> Option<CycleCommand> {
        if !matches!(self.phase, Phase::Running) {
            return None;
        }
        self.feedback_fresh = self.feedback.is_some_and(|f| {
            now.saturating_duration_since(f.received) <= self.config.feedback_timeout
        });
        self.progress_disable_at_standstill(now);
        let state = self.statusword.and_then(|s| s.state());
        if self.goal == Goal::Enabled {
            let since = *self.enable_since.get_or_insert(now);
            // A fault is reported by itself and waits for the application's fault reset.
            let faulted = matches!(
                state,
                Some(DriveState::Fault | DriveState::FaultReactionActive)
            ) && !self.fault_reset_requested;
            if faulted {
                self.enable_since = Some(now);
            } else if state != Some(DriveState::OperationEnabled)
                && now.saturating_duration_since(since) > self.config.enable_timeout
            {
                self.goal = Goal::Disabled;
                self.report(DriveError::EnableTimeout {
                    node: self.config.node,
                    name: self.config.name.clone(),
                    state: state.map_or("an unknown state".to_string(), |s| s.to_string()),
                    waited: self.config.enable_timeout,
                });
            }
        }
        let controlword = self.next_controlword(state, delivered);
        self.last_controlword = controlword;
        Some(CycleCommand {
            controlword,
            motion_allowed: self.goal == Goal::Enabled
                && state == Some(DriveState::OperationEnabled)
                && self.feedback_fresh,
        })
    }

    /// Called right after each SYNC the bus task sends: runs the cycle and queues the RPDOs,
    /// with the application's target when motion is allowed and the target is recent (set
    /// within the command timeout), zero otherwise.
    pub fn on_sync(&mut self, now: Instant) {
        let Some(command) = self.run_cycle(now, true) else {
            return;
        };
        let commanded = self
            .target_set_at
            .is_some_and(|t| now.saturating_duration_since(t) <= self.config.command_timeout);
        let target = if command.motion_allowed && commanded {
            self.config.units.wheel_velocity_to_drive(self.target)
        } else {
            0
        };
        for k in 0..4 {
            let pdo = &self.config.rpdos[k];
            if !pdo.is_enabled() {
                continue;
            }
            let mut values = [0u64; 8];
            for (slot, m) in values.iter_mut().zip(&pdo.mapping) {
                *slot = if m.object == cia402::CONTROLWORD {
                    command.controlword.0 as u64
                } else if m.object == cia402::TARGET_VELOCITY {
                    target as u32 as u64
                } else {
                    0
                };
            }
            let frame: DataFrame = pdo.pack(self.config.node, &values);
            self.transmit.push_back(CanFrame::Data(frame));
        }
    }

    /// The controlword of the last cycle.
    pub fn last_controlword(&self) -> Controlword {
        self.last_controlword
    }

    fn next_controlword(&mut self, state: Option<DriveState>, delivered: bool) -> Controlword {
        if state == Some(DriveState::Fault) {
            if !self.fault_reset_requested {
                return Command::DisableVoltage.controlword();
            }
            if !delivered {
                // Hold the level until the drive has seen it.
                return self.last_controlword;
            }
            // The reset acts on a rising edge: drop bit 7 for one cycle if it is still set.
            return if self.last_controlword.fault_reset() {
                Command::DisableVoltage.controlword()
            } else {
                Command::FaultReset.controlword()
            };
        }
        if state.is_some() {
            self.fault_reset_requested = false;
        }
        if self.disable_at_standstill.is_some() {
            // The master's disable waits for the standstill (see `disabling_at_standstill`).
            return Command::QuickStop.controlword();
        }
        match self.goal {
            Goal::Disabled => Command::DisableVoltage.controlword(),
            Goal::QuickStop => Command::QuickStop.controlword(),
            Goal::Enabled => {
                let command = match state {
                    Some(DriveState::OperationEnabled) => Command::EnableOperation,
                    Some(s) => s
                        .next_command_toward_enabled()
                        .unwrap_or(Command::DisableVoltage),
                    None => Command::DisableVoltage,
                };
                command.controlword().with_halt(self.halt)
            }
        }
    }
}

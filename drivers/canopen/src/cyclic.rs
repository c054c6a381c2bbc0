//! The cycle on the real-time control thread: [`CyclicWriter`] (SYNC and the drives' RPDOs)
//! and [`SyncWriter`] (SYNC alone, for a sensor bus), and the lock-free hand-over between
//! them and the bus task.
//!
//! With [`crate::CycleSource::External`] one clock owns the cycle, as in EtherCAT and
//! ros2_control masters: the control thread wakes on its deadline, computes, and then calls
//! [`CyclicWriter::write_cycle`], which sends SYNC and each running drive's RPDOs through a
//! non-blocking [`TrySend`] on the same thread. The bus task keeps the rest and decides, per
//! drive, what the writer may send:
//!
//! * the controlword, chosen by the CiA 402 state machine of [`crate::Drive`] toward the
//!   application's goal (enable, quick stop, halt, fault reset, disable);
//! * whether the drive is running (configured and started: otherwise it gets no RPDO, as while
//!   it reboots and is reconfigured);
//! * whether it may move: the application wants it enabled, it is Operation enabled, and its
//!   TPDO feedback is fresh. Otherwise its target goes to zero, whatever the control thread
//!   asks, at [`crate::ExternalCycle::stop_ramp_rad_s2`] from the last one it sent.
//!
//! Each drive's three facts are one atomic word, published by the bus task at each of its
//! supervision ticks (one per SYNC period) and read by the writer each cycle, so the writer
//! never sees half of an update. The writer counts its cycles and its failures in atomics that
//! the bus task and the application read ([`WriterStats`]). Both sides watch each other:
//! the writer takes every target to zero when the bus task's ticks stop
//! ([`crate::ExternalCycle::supervision_timeout`], or at once when the bus task is gone), and
//! the bus task quick-stops the drives over SDO when the writer's cycles stop
//! ([`crate::ExternalCycle::writer_timeout`]).
//!
//! The writer's cycle never allocates, locks or blocks (a counting-allocator test proves it);
//! everything it needs is built at boot from the bus configuration.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU32, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use rollator_can::{CanFrame, CanId, DataFrame, TransportErrorKind, TrySend};

use crate::bus::{BusConfig, CycleSource, DriveId, ExternalCycle};
use crate::cia402::{self, Controlword};
use crate::drive::Drive;
use crate::drive_config::DriveUnits;
use crate::master::heartbeat::SyncCounter;

/// Keeps what one side writes off the other side's cache line.
#[derive(Debug, Default)]
#[repr(align(64))]
struct Padded<T>(T);

impl<T> std::ops::Deref for Padded<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.0
    }
}

/// What a writer counts, written by the writer only.
#[derive(Debug, Default)]
struct Counters {
    cycles: AtomicU64,
    frames: AtomicU64,
    sync_failures: AtomicU64,
    rpdo_failures: AtomicU64,
    invalid_targets: AtomicU64,
    /// The kind of the last failure, [`kind_code`]; 0 = none yet.
    last_failure: AtomicU8,
}

/// A writer's counters, readable from any thread (cheap to clone).
#[derive(Debug, Clone, Default)]
pub struct CycleCounters(Arc<Padded<Counters>>);

impl CycleCounters {
    /// What the writer has counted so far.
    pub fn snapshot(&self) -> WriterStats {
        let c = &self.0;
        WriterStats {
            cycles: c.cycles.load(Ordering::Acquire),
            frames_sent: c.frames.load(Ordering::Relaxed),
            sync_failures: c.sync_failures.load(Ordering::Relaxed),
            rpdo_failures: c.rpdo_failures.load(Ordering::Relaxed),
            invalid_targets: c.invalid_targets.load(Ordering::Relaxed),
            last_failure: kind_from_code(c.last_failure.load(Ordering::Relaxed)),
        }
    }

    fn cycles(&self) -> u64 {
        self.0.cycles.load(Ordering::Acquire)
    }
}

/// What a cyclic writer has done since it was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WriterStats {
    /// Cycles written (each a SYNC attempt).
    pub cycles: u64,
    /// Frames the sender took.
    pub frames_sent: u64,
    /// SYNCs the sender refused.
    pub sync_failures: u64,
    /// RPDOs the sender refused.
    pub rpdo_failures: u64,
    /// Targets that were not finite numbers (sent as zero).
    pub invalid_targets: u64,
    /// Why the last refused frame was refused.
    pub last_failure: Option<TransportErrorKind>,
}

fn kind_code(kind: TransportErrorKind) -> u8 {
    match kind {
        TransportErrorKind::Closed => 1,
        TransportErrorKind::BusDown => 2,
        TransportErrorKind::WouldBlock => 3,
        TransportErrorKind::Unsupported => 5,
        _ => 4,
    }
}

fn kind_from_code(code: u8) -> Option<TransportErrorKind> {
    Some(match code {
        0 => return None,
        1 => TransportErrorKind::Closed,
        2 => TransportErrorKind::BusDown,
        3 => TransportErrorKind::WouldBlock,
        5 => TransportErrorKind::Unsupported,
        _ => TransportErrorKind::Io,
    })
}

/// What one cycle did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CycleReport {
    /// Frames the sender took.
    pub sent: u16,
    /// Frames the sender refused.
    pub failed: u16,
    /// Why the first refused frame was refused.
    pub first_failure: Option<TransportErrorKind>,
    /// The bus was shut down: nothing was sent.
    pub stopped: bool,
}

impl CycleReport {
    fn note(&mut self, result: Result<(), TransportErrorKind>) -> Result<(), TransportErrorKind> {
        match result {
            Ok(()) => self.sent += 1,
            Err(kind) => {
                self.failed += 1;
                self.first_failure.get_or_insert(kind);
            }
        }
        result
    }
}

/// One drive's command word as the bus task publishes it: the controlword in the low 16 bits,
/// then "running" and "may move".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct DriveCommand {
    pub(crate) controlword: Controlword,
    pub(crate) running: bool,
    pub(crate) motion_allowed: bool,
}

const RUNNING: u32 = 1 << 16;
const MOTION: u32 = 1 << 17;

impl DriveCommand {
    fn pack(self) -> u32 {
        u32::from(self.controlword.0)
            | if self.running { RUNNING } else { 0 }
            | if self.motion_allowed { MOTION } else { 0 }
    }

    fn unpack(word: u32) -> Self {
        DriveCommand {
            controlword: Controlword(word as u16),
            running: word & RUNNING != 0,
            motion_allowed: word & MOTION != 0,
        }
    }
}

/// Shared between the bus task and the writer.
#[derive(Debug)]
pub(crate) struct CycleShared {
    /// Written by the writer.
    counters: CycleCounters,
    /// Written by the bus task: one increment per supervision tick.
    supervision: Padded<AtomicU64>,
    /// The shutdown is complete: the writer sends nothing more.
    stopped: AtomicBool,
    /// The bus task is gone (ended or aborted): targets are zero from now on.
    orphaned: AtomicBool,
    /// Only one writer per bus.
    writer_taken: AtomicBool,
    drives: Box<[Padded<AtomicU32>]>,
}

/// Where the controlword and the target velocity sit in one RPDO.
#[derive(Debug, Clone, Copy)]
struct RpdoLayout {
    id: CanId,
    len: u8,
    controlword_at: Option<u8>,
    target_at: Option<u8>,
}

impl RpdoLayout {
    /// The RPDO's frame. Objects other than the controlword and the target are zero, as in the
    /// task-driven cycle.
    fn frame(&self, controlword: Controlword, target: i32) -> CanFrame {
        let mut buf = [0u8; 8];
        if let Some(at) = self.controlword_at {
            let at = usize::from(at);
            buf[at..at + 2].copy_from_slice(&controlword.0.to_le_bytes());
        }
        if let Some(at) = self.target_at {
            let at = usize::from(at);
            buf[at..at + 4].copy_from_slice(&target.to_le_bytes());
        }
        let data = DataFrame::new(self.id, &buf[..usize::from(self.len)])
            .expect("validated to fit 8 bytes");
        CanFrame::Data(data)
    }
}

/// One drive as the writer sees it.
#[derive(Debug, Clone)]
struct DriveLayout {
    name: String,
    units: DriveUnits,
    max_wheel_speed: f64,
    rpdos: [Option<RpdoLayout>; 4],
}

/// What a writer needs, built once from the configuration.
#[derive(Debug)]
pub(crate) struct CyclicPlan {
    drives: Vec<DriveLayout>,
    sync_counter: Option<u8>,
    /// Cycles without a supervision tick after which targets are zero.
    supervision_limit: u32,
    /// How much a target that must go to zero may fall per cycle, wheel rad/s
    /// ([`ExternalCycle::stop_ramp_rad_s2`] times the period; infinite: at once).
    stop_step: f64,
    pub(crate) shared: Arc<CycleShared>,
}

impl CyclicPlan {
    /// The plan for a validated configuration with an external cycle.
    pub(crate) fn new(config: &BusConfig, external: &ExternalCycle) -> Self {
        let drives: Vec<DriveLayout> = config
            .drives
            .iter()
            .map(|d| {
                let mut rpdos = [None; 4];
                for (slot, pdo) in rpdos.iter_mut().zip(&d.rpdos) {
                    if !pdo.is_enabled() {
                        continue;
                    }
                    let mut at = 0u8;
                    let mut layout = RpdoLayout {
                        id: CanId::standard(pdo.cob_id_for(d.node)).expect("validated 11-bit id"),
                        len: pdo.payload_bytes(),
                        controlword_at: None,
                        target_at: None,
                    };
                    for m in &pdo.mapping {
                        if m.object == cia402::CONTROLWORD && m.bits == 16 {
                            layout.controlword_at = Some(at);
                        } else if m.object == cia402::TARGET_VELOCITY && m.bits == 32 {
                            layout.target_at = Some(at);
                        }
                        at += m.bits / 8;
                    }
                    *slot = Some(layout);
                }
                DriveLayout {
                    name: d.name.clone(),
                    units: d.units,
                    max_wheel_speed: d.max_wheel_speed,
                    rpdos,
                }
            })
            .collect();
        let period = config.sync_period.as_nanos().max(1);
        let supervision_limit =
            u32::try_from(external.supervision_timeout.as_nanos() / period).unwrap_or(u32::MAX);
        let shared = Arc::new(CycleShared {
            counters: CycleCounters::default(),
            supervision: Padded(AtomicU64::new(0)),
            stopped: AtomicBool::new(false),
            orphaned: AtomicBool::new(false),
            writer_taken: AtomicBool::new(false),
            drives: (0..drives.len())
                .map(|_| Padded(AtomicU32::new(0)))
                .collect(),
        });
        CyclicPlan {
            drives,
            sync_counter: config.sync_counter,
            supervision_limit,
            stop_step: external.stop_ramp_rad_s2 * config.sync_period.as_secs_f64(),
            shared,
        }
    }

    /// The writer's counters.
    pub(crate) fn counters(&self) -> &CycleCounters {
        &self.shared.counters
    }
}

/// Why a cyclic writer cannot be had.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum WriterError {
    /// The bus sends its own cycle.
    #[error(
        "this bus sends its own cycle (CycleSource::Task); a cyclic writer needs CycleSource::External"
    )]
    NotExternal,
    /// The bus's one writer was handed out already.
    #[error("the bus's cyclic writer was taken already: one writer per bus")]
    Taken,
    /// No drive with this id on this bus.
    #[error("no drive {0} on this bus")]
    NoSuchDrive(DriveId),
}

/// The real-time thread's half of the cycle of one drive bus: SYNC, then each running drive's
/// RPDOs, through a non-blocking [`TrySend`]. Get it from [`crate::BusHandle::cyclic_writer`]
/// (or [`crate::BusCore::cyclic_writer`]) at boot; move it to the control thread.
///
/// Each cycle: [`CyclicWriter::set_target`] for each drive (wheel rad/s, positive forward on
/// either side, converted with the drive's units, gear and sign and clamped to its
/// `max_wheel_speed` as the task-driven cycle does), then [`CyclicWriter::write_cycle`]. A
/// drive's target goes out only while the bus task allows it to move (see the module docs);
/// otherwise its target goes to zero, at [`ExternalCycle::stop_ramp_rad_s2`] from the last one
/// sent.
#[derive(Debug)]
pub struct CyclicWriter<S> {
    sender: S,
    plan: Arc<CyclicPlan>,
    targets: Box<[f64]>,
    /// Per drive, the wheel target of its last RPDO (rad/s): where a ramp to zero starts.
    sent: Box<[f64]>,
    sync: SyncCounter,
    last_supervision: u64,
    unsupervised_cycles: u32,
}

impl<S: TrySend> CyclicWriter<S> {
    pub(crate) fn new(plan: Arc<CyclicPlan>, sender: S) -> Result<Self, WriterError> {
        if plan.shared.writer_taken.swap(true, Ordering::AcqRel) {
            return Err(WriterError::Taken);
        }
        Ok(CyclicWriter {
            sender,
            targets: vec![0.0; plan.drives.len()].into_boxed_slice(),
            sent: vec![0.0; plan.drives.len()].into_boxed_slice(),
            sync: SyncCounter::new(plan.sync_counter),
            last_supervision: 0,
            unsupervised_cycles: 0,
            plan,
        })
    }

    /// The drive called `name`.
    pub fn drive(&self, name: &str) -> Option<DriveId> {
        self.plan
            .drives
            .iter()
            .position(|d| d.name == name)
            .map(DriveId::from_index)
    }

    /// Every drive, in configuration order, with its name.
    pub fn drives(&self) -> impl Iterator<Item = (DriveId, &str)> {
        self.plan
            .drives
            .iter()
            .enumerate()
            .map(|(k, d)| (DriveId::from_index(k), d.name.as_str()))
    }

    /// Sets a drive's wheel velocity target in rad/s for this and the following cycles. A value
    /// that is not a finite number becomes zero and is counted
    /// ([`WriterStats::invalid_targets`]).
    pub fn set_target(&mut self, drive: DriveId, wheel_rad_per_s: f64) -> Result<(), WriterError> {
        let k = drive.index();
        let (Some(slot), Some(layout)) = (self.targets.get_mut(k), self.plan.drives.get(k)) else {
            return Err(WriterError::NoSuchDrive(drive));
        };
        *slot = if wheel_rad_per_s.is_finite() {
            wheel_rad_per_s.clamp(-layout.max_wheel_speed, layout.max_wheel_speed)
        } else {
            self.plan
                .counters()
                .0
                .invalid_targets
                .fetch_add(1, Ordering::Relaxed);
            0.0
        };
        Ok(())
    }

    /// Sends one cycle: SYNC, then the RPDOs of every running drive. Never blocks, never
    /// allocates; a refused frame is counted and the cycle goes on.
    pub fn write_cycle(&mut self) -> CycleReport {
        let plan = &*self.plan;
        let shared = &*plan.shared;
        let counters = &plan.shared.counters.0;
        let mut report = CycleReport::default();
        if shared.stopped.load(Ordering::Acquire) {
            report.stopped = true;
            return report;
        }
        let tick = shared.supervision.load(Ordering::Acquire);
        if tick != self.last_supervision {
            self.last_supervision = tick;
            self.unsupervised_cycles = 0;
        } else {
            self.unsupervised_cycles = self.unsupervised_cycles.saturating_add(1);
        }
        let supervised = tick > 0
            && self.unsupervised_cycles <= plan.supervision_limit
            && !shared.orphaned.load(Ordering::Acquire);
        let sync = self.sync.next_sync().encode();
        if let Err(kind) = report.note(self.sender.try_send(&sync)) {
            counters.sync_failures.fetch_add(1, Ordering::Relaxed);
            counters
                .last_failure
                .store(kind_code(kind), Ordering::Relaxed);
        }
        let drives = plan.drives.iter().zip(&*self.targets).zip(&*shared.drives);
        for (((layout, target), word), sent) in drives.zip(self.sent.iter_mut()) {
            let command = DriveCommand::unpack(word.load(Ordering::Acquire));
            if !command.running {
                *sent = 0.0;
                continue;
            }
            *sent = if command.motion_allowed && supervised {
                *target
            } else {
                toward_zero(*sent, plan.stop_step)
            };
            let raw = layout.units.wheel_velocity_to_drive(*sent);
            for rpdo in layout.rpdos.iter().flatten() {
                let frame = rpdo.frame(command.controlword, raw);
                if let Err(kind) = report.note(self.sender.try_send(&frame)) {
                    counters.rpdo_failures.fetch_add(1, Ordering::Relaxed);
                    counters
                        .last_failure
                        .store(kind_code(kind), Ordering::Relaxed);
                }
            }
        }
        counters
            .frames
            .fetch_add(u64::from(report.sent), Ordering::Relaxed);
        counters.cycles.fetch_add(1, Ordering::Release);
        report
    }

    /// The counters, for the async side (clone it at boot).
    pub fn counters(&self) -> CycleCounters {
        self.plan.counters().clone()
    }

    /// The sender.
    pub fn sender(&self) -> &S {
        &self.sender
    }

    /// The sender, e.g. to read its own counters or, in a test, what it recorded.
    pub fn sender_mut(&mut self) -> &mut S {
        &mut self.sender
    }
}

/// `value` moved toward zero by at most `step` (infinite: zero at once).
fn toward_zero(value: f64, step: f64) -> f64 {
    if value.abs() <= step {
        0.0
    } else {
        value - step.copysign(value)
    }
}

/// SYNC alone, from the real-time thread, for a bus without CANopen drives: the sensor bus,
/// where JR3 sensors in sync mode answer each SYNC with a sample.
#[derive(Debug)]
pub struct SyncWriter<S> {
    sender: S,
    sync: SyncCounter,
    counters: CycleCounters,
}

impl<S: TrySend> SyncWriter<S> {
    /// A writer of empty SYNCs (`counter: None`) or of SYNCs with a counter that wraps after
    /// `counter` (2..=240).
    pub fn new(sender: S, counter: Option<u8>) -> Self {
        SyncWriter {
            sender,
            sync: SyncCounter::new(counter),
            counters: CycleCounters::default(),
        }
    }

    /// Sends one SYNC; never blocks, never allocates. A refusal is counted and returned.
    pub fn write_sync(&mut self) -> Result<(), TransportErrorKind> {
        let c = &self.counters.0;
        let sync = self.sync.next_sync().encode();
        let result = self.sender.try_send(&sync);
        match result {
            Ok(()) => {
                c.frames.fetch_add(1, Ordering::Relaxed);
            }
            Err(kind) => {
                c.sync_failures.fetch_add(1, Ordering::Relaxed);
                c.last_failure.store(kind_code(kind), Ordering::Relaxed);
            }
        }
        c.cycles.fetch_add(1, Ordering::Release);
        result
    }

    /// The counters, for the async side (clone it at boot).
    pub fn counters(&self) -> CycleCounters {
        self.counters.clone()
    }

    /// The sender.
    pub fn sender(&self) -> &S {
        &self.sender
    }
}

/// The cyclic writer as the bus task sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum WriterState {
    /// No cycle written yet.
    NotStarted,
    /// Cycles come.
    Running,
    /// No cycle within the writer timeout: the drives were quick-stopped.
    Stalled,
}

#[derive(Debug, Clone, Copy, Default)]
struct Published {
    word: u32,
    /// The writer's cycle count when `word` changed.
    at_cycle: u64,
}

/// The bus task's half: publishes each drive's command once per period and watches the
/// writer.
#[derive(Debug)]
pub(crate) struct CycleSupervisor {
    plan: Arc<CyclicPlan>,
    timeouts: ExternalCycle,
    period: Duration,
    next_tick: Option<Instant>,
    seen_cycles: u64,
    last_progress: Option<Instant>,
    state: WriterState,
    published: Vec<Published>,
}

impl CycleSupervisor {
    pub(crate) fn new(plan: Arc<CyclicPlan>, timeouts: ExternalCycle, period: Duration) -> Self {
        CycleSupervisor {
            published: vec![Published::default(); plan.drives.len()],
            plan,
            timeouts,
            period,
            next_tick: None,
            seen_cycles: 0,
            last_progress: None,
            state: WriterState::NotStarted,
        }
    }

    pub(crate) fn plan(&self) -> &Arc<CyclicPlan> {
        &self.plan
    }

    pub(crate) fn state(&self) -> WriterState {
        self.state
    }

    /// Cycles the writer has written.
    pub(crate) fn cycles(&self) -> u64 {
        self.plan.counters().cycles()
    }

    pub(crate) fn start(&mut self, now: Instant) {
        self.next_tick = Some(now);
    }

    pub(crate) fn poll_timeout(&self) -> Option<Instant> {
        self.next_tick
    }

    /// One supervision tick, when due: watch the writer, run every drive's cycle and publish
    /// its command. Returns the writer's new state if it changed.
    pub(crate) fn handle_timeout(
        &mut self,
        now: Instant,
        drives: &mut [Drive],
    ) -> Option<WriterState> {
        let due = self.next_tick?;
        if now < due {
            return None;
        }
        self.next_tick = Some(crate::master::heartbeat::next_period_after(
            due,
            self.period,
            now,
        ));
        let cycles = self.cycles();
        let mut change = None;
        if cycles != self.seen_cycles {
            self.seen_cycles = cycles;
            self.last_progress = Some(now);
            if self.state != WriterState::Running {
                if self.state == WriterState::Stalled {
                    tracing::warn!("the cyclic writer runs again after a stall");
                }
                self.state = WriterState::Running;
                change = Some(WriterState::Running);
            }
        } else if self.state == WriterState::Running
            && self
                .last_progress
                .is_some_and(|t| now.saturating_duration_since(t) > self.timeouts.writer_timeout)
        {
            tracing::error!(
                "the cyclic writer sent no cycle for {:?}: quick-stopping every drive over SDO",
                self.timeouts.writer_timeout
            );
            self.state = WriterState::Stalled;
            change = Some(WriterState::Stalled);
            for d in drives.iter_mut() {
                d.emergency_quick_stop(now);
            }
        }
        let shared = &self.plan.shared;
        for ((drive, published), word) in drives
            .iter_mut()
            .zip(self.published.iter_mut())
            .zip(shared.drives.iter())
        {
            // The writer reads a word, sends it and then counts the cycle: a cycle counted two
            // after the change was sent with the new word.
            let delivered = cycles >= published.at_cycle + 2;
            let command = match drive.run_cycle(now, delivered) {
                Some(c) => DriveCommand {
                    controlword: c.controlword,
                    running: true,
                    motion_allowed: c.motion_allowed,
                },
                None => DriveCommand::default(),
            };
            let packed = command.pack();
            if packed != published.word {
                *published = Published {
                    word: packed,
                    at_cycle: cycles,
                };
                word.store(packed, Ordering::Release);
            }
        }
        shared.supervision.fetch_add(1, Ordering::Release);
        change
    }

    /// The writer is to send nothing more (the shutdown is complete).
    pub(crate) fn stop_writer(&self) {
        self.plan.shared.stopped.store(true, Ordering::Release);
    }
}

impl Drop for CycleSupervisor {
    /// The bus task is gone: from now on the writer sends zero targets.
    fn drop(&mut self) {
        self.plan.shared.orphaned.store(true, Ordering::Release);
    }
}

/// The supervisor for an external cycle, or none.
pub(crate) fn supervisor_for(config: &BusConfig) -> Option<CycleSupervisor> {
    match config.cycle {
        CycleSource::Task => None,
        CycleSource::External(external) => Some(CycleSupervisor::new(
            Arc::new(CyclicPlan::new(config, &external)),
            external,
            config.sync_period,
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_drive_command_survives_packing() {
        for command in [
            DriveCommand::default(),
            DriveCommand {
                controlword: Controlword(0x010F),
                running: true,
                motion_allowed: true,
            },
            DriveCommand {
                controlword: Controlword(0x0080),
                running: true,
                motion_allowed: false,
            },
        ] {
            assert_eq!(DriveCommand::unpack(command.pack()), command);
        }
    }

    #[test]
    fn failure_kinds_survive_their_codes() {
        for kind in [
            TransportErrorKind::Closed,
            TransportErrorKind::BusDown,
            TransportErrorKind::WouldBlock,
            TransportErrorKind::Io,
            TransportErrorKind::Unsupported,
        ] {
            assert_eq!(kind_from_code(kind_code(kind)), Some(kind));
        }
        assert_eq!(kind_from_code(0), None);
    }
}

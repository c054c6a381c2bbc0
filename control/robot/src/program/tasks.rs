//! The running program's async tasks: the bridges from the drivers to the control thread's
//! exchange, the bus monitors, the safety monitor's task and the diagnostics drain.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use rollator_can::bus_load::{Stuffing, bits_of};
use rollator_can::{
    BusEvent, CanFrame, CanTransport, TransportError, TransportErrorKind, bus_event,
};
use rollator_canopen::{BusHandle, DriveEvent, DriveId, SyncWriter};
use rollator_control::{FeetMeasurement, Odometry, WheelSpeeds};
use rollator_feet_tracking::{FeetTracker, Ranges, ScanView, TrackStatus};
use rollator_jr3::{HandleForceEstimator, Jr3Driver, Jr3Event, PairingStats, WrenchSample};
use rollator_runtime::{
    CycleRecord, CycleReport, DiagnosticsLog, FaultCode, FeetSample, HandleSample, Latest,
    OdometrySample, Publisher, RuntimeControl,
};
use rollator_scip::LaserHandle;
use rollator_time::Machine;
use tokio::sync::{broadcast, mpsc, oneshot, watch};

use super::transport::{AnySender, AnyTransport};
use super::{StopReport, now};
use crate::convert;
use crate::notify::Notifier;
use crate::safety::{
    BusState, ControlRequest, DriveRequest, Fault, FeetHealth, HealthSnapshot, Request,
    SafetyEvent, SafetyMonitor, SafetyState, Side,
};
use crate::status::StatusDocument;
use crate::summary::{ControllerMode, Device, DeviceCounters, HealthAggregator, HealthSummary};

/// What the tasks share with the safety and diagnostics tasks (the async side only; the
/// control thread never sees this lock).
#[derive(Debug, Default)]
pub(crate) struct SharedHealth {
    pub(crate) jr3: [Jr3Shared; 2],
    pub(crate) laser_last_scan: Option<Instant>,
    pub(crate) laser_scans: u64,
    pub(crate) laser_dropped: u64,
    pub(crate) feet: FeetHealth,
    pub(crate) sensor_bus: BusState,
    pub(crate) bus_bits: [Option<u64>; 2],
    pub(crate) drive_frames: [DeviceCounters; 2],
    pub(crate) safety: SafetyState,
    pub(crate) controller: ControllerMode,
    pub(crate) summary: Option<HealthSummary>,
}

#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct Jr3Shared {
    pub(crate) latest: Option<WrenchSample>,
    pub(crate) zeroed: bool,
    pub(crate) pairing: PairingStats,
    pub(crate) vertical_n: f64,
}

pub(crate) fn lock(shared: &Mutex<SharedHealth>) -> MutexGuard<'_, SharedHealth> {
    shared.lock().unwrap_or_else(|e| e.into_inner())
}

/// Sends the bus's SYNC at `period` on tokio's timer until aborted: the JR3 sensors' clock
/// while they are initialised, before the control thread sends it.
pub(crate) async fn temporary_sync(mut writer: SyncWriter<AnySender>, period: Duration) {
    let mut tick = tokio::time::interval(period.max(Duration::from_millis(1)));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tick.tick().await;
        let _ = writer.write_sync();
    }
}

/// Both JR3 drivers: every sample goes through the handle force estimator to the control
/// thread (stamped with the sample's receive time); health goes to the shared state. Gives the
/// drivers back when told to stop (to send them STOP).
pub(crate) async fn handles(
    drivers: [Jr3Driver<AnyTransport>; 2],
    nodes: [u8; 2],
    mut estimator: HandleForceEstimator,
    mut publisher: Publisher<HandleSample>,
    shared: Arc<Mutex<SharedHealth>>,
    mut stop: watch::Receiver<bool>,
) -> [Jr3Driver<AnyTransport>; 2] {
    let [mut left, mut right] = drivers;
    let spans = Side::BOTH
        .map(|side| tracing::info_span!("jr3", handle = side.name(), node = nodes[side.index()]));
    let mut latest: [Option<WrenchSample>; 2] = [None; 2];
    {
        let mut s = lock(&shared);
        for side in Side::BOTH {
            s.jr3[side.index()].zeroed = true;
        }
    }
    loop {
        let (side, event) = tokio::select! {
            event = left.next_event() => (Side::Left, event),
            event = right.next_event() => (Side::Right, event),
            _ = stop.changed() => break,
        };
        let i = side.index();
        let pairing = match side {
            Side::Left => left.pairing_stats(),
            Side::Right => right.pairing_stats(),
        };
        let _entered = spans[i].enter();
        match event {
            Ok(Jr3Event::Sample(sample)) => {
                latest[i] = Some(sample);
                let forces =
                    estimator.update(latest[0].as_ref(), latest[1].as_ref(), sample.received_at);
                let mut s = lock(&shared);
                let j = &mut s.jr3[i];
                j.latest = Some(sample);
                j.pairing = pairing;
                if let Ok(forces) = forces {
                    publisher.publish(HandleSample {
                        force: forces.driving_force_n,
                        moment: forces.yaw_moment_nm,
                        stamp: sample.received_at,
                    });
                    for side in Side::BOTH {
                        s.jr3[side.index()].vertical_n = forces.vertical_n[side.index()];
                    }
                }
            }
            Ok(Jr3Event::Initialised { full_scales }) => {
                tracing::info!(?full_scales, "re-initialised and zeroed");
                lock(&shared).jr3[i].zeroed = true;
            }
            Ok(Jr3Event::Rebooted { .. }) => {
                tracing::warn!("sensor rebooted: re-initialising (offsets not zeroed)");
                lock(&shared).jr3[i].zeroed = false;
            }
            Ok(Jr3Event::InitFailed(error)) => {
                tracing::error!(error = %crate::error_chain(&error), "re-initialisation failed");
                lock(&shared).jr3[i].zeroed = false;
            }
            Ok(Jr3Event::Stale { last_sample, .. }) => {
                tracing::warn!(?last_sample, "samples stale")
            }
            Ok(Jr3Event::Fresh { .. }) => tracing::info!("samples fresh again"),
            Ok(other) => tracing::debug!(event = ?other, "jr3 event"),
            Err(error) => {
                tracing::error!(error = %crate::error_chain(&error), "jr3 driver error");
                // A transport that fails keeps failing: do not spin on it.
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        }
    }
    [left, right]
}

/// Laser scans -> the feet tracker -> the control thread (the measurement stamped with the
/// scan's time). Gives the driver back when told to stop (to switch the laser off).
pub(crate) async fn feet(
    mut laser: LaserHandle,
    mut tracker: FeetTracker,
    mut publisher: Publisher<FeetSample>,
    shared: Arc<Mutex<SharedHealth>>,
    epoch: Instant,
    mut stop: watch::Receiver<bool>,
) -> LaserHandle {
    let mut ranges: Vec<f64> = Vec::with_capacity(1100);
    let mut sequence = 0u64;
    let mut last_status = None;
    loop {
        let scan = tokio::select! {
            scan = laser.next_scan() => scan,
            _ = stop.changed() => break,
        };
        let Some(scan) = scan else {
            tracing::error!(last_error = ?laser.status().last_error, "laser driver stopped");
            break;
        };
        let received = now();
        let stamp = scan.stamp.or(scan.received).unwrap_or(received);
        ranges.clear();
        ranges.extend(
            scan.readings
                .iter()
                .map(|r| r.range_m().map_or(f64::NAN, f64::from)),
        );
        let view = ScanView::uniform(
            stamp.saturating_duration_since(epoch).as_secs_f64(),
            Ranges::Metres(&ranges),
            scan.first_angle_rad,
            scan.angle_increment_rad,
        );
        let estimate = tracker.update(&view);
        let status = laser.status();
        let mut s = lock(&shared);
        s.laser_last_scan = Some(received);
        s.laser_scans = status.scans;
        s.laser_dropped = status.dropped_scans + status.checksum_errors + status.missed_scans;
        match estimate {
            Ok(estimate) => {
                let tracked = matches!(
                    estimate.status,
                    TrackStatus::Tracking | TrackStatus::Coasting
                ) && estimate.midpoint.is_some();
                s.feet = FeetHealth {
                    tracked,
                    last_estimate: Some(received),
                    distance_m: estimate.midpoint.map(|m| m.distance_m),
                };
                drop(s);
                if let Some(midpoint) = estimate.midpoint {
                    sequence += 1;
                    publisher.publish(FeetSample {
                        measurement: FeetMeasurement::new(
                            midpoint.x_m,
                            midpoint.y_m,
                            sequence,
                            stamp,
                        ),
                        stamp: received,
                    });
                }
                if last_status != Some(estimate.status) {
                    tracing::info!(status = ?estimate.status, "feet tracking");
                    last_status = Some(estimate.status);
                }
            }
            Err(error) => {
                drop(s);
                tracing::warn!(error = %error, "scan not tracked");
            }
        }
    }
    laser
}

/// Every new TPDO feedback -> the control thread's odometry (measured wheel speeds, stamped
/// with the older of the two drives' receive times), woken by the master's notification.
pub(crate) async fn odometry(
    bus: BusHandle,
    ids: [DriveId; 2],
    mut publisher: Publisher<OdometrySample>,
    shared: Arc<Mutex<SharedHealth>>,
    mut stop: watch::Receiver<bool>,
) {
    let mut updates = bus.feedback_updates();
    let mut events = bus.events();
    let mut last = [None; 2];
    loop {
        tokio::select! {
            changed = updates.changed() => if changed.is_err() { break },
            event = events.recv() => {
                match event {
                    Ok((id, event)) => log_drive_event(&bus, &shared, id, &event),
                    Err(broadcast::error::RecvError::Lagged(n)) => tracing::warn!(lost = n, "drive events lost"),
                    Err(broadcast::error::RecvError::Closed) => {}
                }
                continue;
            }
            _ = stop.changed() => break,
        }
        let (Some(left), Some(right)) = (bus.feedback(ids[0]), bus.feedback(ids[1])) else {
            continue;
        };
        {
            let mut s = lock(&shared);
            for (k, f) in [left, right].iter().enumerate() {
                if last[k] != Some(f.received) {
                    last[k] = Some(f.received);
                    s.drive_frames[k].received += 1;
                }
            }
        }
        publisher.publish(OdometrySample {
            odometry: Odometry::Wheels(WheelSpeeds {
                left: left.wheel_velocity,
                right: right.wheel_velocity,
            }),
            stamp: left.received.min(right.received),
        });
    }
}

fn log_drive_event(bus: &BusHandle, shared: &Mutex<SharedHealth>, id: DriveId, event: &DriveEvent) {
    let Some((_, name, node)) = bus.drives().find(|(d, _, _)| *d == id) else {
        return;
    };
    let span = tracing::info_span!("drive", name, node = node.raw());
    let _entered = span.enter();
    match event {
        DriveEvent::Emcy(emcy) => tracing::error!(?emcy, "EMCY"),
        DriveEvent::Error(error) => {
            tracing::error!(error = %crate::error_chain(error), "drive error")
        }
        DriveEvent::BadPdo { number, len } => {
            tracing::warn!(number, len, "TPDO of the wrong length");
            if let Some(c) = lock(shared).drive_frames.get_mut(id.index()) {
                c.dropped += 1;
            }
        }
        DriveEvent::StateChanged { from, to } => tracing::info!(?from, ?to, "power state"),
        DriveEvent::NmtChanged(state) => tracing::info!(?state, "NMT state"),
        DriveEvent::HeartbeatRecovered => tracing::info!("heartbeat back"),
        DriveEvent::WatchdogWaived => tracing::warn!("drive-side watchdog waived by configuration"),
        DriveEvent::Started => tracing::info!("started"),
    }
}

/// One bus seen from a listening endpoint: the bits of every frame (the measured load) and,
/// on the sensor bus, the controller state from the error frames. `index` 0 is the drive bus.
pub(crate) async fn bus_monitor(
    mut endpoint: AnyTransport,
    index: usize,
    shared_bus: bool,
    shared: Arc<Mutex<SharedHealth>>,
) {
    let mut bits = 0u64;
    let mut published = now();
    loop {
        let received = match endpoint.recv().await {
            Ok(received) => received,
            Err(error) if error.kind() == TransportErrorKind::Closed => break,
            Err(_) => {
                tokio::time::sleep(Duration::from_millis(10)).await;
                continue;
            }
        };
        match &received.frame {
            CanFrame::Error(error) => {
                for event in bus_event::decode(error) {
                    let next = match event {
                        BusEvent::BusOff => Some(BusState::BusOff),
                        BusEvent::Restarted => Some(BusState::ErrorActive),
                        BusEvent::Controller(p) => {
                            use rollator_can::bus_event::ControllerProblem as P;
                            match p {
                                P::RxPassive | P::TxPassive => Some(BusState::ErrorPassive),
                                P::RxWarning | P::TxWarning => Some(BusState::Warning),
                                P::Active => Some(BusState::ErrorActive),
                                _ => None,
                            }
                        }
                        _ => None,
                    };
                    if let Some(state) = next
                        && (index == 1 || shared_bus)
                    {
                        tracing::warn!(bus = index, ?state, event = ?event, "sensor bus state");
                        lock(&shared).sensor_bus = state;
                    }
                }
            }
            frame => bits += u64::from(bits_of(frame, Stuffing::None)),
        }
        let t = now();
        if t.saturating_duration_since(published) >= Duration::from_millis(100) {
            published = t;
            let mut s = lock(&shared);
            s.bus_bits[index] = Some(bits);
            if shared_bus {
                s.bus_bits[1] = Some(bits);
            }
        }
    }
}

/// What the program asks of the safety task.
#[derive(Debug)]
pub(crate) enum SafetyCommand {
    /// Controlled stop for a shutdown; the answer comes when it is over, and from then on the
    /// task carries out no request (the shutdown owns the drives).
    Stop(oneshot::Sender<StopOutcome>),
    /// Leave a latched fault stop.
    ClearFault(oneshot::Sender<Result<(), crate::ClearRefused>>),
}

/// How a shutdown's controlled stop ended.
#[derive(Debug, Clone, Copy)]
pub(crate) struct StopOutcome {
    pub(crate) stop: Option<StopReport>,
    pub(crate) state: SafetyState,
}

pub(crate) struct SafetyTask {
    pub(crate) monitor: SafetyMonitor,
    pub(crate) bus: BusHandle,
    pub(crate) drive_ids: [DriveId; 2],
    pub(crate) control: RuntimeControl,
    pub(crate) reports: Latest<CycleReport>,
    pub(crate) shared: Arc<Mutex<SharedHealth>>,
    pub(crate) status: watch::Sender<StatusDocument>,
    pub(crate) notifier: Option<Notifier>,
    pub(crate) started: Instant,
    pub(crate) period: Duration,
    pub(crate) commands: mpsc::Receiver<SafetyCommand>,
    /// Flight recorder: every safety event, and its triggers.
    pub(crate) recorder: Option<crate::recorder::EventTap>,
}

/// The fault's number on the control thread (its reports and the runtime's log).
pub fn fault_code(fault: &Fault) -> FaultCode {
    let side = |s: &Side| s.index() as u16;
    let bus = |b: &crate::Bus| match b {
        crate::Bus::Drives => 0,
        crate::Bus::Sensors => 1,
    };
    FaultCode(match fault {
        Fault::DriveFault { drive } => 0x10 + side(drive),
        Fault::DriveEmcy { drive, .. } => 0x12 + side(drive),
        Fault::HeartbeatLost { drive } => 0x14 + side(drive),
        Fault::DriveFeedbackStale { drive } => 0x16 + side(drive),
        Fault::DriveDisabled { drive } => 0x18 + side(drive),
        Fault::BusOff { bus: b } => 0x20 + bus(b),
        Fault::BusErrorPassive { bus: b } => 0x22 + bus(b),
        Fault::Jr3Stale { handle } => 0x30 + side(handle),
        Fault::Jr3Saturated { handle } => 0x32 + side(handle),
        Fault::Jr3CounterGaps { handle, .. } => 0x34 + side(handle),
        Fault::Jr3NotZeroed { handle } => 0x36 + side(handle),
        Fault::LaserStale => 0x40,
        Fault::FeetLost => 0x41,
        Fault::FeetStale => 0x42,
        Fault::ControlThreadStalled => 0x50,
        Fault::Overruns { .. } => 0x51,
        Fault::ControllerConflict => 0x60,
    })
}

impl SafetyTask {
    fn snapshot(&mut self) -> (HealthSnapshot, Option<CycleReport>) {
        let status = self.bus.status();
        let mut h = HealthSnapshot::default();
        for side in Side::BOTH {
            let id = self.drive_ids[side.index()];
            h.drives[side.index()] =
                convert::drive_health(status.drive(id), self.bus.feedback(id).as_ref());
        }
        h.drive_bus.state = convert::drive_bus_state(&status.bus);
        let report = self.reports.read();
        if let Some(report) = &report {
            h.control = convert::control_thread_health(report, Some(report.start));
        }
        let s = lock(&self.shared);
        for side in Side::BOTH {
            let j = &s.jr3[side.index()];
            h.jr3[side.index()] =
                convert::jr3_health(j.latest.as_ref(), j.zeroed, j.pairing, j.vertical_n);
        }
        h.sensor_bus.state = s.sensor_bus;
        h.laser.last_scan = s.laser_last_scan;
        h.feet = s.feet;
        (h, report)
    }

    fn apply(&self, request: Request) {
        tracing::debug!(?request, "safety request");
        let bus = &self.bus;
        let each = |f: &dyn Fn(DriveId) -> Result<(), rollator_canopen::BusError>| {
            for id in self.drive_ids {
                if let Err(error) = f(id) {
                    tracing::error!(error = %crate::error_chain(&error), "drive request not delivered");
                }
            }
        };
        match request {
            Request::Control(ControlRequest::Arm) => self.control.arm(),
            Request::Control(ControlRequest::Disarm) => self.control.disarm(),
            Request::Control(ControlRequest::FaultStop(fault)) => {
                self.control.fault_stop(fault_code(&fault))
            }
            Request::Control(ControlRequest::ClearFaultStop) => self.control.clear_latched_stop(),
            Request::Drives(DriveRequest::Enable) => each(&|id| {
                bus.set_halt(id, false)?;
                bus.enable(id)
            }),
            Request::Drives(DriveRequest::Hold) => each(&|id| {
                bus.set_halt(id, true)?;
                bus.enable(id)
            }),
            Request::Drives(DriveRequest::QuickStop) => each(&|id| bus.quick_stop(id)),
            Request::Drives(DriveRequest::Disable) => each(&|id| {
                bus.set_halt(id, false)?;
                bus.disable(id)
            }),
            Request::Drives(DriveRequest::ResetFaults) => each(&|id| bus.fault_reset(id)),
        }
    }

    fn log(&self, event: &SafetyEvent) {
        match event {
            SafetyEvent::StateChanged { from, to, .. } => {
                tracing::info!(from = %from, to = %to, "safety state");
                if let Some(notifier) = &self.notifier {
                    let _ = notifier.status(&format!("safety state: {to}"));
                }
            }
            SafetyEvent::FaultDetected(report) => tracing::error!(
                fault = %report.fault,
                in_state = %report.state,
                stop = ?report.stop,
                "fault stop"
            ),
            SafetyEvent::StopFinished {
                cause,
                standstill,
                took,
            } => tracing::info!(
                ?cause,
                standstill,
                took_ms = took.as_secs_f64() * 1e3,
                "stop finished"
            ),
            SafetyEvent::FaultCleared { .. } => tracing::info!("fault cleared: disarmed"),
        }
    }
}

/// The safety monitor in the loop: a snapshot every `min(period, 5 ms)`, its requests carried
/// out, its events logged, the status document refreshed.
pub(crate) async fn safety(mut task: SafetyTask) {
    let tick_every = task
        .period
        .clamp(Duration::from_millis(1), Duration::from_millis(5));
    let mut tick = tokio::time::interval(tick_every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let (snapshot, _) = task.snapshot();
    let t0 = now();
    task.monitor.handle_input(&snapshot, t0);
    task.monitor.startup_complete(t0);
    let mut stopping: Option<(oneshot::Sender<StopOutcome>, Instant, bool)> = None;
    let mut last_document = t0;
    let mut last_state = task.monitor.state();
    loop {
        let mut clear = None;
        tokio::select! {
            _ = tick.tick() => {}
            command = task.commands.recv() => match command {
                Some(SafetyCommand::Stop(reply)) => {
                    let armed = matches!(task.monitor.state(), SafetyState::Armed | SafetyState::Stopping);
                    task.monitor.request_stop(now());
                    stopping = Some((reply, now(), armed));
                }
                Some(SafetyCommand::ClearFault(reply)) => clear = Some(reply),
                None => return,
            }
        }
        let t = now();
        let (snapshot, report) = task.snapshot();
        task.monitor.handle_input(&snapshot, t);
        if let Some(reply) = clear {
            let _ = reply.send(task.monitor.clear_fault(t));
        }
        if task
            .monitor
            .poll_timeout()
            .is_some_and(|deadline| deadline <= t)
        {
            task.monitor.handle_timeout(t);
        }
        while let Some(request) = task.monitor.poll_transmit() {
            task.apply(request);
        }
        let mut finished = None;
        while let Some(event) = task.monitor.poll_event() {
            task.log(&event);
            if let Some(recorder) = &mut task.recorder {
                recorder.record(&event, t);
            }
            if let SafetyEvent::StopFinished {
                standstill, took, ..
            } = event
            {
                finished = Some(StopReport { standstill, took });
            }
        }
        let state = task.monitor.state();
        {
            let mut s = lock(&task.shared);
            s.safety = state;
            if let Some(report) = &report {
                s.controller = convert::controller_mode(report);
            }
        }
        if state != last_state
            || t.saturating_duration_since(last_document) >= Duration::from_millis(100)
        {
            last_state = state;
            last_document = t;
            let summary = lock(&task.shared).summary.clone();
            task.status
                .send_replace(StatusDocument::new(task.started, &task.monitor, t, summary));
        }
        if let Some((_, since, armed)) = &stopping
            && !matches!(state, SafetyState::Armed | SafetyState::Stopping)
        {
            let stop = if *armed {
                Some(finished.unwrap_or(StopReport {
                    standstill: true,
                    took: t.saturating_duration_since(*since),
                }))
            } else {
                None
            };
            let (reply, _, _) = stopping.take().expect("checked");
            let _ = reply.send(StopOutcome { stop, state });
            // The shutdown owns the drives from here.
            return;
        }
    }
}

/// Drains the control thread's ring every 10 ms: the runtime's log, the subscribers, and the
/// health summary every `interval`.
pub(crate) async fn diagnostics(
    mut log: DiagnosticsLog,
    records: broadcast::Sender<CycleRecord>,
    shared: Arc<Mutex<SharedHealth>>,
    bitrates: [u32; 2],
    interval: Duration,
) {
    let mut aggregator = HealthAggregator::new(now(), bitrates);
    let mut tick = tokio::time::interval(Duration::from_millis(10));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut next_summary = now() + interval;
    loop {
        tick.tick().await;
        log.drain_each(|record| {
            aggregator.record_cycle(&convert::cycle_sample(record));
            // No receiver is fine; a lagging one loses the oldest records (it is told).
            let _ = records.send(*record);
        });
        let t = now();
        if t < next_summary {
            continue;
        }
        next_summary = t + interval;
        {
            let s = lock(&shared);
            for (k, bits) in s.bus_bits.iter().enumerate() {
                if let Some(bits) = bits {
                    aggregator.set_bus_bits(
                        if k == 0 {
                            crate::Bus::Drives
                        } else {
                            crate::Bus::Sensors
                        },
                        *bits,
                    );
                }
            }
            aggregator.set_device(Device::LeftDrive, s.drive_frames[0]);
            aggregator.set_device(Device::RightDrive, s.drive_frames[1]);
            for (device, j) in [(Device::LeftJr3, &s.jr3[0]), (Device::RightJr3, &s.jr3[1])] {
                aggregator.set_device(
                    device,
                    DeviceCounters {
                        received: j.pairing.pairs,
                        dropped: j.pairing.missed_pairs,
                    },
                );
            }
            aggregator.set_device(
                Device::Laser,
                DeviceCounters {
                    received: s.laser_scans,
                    dropped: s.laser_dropped,
                },
            );
            aggregator.set_feet(s.feet.tracked, s.feet.distance_m);
            aggregator.set_safety(s.safety);
            aggregator.set_controller_mode(s.controller);
        }
        let summary = aggregator.summarize(t);
        tracing::info!(summary = %summary, "health");
        lock(&shared).summary = Some(summary);
    }
}

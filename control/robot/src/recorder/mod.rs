//! The flight recorder: while the program runs (on the robot or in the simulator) it keeps the
//! last `recorder.seconds` of every CAN frame on both buses, every byte to and from the laser,
//! every control cycle's record (the controller's whole input and report), the controller's
//! state every `recorder.snapshot_interval_ms`, and the safety monitor's events, in bounded,
//! preallocated rings; after every stop, fault and shutdown it writes them into a
//! time-stamped directory (see [`files`](self) for the files).
//!
//! # Where the data come from
//! * **CAN**: an endpoint of its own on each bus (a raw socket on SocketCAN, an endpoint on the
//!   in-process bus) that receives every frame, the control thread's SYNC and RPDOs included
//!   (another socket's frames; a raw socket sees them by the default loopback), and the error
//!   frames.
//! * **Laser**: the SCIP driver's port is wrapped ([`TappedOpener`]): every chunk read and
//!   written, and the port's opens, closes and failures.
//! * **Cycles**: [`crate::RunningRobot::cycle_records`]' subscription (a lag is counted as
//!   lost); **snapshots**: the control cycle's snapshot slot
//!   ([`rollator_runtime::ControlCycle::snapshots`]), read every half interval.
//! * **Safety events**: handed over by the safety task as they happen.
//!
//! # Writing, off the control thread
//! The control thread never meets the recorder: it only publishes a snapshot into a slot every
//! few hundred cycles, without waiting. The rings are filled by async tasks; a recording is a
//! *copy* taken under each ring's lock, written on a blocking thread (`spawn_blocking`), every
//! file flushed and synced, into `.partial-NAME`, renamed to `NAME` once complete. A failed
//! write (a full disk) is logged with the file's name, the copy is kept in memory (at most
//! [`MAX_PENDING`] of them; the oldest is dropped and counted beyond) and written again every
//! [`RETRY_INTERVAL`] and before each new recording.
//!
//! # Triggers
//! A fault stop writes once its stop has finished plus `recorder.post_trigger_ms` (at the
//! latest `safety.stop_timeout_ms` after the fault); a stop of the user's (hands off) likewise
//! when `recorder.on_every_stop`; the shutdown writes after the drives are stopped;
//! [`FlightRecorder::write_now`] at once. Triggers that come while one is due are merged into
//! one recording.

mod cycles;
mod files;
mod replay;
mod ring;
mod tap;

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime};

use rollator_can::{
    CanTransport, EndpointOptions, SocketCan, TransportError, TransportErrorKind, bus_event,
};
use rollator_runtime::{CycleRecord, CycleSnapshot, Snapshots};
use rollator_scip::PortOpener;
use rollator_time::{Clock, TokioClock};
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio::task::JoinHandle;

pub use self::cycles::{COLUMNS as CYCLE_COLUMNS, RowError};
use self::files::{BusCapture, Capture};
pub use self::files::{
    FileSystem, Manifest, RECORDING_FORMAT, RECORDING_VERSION, RecorderError, Recording,
    RecordingFile, RecordingKind, RecordingStorage, RecordingSummary, StreamCounters, Streams,
};
pub use self::replay::{ReplayError, ReplayReport, replay};
use self::ring::{ByteRing, TimeRing};
pub use self::ring::{Direction, RingCounters};
pub use self::tap::{LaserOpener, LaserStream, TappedOpener, TappedPort};
use crate::config::RobotConfig;
use crate::program::BusOpener;
use crate::safety::{SafetyEvent, StopCause};

/// Copies kept in memory when they cannot be written.
pub const MAX_PENDING: usize = 3;
/// How often a recording that could not be written is tried again.
pub const RETRY_INTERVAL: Duration = Duration::from_secs(10);
/// The laser's byte rate the ring is sized for (a UTM-30LX streams about 110 KiB/s).
const LASER_BYTES_PER_SECOND: usize = 256 * 1024;
/// Shortest CAN frame on the wire with its interframe space (0 data bytes, no stuffing): the
/// most frames a saturated bus can carry per bit.
const MIN_FRAME_BITS: u64 = 47;
/// The receive queue of the recorder's endpoint on the in-process bus.
const RECEIVE_QUEUE: usize = 16 * 1024;

fn now() -> Instant {
    TokioClock.now()
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

#[derive(Debug)]
struct BusRing {
    file: &'static str,
    interface: String,
    ring: Mutex<TimeRing<rollator_can::CanFrame>>,
}

#[derive(Debug)]
struct Settings {
    window: Duration,
    directory: PathBuf,
    keep: u32,
    post_trigger: Duration,
    stop_timeout: Duration,
    on_every_stop: bool,
    snapshot_interval: Duration,
}

/// What the rings and the tasks share.
#[derive(Debug)]
struct Shared {
    settings: Settings,
    config_toml: String,
    epoch: Instant,
    epoch_wall: SystemTime,
    buses: Vec<BusRing>,
    cycles: Mutex<TimeRing<CycleRecord>>,
    snapshots: Mutex<TimeRing<CycleSnapshot>>,
    laser: Arc<Mutex<ByteRing>>,
    laser_tapped: std::sync::atomic::AtomicBool,
    events: Mutex<TimeRing<SafetyEvent>>,
    storage: Mutex<Arc<dyn RecordingStorage>>,
    pending: Mutex<VecDeque<Capture>>,
    dropped_recordings: AtomicU64,
    status: watch::Sender<RecorderStatus>,
}

/// What the recorder has done so far ([`FlightRecorder::status`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecorderStatus {
    /// Recordings written, oldest first.
    pub written: Vec<PathBuf>,
    /// The last failure, in words (the file and the system's reason).
    pub last_error: Option<String>,
    /// Recordings in memory waiting to be written again.
    pub pending: usize,
    /// Recordings dropped from memory because more than [`MAX_PENDING`] could not be written.
    pub dropped: u64,
}

enum WriterCommand {
    Trigger {
        kind: RecordingKind,
        reason: String,
        at: Instant,
    },
    WriteNow {
        kind: RecordingKind,
        reason: String,
        reply: oneshot::Sender<Result<RecordingSummary, RecorderError>>,
    },
    Retry {
        reply: oneshot::Sender<Vec<Result<RecordingSummary, RecorderError>>>,
    },
}

/// The running program's flight recorder (see the module docs);
/// [`crate::RunningRobot::recorder`] gives it.
#[derive(Debug)]
pub struct FlightRecorder {
    shared: Arc<Shared>,
    commands: mpsc::UnboundedSender<WriterCommand>,
    tasks: Mutex<Vec<JoinHandle<()>>>,
}

impl std::fmt::Debug for WriterCommand {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            WriterCommand::Trigger { .. } => "Trigger",
            WriterCommand::WriteNow { .. } => "WriteNow",
            WriterCommand::Retry { .. } => "Retry",
        })
    }
}

impl FlightRecorder {
    /// The recorder for a program started at `epoch` with `config` (`None` when
    /// `recorder.enabled` is off): rings allocated, the writer task running (needs a tokio
    /// runtime); the sources start with [`FlightRecorder::start_sources`].
    pub(crate) fn new(config: &RobotConfig, epoch: Instant, same_bus: bool) -> Option<Self> {
        let r = &config.recorder;
        if !r.enabled {
            return None;
        }
        let window = Duration::from_secs(r.seconds);
        let snapshot_interval = Duration::from_millis(r.snapshot_interval_ms);
        // The cycles reach back to the snapshot before the window's start.
        let cycle_window = window + snapshot_interval * 2;
        let period = config.control_period().as_secs_f64();
        let cycles = ((cycle_window.as_secs_f64() / period) * 1.05) as usize + 64;
        let snapshots = (cycle_window.as_secs_f64() / snapshot_interval.as_secs_f64()) as usize + 4;
        let frames = |bitrate: u32| (u64::from(bitrate) / MIN_FRAME_BITS * r.seconds) as usize;
        let mut buses = vec![BusRing {
            file: "drives.log",
            interface: config.buses.drives.interface.clone(),
            ring: Mutex::new(TimeRing::new(frames(config.buses.drives.bitrate), window)),
        }];
        if !same_bus {
            buses.push(BusRing {
                file: "sensors.log",
                interface: config.buses.sensors.interface.clone(),
                ring: Mutex::new(TimeRing::new(frames(config.buses.sensors.bitrate), window)),
            });
        }
        let laser_bytes = LASER_BYTES_PER_SECOND * r.seconds as usize;
        let (status, _) = watch::channel(RecorderStatus::default());
        let shared = Arc::new(Shared {
            settings: Settings {
                window,
                directory: r.directory.clone(),
                keep: r.keep,
                post_trigger: Duration::from_millis(r.post_trigger_ms),
                stop_timeout: Duration::from_millis(config.safety.stop_timeout_ms),
                on_every_stop: r.on_every_stop,
                snapshot_interval,
            },
            config_toml: toml::to_string(config).unwrap_or_default(),
            epoch,
            epoch_wall: SystemTime::now(),
            buses,
            cycles: Mutex::new(TimeRing::new(cycles, cycle_window)),
            snapshots: Mutex::new(TimeRing::new(snapshots, cycle_window)),
            laser: Arc::new(Mutex::new(ByteRing::new(
                laser_bytes,
                laser_bytes / 16,
                window,
            ))),
            laser_tapped: std::sync::atomic::AtomicBool::new(false),
            events: Mutex::new(TimeRing::new(4096, window)),
            storage: Mutex::new(Arc::new(FileSystem)),
            pending: Mutex::new(VecDeque::new()),
            dropped_recordings: AtomicU64::new(0),
            status,
        });
        let (commands, rx) = mpsc::unbounded_channel();
        let writer = tokio::spawn(writer(Arc::clone(&shared), rx));
        Some(FlightRecorder {
            shared,
            commands,
            tasks: Mutex::new(vec![writer]),
        })
    }

    /// Every `n` cycles the controller's state, for `recorder.snapshot_interval_ms` at this
    /// control period.
    pub(crate) fn snapshot_every(config: &RobotConfig) -> std::num::NonZeroU32 {
        let every = config.recorder.snapshot_interval_ms as f64 * 1e-3
            / config.control_period().as_secs_f64();
        std::num::NonZeroU32::new(every.round().clamp(1.0, u32::MAX as f64) as u32)
            .unwrap_or(std::num::NonZeroU32::MIN)
    }

    /// `opener` with its bytes copied into the recorder.
    pub(crate) fn tap_laser<O: PortOpener>(&self, opener: O) -> TappedOpener<O> {
        self.shared.laser_tapped.store(true, Ordering::Relaxed);
        TappedOpener::new(opener, Arc::clone(&self.shared.laser))
    }

    /// What the safety task hands its events to.
    pub(crate) fn event_tap(&self) -> EventTap {
        EventTap {
            shared: Arc::clone(&self.shared),
            commands: self.commands.clone(),
            fault_pending: false,
        }
    }

    /// Starts the tasks that fill the rings: one endpoint per bus (`sensor` is `None` when one
    /// bus carries both), the cycle records and the snapshots.
    pub(crate) fn start_sources(
        &self,
        drive: &BusOpener,
        sensor: Option<&BusOpener>,
        records: broadcast::Receiver<CycleRecord>,
        snapshots: Option<Snapshots>,
    ) {
        let mut tasks = lock(&self.tasks);
        for (index, opener) in [Some(drive), sensor].into_iter().enumerate() {
            let Some(opener) = opener else { continue };
            if index >= self.shared.buses.len() {
                break;
            }
            match open_endpoint(opener) {
                Ok(endpoint) => tasks.push(tokio::spawn(record_bus(
                    endpoint,
                    Arc::clone(&self.shared),
                    index,
                ))),
                Err(error) => tracing::error!(
                    interface = %self.shared.buses[index].interface,
                    error = %crate::error_chain(&error),
                    "flight recorder: cannot open the bus; its frames are not recorded"
                ),
            }
        }
        tasks.push(tokio::spawn(record_cycles(
            records,
            Arc::clone(&self.shared),
        )));
        if let Some(snapshots) = snapshots {
            tasks.push(tokio::spawn(record_snapshots(
                snapshots,
                Arc::clone(&self.shared),
            )));
        }
    }

    /// Writes a recording of the last `recorder.seconds` now (after any that is due), and
    /// answers with what was written or why not.
    pub async fn write_now(&self, reason: &str) -> Result<RecordingSummary, RecorderError> {
        self.write(RecordingKind::Request, reason).await
    }

    async fn write(
        &self,
        kind: RecordingKind,
        reason: &str,
    ) -> Result<RecordingSummary, RecorderError> {
        let (reply, answer) = oneshot::channel();
        self.commands
            .send(WriterCommand::WriteNow {
                kind,
                reason: reason.to_string(),
                reply,
            })
            .map_err(|_| RecorderError::Stopped)?;
        answer.await.map_err(|_| RecorderError::Stopped)?
    }

    /// Tries the recordings kept in memory again now (they are also retried every
    /// [`RETRY_INTERVAL`]); one answer per recording tried, oldest first.
    pub async fn retry_pending(&self) -> Vec<Result<RecordingSummary, RecorderError>> {
        let (reply, answer) = oneshot::channel();
        if self.commands.send(WriterCommand::Retry { reply }).is_err() {
            return vec![Err(RecorderError::Stopped)];
        }
        answer.await.unwrap_or_default()
    }

    /// Where recordings go from now on (the file system by default; a test's failing disk).
    pub fn set_storage(&self, storage: Arc<dyn RecordingStorage>) {
        *lock(&self.shared.storage) = storage;
    }

    /// What has been written, failed and is pending.
    pub fn status(&self) -> watch::Receiver<RecorderStatus> {
        self.shared.status.subscribe()
    }

    /// The rings' counters now: drive bus, sensor bus (if its own), cycles, snapshots, laser,
    /// safety events.
    pub fn counters(&self) -> Vec<(&'static str, RingCounters)> {
        let s = &self.shared;
        let mut out: Vec<(&'static str, RingCounters)> = s
            .buses
            .iter()
            .map(|b| (b.file, lock(&b.ring).counters()))
            .collect();
        out.push(("cycles", lock(&s.cycles).counters()));
        out.push(("snapshots", lock(&s.snapshots).counters()));
        out.push(("laser", lock(&s.laser).counters()));
        out.push(("safety", lock(&s.events).counters()));
        out
    }

    /// The shutdown's recording, then the recorder's tasks end.
    pub(crate) async fn finish(&self, reason: &str) -> Option<PathBuf> {
        let written = tokio::time::timeout(
            Duration::from_secs(10),
            self.write(RecordingKind::Shutdown, reason),
        )
        .await;
        let path = match written {
            Ok(Ok(summary)) => Some(summary.path),
            Ok(Err(error)) => {
                tracing::error!(error = %crate::error_chain(&error), "flight recorder: the shutdown's recording was not written");
                None
            }
            Err(_) => {
                tracing::error!("flight recorder: the shutdown's recording took too long");
                None
            }
        };
        self.stop();
        path
    }

    /// Ends the recorder's tasks (the writer included) without writing.
    pub(crate) fn stop(&self) {
        for task in lock(&self.tasks).drain(..) {
            task.abort();
        }
    }
}

impl Drop for FlightRecorder {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The safety task's handle on the recorder: events in, triggers out; never waits.
#[derive(Debug, Clone)]
pub(crate) struct EventTap {
    shared: Arc<Shared>,
    commands: mpsc::UnboundedSender<WriterCommand>,
    fault_pending: bool,
}

impl EventTap {
    pub(crate) fn record(&mut self, event: &SafetyEvent, at: Instant) {
        lock(&self.shared.events).push(at, *event);
        let s = &self.shared.settings;
        let trigger = match event {
            SafetyEvent::FaultDetected(report) if !self.fault_pending => {
                self.fault_pending = true;
                // At the latest when the stop must be over; its end brings the write forward.
                Some((
                    RecordingKind::Fault,
                    report.fault.to_string(),
                    at + s.stop_timeout + s.post_trigger,
                ))
            }
            SafetyEvent::StopFinished { cause, .. } => match cause {
                StopCause::Fault(fault) => {
                    Some((RecordingKind::Fault, fault.to_string(), at + s.post_trigger))
                }
                StopCause::HandsOff if s.on_every_stop => Some((
                    RecordingKind::Stop,
                    "the user let go of the handles".to_string(),
                    at + s.post_trigger,
                )),
                // The shutdown writes its own.
                _ => None,
            },
            SafetyEvent::FaultCleared { .. } => {
                self.fault_pending = false;
                None
            }
            _ => None,
        };
        if let Some((kind, reason, at)) = trigger {
            let _ = self
                .commands
                .send(WriterCommand::Trigger { kind, reason, at });
        }
    }
}

/// The recorder's own endpoint on a bus: every frame, error frames too.
enum Endpoint {
    SocketCan(SocketCan),
    Virtual(rollator_can::VirtualEndpoint),
}

fn open_endpoint(opener: &BusOpener) -> Result<Endpoint, crate::BusTransportError> {
    let options = EndpointOptions {
        error_mask: bus_event::class::ALL,
        rx_queue: RECEIVE_QUEUE,
        ..EndpointOptions::default()
    };
    Ok(match opener {
        BusOpener::SocketCan(interface) => {
            Endpoint::SocketCan(SocketCan::open_with(interface, &options)?)
        }
        BusOpener::Virtual(bus) => Endpoint::Virtual(bus.endpoint_with(options)),
    })
}

async fn record_bus(mut endpoint: Endpoint, shared: Arc<Shared>, index: usize) {
    let mut dropped_seen = 0;
    loop {
        let received = match &mut endpoint {
            Endpoint::SocketCan(s) => s.recv().await.map_err(|e| e.kind()),
            Endpoint::Virtual(v) => v.recv().await.map_err(|e| e.kind()),
        };
        match received {
            Ok(frame) => {
                let mut ring = lock(&shared.buses[index].ring);
                ring.push(frame.timestamp, frame.frame);
                if let Endpoint::Virtual(v) = &endpoint {
                    let dropped = v.dropped();
                    if dropped > dropped_seen {
                        ring.count_lost(dropped - dropped_seen);
                        dropped_seen = dropped;
                    }
                }
            }
            Err(TransportErrorKind::Closed) => break,
            Err(_) => tokio::time::sleep(Duration::from_millis(10)).await,
        }
    }
}

async fn record_cycles(mut records: broadcast::Receiver<CycleRecord>, shared: Arc<Shared>) {
    loop {
        match records.recv().await {
            Ok(record) => lock(&shared.cycles).push(record.input.now, record),
            Err(broadcast::error::RecvError::Lagged(n)) => lock(&shared.cycles).count_lost(n),
            Err(broadcast::error::RecvError::Closed) => break,
        }
    }
}

async fn record_snapshots(mut snapshots: Snapshots, shared: Arc<Shared>) {
    let mut tick = tokio::time::interval(
        (shared.settings.snapshot_interval / 2).max(Duration::from_millis(1)),
    );
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        if let Some(snapshot) = snapshots.take_new() {
            let at = snapshot.previous_start.unwrap_or_else(now);
            lock(&shared.snapshots).push(at, snapshot);
        }
    }
}

impl Shared {
    /// Copies of the last `window` of every ring.
    fn capture(&self, kind: RecordingKind, reason: String, at: Instant) -> Capture {
        let window_start = at.checked_sub(self.settings.window).unwrap_or(self.epoch);
        let buses = self
            .buses
            .iter()
            .map(|b| {
                let ring = lock(&b.ring);
                BusCapture {
                    file: b.file,
                    interface: b.interface.clone(),
                    frames: ring.copy_since(window_start),
                    counters: ring.counters(),
                    capacity: ring.capacity(),
                }
            })
            .collect();
        // The newest snapshot at or before the window's start (else the oldest kept), and the
        // cycles from it on: a replay covers the whole window.
        let (snapshots, snapshot_counters) = {
            let ring = lock(&self.snapshots);
            let all: Vec<&(Instant, CycleSnapshot)> = ring.iter().collect();
            let first = all
                .iter()
                .rposition(|(t, _)| *t <= window_start)
                .unwrap_or(0);
            let kept: Vec<CycleSnapshot> = all[first..].iter().map(|(_, s)| s.clone()).collect();
            (kept, ring.counters())
        };
        let (cycles, cycle_counters, cycle_capacity) = {
            let ring = lock(&self.cycles);
            let from_cycle = snapshots.first().map(|s| s.cycle + 1);
            let kept: Vec<CycleRecord> = ring
                .iter()
                .filter(|(t, r)| match from_cycle {
                    Some(c) => r.cycle >= c,
                    None => *t >= window_start,
                })
                .map(|(_, r)| *r)
                .collect();
            (kept, ring.counters(), ring.capacity())
        };
        let (laser, laser_counters) = {
            let ring = lock(&self.laser);
            let tapped = self.laser_tapped.load(Ordering::Relaxed);
            (
                tapped.then(|| ring.copy_since(window_start)),
                ring.counters(),
            )
        };
        let (events, event_counters) = {
            let ring = lock(&self.events);
            (ring.copy_since(window_start), ring.counters())
        };
        Capture {
            kind,
            reason,
            at,
            window_start,
            epoch: self.epoch,
            epoch_wall: self.epoch_wall,
            config_toml: self.config_toml.clone(),
            buses,
            cycles,
            cycle_counters,
            cycle_capacity,
            snapshots,
            snapshot_counters,
            laser,
            laser_counters,
            events,
            event_counters,
            earlier_recordings_dropped: self.dropped_recordings.load(Ordering::Relaxed),
        }
    }

    /// The configured directory, or the fallback when it cannot be made.
    fn directory(&self, storage: &dyn RecordingStorage) -> PathBuf {
        let configured = &self.settings.directory;
        match storage.create_dir_all(configured) {
            Ok(()) => configured.clone(),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::PermissionDenied | std::io::ErrorKind::ReadOnlyFilesystem
                ) =>
            {
                let fallback = std::env::temp_dir().join("rollator-recordings");
                tracing::warn!(
                    configured = %configured.display(),
                    fallback = %fallback.display(),
                    error = %e,
                    "recorder.directory cannot be written: recordings go to the fallback"
                );
                fallback
            }
            // Anything else (a full disk) is the write's error, named there.
            Err(_) => configured.clone(),
        }
    }

    fn update_status(&self, f: impl FnOnce(&mut RecorderStatus)) {
        let pending = lock(&self.pending).len();
        let dropped = self.dropped_recordings.load(Ordering::Relaxed);
        self.status.send_modify(|s| {
            f(s);
            s.pending = pending;
            s.dropped = dropped;
        });
    }
}

/// Writes one capture on a blocking thread; gives it back on failure.
async fn write_capture(
    shared: &Arc<Shared>,
    capture: Capture,
) -> Result<RecordingSummary, (RecorderError, Option<Capture>)> {
    let storage = Arc::clone(&*lock(&shared.storage));
    let keep = shared.settings.keep;
    let shared_for_dir = Arc::clone(shared);
    let joined = tokio::task::spawn_blocking(move || {
        // The blocking pool's threads share the asynchronous side's SCHED_FIFO priority;
        // formatting and writing seconds of traffic at it would hold the drivers off a CPU.
        if let Err(error) = rollator_runtime::set_current_thread_other() {
            tracing::debug!(%error, "the recording's thread stays at its priority");
        }
        let directory = shared_for_dir.directory(&*storage);
        let result = files::write(&*storage, &directory, &capture, keep);
        (result, capture)
    })
    .await;
    match joined {
        Ok((Ok(summary), _)) => {
            tracing::info!(
                path = %summary.path.display(),
                reason = %summary.manifest.reason,
                cycles = summary.manifest.streams.cycles.kept,
                lost = summary.manifest.lost,
                "flight recording written"
            );
            let path = summary.path.clone();
            shared.update_status(|s| {
                s.written.push(path);
                s.last_error = None;
            });
            Ok(summary)
        }
        Ok((Err(error), capture)) => {
            tracing::error!(error = %crate::error_chain(&error), "flight recording not written: kept in memory, tried again later");
            let text = crate::error_chain(&error);
            shared.update_status(|s| s.last_error = Some(text));
            Err((error, Some(capture)))
        }
        Err(join) => {
            // The writing thread panicked: the copy went with it.
            shared.dropped_recordings.fetch_add(1, Ordering::Relaxed);
            let error = RecorderError::Write {
                path: shared.settings.directory.clone(),
                source: std::io::Error::other(join.to_string()),
            };
            Err((error, None))
        }
    }
}

fn keep_pending(shared: &Shared, capture: Capture) {
    {
        let mut pending = lock(&shared.pending);
        pending.push_back(capture);
        while pending.len() > MAX_PENDING {
            pending.pop_front();
            shared.dropped_recordings.fetch_add(1, Ordering::Relaxed);
        }
    }
    shared.update_status(|_| {});
}

/// Writes what is pending, oldest first; stops at the first failure (the disk is still full).
async fn retry(shared: &Arc<Shared>) -> Vec<Result<RecordingSummary, RecorderError>> {
    let mut results = Vec::new();
    loop {
        let Some(capture) = lock(&shared.pending).pop_front() else {
            break;
        };
        match write_capture(shared, capture).await {
            Ok(summary) => results.push(Ok(summary)),
            Err((error, capture)) => {
                if let Some(capture) = capture {
                    lock(&shared.pending).push_front(capture);
                }
                results.push(Err(error));
                break;
            }
        }
    }
    shared.update_status(|_| {});
    results
}

async fn capture_and_write(
    shared: &Arc<Shared>,
    kind: RecordingKind,
    reason: String,
) -> Result<RecordingSummary, RecorderError> {
    let capture = shared.capture(kind, reason, now());
    if !lock(&shared.pending).is_empty() {
        retry(shared).await;
    }
    match write_capture(shared, capture).await {
        Ok(summary) => Ok(summary),
        Err((error, capture)) => {
            if let Some(capture) = capture {
                keep_pending(shared, capture);
            }
            Err(error)
        }
    }
}

/// A due recording: the most severe kind, every reason.
#[derive(Debug)]
struct Due {
    at: Instant,
    kind: RecordingKind,
    reasons: Vec<String>,
}

impl Due {
    fn merge(due: &mut Option<Due>, kind: RecordingKind, reason: String, at: Instant) {
        match due {
            Some(d) => {
                d.at = d.at.min(at);
                d.kind = d.kind.max(kind);
                if !d.reasons.contains(&reason) {
                    d.reasons.push(reason);
                }
            }
            None => {
                *due = Some(Due {
                    at,
                    kind,
                    reasons: vec![reason],
                })
            }
        }
    }
}

async fn writer(shared: Arc<Shared>, mut commands: mpsc::UnboundedReceiver<WriterCommand>) {
    let mut due: Option<Due> = None;
    let mut next_retry: Option<Instant> = None;
    loop {
        let wake = match (due.as_ref().map(|d| d.at), next_retry) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        let sleep = async {
            match wake {
                Some(at) => tokio::time::sleep_until(tokio::time::Instant::from_std(at)).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            command = commands.recv() => match command {
                None => break,
                Some(WriterCommand::Trigger { kind, reason, at }) => Due::merge(&mut due, kind, reason, at),
                Some(WriterCommand::WriteNow { kind, reason, reply }) => {
                    // One recording for what was due and this request.
                    let mut merged = due.take();
                    Due::merge(&mut merged, kind, reason, now());
                    let d = merged.expect("merged");
                    let result = capture_and_write(&shared, d.kind, d.reasons.join("; ")).await;
                    let _ = reply.send(result);
                }
                Some(WriterCommand::Retry { reply }) => {
                    let _ = reply.send(retry(&shared).await);
                }
            },
            _ = sleep => {
                let t = now();
                if due.as_ref().is_some_and(|d| d.at <= t) {
                    let d = due.take().expect("checked");
                    let _ = capture_and_write(&shared, d.kind, d.reasons.join("; ")).await;
                }
                if next_retry.is_some_and(|r| r <= t) {
                    retry(&shared).await;
                    next_retry = None;
                }
            }
        }
        if next_retry.is_none() && !lock(&shared.pending).is_empty() {
            next_retry = Some(now() + RETRY_INTERVAL);
        }
    }
}

/// Lists the recordings in `directory`, oldest first.
pub fn list_recordings(directory: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut names: Vec<String> = FileSystem
        .list(directory)?
        .into_iter()
        .filter(|n| !n.starts_with('.'))
        .filter(|n| directory.join(n).join("manifest.json").is_file())
        .collect();
    names.sort();
    Ok(names.into_iter().map(|n| directory.join(n)).collect())
}

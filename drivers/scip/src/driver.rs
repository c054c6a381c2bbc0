//! The async driver: a tokio task that owns the port and runs a [`ScipSession`] on it.
//!
//! The driver is generic over a [`PortOpener`] so that the same code runs on a real serial port
//! ([`SerialOpener`], a path like `/dev/ttyACM0` or a udev symlink) and on anything else that is
//! `AsyncRead + AsyncWrite` (an in-memory duplex in tests). Every decision (what to send, when
//! to give up on a reply, when to reopen) is the session's; the task only moves bytes, opens
//! and closes the port when told, and reads the time from tokio's clock.

use std::io;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use rollator_time::{Clock, Machine, TokioClock};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::{broadcast, watch};

use crate::error::ScipError;
use crate::scan::Scan;
use crate::session::{DriverConfig, LaserStatus, ScipSession, SessionEvent};

/// Opens (and re-opens) the byte stream to the sensor.
pub trait PortOpener: Send + 'static {
    /// The open port.
    type Port: AsyncRead + AsyncWrite + Unpin + Send + 'static;
    /// Opens the port; called again after every loss of the device.
    fn open(&mut self) -> io::Result<Self::Port>;
    /// Names the device in errors and logs, e.g. its path.
    fn describe(&self) -> String;
}

/// A serial port by path, opened with tokio-serial exactly as `/dev/ttyACM0` would be.
#[derive(Debug, Clone)]
pub struct SerialOpener {
    /// The device path (or a udev symlink, or a pty).
    pub path: PathBuf,
    /// Ignored by USB-ACM sensors, needed on RS-232 (URG-04LX default 115200).
    pub baud_rate: u32,
}

impl SerialOpener {
    /// The port at `path` at 115200 bit/s.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            baud_rate: 115_200,
        }
    }
}

impl PortOpener for SerialOpener {
    type Port = tokio_serial::SerialStream;

    fn open(&mut self) -> io::Result<Self::Port> {
        let builder = tokio_serial::new(self.path.to_string_lossy(), self.baud_rate);
        tokio_serial::SerialStream::open(&builder).map_err(io::Error::from)
    }

    fn describe(&self) -> String {
        self.path.display().to_string()
    }
}

/// The consumer's side of a running driver: scans and status.
#[derive(Debug)]
pub struct LaserHandle {
    scans: ScanReceiver,
    status: watch::Receiver<LaserStatus>,
    shutdown: watch::Sender<bool>,
    task: tokio::task::JoinHandle<()>,
}

impl LaserHandle {
    /// The next scan; `None` once the driver stopped for good. A consumer that lags loses the
    /// oldest waiting scans, never the newest. Cancel-safe.
    pub async fn next_scan(&mut self) -> Option<Scan> {
        self.scans.recv().await
    }

    /// A snapshot of the driver's status.
    pub fn status(&self) -> LaserStatus {
        let mut status = self.status.borrow().clone();
        status.dropped_scans = self.scans.dropped.load(Ordering::Relaxed);
        status
    }

    /// A receiver to watch status changes.
    pub fn watch_status(&self) -> watch::Receiver<LaserStatus> {
        self.status.clone()
    }

    /// Turns the laser off (QT) if connected and stops the driver.
    pub async fn shutdown(self) {
        let _ = self.shutdown.send(true);
        let _ = self.task.await;
    }

    /// Ends the driver task at once, with no QT and no further byte written: its port is
    /// dropped (closed) when the runtime drops the cancelled task. For a program's in-process
    /// stand-in for being killed (`rollator_robot::RunningRobot::kill`), which no longer owns
    /// the handle itself (its feet task does).
    pub fn abort_handle(&self) -> tokio::task::AbortHandle {
        self.task.abort_handle()
    }
}

/// Starts the driver task on the current tokio runtime.
pub fn spawn<O: PortOpener>(opener: O, config: DriverConfig) -> Result<LaserHandle, ScipError> {
    let session = ScipSession::new(config, opener.describe())?;
    let (scan_tx, scans) = scan_channel(session.config().scan_buffer);
    let (status_tx, status) = watch::channel(LaserStatus::default());
    let (shutdown, shutdown_rx) = watch::channel(false);
    let driver = Driver {
        session,
        opener,
        port: None,
        clock: TokioClock,
        dropped: scans.dropped.clone(),
        scan_tx,
        status_tx,
        shutdown: shutdown_rx,
    };
    let task = tokio::spawn(driver.run());
    Ok(LaserHandle {
        scans,
        status,
        shutdown,
        task,
    })
}

/// Opens a serial port by path (as `/dev/ttyACM0`) and starts the driver.
pub fn spawn_serial(
    path: impl Into<PathBuf>,
    config: DriverConfig,
) -> Result<LaserHandle, ScipError> {
    spawn(SerialOpener::new(path), config)
}

struct Driver<O: PortOpener, C> {
    session: ScipSession,
    opener: O,
    port: Option<O::Port>,
    clock: C,
    dropped: Arc<AtomicU64>,
    scan_tx: broadcast::Sender<Scan>,
    status_tx: watch::Sender<LaserStatus>,
    shutdown: watch::Receiver<bool>,
}

impl<O: PortOpener, C: Clock> Driver<O, C> {
    async fn run(mut self) {
        let mut buf = vec![0u8; 4096];
        loop {
            self.write_queued().await;
            if let Some(event) = self.session.poll_event() {
                if self.on_event(event).await {
                    self.publish();
                    return;
                }
                continue;
            }
            self.publish();
            if *self.shutdown.borrow() {
                self.session.shutdown(self.clock.now());
                continue;
            }
            let deadline = self.session.poll_timeout();
            let sleep = async {
                match deadline {
                    Some(at) => tokio::time::sleep_until(at.into()).await,
                    None => std::future::pending().await,
                }
            };
            let port = self.port.as_mut();
            let into = &mut buf;
            let read = async move {
                match port {
                    Some(port) => port.read(into).await,
                    None => std::future::pending().await,
                }
            };
            let shutdown = &mut self.shutdown;
            let woke = tokio::select! {
                read = read => Wake::Read(read),
                () = sleep => Wake::Timer,
                // A shutdown request, or the handle dropped.
                _ = shutdown.changed() => Wake::Shutdown,
            };
            let now = self.clock.now();
            match woke {
                Wake::Read(Ok(0)) => {
                    self.lose_port(io::Error::new(io::ErrorKind::UnexpectedEof, "port closed"))
                }
                Wake::Read(Ok(n)) => self.session.handle_input(&buf[..n], now),
                Wake::Read(Err(error)) => self.lose_port(error),
                Wake::Timer => self.session.handle_timeout(now),
                Wake::Shutdown => self.session.shutdown(now),
            }
        }
    }

    /// Handles one session event; `true` when the driver is done.
    async fn on_event(&mut self, event: SessionEvent) -> bool {
        match event {
            SessionEvent::OpenPort => match self.opener.open() {
                Ok(port) => {
                    self.port = Some(port);
                    self.session.port_opened(self.clock.now());
                }
                Err(error) => self.session.open_failed(error, self.clock.now()),
            },
            SessionEvent::ClosePort => self.port = None,
            SessionEvent::Identified(identity) => tracing::info!(
                device = %self.session.device(),
                model = %identity.params.model,
                serial = %identity.version.serial,
                "laser identified"
            ),
            SessionEvent::Scan(scan) => {
                if self.scan_tx.send(scan).is_err() {
                    // Nobody takes scans any more: stop, leaving the laser off.
                    self.session.shutdown(self.clock.now());
                }
            }
            SessionEvent::Error(error) => tracing::warn!(%error, "laser"),
            SessionEvent::Stopped => {
                // Leave the laser off behind us (the QT is queued); the device may be gone.
                let timeout = self.session.config().reply_timeout;
                let _ = tokio::time::timeout(timeout, self.write_queued()).await;
                self.port = None;
                return true;
            }
        }
        false
    }

    /// Writes every queued command; a failing write loses the port.
    async fn write_queued(&mut self) {
        while let Some(bytes) = self.session.poll_transmit() {
            let Some(port) = self.port.as_mut() else {
                continue; // No port: a command for a sensor that is gone.
            };
            let written = async {
                port.write_all(&bytes).await?;
                port.flush().await
            }
            .await;
            if let Err(error) = written {
                self.lose_port(error);
            }
        }
    }

    fn lose_port(&mut self, error: io::Error) {
        self.port = None;
        self.session.port_lost(error, self.clock.now());
    }

    /// Publishes the session's status if it changed (compared in place: no clone per
    /// wake-up).
    fn publish(&self) {
        let dropped = self.dropped.load(Ordering::Relaxed);
        let status = self.session.status();
        self.status_tx.send_if_modified(|published| {
            let dropped_changed = published.dropped_scans != dropped;
            published.dropped_scans = status.dropped_scans;
            let changed = dropped_changed || *published != *status;
            if changed {
                *published = status.clone();
            }
            published.dropped_scans = dropped;
            changed
        });
    }
}

/// Why the driver woke up.
enum Wake {
    Read(io::Result<usize>),
    Timer,
    Shutdown,
}

/// Scans on their way to the consumer: tokio's broadcast channel, whose lagging receiver loses
/// the oldest items and keeps the newest (a controller wants the newest view of the user), with
/// the losses counted for the status.
fn scan_channel(capacity: usize) -> (broadcast::Sender<Scan>, ScanReceiver) {
    let (tx, rx) = broadcast::channel(capacity.max(1));
    (
        tx,
        ScanReceiver {
            rx,
            dropped: Arc::new(AtomicU64::new(0)),
        },
    )
}

#[derive(Debug)]
struct ScanReceiver {
    rx: broadcast::Receiver<Scan>,
    dropped: Arc<AtomicU64>,
}

impl ScanReceiver {
    async fn recv(&mut self) -> Option<Scan> {
        loop {
            match self.rx.recv().await {
                Ok(scan) => return Some(scan),
                Err(broadcast::error::RecvError::Lagged(lost)) => {
                    self.dropped.fetch_add(lost, Ordering::Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    }
}

#[cfg(test)]
mod scan_channel_tests {
    use super::*;

    fn scan(sensor_time_ms: u32) -> Scan {
        Scan {
            sensor_time_ms,
            ..Scan::default()
        }
    }

    #[tokio::test]
    async fn a_lagging_consumer_loses_the_oldest_scans_not_the_newest() {
        let (tx, mut rx) = scan_channel(2);
        tx.send(scan(1)).unwrap();
        tx.send(scan(2)).unwrap();
        tx.send(scan(3)).unwrap();
        assert_eq!(rx.recv().await.unwrap().sensor_time_ms, 2);
        assert_eq!(rx.recv().await.unwrap().sensor_time_ms, 3);
        assert_eq!(rx.dropped.load(Ordering::Relaxed), 1);
        drop(tx);
        assert!(rx.recv().await.is_none(), "ends once the driver is gone");
    }

    #[tokio::test]
    async fn a_waiting_consumer_is_woken_and_a_gone_consumer_stops_the_driver() {
        let (tx, mut rx) = scan_channel(4);
        let waiter = tokio::spawn(async move {
            let got = rx.recv().await.map(|s| s.sensor_time_ms);
            (got, rx)
        });
        tokio::task::yield_now().await;
        tx.send(scan(7)).unwrap();
        let (got, rx) = waiter.await.unwrap();
        assert_eq!(got, Some(7));
        drop(rx);
        assert!(tx.send(scan(8)).is_err(), "no consumer left");
    }
}

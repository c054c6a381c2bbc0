//! The JR3 host-side protocol as a state machine without I/O or clocks, in the shape of
//! [`rollator_time::Machine`].
//!
//! Feed it received frames ([`Machine::handle_input`]) and the passing of time
//! ([`Machine::handle_timeout`]), take the frames it wants sent ([`Machine::poll_transmit`]) and
//! what happened ([`Machine::poll_event`]), and wake it at [`Machine::poll_timeout`]. Commands
//! go out one at a time; each waits for its ACK.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use rollator_can::{CanFrame, CanId};
use rollator_time::Machine;
use serde::{Deserialize, Serialize};

use crate::codec::{AckStatus, Command, Cutoff, NodeId, Reply, SYNC_ID, decode_reply, sync_frame};
use crate::error::Jr3Error;
use crate::sample::{
    DEFAULT_NEAR_SATURATION, FullScales, Pairer, PairingStats, Scaler, WrenchSample,
};

/// Who produces the SYNC that a sensor in sync mode answers.
///
/// In a configuration file: `{ produced_by = "bus", period_ms = 1.0 }`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "produced_by", rename_all = "snake_case", deny_unknown_fields)]
pub enum SyncSource {
    /// Another node (the CANopen master) sends SYNC every `period`; the driver only listens,
    /// and counts a SYNC it sees answered by no pair as a lost pair (its transport must let
    /// 0x080 through).
    Bus {
        /// The SYNC period (the counter's expected step).
        #[serde(rename = "period_ms", with = "crate::duration_ms")]
        period: Duration,
    },
    /// This driver sends SYNC (0x080) every `period` while streaming, and counts a SYNC it
    /// sent answered by no pair as a lost pair.
    Driver {
        /// The SYNC period.
        #[serde(rename = "period_ms", with = "crate::duration_ms")]
        period: Duration,
    },
}

impl SyncSource {
    /// The SYNC period.
    pub fn period(&self) -> Duration {
        match *self {
            SyncSource::Bus { period } | SyncSource::Driver { period } => period,
        }
    }
}

/// How the sensor streams.
///
/// In a configuration file: `{ kind = "async", cutoff_hz = 50.0, period_ms = 1.0 }`, or
/// `{ kind = "sync", cutoff_hz = 30.0, sync = { produced_by = "bus", period_ms = 1.0 } }`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum StreamMode {
    /// One pair per SYNC.
    Sync {
        /// Firmware low-pass cutoff.
        #[serde(rename = "cutoff_hz")]
        cutoff: Cutoff,
        /// Who sends the SYNC.
        #[serde(rename = "sync")]
        source: SyncSource,
    },
    /// One pair every `period` (microsecond resolution on the wire).
    Async {
        /// Firmware low-pass cutoff.
        #[serde(rename = "cutoff_hz")]
        cutoff: Cutoff,
        /// Period between pairs.
        #[serde(rename = "period_ms", with = "crate::duration_ms")]
        period: Duration,
    },
}

impl StreamMode {
    /// The expected time between two pairs.
    pub fn pair_period(&self) -> Duration {
        match *self {
            StreamMode::Sync { source, .. } => source.period(),
            StreamMode::Async { period, .. } => period,
        }
    }

    fn start_command(&self) -> Command {
        match *self {
            StreamMode::Sync { cutoff, .. } => Command::StartSync { cutoff },
            StreamMode::Async { cutoff, period } => Command::StartAsync {
                cutoff,
                period_us: u32::try_from(period.as_micros()).unwrap_or(u32::MAX),
            },
        }
    }
}

/// Configuration of one sensor's driver.
///
/// A configuration file carries it as a table; only `node` and `mode` are required, the rest
/// default as in [`Jr3Config::new`] and every duration is in milliseconds:
///
/// ```
/// # use rollator_jr3::{Jr3Config, NodeId, StreamMode};
/// let config: Jr3Config = toml::from_str(r#"
///     node = 1
///     mode = { kind = "sync", cutoff_hz = 30.0, sync = { produced_by = "bus", period_ms = 1.0 } }
///     ack_timeout_ms = 500
/// "#).unwrap();
/// assert_eq!(config.node, NodeId::new(1).unwrap());
/// assert_eq!(config.ack_timeout, std::time::Duration::from_millis(500));
/// assert!(toml::from_str::<Jr3Config>("node = 0\nmode = { kind = \"async\", cutoff_hz = 0, period_ms = 1 }")
///     .unwrap_err().to_string().contains("node id must be 1..=127"));
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Jr3ConfigFile", into = "Jr3ConfigFile")]
pub struct Jr3Config {
    /// The sensor's node id.
    pub node: NodeId,
    /// Sync or async streaming.
    pub mode: StreamMode,
    /// Full scales to use instead of asking the sensor (`None`: ask).
    pub full_scales: Option<FullScales>,
    /// How long to wait for each ACK (Jr3Mbed: 0.25 s).
    pub ack_timeout: Duration,
    /// Time between start and zeroing, for the filter to settle (Jr3Mbed: 100 ms).
    pub settle_before_zero: Duration,
    /// Whether initialisation zeroes the offsets.
    pub zero_on_init: bool,
    /// No sample for this long while streaming: stale.
    pub stale_after: Duration,
    /// Near-saturation threshold in counts.
    pub near_saturation: u16,
}

impl Jr3Config {
    /// Defaults of the Jr3Mbed host: 0.25 s ACK timeout, 100 ms settling, zeroing on; stale
    /// after five pair periods but at least 20 ms; near saturation at 26214 counts.
    pub fn new(node: NodeId, mode: StreamMode) -> Self {
        Jr3Config {
            node,
            mode,
            full_scales: None,
            ack_timeout: Duration::from_millis(250),
            settle_before_zero: Duration::from_millis(100),
            zero_on_init: true,
            stale_after: (mode.pair_period() * 5).max(Duration::from_millis(20)),
            near_saturation: DEFAULT_NEAR_SATURATION,
        }
    }

    /// Checks the values a configuration file may get wrong; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |key: &str, d: Duration| {
            if d.is_zero() {
                Err(format!("{key}: must be > 0"))
            } else {
                Ok(())
            }
        };
        match self.mode {
            StreamMode::Async { period, .. } => {
                positive("mode.period_ms", period)?;
                if period.as_micros() > u32::MAX as u128 {
                    return Err(format!(
                        "mode.period_ms: {period:?} does not fit the firmware's 32-bit microseconds"
                    ));
                }
            }
            StreamMode::Sync { source, .. } => positive("mode.sync.period_ms", source.period())?,
        }
        positive("ack_timeout_ms", self.ack_timeout)?;
        positive("stale_after_ms", self.stale_after)?;
        if self.near_saturation == 0 {
            return Err("near_saturation: must be > 0 counts".into());
        }
        if let Some(fs) = self.full_scales {
            fs.validate().map_err(|e| format!("full_scales: {e}"))?;
        }
        Ok(())
    }
}

/// [`Jr3Config`] as a configuration file writes it: optional keys default as in
/// [`Jr3Config::new`].
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Jr3ConfigFile {
    node: NodeId,
    mode: StreamMode,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    full_scales: Option<FullScales>,
    #[serde(default, with = "crate::duration_ms::option")]
    ack_timeout_ms: Option<Duration>,
    #[serde(default, with = "crate::duration_ms::option")]
    settle_before_zero_ms: Option<Duration>,
    #[serde(default)]
    zero_on_init: Option<bool>,
    #[serde(default, with = "crate::duration_ms::option")]
    stale_after_ms: Option<Duration>,
    #[serde(default)]
    near_saturation: Option<u16>,
}

impl TryFrom<Jr3ConfigFile> for Jr3Config {
    type Error = String;
    fn try_from(file: Jr3ConfigFile) -> Result<Self, String> {
        let defaults = Jr3Config::new(file.node, file.mode);
        let config = Jr3Config {
            full_scales: file.full_scales,
            ack_timeout: file.ack_timeout_ms.unwrap_or(defaults.ack_timeout),
            settle_before_zero: file
                .settle_before_zero_ms
                .unwrap_or(defaults.settle_before_zero),
            zero_on_init: file.zero_on_init.unwrap_or(defaults.zero_on_init),
            stale_after: file.stale_after_ms.unwrap_or(defaults.stale_after),
            near_saturation: file.near_saturation.unwrap_or(defaults.near_saturation),
            ..defaults
        };
        config.validate()?;
        Ok(config)
    }
}

impl From<Jr3Config> for Jr3ConfigFile {
    fn from(c: Jr3Config) -> Self {
        Jr3ConfigFile {
            node: c.node,
            mode: c.mode,
            full_scales: c.full_scales,
            ack_timeout_ms: Some(c.ack_timeout),
            settle_before_zero_ms: Some(c.settle_before_zero),
            zero_on_init: Some(c.zero_on_init),
            stale_after_ms: Some(c.stale_after),
            near_saturation: Some(c.near_saturation),
        }
    }
}

/// What the machine reports.
#[derive(Debug, Clone, PartialEq)]
pub enum Jr3Event {
    /// Initialisation finished: samples follow.
    Initialised {
        /// The full scales in use.
        full_scales: FullScales,
    },
    /// Initialisation failed; the machine waits for a BOOTUP to try again.
    InitFailed(Jr3Error),
    /// A decoded sample (only after initialisation).
    Sample(WrenchSample),
    /// A user command was acknowledged.
    CommandDone(Command),
    /// A user command failed (no ACK, or the sensor is not initialised).
    CommandFailed(Jr3Error),
    /// No sample for `stale_after`: do not use this sensor.
    Stale {
        /// The sensor.
        node: NodeId,
        /// The last sample's arrival, if any.
        last_sample: Option<Instant>,
    },
    /// Samples arrive again after [`Jr3Event::Stale`].
    Fresh {
        /// The sensor.
        node: NodeId,
    },
    /// The sensor sent BOOTUP (it rebooted): re-initialising.
    Rebooted {
        /// The sensor.
        node: NodeId,
    },
    /// STOP was acknowledged; streaming ended.
    Stopped {
        /// The sensor.
        node: NodeId,
    },
}

/// Where the machine is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Nothing asked yet.
    Idle,
    /// Running the initialisation sequence.
    Initialising,
    /// Initialised and streaming.
    Streaming,
    /// Stopped on request.
    Stopped,
    /// Initialisation failed; waiting for a BOOTUP (or a new `initialise`).
    Failed,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Step {
    Send { command: Command, user: bool },
    Wait(Duration),
    FinishInit,
}

#[derive(Debug, Clone, Copy)]
struct InFlight {
    command: Command,
    user: bool,
    deadline: Instant,
}

/// The host side of one JR3 sensor, without I/O.
#[derive(Debug)]
pub struct Jr3Machine {
    config: Jr3Config,
    phase: Phase,
    steps: VecDeque<Step>,
    in_flight: Option<InFlight>,
    waiting_until: Option<Instant>,
    fs_forces: Option<[u16; 3]>,
    fs_moments: Option<[u16; 3]>,
    scaler: Option<Scaler>,
    pairer: Pairer,
    streaming_since: Option<Instant>,
    last_sample: Option<Instant>,
    stale: bool,
    next_sync: Option<Instant>,
    outbox: VecDeque<CanFrame>,
    events: VecDeque<Jr3Event>,
    undecodable: u64,
}

impl Jr3Machine {
    /// A machine for `config`; nothing happens until [`Jr3Machine::initialise`].
    pub fn new(config: Jr3Config) -> Self {
        let scaler = config
            .full_scales
            .as_ref()
            .map(|fs| Scaler::new(fs, config.near_saturation));
        Jr3Machine {
            pairer: Pairer::new(config.node, config.mode.pair_period()),
            phase: Phase::Idle,
            steps: VecDeque::new(),
            in_flight: None,
            waiting_until: None,
            fs_forces: config.full_scales.map(|f| f.forces_n),
            fs_moments: config.full_scales.map(|f| f.moments_dnm),
            scaler,
            streaming_since: None,
            last_sample: None,
            stale: false,
            next_sync: None,
            outbox: VecDeque::new(),
            events: VecDeque::new(),
            undecodable: 0,
            config,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &Jr3Config {
        &self.config
    }

    /// The node id.
    pub fn node(&self) -> NodeId {
        self.config.node
    }

    /// Where the machine is.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Whether no sample came for `stale_after` while streaming.
    pub fn is_stale(&self) -> bool {
        self.stale
    }

    /// Pairing counters.
    pub fn pairing_stats(&self) -> PairingStats {
        self.pairer.stats()
    }

    /// Frames on this node's reply ids with a length the protocol does not allow (a CANopen
    /// node using the same node id, typically).
    pub fn undecodable_frames(&self) -> u64 {
        self.undecodable
    }

    /// The full scales in use, once known.
    pub fn full_scales(&self) -> Option<FullScales> {
        Some(FullScales {
            forces_n: self.fs_forces?,
            moments_dnm: self.fs_moments?,
        })
    }

    /// Starts (or restarts) the initialisation sequence: ping, start, full scales unless
    /// configured, settle, zero offsets.
    pub fn initialise(&mut self, now: Instant) {
        self.restart_init(now, None);
    }

    /// `quiet`: wait this long before the first command, ignoring ACKs meanwhile. ACKs name no
    /// command, so one still on its way from before a BOOTUP would otherwise be taken for the
    /// answer to the new ping, and every later ACK for the command before it.
    fn restart_init(&mut self, now: Instant, quiet: Option<Duration>) {
        self.phase = Phase::Initialising;
        self.steps.clear();
        self.in_flight = None;
        self.waiting_until = None;
        self.next_sync = None;
        self.streaming_since = None;
        self.stale = false;
        self.pairer.reset();
        if self.config.full_scales.is_none() {
            self.fs_forces = None;
            self.fs_moments = None;
            self.scaler = None;
        }
        if let Some(quiet) = quiet {
            self.steps.push_back(Step::Wait(quiet));
        }
        let mut push = |command| {
            self.steps.push_back(Step::Send {
                command,
                user: false,
            })
        };
        push(Command::GetState);
        push(self.config.mode.start_command());
        if self.config.full_scales.is_none() {
            push(Command::GetFullScalesForces);
            push(Command::GetFullScalesMoments);
        }
        if self.config.zero_on_init {
            self.steps
                .push_back(Step::Wait(self.config.settle_before_zero));
            self.steps.push_back(Step::Send {
                command: Command::ZeroOffsets,
                user: false,
            });
        }
        self.steps.push_back(Step::FinishInit);
        self.advance(now);
    }

    /// Queues a user command (zero offsets, set filter, stop, reset, ping); the outcome is a
    /// [`Jr3Event::CommandDone`] or [`Jr3Event::CommandFailed`].
    pub fn command(&mut self, command: Command, now: Instant) {
        self.steps.push_back(Step::Send {
            command,
            user: true,
        });
        self.advance(now);
    }

    fn ack(&mut self, status: AckStatus, scales: Option<[u16; 3]>, now: Instant) {
        let Some(flight) = self.in_flight.take() else {
            return; // An ACK nobody waits for (late, after a timeout): ignore.
        };
        let node = self.config.node;
        let command = flight.command;
        match status {
            AckStatus::Ready => {}
            // The firmware ignored the command: say so, and let the caller decide.
            AckStatus::NotInitialised => {
                return self.fail(flight.user, Jr3Error::NotInitialised { node, command });
            }
            AckStatus::Unknown(status) => {
                return self.fail(
                    flight.user,
                    Jr3Error::UnexpectedAck {
                        node,
                        command,
                        detail: format!("unknown state byte 0x{status:02X}"),
                    },
                );
            }
        }
        if command.expects_full_scales() != scales.is_some() {
            let detail = if scales.is_some() {
                "a 7-byte ACK with full scales".to_string()
            } else {
                "a 1-byte ACK without full scales".to_string()
            };
            return self.fail(
                flight.user,
                Jr3Error::UnexpectedAck {
                    node,
                    command,
                    detail,
                },
            );
        }
        match command {
            // Only the initialisation's own queries set the full scales in use: a user's query
            // must not replace configured full scales, nor change what `full_scales()` reports
            // while the scaler still uses the ones from initialisation.
            Command::GetFullScalesForces if !flight.user => self.fs_forces = scales,
            Command::GetFullScalesMoments if !flight.user => self.fs_moments = scales,
            Command::StartSync { .. } | Command::StartAsync { .. } => {
                self.pairer.reset();
                self.streaming_since = Some(now);
                self.last_sample = None;
                if let StreamMode::Sync {
                    source: SyncSource::Driver { .. },
                    ..
                } = self.config.mode
                {
                    self.next_sync = Some(now);
                }
            }
            Command::Stop => {
                self.next_sync = None;
                self.pairer.reset();
                if flight.user {
                    self.phase = Phase::Stopped;
                    self.events.push_back(Jr3Event::Stopped { node });
                }
            }
            _ => {}
        }
        if flight.user {
            self.events.push_back(Jr3Event::CommandDone(command));
        }
        self.advance(now);
    }

    fn fail(&mut self, user: bool, error: Jr3Error) {
        if user {
            self.events.push_back(Jr3Event::CommandFailed(error));
        } else {
            // Keep queued user commands; drop the rest of the init sequence.
            self.steps
                .retain(|s| matches!(s, Step::Send { user: true, .. }));
            self.waiting_until = None;
            self.next_sync = None;
            self.phase = Phase::Failed;
            self.events.push_back(Jr3Event::InitFailed(error));
        }
    }

    fn advance(&mut self, now: Instant) {
        while self.in_flight.is_none() && self.waiting_until.is_none() {
            let Some(step) = self.steps.pop_front() else {
                return;
            };
            match step {
                Step::Send { command, user } => {
                    self.outbox.push_back(command.encode(self.config.node));
                    self.in_flight = Some(InFlight {
                        command,
                        user,
                        deadline: now + self.config.ack_timeout,
                    });
                }
                Step::Wait(d) => self.waiting_until = Some(now + d),
                Step::FinishInit => self.finish_init(now),
            }
        }
    }

    fn finish_init(&mut self, now: Instant) {
        let node = self.config.node;
        let Some(full_scales) = self.full_scales() else {
            return self.fail(
                false,
                Jr3Error::BadFullScales {
                    node,
                    detail: "full scales unknown".into(),
                },
            );
        };
        if let Err(detail) = full_scales.validate() {
            return self.fail(false, Jr3Error::BadFullScales { node, detail });
        }
        self.scaler = Some(Scaler::new(&full_scales, self.config.near_saturation));
        self.phase = Phase::Streaming;
        // Staleness counts from here: samples before zeroing are not delivered.
        self.streaming_since = Some(now);
        self.last_sample = None;
        self.events.push_back(Jr3Event::Initialised { full_scales });
    }
}

/// Whether `frame` is the bus SYNC (id 0x080; any length: a CANopen SYNC may carry a counter).
fn is_sync(frame: &CanFrame) -> bool {
    matches!(frame, CanFrame::Data(d) if d.id() == CanId::Standard(SYNC_ID))
}

impl Machine for Jr3Machine {
    type Input = CanFrame;
    type Transmit = CanFrame;
    type Event = Jr3Event;

    /// Takes a received frame (frames of other nodes are ignored).
    fn handle_input(&mut self, frame: &CanFrame, received_at: Instant) {
        let node = self.config.node;
        if is_sync(frame) {
            // The bus's SYNC, which the sensor answers with a pair: what lost pairs are counted
            // against (a SYNC this driver produces is counted as it is sent).
            if let StreamMode::Sync {
                source: SyncSource::Bus { .. },
                ..
            } = self.config.mode
            {
                self.pairer.sync(received_at);
            }
            return;
        }
        let reply = match decode_reply(frame) {
            Ok((n, reply)) if n == node => reply,
            Ok(_) => return,
            Err(error) => {
                let ours = frame
                    .id()
                    .is_some_and(|id| !id.is_extended() && id.raw() & 0x7F == node.get() as u32);
                if ours && matches!(error, crate::codec::DecodeError::BadLength { .. }) {
                    // Log the first one only: this path may run at the streaming rate.
                    if self.undecodable == 0 {
                        tracing::warn!(%node, %error, "undecodable frame on a JR3 reply id (counted from now on)");
                    }
                    self.undecodable += 1;
                }
                return;
            }
        };
        match reply {
            Reply::Forces(t) => self.pairer.forces(t, received_at),
            Reply::Moments(t) => {
                // Every pair goes through the pairer, also before the full scales are known:
                // the lost-pair accounting then follows the SYNCs from the start.
                let Some((raw, counter, forces_at)) = self.pairer.moments(t) else {
                    return;
                };
                if let Some(scaler) = self.scaler
                    && self.phase == Phase::Streaming
                {
                    let (wrench, saturation) = scaler.scale(&raw);
                    let sample = WrenchSample {
                        node,
                        wrench,
                        raw,
                        counter,
                        received_at: forces_at,
                        saturation,
                    };
                    self.last_sample = Some(received_at);
                    if self.stale {
                        self.stale = false;
                        self.events.push_back(Jr3Event::Fresh { node });
                    }
                    self.events.push_back(Jr3Event::Sample(sample));
                }
            }
            Reply::Bootup => {
                if self.phase != Phase::Idle {
                    self.events.push_back(Jr3Event::Rebooted { node });
                    let quiet = self.config.ack_timeout;
                    self.restart_init(received_at, Some(quiet));
                }
            }
            Reply::Ack(status) => self.ack(status, None, received_at),
            Reply::AckFullScales(status, scales) => self.ack(status, Some(scales), received_at),
        }
    }

    fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.outbox.pop_front()
    }

    /// The earliest of: the ACK deadline, the end of settling, the next SYNC to produce, the
    /// staleness check.
    fn poll_timeout(&self) -> Option<Instant> {
        let stale_check = match self.phase {
            Phase::Streaming if !self.stale => self
                .last_sample
                .or(self.streaming_since)
                .map(|t| t + self.config.stale_after),
            _ => None,
        };
        [
            self.in_flight.map(|f| f.deadline),
            self.waiting_until,
            self.next_sync,
            stale_check,
        ]
        .into_iter()
        .flatten()
        .min()
    }

    /// Lets time pass: ACK timeouts, settling, SYNC production, staleness.
    fn handle_timeout(&mut self, now: Instant) {
        if let Some(flight) = self.in_flight
            && now >= flight.deadline
        {
            self.in_flight = None;
            let error = Jr3Error::AckTimeout {
                node: self.config.node,
                command: flight.command,
                timeout: self.config.ack_timeout,
            };
            self.fail(flight.user, error);
        }
        if let Some(until) = self.waiting_until
            && now >= until
        {
            self.waiting_until = None;
        }
        if let Some(at) = self.next_sync
            && now >= at
        {
            self.outbox.push_back(sync_frame());
            self.pairer.sync(now);
            let period = self.config.mode.pair_period();
            // Keep the SYNC grid; if we fell behind by more than a period, restart it from now.
            let next = at + period;
            self.next_sync = Some(if next <= now { now + period } else { next });
        }
        if self.phase == Phase::Streaming
            && !self.stale
            && let Some(since) = self.last_sample.or(self.streaming_since)
            && now >= since + self.config.stale_after
        {
            self.stale = true;
            self.events.push_back(Jr3Event::Stale {
                node: self.config.node,
                last_sample: self.last_sample,
            });
        }
        self.advance(now);
    }

    fn poll_event(&mut self) -> Option<Jr3Event> {
        self.events.pop_front()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::{HostMessage, RawTriple, decode_host_message};
    use rollator_time::{Clock, ManualClock};

    fn node() -> NodeId {
        NodeId::new(3).unwrap()
    }

    fn sent_command(m: &mut Jr3Machine) -> Command {
        let frame = m.poll_transmit().expect("a frame to send");
        match decode_host_message(&frame).unwrap() {
            HostMessage::Command(n, c) => {
                assert_eq!(n, node());
                c
            }
            HostMessage::Sync => panic!("SYNC where a command was expected"),
        }
    }

    fn ack(m: &mut Jr3Machine, reply: Reply, now: Instant) {
        m.handle_input(&reply.encode(node()), now);
    }

    #[test]
    fn init_sequence_then_samples() {
        let t0 = ManualClock::new().now();
        let mode = StreamMode::Async {
            cutoff: Cutoff(1000),
            period: Duration::from_millis(1),
        };
        let mut m = Jr3Machine::new(Jr3Config::new(node(), mode));
        m.initialise(t0);
        assert_eq!(sent_command(&mut m), Command::GetState);
        assert_eq!(m.poll_timeout(), Some(t0 + Duration::from_millis(250)));
        ack(&mut m, Reply::Ack(AckStatus::Ready), t0);
        assert_eq!(
            sent_command(&mut m),
            Command::StartAsync {
                cutoff: Cutoff(1000),
                period_us: 1000
            }
        );
        ack(&mut m, Reply::Ack(AckStatus::Ready), t0);
        assert_eq!(sent_command(&mut m), Command::GetFullScalesForces);
        ack(
            &mut m,
            Reply::AckFullScales(AckStatus::Ready, [100, 100, 200]),
            t0,
        );
        assert_eq!(sent_command(&mut m), Command::GetFullScalesMoments);
        ack(
            &mut m,
            Reply::AckFullScales(AckStatus::Ready, [50, 50, 50]),
            t0,
        );
        assert!(m.poll_transmit().is_none(), "waits before zeroing");
        let t1 = t0 + Duration::from_millis(100);
        assert_eq!(m.poll_timeout(), Some(t1));
        m.handle_timeout(t1);
        assert_eq!(sent_command(&mut m), Command::ZeroOffsets);
        ack(&mut m, Reply::Ack(AckStatus::Ready), t1);
        assert!(matches!(m.poll_event(), Some(Jr3Event::Initialised { .. })));
        let t = RawTriple {
            values: [8192, 0, 0],
            counter: 7,
        };
        ack(&mut m, Reply::Forces(t), t1);
        ack(&mut m, Reply::Moments(t), t1);
        match m.poll_event() {
            Some(Jr3Event::Sample(s)) => assert_eq!((s.wrench.fx, s.wrench.mx), (50.0, 2.5)),
            other => panic!("expected a sample, got {other:?}"),
        }
    }

    #[test]
    fn canopen_frames_on_our_ids_are_counted_not_taken() {
        let t0 = ManualClock::new().now();
        let mode = StreamMode::Async {
            cutoff: Cutoff::NONE,
            period: Duration::from_millis(1),
        };
        let mut m = Jr3Machine::new(Jr3Config::new(node(), mode));
        m.initialise(t0);
        // A CANopen boot-up of node 3 (DLC 1) and an SDO request to node 3 (0x603).
        m.handle_input(&CanFrame::data_std(0x703, &[0x00]), t0);
        m.handle_input(
            &CanFrame::data_std(0x603, &[0x40, 0x00, 0x10, 0, 0, 0, 0]),
            t0,
        );
        // Node 4's traffic is not ours.
        m.handle_input(&CanFrame::data_std(0x704, &[0x00]), t0);
        assert_eq!(m.undecodable_frames(), 2);
        assert!(m.poll_event().is_none(), "no reboot seen");
        assert_eq!(m.phase(), Phase::Initialising);
    }

    #[test]
    fn a_missing_ack_names_node_and_command() {
        let t0 = ManualClock::new().now();
        let mode = StreamMode::Sync {
            cutoff: Cutoff::NONE,
            source: SyncSource::Driver {
                period: Duration::from_millis(1),
            },
        };
        let mut m = Jr3Machine::new(Jr3Config::new(node(), mode));
        m.initialise(t0);
        assert_eq!(sent_command(&mut m), Command::GetState);
        m.handle_timeout(t0 + Duration::from_millis(250));
        match m.poll_event() {
            Some(Jr3Event::InitFailed(e)) => {
                let text = e.to_string();
                assert!(
                    text.contains("node 3") && text.contains("GET_STATE"),
                    "{text}"
                );
            }
            other => panic!("expected InitFailed, got {other:?}"),
        }
        assert_eq!(m.phase(), Phase::Failed);
    }

    /// Found by the fuzz target `jr3_machine`: a user's full-scale query answered with other
    /// values replaced the configured full scales at the next initialisation, scaling every
    /// force by the sensor's answer instead of the configuration.
    #[test]
    fn a_users_full_scale_query_changes_neither_configured_nor_initialised_scales() {
        let t0 = ManualClock::new().now();
        let mode = StreamMode::Async {
            cutoff: Cutoff::NONE,
            period: Duration::from_millis(1),
        };
        let configured = FullScales {
            forces_n: [200, 200, 400],
            moments_dnm: [200, 200, 200],
        };
        let mut config = Jr3Config::new(node(), mode);
        config.full_scales = Some(configured);
        config.zero_on_init = false;
        let mut m = Jr3Machine::new(config);
        let init = |m: &mut Jr3Machine| {
            m.initialise(t0);
            assert_eq!(sent_command(m), Command::GetState);
            ack(m, Reply::Ack(AckStatus::Ready), t0);
            assert!(matches!(sent_command(m), Command::StartAsync { .. }));
            ack(m, Reply::Ack(AckStatus::Ready), t0);
            match m.poll_event() {
                Some(Jr3Event::Initialised { full_scales }) => full_scales,
                other => panic!("expected Initialised, got {other:?}"),
            }
        };
        assert_eq!(init(&mut m), configured);
        m.command(Command::GetFullScalesForces, t0);
        assert_eq!(sent_command(&mut m), Command::GetFullScalesForces);
        ack(
            &mut m,
            Reply::AckFullScales(AckStatus::Ready, [65281; 3]),
            t0,
        );
        assert!(matches!(m.poll_event(), Some(Jr3Event::CommandDone(_))));
        assert_eq!(m.full_scales(), Some(configured));
        assert_eq!(
            init(&mut m),
            configured,
            "re-initialised with the sensor's answer"
        );
        let t = RawTriple {
            values: [8192, 0, 0],
            counter: 1,
        };
        ack(&mut m, Reply::Forces(t), t0);
        ack(&mut m, Reply::Moments(t), t0);
        match m.poll_event() {
            Some(Jr3Event::Sample(s)) => assert_eq!(s.wrench.fx, 100.0),
            other => panic!("expected a sample, got {other:?}"),
        }
    }

    // Lost-pair accounting in sync mode: pairs are counted lost from the SYNCs left
    // unanswered, so a SYNC the host sends late is not blamed on the sensor.

    fn ms(ms: f64) -> Duration {
        Duration::from_secs_f64(ms / 1000.0)
    }

    /// A machine streaming in `mode` from the returned instant (configured full scales, no
    /// zeroing), and that instant.
    fn streaming(mode: StreamMode) -> (Jr3Machine, Instant) {
        let t0 = ManualClock::new().now();
        let mut config = Jr3Config::new(node(), mode);
        config.full_scales = Some(FullScales {
            forces_n: [100; 3],
            moments_dnm: [100; 3],
        });
        config.zero_on_init = false;
        let mut m = Jr3Machine::new(config);
        m.initialise(t0);
        assert_eq!(sent_command(&mut m), Command::GetState);
        ack(&mut m, Reply::Ack(AckStatus::Ready), t0);
        sent_command(&mut m);
        ack(&mut m, Reply::Ack(AckStatus::Ready), t0);
        assert!(matches!(m.poll_event(), Some(Jr3Event::Initialised { .. })));
        (m, t0)
    }

    fn sync_mode(source: SyncSource) -> StreamMode {
        StreamMode::Sync {
            cutoff: Cutoff::NONE,
            source,
        }
    }

    fn bus_sync() -> StreamMode {
        sync_mode(SyncSource::Bus { period: ms(1.0) })
    }

    /// The sensor's sample counter at `t`: one count per 128.5 us since `t0`.
    fn counter_at(t0: Instant, t: Instant) -> u16 {
        ((t - t0).as_nanos() / crate::sample::SENSOR_SAMPLE_PERIOD.as_nanos()) as u16
    }

    /// How the sensor answers one SYNC.
    #[derive(Clone, Copy, PartialEq)]
    enum Answer {
        Pair,
        /// Nothing (the SYNC was missed, or both frames lost).
        Nothing,
        /// The FORCES frame is lost: the MOMENTS frame is an orphan.
        MomentsOnly,
        /// The MOMENTS frame carries another counter (the emulator's `corrupt_next_pairs`).
        Mismatch,
    }

    /// The answer to a SYNC at `sync_at`, arriving at `at`.
    fn answer(m: &mut Jr3Machine, t0: Instant, sync_at: Instant, at: Instant, how: Answer) {
        let counter = counter_at(t0, sync_at);
        let triple = |counter| RawTriple {
            values: [0; 3],
            counter,
        };
        match how {
            Answer::Nothing => {}
            Answer::Pair | Answer::Mismatch => {
                ack(m, Reply::Forces(triple(counter)), at);
                let moments = if how == Answer::Mismatch {
                    counter.wrapping_add(1)
                } else {
                    counter
                };
                ack(m, Reply::Moments(triple(moments)), at);
            }
            Answer::MomentsOnly => ack(m, Reply::Moments(triple(counter)), at),
        }
    }

    /// Samples delivered so far (drains the events).
    fn samples_delivered(m: &mut Jr3Machine) -> usize {
        std::iter::from_fn(|| m.poll_event())
            .filter(|e| matches!(e, Jr3Event::Sample(_)))
            .count()
    }

    /// Sync mode with the bus producing the SYNC: a SYNC at each of `syncs_ms` after the start,
    /// each answered `latency` later as `how` says (a pair unless listed), the frames taken in
    /// the order of their times on the wire. With `host_sees_sync` false the SYNCs reach the
    /// sensor only (the counter-based fallback). Returns the pairing counters and the samples
    /// delivered.
    fn bus_run(
        syncs_ms: &[f64],
        latency: Duration,
        how: &[(usize, Answer)],
        host_sees_sync: bool,
    ) -> (PairingStats, usize) {
        let (mut m, t0) = streaming(bus_sync());
        // (time, the SYNC's index, whether this is the SYNC itself)
        let mut wire: Vec<(Instant, usize, bool)> = Vec::new();
        for (i, &at) in syncs_ms.iter().enumerate() {
            wire.push((t0 + ms(at), i, true));
            wire.push((t0 + ms(at) + latency, i, false));
        }
        wire.sort_by_key(|&(at, i, is_sync)| (at, i, !is_sync));
        for (at, i, is_sync) in wire {
            if is_sync {
                if host_sees_sync {
                    m.handle_input(&sync_frame(), at);
                }
            } else {
                let how = how
                    .iter()
                    .find(|&&(j, _)| j == i)
                    .map_or(Answer::Pair, |&(_, a)| a);
                answer(&mut m, t0, t0 + ms(syncs_ms[i]), at, how);
            }
        }
        let delivered = samples_delivered(&mut m);
        (m.pairing_stats(), delivered)
    }

    /// SYNC every 1 ms, but the 11th comes 3 ms after the 10th (the host was late).
    fn late_syncs() -> Vec<f64> {
        (1..=10).chain(13..=30).map(f64::from).collect()
    }

    #[test]
    fn late_bus_syncs_lose_no_pair() {
        let syncs = late_syncs();
        // Answered within the period, and after the next SYNC (the pair still in flight).
        for latency in [ms(0.3), ms(1.2), ms(2.5)] {
            let (stats, delivered) = bus_run(&syncs, latency, &[], true);
            assert_eq!(delivered, syncs.len(), "latency {latency:?}");
            assert_eq!(stats.pairs, syncs.len() as u64);
            assert_eq!(stats.missed_pairs, 0, "latency {latency:?}");
        }
        // What the counter alone says (the host sees no SYNC): two pairs lost in the gap.
        let (stats, _) = bus_run(&syncs, ms(0.3), &[], false);
        assert_eq!(stats.missed_pairs, 2);
        // Two SYNC producers for a while (the robot's temporary SYNC task and its control
        // thread), one of them late: every SYNC is answered, nothing is lost.
        let two: Vec<f64> = syncs.iter().flat_map(|&t| [t, t + 0.4]).collect();
        for latency in [ms(0.3), ms(0.5)] {
            let (stats, delivered) = bus_run(&two, latency, &[], true);
            assert_eq!((stats.missed_pairs, delivered), (0, two.len()));
        }
    }

    #[test]
    fn a_pair_really_lost_on_the_bus_counts_one() {
        let regular: Vec<f64> = (1..=30).map(f64::from).collect();
        for syncs in [&regular, &late_syncs()] {
            for latency in [ms(0.3), ms(1.2)] {
                for how in [Answer::Nothing, Answer::MomentsOnly, Answer::Mismatch] {
                    // The 6th SYNC, and the 12th (right after the late one in `late_syncs`).
                    for lost in [5, 11] {
                        let (stats, delivered) = bus_run(syncs, latency, &[(lost, how)], true);
                        let case = format!("latency {latency:?}, SYNC {lost} lost");
                        assert_eq!(delivered, syncs.len() - 1, "{case}");
                        assert_eq!(stats.missed_pairs, 1, "{case}");
                        assert_eq!(
                            (stats.orphan_moments, stats.counter_mismatches),
                            match how {
                                Answer::MomentsOnly => (1, 0),
                                Answer::Mismatch => (0, 1),
                                _ => (0, 0),
                            },
                            "{case}"
                        );
                    }
                }
            }
        }
        // Three in a row.
        let how = [5, 6, 7].map(|i| (i, Answer::Nothing));
        let (stats, _) = bus_run(&regular, ms(0.3), &how, true);
        assert_eq!(stats.missed_pairs, 3);
    }

    /// Sync mode with this driver producing the SYNC, its wake-ups at `wakeups_ms`: each SYNC
    /// it sends is answered `latency` later (nothing for the SYNCs listed in `unanswered`).
    fn driver_run(wakeups_ms: &[f64], latency: Duration, unanswered: &[usize]) -> PairingStats {
        let mode = sync_mode(SyncSource::Driver { period: ms(1.0) });
        let (mut m, t0) = streaming(mode);
        let mut in_flight: VecDeque<(Instant, Instant)> = VecDeque::new();
        let mut sent = 0;
        for &wake in wakeups_ms {
            let now = t0 + ms(wake);
            // Answers that arrived before this wake-up are taken first.
            while let Some(&(sync_at, at)) = in_flight.front()
                && at <= now
            {
                in_flight.pop_front();
                answer(&mut m, t0, sync_at, at, Answer::Pair);
            }
            m.handle_timeout(now);
            while let Some(frame) = m.poll_transmit() {
                assert_eq!(frame, sync_frame());
                if !unanswered.contains(&sent) {
                    in_flight.push_back((now, now + latency));
                }
                sent += 1;
            }
        }
        m.pairing_stats()
    }

    #[test]
    fn late_driver_syncs_lose_no_pair() {
        // The machine keeps its 1 ms grid; one wake-up comes 3 ms after the one before.
        let wakeups = late_syncs();
        for latency in [ms(0.3), ms(1.2)] {
            let stats = driver_run(&wakeups, latency, &[]);
            assert_eq!(stats.missed_pairs, 0, "latency {latency:?}");
            assert!(stats.pairs >= 25, "{stats:?}");
            // A SYNC answered by nothing is a lost pair, also right after the late one.
            for lost in [5, 11] {
                let stats = driver_run(&wakeups, latency, &[lost]);
                assert_eq!(stats.missed_pairs, 1, "latency {latency:?}, SYNC {lost}");
            }
        }
    }

    #[test]
    fn async_mode_counts_from_the_counter_and_ignores_sync() {
        let mode = StreamMode::Async {
            cutoff: Cutoff::NONE,
            period: ms(1.0),
        };
        let (mut m, t0) = streaming(mode);
        // A pair every 1 ms on the sensor's clock but the 11th 3 ms after the 10th, and a
        // CANopen SYNC on the bus after each (which an async sensor does not answer).
        for at in late_syncs() {
            let at = t0 + ms(at);
            answer(&mut m, t0, at, at, Answer::Pair);
            m.handle_input(&CanFrame::data_std(0x080, &[1]), at + ms(0.5));
        }
        assert_eq!(samples_delivered(&mut m), late_syncs().len());
        assert_eq!(m.pairing_stats().missed_pairs, 2);
    }
}

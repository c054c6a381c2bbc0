//! The emulated firmware without I/O, as a [`Machine`]: frames and `now` in, frames out, next
//! deadline, and what it saw as events.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rollator_can::CanFrame;
use rollator_jr3::{
    AckStatus, Command, Cutoff, FullScales, HostMessage, NodeId, RawTriple, Reply,
    SENSOR_SAMPLE_PERIOD, Wrench, decode_host_message,
};
use rollator_time::Machine;

/// Events kept for a caller that does not take them; older ones are dropped first (and
/// counted in [`EmulatorStats::events_dropped`]).
const MAX_EVENTS: usize = 256;

/// What the emulated board did, for a log of what it sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Jr3EmulatorEvent {
    /// Start-up finished; BOOTUP went out.
    Booted,
    /// A command for this node arrived and was answered with `status` (0x01: the board was
    /// not ready and ignored it).
    Command {
        /// The command.
        command: Command,
        /// The state byte of the ACK.
        status: AckStatus,
    },
}

/// How the emulated sensor is built.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    /// The node id (firmware default 1).
    pub node: NodeId,
    /// Full scales reported and used for scaling (forces N, moments dN m).
    pub full_scales: FullScales,
    /// Standard deviation of the Gaussian noise on each axis of one raw sample (N, N m).
    pub noise_std: Wrench,
    /// A constant sensor offset added to the true wrench; zeroing removes it.
    pub bias: Wrench,
    /// Seed of the noise generator.
    pub seed: u64,
    /// Time from power-on (or reboot) to BOOTUP; commands before it get ACK 0x01.
    pub boot_time: Duration,
}

impl EmulatorConfig {
    /// A sensor on `node` with JR3-like full scales (200 N, 200 N, 400 N; 20, 20, 20 N m),
    /// 0.5 N / 0.02 N m noise, no bias, seed 1, 10 ms boot.
    pub fn new(node: NodeId) -> Self {
        EmulatorConfig {
            node,
            full_scales: FullScales {
                forces_n: [200, 200, 400],
                moments_dnm: [200, 200, 200],
            },
            noise_std: Wrench::new([0.5; 3], [0.02; 3]),
            bias: Wrench::default(),
            seed: 1,
            boot_time: Duration::from_millis(10),
        }
    }
}

/// The firmware's state as an ACK reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FirmwareState {
    /// Reading the sensor EEPROM; BOOTUP follows at `ready_at`.
    Booting {
        /// When start-up completes.
        ready_at: Instant,
    },
    /// Initialised.
    Ready,
}

/// What the emulated sensor is streaming.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Streaming {
    /// Not started, or stopped.
    Off,
    /// One pair per SYNC.
    Sync,
    /// One pair every `period`, the next at `next_at`.
    Async {
        /// Period.
        period: Duration,
        /// Next pair.
        next_at: Instant,
    },
}

/// Counters of what the emulator did, for tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EmulatorStats {
    /// Commands received for this node.
    pub commands: u64,
    /// SYNC frames received.
    pub syncs: u64,
    /// FORCES + MOMENTS pairs sent.
    pub pairs_sent: u64,
    /// ZERO_OFFS executed.
    pub zeroings: u64,
    /// Events dropped because nobody took them (see [`Jr3EmulatorEvent`]).
    pub events_dropped: u64,
}

/// The emulated JR3 board: firmware state machine, 7.8 kHz sample clock, first-order filter,
/// offsets, scaling and clamping, noise, faults.
#[derive(Debug)]
pub struct Jr3EmulatorCore {
    config: EmulatorConfig,
    rng: ChaCha8Rng,
    state: FirmwareState,
    streaming: Streaming,
    alpha: f64,
    // Filter state and offset in SI, order fx..mz.
    filtered: [f64; 6],
    offset: [f64; 6],
    true_wrench: Wrench,
    // Sample clock: samples since `epoch`, counter = samples mod 2^16.
    epoch: Instant,
    samples: u64,
    silent: bool,
    corrupt_pairs: u32,
    outbox: VecDeque<CanFrame>,
    events: VecDeque<Jr3EmulatorEvent>,
    stats: EmulatorStats,
}

/// The firmware's smoothing factor for a cutoff: `alpha = T / (T + 1/(2 pi fc))`, 1 without
/// a filter.
pub fn smoothing_factor(cutoff: Cutoff) -> f64 {
    if cutoff.0 == 0 {
        return 1.0;
    }
    let t = SENSOR_SAMPLE_PERIOD.as_secs_f64();
    t / (t + 1.0 / (2.0 * std::f64::consts::PI * cutoff.hz()))
}

impl Jr3EmulatorCore {
    /// A sensor powered on at `now`; it sends BOOTUP after `boot_time`.
    pub fn new(config: EmulatorConfig, now: Instant) -> Self {
        Jr3EmulatorCore {
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            state: FirmwareState::Booting {
                ready_at: now + config.boot_time,
            },
            streaming: Streaming::Off,
            alpha: 1.0,
            filtered: [0.0; 6],
            offset: [0.0; 6],
            true_wrench: Wrench::default(),
            epoch: now,
            samples: 0,
            silent: false,
            corrupt_pairs: 0,
            outbox: VecDeque::new(),
            events: VecDeque::new(),
            stats: EmulatorStats::default(),
            config,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &EmulatorConfig {
        &self.config
    }

    /// Firmware state.
    pub fn state(&self) -> FirmwareState {
        self.state
    }

    /// Streaming mode.
    pub fn streaming(&self) -> Streaming {
        self.streaming
    }

    /// The current frame counter.
    pub fn counter(&self) -> u16 {
        self.samples as u16
    }

    /// The smoothing factor in use.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// What the emulator did so far.
    pub fn stats(&self) -> EmulatorStats {
        self.stats
    }

    /// Sets the wrench really applied to the sensor (sensor frame, SI); it holds until changed.
    pub fn set_true_wrench(&mut self, wrench: Wrench, now: Instant) {
        // Samples up to now saw the old wrench.
        self.advance_to(now);
        self.true_wrench = wrench;
    }

    /// Fault: stop answering and sending anything (`true`), or resume (`false`).
    pub fn set_silent(&mut self, silent: bool) {
        self.silent = silent;
        if silent {
            self.outbox.clear();
        }
    }

    /// Fault: the next `pairs` MOMENTS frames carry a counter that does not match their FORCES.
    pub fn corrupt_next_pairs(&mut self, pairs: u32) {
        self.corrupt_pairs = pairs;
    }

    /// Fault: power-cycle the board at `now` (streaming off, offsets lost, BOOTUP later).
    pub fn reboot(&mut self, now: Instant) {
        self.state = FirmwareState::Booting {
            ready_at: now + self.config.boot_time,
        };
        self.streaming = Streaming::Off;
        self.alpha = 1.0;
        self.filtered = [0.0; 6];
        self.offset = [0.0; 6];
        self.samples = 0;
        self.epoch = now;
        self.outbox.clear();
    }

    fn command(&mut self, command: Command, now: Instant) {
        if self.state != FirmwareState::Ready {
            // Not initialised: ACK 0x01 and do nothing.
            let reply = if command.expects_full_scales() {
                Reply::AckFullScales(AckStatus::NotInitialised, [0; 3])
            } else {
                Reply::Ack(AckStatus::NotInitialised)
            };
            self.event(Jr3EmulatorEvent::Command {
                command,
                status: AckStatus::NotInitialised,
            });
            return self.send(reply);
        }
        self.event(Jr3EmulatorEvent::Command {
            command,
            status: AckStatus::Ready,
        });
        self.advance_to(now);
        let ready = Reply::Ack(AckStatus::Ready);
        match command {
            Command::StartSync { cutoff } => {
                self.start(now);
                self.alpha = smoothing_factor(cutoff);
                self.streaming = Streaming::Sync;
                self.send(ready);
            }
            Command::StartAsync { cutoff, period_us } => {
                self.start(now);
                self.alpha = smoothing_factor(cutoff);
                // A zero period would spin the firmware's thread; one sample is the floor here.
                let period = Duration::from_micros(period_us as u64).max(SENSOR_SAMPLE_PERIOD);
                self.send(ready);
                self.streaming = Streaming::Async {
                    period,
                    next_at: now,
                };
            }
            Command::Stop => {
                self.streaming = Streaming::Off;
                self.samples = 0;
                self.send(ready);
            }
            Command::ZeroOffsets => {
                self.offset = self.filtered;
                self.stats.zeroings += 1;
                self.send(ready);
            }
            Command::SetFilter { cutoff } => {
                self.alpha = smoothing_factor(cutoff);
                self.send(ready);
            }
            Command::GetState | Command::Reset => self.send(ready),
            Command::GetFullScalesForces => self.send(Reply::AckFullScales(
                AckStatus::Ready,
                self.config.full_scales.forces_n,
            )),
            Command::GetFullScalesMoments => self.send(Reply::AckFullScales(
                AckStatus::Ready,
                self.config.full_scales.moments_dnm,
            )),
        }
    }

    fn start(&mut self, now: Instant) {
        if self.streaming == Streaming::Off {
            // The acquisition restarts: counter from 0, filter from rest.
            self.epoch = now;
            self.samples = 0;
            self.filtered = [0.0; 6];
        }
    }

    /// Runs the sample clock up to `now`. The input is constant between calls, so `n` filter
    /// steps are applied in closed form: the deterministic part decays by `(1 - a)^n` and the
    /// filtered noise has variance `s^2 a (1 - (1 - a)^(2n)) / (2 - a)`, exactly what `n`
    /// individual steps with independent Gaussian samples give.
    fn advance_to(&mut self, now: Instant) {
        if self.state != FirmwareState::Ready || self.streaming == Streaming::Off {
            return;
        }
        let due = self.samples_at(now);
        let n = due.saturating_sub(self.samples);
        if n == 0 {
            return;
        }
        self.samples = due;
        let a = self.alpha;
        let decay = (1.0 - a).powf(n as f64);
        let noise_gain = (a * (1.0 - decay * decay) / (2.0 - a)).sqrt();
        let truth = self.true_wrench.to_array();
        let bias = self.config.bias.to_array();
        let std = self.config.noise_std.to_array();
        for i in 0..6 {
            let input = truth[i] + bias[i];
            let noise: f64 = StandardNormal.sample(&mut self.rng);
            self.filtered[i] =
                input + decay * (self.filtered[i] - input) + std[i] * noise_gain * noise;
        }
    }

    /// The sample count at `at` (the sample clock's, without advancing it).
    fn samples_at(&self, at: Instant) -> u64 {
        let elapsed = at.saturating_duration_since(self.epoch);
        (elapsed.as_nanos() / SENSOR_SAMPLE_PERIOD.as_nanos()) as u64
    }

    fn send_pair(&mut self) {
        let counter = self.counter();
        self.send_pair_counted(counter);
    }

    fn send_pair_counted(&mut self, counter: u16) {
        let fs = &self.config.full_scales;
        let mut raw = [0i16; 6];
        for (i, r) in raw.iter_mut().enumerate() {
            let per_count = if i < 3 {
                fs.forces_n[i] as f64 / 16384.0
            } else {
                fs.moments_dnm[i - 3] as f64 / (16384.0 * 10.0)
            };
            let counts = ((self.filtered[i] - self.offset[i]) / per_count).round();
            // The firmware's fixed-point conversion clamps at the 16-bit range.
            *r = counts.clamp(i16::MIN as f64, i16::MAX as f64) as i16;
        }
        let moments_counter = if self.corrupt_pairs > 0 {
            self.corrupt_pairs -= 1;
            counter.wrapping_add(1)
        } else {
            counter
        };
        self.send(Reply::Forces(RawTriple {
            values: [raw[0], raw[1], raw[2]],
            counter,
        }));
        self.send(Reply::Moments(RawTriple {
            values: [raw[3], raw[4], raw[5]],
            counter: moments_counter,
        }));
        self.stats.pairs_sent += 1;
    }

    fn event(&mut self, event: Jr3EmulatorEvent) {
        if self.silent {
            return;
        }
        if self.events.len() >= MAX_EVENTS {
            self.events.pop_front();
            self.stats.events_dropped += 1;
        }
        self.events.push_back(event);
    }

    fn send(&mut self, reply: Reply) {
        if !self.silent {
            self.outbox.push_back(reply.encode(self.config.node));
        }
    }
}

impl Machine for Jr3EmulatorCore {
    type Input = CanFrame;
    type Transmit = CanFrame;
    type Event = Jr3EmulatorEvent;

    fn poll_transmit(&mut self) -> Option<CanFrame> {
        self.outbox.pop_front()
    }

    /// Start-up completing, or the next async pair.
    fn poll_timeout(&self) -> Option<Instant> {
        match (self.state, self.streaming) {
            (FirmwareState::Booting { ready_at }, _) => Some(ready_at),
            (FirmwareState::Ready, Streaming::Async { next_at, .. }) => Some(next_at),
            _ => None,
        }
    }

    /// Lets time pass: start-up completes, async pairs go out.
    fn handle_timeout(&mut self, now: Instant) {
        if let FirmwareState::Booting { ready_at } = self.state
            && now >= ready_at
        {
            self.state = FirmwareState::Ready;
            self.send(Reply::Bootup);
            self.event(Jr3EmulatorEvent::Booted);
        }
        if let Streaming::Async { period, next_at } = self.streaming
            && now >= next_at
        {
            self.advance_to(next_at);
            self.send_pair();
            // A late wake-up skips pairs rather than bursting them, as a periodic thread does.
            let mut next = next_at + period;
            if next <= now {
                next = now + period;
            }
            self.streaming = Streaming::Async {
                period,
                next_at: next,
            };
        }
    }

    /// Takes a frame from the bus.
    fn handle_input(&mut self, frame: &CanFrame, now: Instant) {
        if self.silent {
            return;
        }
        match decode_host_message(frame) {
            Ok(HostMessage::Sync) => {
                self.stats.syncs += 1;
                if self.state == FirmwareState::Ready && self.streaming == Streaming::Sync {
                    self.advance_to(now);
                    // In real time a SYNC can reach the core after a wrench update already
                    // advanced the sample clock past the SYNC's time on the wire: its pair
                    // carries the counter of that time, as the board's would (in virtual time
                    // the clock is never ahead, and this is the current counter).
                    let counter = self.samples_at(now).min(self.samples) as u16;
                    self.send_pair_counted(counter);
                }
            }
            Ok(HostMessage::Command(node, command)) if node == self.config.node => {
                self.stats.commands += 1;
                self.command(command, now);
            }
            // Other nodes' frames and non-JR3 traffic: the firmware's filter drops them.
            _ => {}
        }
    }

    fn poll_event(&mut self) -> Option<Jr3EmulatorEvent> {
        self.events.pop_front()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rollator_jr3::decode_reply;
    use rollator_time::{Clock, ManualClock};

    fn node() -> NodeId {
        NodeId::new(1).unwrap()
    }

    /// A core with `config` that booted at once (no boot time) at `t0`.
    fn booted(mut config: EmulatorConfig, t0: Instant) -> Jr3EmulatorCore {
        config.boot_time = Duration::ZERO;
        let mut core = Jr3EmulatorCore::new(config, t0);
        core.handle_timeout(t0);
        core
    }

    fn replies(core: &mut Jr3EmulatorCore) -> Vec<Reply> {
        std::iter::from_fn(|| core.poll_transmit())
            .map(|f| decode_reply(&f).unwrap().1)
            .collect()
    }

    #[test]
    fn not_initialised_until_bootup_then_ready() {
        let t0 = ManualClock::new().now();
        let mut core = Jr3EmulatorCore::new(EmulatorConfig::new(node()), t0);
        core.handle_input(&Command::GetState.encode(node()), t0);
        assert_eq!(replies(&mut core), [Reply::Ack(AckStatus::NotInitialised)]);
        let t1 = t0 + Duration::from_millis(10);
        assert_eq!(core.poll_timeout(), Some(t1));
        core.handle_timeout(t1);
        core.handle_input(&Command::GetState.encode(node()), t1);
        assert_eq!(
            replies(&mut core),
            [Reply::Bootup, Reply::Ack(AckStatus::Ready)]
        );
    }

    #[test]
    fn the_counter_counts_samples_and_values_clamp() {
        let t0 = ManualClock::new().now();
        let mut config = EmulatorConfig::new(node());
        config.noise_std = Wrench::default();
        let mut core = booted(config, t0);
        core.handle_input(
            &Command::StartSync {
                cutoff: Cutoff::NONE,
            }
            .encode(node()),
            t0,
        );
        // 1 ms = 7.78 samples; 300 N on a 200 N full scale axis = 24576 counts, 500 N clamps.
        core.set_true_wrench(Wrench::new([300.0, 500.0, -100.0], [0.0; 3]), t0);
        core.handle_input(&rollator_jr3::sync_frame(), t0 + Duration::from_millis(1));
        let r = replies(&mut core);
        assert_eq!(
            r[2],
            Reply::Forces(RawTriple {
                values: [24576, i16::MAX, -4096],
                counter: 7
            })
        );
        core.handle_input(&Command::Stop.encode(node()), t0 + Duration::from_millis(2));
        assert_eq!(core.counter(), 0);
    }

    #[test]
    fn a_sync_that_arrives_after_a_later_wrench_update_carries_its_own_counter() {
        // In real time the world may set the wrench (advancing the sample clock to its now)
        // before a SYNC stamped earlier on the wire reaches the core: the pair must still
        // count the samples up to the SYNC, or the host sees a step of 0 and then a gap.
        let t0 = ManualClock::new().now();
        let mut core = booted(EmulatorConfig::new(node()), t0);
        core.handle_input(
            &Command::StartSync {
                cutoff: Cutoff::NONE,
            }
            .encode(node()),
            t0,
        );
        let counters = |core: &mut Jr3EmulatorCore| -> Vec<u16> {
            replies(core)
                .into_iter()
                .filter_map(|r| match r {
                    Reply::Forces(t) => Some(t.counter),
                    _ => None,
                })
                .collect()
        };
        counters(&mut core);
        let ms = Duration::from_millis;
        core.handle_input(&rollator_jr3::sync_frame(), t0 + ms(1));
        core.set_true_wrench(Wrench::default(), t0 + ms(3));
        core.handle_input(&rollator_jr3::sync_frame(), t0 + ms(2));
        core.handle_input(&rollator_jr3::sync_frame(), t0 + ms(3));
        // 7.78 samples per ms: 1 ms -> 7, 2 ms -> 15, 3 ms -> 23.
        assert_eq!(counters(&mut core), [7, 15, 23]);
    }

    #[test]
    fn a_canopen_tpdo1_of_the_same_node_id_reads_as_start_sync() {
        // Why JR3 node ids must differ from every CANopen node id on the bus: the firmware
        // dispatches on `id & 0x780`, so drive 1's TPDO1 (0x181) is a START_SYNC for JR3 node 1.
        let t0 = ManualClock::new().now();
        let mut core = booted(EmulatorConfig::new(node()), t0);
        core.handle_input(
            &CanFrame::data_std(0x181, &[0x37, 0x02, 0, 0, 0, 0, 0, 0]),
            t0,
        );
        assert_eq!(core.streaming(), Streaming::Sync);
        assert!((core.alpha() - smoothing_factor(Cutoff(0x0237))).abs() < 1e-15);
        // Another node's commands are not for this board.
        core.handle_input(&Command::Stop.encode(NodeId::new(2).unwrap()), t0);
        assert_eq!(core.streaming(), Streaming::Sync);
    }

    #[test]
    fn the_filter_factor_follows_the_firmware() {
        // fc = 10 Hz: 1/(2 pi 10) = 15.915 ms; alpha = 128.5 us / (128.5 us + 15.915 ms).
        let a = smoothing_factor(Cutoff(1000));
        assert!((a - 0.128_5 / (0.128_5 + 15.915_494)).abs() < 1e-6);
        assert_eq!(smoothing_factor(Cutoff::NONE), 1.0);
    }
}

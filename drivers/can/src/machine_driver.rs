//! The one async loop around a CAN [`Machine`]: every CAN driver and emulator core is run by it.

use futures::FutureExt;
use rollator_time::{Clock, Machine, TokioClock};

use crate::frame::CanFrame;
use crate::transport::CanTransport;

/// What stopped [`MachineDriver::next_event`].
#[derive(Debug, thiserror::Error)]
pub enum MachineDriverError<E: std::error::Error + 'static> {
    /// Sending a frame failed. The frame is dropped (as a full SocketCAN queue drops it); the
    /// machine's own timeouts notice a missing answer. Call `next_event` again to go on.
    #[error("sending a CAN frame failed")]
    Send(#[source] E),
    /// Receiving failed. Call `next_event` again to go on, unless the kind is `Closed`.
    #[error("receiving a CAN frame failed")]
    Receive(#[source] E),
}

impl<E: crate::TransportError> MachineDriverError<E> {
    /// The transport error inside.
    pub fn transport_error(&self) -> &E {
        match self {
            MachineDriverError::Send(e) | MachineDriverError::Receive(e) => e,
        }
    }
}

/// Frames already received that one pass of [`MachineDriver::next_event`] hands to the
/// machine, without waiting, before a deadline that is due; a backlog larger than this is
/// taken over several passes, the loop yielding to the runtime between them.
pub const RECEIVED_PER_PASS: usize = 64;

/// At most this many frames already received are handed to the machine before a deadline
/// that is due, however many wait: the bound on how long a flood can hold off the machine's
/// deadlines (its periodic frames, SYNC and heartbeats), a few milliseconds of frame handling.
/// 4096 is the in-process endpoint's receive queue (`DEFAULT_RX_QUEUE`), more than a SocketCAN
/// socket's default receive buffer holds, and about 1.8 s of this robot's drive-bus traffic
/// at 1 kHz (two TPDO1 a millisecond, TPDO2 and the heartbeats): a task held that long finds
/// its frames judged before its deadlines.
pub const RECEIVED_BEFORE_DEADLINE: usize = 4096;

/// A [`Machine`] that speaks CAN frames, on a [`CanTransport`], reading the time from a
/// [`Clock`] (tokio's by default, so a paused test clock drives it).
///
/// [`MachineDriver::next_event`] is the whole loop: send what the machine queued, hand over an
/// event if there is one, otherwise wait for a frame or the machine's deadline (the deadline
/// wins a tie). A frame is handed to the machine with its receive timestamp. It is
/// cancel-safe, so it can sit in a `tokio::select!` beside the application's own channels: a
/// frame taken from the machine but not yet sent is kept and sent first next time.
///
/// A deadline that is due is handled only after the frames already received by then (taken
/// without waiting, [`RECEIVED_PER_PASS`] a pass, up to [`RECEIVED_BEFORE_DEADLINE`] in all):
/// a task that was held off its CPU past a deadline must not judge a heartbeat missing that
/// is waiting in its receive queue. The bound keeps a flood from starving the deadlines (the
/// machine's periodic frames, SYNC and heartbeats).
#[derive(Debug)]
pub struct MachineDriver<M, T, C = TokioClock> {
    machine: M,
    transport: T,
    clock: C,
    unsent: Option<CanFrame>,
    /// Frames taken since a deadline became due and was not yet handled.
    backlog: usize,
}

impl<M, T> MachineDriver<M, T, TokioClock>
where
    M: Machine<Input = CanFrame, Transmit = CanFrame>,
    T: CanTransport,
{
    /// Runs `machine` on `transport` on tokio's clock.
    pub fn new(machine: M, transport: T) -> Self {
        Self::with_clock(machine, transport, TokioClock)
    }
}

impl<M, T, C> MachineDriver<M, T, C>
where
    M: Machine<Input = CanFrame, Transmit = CanFrame>,
    T: CanTransport,
    C: Clock,
{
    /// Runs `machine` on `transport`, reading the time from `clock`. Sleeping is always on
    /// tokio's timer, so `clock` must agree with it (the system clock or tokio's own).
    pub fn with_clock(machine: M, transport: T, clock: C) -> Self {
        Self {
            machine,
            transport,
            clock,
            unsent: None,
            backlog: 0,
        }
    }

    /// The machine.
    pub fn machine(&self) -> &M {
        &self.machine
    }

    /// The machine, to give it commands; they take effect at the next `next_event`.
    pub fn machine_mut(&mut self) -> &mut M {
        &mut self.machine
    }

    /// The clock.
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// The current time on the driver's clock.
    pub fn now(&self) -> rollator_time::Instant {
        self.clock.now()
    }

    /// The transport (e.g. to read its statistics).
    pub fn transport(&self) -> &T {
        &self.transport
    }

    /// Gives back the machine and the transport.
    pub fn into_parts(self) -> (M, T) {
        (self.machine, self.transport)
    }

    /// Sends every frame the machine has queued.
    pub async fn flush(&mut self) -> Result<(), MachineDriverError<T::Error>> {
        loop {
            let frame = match self.unsent.take() {
                Some(frame) => frame,
                None => match self.machine.poll_transmit() {
                    Some(frame) => frame,
                    None => return Ok(()),
                },
            };
            self.unsent = Some(frame);
            let sent = self.transport.send(&frame).await;
            self.unsent = None;
            sent.map_err(MachineDriverError::Send)?;
        }
    }

    /// Drives the machine until it has an event, and returns it.
    pub async fn next_event(&mut self) -> Result<M::Event, MachineDriverError<T::Error>> {
        loop {
            // A machine that is behind its deadlines is served without waiting; this keeps the
            // loop from holding the worker thread longer than tokio's cooperative budget.
            tokio::task::consume_budget().await;
            self.flush().await?;
            if let Some(event) = self.machine.poll_event() {
                return Ok(event);
            }
            let now = self.clock.now();
            match self.machine.poll_timeout() {
                Some(deadline) if deadline <= now => {
                    if !self.handle_due_deadline()? {
                        // More frames wait: let the runtime's other tasks run between passes.
                        tokio::task::yield_now().await;
                    }
                    continue;
                }
                deadline => {
                    let sleep = async {
                        match deadline {
                            Some(at) => tokio::time::sleep_until(at.into()).await,
                            None => std::future::pending().await,
                        }
                    };
                    // The deadline first: a machine's periodic frames (SYNC, heartbeats) must
                    // not starve behind a flood of received ones.
                    tokio::select! {
                        biased;
                        // Handled at once or, with frames waiting, by the next passes.
                        () = sleep => {
                            self.handle_due_deadline()?;
                        }
                        received = self.transport.recv() => {
                            let received = received.map_err(MachineDriverError::Receive)?;
                            self.machine.handle_input(&received.frame, received.timestamp);
                        }
                    }
                }
            }
        }
    }

    /// A deadline is due: first the frames already received, with their receive timestamps,
    /// [`RECEIVED_PER_PASS`] at most, then, once none is left (or [`RECEIVED_BEFORE_DEADLINE`]
    /// were taken for this deadline), the deadline at the clock's time after them. Returns
    /// whether the deadline was handled; if not, the caller yields and comes back. A receive
    /// error ends the taking; the deadline is handled all the same, and the error returned.
    ///
    /// Taking without waiting is one poll of `recv` with nothing awaited in between; `recv` is
    /// cancel-safe (the trait's contract: the SocketCAN backend reads the frame with a
    /// synchronous `read` once its readiness is seen, and the in-process endpoint is an mpsc
    /// receive), so a poll that finds nothing loses nothing. The poll is outside tokio's
    /// cooperative budget (`unconstrained`): with the budget spent, a ready receive would
    /// report pending, and the deadline would be judged before the frames again.
    fn handle_due_deadline(&mut self) -> Result<bool, MachineDriverError<T::Error>> {
        let mut failed = None;
        let mut empty = false;
        for _ in 0..RECEIVED_PER_PASS {
            match tokio::task::unconstrained(self.transport.recv()).now_or_never() {
                None => {
                    empty = true;
                    break;
                }
                Some(Ok(received)) => {
                    self.backlog += 1;
                    self.machine
                        .handle_input(&received.frame, received.timestamp);
                }
                Some(Err(e)) => {
                    failed = Some(MachineDriverError::Receive(e));
                    break;
                }
            }
        }
        let handled = empty || failed.is_some() || self.backlog >= RECEIVED_BEFORE_DEADLINE;
        if handled {
            self.backlog = 0;
            let now = self.clock.now();
            self.machine.handle_timeout(now);
        }
        failed.map_or(Ok(handled), Err)
    }
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;
    use std::time::{Duration, Instant};

    use super::*;
    use crate::VirtualBus;

    /// Answers 0x100 frames with 0x200 frames carrying the same data, and reports a timeout
    /// 10 ms after the last question.
    #[derive(Debug, Default)]
    struct Responder {
        out: VecDeque<CanFrame>,
        events: VecDeque<&'static str>,
        deadline: Option<Instant>,
    }

    impl Machine for Responder {
        type Input = CanFrame;
        type Transmit = CanFrame;
        type Event = &'static str;
        fn handle_input(&mut self, frame: &CanFrame, now: Instant) {
            if let CanFrame::Data(d) = frame
                && d.id().raw() == 0x100
            {
                self.out.push_back(CanFrame::data_std(0x200, d.data()));
                self.events.push_back("answered");
                self.deadline = Some(now + Duration::from_millis(10));
            }
        }
        fn poll_transmit(&mut self) -> Option<CanFrame> {
            self.out.pop_front()
        }
        fn poll_timeout(&self) -> Option<Instant> {
            self.deadline
        }
        fn handle_timeout(&mut self, now: Instant) {
            if self.deadline.is_some_and(|d| d <= now) {
                self.deadline = None;
                self.events.push_back("quiet");
            }
        }
        fn poll_event(&mut self) -> Option<&'static str> {
            self.events.pop_front()
        }
    }

    #[tokio::test(start_paused = true)]
    async fn the_loop_answers_frames_and_keeps_the_machine_deadlines() {
        let bus = VirtualBus::new();
        let mut peer = bus.endpoint();
        let mut driver = MachineDriver::new(Responder::default(), bus.endpoint());
        peer.send(&CanFrame::data_std(0x100, &[7])).await.unwrap();
        let t0 = tokio::time::Instant::now();
        assert_eq!(driver.next_event().await.unwrap(), "answered");
        assert_eq!(driver.next_event().await.unwrap(), "quiet");
        assert_eq!(t0.elapsed(), Duration::from_millis(10));
        let answer = peer.recv().await.unwrap();
        assert_eq!(answer.frame, CanFrame::data_std(0x200, &[7]));
    }

    /// A heartbeat consumer in miniature: every 0x701 frame is a heartbeat, "lost" is
    /// reported once its timeout passes without one; counts the heartbeats it was handed.
    #[derive(Debug)]
    struct Watcher {
        timeout: Duration,
        last_seen: Option<Instant>,
        lost: bool,
        heard: usize,
        heard_at_loss: Option<usize>,
        inputs: usize,
        inputs_at_loss: Option<usize>,
        events: VecDeque<&'static str>,
    }

    impl Watcher {
        fn new(timeout: Duration) -> Self {
            Watcher {
                timeout,
                last_seen: None,
                lost: false,
                heard: 0,
                heard_at_loss: None,
                inputs: 0,
                inputs_at_loss: None,
                events: VecDeque::new(),
            }
        }
    }

    impl Machine for Watcher {
        type Input = CanFrame;
        type Transmit = CanFrame;
        type Event = &'static str;
        fn handle_input(&mut self, frame: &CanFrame, now: Instant) {
            self.inputs += 1;
            if frame.id().is_some_and(|id| id.raw() == 0x701) {
                self.heard += 1;
                self.last_seen = Some(now);
                self.lost = false;
            }
        }
        fn poll_transmit(&mut self) -> Option<CanFrame> {
            None
        }
        fn poll_timeout(&self) -> Option<Instant> {
            self.last_seen
                .filter(|_| !self.lost)
                .map(|t| t + self.timeout)
        }
        fn handle_timeout(&mut self, now: Instant) {
            if let Some(t) = self.last_seen
                && !self.lost
                && now >= t + self.timeout
            {
                self.lost = true;
                self.heard_at_loss = Some(self.heard);
                self.inputs_at_loss = Some(self.inputs);
                self.events.push_back("lost");
            }
        }
        fn poll_event(&mut self) -> Option<&'static str> {
            self.events.pop_front()
        }
    }

    /// Sends a heartbeat every `period` until `stop_after` of them were sent.
    fn heartbeats(
        mut peer: crate::VirtualEndpoint,
        period: Duration,
        count: usize,
    ) -> tokio::task::JoinHandle<()> {
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(period);
            for _ in 0..count {
                tick.tick().await;
                peer.send(&CanFrame::data_std(0x701, &[0x05]))
                    .await
                    .unwrap();
            }
        })
    }

    #[tokio::test(start_paused = true)]
    async fn a_held_task_judges_the_deadline_after_the_frames_it_has_received() {
        let bus = VirtualBus::new();
        let peer = bus.endpoint();
        let mut driver =
            MachineDriver::new(Watcher::new(Duration::from_millis(100)), bus.endpoint());
        // 40 heartbeats every 20 ms: 0 to 780 ms; and, as on the drive bus, two TPDOs a
        // millisecond: the held task finds some 600 frames queued, several passes' worth.
        let t0 = tokio::time::Instant::now();
        let sender = heartbeats(peer, Duration::from_millis(20), 40);
        let mut tpdo_peer = bus.endpoint();
        let tpdos = tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(1));
            for _ in 0..780 {
                tick.tick().await;
                for id in [0x181, 0x182] {
                    tpdo_peer
                        .send(&CanFrame::data_std(id, &[0; 8]))
                        .await
                        .unwrap();
                }
            }
        });
        // The first heartbeat arms the watch.
        assert!(
            tokio::time::timeout(Duration::from_millis(5), driver.next_event())
                .await
                .is_err()
        );
        assert_eq!(driver.machine().heard, 1);
        // The driver's task is held 300 ms (not polled) while the heartbeats keep coming: its
        // deadline (100 ms) is long overdue when it runs again.
        tokio::time::sleep_until(t0 + Duration::from_millis(310)).await;
        assert!(driver.machine().poll_timeout().unwrap() < driver.now());
        let held = tokio::time::timeout(Duration::from_millis(300), driver.next_event()).await;
        assert!(held.is_err(), "a false loss: {held:?}");
        assert!(driver.machine().heard >= 30, "{}", driver.machine().heard);
        assert!(driver.machine().inputs > 600, "{}", driver.machine().inputs);
        // A real silence still times out: 100 ms after the last heartbeat (780 ms).
        sender.await.unwrap();
        assert_eq!(driver.next_event().await.unwrap(), "lost");
        assert_eq!(t0.elapsed(), Duration::from_millis(880));
        tpdos.await.unwrap();
        assert_eq!(driver.machine().heard_at_loss, Some(40));
    }

    #[tokio::test(start_paused = true)]
    async fn a_flood_of_received_frames_delays_a_due_deadline_by_a_bounded_number_of_frames() {
        let bus = VirtualBus::new();
        let mut peer = bus.endpoint();
        let endpoint = bus.endpoint_with(crate::EndpointOptions {
            rx_queue: 10_000,
            ..Default::default()
        });
        let mut driver = MachineDriver::new(Watcher::new(Duration::from_millis(100)), endpoint);
        peer.send(&CanFrame::data_std(0x701, &[0x05]))
            .await
            .unwrap();
        assert!(
            tokio::time::timeout(Duration::from_millis(5), driver.next_event())
                .await
                .is_err()
        );
        // The heartbeat falls silent; a babbling node fills the queue while the task is held
        // past the deadline.
        tokio::time::sleep(Duration::from_millis(200)).await;
        let flood = RECEIVED_BEFORE_DEADLINE + 1000;
        for k in 0..flood {
            peer.send(&CanFrame::data_std(0x010, &(k as u16).to_le_bytes()))
                .await
                .unwrap();
        }
        let t = tokio::time::Instant::now();
        assert_eq!(driver.next_event().await.unwrap(), "lost");
        assert_eq!(t.elapsed(), Duration::ZERO);
        // Judged after the frames waiting, but not after the whole flood: after the bound.
        let taken = driver.machine().inputs_at_loss.unwrap();
        assert_eq!(
            taken,
            1 + RECEIVED_BEFORE_DEADLINE,
            "the heartbeat and the bound"
        );
        let mut rx = driver.into_parts().1;
        let mut left = 0;
        while rx.try_recv().is_some() {
            left += 1;
        }
        assert_eq!(left, 1000);
    }

    /// The same on the real clock with the runtime's thread blocked (what a SCHED_FIFO hog on
    /// its CPU does), the heartbeats sent from a thread of their own.
    #[test]
    fn a_blocked_runtime_thread_does_not_lose_a_heartbeat_it_has_received() {
        let bus = VirtualBus::new();
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .unwrap();
        let mut driver =
            MachineDriver::new(Watcher::new(Duration::from_millis(250)), bus.endpoint());
        let sender_rt = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .unwrap();
        let peer = bus.endpoint();
        let period = Duration::from_millis(10);
        let sender = std::thread::spawn(move || {
            sender_rt.block_on(async move { heartbeats(peer, period, 100).await.unwrap() })
        });
        rt.block_on(async {
            // Until the first heartbeat arms the watch (the sender's thread may start late).
            for _ in 0..100 {
                let first =
                    tokio::time::timeout(Duration::from_millis(20), driver.next_event()).await;
                assert!(first.is_err(), "{first:?}");
                if driver.machine().heard >= 1 {
                    break;
                }
            }
            assert!(driver.machine().heard >= 1);
        });
        // The runtime's thread held for 500 ms, twice the timeout.
        std::thread::sleep(Duration::from_millis(500));
        rt.block_on(async {
            let held = tokio::time::timeout(Duration::from_millis(100), driver.next_event()).await;
            assert!(held.is_err(), "a false loss: {held:?}");
        });
        sender.join().unwrap();
        rt.block_on(async {
            assert_eq!(driver.next_event().await.unwrap(), "lost");
        });
        assert_eq!(driver.machine().heard_at_loss, Some(100));
    }
}

//! Classic CAN for the rollator: typed frames, one transport trait, two backends, and the tools
//! around them (bus events, bus load, candump logs, a conformance suite).
//!
//! # Where to start
//!
//! - [`CanFrame`]: data, remote and error frames with valid ids; [`ReceivedFrame`] adds the
//!   receive timestamp.
//! - [`CanTransport`]: the small async interface (send, receive) that every driver and every
//!   emulator is generic over. Its errors map to a [`TransportErrorKind`] a driver can act on.
//! - Backends: [`VirtualBus`], an in-process bus with SocketCAN semantics for tests on virtual
//!   time (immediate, or [`VirtualBus::with_bitrate`] with frame timing and arbitration), and
//!   [`SocketCan`], a raw socket on a Linux CAN interface.
//! - [`TrySend`]: the real-time thread's sender, non-blocking, allocation-free and lock-free,
//!   for both backends ([`SocketCan::open_sender`], [`VirtualBus::sender`]).
//! - [`MachineDriver`]: the one async loop that runs any sans-IO CAN machine
//!   ([`rollator_time::Machine`] with `Input = Transmit = CanFrame`) on a transport.
//! - [`bus_event`]: error frames decoded into [`BusEvent`]s (bus-off, error passive, ...).
//! - [`netlink`]: controller state and bitrate of a real interface; vcan for tests.
//! - [`bus_load`]: frame lengths and the load of a periodic schedule at a bitrate.
//! - [`candump_log`]: the `candump -L` log format, read and written.
//! - [`conformance`]: the checks every backend must pass.
//!
//! ```
//! use rollator_can::{CanFrame, CanTransport, VirtualBus};
//! # tokio_test_block(async {
//! let bus = VirtualBus::new();
//! let (mut master, mut drive) = (bus.endpoint(), bus.endpoint());
//! master.send(&CanFrame::data_std(0x601, &[0x40, 0x41, 0x60, 0, 0, 0, 0, 0])).await.unwrap();
//! let got = drive.recv().await.unwrap();
//! assert_eq!(got.frame.id().unwrap().raw(), 0x601);
//! # });
//! # fn tokio_test_block(f: impl std::future::Future<Output = ()>) {
//! #     tokio::runtime::Builder::new_current_thread().build().unwrap().block_on(f)
//! # }
//! ```
//!
//! On hardware the same driver code takes a [`SocketCan`] instead:
//!
//! ```no_run
//! use rollator_can::{CanTransport, EndpointOptions, SocketCan, bus_event};
//! # async fn run() -> Result<(), rollator_can::SocketCanError> {
//! let mut can0 = SocketCan::open_with("can0", &EndpointOptions {
//!     error_mask: bus_event::class::ALL,
//!     ..Default::default()
//! })?;
//! let received = can0.recv().await?;
//! if let rollator_can::CanFrame::Error(e) = received.frame {
//!     for event in bus_event::decode(&e) {
//!         eprintln!("can0: {event:?}");
//!     }
//! }
//! # Ok(()) }
//! ```

//!
//! A control thread sends its cyclic frames through a [`TrySend`], on either backend:
//!
//! ```
//! use rollator_can::{CanFrame, CanTransport, TrySend, VirtualBus};
//! # tokio::runtime::Builder::new_current_thread().enable_time().start_paused(true).build().unwrap().block_on(async {
//! let bus = VirtualBus::with_bitrate(1_000_000);
//! let mut drive = bus.endpoint();
//! // Made inside the runtime, usable from any thread.
//! let mut rt = bus.sender();
//! rt.try_send(&CanFrame::data_std(0x080, &[])).unwrap(); // SYNC
//! let sync = drive.recv().await.unwrap();
//! assert_eq!(sync.frame.id().unwrap().raw(), 0x080);
//! # });
//! ```

#![warn(missing_docs)]

pub mod bus_event;
pub mod bus_load;
pub mod candump_log;
pub mod conformance;
mod frame;
mod machine_driver;
pub mod netlink;
mod socketcan_backend;
mod transport;
mod try_send;
mod virtual_bus;

pub use bus_event::BusEvent;
pub use frame::{
    CanFrame, CanId, DataFrame, ErrorFrame, FrameError, MAX_EXTENDED_ID, MAX_STANDARD_ID,
    ReceivedFrame, RemoteFrame,
};
pub use machine_driver::{
    MachineDriver, MachineDriverError, RECEIVED_BEFORE_DEADLINE, RECEIVED_PER_PASS,
};
pub use socketcan_backend::{SocketCan, SocketCanError, SocketCanSender};
pub use transport::{
    CanFilter, CanTransport, TransportError, TransportErrorKind, frames, passes_filters,
};
pub use try_send::TrySend;
pub use virtual_bus::{
    BusStats, DEFAULT_RX_QUEUE, DEFAULT_SENDER_RING, EndpointOptions, LatencyStats, VirtualBus,
    VirtualBusError, VirtualEndpoint, VirtualSender,
};

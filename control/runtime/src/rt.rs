//! Real-time setup of the calling thread: `SCHED_FIFO`, `mlockall`, CPU affinity, a wake-up
//! latency request to the CPU idle governor, zero timer slack, a pre-faulted stack, and the
//! absolute-deadline sleep on `CLOCK_MONOTONIC`.
//!
//! Everything goes through `nix` except `pthread_setschedparam` and
//! `sched_get_priority_{min,max}`, for which `nix` has no wrapper (they stay `libc` calls).

use std::fmt;
use std::fs::File;
use std::io::Write;
use std::time::Instant;

use nix::errno::Errno;
use nix::sched::{CpuSet, sched_setaffinity};
use nix::sys::mman::{MlockAllFlags, mlockall};
use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_nanosleep};
use nix::unistd::{Pid, SysconfVar, sysconf};

use crate::error::RuntimeError;

/// Puts the calling thread at `SCHED_FIFO` `priority` (threads it creates inherit it).
pub fn set_current_thread_fifo(priority: i32) -> std::io::Result<()> {
    set_current_thread_policy(libc::SCHED_FIFO, priority)
}

/// Puts the calling thread back at `SCHED_OTHER`: a thread inherits its creator's policy, so
/// one made by a `SCHED_FIFO` thread is real-time too unless it resets itself.
pub fn set_current_thread_other() -> std::io::Result<()> {
    set_current_thread_policy(libc::SCHED_OTHER, 0)
}

fn set_current_thread_policy(policy: libc::c_int, priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self is the calling thread; `param` outlives the call. nix has no
    // wrapper for pthread_setschedparam.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), policy, &param) };
    if rc != 0 {
        // pthread functions return the error number instead of setting errno.
        return Err(std::io::Error::from_raw_os_error(rc));
    }
    Ok(())
}

/// The kernel's PM QoS interface: while a process holds it open with a value written, no CPU
/// enters an idle state whose exit latency exceeds that many microseconds.
const CPU_DMA_LATENCY: &str = "/dev/cpu_dma_latency";

/// How the control thread is made real-time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RealtimeConfig {
    /// `SCHED_FIFO` priority, 1..=99 (default 80: above the kernel's threaded IRQ handlers at
    /// 50, below its watchdogs at 99).
    pub priority: i32,
    /// Pin the thread to this CPU (`None`: any CPU).
    pub cpu: Option<usize>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`: no page faults after start-up (default on).
    pub lock_memory: bool,
    /// Hold `/dev/cpu_dma_latency` at this many microseconds while the loop runs, so no CPU
    /// sleeps in an idle state slower to leave than that (default `Some(0)`, as `cyclictest`
    /// does; `None` leaves the idle governor alone). On this project's development VM this
    /// alone halves the median wake-up latency (see `latency-vs-cyclictest.sh`). Needs root
    /// (the device is `crw------- root`) or a udev rule giving the service's user access.
    pub cpu_dma_latency_us: Option<u32>,
    /// Stack size of the control thread in bytes (default 1 MiB).
    pub stack_size: usize,
    /// Bytes of stack touched before the loop so it is resident (default 256 KiB; at most half
    /// of `stack_size`).
    pub prefault_stack: usize,
    /// If the system refuses a step (not root, no `RLIMIT_RTPRIO`), run anyway at normal
    /// priority and report it instead of failing (tests, simulator). Default off.
    pub allow_non_realtime: bool,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            priority: 80,
            cpu: None,
            lock_memory: true,
            cpu_dma_latency_us: Some(0),
            stack_size: 1 << 20,
            prefault_stack: 256 << 10,
            allow_non_realtime: false,
        }
    }
}

impl RealtimeConfig {
    /// Checks the ranges; the error names the key.
    pub fn validate(&self) -> Result<(), RuntimeError> {
        // SAFETY: plain queries without pointers (nix has no wrapper for them).
        let (min, max) = unsafe {
            (
                libc::sched_get_priority_min(libc::SCHED_FIFO),
                libc::sched_get_priority_max(libc::SCHED_FIFO),
            )
        };
        if !(min..=max).contains(&self.priority) {
            return Err(RuntimeError::Config {
                key: "realtime.priority",
                reason: format!(
                    "must be in {min}..={max} for SCHED_FIFO, got {}",
                    self.priority
                )
                .into(),
            });
        }
        if let Some(cpu) = self.cpu {
            let configured = sysconf(SysconfVar::_NPROCESSORS_CONF)
                .ok()
                .flatten()
                .and_then(|n| usize::try_from(n).ok())
                .unwrap_or(CpuSet::count());
            if cpu >= CpuSet::count() || cpu >= configured {
                return Err(RuntimeError::Config {
                    key: "realtime.cpu",
                    reason: format!("no CPU {cpu} (this machine has {configured})").into(),
                });
            }
        }
        if self.prefault_stack > self.stack_size / 2 {
            return Err(RuntimeError::Config {
                key: "realtime.prefault_stack",
                reason: format!(
                    "must be at most half of realtime.stack_size ({}), got {}",
                    self.stack_size, self.prefault_stack
                )
                .into(),
            });
        }
        Ok(())
    }
}

/// A real-time setup step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RealtimeStep {
    /// `pthread_setschedparam(SCHED_FIFO)`.
    Scheduler,
    /// `mlockall`.
    MemoryLock,
    /// `sched_setaffinity`.
    Affinity,
    /// Writing `/dev/cpu_dma_latency`.
    CpuDmaLatency,
    /// `prctl(PR_SET_TIMERSLACK)`.
    TimerSlack,
}

/// A step the system refused, with its error number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RealtimeRefusal {
    /// Which step.
    pub step: RealtimeStep,
    /// `errno` (e.g. `EPERM`).
    pub errno: i32,
}

impl RealtimeRefusal {
    /// The system's error.
    pub fn error(&self) -> std::io::Error {
        std::io::Error::from_raw_os_error(self.errno)
    }
}

impl fmt::Display for RealtimeRefusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let call = match self.step {
            RealtimeStep::Scheduler => "pthread_setschedparam(SCHED_FIFO)",
            RealtimeStep::MemoryLock => "mlockall(MCL_CURRENT|MCL_FUTURE)",
            RealtimeStep::Affinity => "sched_setaffinity",
            RealtimeStep::CpuDmaLatency => "write /dev/cpu_dma_latency",
            RealtimeStep::TimerSlack => "prctl(PR_SET_TIMERSLACK)",
        };
        write!(f, "{call}: {}", self.error())
    }
}

impl std::error::Error for RealtimeRefusal {}

/// What the control thread actually got.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RealtimeStatus {
    /// `SCHED_FIFO` priority obtained, or `None` (normal scheduling).
    pub fifo_priority: Option<i32>,
    /// Memory locked.
    pub memory_locked: bool,
    /// Pinned to this CPU.
    pub cpu: Option<usize>,
    /// The CPU idle exit latency held while the loop runs \[us\].
    pub cpu_dma_latency_us: Option<u32>,
    /// Steps refused (empty: fully real-time as configured).
    pub refusals: Vec<RealtimeRefusal>,
}

impl RealtimeStatus {
    /// Every configured step succeeded.
    pub fn is_realtime(&self) -> bool {
        self.refusals.is_empty() && self.fifo_priority.is_some()
    }
}

/// What the setup holds for as long as the loop runs: the open `/dev/cpu_dma_latency` (the
/// kernel drops the request when it is closed).
#[derive(Debug)]
pub(crate) struct RealtimeHold {
    _cpu_dma_latency: Option<File>,
}

/// Makes the calling thread real-time as configured; collects refusals instead of stopping at
/// the first one.
pub(crate) fn setup_current_thread(config: &RealtimeConfig) -> (RealtimeStatus, RealtimeHold) {
    let mut status = RealtimeStatus::default();
    let mut refuse = |step, errno: Errno| {
        status.refusals.push(RealtimeRefusal {
            step,
            errno: errno as i32,
        })
    };
    let mut memory_locked = false;
    if config.lock_memory {
        // Affects the whole process, which is what a real-time process wants.
        match mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            Ok(()) => memory_locked = true,
            Err(errno) => refuse(RealtimeStep::MemoryLock, errno),
        }
    }
    let mut cpu_pinned = None;
    if let Some(cpu) = config.cpu {
        let mut set = CpuSet::new();
        // Pid 0 is the calling thread.
        match set
            .set(cpu)
            .and_then(|()| sched_setaffinity(Pid::from_raw(0), &set))
        {
            Ok(()) => cpu_pinned = Some(cpu),
            Err(errno) => refuse(RealtimeStep::Affinity, errno),
        }
    }
    let mut cpu_dma_latency = None;
    if let Some(latency) = config.cpu_dma_latency_us {
        match hold_cpu_dma_latency(latency) {
            Ok(file) => cpu_dma_latency = Some(file),
            Err(error) => refuse(
                RealtimeStep::CpuDmaLatency,
                Errno::from_raw(error.raw_os_error().unwrap_or(0)),
            ),
        }
    }
    // SCHED_FIFO threads sleep without slack anyway; this covers the non-real-time fallback.
    if let Err(errno) = nix::sys::prctl::set_timerslack(1) {
        refuse(RealtimeStep::TimerSlack, errno);
    }
    let param = libc::sched_param {
        sched_priority: config.priority,
    };
    // SAFETY: `param` is valid for the call; pthread_self is the calling thread. nix has no
    // wrapper for pthread_setschedparam.
    let result =
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    let fifo_priority = if result == 0 {
        Some(config.priority)
    } else {
        // pthread functions return the error number instead of setting errno.
        refuse(RealtimeStep::Scheduler, Errno::from_raw(result));
        None
    };
    prefault_stack(config.prefault_stack);
    // Take the Instant <-> CLOCK_MONOTONIC anchor now, not in the first sleep.
    let _ = rollator_time::monotonic::to_timespec(Instant::now());
    status.memory_locked = memory_locked;
    status.cpu = cpu_pinned;
    status.fifo_priority = fifo_priority;
    status.cpu_dma_latency_us = cpu_dma_latency.as_ref().and(config.cpu_dma_latency_us);
    (
        status,
        RealtimeHold {
            _cpu_dma_latency: cpu_dma_latency,
        },
    )
}

fn hold_cpu_dma_latency(latency_us: u32) -> std::io::Result<File> {
    let mut file = File::options().write(true).open(CPU_DMA_LATENCY)?;
    // The binary form: one native-endian 32-bit value.
    file.write_all(&latency_us.to_ne_bytes())?;
    Ok(file)
}

const PREFAULT_CHUNK: usize = 16 << 10;

/// Touches `bytes` of stack below the caller so those pages are resident (and, after
/// `mlockall`, locked) before the first cycle.
#[inline(never)]
fn prefault_stack(bytes: usize) {
    let mut chunk = [0u8; PREFAULT_CHUNK];
    std::hint::black_box(&mut chunk);
    if bytes > PREFAULT_CHUNK {
        prefault_stack(bytes - PREFAULT_CHUNK);
    }
    // Using the chunk after the recursive call keeps every frame alive at once.
    std::hint::black_box(&chunk);
}

/// Sleeps until the absolute time `deadline` (`CLOCK_MONOTONIC`), resuming after signals.
pub(crate) fn sleep_until(deadline: Instant) {
    let request = TimeSpec::from(rollator_time::monotonic::to_timespec(deadline));
    while let Err(Errno::EINTR) = clock_nanosleep(
        ClockId::CLOCK_MONOTONIC,
        ClockNanosleepFlags::TIMER_ABSTIME,
        &request,
    ) {}
}

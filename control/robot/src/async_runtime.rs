//! The tokio runtime of the program's asynchronous side, made as `[async_runtime]` says: its
//! threads at `SCHED_FIFO` below the control thread on the robot (see
//! [`AsyncRuntime`](crate::AsyncRuntime) for why), at `SCHED_OTHER` when configured so or when
//! the system refuses and `control_thread.allow_non_realtime` permits it.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use rollator_runtime::{set_current_thread_fifo, set_current_thread_other};

use crate::config::{AsyncRuntime, RobotConfig};

/// How the runtime's threads are scheduled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AsyncScheduling {
    /// `SCHED_FIFO` at this priority.
    Fifo(i32),
    /// `SCHED_OTHER`, as configured (`async_runtime.priority = 0`).
    Other,
    /// `SCHED_OTHER` because the system refused `SCHED_FIFO` at this priority and
    /// `control_thread.allow_non_realtime` is set.
    RefusedFifo(i32),
}

/// Why the runtime was not made.
#[derive(Debug, thiserror::Error)]
pub enum AsyncRuntimeError {
    /// `SCHED_FIFO` refused and `control_thread.allow_non_realtime` off.
    #[error(
        "async_runtime.priority = {priority}: SCHED_FIFO refused ({source}); the robot needs it (grant RLIMIT_RTPRIO >= control_thread.priority, as rollator.service's LimitRTPRIO does, or CAP_SYS_NICE; or set control_thread.allow_non_realtime for a simulator)"
    )]
    Refused {
        /// The priority asked for.
        priority: i32,
        /// The system's error.
        #[source]
        source: std::io::Error,
    },
    /// tokio could not make it.
    #[error("cannot make the asynchronous side's runtime: {0}")]
    Build(#[source] std::io::Error),
}

/// A runtime made by [`build_async_runtime`], with what its threads got.
#[derive(Debug)]
pub struct ProgramRuntime {
    /// The runtime.
    pub runtime: tokio::runtime::Runtime,
    /// How its threads are scheduled.
    pub scheduling: AsyncScheduling,
    failures: Arc<AtomicUsize>,
}

impl ProgramRuntime {
    /// Threads of the runtime that could not take its `SCHED_FIFO` priority after the trial
    /// passed (each one is logged); 0 in a healthy start.
    pub fn scheduling_failures(&self) -> usize {
        self.failures.load(Ordering::Relaxed)
    }
}

/// Sets the calling thread as `scheduling` says.
pub fn apply_scheduling(scheduling: AsyncScheduling) -> std::io::Result<()> {
    match scheduling {
        AsyncScheduling::Fifo(priority) => set_current_thread_fifo(priority),
        AsyncScheduling::Other | AsyncScheduling::RefusedFifo(_) => set_current_thread_other(),
    }
}

/// What `config.async_runtime` gives on this system: a trial on a thread of its own (the
/// caller's scheduling stays as it is).
pub fn async_scheduling(config: &RobotConfig) -> Result<AsyncScheduling, AsyncRuntimeError> {
    let AsyncRuntime { priority, .. } = config.async_runtime;
    if priority == 0 {
        return Ok(AsyncScheduling::Other);
    }
    let trial = std::thread::spawn(move || set_current_thread_fifo(priority))
        .join()
        .unwrap_or_else(|_| Err(std::io::Error::other("the trial thread panicked")));
    match trial {
        Ok(()) => Ok(AsyncScheduling::Fifo(priority)),
        Err(source) if config.control_thread.allow_non_realtime => {
            tracing::warn!(
                priority,
                error = %source,
                "async_runtime.priority: SCHED_FIFO refused, the asynchronous side runs at SCHED_OTHER (control_thread.allow_non_realtime)"
            );
            Ok(AsyncScheduling::RefusedFifo(priority))
        }
        Err(source) => Err(AsyncRuntimeError::Refused { priority, source }),
    }
}

/// The program's multi-thread runtime (`thread_name`), its workers and blocking threads
/// scheduled as `config.async_runtime` says; `also_on_thread_start` runs on each thread after
/// that (pinning, niceness: the simulator's host rows).
pub fn build_async_runtime(
    config: &RobotConfig,
    thread_name: &str,
    also_on_thread_start: impl Fn() + Send + Sync + 'static,
) -> Result<ProgramRuntime, AsyncRuntimeError> {
    let scheduling = async_scheduling(config)?;
    let failures = Arc::new(AtomicUsize::new(0));
    let counted = Arc::clone(&failures);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(config.async_runtime.worker_threads)
        .thread_name(thread_name)
        .on_thread_start(move || {
            if let Err(error) = apply_scheduling(scheduling) {
                counted.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(?scheduling, %error, "a thread of the asynchronous side is not scheduled as configured");
            }
            also_on_thread_start();
        })
        .enable_all()
        .build()
        .map_err(AsyncRuntimeError::Build)?;
    Ok(ProgramRuntime {
        runtime,
        scheduling,
        failures,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(priority: i32, allow_non_realtime: bool) -> RobotConfig {
        let mut config = RobotConfig::parse(
            &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/rollator.toml"))
                .unwrap(),
            "rollator.toml",
        )
        .unwrap();
        config.async_runtime.priority = priority;
        config.control_thread.allow_non_realtime = allow_non_realtime;
        config
    }

    /// The policy and priority of the calling thread.
    fn current_policy() -> (i32, i32) {
        let mut policy = 0;
        let mut param = libc::sched_param { sched_priority: 0 };
        // SAFETY: pthread_self is the calling thread; both outputs live through the call.
        let rc =
            unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
        assert_eq!(rc, 0);
        (policy, param.sched_priority)
    }

    fn fifo_permitted() -> bool {
        std::thread::spawn(|| set_current_thread_fifo(1).is_ok())
            .join()
            .unwrap()
    }

    #[test]
    fn the_workers_and_blocking_threads_run_at_the_configured_fifo_priority() {
        let made = build_async_runtime(&config(40, true), "test-async", || {}).unwrap();
        let (worker, blocking) = made.runtime.block_on(async {
            let worker = tokio::spawn(async { current_policy() }).await.unwrap();
            let blocking = tokio::task::spawn_blocking(current_policy).await.unwrap();
            (worker, blocking)
        });
        if fifo_permitted() {
            assert_eq!(made.scheduling, AsyncScheduling::Fifo(40));
            assert_eq!(worker, (libc::SCHED_FIFO, 40));
            assert_eq!(blocking, (libc::SCHED_FIFO, 40));
        } else {
            assert_eq!(made.scheduling, AsyncScheduling::RefusedFifo(40));
            assert_eq!(worker, (libc::SCHED_OTHER, 0));
        }
        assert_eq!(made.scheduling_failures(), 0);
    }

    #[test]
    fn priority_zero_is_sched_other_even_when_made_from_a_fifo_thread() {
        let (scheduling, worker) = std::thread::spawn(|| {
            // Threads inherit their creator's policy: a FIFO creator where permitted.
            let _ = set_current_thread_fifo(30);
            let made = build_async_runtime(&config(0, false), "test-async", || {}).unwrap();
            let worker = made
                .runtime
                .block_on(async { tokio::spawn(async { current_policy() }).await.unwrap() });
            (made.scheduling, worker)
        })
        .join()
        .unwrap();
        assert_eq!(scheduling, AsyncScheduling::Other);
        assert_eq!(worker, (libc::SCHED_OTHER, 0));
    }

    #[test]
    fn a_refused_fifo_is_an_error_naming_the_key_unless_non_realtime_is_allowed() {
        // Root is granted every priority of 1..=99; 100 is refused everywhere (EINVAL), by
        // the same path as a missing privilege.
        let mut refused = config(40, false);
        refused.async_runtime.priority = 100;
        let error = async_scheduling(&refused).unwrap_err();
        let text = error.to_string();
        assert!(
            text.starts_with("async_runtime.priority = 100: SCHED_FIFO refused"),
            "{text}"
        );
        refused.control_thread.allow_non_realtime = true;
        assert_eq!(
            async_scheduling(&refused).unwrap(),
            AsyncScheduling::RefusedFifo(100)
        );
    }
}

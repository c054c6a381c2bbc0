//! The host beside the program: a CPU hog (`host` / `cpu_hog` faults), and the two runtimes a
//! run with one needs.
//!
//! A hog takes no virtual time, so a scenario with one runs in real time on the in-process
//! bus: the program's control loop is its real-time thread (`ControlLoop::Realtime`, sending
//! through `VirtualBus::sender`). On the robot the drives, the JR3 sensors, the laser and the
//! physics are hardware that a hog on the PC cannot starve; here they are tasks, so they get a
//! runtime of their own ([`HostSetup::hardware`]): its threads pinned away from the hog's CPUs
//! (when there is a CPU left) and at SCHED_FIFO [`HARDWARE_PRIORITY`], below the control
//! thread's, so neither the hog nor other processes on the machine starve them. The program's
//! async side runs on a second runtime ([`HostSetup::program`]) on the hog's CPUs, made as
//! `rollator run` makes it (`async_runtime`: SCHED_FIFO 40 by default, or SCHED_OTHER), beside
//! the hog as on the robot.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rollator_robot::RobotConfig;
use rollator_robot::async_runtime::{AsyncRuntimeError, AsyncScheduling, build_async_runtime};
use rollator_runtime::{set_current_thread_fifo, set_current_thread_other};

/// SCHED_FIFO priority of the emulated hardware's and the world's threads: below the control
/// thread's (`control_thread.priority`, 80 by default), above everything else.
pub const HARDWARE_PRIORITY: i32 = 70;

/// Niceness of a SCHED_OTHER hog's threads, and of the program's when its asynchronous side
/// runs at SCHED_OTHER (`async_runtime.priority = 0`): both alike, so the hog and the
/// program's async side share their CPU as two normal-priority programs on the robot do,
/// while whatever else runs on this machine (a build, other tests), which the robot does not
/// have, weighs a tenth of them (nice 0 against -10) and cannot starve the program on its own.
pub const PROGRAM_NICE: i32 = -10;

/// This process's scheduler autogroup at [`PROGRAM_NICE`] while a hog run lasts, restored
/// after it.
///
/// With `kernel.sched_autogroup_enabled` (the default of Debian's kernels and of this
/// machine's) the kernel shares a CPU first between autogroups (one per session: every
/// `setsid`, terminal, CI job or service), by the groups' own niceness, and only then between
/// the threads of a group by theirs. A thread's nice -10 then weighs only against the
/// threads of its own session: a build in another session (another engineer's, a CI job
/// beside) got half of the hog's CPU, nice 0 or not (measured: rustc 456 ms of CPU 1 in the
/// hog's second, the hog 226 ms, the program's tasks 270 ms), the hog spun less than the
/// row's quarter, and the program's tasks waited 5-8 ms for their CPU. The group's niceness
/// (`/proc/self/autogroup`, Linux 2.6.38) is set to the program's for the run, so that the
/// rest of this machine weighs a tenth of the run's session as the module docs intend.
/// It is the session's group: other processes of the session (the test runner, tests
/// beside) weigh as much for that time; their threads still weigh against the program's
/// by their own niceness.
#[derive(Debug)]
pub struct AutogroupNice {
    previous: i32,
}

/// Where the kernel shows and takes this process's autogroup niceness.
const AUTOGROUP: &str = "/proc/self/autogroup";

/// Hog runs holding the autogroup at [`PROGRAM_NICE`], and its niceness before the first.
static AUTOGROUP_HELD: std::sync::Mutex<(usize, i32)> = std::sync::Mutex::new((0, 0));

/// The niceness in `/proc/self/autogroup`'s text (`/autogroup-23 nice 0`).
fn parse_autogroup_nice(text: &str) -> Option<i32> {
    let mut words = text.split_whitespace();
    while let Some(word) = words.next() {
        if word == "nice" {
            return words.next()?.parse().ok();
        }
    }
    None
}

impl AutogroupNice {
    /// Sets this process's autogroup to `nice` until the value is dropped. `Ok(None)`: the
    /// kernel has no autogroups (nothing to set).
    pub fn set(nice: i32) -> std::io::Result<Option<AutogroupNice>> {
        let mut held = AUTOGROUP_HELD.lock().unwrap_or_else(|e| e.into_inner());
        let text = match std::fs::read_to_string(AUTOGROUP) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(e),
        };
        let current = parse_autogroup_nice(&text).ok_or_else(|| {
            std::io::Error::other(format!("{AUTOGROUP}: no niceness in {text:?}"))
        })?;
        if held.0 == 0 {
            std::fs::write(AUTOGROUP, nice.to_string())?;
            held.1 = current;
        }
        held.0 += 1;
        Ok(Some(AutogroupNice { previous: held.1 }))
    }

    /// The autogroup's niceness before the first hog run set it.
    pub fn previous(&self) -> i32 {
        self.previous
    }
}

impl Drop for AutogroupNice {
    fn drop(&mut self) {
        let mut held = AUTOGROUP_HELD.lock().unwrap_or_else(|e| e.into_inner());
        held.0 = held.0.saturating_sub(1);
        if held.0 == 0
            && let Err(error) = std::fs::write(AUTOGROUP, held.1.to_string())
        {
            tracing::warn!(%error, "the autogroup's niceness could not be restored");
        }
    }
}

/// CPUs of this machine (as many as `sched_getaffinity` allows this process).
pub fn cpu_count() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Pins the calling thread to `cpus` (empty: leaves it).
pub fn pin_current_thread(cpus: &[usize]) -> std::io::Result<()> {
    if cpus.is_empty() {
        return Ok(());
    }
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET writes inside it for indices below
    // CPU_SETSIZE (checked); sched_setaffinity reads it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &cpu in cpus {
            if cpu >= libc::CPU_SETSIZE as usize {
                return Err(std::io::Error::from_raw_os_error(libc::EINVAL));
            }
            libc::CPU_SET(cpu, &mut set);
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

/// Sets the calling thread's niceness (Linux: per thread).
pub fn set_current_thread_nice(nice: i32) -> std::io::Result<()> {
    // SAFETY: gettid has no preconditions; setpriority on this thread's id.
    let rc = unsafe {
        let tid = libc::gettid();
        libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, nice)
    };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

/// Why the runtimes of a hog run could not be made.
#[derive(Debug, thiserror::Error)]
pub enum HostError {
    /// The hog's CPU is not one of this machine's.
    #[error("the CPU hog's cpu {cpu} is not a CPU of this machine (it has {count}: 0..{count})")]
    NoSuchCpu {
        /// The CPU asked for.
        cpu: usize,
        /// CPUs here.
        count: usize,
    },
    /// SCHED_FIFO is not permitted: without it the hog (and any other process) starves the
    /// emulated hardware, which on the robot it cannot, and the row would judge the simulator.
    #[error(
        "a CPU hog run needs SCHED_FIFO (priority {priority}) for the emulated devices and the world, and for the program's control thread: {source} (run as root, or grant CAP_SYS_NICE / an RLIMIT_RTPRIO of at least the control thread's priority)"
    )]
    NoRealtime {
        /// The priority tried.
        priority: i32,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// The program's runtime could not be made as its configuration says.
    #[error("the program's runtime: {0}")]
    ProgramRuntime(#[source] AsyncRuntimeError),
    /// A runtime could not be built.
    #[error("cannot make the {which} runtime: {source}")]
    Runtime {
        /// Which one.
        which: &'static str,
        /// The error.
        #[source]
        source: std::io::Error,
    },
}

/// Where the hog and the program go: the hog's CPUs (empty: every CPU).
pub fn hog_cpus(cpu: Option<usize>, control_cpu: Option<usize>) -> Result<Vec<usize>, HostError> {
    let count = cpu_count();
    match cpu.or(control_cpu) {
        Some(cpu) if cpu >= count => Err(HostError::NoSuchCpu { cpu, count }),
        Some(cpu) => Ok(vec![cpu]),
        None => Ok(Vec::new()),
    }
}

/// The two runtimes of a run with a CPU hog (see the module docs).
#[derive(Debug)]
pub struct HostSetup {
    /// The emulated devices, the world and the run's own loop: SCHED_FIFO
    /// [`HARDWARE_PRIORITY`], on the CPUs the hog leaves free (every CPU if it leaves none).
    pub hardware: tokio::runtime::Runtime,
    /// The program's tasks, on the hog's CPUs, scheduled as `async_runtime` says.
    pub program: tokio::runtime::Runtime,
    /// How the program's runtime threads are scheduled.
    pub program_scheduling: AsyncScheduling,
    /// The hog's (and the program's) CPUs; empty: every CPU.
    pub hog_cpus: Vec<usize>,
    /// The CPUs of [`HostSetup::hardware`]; empty: every CPU.
    pub hardware_cpus: Vec<usize>,
    /// This process's autogroup at [`PROGRAM_NICE`] for as long as the setup lives (`None`:
    /// no autogroups, or not permitted: logged).
    pub autogroup: Option<AutogroupNice>,
}

/// A two-worker runtime whose threads run `on_thread_start` first (pinning, scheduling).
fn two_thread_runtime(
    thread_name: &str,
    which: &'static str,
    on_thread_start: impl Fn() + Send + Sync + 'static,
) -> Result<tokio::runtime::Runtime, HostError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name(thread_name)
        .on_thread_start(on_thread_start)
        .enable_all()
        .build()
        .map_err(|source| HostError::Runtime { which, source })
}

impl HostSetup {
    /// Makes both runtimes, the program's as `program` (its configuration) says, after
    /// checking that SCHED_FIFO is permitted (it is refused with [`HostError::NoRealtime`],
    /// never silently run without).
    pub fn new(hog_cpus: Vec<usize>, program: &RobotConfig) -> Result<HostSetup, HostError> {
        // A trial on a thread of its own: the caller's scheduling stays as it is.
        std::thread::spawn(|| set_current_thread_fifo(HARDWARE_PRIORITY))
            .join()
            .unwrap_or_else(|_| Err(std::io::Error::other("the trial thread panicked")))
            .map_err(|source| HostError::NoRealtime {
                priority: HARDWARE_PRIORITY,
                source,
            })?;
        let hardware_cpus: Vec<usize> = if hog_cpus.is_empty() {
            Vec::new()
        } else {
            (0..cpu_count()).filter(|c| !hog_cpus.contains(c)).collect()
        };
        let pinned = hardware_cpus.clone();
        let hardware = two_thread_runtime("sim-hardware", "emulated hardware's", move || {
            // Checked above; a thread that still cannot is logged, and the row's figures
            // (stale feedback) would show it.
            if let Err(error) = pin_current_thread(&pinned)
                .and_then(|()| set_current_thread_fifo(HARDWARE_PRIORITY))
            {
                tracing::warn!(%error, "the emulated hardware's thread is not pinned and real-time");
            }
        })?;
        let on_hog = hog_cpus.clone();
        let at_sched_other = program.async_runtime.priority == 0;
        let made = build_async_runtime(program, "sim-program", move || {
            let niceness = || match at_sched_other {
                true => set_current_thread_nice(PROGRAM_NICE),
                false => Ok(()),
            };
            if let Err(error) = pin_current_thread(&on_hog).and_then(|()| niceness()) {
                tracing::warn!(%error, "the program's thread is not pinned to the hog's CPU");
            }
        })
        .map_err(HostError::ProgramRuntime)?;
        let autogroup = AutogroupNice::set(PROGRAM_NICE).unwrap_or_else(|error| {
            tracing::warn!(%error, "the run's autogroup is not at the program's niceness: other sessions on this machine weigh as much as the whole run");
            None
        });
        Ok(HostSetup {
            hardware,
            program: made.runtime,
            program_scheduling: made.scheduling,
            hog_cpus,
            hardware_cpus,
            autogroup,
        })
    }
}

/// A running CPU hog: busy threads until their time is up or it is dropped.
#[derive(Debug)]
pub(crate) struct Hog {
    stop: Arc<AtomicBool>,
    /// Each thread's CPU time when it ended.
    threads: Vec<JoinHandle<std::io::Result<Duration>>>,
    /// When it started and when it is to end.
    pub(crate) span: (Instant, Instant),
}

impl Hog {
    /// Starts `threads` busy threads on `cpus` (empty: any CPU), SCHED_FIFO at
    /// `fifo_priority` or SCHED_OTHER, spinning for `duration`.
    pub(crate) fn start(
        threads: usize,
        cpus: &[usize],
        fifo_priority: Option<i32>,
        duration: Duration,
    ) -> Hog {
        let stop = Arc::new(AtomicBool::new(false));
        let start = Instant::now();
        let until = start + duration;
        let threads = (0..threads)
            .map(|i| {
                let stop = Arc::clone(&stop);
                let cpus = cpus.to_vec();
                std::thread::Builder::new()
                    .name(format!("cpu-hog-{i}"))
                    .spawn(move || {
                        pin_current_thread(&cpus)?;
                        match fifo_priority {
                            Some(priority) => set_current_thread_fifo(priority)?,
                            None => {
                                set_current_thread_other()?;
                                set_current_thread_nice(PROGRAM_NICE)?;
                            }
                        }
                        // Busy: no sleep, no yield; the clock read every few thousand spins.
                        let mut x = 0u64;
                        while !stop.load(Ordering::Relaxed) && Instant::now() < until {
                            for _ in 0..4096 {
                                x = std::hint::black_box(x.wrapping_mul(6364136223846793005) + 1);
                            }
                        }
                        Ok(thread_cpu_time())
                    })
                    .expect("spawning a CPU hog thread")
            })
            .collect();
        Hog {
            stop,
            threads,
            span: (start, until),
        }
    }

    /// Stops the threads and waits for them: the CPU time they spent together, or the first
    /// thread's error (pinning, priority).
    pub(crate) fn stop(&mut self) -> std::io::Result<Duration> {
        self.stop.store(true, Ordering::Relaxed);
        let mut result = Ok(Duration::ZERO);
        for thread in self.threads.drain(..) {
            let r = thread
                .join()
                .unwrap_or_else(|_| Err(std::io::Error::other("a CPU hog thread panicked")));
            result = match (result, r) {
                (Ok(total), Ok(t)) => Ok(total + t),
                (Err(e), _) | (_, Err(e)) => Err(e),
            };
        }
        result
    }
}

/// CPU time of the calling thread.
fn thread_cpu_time() -> Duration {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into t.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    Duration::new(t.tv_sec as u64, t.tv_nsec as u32)
}

impl Drop for Hog {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::parse_autogroup_nice;

    #[test]
    fn the_autogroups_niceness_is_read_from_the_kernels_line() {
        assert_eq!(parse_autogroup_nice("/autogroup-23 nice 0\n"), Some(0));
        assert_eq!(parse_autogroup_nice("/autogroup-7 nice -10\n"), Some(-10));
        assert_eq!(parse_autogroup_nice("/autogroup-7\n"), None);
        assert_eq!(parse_autogroup_nice("/autogroup-7 nice x\n"), None);
    }
}

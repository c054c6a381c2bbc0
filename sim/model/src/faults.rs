//! `[[fault]]` entries of a scenario: a fault the full-stack simulator injects into a device
//! at a scenario time (seconds after the robot was armed). The model-level simulator ignores
//! them.
//!
//! ```toml
//! [[fault]]
//! time_s = 1.0
//! device = "drive.left"      # which device (see FaultSpec::parse for the list)
//! kind = "emcy"              # what happens to it
//! parameters = { code = 0x2310 }   # optional, per kind
//! ```
//!
//! An entry is read as text and checked by [`FaultEntry::spec`], so that a wrong device, kind
//! or parameter names its key: `fault[2].kind: "foo" is not a fault kind of drive.left (one
//! of "emcy", "silent", "reboot", "heartbeat_lost")`.
//!
//! `device = "program"` is the robot program itself: `sigterm` (what `rollator run` does on
//! SIGTERM: its controlled shutdown) and `sigkill` (the program gone at once, in process: see
//! `rollator_robot::RunningRobot::kill`).

use serde::{Deserialize, Serialize};

use crate::scenario::Problem;

/// One `[[fault]]` entry as written.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FaultEntry {
    /// When, seconds after the robot was armed (the scenario's time zero).
    pub time_s: f64,
    /// Which device: `drive.left`, `drive.right`, `drive_bus`, `sensor_bus`, `jr3.left`,
    /// `jr3.right`, `laser`, `user`, `control_thread`, `program`.
    pub device: String,
    /// What happens to it (per device; see [`FaultSpec`]).
    pub kind: String,
    /// The kind's parameters (each optional, with the default named in [`FaultKind`]).
    #[serde(default)]
    pub parameters: toml::Table,
}

/// Left or right (a drive, a handle sensor).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FaultSide {
    /// The left one.
    Left,
    /// The right one.
    Right,
}

/// One of the two CAN buses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FaultBus {
    /// The drive bus.
    Drives,
    /// The sensor bus.
    Sensors,
}

/// What a fault entry does, checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultKind {
    /// `drive.SIDE`, `emcy`: the drive sends an EMCY with `code` (default 0x2310, continuous
    /// over-current) and enters its fault reaction, then the CiA 402 fault state.
    DriveEmcy {
        /// Which drive.
        side: FaultSide,
        /// The EMCY error code.
        code: u16,
    },
    /// `drive.SIDE`, `silent`: the drive is off the bus (no frame in or out) from then on.
    DriveSilent {
        /// Which drive.
        side: FaultSide,
    },
    /// `drive.SIDE`, `reboot`: a power cycle; the drive's configuration is lost and it sends
    /// its boot-up message.
    DriveReboot {
        /// Which drive.
        side: FaultSide,
    },
    /// `drive.SIDE`, `heartbeat_lost`: the drive stops its heartbeat only (PDOs go on).
    HeartbeatLost {
        /// Which drive.
        side: FaultSide,
    },
    /// `drive_bus` / `sensor_bus`, `babbling`: a node floods the bus back to back with frames
    /// at `id` (default 0x010, above every CANopen function code but NMT in priority) for
    /// `duration_s` (default 1.0).
    Babbling {
        /// Which bus.
        bus: FaultBus,
        /// The flooding frames' 11-bit id.
        id: u16,
        /// How long it floods, s.
        duration_s: f64,
    },
    /// `drive_bus` / `sensor_bus`, `bus_off`: the bus's controller reports bus-off (an error
    /// frame).
    BusOff {
        /// Which bus.
        bus: FaultBus,
    },
    /// `drive_bus` / `sensor_bus`, `error_passive`: the bus's controller reports
    /// error-passive (an error frame).
    ErrorPassive {
        /// Which bus.
        bus: FaultBus,
    },
    /// `jr3.SIDE`, `silent`: the sensor stops answering.
    Jr3Silent {
        /// Which handle.
        side: FaultSide,
    },
    /// `jr3.SIDE`, `saturated`: the user leans on the handle with `force_n` downwards
    /// (default 1000 N), beyond the sensor's range.
    Jr3Saturated {
        /// Which handle.
        side: FaultSide,
        /// The vertical force, N.
        force_n: f64,
    },
    /// `jr3.SIDE`, `counter_gaps`: `count` single sample pairs lost (default 8), one every
    /// `every_ms` (default 10).
    Jr3CounterGaps {
        /// Which handle.
        side: FaultSide,
        /// Pairs lost.
        count: u32,
        /// Milliseconds between losses.
        every_ms: u64,
    },
    /// `jr3.SIDE`, `bootup`: the sensor restarts mid-run (boot-up, offsets lost).
    Jr3Bootup {
        /// Which handle.
        side: FaultSide,
    },
    /// `laser`, `unplugged`: the laser's port goes away; with `replug_after_s` it comes
    /// back then.
    LaserUnplugged {
        /// When it is plugged in again, s after the unplug; `None`: never.
        replug_after_s: Option<f64>,
    },
    /// `laser`, `garbage`: `bytes` bytes of noise on the line (default 64), every
    /// `every_ms` (default 20) for `duration_s` (default 0.5).
    LaserGarbage {
        /// Bytes per burst.
        bytes: usize,
        /// Milliseconds between bursts.
        every_ms: u64,
        /// How long, s.
        duration_s: f64,
    },
    /// `laser`, `stalled`: the laser stops sending scans for `duration_s` (default: for the
    /// rest of the run).
    LaserStalled {
        /// How long, s; `None`: for good.
        duration_s: Option<f64>,
    },
    /// `laser`, `corrupted_checksums`: the next `scans` scans (default 10) carry a wrong
    /// checksum on one data line.
    LaserChecksums {
        /// Scans corrupted.
        scans: usize,
    },
    /// `user`, `feet_lost`: the user steps out of the laser's view (their legs are no longer
    /// rendered; the user is still there).
    FeetLost,
    /// `user`, `hands_off`: the user lets go of both handles.
    HandsOff,
    /// `control_thread`, `stall`: the control loop is held for `duration_ms` (default 50)
    /// before one cycle, as a descheduled or blocked thread.
    ControlStall {
        /// How long, ms.
        duration_ms: u64,
    },
    /// `control_thread`, `overruns`: `cycles` cycles in a row (default 10) each start
    /// `late_us` late (default 1500), so each misses its deadline.
    Overruns {
        /// Cycles.
        cycles: u32,
        /// Lateness of each, us.
        late_us: u64,
    },
    /// `program`, `sigterm`: the program is asked to stop as `rollator run` is by SIGTERM
    /// (`RunningRobot::run_until_signal`): its controlled shutdown (controlled stop, flight
    /// recording, drives disabled and NMT-stopped).
    Sigterm,
    /// `program`, `sigkill`: the program vanishes as a killed process does (every task and
    /// its control loop gone at once, no frame, nothing written); the drives stop by their
    /// own watchdog on the master's lost heartbeat.
    Sigkill,
    /// `host`, `cpu_hog`: `threads` busy threads (default: one per core) spinning for
    /// `duration_s` (default 1.0) beside the program, at normal priority (`policy`
    /// `"other"`, SCHED_OTHER; `"fifo"` with `priority` 1..=99 for a real-time hog), pinned
    /// to `cpu` (default: the program's control-thread CPU, or every CPU when it has none).
    /// A hog takes no virtual time: a scenario with one runs in real time.
    CpuHog {
        /// Busy threads; `None`: one per core.
        threads: Option<u32>,
        /// How long they spin, s.
        duration_s: f64,
        /// The CPU they are pinned to; `None`: the control thread's, or none.
        cpu: Option<usize>,
        /// SCHED_FIFO priority; `None`: SCHED_OTHER.
        fifo_priority: Option<i32>,
    },
}

/// One checked fault entry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultSpec {
    /// When, seconds after the robot was armed.
    pub time_s: f64,
    /// What.
    pub kind: FaultKind,
}

const DRIVE_KINDS: &[&str] = &["emcy", "silent", "reboot", "heartbeat_lost"];
const BUS_KINDS: &[&str] = &["babbling", "bus_off", "error_passive"];
const JR3_KINDS: &[&str] = &["silent", "saturated", "counter_gaps", "bootup"];
const LASER_KINDS: &[&str] = &["unplugged", "garbage", "stalled", "corrupted_checksums"];
const USER_KINDS: &[&str] = &["feet_lost", "hands_off"];
const CONTROL_KINDS: &[&str] = &["stall", "overruns"];
const PROGRAM_KINDS: &[&str] = &["sigterm", "sigkill"];
const HOST_KINDS: &[&str] = &["cpu_hog"];
const DEVICES: &[&str] = &[
    "drive.left",
    "drive.right",
    "drive_bus",
    "sensor_bus",
    "jr3.left",
    "jr3.right",
    "laser",
    "user",
    "control_thread",
    "program",
    "host",
];

fn quoted(names: &[&str]) -> String {
    names
        .iter()
        .map(|n| format!("{n:?}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Reads the parameters of one entry, naming each key it refuses.
struct Parameters<'a> {
    key: String,
    table: &'a toml::Table,
    known: &'static [&'static str],
    problems: Vec<Problem>,
}

impl Parameters<'_> {
    fn problem(&mut self, name: &str, message: String) {
        self.problems.push(Problem {
            key: format!("{}.{name}", self.key),
            message,
        });
    }

    fn number(&mut self, name: &str) -> Option<f64> {
        match self.table.get(name)? {
            toml::Value::Float(f) => Some(*f),
            toml::Value::Integer(i) => Some(*i as f64),
            other => {
                self.problem(name, format!("must be a number, got {other}"));
                None
            }
        }
    }

    fn positive(&mut self, name: &str, default: f64) -> f64 {
        match self.number(name) {
            Some(v) if v.is_finite() && v > 0.0 => v,
            Some(v) => {
                self.problem(name, format!("must be > 0, got {v}"));
                default
            }
            None => default,
        }
    }

    fn integer(&mut self, name: &str, range: std::ops::RangeInclusive<i64>, default: i64) -> i64 {
        match self.table.get(name) {
            None => default,
            Some(toml::Value::Integer(i)) if range.contains(i) => *i,
            Some(other) => {
                self.problem(
                    name,
                    format!(
                        "must be an integer in {}..={}, got {other}",
                        range.start(),
                        range.end()
                    ),
                );
                default
            }
        }
    }

    fn unknown(&mut self) {
        let unknown: Vec<String> = self
            .table
            .keys()
            .filter(|k| !self.known.contains(&k.as_str()))
            .cloned()
            .collect();
        for name in unknown {
            let message = if self.known.is_empty() {
                "this fault kind takes no parameters".to_string()
            } else {
                format!(
                    "not a parameter of this kind (one of {})",
                    quoted(self.known)
                )
            };
            self.problem(&name, message);
        }
    }
}

impl FaultEntry {
    /// The checked entry, or every problem found, each naming its key under `key`
    /// (`fault[2]`).
    pub fn spec(&self, key: &str) -> Result<FaultSpec, Vec<Problem>> {
        let mut problems = Vec::new();
        if !(self.time_s.is_finite() && self.time_s >= 0.0) {
            problems.push(Problem {
                key: format!("{key}.time_s"),
                message: format!("must be a finite number >= 0, got {}", self.time_s),
            });
        }
        let side = |name: &str| match name {
            "left" => FaultSide::Left,
            _ => FaultSide::Right,
        };
        let (kinds, device): (&[&str], &str) = match self.device.as_str() {
            "drive.left" | "drive.right" => (DRIVE_KINDS, "drive"),
            "drive_bus" | "sensor_bus" => (BUS_KINDS, "bus"),
            "jr3.left" | "jr3.right" => (JR3_KINDS, "jr3"),
            "laser" => (LASER_KINDS, "laser"),
            "user" => (USER_KINDS, "user"),
            "control_thread" => (CONTROL_KINDS, "control_thread"),
            "program" => (PROGRAM_KINDS, "program"),
            "host" => (HOST_KINDS, "host"),
            other => {
                problems.push(Problem {
                    key: format!("{key}.device"),
                    message: format!("{other:?} is not a device (one of {})", quoted(DEVICES)),
                });
                return Err(problems);
            }
        };
        if !kinds.contains(&self.kind.as_str()) {
            problems.push(Problem {
                key: format!("{key}.kind"),
                message: format!(
                    "{:?} is not a fault kind of {} (one of {})",
                    self.kind,
                    self.device,
                    quoted(kinds)
                ),
            });
            return Err(problems);
        }
        let s = side(self.device.rsplit('.').next().unwrap_or(""));
        let bus = if self.device == "drive_bus" {
            FaultBus::Drives
        } else {
            FaultBus::Sensors
        };
        let known: &'static [&'static str] = match (device, self.kind.as_str()) {
            ("drive", "emcy") => &["code"],
            ("bus", "babbling") => &["id", "duration_s"],
            ("jr3", "saturated") => &["force_n"],
            ("jr3", "counter_gaps") => &["count", "every_ms"],
            ("laser", "unplugged") => &["replug_after_s"],
            ("laser", "garbage") => &["bytes", "every_ms", "duration_s"],
            ("laser", "stalled") => &["duration_s"],
            ("laser", "corrupted_checksums") => &["scans"],
            ("control_thread", "stall") => &["duration_ms"],
            ("control_thread", "overruns") => &["cycles", "late_us"],
            ("host", "cpu_hog") => &["threads", "duration_s", "cpu", "policy", "priority"],
            _ => &[],
        };
        let mut p = Parameters {
            key: format!("{key}.parameters"),
            table: &self.parameters,
            known,
            problems: Vec::new(),
        };
        p.unknown();
        let kind = match (device, self.kind.as_str()) {
            ("drive", "emcy") => FaultKind::DriveEmcy {
                side: s,
                code: p.integer("code", 1..=0xFFFF, 0x2310) as u16,
            },
            ("drive", "silent") => FaultKind::DriveSilent { side: s },
            ("drive", "reboot") => FaultKind::DriveReboot { side: s },
            ("drive", "heartbeat_lost") => FaultKind::HeartbeatLost { side: s },
            ("bus", "babbling") => FaultKind::Babbling {
                bus,
                id: p.integer("id", 0..=0x7FF, 0x010) as u16,
                duration_s: p.positive("duration_s", 1.0),
            },
            ("bus", "bus_off") => FaultKind::BusOff { bus },
            ("bus", "error_passive") => FaultKind::ErrorPassive { bus },
            ("jr3", "silent") => FaultKind::Jr3Silent { side: s },
            ("jr3", "saturated") => FaultKind::Jr3Saturated {
                side: s,
                force_n: p.positive("force_n", 1000.0),
            },
            ("jr3", "counter_gaps") => FaultKind::Jr3CounterGaps {
                side: s,
                count: p.integer("count", 1..=10_000, 8) as u32,
                every_ms: p.integer("every_ms", 1..=10_000, 10) as u64,
            },
            ("jr3", "bootup") => FaultKind::Jr3Bootup { side: s },
            ("laser", "unplugged") => FaultKind::LaserUnplugged {
                replug_after_s: self
                    .parameters
                    .contains_key("replug_after_s")
                    .then(|| p.positive("replug_after_s", 1.0)),
            },
            ("laser", "garbage") => FaultKind::LaserGarbage {
                bytes: p.integer("bytes", 1..=65_536, 64) as usize,
                every_ms: p.integer("every_ms", 1..=10_000, 20) as u64,
                duration_s: p.positive("duration_s", 0.5),
            },
            ("laser", "stalled") => FaultKind::LaserStalled {
                duration_s: self
                    .parameters
                    .contains_key("duration_s")
                    .then(|| p.positive("duration_s", 1.0)),
            },
            ("laser", "corrupted_checksums") => FaultKind::LaserChecksums {
                scans: p.integer("scans", 1..=10_000, 10) as usize,
            },
            ("user", "feet_lost") => FaultKind::FeetLost,
            ("user", "hands_off") => FaultKind::HandsOff,
            ("control_thread", "stall") => FaultKind::ControlStall {
                duration_ms: p.integer("duration_ms", 1..=60_000, 50) as u64,
            },
            ("control_thread", "overruns") => FaultKind::Overruns {
                cycles: p.integer("cycles", 1..=100_000, 10) as u32,
                late_us: p.integer("late_us", 1..=10_000_000, 1500) as u64,
            },
            ("program", "sigterm") => FaultKind::Sigterm,
            ("program", "sigkill") => FaultKind::Sigkill,
            ("host", "cpu_hog") => {
                let threads = self
                    .parameters
                    .contains_key("threads")
                    .then(|| p.integer("threads", 1..=1024, 1) as u32);
                let cpu = self
                    .parameters
                    .contains_key("cpu")
                    .then(|| p.integer("cpu", 0..=1023, 0) as usize);
                let fifo = match self.parameters.get("policy") {
                    None => false,
                    Some(toml::Value::String(s)) if s == "other" => false,
                    Some(toml::Value::String(s)) if s == "fifo" => true,
                    Some(other) => {
                        p.problem(
                            "policy",
                            format!("must be \"other\" (SCHED_OTHER) or \"fifo\", got {other}"),
                        );
                        false
                    }
                };
                let fifo_priority = match (fifo, self.parameters.contains_key("priority")) {
                    (true, _) => Some(p.integer("priority", 1..=99, 50) as i32),
                    (false, true) => {
                        p.problem(
                            "priority",
                            "only for policy = \"fifo\" (SCHED_OTHER has no priority)".into(),
                        );
                        None
                    }
                    (false, false) => None,
                };
                FaultKind::CpuHog {
                    threads,
                    duration_s: p.positive("duration_s", 1.0),
                    cpu,
                    fifo_priority,
                }
            }
            _ => unreachable!("the kinds were checked against the device's list above"),
        };
        problems.extend(p.problems);
        if problems.is_empty() {
            Ok(FaultSpec {
                time_s: self.time_s,
                kind,
            })
        } else {
            Err(problems)
        }
    }
}

impl FaultKind {
    /// A short name for tables: `drive.left emcy 0x2310`.
    pub fn label(&self) -> String {
        let side = |s: &FaultSide| match s {
            FaultSide::Left => "left",
            FaultSide::Right => "right",
        };
        let bus = |b: &FaultBus| match b {
            FaultBus::Drives => "drive bus",
            FaultBus::Sensors => "sensor bus",
        };
        match self {
            FaultKind::DriveEmcy { side: s, code } => {
                format!("{} drive EMCY 0x{code:04X}", side(s))
            }
            FaultKind::DriveSilent { side: s } => format!("{} drive silent", side(s)),
            FaultKind::DriveReboot { side: s } => format!("{} drive reboot", side(s)),
            FaultKind::HeartbeatLost { side: s } => format!("{} drive heartbeat lost", side(s)),
            FaultKind::Babbling { bus: b, id, .. } => {
                format!("babbling node at 0x{id:03X} on the {}", bus(b))
            }
            FaultKind::BusOff { bus: b } => format!("{} bus-off", bus(b)),
            FaultKind::ErrorPassive { bus: b } => format!("{} error-passive", bus(b)),
            FaultKind::Jr3Silent { side: s } => format!("{} JR3 silent", side(s)),
            FaultKind::Jr3Saturated { side: s, .. } => format!("{} JR3 saturated", side(s)),
            FaultKind::Jr3CounterGaps { side: s, count, .. } => {
                format!("{} JR3 counter gaps ({count})", side(s))
            }
            FaultKind::Jr3Bootup { side: s } => format!("{} JR3 BOOTUP mid-run", side(s)),
            FaultKind::LaserUnplugged {
                replug_after_s: Some(_),
            } => "laser unplugged and replugged".to_string(),
            FaultKind::LaserUnplugged {
                replug_after_s: None,
            } => "laser unplugged".to_string(),
            FaultKind::LaserGarbage { .. } => "laser garbage on the line".to_string(),
            FaultKind::LaserStalled { .. } => "laser stalled".to_string(),
            FaultKind::LaserChecksums { .. } => "laser corrupted checksums".to_string(),
            FaultKind::FeetLost => "feet lost (user out of view)".to_string(),
            FaultKind::HandsOff => "hands off".to_string(),
            FaultKind::ControlStall { duration_ms } => {
                format!("control thread stalled {duration_ms} ms")
            }
            FaultKind::Overruns { cycles, .. } => {
                format!("control thread overruns ({cycles} in a row)")
            }
            FaultKind::Sigterm => "program stopped (SIGTERM)".to_string(),
            FaultKind::Sigkill => "program killed (SIGKILL)".to_string(),
            FaultKind::CpuHog {
                threads,
                duration_s,
                fifo_priority,
                ..
            } => {
                let threads = threads.map_or("one per core".to_string(), |n| n.to_string());
                let policy =
                    fifo_priority.map_or("SCHED_OTHER".to_string(), |p| format!("SCHED_FIFO {p}"));
                format!("CPU hog (busy {policy} threads: {threads}; {duration_s} s)")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(device: &str, kind: &str, parameters: &str) -> FaultEntry {
        FaultEntry {
            time_s: 1.0,
            device: device.into(),
            kind: kind.into(),
            parameters: parameters.parse().unwrap(),
        }
    }

    #[test]
    fn entries_become_faults_with_their_defaults() {
        let spec = entry("drive.right", "emcy", "").spec("fault[0]").unwrap();
        assert_eq!(
            spec.kind,
            FaultKind::DriveEmcy {
                side: FaultSide::Right,
                code: 0x2310
            }
        );
        let spec = entry("drive_bus", "babbling", "id = 5\nduration_s = 0.5")
            .spec("fault[0]")
            .unwrap();
        assert_eq!(
            spec.kind,
            FaultKind::Babbling {
                bus: FaultBus::Drives,
                id: 5,
                duration_s: 0.5
            }
        );
        let spec = entry("program", "sigkill", "").spec("fault[0]").unwrap();
        assert_eq!(spec.kind, FaultKind::Sigkill);
        let problems = entry("program", "sigkill", "signal = 9")
            .spec("fault[0]")
            .unwrap_err();
        assert_eq!(problems[0].key, "fault[0].parameters.signal");
        let spec = entry("host", "cpu_hog", "threads = 2\ncpu = 1")
            .spec("f")
            .unwrap();
        assert_eq!(
            spec.kind,
            FaultKind::CpuHog {
                threads: Some(2),
                duration_s: 1.0,
                cpu: Some(1),
                fifo_priority: None
            }
        );
        let spec = entry("laser", "unplugged", "replug_after_s = 2")
            .spec("f")
            .unwrap();
        assert_eq!(
            spec.kind,
            FaultKind::LaserUnplugged {
                replug_after_s: Some(2.0)
            }
        );
    }

    #[test]
    fn a_wrong_device_kind_or_parameter_names_its_key() {
        let problems = entry("drive.left", "foo", "").spec("fault[2]").unwrap_err();
        assert_eq!(problems[0].key, "fault[2].kind");
        assert!(
            problems[0]
                .message
                .starts_with("\"foo\" is not a fault kind of drive.left (one of \"emcy\""),
            "{}",
            problems[0].message
        );
        let problems = entry("wheel", "silent", "").spec("fault[0]").unwrap_err();
        assert_eq!(problems[0].key, "fault[0].device");
        let problems = entry("jr3.left", "counter_gaps", "count = -1\nspeed = 3")
            .spec("fault[1]")
            .unwrap_err();
        let keys: Vec<&str> = problems.iter().map(|p| p.key.as_str()).collect();
        assert_eq!(
            keys,
            ["fault[1].parameters.speed", "fault[1].parameters.count"]
        );
        let problems = entry("host", "cpu_hog", "threads = 0\npolicy = \"idle\"")
            .spec("fault[4]")
            .unwrap_err();
        let keys: Vec<&str> = problems.iter().map(|p| p.key.as_str()).collect();
        assert_eq!(
            keys,
            ["fault[4].parameters.threads", "fault[4].parameters.policy"]
        );
        let problems = entry("host", "cpu_hog", "priority = 50")
            .spec("fault[4]")
            .unwrap_err();
        assert_eq!(problems[0].key, "fault[4].parameters.priority");
        let mut late = entry("user", "hands_off", "");
        late.time_s = -1.0;
        assert_eq!(late.spec("fault[3]").unwrap_err()[0].key, "fault[3].time_s");
    }
}

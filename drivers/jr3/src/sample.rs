//! From FORCES and MOMENTS frames to SI wrenches: scaling, saturation, pairing by counter.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::codec::{NodeId, RawTriple};

/// Counts that correspond to one full scale.
pub const COUNTS_PER_FULL_SCALE: f64 = 16384.0;

/// The JR3 DSP's default near-saturation threshold in counts (comedi `jr3_pci.h`).
pub const DEFAULT_NEAR_SATURATION: u16 = 26214;

/// The sensor's sample period (one 6-axis sample, one counter increment).
pub const SENSOR_SAMPLE_PERIOD: Duration = Duration::from_nanos(128_500);

/// A sensor's full scales: forces in N, moments in dN m (as the firmware reports them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FullScales {
    /// Fx, Fy, Fz full scales in N.
    pub forces_n: [u16; 3],
    /// Mx, My, Mz full scales in dN m.
    pub moments_dnm: [u16; 3],
}

const AXES: [&str; 6] = ["Fx", "Fy", "Fz", "Mx", "My", "Mz"];

impl FullScales {
    /// Checks that no full scale is 0 (a sensor that reports 0 has lost its calibration).
    pub fn validate(&self) -> Result<(), String> {
        let all = self.forces_n.iter().chain(self.moments_dnm.iter());
        for (axis, fs) in AXES.iter().zip(all) {
            if *fs == 0 {
                return Err(format!("full scale of {axis} is 0"));
            }
        }
        Ok(())
    }

    /// Newtons per count for Fx, Fy, Fz.
    pub fn force_per_count(&self) -> [f64; 3] {
        self.forces_n.map(|fs| fs as f64 / COUNTS_PER_FULL_SCALE)
    }

    /// Newton metres per count for Mx, My, Mz.
    pub fn moment_per_count(&self) -> [f64; 3] {
        self.moments_dnm
            .map(|fs| fs as f64 / (COUNTS_PER_FULL_SCALE * 10.0))
    }
}

/// A force and a moment: fx, fy, fz in N, mx, my, mz in N m.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Wrench {
    /// Force along x, N.
    pub fx: f64,
    /// Force along y, N.
    pub fy: f64,
    /// Force along z, N.
    pub fz: f64,
    /// Moment about x, N m.
    pub mx: f64,
    /// Moment about y, N m.
    pub my: f64,
    /// Moment about z, N m.
    pub mz: f64,
}

impl Wrench {
    /// From force and moment vectors.
    pub const fn new(force: [f64; 3], moment: [f64; 3]) -> Self {
        Wrench {
            fx: force[0],
            fy: force[1],
            fz: force[2],
            mx: moment[0],
            my: moment[1],
            mz: moment[2],
        }
    }

    /// The force vector, N.
    pub const fn force(&self) -> [f64; 3] {
        [self.fx, self.fy, self.fz]
    }

    /// The moment vector, N m.
    pub const fn moment(&self) -> [f64; 3] {
        [self.mx, self.my, self.mz]
    }

    /// The six components in the order fx, fy, fz, mx, my, mz.
    pub const fn to_array(&self) -> [f64; 6] {
        [self.fx, self.fy, self.fz, self.mx, self.my, self.mz]
    }
}

/// Per-axis saturation flags; bit i is axis i in the order Fx, Fy, Fz, Mx, My, Mz (as the JR3
/// DSP's warning and error words).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Saturation {
    /// Axes at or above the near-saturation threshold.
    pub near: u8,
    /// Axes at the end of the 16-bit range (the value is clipped: do not use it).
    pub saturated: u8,
}

impl Saturation {
    /// Whether any axis is saturated.
    pub fn any_saturated(&self) -> bool {
        self.saturated != 0
    }

    /// Names of the saturated axes, for messages.
    pub fn saturated_axes(&self) -> Vec<&'static str> {
        (0..6)
            .filter(|i| self.saturated & (1 << i) != 0)
            .map(|i| AXES[i])
            .collect()
    }
}

/// One decoded 6-axis sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WrenchSample {
    /// Which sensor.
    pub node: NodeId,
    /// The wrench in the sensor frame, SI.
    pub wrench: Wrench,
    /// Raw counts Fx, Fy, Fz, Mx, My, Mz.
    pub raw: [i16; 6],
    /// The frame counter shared by the FORCES and MOMENTS frames.
    pub counter: u16,
    /// When the FORCES frame arrived (the sensor sends no timestamp).
    pub received_at: Instant,
    /// Saturation flags.
    pub saturation: Saturation,
}

/// Scales raw counts and flags saturation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scaler {
    force_per_count: [f64; 3],
    moment_per_count: [f64; 3],
    near_saturation: u16,
}

impl Scaler {
    /// A scaler for these full scales and this near-saturation threshold in counts.
    pub fn new(full_scales: &FullScales, near_saturation: u16) -> Self {
        Scaler {
            force_per_count: full_scales.force_per_count(),
            moment_per_count: full_scales.moment_per_count(),
            near_saturation,
        }
    }

    /// The wrench and flags of six raw values.
    pub fn scale(&self, raw: &[i16; 6]) -> (Wrench, Saturation) {
        let mut out = [0.0; 6];
        let mut saturation = Saturation::default();
        for i in 0..6 {
            let per_count = if i < 3 {
                self.force_per_count[i]
            } else {
                self.moment_per_count[i - 3]
            };
            out[i] = raw[i] as f64 * per_count;
            let magnitude = raw[i].unsigned_abs();
            if magnitude >= self.near_saturation {
                saturation.near |= 1 << i;
            }
            // The firmware clamps to the i16 range, so either end means "at least this much".
            if raw[i] == i16::MAX || raw[i] == i16::MIN {
                saturation.saturated |= 1 << i;
            }
        }
        (
            Wrench::new([out[0], out[1], out[2]], [out[3], out[4], out[5]]),
            saturation,
        )
    }
}

/// Counters of what the pairer rejected or found missing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PairingStats {
    /// Complete pairs delivered.
    pub pairs: u64,
    /// MOMENTS frames whose counter differed from the waiting FORCES frame (both dropped).
    pub counter_mismatches: u64,
    /// FORCES frames replaced by a newer FORCES before their MOMENTS came.
    pub orphan_forces: u64,
    /// MOMENTS frames with no FORCES frame waiting.
    pub orphan_moments: u64,
    /// Pairs lost, counted when the next pair is delivered.
    ///
    /// In sync mode, once SYNCs are reported ([`Pairer::sync`]), a lost pair is a SYNC left
    /// unanswered: the SYNCs seen before the one the delivered pair answers and after the one
    /// the previous pair answered, and never more than the counter-based estimate below (both
    /// must agree that a sample period went by with no pair). A SYNC that comes late makes the
    /// counter jump but leaves no SYNC unanswered, so the host's own lateness is not counted; a
    /// pair still in flight when later SYNCs are seen is not counted either.
    ///
    /// In async mode, and in sync mode while no SYNC is seen: estimated from the counter's step
    /// between consecutive pairs, `round(step / expected_step) - 1`.
    pub missed_pairs: u64,
}

/// SYNCs kept waiting for their pair; older ones are dropped unanswered (and counted).
const MAX_PENDING_SYNCS: usize = 64;

/// Pairs FORCES and MOMENTS frames of one sensor by counter and counts the pairs lost: from the
/// SYNCs left unanswered in sync mode, from the counter's steps otherwise (see
/// [`PairingStats::missed_pairs`]).
#[derive(Debug, Clone)]
pub struct Pairer {
    node: NodeId,
    pending_forces: Option<(RawTriple, Instant)>,
    last_counter: Option<u16>,
    expected_step: f64,
    pair_period: Duration,
    /// When the SYNCs not yet answered were seen, oldest first.
    pending_syncs: VecDeque<Instant>,
    /// SYNCs dropped from `pending_syncs` unanswered (it was full).
    overflowed_syncs: u64,
    /// When the SYNC that the last delivered pair answered was seen.
    last_answered_sync: Option<Instant>,
    /// Whether a SYNC was seen since the reset.
    syncs_seen: bool,
    /// Pairs delivered in a row with no SYNC pending.
    pairs_without_sync: u32,
    stats: PairingStats,
}

impl Pairer {
    /// A pairer for `node`, expecting one pair every `pair_period` (the async period or the
    /// SYNC period): the counter should then step by `pair_period / 128.5 us`.
    pub fn new(node: NodeId, pair_period: Duration) -> Self {
        Pairer {
            node,
            pending_forces: None,
            last_counter: None,
            expected_step: (pair_period.as_secs_f64() / SENSOR_SAMPLE_PERIOD.as_secs_f64())
                .max(1.0),
            pair_period,
            pending_syncs: VecDeque::new(),
            overflowed_syncs: 0,
            last_answered_sync: None,
            syncs_seen: false,
            pairs_without_sync: 0,
            stats: PairingStats::default(),
        }
    }

    /// Forgets partial pairs, the last counter and the SYNCs seen (after STOP, start or a
    /// reboot).
    pub fn reset(&mut self) {
        self.pending_forces = None;
        self.last_counter = None;
        self.pending_syncs.clear();
        self.overflowed_syncs = 0;
        self.last_answered_sync = None;
        self.syncs_seen = false;
        self.pairs_without_sync = 0;
    }

    /// Takes a SYNC that the sensor answers with one pair (sync mode: a SYNC seen on the bus,
    /// or sent by this driver), at `at`. From then on pairs lost are counted from the SYNCs
    /// left unanswered.
    pub fn sync(&mut self, at: Instant) {
        if self.pending_syncs.len() >= MAX_PENDING_SYNCS {
            self.pending_syncs.pop_front();
            self.overflowed_syncs += 1;
        }
        self.pending_syncs.push_back(at);
        self.syncs_seen = true;
    }

    /// Pairs lost before a pair with `counter`, from the counter's step alone.
    fn lost_by_counter(&self, counter: u16) -> u64 {
        let Some(last) = self.last_counter else {
            return 0;
        };
        // Wrapping difference: the u16 counter wraps every ~8.4 s.
        let step = counter.wrapping_sub(last) as f64;
        let steps = (step / self.expected_step).round();
        if steps > 1.0 { steps as u64 - 1 } else { 0 }
    }

    /// Which pending SYNC a pair with `counter` answers (an index into `pending_syncs`, which
    /// is not empty). The pair answers the SYNC seen about `step * 128.5 us` after the one the
    /// last pair answered: the earliest pending SYNC seen from half a pair period before that
    /// on. SYNCs after it are in flight (their pairs are still to come) and stay pending.
    /// Without a reference (the first pair, or the last pair answered no SYNC seen) the
    /// oldest: an answer attributed to too old a SYNC would leave a SYNC pending that is not
    /// in flight, so every guess leans the other way.
    fn answered_sync(&self, counter: u16) -> usize {
        let (Some(previous), Some(last)) = (self.last_answered_sync, self.last_counter) else {
            return 0;
        };
        let step = u32::from(counter.wrapping_sub(last));
        let expected = previous + SENSOR_SAMPLE_PERIOD * step;
        let earliest = expected
            .checked_sub(self.pair_period / 2)
            .unwrap_or(expected);
        self.pending_syncs
            .iter()
            .position(|&seen| seen >= earliest)
            .unwrap_or_else(|| {
                // Every pending SYNC was seen earlier than expected: the earliest of those seen
                // at the newest stamp (frames read in one go share a stamp).
                let newest = self.pending_syncs[self.pending_syncs.len() - 1];
                self.pending_syncs
                    .iter()
                    .position(|&seen| seen == newest)
                    .unwrap_or(0)
            })
    }

    /// Pairs lost before a delivered pair with `counter` (see [`PairingStats::missed_pairs`]);
    /// consumes the SYNC it answers and those left unanswered before it.
    fn lost_before(&mut self, counter: u16) -> u64 {
        let by_counter = self.lost_by_counter(counter);
        if self.pending_syncs.is_empty() {
            self.last_answered_sync = None;
            self.pairs_without_sync = self.pairs_without_sync.saturating_add(1);
            // A pair with no SYNC pending answered one already taken for an earlier pair (or
            // sent before the reset): nothing lost. Pairs keep coming with none: the host does
            // not see the SYNCs (or the sensor streams async): the counter alone tells.
            return if self.syncs_seen && self.pairs_without_sync < 2 {
                0
            } else {
                by_counter
            };
        }
        self.pairs_without_sync = 0;
        let answered = self.answered_sync(counter);
        let unanswered = answered as u64 + std::mem::take(&mut self.overflowed_syncs);
        self.last_answered_sync = self.pending_syncs.drain(..=answered).next_back();
        unanswered.min(by_counter)
    }

    /// What was rejected so far.
    pub fn stats(&self) -> PairingStats {
        self.stats
    }

    /// Takes a FORCES frame.
    pub fn forces(&mut self, forces: RawTriple, received_at: Instant) {
        if self.pending_forces.replace((forces, received_at)).is_some() {
            self.stats.orphan_forces += 1;
        }
    }

    /// Takes a MOMENTS frame; returns the raw pair (forces first), its counter and the FORCES
    /// arrival time when the counters match.
    pub fn moments(&mut self, moments: RawTriple) -> Option<([i16; 6], u16, Instant)> {
        let Some((forces, at)) = self.pending_forces.take() else {
            self.stats.orphan_moments += 1;
            return None;
        };
        if forces.counter != moments.counter {
            self.stats.counter_mismatches += 1;
            return None;
        }
        let counter = forces.counter;
        self.stats.missed_pairs += self.lost_before(counter);
        self.last_counter = Some(counter);
        self.stats.pairs += 1;
        let f = forces.values;
        let m = moments.values;
        Some(([f[0], f[1], f[2], m[0], m[1], m[2]], counter, at))
    }

    /// Pairs and scales in one go.
    pub fn moments_scaled(&mut self, moments: RawTriple, scaler: &Scaler) -> Option<WrenchSample> {
        let (raw, counter, received_at) = self.moments(moments)?;
        let (wrench, saturation) = scaler.scale(&raw);
        Some(WrenchSample {
            node: self.node,
            wrench,
            raw,
            counter,
            received_at,
            saturation,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn triple(values: [i16; 3], counter: u16) -> RawTriple {
        RawTriple { values, counter }
    }

    #[test]
    fn full_scale_counts_give_full_scale_si() {
        let fs = FullScales {
            forces_n: [100, 200, 400],
            moments_dnm: [50, 50, 100],
        };
        let scaler = Scaler::new(&fs, DEFAULT_NEAR_SATURATION);
        let (w, sat) = scaler.scale(&[16384, -8192, 4096, 16384, 0, -16384]);
        assert_eq!(w.force(), [100.0, -100.0, 100.0]);
        assert_eq!(w.moment(), [5.0, 0.0, -10.0]);
        assert_eq!(sat, Saturation::default());
        let (_, sat) = scaler.scale(&[26214, -26214, 0, i16::MAX, i16::MIN, 0]);
        assert_eq!(sat.near, 0b01_1011);
        assert_eq!(sat.saturated, 0b01_1000);
        assert_eq!(sat.saturated_axes(), vec!["Mx", "My"]);
    }

    #[test]
    fn pairs_match_by_counter_and_gaps_wrap() {
        let node = NodeId::new(1).unwrap();
        let t = rollator_time::ManualClock::new().peek();
        // 1.285 ms per pair = 10 counter steps.
        let mut p = Pairer::new(node, Duration::from_micros(1285));
        p.forces(triple([1, 2, 3], 65530), t);
        assert_eq!(
            p.moments(triple([4, 5, 6], 65530)),
            Some(([1, 2, 3, 4, 5, 6], 65530, t))
        );
        // Wraps to 4 (step 10), then skips two pairs (step 30).
        p.forces(triple([0; 3], 4), t);
        assert!(p.moments(triple([0; 3], 4)).is_some());
        p.forces(triple([0; 3], 34), t);
        assert!(p.moments(triple([0; 3], 34)).is_some());
        assert_eq!(p.stats().missed_pairs, 2);
        p.forces(triple([0; 3], 44), t);
        assert_eq!(p.moments(triple([0; 3], 45)), None);
        assert_eq!(p.moments(triple([0; 3], 45)), None);
        p.forces(triple([0; 3], 46), t);
        p.forces(triple([0; 3], 47), t);
        let s = p.stats();
        assert_eq!(
            (
                s.pairs,
                s.counter_mismatches,
                s.orphan_moments,
                s.orphan_forces
            ),
            (3, 1, 1, 1)
        );
    }

    #[test]
    fn syncs_unanswered_beyond_those_kept_are_still_counted() {
        let node = NodeId::new(1).unwrap();
        let t0 = rollator_time::ManualClock::new().peek();
        let period = Duration::from_millis(1);
        let mut p = Pairer::new(node, period);
        let counter = |k: u32| ((period * k).as_nanos() / SENSOR_SAMPLE_PERIOD.as_nanos()) as u16;
        let answer = |p: &mut Pairer, k: u32| {
            p.forces(triple([0; 3], counter(k)), t0 + period * k);
            assert!(p.moments(triple([0; 3], counter(k))).is_some());
        };
        p.sync(t0 + period);
        answer(&mut p, 1);
        // The sensor answers none of the next 200 SYNCs (more than the 64 kept), then again.
        for k in 2..=202 {
            p.sync(t0 + period * k);
        }
        answer(&mut p, 202);
        assert_eq!(p.stats().missed_pairs, 200);
        p.sync(t0 + period * 203);
        answer(&mut p, 203);
        assert_eq!(p.stats().missed_pairs, 200);
    }
}

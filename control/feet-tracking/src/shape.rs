//! Legs that are not 55 mm circles: the depth of a leg's centre behind its visible side, from
//! the shape each tracked leg has shown so far.
//!
//! A shin in trousers is 35-90 mm in radius and often deeper than wide, or wider than deep. A
//! circle fit to its visible side finds the side's mean curvature and puts the centre one such
//! radius behind it: 15-35 mm off for an ellipse of axis ratio 1.3-1.5 seen along its major
//! axis, and a biased midpoint moves the whole safety band. Instead, the visible side is
//! described in the frame of the line of sight from the laser: `u` across it, `v` along it
//! (range). Any ellipse is an upright one sheared along the line of sight, so its visible side
//! is exactly `v(u) = D + k (u - u_c) - d sqrt(1 - ((u - u_c) / w)^2)`: centre `(u_c, D)`,
//! silhouette half-width `w`, depth `d` (half the chord along the line of sight through the
//! centre), shear `k` (zero for an ellipse with an axis along the line of sight).
//!
//! One scan says little about `d`: the profile differs from a circle's by a few millimetres
//! against 10 mm of noise per reading, and it trades `w` against `d` along a long flat valley.
//! But the leg keeps its shape, and each scan's noise is new: each track pools the profile's
//! least-squares cost over the scans where the leg was seen whole (`LearntShape`, a running
//! least squares on a grid of half-widths, each scan's own `D` and `k` fitted out), and the
//! silhouette's tangent rays (exact directions, whatever the range noise) bound `w` to within
//! a ray spacing. Every scan then places the leg's centre by the learnt `w` and `d`, with its
//! own `D` and `k` (a line fit, well determined on a short noisy arc).

use crate::detect::Point;

/// Above this range noise (one standard deviation) a scan's profile says too little about a
/// leg's depth (a 35-90 mm leg's profile differs from a circle's by a few millimetres): the
/// tracker then places legs by the circle fit alone. The URG-04LX (10 mm) is well below; the
/// UTM-30LX taken at its 30 mm specification is above.
pub(crate) const MAX_RANGE_NOISE_M: f64 = 0.02;

/// The line of sight through a leg: the laser's position and the unit vector towards the leg.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Sight {
    pub origin: [f64; 2],
    pub along: [f64; 2],
}

impl Sight {
    /// From the laser at `origin` towards `target`.
    pub fn towards(origin: [f64; 2], target: [f64; 2]) -> Self {
        let (dx, dy) = (target[0] - origin[0], target[1] - origin[1]);
        let length = dx.hypot(dy).max(f64::EPSILON);
        Self {
            origin,
            along: [dx / length, dy / length],
        }
    }

    /// `(u, v)`: across and along the line of sight.
    fn coordinates(&self, point: &Point) -> (f64, f64) {
        let (dx, dy) = (point.x - self.origin[0], point.y - self.origin[1]);
        let [ax, ay] = self.along;
        (-ay * dx + ax * dy, ax * dx + ay * dy)
    }

    /// `tan` of the angle between a ray from the laser (unit direction) and the line of sight.
    fn tangent(&self, ray_x: f64, ray_y: f64) -> f64 {
        let [ax, ay] = self.along;
        (-ay * ray_x + ax * ray_y) / (ax * ray_x + ay * ray_y)
    }

    /// The robot-frame point at `(u, v)`.
    pub fn point(&self, across: f64, along: f64) -> [f64; 2] {
        let [ax, ay] = self.along;
        [
            self.origin[0] + along * ax - across * ay,
            self.origin[1] + along * ay + across * ax,
        ]
    }
}

/// What one scan shows of a leg seen whole, in the frame of the line of sight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct View {
    /// The centre across the line of sight, midway between the outermost hits, metres.
    pub across_m: f64,
    /// Half the points' extent across the line of sight, widened by half a ray spacing at
    /// each side (the outermost hits lie up to a spacing inside the edges), metres.
    pub extent_m: f64,
    /// `2 / (1/tan a+ - 1/tan a-)` of the outermost rays that hit (`.0`) and of the first
    /// ones that miss on either side (`.1`): the tangent rays lie between.
    angular_width: (f64, f64),
}

impl View {
    /// The silhouette of `points` (one segment, in scan order) seen along `sight`; `None` for
    /// fewer than four points or a segment that does not straddle the line of sight.
    pub fn of(points: &[Point], sight: &Sight) -> Option<Self> {
        let (first, last) = (points.first()?, points.last()?);
        if points.len() < 4 || last.index <= first.index {
            return None;
        }
        let (mut lowest, mut highest) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut lowest_tan, mut highest_tan) = (f64::INFINITY, f64::NEG_INFINITY);
        for p in points {
            let (u, _) = sight.coordinates(p);
            lowest = lowest.min(u);
            highest = highest.max(u);
            // The ray's direction against the line of sight: exact, whatever the range noise.
            let tan = sight.tangent(p.ray_x, p.ray_y);
            lowest_tan = lowest_tan.min(tan);
            highest_tan = highest_tan.max(tan);
        }
        if !(highest_tan > 0.0 && lowest_tan < 0.0) {
            return None;
        }
        let steps = (last.index - first.index) as f64;
        let spacing = (highest - lowest) / (points.len() as f64 - 1.0);
        let step = (highest_tan - lowest_tan) / steps;
        let width = |above: f64, below: f64| 2.0 / (1.0 / above - 1.0 / below);
        let view = Self {
            across_m: 0.5 * (lowest + highest),
            extent_m: 0.5 * (highest - lowest + spacing),
            angular_width: (
                width(highest_tan, lowest_tan),
                width(highest_tan + step, lowest_tan - step),
            ),
        };
        (view.extent_m > 0.0 && view.angular_width.1.is_finite()).then_some(view)
    }

    /// The range of silhouette half-widths a section with the profile `fitted` may have, its
    /// tangent rays between the last hits and the first misses. Seen from a point, the
    /// tangent rays touch a section in front of its widest point, the more so the deeper and
    /// nearer it is: for an ellipse `((u - u_c) / w)^2 + ((v - D - k (u - u_c)) / d)^2 = 1`
    /// (any ellipse is an upright one sheared along the line of sight) a ray `u = v tan a` is
    /// tangent where `p = 1 / tan a - k` solves
    /// `p^2 (u_c^2 - w^2) - 2 p D' u_c + D'^2 - d^2 = 0` with `D' = D - k u_c`; half the two
    /// rays' difference `h` of `1 / tan a` then gives `z = w^2 - u_c^2` from
    /// `h^2 z^2 - (D'^2 - d^2) z - D'^2 u_c^2 = 0`.
    fn half_widths(&self, fitted: &Profile) -> (f64, f64) {
        let (across, depth) = (fitted.across, fitted.depth);
        let range = fitted.range - fitted.shear * across;
        let sight = (range * range - depth * depth).max(0.0);
        let width = |angular_width: f64| {
            let h = 1.0 / angular_width;
            let offset = 4.0 * h * h * range * range * across * across;
            let z = (sight + (sight * sight + offset).sqrt()) / (2.0 * h * h);
            (z + across * across).sqrt()
        };
        (width(self.angular_width.0), width(self.angular_width.1))
    }
}

/// Profile factor `sqrt(1 - ((u - u_c) / w)^2)` of a point.
fn profile(u: f64, across: f64, half_width: f64) -> f64 {
    let x = (u - across) / half_width;
    (1.0 - x * x).max(0.0).sqrt()
}

/// Weighted sums over a scan's points for the regressors `1` and `t = u - u_c`, from which
/// anything is projected off their span (the scan's own range `D` and shear `k`).
#[derive(Debug, Clone, Copy, Default)]
struct Projector {
    n: f64,
    t: f64,
    tt: f64,
}

impl Projector {
    fn add(&mut self, t: f64, weight: f64) {
        self.n += weight;
        self.t += weight * t;
        self.tt += weight * t * t;
    }

    fn det(&self) -> f64 {
        self.n * self.tt - self.t * self.t
    }

    /// `<x, y>` after removing from both what `1` and `t` explain, from the weighted sums `x`,
    /// `x t`, `y`, `y t` and `x y`.
    fn inner(&self, (x, xt): (f64, f64), (y, yt): (f64, f64), xy: f64) -> f64 {
        let det = self.det();
        if det.abs() <= 1e-12 * self.n * self.n {
            return xy - x * y / self.n.max(f64::MIN_POSITIVE);
        }
        xy - (self.tt * x * y - self.t * (x * yt + xt * y) + self.n * xt * yt) / det
    }

    /// The intercept at `t = 0` and the slope of the least-squares line through `(t, y)` from
    /// the sums `y` and `y t`; the mean where the points cannot tell a slope.
    fn line(&self, y: f64, yt: f64) -> (f64, f64) {
        let det = self.det();
        if det <= 1e-12 * self.n * self.n {
            return (y / self.n, 0.0);
        }
        (
            (self.tt * y - self.t * yt) / det,
            (self.n * yt - self.t * y) / det,
        )
    }
}

/// A leg's visible side as fitted in one scan: `v = D + k (u - u_c) - d s(u)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Profile {
    across: f64,
    half_width: f64,
    depth: f64,
    range: f64,
    shear: f64,
}

/// The profile `v = D + k t - d s` of a section of `depth` and `half_width` centred at
/// `across`, `D` and (unless `upright`) `k` fitted by least squares.
fn fit_profile(
    points: &[Point],
    sight: &Sight,
    across: f64,
    (half_width, depth): (f64, f64),
    upright: bool,
) -> Profile {
    let mut projector = Projector::default();
    let (mut y, mut yt) = (0.0, 0.0);
    for p in points {
        let (u, v) = sight.coordinates(p);
        let t = u - across;
        let pushed = v + depth * profile(u, across, half_width);
        projector.add(t, 1.0);
        y += pushed;
        yt += pushed * t;
    }
    let (range, shear) = if upright || points.len() < 4 {
        (y / projector.n.max(1.0), 0.0)
    } else {
        projector.line(y, yt)
    };
    Profile {
        across,
        half_width,
        depth,
        range,
        shear,
    }
}

/// Candidate half-widths a track weighs: `WIDTH_GRID_FIRST + j WIDTH_GRID_STEP` times the
/// silhouette's half-width when the leg was first seen whole (its extent and ray spacing
/// leave it uncertain by a few per cent; the grid follows no further).
const WIDTH_CANDIDATES: usize = 24;
const WIDTH_GRID_FIRST: f64 = 0.82;
const WIDTH_GRID_STEP: f64 = 0.018;

/// A half-width this far outside the silhouette's bounds (last hit, first miss) costs as much
/// as one reading off by its standard deviation, metres. The bounds are exact but for the
/// centre's range they scale with.
const SILHOUETTE_SD_M: f64 = 0.0005;

/// Share of the silhouette's cost kept from one scan to the next (a memory of a few scans).
const SILHOUETTE_KEEP: f64 = 0.8;

/// Readings where the ray grazes the leg are down-weighted by how steeply it crosses the
/// profile, `g^2`, `g` (1 where the ray meets the profile square on) kept above this.
const GRAZING_MIN: f64 = 0.3;

/// What a track knows about a leg's shape, as a running least squares over the scans where it
/// was seen whole.
///
/// For each candidate half-width `w_j` the track keeps the pooled cost of the depth `d`,
/// `a_j d^2 + 2 b_j d + c_j`: each scan's range-profile residuals with that scan's own range
/// and shear fitted out (they change as the leg moves), plus how far `w_j` lies outside what
/// that scan's silhouette allows, summed over the scans, older ones fading with the configured
/// smoothing. The estimate is the `(w, d)` of least pooled cost. Pooling the costs rather than
/// averaging each scan's fitted shape is what lets the noise average out: one scan's profile
/// trades half-width against depth along a long, flat valley (a millimetre of half-width for
/// three to five of depth), so one scan's best `(w, d)` wanders along it and an average of
/// such fits leans towards whatever bounds the valley (before: the prior, round). The
/// silhouette cuts the valley to within a ray spacing.
///
/// Two biases of the profile fit are handled here: a reading's noise lies along its ray and
/// moves the point across the line of sight as well, which where the ray grazes the leg
/// (near the silhouette, where the profile is steep) looks like a wider, deeper leg, so those
/// readings are down-weighted by how steeply their ray crosses the profile; and the silhouette
/// of a leg seen from a point is narrower than the leg is wide (`View::half_widths`).
///
/// Fixed size (no allocation), two per track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LearntShape {
    /// Best half-width so far, metres.
    pub half_width_m: f64,
    /// Best depth so far, metres.
    pub depth_m: f64,
    /// How many scans the sums hold (after fading): 0 until the leg was first seen whole.
    pub weight: f64,
    /// The first candidate half-width and the grid's step, metres.
    grid_first_m: f64,
    grid_step_m: f64,
    /// `(a_j, b_j, c_j)` per candidate half-width, m^2.
    costs: [[f64; 3]; WIDTH_CANDIDATES],
    /// Per candidate half-width, how far the recent scans' silhouettes put it out of bounds
    /// (a fading mean of the per-scan cost, m^2). Their bounds scale with the centre's range
    /// and so with the depth estimated at the time: old scans' bounds are not kept long.
    silhouette: [f64; WIDTH_CANDIDATES],
}

impl LearntShape {
    /// Nothing seen yet.
    pub const UNSEEN: Self = Self {
        half_width_m: 0.0,
        depth_m: 0.0,
        weight: 0.0,
        grid_first_m: 0.0,
        grid_step_m: 0.0,
        costs: [[0.0; 3]; WIDTH_CANDIDATES],
        silhouette: [0.0; WIDTH_CANDIDATES],
    };

    fn candidate(&self, j: usize) -> f64 {
        self.grid_first_m + j as f64 * self.grid_step_m
    }

    /// Adds the visible side of a leg seen whole (`points`, one segment in scan order, seen
    /// along `sight`) to the sums and updates the estimate. `noise` is one reading's standard
    /// deviation; `roundness` = (noise / depth spread)^2 weighs the prior "as deep as wide"
    /// (once, not per scan); `smoothing` is the weight of a scan once `1 / smoothing` scans are
    /// pooled. Returns false (and learns nothing) for a leg not seen whole enough to tell.
    pub fn learn(
        &mut self,
        points: &[Point],
        sight: &Sight,
        noise: f64,
        roundness: f64,
        smoothing: f64,
    ) -> bool {
        let Some(view) = View::of(points, sight) else {
            return false;
        };
        let across = view.across_m;
        let mut fitted = fit_profile(
            points,
            sight,
            across,
            (self.half_width_m, self.depth_m),
            false,
        );
        let (mut lowest, mut highest) = view.half_widths(&fitted);
        let last = self.candidate(WIDTH_CANDIDATES - 1);
        if self.weight == 0.0 || highest < self.grid_first_m || lowest > last {
            // New, or not the leg the candidates were chosen for (its silhouette allows none
            // of them: a changed leg, or another one): start afresh, taken for round, as deep
            // as the silhouette is wide.
            let mean_range =
                points.iter().map(|p| sight.coordinates(p).1).sum::<f64>() / points.len() as f64;
            let (low, high) = view.half_widths(&Profile {
                across,
                half_width: view.extent_m,
                depth: view.extent_m,
                range: mean_range + 0.75 * view.extent_m,
                shear: 0.0,
            });
            let width = 0.5 * (low + high);
            *self = Self {
                half_width_m: width,
                depth_m: width,
                grid_first_m: WIDTH_GRID_FIRST * width,
                grid_step_m: WIDTH_GRID_STEP * width,
                ..Self::UNSEEN
            };
            fitted = fit_profile(points, sight, across, (width, width), false);
            (lowest, highest) = view.half_widths(&fitted);
        }
        let widths: [f64; WIDTH_CANDIDATES] = std::array::from_fn(|j| self.candidate(j));
        // Ranges relative to the first point's, for precision.
        let reference = sight.coordinates(&points[0]).1;
        let mut projector = Projector::default();
        let (mut v, mut vt, mut vv) = (0.0, 0.0, 0.0);
        let mut sums = [[0.0; 4]; WIDTH_CANDIDATES]; // s, s t, s s, v s
        for p in points {
            let (u, range) = sight.coordinates(p);
            let (t, y) = (u - across, range - reference);
            // How steeply the ray crosses the present profile: noise along a grazing ray moves
            // the point along the profile, and across the line of sight.
            let tan = sight.tangent(p.ray_x, p.ray_y);
            let x = (t / self.half_width_m).clamp(-0.999, 0.999);
            let slope =
                fitted.shear + self.depth_m * x / (self.half_width_m * (1.0 - x * x).sqrt());
            let crossing = (1.0 - slope * tan).clamp(GRAZING_MIN, 1.0) / (1.0 + tan * tan).sqrt();
            let weight = crossing * crossing;
            projector.add(t, weight);
            v += weight * y;
            vt += weight * y * t;
            vv += weight * y * y;
            for (sum, &w) in sums.iter_mut().zip(&widths) {
                let s = weight * profile(u, across, w);
                sum[0] += s;
                sum[1] += s * t;
                sum[2] += s * s / weight;
                sum[3] += y * s;
            }
        }
        let vv = projector.inner((v, vt), (v, vt), vv);
        if !vv.is_finite() {
            return false;
        }
        // A running sum at first, a fading one once it holds enough scans.
        let previous = self.weight;
        self.weight = (previous + 1.0).min(1.0 / smoothing);
        let keep = if previous > 0.0 {
            (self.weight - 1.0) / previous
        } else {
            0.0
        };
        for (cost, sum) in self.costs.iter_mut().zip(&sums) {
            let (s, st, ss, vs) = (sum[0], sum[1], sum[2], sum[3]);
            // |P (v + d s)|^2: the residual of v = D + k t - d s once D and k are fitted.
            let a = projector.inner((s, st), (s, st), ss);
            let b = projector.inner((v, vt), (s, st), vs);
            *cost = [keep * cost[0] + a, keep * cost[1] + b, keep * cost[2] + vv];
        }
        let recent = if previous > 0.0 { SILHOUETTE_KEEP } else { 0.0 };
        for (penalty, &w) in self.silhouette.iter_mut().zip(&widths) {
            let outside = (lowest - w).max(w - highest).max(0.0) / SILHOUETTE_SD_M;
            *penalty = recent * *penalty + (1.0 - recent) * noise * noise * outside * outside;
        }
        self.estimate(roundness);
        true
    }

    /// The `(w, d)` of least pooled cost, the prior added: the best candidate, refined by a
    /// parabola through it and its neighbours.
    fn estimate(&mut self, roundness: f64) {
        let mut best = [(0.0, 0.0); WIDTH_CANDIDATES];
        for (j, slot) in best.iter_mut().enumerate() {
            let w = self.candidate(j);
            let [a, b, c] = self.costs[j];
            let c = c + self.weight * self.silhouette[j];
            // + roundness (d - w)^2
            let (a, b, c) = (a + roundness, b - roundness * w, c + roundness * w * w);
            *slot = if a > 0.0 {
                (c - b * b / a, -b / a)
            } else {
                (f64::INFINITY, w)
            };
        }
        let lowest = (0..WIDTH_CANDIDATES)
            .min_by(|&i, &j| best[i].0.total_cmp(&best[j].0))
            .unwrap_or(0);
        let (mut offset, mut depth) = (0.0, best[lowest].1);
        if lowest > 0 && lowest + 1 < WIDTH_CANDIDATES {
            let (before, here, after) = (best[lowest - 1], best[lowest], best[lowest + 1]);
            let curvature = before.0 - 2.0 * here.0 + after.0;
            if curvature > 0.0 {
                offset = (0.5 * (before.0 - after.0) / curvature).clamp(-0.5, 0.5);
                let neighbour = if offset < 0.0 { before.1 } else { after.1 };
                depth += offset.abs() * (neighbour - depth);
            }
        }
        if depth.is_finite() && depth > 0.0 {
            self.half_width_m = self.candidate(lowest) + offset * self.grid_step_m;
            self.depth_m = depth;
        }
    }
}

/// The centre of a leg of the learnt shape from its visible side: across the line of sight
/// midway between its outermost hits (for a leg with a hidden edge, at `across_fallback`),
/// along it the least-squares range of the profile (and, for a leg seen whole, its shear).
pub(crate) fn fit_centre(
    points: &[Point],
    sight: &Sight,
    shape: &LearntShape,
    across_fallback: Option<f64>,
) -> Option<[f64; 2]> {
    if points.is_empty() || shape.weight <= 0.0 {
        return None;
    }
    let (across, upright) = match (across_fallback, View::of(points, sight)) {
        (None, Some(view)) => (view.across_m, false),
        (fallback, _) => (fallback.unwrap_or(0.0), true),
    };
    let fitted = fit_profile(
        points,
        sight,
        across,
        (shape.half_width_m, shape.depth_m),
        upright,
    );
    let range = fitted.range;
    range.is_finite().then(|| sight.point(across, range))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Noise-free readings of an ellipse `(x, y, a, b, phi)` by rays from the origin every
    /// `step` radians.
    fn scan((x, y, a, b, phi): (f64, f64, f64, f64, f64), step: f64) -> Vec<Point> {
        let direction = y.atan2(x);
        let (s, c) = phi.sin_cos();
        (0..(1.0 / step) as usize)
            .filter_map(|i| {
                let angle = direction - 0.5 + i as f64 * step;
                let (uy, ux) = angle.sin_cos();
                // |o + t u - centre| in the scaled ellipse frame = 1.
                let (rx, ry) = (-x, -y);
                let (px, py) = ((c * rx + s * ry) / a, (-s * rx + c * ry) / b);
                let (qx, qy) = ((c * ux + s * uy) / a, (-s * ux + c * uy) / b);
                let (qq, pq, pp) = (qx * qx + qy * qy, px * qx + py * qy, px * px + py * py);
                let disc = pq * pq - qq * (pp - 1.0);
                (disc > 0.0).then(|| {
                    let range = (-pq - disc.sqrt()) / qq;
                    Point {
                        x: range * ux,
                        y: range * uy,
                        range,
                        ray_x: ux,
                        ray_y: uy,
                        index: i,
                    }
                })
            })
            .collect()
    }

    /// `scans` scans of the same noise-free points learnt.
    fn learnt(points: &[Point], sight: &Sight, scans: usize) -> LearntShape {
        let mut shape = LearntShape::UNSEEN;
        for _ in 0..scans {
            assert!(shape.learn(points, sight, 0.01, 0.0, 0.02));
        }
        shape
    }

    /// The URG-04LX's angular step, radians.
    const URG_STEP: f64 = 2.0 * std::f64::consts::PI / 1024.0;

    #[test]
    fn an_ellipse_with_an_axis_along_the_line_of_sight_is_learnt_exactly() {
        // Deeper than wide, and wider than deep, 0.5 m away on the x axis, seen by fine rays.
        for (a, b, phi) in [
            (0.066, 0.044, 0.0),
            (0.066, 0.044, std::f64::consts::FRAC_PI_2),
        ] {
            let points = scan((-0.5, 0.0, a, b, phi), 0.0005);
            let sight = Sight::towards([0.0, 0.0], [-0.45, 0.0]);
            let shape = learnt(&points, &sight, 30);
            let (depth, width) = if phi == 0.0 { (a, b) } else { (b, a) };
            assert!((shape.depth_m - depth).abs() < 1e-3, "{shape:?}");
            assert!((shape.half_width_m - width).abs() < 5e-4, "{shape:?}");
            let centre = fit_centre(&points, &sight, &shape, None).unwrap();
            assert!(
                (centre[0] + 0.5).abs() < 1e-3 && centre[1].abs() < 1e-6,
                "{centre:?}"
            );
        }
    }

    #[test]
    fn a_near_deep_leg_off_the_line_of_sight_is_learnt_by_its_tangent_rays() {
        // 0.3 m away, 20 degrees off the x axis, 1.5 times deeper than wide, at the URG-04LX's
        // ray spacing, and the line of sight aimed 10 mm beside the centre (as a circle fit's
        // centre may be): the tangent rays touch it 30 mm in front of its widest point, and
        // its silhouette is not centred on the line of sight.
        let (x, y) = (
            -0.3 * 20f64.to_radians().cos(),
            0.3 * 20f64.to_radians().sin(),
        );
        let (a, b) = (0.108, 0.072);
        let points = scan((x, y, a, b, y.atan2(x)), URG_STEP);
        let sight = Sight::towards([0.0, 0.0], [x + 0.0034, y + 0.0094]);
        let shape = learnt(&points, &sight, 50);
        // The section in the sight's frame, turned by the aiming error.
        let turn: f64 = 0.01 / 0.3;
        let width = (a * a * turn.sin().powi(2) + b * b * turn.cos().powi(2)).sqrt();
        let centre = fit_centre(&points, &sight, &shape, None).unwrap();
        let error = (centre[0] - x).hypot(centre[1] - y);
        // Measured: half-width 1.2 mm, centre 4.3 mm off (a circle fit's centre is off by
        // about half the difference of depth and width, 18 mm).
        assert!(
            (shape.half_width_m - width).abs() < 2e-3,
            "{shape:?} {width}"
        );
        assert!(error < 6e-3, "{centre:?} {shape:?}");
    }

    #[test]
    fn a_turned_ellipse_is_centred_between_its_silhouette_edges() {
        // 45 degrees to the line of sight, and off to the side, at the URG-04LX's spacing.
        let points = scan((-0.45, 0.15, 0.07, 0.05, 0.8), URG_STEP);
        let sight = Sight::towards([0.0, 0.0], [-0.43, 0.14]);
        let shape = learnt(&points, &sight, 50);
        let centre = fit_centre(&points, &sight, &shape, None).unwrap();
        let error = (centre[0] + 0.45).hypot(centre[1] - 0.15);
        assert!(error < 0.003, "{centre:?} {shape:?}");
    }

    #[test]
    fn learning_pools_up_to_the_smoothing_then_follows_a_changed_leg() {
        let sight = Sight::towards([0.0, 0.0], [-0.45, 0.0]);
        let deep = scan((-0.5, 0.0, 0.066, 0.044, 0.0), 0.0005);
        let wide = scan(
            (-0.5, 0.0, 0.066, 0.044, std::f64::consts::FRAC_PI_2),
            0.0005,
        );
        let mut shape = LearntShape::UNSEEN;
        for k in 1..=60 {
            assert!(shape.learn(&deep, &sight, 0.01, 0.0, 0.02));
            assert_eq!(shape.weight, f64::min(k as f64, 50.0));
        }
        assert!((shape.depth_m - 0.066).abs() < 1e-3, "{shape:?}");
        // Trousers changed: the old scans fade out within a few memory spans.
        for _ in 0..400 {
            assert!(shape.learn(&wide, &sight, 0.01, 0.0, 0.02));
        }
        assert!((shape.depth_m - 0.044).abs() < 2e-3, "{shape:?}");
        assert!(!shape.learn(&deep[..3], &sight, 0.01, 0.0, 0.02));
    }

    #[test]
    fn pooling_noisy_scans_converges_where_averaging_their_fits_does_not() {
        // Measured: pooled 103 mm, the mean of the single-scan fits 80 mm (truth 99 mm).
        use rand::{Rng, SeedableRng};
        // A shin 1.5 times deeper than wide, 0.4 m away, URG-04LX spacing and 10 mm noise.
        let (a, b) = (0.099, 0.066);
        let truth = scan((-0.4, 0.0, a, b, 0.0), URG_STEP);
        let sight = Sight::towards([0.0, 0.0], [-0.35, 0.0]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut pooled = LearntShape::UNSEEN;
        let (mut averaged, mut scans) = (0.0, 0.0);
        let mut noisy = truth.clone();
        for _ in 0..200 {
            for (point, exact) in noisy.iter_mut().zip(&truth) {
                let range = exact.range + 0.01 * rng.sample::<f64, _>(rand_distr::StandardNormal);
                let range = (range * 1000.0).round() / 1000.0;
                *point = Point {
                    x: range * exact.ray_x,
                    y: range * exact.ray_y,
                    range,
                    ..*exact
                };
            }
            pooled.learn(&noisy, &sight, 0.01, 0.0625, 0.01);
            let mut alone = LearntShape::UNSEEN;
            if alone.learn(&noisy, &sight, 0.01, 0.0625, 0.01) {
                averaged += alone.depth_m;
                scans += 1.0;
            }
        }
        let averaged = averaged / scans;
        assert!((pooled.depth_m - a).abs() < 0.005, "{pooled:?}");
        assert!(
            (averaged - a).abs() > 2.0 * (pooled.depth_m - a).abs(),
            "{averaged}"
        );
    }
}

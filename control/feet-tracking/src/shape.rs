//! Legs that are not 55 mm circles: the depth of a leg's centre behind its visible side, from
//! the shape each tracked leg has shown so far.
//!
//! A shin in trousers is 35-90 mm in radius and often deeper than wide, or wider than deep. A
//! circle fit to its visible side finds the side's mean curvature and puts the centre one such
//! radius behind it: 15-35 mm off for an ellipse of axis ratio 1.3-1.5 seen along its major
//! axis, and a biased midpoint moves the whole safety band. Instead, the visible side is
//! described in the frame of the line of sight from the laser: `u` across it, `v` along it
//! (range). Seen from a laser a few leg diameters away, a leg's cross-section is a convex
//! section with
//! * its centre straight between its two silhouette edges (exact for an ellipse of any
//!   orientation: the silhouette is centrally symmetric), at `u_c`, the silhouette half-width
//!   `w` apart;
//! * a visible side whose range profile is that of a section `d` deep,
//!   `v(u) = D - d sqrt(1 - ((u - u_c) / w)^2)`, `D` being the centre's range: exact for an
//!   ellipse with an axis along the line of sight, and nearly so otherwise.
//!
//! `w` comes from the points' extent across the line of sight; `D` and `d` from a linear least
//! squares fit of the profile (its shape fixed by `w`), which gives the points near the
//! silhouette their due weight: they lie near the centre's range, the nearest point `d` in
//! front of it. One scan's `d` is noisy; the leg keeps its shape, so each track learns `w` and
//! `d` over the scans where the leg was seen whole, and each scan's `D` is fitted with the
//! learnt shape held (a mean, well determined on a short noisy arc).

use crate::detect::Point;

/// Above this range noise (one standard deviation) a scan's profile says too little about a
/// leg's depth (a 35-90 mm leg's profile differs from a circle's by a few millimetres): the
/// tracker then places legs by the circle fit alone. The URG-04LX (10 mm) is well below; the
/// UTM-30LX taken at its 30 mm specification is above.
pub(crate) const MAX_RANGE_NOISE_M: f64 = 0.02;

/// A leg's visible side in the frame of the line of sight: the centre's position across
/// (`u_c`) and along (`range`), the silhouette half-width and the section's depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Section {
    pub across_m: f64,
    pub range_m: f64,
    pub half_width_m: f64,
    pub depth_m: f64,
}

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

    /// The robot-frame point at `(u, v)`.
    pub fn point(&self, across: f64, along: f64) -> [f64; 2] {
        let [ax, ay] = self.along;
        [
            self.origin[0] + along * ax - across * ay,
            self.origin[1] + along * ay + across * ax,
        ]
    }
}

/// The silhouette of `points` across the line of sight: `(u_c, w)`. The outermost hits lie up
/// to one ray spacing inside the silhouette's edges: half a spacing is added at each side (the
/// spacing across the line of sight is nearly uniform). The half-width is refined by the fit.
fn silhouette(points: &[Point], sight: &Sight) -> (f64, f64) {
    let (lowest, highest) =
        points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                let (u, _) = sight.coordinates(p);
                (lo.min(u), hi.max(u))
            });
    let n = points.len() as f64;
    let spacing = (highest - lowest) / (n - 1.0).max(1.0);
    (0.5 * (lowest + highest), 0.5 * (highest - lowest + spacing))
}

/// Profile factor `sqrt(1 - ((u - u_c) / w)^2)` of a point.
fn profile(u: f64, across: f64, half_width: f64) -> f64 {
    let x = (u - across) / half_width;
    (1.0 - x * x).max(0.0).sqrt()
}

/// The least-squares profile `v = D - d s` for a given half-width, with the depth held near the
/// half-width (a round leg) by `roundness` = (range noise / depth spread)^2:
/// `(D, d, cost)`.
fn profile_fit(
    points: &[Point],
    sight: &Sight,
    across: f64,
    half_width: f64,
    roundness: f64,
) -> Option<(f64, f64, f64)> {
    let (mut n, mut ss, mut s_sum, mut v_sum, mut vs, mut vv) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for p in points {
        let (u, v) = sight.coordinates(p);
        let s = profile(u, across, half_width);
        n += 1.0;
        ss += s * s;
        s_sum += s;
        v_sum += v;
        vs += v * s;
        vv += v * v;
    }
    // [[n, -S], [-S, SS + l]] (D, d) = (V, l w - VS)
    let ssl = ss + roundness;
    let det = n * ssl - s_sum * s_sum;
    if det.abs() < 1e-12 * n * n {
        return None;
    }
    let rhs = roundness * half_width - vs;
    let range = (ssl * v_sum + s_sum * rhs) / det;
    let depth = (s_sum * v_sum + n * rhs) / det;
    // sum (v - D + d s)^2 + l (d - w)^2, expanded.
    let residual = vv + n * range * range + depth * depth * ss - 2.0 * range * v_sum
        + 2.0 * depth * vs
        - 2.0 * range * depth * s_sum
        + roundness * (depth - half_width).powi(2);
    (range.is_finite() && depth.is_finite()).then_some((range, depth, residual))
}

/// Fits the whole section (centre, half-width, depth) to a leg seen whole.
///
/// The profile's shape near the silhouette depends steeply on the half-width, and the
/// outermost hits only bound it from below (the last ray that hits lies inside the edge): the
/// half-width is searched (golden section) from the observed extent up to a ray spacing and a
/// tenth beyond, each candidate with its least-squares range and depth.
pub(crate) fn fit_section(points: &[Point], sight: &Sight, roundness: f64) -> Option<Section> {
    if points.len() < 4 {
        return None;
    }
    let (across, observed) = silhouette(points, sight);
    if observed.is_nan() || observed <= 0.0 {
        return None;
    }
    let cost =
        |w: f64| profile_fit(points, sight, across, w, roundness).map_or(f64::INFINITY, |f| f.2);
    let golden = 0.5 * (5f64.sqrt() - 1.0);
    let (mut lo, mut hi) = (observed * 0.97, observed * 1.12);
    let (mut x1, mut x2) = (hi - golden * (hi - lo), lo + golden * (hi - lo));
    let (mut f1, mut f2) = (cost(x1), cost(x2));
    for _ in 0..16 {
        if f1 < f2 {
            hi = x2;
            (x2, f2) = (x1, f1);
            x1 = hi - golden * (hi - lo);
            f1 = cost(x1);
        } else {
            lo = x1;
            (x1, f1) = (x2, f2);
            x2 = lo + golden * (hi - lo);
            f2 = cost(x2);
        }
    }
    let half_width = 0.5 * (lo + hi);
    let (range, depth, _) = profile_fit(points, sight, across, half_width, roundness)?;
    (depth > 0.0).then_some(Section {
        across_m: across,
        range_m: range,
        half_width_m: half_width,
        depth_m: depth,
    })
}

/// The centre of a leg of the known shape (`half_width`, `depth`) from its visible side: the
/// centre across the line of sight from the silhouette (or, for a leg with a hidden edge,
/// `across_fallback`), along it the mean of the points' ranges pushed back by the profile.
pub(crate) fn fit_centre(
    points: &[Point],
    sight: &Sight,
    shape: &LearntShape,
    across_fallback: Option<f64>,
) -> Option<[f64; 2]> {
    if points.is_empty() || shape.weight <= 0.0 {
        return None;
    }
    let across = across_fallback.unwrap_or_else(|| silhouette(points, sight).0);
    let range = points
        .iter()
        .map(|p| {
            let (u, v) = sight.coordinates(p);
            v + shape.depth_m * profile(u, across, shape.half_width_m)
        })
        .sum::<f64>()
        / points.len() as f64;
    range.is_finite().then(|| sight.point(across, range))
}

/// What a track knows about a leg's shape: fading averages of the silhouette half-width and the
/// depth, and how many scans they hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LearntShape {
    pub half_width_m: f64,
    pub depth_m: f64,
    pub weight: f64,
}

/// How many scans' worth the assumption "round" counts for when a leg is first seen.
const ROUND_PRIOR_SCANS: f64 = 3.0;

impl LearntShape {
    /// Nothing seen yet.
    pub const UNSEEN: Self = Self {
        half_width_m: 0.0,
        depth_m: 0.0,
        weight: 0.0,
    };

    /// Adds one fitted section; `smoothing` is the weight of a scan once enough are averaged.
    pub fn learn(&mut self, section: &Section, smoothing: f64) {
        if self.weight == 0.0 {
            // Before the first scan the leg is taken for round, as wide as this scan shows it,
            // worth a few scans: one scan's depth alone is too noisy to place a leg by.
            self.half_width_m = section.half_width_m;
            self.depth_m = section.half_width_m;
            self.weight = ROUND_PRIOR_SCANS;
        }
        // A running mean at first, a fading one once it has seen enough.
        self.weight = (self.weight + 1.0).min(1.0 / smoothing);
        let share = 1.0 / self.weight;
        self.half_width_m += share * (section.half_width_m - self.half_width_m);
        self.depth_m += share * (section.depth_m - self.depth_m);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Noise-free readings of an ellipse `(x, y, a, b, phi)` by rays from the origin every
    /// `step` radians.
    fn scan((x, y, a, b, phi): (f64, f64, f64, f64, f64), step: f64) -> Vec<Point> {
        let direction = y.atan2(x);
        let (s, c) = phi.sin_cos();
        (0..2000)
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

    #[test]
    fn an_ellipse_with_an_axis_along_the_line_of_sight_is_fitted_exactly() {
        // Deeper than wide, and wider than deep, 0.5 m away on the x axis.
        for (a, b, phi) in [
            (0.066, 0.044, 0.0),
            (0.066, 0.044, std::f64::consts::FRAC_PI_2),
        ] {
            let points = scan((-0.5, 0.0, a, b, phi), 0.0005);
            let sight = Sight::towards([0.0, 0.0], [-0.45, 0.0]);
            let section = fit_section(&points, &sight, 0.0).unwrap();
            let (depth, width) = if phi == 0.0 { (a, b) } else { (b, a) };
            // Perspective (rays from a point, not parallel) costs a fraction of a millimetre.
            assert!((section.range_m - 0.5).abs() < 1e-3, "{section:?}");
            assert!((section.depth_m - depth).abs() < 1e-3, "{section:?}");
            assert!((section.half_width_m - width).abs() < 1e-3, "{section:?}");
            let shape = LearntShape {
                half_width_m: section.half_width_m,
                depth_m: section.depth_m,
                weight: 10.0,
            };
            let centre = fit_centre(&points, &sight, &shape, None).unwrap();
            assert!(centre[0].hypot(centre[1]) - 0.5 < 1e-3 && centre[1].abs() < 1e-6);
        }
    }

    #[test]
    fn a_turned_ellipse_is_centred_between_its_silhouette_edges() {
        // 45 degrees to the line of sight, and off to the side.
        let points = scan((-0.45, 0.15, 0.07, 0.05, 0.8), 0.0005);
        let sight = Sight::towards([0.0, 0.0], [-0.43, 0.14]);
        let section = fit_section(&points, &sight, 0.0).unwrap();
        let centre = sight.point(section.across_m, section.range_m);
        let error = (centre[0] + 0.45).hypot(centre[1] - 0.15);
        assert!(error < 0.003, "{centre:?} {section:?}");
    }

    #[test]
    fn learning_averages_the_shape_then_fades() {
        let mut shape = LearntShape::UNSEEN;
        let section = |depth_m| Section {
            across_m: 0.0,
            range_m: 0.5,
            half_width_m: 0.05,
            depth_m,
        };
        // First taken for round (depth = half-width, worth three scans), then averaged.
        shape.learn(&section(0.07), 0.1);
        assert!((shape.depth_m - (3.0 * 0.05 + 0.07) / 4.0).abs() < 1e-12 && shape.weight == 4.0);
        shape.learn(&section(0.02), 0.1);
        assert!((shape.depth_m - (3.0 * 0.05 + 0.09) / 5.0).abs() < 1e-12);
        // Then it fades: the weight stops at 1 / smoothing.
        for _ in 0..200 {
            shape.learn(&section(0.07), 0.1);
        }
        assert!((shape.depth_m - 0.07).abs() < 1e-9 && shape.weight == 10.0);
    }
}

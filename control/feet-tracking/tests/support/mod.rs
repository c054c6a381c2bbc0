//! Emulated-scan accuracy runs, shared by the accuracy tests and the `accuracy` example.
//!
//! Scans come from the laser emulator's renderer (URG-04LX or UTM-30LX geometry and noise,
//! ranges rounded to whole millimetres as SCIP sends them), the legs are those of a standing
//! or walking user, and the tracker's midpoint is compared with the true one at the scan's
//! time stamp (the time of the front step, i.e. of the readings towards the user).

#![allow(dead_code)] // each user of this module needs a different part of it

use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rollator_feet_tracking::{FeetTracker, FeetTrackerConfig, Ranges, ScanView, TrackStatus};
use rollator_laser_emulator::render::{
    Circle, LEG_RADIUS_M, LaserMount, LaserSetup, LegSection, RangeNoise, RangeReading,
    ScanGeometry, Scene, SceneObject, Segment, WalkingUser, render_scan_over_time_into,
};

/// The rear laser: at the robot frame's origin, looking backwards.
pub fn rear_laser(geometry: ScanGeometry, noise: RangeNoise) -> LaserSetup {
    LaserSetup {
        mount: LaserMount {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: std::f64::consts::PI,
        },
        geometry,
        noise,
    }
}

/// The tracker's configuration for `laser`.
pub fn config_for(laser: &LaserSetup) -> FeetTrackerConfig {
    FeetTrackerConfig::for_laser(
        laser.geometry.min_range_m,
        laser.geometry.max_range_m,
        laser.noise.sigma_m.max(0.001),
    )
}

/// A tracker configured for `laser`.
pub fn tracker_for(laser: &LaserSetup) -> FeetTracker {
    FeetTracker::new(config_for(laser), laser.geometry.step_count()).expect("valid default config")
}

/// Room around the user: a wall behind, walls at the sides, a chair leg inside the region
/// of interest but far from the user.
const ROOM: [SceneObject; 4] = [
    wall(-2.5, -1.2, -2.5, 1.2),
    wall(-2.5, 1.2, 0.5, 1.2),
    wall(-2.5, -1.2, 0.5, -1.2),
    SceneObject::Obstacle(Circle {
        x_m: -1.25,
        y_m: 0.5,
        radius_m: 0.015,
    }),
];

const fn wall(x0_m: f64, y0_m: f64, x1_m: f64, y1_m: f64) -> SceneObject {
    SceneObject::Wall(Segment {
        x0_m,
        y0_m,
        x1_m,
        y1_m,
    })
}

/// Adds the room to `scene`.
pub fn add_room(scene: &mut Scene) {
    scene.objects.extend_from_slice(&ROOM);
}

/// Renders scans of a moving world and converts them to SCIP millimetres.
pub struct ScanSource {
    pub laser: LaserSetup,
    rng: ChaCha8Rng,
    scene: Scene,
    readings: Vec<RangeReading>,
    pub millimetres: Vec<u32>,
}

impl ScanSource {
    pub fn new(laser: LaserSetup, seed: u64) -> Self {
        Self {
            laser,
            rng: ChaCha8Rng::seed_from_u64(seed),
            scene: Scene::new(),
            readings: Vec::new(),
            millimetres: Vec::new(),
        }
    }

    /// Time of the front step after the scan start.
    pub fn front_step_offset_s(&self) -> f64 {
        let g = &self.laser.geometry;
        g.time_of_index_s((g.front_step - g.first_step) as usize)
    }

    /// Renders the scan whose front step is measured at `time_s`; invalid readings become the
    /// error code 0 (below DMIN), as a real sensor's would.
    pub fn render(&mut self, time_s: f64, world: impl FnMut(f64, &mut Scene)) -> &[u32] {
        let start_s = time_s - self.front_step_offset_s();
        let rng = &mut self.rng;
        let mut noise = || rng.sample::<f64, _>(StandardNormal);
        render_scan_over_time_into(
            world,
            start_s,
            &self.laser,
            &mut noise,
            &mut self.scene,
            &mut self.readings,
        );
        self.millimetres.clear();
        self.millimetres
            .extend(self.readings.iter().map(|r| r.range_mm().unwrap_or(0)));
        &self.millimetres
    }

    pub fn view(&self, time_s: f64) -> ScanView<'_> {
        let g = &self.laser.geometry;
        ScanView::hokuyo(
            time_s,
            Ranges::Millimetres(&self.millimetres),
            g.first_step,
            g.front_step,
            g.steps_per_revolution,
        )
    }
}

/// Outcome of a run.
#[derive(Debug, Clone, Default)]
pub struct RunFigures {
    pub scans: usize,
    /// Midpoint errors (metres) of the scans that produced a midpoint.
    pub errors: Vec<f64>,
    /// Sum of signed errors (estimate - truth), metres, for the bias.
    pub error_sum: [f64; 2],
    pub tracking: usize,
    /// Status of every scan, and its error where it had a midpoint.
    pub per_scan: Vec<(TrackStatus, Option<f64>)>,
    pub coasting: usize,
    pub without_midpoint: usize,
}

impl RunFigures {
    pub fn mean_error_m(&self) -> f64 {
        self.errors.iter().sum::<f64>() / self.errors.len().max(1) as f64
    }
    /// Mean signed error (estimate - truth) per axis, metres.
    pub fn bias_m(&self) -> [f64; 2] {
        let n = self.errors.len().max(1) as f64;
        [self.error_sum[0] / n, self.error_sum[1] / n]
    }
    pub fn max_error_m(&self) -> f64 {
        self.errors.iter().copied().fold(0.0, f64::max)
    }
    /// Share of scans without a midpoint (searching or lost).
    pub fn lost_share(&self) -> f64 {
        self.without_midpoint as f64 / self.scans.max(1) as f64
    }
    pub fn coasting_share(&self) -> f64 {
        self.coasting as f64 / self.scans.max(1) as f64
    }
}

/// Runs `scans` scans of a world and compares the tracker's midpoint with `truth`.
pub fn run_world(
    laser: LaserSetup,
    scans: usize,
    seed: u64,
    world: impl Fn(f64, &mut Scene),
    truth: impl Fn(f64) -> [f64; 2],
) -> RunFigures {
    run_world_with(laser, config_for(&laser), scans, seed, world, truth)
}

/// [`run_world`] with the tracker configured by `config`.
pub fn run_world_with(
    laser: LaserSetup,
    config: FeetTrackerConfig,
    scans: usize,
    seed: u64,
    world: impl Fn(f64, &mut Scene),
    truth: impl Fn(f64) -> [f64; 2],
) -> RunFigures {
    let mut source = ScanSource::new(laser, seed);
    let mut tracker =
        FeetTracker::new(config, laser.geometry.step_count()).expect("valid tracker config");
    let period = laser.geometry.scan_period_s;
    let mut figures = RunFigures::default();
    for k in 0..scans {
        let time = k as f64 * period;
        source.render(time, &world);
        let estimate = tracker
            .update(&source.view(time))
            .expect("scan times increase");
        figures.scans += 1;
        match estimate.status {
            TrackStatus::Tracking => figures.tracking += 1,
            TrackStatus::Coasting => figures.coasting += 1,
            TrackStatus::Searching | TrackStatus::Lost => {}
        }
        let error = estimate.midpoint.map(|midpoint| {
            let [x, y] = truth(time);
            (midpoint.x_m - x).hypot(midpoint.y_m - y)
        });
        figures.per_scan.push((estimate.status, error));
        match estimate.midpoint {
            Some(midpoint) => {
                let [x, y] = truth(time);
                figures
                    .errors
                    .push((midpoint.x_m - x).hypot(midpoint.y_m - y));
                figures.error_sum[0] += midpoint.x_m - x;
                figures.error_sum[1] += midpoint.y_m - y;
            }
            None => figures.without_midpoint += 1,
        }
    }
    figures
}

/// A walking user in a room.
pub fn run_walking(laser: LaserSetup, user: WalkingUser, scans: usize, seed: u64) -> RunFigures {
    run_walking_with(laser, config_for(&laser), user, scans, seed)
}

/// [`run_walking`] with the tracker configured by `config`.
pub fn run_walking_with(
    laser: LaserSetup,
    config: FeetTrackerConfig,
    user: WalkingUser,
    scans: usize,
    seed: u64,
) -> RunFigures {
    run_world_with(
        laser,
        config,
        scans,
        seed,
        |t, scene| {
            user.add_to_scene(t, scene);
            add_room(scene);
        },
        |t| user.midpoint_at(t),
    )
}

/// A user standing still in a room with the feet midpoint `distance_m` behind the laser, legs
/// 0.2 m apart, of 50 and 60 mm radius so that neither matches the tracker's 55 mm prior.
pub fn run_standing(laser: LaserSetup, distance_m: f64, scans: usize, seed: u64) -> RunFigures {
    run_standing_apart(laser, distance_m, 0.2, scans, seed)
}

/// As [`run_standing`] with the leg centres `separation_m` apart (0.11 m: touching).
pub fn run_standing_apart(
    laser: LaserSetup,
    distance_m: f64,
    separation_m: f64,
    scans: usize,
    seed: u64,
) -> RunFigures {
    let half = separation_m / 2.0;
    let scene = {
        let mut scene = Scene::new()
            .with_leg_of_radius(-distance_m, half, LEG_RADIUS_M - 0.005)
            .with_leg_of_radius(-distance_m, -half, LEG_RADIUS_M + 0.005);
        add_room(&mut scene);
        scene
    };
    run_world(
        laser,
        scans,
        seed,
        |_, out| out.objects.extend_from_slice(&scene.objects),
        |_| [-distance_m, 0.0],
    )
}

/// A user standing still in a room with the feet midpoint `distance_m` behind the laser, leg
/// centres `separation_m` apart, legs of the given sections (major axes from the walking
/// direction, which points away from the laser).
pub fn run_standing_legs(
    laser: LaserSetup,
    distance_m: f64,
    separation_m: f64,
    legs: [LegSection; 2],
    scans: usize,
    seed: u64,
) -> RunFigures {
    let half = separation_m / 2.0;
    // Facing the rollator: walking direction +x.
    let scene = {
        let mut scene = Scene::new()
            .with_leg_shape(legs[0].placed(-distance_m, half, 0.0))
            .with_leg_shape(legs[1].placed(-distance_m, -half, 0.0));
        add_room(&mut scene);
        scene
    };
    run_world(
        laser,
        scans,
        seed,
        |_, out| out.objects.extend_from_slice(&scene.objects),
        |_| [-distance_m, 0.0],
    )
}

/// Leg centre spacing for a standing user with legs of mean radius `radius_m`: 0.2 m, or wider
/// for wide legs so that they do not overlap.
pub fn standing_separation(radius_m: f64) -> f64 {
    (2.0 * radius_m * 1.3 + 0.02).max(0.2)
}

//! Prints the feet-tracking accuracy on emulated, noisy scans.
//!
//! `cargo run --release -p rollator-feet-tracking --example accuracy` (lasers and gaits), or
//! `... --example accuracy -- --shapes` (legs of 35-90 mm radius, round and elliptical).

#[path = "../tests/support/mod.rs"]
mod support;

use rollator_laser_emulator::render::{LegSection, RangeNoise, ScanGeometry, WalkingUser};
use support::{
    rear_laser, run_standing, run_standing_apart, run_standing_legs, run_walking,
    standing_separation,
};

fn main() {
    if std::env::args().any(|a| a == "--shapes") {
        print_shapes();
        return;
    }
    let lasers = [
        (
            "URG-04LX",
            rear_laser(ScanGeometry::urg_04lx(), RangeNoise::URG_04LX),
        ),
        (
            "UTM-30LX",
            rear_laser(ScanGeometry::utm_30lx(), RangeNoise::UTM_30LX),
        ),
        (
            "UTM-30LX, sigma 10 mm",
            rear_laser(
                ScanGeometry::utm_30lx(),
                RangeNoise {
                    sigma_m: 0.010,
                    proportional: 0.0,
                },
            ),
        ),
    ];
    println!(
        "| laser | user | scans | mean error mm | max error mm | bias x, y mm | coasting % | no midpoint % |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (name, laser) in lasers {
        let scans_per_minute = (60.0 / laser.geometry.scan_period_s) as usize;
        for distance in [0.3, 0.5, 0.8] {
            let figures = run_standing(laser, distance, scans_per_minute / 6, 1);
            print_row(name, &format!("standing, {distance} m"), &figures);
        }
        let figures = run_standing_apart(laser, 0.5, 0.11, scans_per_minute / 6, 1);
        print_row(name, "standing, 0.5 m, legs touching", &figures);
        let typical = WalkingUser::typical();
        // Longer steps need more room: the swinging foot must not reach the rollator.
        let brisk = WalkingUser {
            speed_mps: 1.2,
            step_length_m: 0.7,
            midpoint_x_m: -0.7,
            ..typical
        };
        let narrow = WalkingUser {
            step_width_m: 0.12,
            ..typical
        };
        // Brisk steps too close to the rollator: the swinging foot comes within 0.06 m of the
        // laser, out of the region of interest, once per step.
        let crowding = WalkingUser {
            midpoint_x_m: -0.5,
            ..brisk
        };
        let users = [
            ("", typical),
            (", brisk", brisk),
            (", brisk at 0.5 m: foot leaves the region", crowding),
            (", narrow 0.12 m gait", narrow),
        ];
        for (label, user) in users {
            let figures = run_walking(laser, user, scans_per_minute, 2);
            let description = format!(
                "walking {} m/s, {} m steps{label}",
                user.speed_mps, user.step_length_m
            );
            print_row(name, &description, &figures);
        }
    }
}

/// Legs of every size and shape on the URG-04LX: the second table of `docs/simulation.md`.
fn print_shapes() {
    let laser = rear_laser(ScanGeometry::urg_04lx(), RangeNoise::URG_04LX);
    println!();
    println!(
        "| leg radius mm | axis ratio | major axis | standing 0.3 m mean/max mm | standing 0.5 m | standing 0.8 m | walking 0.8 m/s mean/max mm |"
    );
    println!("|---|---|---|---|---|---|---|");
    for radius in [0.035, 0.055, 0.07, 0.09] {
        for (ratio, orientation, label) in [
            (1.0, 0.0, "round"),
            (1.3, 0.0, "along the line of sight"),
            (1.3, std::f64::consts::FRAC_PI_2, "across"),
            (1.3, std::f64::consts::FRAC_PI_4, "diagonal"),
            (1.5, 0.0, "along"),
            (1.5, std::f64::consts::FRAC_PI_2, "across"),
        ] {
            let section = LegSection::ellipse(radius, ratio, orientation);
            let mut row = format!("| {:.0} | {ratio} | {label} |", radius * 1e3);
            for distance in [0.3, 0.5, 0.8] {
                let f = run_standing_legs(
                    laser,
                    distance,
                    standing_separation(radius),
                    [section; 2],
                    100,
                    1,
                );
                row += &format!(
                    " {:.1} / {:.1} |",
                    f.mean_error_m() * 1e3,
                    f.max_error_m() * 1e3
                );
            }
            let user = WalkingUser {
                left_leg: section,
                right_leg: section,
                step_width_m: standing_separation(radius),
                ..WalkingUser::typical()
            };
            let f = run_walking(laser, user, 300, 2);
            row += &format!(
                " {:.1} / {:.1} |",
                f.mean_error_m() * 1e3,
                f.max_error_m() * 1e3
            );
            println!("{row}");
        }
    }
}

fn print_row(laser: &str, user: &str, figures: &support::RunFigures) {
    println!(
        "| {laser} | {user} | {} | {:.1} | {:.1} | {:.1}, {:.1} | {:.1} | {:.1} |",
        figures.scans,
        figures.mean_error_m() * 1000.0,
        figures.max_error_m() * 1000.0,
        figures.bias_m()[0] * 1000.0,
        figures.bias_m()[1] * 1000.0,
        figures.coasting_share() * 100.0,
        figures.lost_share() * 100.0,
    );
}

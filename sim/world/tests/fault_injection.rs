//! Faults from a scenario's `[[fault]]` entries: the one only the in-process bus can carry (a
//! babbling node: vcan has no arbitration) is refused on SocketCAN before anything starts,
//! naming the entry. (Error frames go on vcan too: `tests/tests/vcan_robot.rs`.)

use std::path::Path;

use rollator_sim::{PolicyChoice, Scenario};
use rollator_world::run::{RunError, RunOptions, run_blocking};
use rollator_world::{BaseConfig, BusChoice, DeviceOptions};

#[test]
fn a_babbling_node_is_refused_on_socketcan_naming_the_entry() {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/faults/05-babbling-node.toml");
    let scenario = Scenario::load(&path).unwrap();
    let options = RunOptions {
        bus: BusChoice::SocketCan {
            drives: "vcan-absent0".into(),
            sensors: "vcan-absent1".into(),
        },
        runtime_dir: std::env::temp_dir(),
        devices: DeviceOptions::default(),
        progress: None,
        recordings_dir: None,
    };
    let error = run_blocking(
        &scenario,
        &BaseConfig::reference(),
        PolicyChoice::Smooth,
        &options,
    )
    .unwrap_err();
    assert!(
        matches!(error, RunError::FaultNeedsVirtualBus { index: 0, .. }),
        "{error}"
    );
    let text = error.to_string();
    assert!(
        text.starts_with("fault[0] (babbling node at 0x010 on the drive bus)"),
        "{text}"
    );
    assert!(text.contains("--bus virtual"), "{text}");
}

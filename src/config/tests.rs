//! The validation's messages: each names the file and the key.

use std::path::Path;

use super::*;

fn shipped(name: &str) -> Loaded {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(name);
    load(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// The problems of `text` (the default config edited), as `file: key: what` lines.
fn problems(text: &str) -> Vec<String> {
    let l = parse(text, Path::new("bad.toml")).unwrap_or_else(|e| panic!("{e}"));
    match validate(&l) {
        Ok(_) => Vec::new(),
        Err(list) => list.iter().map(ToString::to_string).collect(),
    }
}

/// The default controller, and a PD with gravity compensation in its place.
const ID: &str = "kind = \"inverse_dynamics\"\nkp_1_s2 = [1600.0, 1600.0]\nkd_1_s = [80.0, 80.0]";
const PDG: &str = "kind = \"pd_gravity\"\nkp_nm_rad = [400.0, 200.0]\nkd_nm_s_rad = [40.0, 20.0]";

/// The default config's text, with a PD+g controller in place of its own, and `from`
/// replaced by `to` (which must occur).
fn edited(from: &str, to: &str) -> String {
    let text = shipped("gateway.toml").text;
    assert!(text.contains(ID), "gateway.toml's controller moved");
    let text = text.replace(ID, PDG);
    assert!(text.contains(from), "gateway.toml has no {from:?}");
    text.replace(from, to)
}

fn has(list: &[String], needle: &str) -> bool {
    list.iter().any(|t| t.contains(needle))
}

#[test]
fn the_default_config_is_valid() {
    let cfg = shipped("gateway.toml");
    let c = validate(&cfg).unwrap_or_else(|e| panic!("{e:#?}"));
    assert_eq!(c.dof(), 2);
    assert_eq!(c.buses[0].interface, Interface::Sim);
    assert_eq!(c.controller.kind(), "inverse_dynamics");
    assert!(matches!(
        c.controller,
        ControllerSpec::InverseDynamics { ref kp_1_s2, .. } if kp_1_s2 == &[1600.0, 1600.0]
    ));
    assert_eq!(c.safety.collision_threshold_nm, vec![12.0, 8.0]);
    assert_eq!(
        c.roles.ft.as_ref().and_then(|f| f.body_region),
        Some(crate::safety::BodyRegion::Palm)
    );
    assert!(matches!(
        c.trajectory,
        TrajectorySpec::ViaPoints { repeat: 1, .. }
    ));
}

#[test]
fn unknown_keys_and_bad_values_are_named() {
    let cfg = shipped("gateway.toml");
    let bad = cfg
        .text
        .replace("watchdog_ms = 50.0", "watchdog_ms = nan")
        .replace("freshness_factor = 20.0", "freshness_factor = 0.5");
    let text = problems(&bad);
    assert!(
        text.iter().any(|t| t.starts_with(
            "bad.toml: joint[0] (shoulder).drive.watchdog_ms: a watchdog must be finite"
        )),
        "{text:#?}"
    );
    assert!(has(&text, "safety.freshness_factor"), "{text:#?}");
    let typo = cfg.text.replace(
        "torque_limit_nm = 50.0\nwatchdog",
        "torque_limt_nm = 50.0\nwatchdog",
    );
    let err = parse(&typo, Path::new("typo.toml")).expect_err("unknown key");
    assert!(err.to_string().starts_with("typo.toml: line "), "{err}");
    assert!(err.to_string().contains("torque_limt_nm"), "{err}");
    let zero = cfg.text.replace("watchdog_ms = 50.0", "watchdog_ms = 0.0");
    let l = parse(&zero, Path::new("zero.toml")).expect("parses");
    let list = validate(&l).expect_err("refused");
    assert!(
        list.iter().any(|e| e.key.ends_with("watchdog_ms")),
        "{list:#?}"
    );
}

#[test]
fn a_gain_key_of_another_unit_is_refused_naming_the_key_and_the_kind() {
    let text = problems(&edited(
        "kp_nm_rad = [400.0, 200.0]",
        "kp_nm_rad = [400.0, 200.0]\nkp_1_s2 = [900.0, 900.0]",
    ));
    assert!(
        has(
            &text,
            "bad.toml: controller.kp_1_s2: does not fit kind = \"pd_gravity\", whose gains are kp_nm_rad, kd_nm_s_rad"
        ),
        "{text:#?}"
    );
    let id = edited("kind = \"pd_gravity\"", "kind = \"inverse_dynamics\"");
    let text = problems(&id);
    assert!(
        has(
            &text,
            "controller.kp_nm_rad: does not fit kind = \"inverse_dynamics\""
        ),
        "{text:#?}"
    );
    assert!(
        has(
            &text,
            "controller.kp_1_s2: is needed for kind = \"inverse_dynamics\""
        ),
        "{text:#?}"
    );
}

#[test]
fn the_old_gain_names_are_refused_naming_the_new_key() {
    let text = problems(&edited(
        "kp_nm_rad = [400.0, 200.0]\nkd_nm_s_rad = [40.0, 20.0]",
        "kp = [400.0, 200.0]\nkd_nm_s_rad = [40.0, 20.0]\ndrive_kp = [1.0, 1.0]\ndrive_kd = [0.1, 0.1]",
    ));
    for (old, new) in [
        ("kp", "kp_nm_rad"),
        ("drive_kp", "drive_kp_nm_rad"),
        ("drive_kd", "drive_kd_nm_s_rad"),
    ] {
        assert!(
            has(
                &text,
                &format!(
                    "bad.toml: controller.{old}: renamed (units in the key name): use controller.{new}"
                )
            ),
            "{old}: {text:#?}"
        );
    }
    let id = edited(
        "kind = \"pd_gravity\"\nkp_nm_rad = [400.0, 200.0]\nkd_nm_s_rad = [40.0, 20.0]",
        "kind = \"inverse_dynamics\"\nkp = [900.0, 900.0]\nkd = [60.0, 60.0]",
    );
    let text = problems(&id);
    assert!(
        has(
            &text,
            "controller.kp: renamed (units in the key name): use controller.kp_1_s2"
        ),
        "{text:#?}"
    );
    assert!(
        has(
            &text,
            "controller.kd: renamed (units in the key name): use controller.kd_1_s"
        ),
        "{text:#?}"
    );
}

#[test]
fn a_value_set_in_two_sections_is_refused_naming_both_keys_unless_equal() {
    let both = |from: &str, to: &str| problems(&edited(from, to));
    let text = both(
        "[safety.supervisor]\n",
        "[safety.supervisor]\nreduced_speed_m_s = 0.2\n",
    );
    assert!(
        has(
            &text,
            "bad.toml: safety.reduced_speed_m_s: 0.25 conflicts with safety.supervisor.reduced_speed_m_s = 0.2"
        ),
        "{text:#?}"
    );
    let text = both(
        "[safety.supervisor]\n",
        "[safety.supervisor]\ncollision_threshold_nm = [10.0, 8.0]\n",
    );
    assert!(
        has(
            &text,
            "safety.collision_threshold_nm: [12.0, 8.0] conflicts with safety.supervisor.collision_threshold_nm = [10.0, 8.0]"
        ),
        "{text:#?}"
    );
    // (The shipped config sets a body region, no cap: add one.)
    let capped = |from: &str, to: &str| {
        problems(&edited(from, to).replacen(
            "body_region = \"palm\"\n",
            "body_region = \"palm\"\nforce_limit_n = 140.0\n",
            1,
        ))
    };
    let text = capped(
        "[safety.supervisor]\n",
        "[safety.supervisor]\ncontact_force_limit_n = 130.0\n",
    );
    assert!(
        has(
            &text,
            "ft.force_limit_n: 140.0 conflicts with safety.supervisor.contact_force_limit_n = 130.0"
        ),
        "{text:#?}"
    );
    // Equal values in both places are one value.
    let same = capped(
        "[safety.supervisor]\n",
        "[safety.supervisor]\nreduced_speed_m_s = 0.25\ncontact_force_limit_n = 140.0\n",
    );
    assert!(same.is_empty(), "{same:#?}");
    // Set in one place only: that value is used.
    let only = edited(
        "reduced_speed_m_s = 0.25             # book §11.1: 250 mm/s with a person near\n",
        "",
    )
    .replace(
        "[safety.supervisor]\n",
        "[safety.supervisor]\nreduced_speed_m_s = 0.2\n",
    );
    let l = parse(&only, Path::new("only.toml")).expect("parses");
    let c = validate(&l).unwrap_or_else(|e| panic!("{e:#?}"));
    assert_eq!(c.safety.reduced_speed_m_s, 0.2);
}

#[test]
fn capacities_are_checked_with_the_count_and_the_limit() {
    use crate::joints::MAX_JOINTS;
    use crate::safety::{MAX_BUSES, MAX_STREAMS};
    let base = shipped("gateway.toml");
    let messages = |l: &Loaded| -> Vec<String> {
        validate(l)
            .err()
            .unwrap_or_default()
            .iter()
            .map(ToString::to_string)
            .collect()
    };

    // 11 joints with a torque sensor each: 33 streams of the joints alone.
    let mut l = base.clone();
    let j = l.file.joints[0].clone();
    l.file.joints = (0..11)
        .map(|i| {
            let mut j = j.clone();
            j.name = format!("j{i}");
            j
        })
        .collect();
    let streams = validate::input_streams(&l.file);
    assert!(streams > MAX_STREAMS, "{streams}");
    let text = messages(&l);
    assert!(
        has(
            &text,
            &format!("(input streams): the config has {streams} input streams")
        ) && has(&text, &format!("watches at most {MAX_STREAMS}")),
        "{text:#?}"
    );

    let mut l = base.clone();
    l.file.joints = (0..=MAX_JOINTS).map(|_| j.clone()).collect();
    let text = messages(&l);
    assert!(
        has(
            &text,
            &format!("joint: 1 to {MAX_JOINTS} joints, not {}", MAX_JOINTS + 1)
        ),
        "{text:#?}"
    );

    let mut l = base.clone();
    let b = l.file.buses[0].clone();
    l.file.buses.extend((1..=MAX_BUSES).map(|i| {
        let mut b = b.clone();
        b.name = format!("extra{i}");
        b
    }));
    let text = messages(&l);
    assert!(
        has(
            &text,
            &format!(
                "bus: {} [[bus]] sections; the gateway supports at most {MAX_BUSES}",
                MAX_BUSES + 1
            )
        ),
        "{text:#?}"
    );
}

#[test]
fn the_stream_count_is_the_device_layers() {
    let l = shipped("gateway.toml");
    let db = l.database().expect("dbc");
    let dev = crate::devices::DeviceLayer::new(&l.file.roles(), &db).expect("devices");
    assert_eq!(validate::input_streams(&l.file), dev.streams().count());
    let l = shipped("examples/arm6-fd.toml");
    let db = l.database().expect("dbc");
    let dev = crate::devices::DeviceLayer::new(&l.file.roles(), &db).expect("devices");
    assert_eq!(validate::input_streams(&l.file), dev.streams().count());
}

#[test]
fn hold_refuses_the_keys_it_does_not_use_and_trapezoid_is_two_via_points() {
    let hold = edited("kind = \"via_points\"", "kind = \"hold\"");
    let text = problems(&hold);
    for key in [
        "points_rad",
        "times_s",
        "blend_acceleration_rad_s2",
        "repeat",
    ] {
        assert!(
            has(
                &text,
                &format!("trajectory.{key}: is not used by kind = \"hold\"")
            ),
            "{key}: {text:#?}"
        );
    }
    let trap = edited("kind = \"via_points\"", "kind = \"trapezoid\"");
    let text = problems(&trap);
    assert!(
        has(
            &text,
            "trajectory.points_rad: kind = \"trapezoid\" goes from a start to an end: 2 points, not 5"
        ),
        "{text:#?}"
    );
}

#[test]
fn an_unknown_supervisor_key_is_refused_with_its_line() {
    let typo = edited(
        "[safety.supervisor]\n",
        "[safety.supervisor]\nreduced_sped_m_s = 0.2\n",
    );
    let err = parse(&typo, Path::new("typo.toml")).expect_err("unknown key");
    assert!(err.to_string().starts_with("typo.toml: line "), "{err}");
    assert!(err.to_string().contains("reduced_sped_m_s"), "{err}");
}

#[test]
fn an_imu_filter_and_check_are_validated_naming_the_key() {
    // The gateway runs `[imu.filter]` and `[imu.check]` (gateway/imu.rs): good values pass,
    // bad ones are refused naming the key.
    let with_filter = edited(
        "position_m = [0.5, 0.0, 0.0]\n",
        "position_m = [0.5, 0.0, 0.0]\nfilter = { kp = 1.0, ki = 0.0 }\n",
    );
    assert!(problems(&with_filter).is_empty());
    let bad = edited(
        "position_m = [0.5, 0.0, 0.0]\n",
        "position_m = [0.5, 0.0, 0.0]\nfilter = { kp = -1.0 }\ncheck = { tilt_rad = 0.0 }\n",
    );
    let text = problems(&bad);
    assert!(
        has(&text, "imu.filter.kp: must be finite and >= 0"),
        "{text:#?}"
    );
    assert!(
        has(&text, "imu.check.tilt_rad: must be finite and > 0"),
        "{text:#?}"
    );
    let base = edited("link = 2\n", "link = 0\n");
    assert!(has(
        &problems(&base),
        "imu.link: must name a link 1..=2, not 0"
    ));
    assert!(problems(&shipped("gateway.toml").text).is_empty());
}

/// The default config's text without its `[sim]` table (and its comment).
fn without_sim_table() -> String {
    let text = shipped("gateway.toml").text;
    let (before, _) = text
        .split_once("# ---- the built-in simulated robot")
        .expect("gateway.toml has a [sim] table at the end");
    before.to_string()
}

fn validated(text: &str) -> Config {
    let l = parse(text, Path::new("sim.toml")).unwrap_or_else(|e| panic!("{e}"));
    validate(&l).unwrap_or_else(|e| panic!("{e:#?}"))
}

#[test]
fn without_a_sim_table_the_robot_starts_as_it_always_did() {
    let c = validated(&without_sim_table());
    assert_eq!(c.sim.seed, 1);
    assert_eq!(c.sim.seed_or(None), 1);
    assert_eq!(c.sim.seed_or(Some(9)), 9, "--seed overrides the table");
    let first = c.file.trajectory.points_rad[0].clone();
    assert_eq!(
        c.sim.options,
        crate::sim::SimOptions {
            q0_rad: Some(first),
            ..crate::sim::SimOptions::default()
        }
    );
    // The shipped table spells out the defaults: the same setup.
    assert_eq!(validated(&shipped("gateway.toml").text).sim, c.sim);
    // `hold` has no first point: q = 0, as before.
    let hold = without_sim_table()
        .replace("kind = \"via_points\"", "kind = \"hold\"")
        .replace("repeat = 1\n", "");
    let hold: String = hold
        .lines()
        .filter(|l| !l.starts_with("points_rad") && !l.starts_with("times_s"))
        .filter(|l| !l.starts_with("blend_acceleration_rad_s2"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_eq!(validated(&hold).sim.options.q0_rad, None);
}

#[test]
fn the_sim_table_sets_the_start_pose_seed_noise_rate_and_far_distance() {
    let text = format!(
        "{}[sim]\nstart_rad = [0.25, -1.5]\nseed = 42\nnoise_scale = 0.0\nphysics_hz = 8000.0\n\
         far_distance_m = 3.5\n",
        without_sim_table()
    );
    let c = validated(&text);
    assert_eq!(c.sim.seed, 42);
    assert_eq!(
        c.sim.options,
        crate::sim::SimOptions {
            physics_hz: 8000.0,
            q0_rad: Some(vec![0.25, -1.5]),
            noise_scale: 0.0,
            far_distance_m: 3.5,
            base_tilt_rad: [0.0, 0.0],
        }
    );
}

#[test]
fn a_bad_sim_table_is_refused_naming_the_key() {
    let with = |table: &str| problems(&format!("{}[sim]\n{table}\n", without_sim_table()));
    for (table, expected) in [
        (
            "start_rad = [0.1, 0.2, 0.3]",
            "bad.toml: sim.start_rad: expected 2 values (one per joint), got 3",
        ),
        (
            "start_rad = [-2.61, 0.0]",
            "bad.toml: sim.start_rad[0] (shoulder): -2.61 rad is outside the joint's soft \
             position limits [-2.6, 2.6] rad",
        ),
        (
            "start_rad = [0.0, inf]",
            "bad.toml: sim.start_rad[1] (elbow): must be finite, not inf",
        ),
        (
            "seed = -1",
            "bad.toml: sim.seed: a seed is 0 to 9223372036854775807, not -1",
        ),
        (
            "noise_scale = nan",
            "bad.toml: sim.noise_scale: must be finite and ≥ 0",
        ),
        (
            "physics_hz = 200000.0",
            "bad.toml: sim.physics_hz: must be in [1000, 100000] Hz",
        ),
        (
            "far_distance_m = -1.0",
            "bad.toml: sim.far_distance_m: must be finite and ≥ 0 m",
        ),
        (
            "base_tilt_rad = [0.1, 0.0]",
            "bad.toml: sim.base_tilt_rad: a tilted base needs a URDF model",
        ),
    ] {
        let list = with(table);
        assert!(has(&list, expected), "{table}: {list:#?}");
        assert_eq!(list.len(), 1, "{table}: {list:#?}");
    }
    // A key that is accepted is used: no [distance] sensor, no far distance.
    let no_distance = without_sim_table().replace("[distance]", "[unused_distance]");
    let (before, after) = no_distance
        .split_once("[unused_distance]")
        .expect("distance");
    let after = after.split_once("\n\n").map_or("", |(_, rest)| rest);
    let text = format!("{before}{after}[sim]\nfar_distance_m = 2.0\n");
    assert!(
        has(
            &problems(&text),
            "bad.toml: sim.far_distance_m: the config has no [distance] sensor for it to set"
        ),
        "{:#?}",
        problems(&text)
    );
    // A misspelt key is refused with its line.
    let typo = format!("{}[sim]\nsed = 3\n", without_sim_table());
    let err = parse(&typo, Path::new("typo.toml")).expect_err("unknown key");
    assert!(err.to_string().starts_with("typo.toml: line "), "{err}");
    assert!(err.to_string().contains("sed"), "{err}");
}

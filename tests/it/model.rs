//! Robot models: the URDF chain against Pinocchio, and the `cangate model` command body.

use std::path::{Path, PathBuf};

use cangate::app::model::{ModelArgs, run, run_to};
use cangate::model::{ChainModel, RobotModel};
use nalgebra::{DMatrix, Matrix6xX};
use serde_json::Value;

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(rel)
}

pub(crate) fn vecf(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

pub(crate) fn matf(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().expect("array").iter().map(vecf).collect()
}

fn assert_close(what: &str, got: f64, want: f64, tol: f64) {
    assert!(
        (got - want).abs() <= tol * (1.0 + want.abs()),
        "{what}: got {got}, pinocchio {want}"
    );
}

/// Pinocchio (tests/fixtures/pinocchio/gen.py) and our chain agree on arm6.urdf.
#[test]
fn arm6_matches_pinocchio() {
    compare_with_pinocchio("arm6", "tool0", 6);
}

/// The same for the 7-joint arm.
#[test]
fn arm7_matches_pinocchio() {
    compare_with_pinocchio("arm7", "flange", 7);
}

fn compare_with_pinocchio(name: &str, tool: &str, dof: usize) {
    let text =
        std::fs::read_to_string(fixture(&format!("pinocchio/{name}.json"))).expect("fixture");
    let doc: Value = serde_json::from_str(&text).expect("json");
    let m = ChainModel::from_urdf_file(&fixture(&format!("urdf/{name}.urdf")), Some(tool))
        .expect("urdf");
    let n = m.dof();
    assert_eq!(n, dof);
    let states = doc["states"].as_array().expect("states");
    assert!(states.len() >= 3);
    let tol = 1e-9;
    for (k, s) in states.iter().enumerate() {
        let (q, qd, qdd) = (vecf(&s["q"]), vecf(&s["qd"]), vecf(&s["qdd"]));
        let pose = m.forward_kinematics(&q).expect("fk").to_homogeneous();
        for (i, row) in matf(&s["tool_pose"]).iter().enumerate() {
            for (j, want) in row.iter().enumerate() {
                assert_close(
                    &format!("state {k} pose[{i}][{j}]"),
                    pose[(i, j)],
                    *want,
                    tol,
                );
            }
        }
        let mut jac = Matrix6xX::zeros(n);
        m.jacobian(&q, &mut jac).expect("jac");
        for (i, row) in matf(&s["jacobian"]).iter().enumerate() {
            for (j, want) in row.iter().enumerate() {
                assert_close(&format!("state {k} J[{i}][{j}]"), jac[(i, j)], *want, tol);
            }
        }
        let mut g = vec![0.0; n];
        m.gravity(&q, &mut g).expect("g");
        for (i, want) in vecf(&s["gravity"]).iter().enumerate() {
            assert_close(&format!("state {k} g[{i}]"), g[i], *want, tol);
        }
        let mut b = DMatrix::zeros(n, n);
        m.mass_matrix(&q, &mut b).expect("B");
        for (i, row) in matf(&s["mass_matrix"]).iter().enumerate() {
            for (j, want) in row.iter().enumerate() {
                assert_close(&format!("state {k} B[{i}][{j}]"), b[(i, j)], *want, tol);
            }
        }
        let mut tau = vec![0.0; n];
        m.inverse_dynamics(&q, &qd, &qdd, &mut tau).expect("tau");
        for (i, want) in vecf(&s["tau"]).iter().enumerate() {
            assert_close(&format!("state {k} tau[{i}]"), tau[i], *want, tol);
        }
    }
}

fn args_config(q: &[f64]) -> ModelArgs {
    ModelArgs {
        config: Some(fixture("model/two_link.toml")),
        q: q.to_vec(),
        json: true,
        ..Default::default()
    }
}

fn run_json(args: &ModelArgs) -> Value {
    let mut out = Vec::new();
    let code = run_to(args, &mut out).expect("run");
    assert_eq!(code, 0);
    serde_json::from_slice(&out).expect("json output")
}

#[test]
fn model_command_two_link_json_matches_book_vectors() {
    let d = std::f64::consts::PI / 180.0;
    let mut args = args_config(&[30.0 * d, 60.0 * d]);
    args.qd = Some(vec![1.0, 2.0]);
    args.qdd = Some(vec![0.5, -1.0]);
    let v = run_json(&args);
    let keys: Vec<&str> = v
        .as_object()
        .expect("object")
        .keys()
        .map(|k| k.as_str())
        .collect();
    let mut sorted = keys.clone();
    sorted.sort_unstable();
    assert_eq!(
        sorted,
        [
            "gravity",
            "jacobian",
            "locked",
            "mass_matrix",
            "tau",
            "tau_friction",
            "tool_pose"
        ]
    );
    let pose = matf(&v["tool_pose"]);
    assert_eq!(pose.len(), 4);
    assert!((pose[0][3] - 0.866025).abs() < 1e-6 && (pose[1][3] - 1.5).abs() < 1e-12);
    assert_eq!(pose[3], vec![0.0, 0.0, 0.0, 1.0]);
    let jac = matf(&v["jacobian"]);
    assert_eq!((jac.len(), jac[0].len()), (6, 2));
    assert!((jac[0][0] + 1.5).abs() < 1e-12 && (jac[5][1] - 1.0).abs() < 1e-12);
    let g = vecf(&v["gravity"]);
    assert!((g[0] - 12.743564).abs() < 1e-6 && g[1].abs() < 1e-12);
    let b = matf(&v["mass_matrix"]);
    let want = [[2.0, 0.5], [0.5, 0.25]];
    for (row, wrow) in b.iter().zip(want) {
        for (x, w) in row.iter().zip(wrow) {
            assert!((x - w).abs() < 1e-12, "B = {b:?}");
        }
    }
    let tau = vecf(&v["tau"]);
    assert!((tau[0] - 9.779462).abs() < 1e-6 && (tau[1] - 0.433013).abs() < 1e-6);
}

#[test]
fn model_command_urdf_and_plain_output() {
    let args = ModelArgs {
        urdf: Some(fixture("urdf/arm6.urdf")),
        q: vec![0.1, -0.5, 0.3, 0.0, 1.0, -0.2],
        tool: Some("link6".to_string()),
        json: false,
        ..Default::default()
    };
    let mut out = Vec::new();
    assert_eq!(run_to(&args, &mut out).expect("run"), 0);
    let text = String::from_utf8(out).expect("utf8");
    assert!(
        text.contains("shoulder_pan") && text.contains("mass matrix"),
        "{text}"
    );
    let v = run_json(&ModelArgs {
        json: true,
        ..args.clone()
    });
    assert_eq!(matf(&v["jacobian"])[0].len(), 6);
    assert_eq!(matf(&v["mass_matrix"]).len(), 6);
    // run() (stdout) reports usage errors the same way; a failing call prints nothing.
    let e = run(&ModelArgs {
        q: vec![0.0; 5],
        ..args
    })
    .expect_err("wrong length");
    assert!(e.to_string().contains("--q"));
}

#[test]
fn model_command_config_with_urdf_kind_resolves_relative_path() {
    let dir = std::env::temp_dir().join(format!("cangate-model-it-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    std::fs::copy(fixture("urdf/arm6.urdf"), dir.join("arm.urdf")).expect("copy");
    let cfg = dir.join("gw.toml");
    std::fs::write(
        &cfg,
        "[bus]\nname = \"sim\"\n\n[model]\nkind = \"urdf\"\npath = \"arm.urdf\"\ntool = \"link5\"\n",
    )
    .expect("write");
    let v = run_json(&ModelArgs {
        config: Some(cfg.clone()),
        q: vec![0.0; 5],
        json: true,
        ..Default::default()
    });
    // Tool on link 5: the chain ends there, the last joint is a side branch, locked at 0.
    let jac = matf(&v["jacobian"]);
    assert!(jac.iter().all(|row| row.len() == 5));
    assert_eq!(v["locked"][0]["joint"], "wrist_3");
    assert_eq!(v["locked"][0]["off_link"], "link5");
    std::fs::remove_dir_all(&dir).ok();
}

fn err_text(args: &ModelArgs) -> String {
    match run_to(args, &mut Vec::new()) {
        Ok(c) => format!("unexpected success {c}"),
        Err(e) => format!("{e:#}"),
    }
}

#[test]
fn model_command_usage_errors_name_flag_or_file() {
    let e = err_text(&args_config(&[0.0, 0.0, 0.0]));
    assert!(e.contains("--q") && e.contains("expected 2"), "{e}");
    let mut a = args_config(&[0.0, 0.0]);
    a.qd = Some(vec![1.0]);
    assert!(err_text(&a).contains("--qd"));
    a.qd = None;
    a.qdd = Some(vec![f64::NAN, 0.0]);
    assert!(err_text(&a).contains("--qdd"));
    let e = err_text(&ModelArgs {
        config: Some(fixture("model/nope.toml")),
        q: vec![0.0, 0.0],
        ..Default::default()
    });
    assert!(e.contains("--config") && e.contains("nope.toml"), "{e}");
    let e = err_text(&ModelArgs {
        urdf: Some(fixture("urdf/missing.urdf")),
        q: vec![0.0],
        ..Default::default()
    });
    assert!(e.contains("--urdf") && e.contains("missing.urdf"), "{e}");
    // Neither flag: the built-in default config, the checkout's config/gateway.toml.
    let default = run_json(&ModelArgs {
        q: vec![0.5, 1.0],
        json: true,
        ..Default::default()
    });
    let checkout = ModelArgs {
        config: Some(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/gateway.toml")),
        ..args_config(&[0.5, 1.0])
    };
    assert_eq!(default, run_json(&checkout));
    let mut both = args_config(&[0.0, 0.0]);
    both.urdf = Some(fixture("urdf/arm6.urdf"));
    assert!(err_text(&both).contains("exactly one"));
    let mut tool = args_config(&[0.0, 0.0]);
    tool.tool = Some("x".into());
    assert!(err_text(&tool).contains("--tool"));
    // Unknown field in the [model] table: the error names file and field.
    let dir = std::env::temp_dir().join(format!("cangate-model-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let cfg = dir.join("bad.toml");
    std::fs::write(
        &cfg,
        "[model]\nkind = \"two_link\"\nl1_m = 1.0\nl2_m = 1.0\nm1_kg = 1.0\nm2_kg = 1.0\nr1_m = 0.5\nr2_m = 0.5\nmass_kg = 2.0\n",
    )
    .expect("write");
    let e = err_text(&ModelArgs {
        config: Some(cfg.clone()),
        q: vec![0.0, 0.0],
        ..Default::default()
    });
    assert!(e.contains("bad.toml") && e.contains("mass_kg"), "{e}");
    std::fs::write(
        &cfg,
        "[model]\nkind = \"two_link\"\nl1_m = -1.0\nl2_m = 1.0\nm1_kg = 1.0\nm2_kg = 1.0\nr1_m = 0.5\nr2_m = 0.5\n",
    )
    .expect("write");
    let e = err_text(&ModelArgs {
        config: Some(cfg),
        q: vec![0.0, 0.0],
        ..Default::default()
    });
    assert!(e.contains("l1_m"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn model_args_parse_with_clap() {
    use clap::Parser;
    #[derive(Parser, Debug)]
    struct Cli {
        #[command(flatten)]
        m: ModelArgs,
    }
    let c =
        Cli::try_parse_from(["x", "--urdf", "a.urdf", "--q", "-0.5,1,2", "--json"]).expect("parse");
    assert_eq!(c.m.q, vec![-0.5, 1.0, 2.0]);
    // Neither --urdf nor --config: the built-in default config.
    let c = Cli::try_parse_from(["x", "--q", "1"]).expect("parse");
    assert!(c.m.config.is_none() && c.m.urdf.is_none());
    assert!(Cli::try_parse_from(["x", "--urdf", "a", "--config", "b", "--q", "1"]).is_err());
}

/// The shipped 6-joint example's `[model]` carries its armature (I_rotor N²) into the model
/// that `run` gives the gateway and the simulated robot; both armature forms at once, or a
/// wrong length, are refused naming the key.
#[test]
fn shipped_arm6_model_carries_its_armature() {
    let path = fixture("../../config/examples/arm6-fd.toml");
    let loaded = cangate::config::load(&path).expect("config");
    let with = loaded.file.model.build(loaded.base_dir()).expect("model");
    let without =
        ChainModel::from_urdf_file(&fixture("urdf/arm6.urdf"), Some("tool0")).expect("urdf");
    let q = [0.3, -1.2, 0.8, -1.5, 0.4, 0.2];
    let (mut b1, mut b0) = (DMatrix::zeros(6, 6), DMatrix::zeros(6, 6));
    with.mass_matrix(&q, &mut b1).expect("B");
    without.mass_matrix(&q, &mut b0).expect("B");
    let want = [0.4, 0.4, 0.3, 0.1, 0.1, 0.1];
    for i in 0..6 {
        for j in 0..6 {
            let d = b1[(i, j)] - b0[(i, j)];
            let w = if i == j { want[i] } else { 0.0 };
            assert!((d - w).abs() < 1e-12, "B[{i}][{j}] grew by {d}");
        }
    }
    let text = std::fs::read_to_string(&path).expect("read");
    for (extra, key) in [
        (
            "armature_kg_m2 = [0.1, 0.1, 0.1, 0.1, 0.1, 0.1]\n",
            "armature_kg_m2",
        ),
        ("", "gear_ratio"),
    ] {
        let edited = match extra {
            "" => text.replace(
                "gear_ratio = [100.0, 100.0, 100.0, 100.0, 100.0, 100.0]\n",
                "gear_ratio = [100.0]\n",
            ),
            _ => text.replace(
                "tool_link = \"tool0\"\n",
                &format!("tool_link = \"tool0\"\n{extra}"),
            ),
        };
        assert_ne!(edited, text);
        let loaded = cangate::config::parse(&edited, &path).expect("parses");
        let e = loaded
            .file
            .model
            .build(loaded.base_dir())
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains(key), "{e}");
    }
}

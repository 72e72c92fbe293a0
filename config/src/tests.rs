use std::path::PathBuf;

use super::*;

fn example(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(name)
}

#[test]
fn example_files_parse_and_equal_the_defaults() {
    // The examples document the defaults, so they must say exactly what the code does.
    assert_eq!(
        load::<DaemonConfig>(&example("daemon.toml")).expect("daemon.toml"),
        DaemonConfig::default()
    );
    assert_eq!(
        load::<SimConfig>(&example("sim.toml")).expect("sim.toml"),
        SimConfig::default()
    );
    assert_eq!(
        load::<TrainerConfig>(&example("trainer.toml")).expect("trainer.toml"),
        TrainerConfig::default()
    );
    assert_eq!(
        load::<ClientConfig>(&example("client.toml")).expect("client.toml"),
        ClientConfig::default()
    );
    assert_eq!(
        load::<Ros2Config>(&example("ros2.toml")).expect("ros2.toml"),
        Ros2Config::default()
    );
}

fn round_trip<T: Config + PartialEq + std::fmt::Debug>() {
    let text = to_toml(&T::default());
    let back: T = parse(&text, "<printed>").unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert_eq!(back, T::default());
    // An empty file is the defaults too.
    assert_eq!(parse::<T>("", "<empty>").expect("empty"), T::default());
}

#[test]
fn printed_configuration_parses_back() {
    round_trip::<DaemonConfig>();
    round_trip::<SimConfig>();
    round_trip::<TrainerConfig>();
    round_trip::<ClientConfig>();
    round_trip::<Ros2Config>();
}

#[test]
fn an_unknown_key_names_file_line_column_and_key() {
    let text = "[servo]\nmax_linear_speed = 0.01\nmax_speed = 3\n";
    let e = parse::<DaemonConfig>(text, "d.toml").expect_err("unknown key");
    assert_eq!(e.kind, ErrorKind::Syntax);
    assert_eq!((e.line, e.column), (3, 1), "{e}");
    assert_eq!(e.key.as_deref(), Some("servo.max_speed"));
    assert!(
        e.message.contains("max_speed") && e.message.contains("max_linear_speed"),
        "{e}"
    );
    assert!(
        e.to_string().starts_with("d.toml:3:1: servo.max_speed: "),
        "{e}"
    );
}

#[test]
fn an_unknown_section_is_refused() {
    let e =
        parse::<ClientConfig>("[ipcc]\nprefix = \"x\"\n", "c.toml").expect_err("unknown section");
    assert_eq!(e.line, 1, "{e}");
    assert!(e.message.contains("ipcc"), "{e}");
}

#[test]
fn a_wrong_type_names_the_key() {
    let text = "[realtime]\npriority = \"high\"\n";
    let e = parse::<DaemonConfig>(text, "d.toml").expect_err("wrong type");
    assert_eq!(e.kind, ErrorKind::Syntax);
    assert_eq!((e.line, e.column), (2, 12), "{e}");
    assert_eq!(e.key.as_deref(), Some("realtime.priority"));
}

#[test]
fn an_out_of_range_value_names_key_position_and_range() {
    let text = "[servo]\n  max_linear_speed = 5.0\n";
    let e = parse::<DaemonConfig>(text, "d.toml").expect_err("range");
    assert_eq!(e.kind, ErrorKind::Range);
    assert_eq!(e.key.as_deref(), Some("servo.max_linear_speed"));
    assert_eq!((e.line, e.column), (2, 22), "{e}");
    assert!(e.message.contains("0 < value <= 1 (m/s)"), "{e}");

    let text = "[training.weights]\nmds = -1.0\n";
    let e = parse::<TrainerConfig>(text, "t.toml").expect_err("range");
    assert_eq!(e.key.as_deref(), Some("training.weights.mds"));
    assert_eq!((e.line, e.column), (2, 7), "{e}");

    // Dotted keys and inline tables locate too.
    let text = "handle = { radius = 0.5 }\n";
    let e = parse::<SimConfig>(text, "s.toml").expect_err("range");
    assert_eq!(e.key.as_deref(), Some("handle.radius"));
    assert_eq!((e.line, e.column), (1, 21), "{e}");
}

#[test]
fn cross_field_rules_are_checked() {
    let e = parse::<SimConfig>("[skin]\noffset_min = 3000\noffset_max = 2500\n", "s")
        .expect_err("order");
    assert_eq!(e.key.as_deref(), Some("skin.offset_max"));
    assert_eq!(e.line, 3);
    let e = parse::<SimConfig>("[handle]\naxis = [0.0, 0.0, 1.0]\n", "s").expect_err("vertical");
    assert_eq!(e.key.as_deref(), Some("handle.axis"));
    let e = parse::<TrainerConfig>("[data]\nsplit = [0.5, 0.2, 0.2]\n", "t").expect_err("sum");
    assert_eq!(e.key.as_deref(), Some("data.split"));
    let e = parse::<TrainerConfig>("[training]\ndynamics = \"LL\"\n", "t").expect_err("NJ on LL");
    assert_eq!(e.key.as_deref(), Some("training.inverse_dynamics"));
    // The violated key is absent from the file: the error says the value is a default.
    assert_eq!(e.line, 0);
    assert!(e.message.contains("default"), "{e}");
    assert!(
        parse::<TrainerConfig>(
            "[training]\ndynamics = \"LL\"\ninverse_dynamics = \"LL\"\n",
            "t"
        )
        .is_ok()
    );
    let e = parse::<TrainerConfig>("[data]\nstep_samples = [31, 64]\n", "t").expect_err("too long");
    assert_eq!(e.key.as_deref(), Some("data.step_samples"));
    let e = parse::<DaemonConfig>("[ipc]\nprefix = \"/bad\"\n", "d").expect_err("prefix");
    assert_eq!(e.key.as_deref(), Some("ipc.prefix"));
}

#[test]
fn not_toml_is_a_syntax_error_with_a_position() {
    let e = parse::<DaemonConfig>("[servo\nmax_linear_speed = 1\n", "d.toml").expect_err("syntax");
    assert_eq!(e.kind, ErrorKind::Syntax);
    assert_eq!(e.line, 1);
}

#[test]
fn a_missing_file_names_the_file() {
    let e =
        load::<DaemonConfig>(std::path::Path::new("/nonexistent/tactiled.toml")).expect_err("io");
    assert_eq!(e.kind, ErrorKind::Io);
    assert!(
        e.to_string().starts_with("/nonexistent/tactiled.toml: "),
        "{e}"
    );
}

#[test]
fn an_explicit_path_comes_first() {
    let p = example("client.toml");
    let (cfg, source) = resolve::<ClientConfig>(Some(&p)).expect("loads");
    assert_eq!(cfg, ClientConfig::default());
    assert_eq!(
        source,
        Source::File {
            path: p,
            chosen_by: "--config".into()
        }
    );
}

#[test]
fn servo_section_maps_to_core_params() {
    let cfg = DaemonConfig::default();
    let p = cfg.servo.params(0.01, cfg.model.inverse_dynamics);
    assert_eq!(p.tuning.max_linear_speed, cfg.servo.tuning.max_linear_speed);
}

#[test]
fn a_wrong_type_in_the_embedded_servo_tuning_names_its_key_and_line() {
    // `[servo]` embeds the core's `ServoTuning` (`#[serde(flatten)]`): its errors still name
    // the key and its line, like those of the section's own keys.
    let text = "[servo]\ncalibration_samples = 10\nmax_angular_speed = \"fast\"\n";
    let e = parse::<DaemonConfig>(text, "d.toml").expect_err("a string speed");
    assert_eq!(e.key.as_deref(), Some("servo.max_angular_speed"), "{e}");
    assert_eq!(e.line, 3, "{e}");
    let text = "[servo]\ncalibration_samples = \"many\"\n";
    let e = parse::<DaemonConfig>(text, "d.toml").expect_err("a string count");
    assert_eq!(e.key.as_deref(), Some("servo.calibration_samples"), "{e}");
    assert_eq!(e.line, 2, "{e}");
}

#[test]
fn wait_modes_have_one_name_in_files_and_on_the_command_line() {
    for mode in WaitMode::ALL {
        let text = format!("[realtime]\nwait = \"{}\"\n", mode.as_str());
        let cfg: DaemonConfig = parse(&text, "daemon.toml").expect("parses");
        assert_eq!(cfg.realtime.wait, mode);
        assert_eq!(mode.as_str().parse::<WaitMode>(), Ok(mode));
    }
    let err =
        parse::<DaemonConfig>("[realtime]\nwait = \"sleepy\"\n", "d.toml").expect_err("refused");
    let text = err.to_string();
    assert!(text.contains("d.toml") && text.contains("wait"), "{text}");
    let err = "sleepy".parse::<WaitMode>().expect_err("refused");
    assert!(err.contains("event, predictive, hybrid, spin"), "{err}");
}

#[test]
fn the_servo_keys_a_file_sets_win_over_a_models_derived_settings() {
    use tactile_core::model::ServoFromData;
    let derived = ServoFromData {
        action_scale: [1.0, 0.1, 0.1, 1.0, 0.3, 0.2],
        source: "test".into(),
    };
    let plain: DaemonConfig = parse("[servo]\ndeadband = 0.03\n", "t.toml").expect("valid");
    assert_eq!(plain.servo.set_by_file, vec!["deadband".to_owned()]);
    let (p, source) = plain.servo.params_for(0.01, None, Some(&derived));
    assert_eq!(source, SettingSource::Model);
    assert_eq!(p.tuning.action_scale, derived.action_scale);
    assert!((p.tuning.deadband - 0.03).abs() < 1e-12);
    let (p, source) = plain.servo.params_for(0.01, None, None);
    assert_eq!(source, SettingSource::Default);
    assert_eq!(
        p.tuning.action_scale,
        ServoSection::default().tuning.action_scale
    );
    let set: DaemonConfig =
        parse("[servo]\naction_scale = [1, 1, 1, 1, 1, 1]\n", "t.toml").expect("valid");
    let (p, source) = set.servo.params_for(0.01, None, Some(&derived));
    assert_eq!(source, SettingSource::Configuration);
    assert_eq!(p.tuning.action_scale, [1.0; 6]);
}

#[test]
fn every_built_in_condition_applies_and_only_sets_the_skin() {
    use crate::condition::{BUILT_IN, Condition};
    let base = SimConfig::default();
    for (name, _) in BUILT_IN {
        let c = Condition::load(name).expect(name);
        assert!(!c.description.is_empty(), "{name}: a description");
        let cfg = c.apply(&base, &[]).expect(name);
        assert_eq!(cfg.sim, base.sim, "{name}");
        assert_eq!(cfg.handle, base.handle, "{name}");
        assert_eq!(cfg.arm, base.arm, "{name}");
    }
    // The benign one is the defaults; the others change something.
    let benign = Condition::load("benign").expect("benign");
    assert_eq!(benign.apply(&base, &[]).expect("benign"), base);
    let warm = Condition::load("warmup")
        .expect("warmup")
        .apply(&base, &[])
        .expect("warmup");
    assert!((warm.skin.warmup_counts - 50.0).abs() < 1e-12);
    // --skin after the condition, a bare word as a string.
    let dead = Condition::load("dead")
        .expect("dead")
        .apply(
            &base,
            &["failed_electrode=3".into(), "failure=stuck".into()],
        )
        .expect("overrides");
    assert_eq!(dead.skin.failed_electrode, 3);
    assert_eq!(dead.skin.failure, crate::ElectrodeFailure::Stuck);
}

#[test]
fn a_bad_condition_or_override_says_what_and_where() {
    use crate::condition::{Condition, apply_skin_overrides};
    let e = Condition::parse("x", "description = \"d\"\n[skin]\nwarmup = 3\n", "x.toml")
        .expect_err("unknown key");
    assert_eq!((e.origin.as_str(), e.line), ("x.toml", 3), "{e}");
    assert!(e.to_string().contains("warmup"), "{e}");
    let e = Condition::parse(
        "x",
        "description = \"d\"\n[arm]\ndls_damping = 1\n",
        "x.toml",
    )
    .expect_err("another section");
    assert!(e.to_string().contains("arm"), "{e}");
    let e = Condition::load("no-such-condition").expect_err("missing");
    assert!(e.to_string().contains("benign, warmup"), "{e}");
    let base = SimConfig::default();
    let e = apply_skin_overrides(&base, &["failed_electrode=30".into()]).expect_err("range");
    assert_eq!(e.key.as_deref(), Some("skin.failed_electrode"), "{e}");
    let e = apply_skin_overrides(&base, &["failed_electrode".into()]).expect_err("no value");
    assert!(e.to_string().contains("KEY=VALUE"), "{e}");
    let e = apply_skin_overrides(&base, &["failure=molten".into()]).expect_err("variant");
    assert!(e.to_string().contains("failure"), "{e}");
}

/// Every bound the schema of `T` declares on a key: `(section, key, JSON type, keyword, bound)`.
fn declared_bounds<T: Config>() -> Vec<(String, String, String, &'static str, f64)> {
    use serde_json::{Map, Value};
    let schema = schemars::schema_for!(T);
    let root = schema.as_value().clone();
    let defs = root["$defs"].as_object().cloned().unwrap_or_default();
    let resolve = |s: &Value| match s.get("$ref").and_then(Value::as_str) {
        Some(r) => defs[r.trim_start_matches("#/$defs/")].clone(),
        None => s.clone(),
    };
    let mut out = Vec::new();
    let mut add = |section: &str, props: &Map<String, Value>| {
        for (name, s) in props {
            let s = match s.get("anyOf").and_then(Value::as_array) {
                Some(a) => a.iter().find(|b| b["type"] != "null").cloned(),
                None => Some(s.clone()),
            };
            let Some(s) = s else { continue };
            // Arrays: their items' bounds are tried by the test below (their lengths are fixed).
            let Some(ty) = s["type"].as_str().filter(|t| *t != "array") else {
                continue;
            };
            for keyword in ["maximum", "exclusiveMaximum", "minimum", "exclusiveMinimum"] {
                let Some(b) = s.get(keyword).and_then(Value::as_f64) else {
                    continue;
                };
                // An unsigned integer's implicit `minimum: 0` cannot be written past.
                if !(ty == "integer" && keyword == "minimum" && b <= 0.0) {
                    out.push((section.to_owned(), name.clone(), ty.to_owned(), keyword, b));
                }
            }
        }
    };
    for (section, s) in root["properties"].as_object().cloned().unwrap_or_default() {
        let s = resolve(&s);
        match s.get("properties").and_then(Value::as_object) {
            Some(props) => add(&section, props),
            None => add("", &Map::from_iter([(section.clone(), s.clone())])),
        }
    }
    out
}

/// Writes a value just past each bound `T`'s schema declares; returns how many were refused at
/// their key as out of range (and panics naming one that was not).
fn every_bound_refuses_a_value_past_it<T: Config + std::fmt::Debug>() -> usize {
    let bounds = declared_bounds::<T>();
    for (section, name, ty, keyword, b) in &bounds {
        let v = match *keyword {
            "maximum" => b + b.abs().max(1.0),
            "minimum" => b - b.abs().max(1.0),
            _ => *b,
        };
        #[allow(
            clippy::cast_possible_truncation,
            reason = "the bounds are whole numbers"
        )]
        let v = if ty == "integer" {
            format!("{}", v as i64)
        } else {
            format!("{v:?}")
        };
        let (text, key) = if section.is_empty() {
            (format!("{name} = {v}\n"), name.clone())
        } else {
            (
                format!("[{section}]\n{name} = {v}\n"),
                format!("{section}.{name}"),
            )
        };
        let e = parse::<T>(&text, "t.toml").expect_err(&text);
        assert_eq!(e.kind, ErrorKind::Range, "{text}: {e}");
        assert_eq!(e.key.as_deref(), Some(key.as_str()), "{text}: {e}");
        assert_eq!(e.line, if section.is_empty() { 1 } else { 2 }, "{e}");
    }
    bounds.len()
}

#[test]
fn every_declared_range_is_checked_at_its_key() {
    let n = every_bound_refuses_a_value_past_it::<DaemonConfig>()
        + every_bound_refuses_a_value_past_it::<SimConfig>()
        + every_bound_refuses_a_value_past_it::<TrainerConfig>()
        + every_bound_refuses_a_value_past_it::<ClientConfig>()
        + every_bound_refuses_a_value_past_it::<Ros2Config>();
    // The ranges of the hand-written checks this replaced: 92 bounds at least.
    assert!(n >= 92, "{n} bounds declared");
}

#[test]
fn ranges_cover_options_array_items_and_numbers_that_are_not_finite() {
    let refused = |text: &str, key: &str, allowed: &str| {
        let e = parse::<DaemonConfig>(text, "d.toml").expect_err(text);
        assert_eq!(
            (&e.kind, e.key.as_deref()),
            (&ErrorKind::Range, Some(key)),
            "{e}"
        );
        assert!(e.message.contains(allowed), "{e}");
    };
    refused(
        "[servo]\nmax_linear_speed = nan\n",
        "servo.max_linear_speed",
        "0 < value <= 1 (m/s)",
    );
    refused(
        "[servo]\ndeadband = inf\n",
        "servo.deadband",
        "0 <= value <= 10",
    );
    refused(
        "[servo]\nmax_linear_speed = 0.0\n",
        "servo.max_linear_speed",
        "0 < value",
    );
    refused(
        "[servo]\naction_scale = [1.0, 1.0, 1.0, 1.0, 1.0, -1.0]\n",
        "servo.action_scale",
        "each element",
    );
    refused(
        "[realtime]\ncpu = 4000\n",
        "realtime.cpu",
        "0 <= value <= 1023",
    );
    // Inclusive bounds admit the bound; an absent option is not a violation.
    assert!(parse::<DaemonConfig>("[servo]\ndeadband = 0.0\n", "d").is_ok());
    assert!(parse::<DaemonConfig>("[realtime]\ncpu = 1023\n", "d").is_ok());
    // Of several, the first in the file is reported.
    let text = "[realtime]\npriority = 0\n[servo]\nmax_linear_speed = 9.0\n";
    let e = parse::<DaemonConfig>(text, "d").expect_err("two");
    assert_eq!(e.key.as_deref(), Some("realtime.priority"), "{e}");
}

#[test]
fn ros2_names_and_frames_are_checked_at_their_keys() {
    let e = parse::<Ros2Config>("[tactile]\ntopic = \"/bio tac\"\n", "r.toml").expect_err("space");
    assert_eq!(e.key.as_deref(), Some("tactile.topic"), "{e}");
    let e = parse::<Ros2Config>("[pose]\ntool_frame = \"base_link\"\n", "r.toml")
        .expect_err("the same frame");
    assert_eq!(e.key.as_deref(), Some("pose.tool_frame"), "{e}");
    let e = parse::<Ros2Config>("[node]\ndomain_id = 300\n", "r.toml").expect_err("domain");
    assert_eq!(e.key.as_deref(), Some("node.domain_id"), "{e}");
    let e = parse::<Ros2Config>("[pose]\nsource = \"odom\"\n", "r.toml").expect_err("source");
    assert!(e.to_string().contains("r.toml"), "{e}");
}

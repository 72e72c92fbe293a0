//! The JSON form of every topic: the topic table, the JSON Schemas generated from the types
//! (`schemars`; the ipc messages' serde mirrors are `crate::mirror`), encoding and decoding.
//!
//! The mirrors have the wire structs' fields by name, without the `_reserved` padding; arrays
//! are JSON arrays, `model_hash` is 64 lowercase hex digits, and a number that is not finite
//! (NaN, ±infinity) is `null`, read back as NaN (JSON has no NaN; `ServoStatus::latent_error`
//! is NaN whenever there is no target).

use schemars::JsonSchema;
use serde::de::DeserializeOwned;

use crate::mirror::{
    GroundTruthJson, RobotStateJson, ServoStatusJson, TactileSampleJson, TwistCommandJson,
};
use crate::{DemoSegment, FlightCycle, FlightEvent, FlightKeyframe, Record};

/// The nine topics, in channel-id order (channel and schema id = index + 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Kind {
    Tactile,
    Robot,
    Twist,
    Truth,
    Status,
    Segment,
    Cycle,
    Event,
    Keyframe,
}

impl Kind {
    pub(crate) const ALL: [Kind; 9] = [
        Kind::Tactile,
        Kind::Robot,
        Kind::Twist,
        Kind::Truth,
        Kind::Status,
        Kind::Segment,
        Kind::Cycle,
        Kind::Event,
        Kind::Keyframe,
    ];

    pub(crate) fn index(self) -> usize {
        self as usize
    }

    /// Channel id and schema id in the files this crate writes.
    pub(crate) fn channel_id(self) -> u16 {
        self as u16 + 1
    }

    pub(crate) fn topic(self) -> &'static str {
        match self {
            Kind::Tactile => crate::topics::TACTILE_SAMPLE,
            Kind::Robot => crate::topics::ROBOT_STATE,
            Kind::Twist => crate::topics::ROBOT_TWIST,
            Kind::Truth => crate::topics::GROUND_TRUTH,
            Kind::Status => crate::topics::SERVO_STATUS,
            Kind::Segment => crate::topics::DEMO_SEGMENT,
            Kind::Cycle => crate::topics::FLIGHT_CYCLE,
            Kind::Event => crate::topics::FLIGHT_EVENT,
            Kind::Keyframe => crate::topics::FLIGHT_KEYFRAME,
        }
    }

    pub(crate) fn from_topic(topic: &str) -> Option<Kind> {
        Kind::ALL.into_iter().find(|k| k.topic() == topic)
    }

    /// Schema name: the ipc type name (`tactile::…`), so a reader can tell the layout it mirrors.
    pub(crate) fn schema_name(self) -> &'static str {
        match self {
            Kind::Tactile => "tactile::TactileSample",
            Kind::Robot => "tactile::RobotState",
            Kind::Twist => "tactile::TwistCommand",
            Kind::Truth => "tactile::GroundTruth",
            Kind::Status => "tactile::ServoStatus",
            Kind::Segment => "tactile::DemoSegment",
            Kind::Cycle => "tactile::FlightCycle",
            Kind::Event => "tactile::FlightEvent",
            Kind::Keyframe => "tactile::FlightKeyframe",
        }
    }

    /// The JSON Schema (encoding `jsonschema`), generated from the type once.
    pub(crate) fn schema(self) -> &'static str {
        static SCHEMAS: std::sync::OnceLock<Vec<String>> = std::sync::OnceLock::new();
        let all = SCHEMAS.get_or_init(|| {
            Kind::ALL
                .iter()
                .map(|k| {
                    let title = k.schema_name();
                    match k {
                        Kind::Tactile => schema_of::<TactileSampleJson>(title),
                        Kind::Robot => schema_of::<RobotStateJson>(title),
                        Kind::Twist => schema_of::<TwistCommandJson>(title),
                        Kind::Truth => schema_of::<GroundTruthJson>(title),
                        Kind::Status => schema_of::<ServoStatusJson>(title),
                        Kind::Segment => schema_of::<DemoSegment>(title),
                        Kind::Cycle => schema_of::<FlightCycle>(title),
                        Kind::Event => schema_of::<FlightEvent>(title),
                        Kind::Keyframe => schema_of::<FlightKeyframe>(title),
                    }
                })
                .collect()
        });
        &all[self.index()]
    }
}

/// The live-only topic `/servo/readings` ([`crate::topics::SERVO_READINGS`]): its schema name and
/// JSON Schema, generated once.
pub(crate) fn readings_schema() -> (&'static str, &'static str) {
    static SCHEMA: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    let name = "tactile::ServoReadings";
    let schema = SCHEMA.get_or_init(|| schema_of::<crate::mirror::ServoReadingsJson>(name));
    (name, schema)
}

/// The JSON form of a [`tactile_ipc::ServoReadings`].
pub(crate) fn readings_json(m: &tactile_ipc::ServoReadings) -> Vec<u8> {
    serde_json::to_vec(&crate::mirror::ServoReadingsJson::from(m)).unwrap_or_default()
}

/// The JSON Schema of `T` as the files carry it: JSON Schema 2020-12 with every subschema
/// inline (no `$ref`: Foxglove and the Python reader take a topic's fields from its top-level
/// `properties`), titled with the topic's schema name.
fn schema_of<T: JsonSchema>(title: &str) -> String {
    let generator = schemars::generate::SchemaSettings::draft2020_12()
        .with(|s| s.inline_subschemas = true)
        .into_generator();
    let mut schema = generator.into_root_schema_for::<T>().to_value();
    foxglove_form(&mut schema);
    schema["title"] = title.into();
    serde_json::to_string_pretty(&schema).unwrap_or_default()
}

/// Rewrites what schemars generates into one type per field, which is what Foxglove reads: a
/// `oneOf` of string constants (an enum whose variants have doc comments) becomes one
/// `"type": "string"` with an `enum`, and an option (`["integer", "null"]`, or `anyOf` a schema
/// and `null`) becomes its value's schema: an absent option is left out, never written as null.
fn foxglove_form(v: &mut serde_json::Value) {
    use serde_json::Value;
    if let Value::Object(map) = v {
        if let Some(Value::Array(types)) = map.get("type") {
            let not_null: Vec<Value> = types.iter().filter(|t| *t != "null").cloned().collect();
            if let [one] = not_null.as_slice() {
                map.insert("type".into(), one.clone());
            }
        }
        let some = map.get("anyOf").and_then(Value::as_array).and_then(|alts| {
            let rest: Vec<&Value> = alts.iter().filter(|a| a["type"] != "null").collect();
            (alts.len() == 2 && rest.len() == 1).then(|| rest[0].clone())
        });
        if let Some(Value::Object(inner)) = some {
            map.remove("anyOf");
            for (k, val) in inner {
                map.entry(k).or_insert(val);
            }
        }
        let consts: Option<Vec<Value>> =
            map.get("oneOf").and_then(Value::as_array).and_then(|alts| {
                alts.iter()
                    .map(|a| (a["type"] == "string").then(|| a["const"].clone()))
                    .collect()
            });
        if let Some(names) = consts {
            map.remove("oneOf");
            map.insert("type".into(), "string".into());
            map.insert("enum".into(), Value::Array(names));
        }
        map.values_mut().for_each(foxglove_form);
    } else if let Value::Array(items) = v {
        items.iter_mut().for_each(foxglove_form);
    }
}

/// Appends the JSON form of `record` to `out`.
pub(crate) fn encode(record: &Record, out: &mut Vec<u8>) -> Result<(), serde_json::Error> {
    match record {
        Record::Tactile(m) => serde_json::to_writer(out, &TactileSampleJson::from(m)),
        Record::Robot(m) => serde_json::to_writer(out, &RobotStateJson::from(m)),
        Record::Twist(m) => serde_json::to_writer(out, &TwistCommandJson::from(m)),
        Record::Truth(m) => serde_json::to_writer(out, &GroundTruthJson::from(m)),
        Record::Status(m) => serde_json::to_writer(out, &ServoStatusJson::from(m)),
        Record::Segment(m) => serde_json::to_writer(out, m),
        Record::Cycle(m) => serde_json::to_writer(out, m),
        Record::Event(m) => serde_json::to_writer(out, m),
        Record::Keyframe(m) => serde_json::to_writer(out, m),
    }
}

/// Why a message's JSON does not match its topic's schema.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct FieldError {
    /// Path of the offending field (`counts[3]`), `.` for the object itself.
    pub field: String,
    /// serde_json's explanation (with line and column).
    pub reason: String,
}

/// Decodes one message of topic `kind`.
pub(crate) fn decode(kind: Kind, data: &[u8]) -> Result<Record, FieldError> {
    Ok(match kind {
        Kind::Tactile => Record::Tactile(parse::<TactileSampleJson>(data)?.into()),
        Kind::Robot => Record::Robot(parse::<RobotStateJson>(data)?.into()),
        Kind::Twist => Record::Twist(parse::<TwistCommandJson>(data)?.into()),
        Kind::Truth => Record::Truth(parse::<GroundTruthJson>(data)?.into()),
        Kind::Status => Record::Status(parse::<ServoStatusJson>(data)?.into()),
        Kind::Segment => Record::Segment(parse::<DemoSegment>(data)?),
        Kind::Cycle => Record::Cycle(Box::new(parse::<FlightCycle>(data)?)),
        Kind::Event => {
            let mut e = parse::<FlightEvent>(data)?;
            if let Some(p) = e.params.as_mut() {
                before_regain(p, data);
                before_hold(p, data);
            }
            Record::Event(e)
        }
        Kind::Keyframe => {
            let mut k = parse::<FlightKeyframe>(data)?;
            before_regain(&mut k.params, data);
            before_hold(&mut k.params, data);
            Record::Keyframe(Box::new(k))
        }
    })
}

/// Servo parameters recorded before the servo regained a fading contact (no `regain_s` among
/// them) are those of a servo that never did: `regain_s = 0`, so that the recording replays the
/// servo of its time (a missing key elsewhere, in a configuration, means the default).
fn before_regain(p: &mut tactile_core::servo::ServoParams, data: &[u8]) {
    if !data.windows(10).any(|w| w == b"\"regain_s\"") {
        p.tuning.regain_s = 0.0;
    }
}

/// Servo parameters recorded before the servo held still at its target (no `time_constant_s`
/// among them) are those of the one-step servo of that time: no time constant, no delay
/// compensation, no hysteresis, so that the recording replays as it ran.
fn before_hold(p: &mut tactile_core::servo::ServoParams, data: &[u8]) {
    if !data.windows(17).any(|w| w == b"\"time_constant_s\"") {
        p.tuning.time_constant_s = 0.0;
        p.tuning.delay_compensation = false;
        p.tuning.resume_factor = 1.0;
    }
}

/// Parses at full speed; only when that fails, parses again to find the field's path.
fn parse<T: DeserializeOwned>(data: &[u8]) -> Result<T, FieldError> {
    let first = match serde_json::from_slice::<T>(data) {
        Ok(v) => return Ok(v),
        Err(e) => e,
    };
    let mut de = serde_json::Deserializer::from_slice(data);
    let (path, reason) = match serde_path_to_error::deserialize::<_, T>(&mut de) {
        Err(e) => (e.path().to_string(), e.inner().to_string()),
        // Only trailing characters after a valid object fail the first parse.
        Ok(_) => (".".to_owned(), first.to_string()),
    };
    Err(FieldError {
        field: field_of(&path, &reason),
        reason,
    })
}

/// The field an error is about: its path, or for a missing or unknown field (reported at the
/// object, path `.`) the name serde quotes in backticks.
fn field_of(path: &str, reason: &str) -> String {
    if path == "." {
        let mentions_field =
            reason.starts_with("missing field") || reason.starts_with("unknown field");
        if let Some(name) = reason.split('`').nth(1).filter(|_| mentions_field) {
            return name.to_owned();
        }
    }
    path.to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Motion;
    use crate::mirror::Hash32;
    use serde_json::Value;
    use tactile_core::serde_num::Num;
    use tactile_ipc::{GroundTruth, RobotState, ServoStatus, TactileSample, TwistCommand};

    /// One record of every kind, every number distinct and not round.
    fn samples() -> Vec<Record> {
        let f = |i: usize| 0.1 + i as f64 / 7.0;
        vec![
            Record::Tactile(TactileSample {
                seq: 1,
                timestamp_ns: 2,
                counts: std::array::from_fn(|i| i as u16 * 200),
                _reserved: 0,
            }),
            Record::Robot(RobotState {
                seq: 3,
                timestamp_ns: 4,
                joint_positions: std::array::from_fn(f),
                ee_position: std::array::from_fn(|i| f(i + 10)),
                ee_rotation: std::array::from_fn(|i| f(i + 20)),
                joint_velocities: std::array::from_fn(|i| f(i + 30)),
                ee_twist: std::array::from_fn(|i| f(i + 40)),
            }),
            Record::Twist(TwistCommand {
                seq: 5,
                timestamp_ns: 6,
                sample_seq: 7,
                sample_timestamp_ns: 8,
                twist: std::array::from_fn(f),
                state: 1,
                _reserved: 0,
            }),
            Record::Truth(GroundTruth {
                seq: 9,
                timestamp_ns: 10,
                sample_seq: 11,
                in_contact: 1,
                contact_regions: 2,
                contact_point: std::array::from_fn(f),
                contact_normal: std::array::from_fn(|i| f(i + 3)),
                normal_force: 1.25,
                penetration: 0.0005,
            }),
            Record::Status(ServoStatus {
                seq: 12,
                timestamp_ns: 13,
                sample_seq: 14,
                state: 1,
                reason: 0,
                latent: std::array::from_fn(f),
                target: std::array::from_fn(|i| f(i + 3)),
                latent_error: 0.5,
                pressure: 123.5,
                twist: std::array::from_fn(|i| f(i + 6)),
                has_target: 1,
                enabled: 1,
                electrode_fault: 0,
                _reserved: 0,
                failed_electrodes: 0,
                cycles: 15,
                deadline_misses: 16,
                rejected_samples: 17,
                state_changes: 18,
                compute_ns: 19,
                latency_ns: 20,
                model_hash: [0xab; 32],
            }),
            Record::Segment(DemoSegment {
                demo: 21,
                motion: Motion::Translation,
                sub_part: 3,
                repetition: 2,
                start_ns: 22,
                end_ns: 23,
                contact_samples: 24,
            }),
            Record::Cycle(Box::new(FlightCycle {
                n: 25,
                cycle: 26,
                time_ns: 27,
                sample: Some(TactileSample {
                    seq: 28,
                    timestamp_ns: 29,
                    counts: std::array::from_fn(|i| i as u16 * 100 + 1),
                    _reserved: 0,
                }),
                robot: Some(RobotState {
                    seq: 30,
                    timestamp_ns: 31,
                    joint_positions: std::array::from_fn(f),
                    ee_position: std::array::from_fn(|i| f(i + 10)),
                    ee_rotation: std::array::from_fn(|i| f(i + 20)),
                    joint_velocities: std::array::from_fn(|i| f(i + 30)),
                    ee_twist: std::array::from_fn(|i| f(i + 40)),
                }),
                twist_seq: 32,
                twist: std::array::from_fn(|i| f(i + 50)),
                state: 1,
                reason: 0,
                latent: std::array::from_fn(|i| f(i + 60)),
                pressure: 88.5,
                latent_error: Some(0.25),
                stepped: true,
                compute_ns: 33,
                latency_ns: 34,
            })),
            Record::Event(FlightEvent {
                n: 35,
                time_ns: 36,
                event: crate::FlightEventKind::Params,
                target: Some([0.1, 0.2, 0.3]),
                samples: Some(37),
                model_hash: Some([0x12; 32]),
                params: Some(params(f)),
                count: Some(38),
            }),
            Record::Keyframe(Box::new(FlightKeyframe {
                n: 39,
                time_ns: 40,
                servo: tactile_core::servo::ServoSnapshot {
                    offsets: std::array::from_fn(|i| f(i + 70)),
                    filter_b: [0.1, 0.2, 0.1],
                    filter_a: [-1.9, 0.9],
                    filter_s1: std::array::from_fn(|i| f(i + 90)),
                    filter_s2: std::array::from_fn(|i| f(i + 110)),
                    filter_primed: true,
                    filtered: std::array::from_fn(|i| f(i + 130)),
                    z_hist: std::array::from_fn(|k| std::array::from_fn(|i| f(k + i))),
                    a_hist: std::array::from_fn(|k| std::array::from_fn(|i| f(k * 2 + i))),
                    head: 41,
                    history_valid: true,
                    last_command: std::array::from_fn(|i| f(i + 150)),
                    regain_left: 54,
                    command_filter_s1: std::array::from_fn(|i| f(i + 170)),
                    command_filter_s2: std::array::from_fn(|i| f(i + 180)),
                    holding: true,
                    moved: std::array::from_fn(|i| f(i + 190)),
                    moved_filter_s1: std::array::from_fn(|i| f(i + 200)),
                    moved_filter_s2: std::array::from_fn(|i| f(i + 210)),
                    lead: std::array::from_fn(|i| f(i + 220)),
                },
                params: params(f),
                model_hash: Some([0x34; 32]),
                target: Some([0.4, 0.5, 0.6]),
                enabled: true,
                calibration: Some(crate::FlightCalibration {
                    sum: std::array::from_fn(|i| f(i + 160)),
                    count: 42,
                    left: 43,
                }),
                last_seq: Some(44),
                last_sample_ts: 45,
                last_twist: std::array::from_fn(|i| f(i + 180)),
                report: tactile_core::report::CycleReport {
                    cycles: 46,
                    sample_seq: 47,
                    state: 2,
                    reason: 3,
                    latent: [0.7, 0.8, 0.9],
                    pressure: 12.5,
                    in_contact: true,
                    filtered: std::array::from_fn(|i| f(i + 190)),
                    misses: 48,
                    rejected: 49,
                    gaps: 50,
                    state_changes: 51,
                    calibrations: 52,
                    swaps: 53,
                    enabled: true,
                    has_target: true,
                    retares: 54,
                    failed_electrodes: 1 << 9,
                    electrode_fault: 2,
                    ..Default::default()
                },
                watch: {
                    // A watch part way through: some samples seen, a re-tare under way.
                    let mut w = tactile_core::watch::SensorWatch::default();
                    let offsets = tactile_core::Reading::from_element(2000.0);
                    for k in 0..40u16 {
                        w.observe(&std::array::from_fn(|i| 2000 + (i as u16 + k * k) % 7));
                        w.tare_step(&(offsets * 1.001), &offsets, 10.0, 50, false);
                    }
                    w
                },
            })),
        ]
    }

    /// Fields of the sample records that older recordings lack (read as their default).
    const ADDED_LATER: [&str; 2] = ["electrode_fault", "failed_electrodes"];

    fn params(f: impl Fn(usize) -> f64) -> tactile_core::servo::ServoParams {
        tactile_core::servo::ServoParams {
            period_s: 0.01,
            method: Some(tactile_core::dynamics::Method::NeuralJacobian),
            tuning: tactile_core::servo::ServoTuning {
                max_linear_speed: f(1),
                max_angular_speed: f(2),
                max_normal_speed: f(3),
                max_linear_accel: f(4),
                max_angular_accel: f(5),
                deadband: f(6),
                pressure_weight: f(7),
                pressure_gain: f(8),
                action_scale: std::array::from_fn(|i| f(i + 9)),
                regain_fraction: f(15),
                regain_s: f(16),
                time_constant_s: f(17),
                delay_compensation: true,
                resume_factor: f(18),
            },
        }
    }

    /// Whether `value` is of JSON Schema type `ty` (with `items` for arrays).
    fn check_value(path: &str, schema: &Value, value: &Value) {
        let ty = schema["type"].as_str().unwrap_or_else(|| {
            panic!("{path}: \"type\" must be one string (Foxglove reads no other): {schema}")
        });
        match ty {
            "integer" => assert!(value.is_u64(), "{path}: {value} is not an integer"),
            "number" => assert!(value.is_number(), "{path}: {value} is not a number"),
            "boolean" => assert!(value.is_boolean(), "{path}: {value} is not a boolean"),
            "object" => check_object(path, schema, value),
            "string" => {
                let text = value
                    .as_str()
                    .unwrap_or_else(|| panic!("{path}: not a string"));
                if let Some(allowed) = schema.get("enum") {
                    assert!(
                        allowed.as_array().unwrap().iter().any(|a| a == value),
                        "{path}: {text} not in {allowed}"
                    );
                }
            }
            "array" => {
                let items = value
                    .as_array()
                    .unwrap_or_else(|| panic!("{path}: not an array"));
                assert_eq!(
                    schema["minItems"].as_u64(),
                    Some(items.len() as u64),
                    "{path}"
                );
                assert_eq!(
                    schema["maxItems"].as_u64(),
                    Some(items.len() as u64),
                    "{path}"
                );
                for (i, item) in items.iter().enumerate() {
                    check_value(&format!("{path}[{i}]"), &schema["items"], item);
                }
            }
            other => panic!("{path}: unexpected type {other}"),
        }
    }

    /// An object against its schema: exactly the declared properties (the samples have every
    /// optional field), the required ones among them, each described and of its type.
    fn check_object(path: &str, schema: &Value, value: &Value) {
        assert_eq!(schema["type"], "object", "{path}");
        assert_eq!(schema["additionalProperties"], false, "{path}");
        let object = value
            .as_object()
            .unwrap_or_else(|| panic!("{path}: not an object"));
        let properties = schema["properties"].as_object().unwrap();
        let fields: Vec<&String> = object.keys().collect();
        let declared: Vec<&String> = properties.keys().collect();
        assert_eq!(fields, declared, "{path}: fields vs schema properties");
        for r in schema["required"].as_array().unwrap() {
            assert!(
                object.contains_key(r.as_str().unwrap()),
                "{path}: required {r} not written"
            );
        }
        for (name, prop) in properties {
            assert!(
                prop["description"].is_string(),
                "{path}.{name}: no description"
            );
            check_value(&format!("{path}.{name}"), prop, &object[name]);
        }
    }

    #[test]
    fn schemas_have_exactly_the_serialised_fields() {
        let samples = samples();
        assert_eq!(samples.len(), Kind::ALL.len());
        for (kind, record) in Kind::ALL.into_iter().zip(&samples) {
            assert_eq!(record.kind(), kind);
            let schema: Value = serde_json::from_str(kind.schema())
                .unwrap_or_else(|e| panic!("{}: schema is not JSON: {e}", kind.topic()));
            assert_eq!(schema["title"], kind.schema_name());
            assert_eq!(schema["type"], "object");
            assert_eq!(schema["additionalProperties"], false);
            let mut out = Vec::new();
            encode(record, &mut out).unwrap();
            let value: Value = serde_json::from_slice(&out).unwrap();
            let object = value.as_object().unwrap();
            let properties = schema["properties"].as_object().unwrap();
            let fields: Vec<&String> = object.keys().collect();
            let declared: Vec<&String> = properties.keys().collect();
            assert_eq!(
                fields,
                declared,
                "{}: fields vs schema properties",
                kind.topic()
            );
            let mut required: Vec<&str> = schema["required"]
                .as_array()
                .unwrap()
                .iter()
                .map(|r| r.as_str().unwrap())
                .collect();
            required.sort_unstable();
            // Every field, but those added later with a default (older recordings lack them)
            // and numbers (left out when not finite).
            let number = |f: &str| {
                let p = &properties[f];
                p["type"] == "number" || p["items"]["type"] == "number"
            };
            let fields: Vec<&str> = object
                .keys()
                .map(String::as_str)
                .filter(|f| kind >= Kind::Cycle || !(ADDED_LATER.contains(f) || number(f)))
                .collect();
            if kind < Kind::Cycle {
                assert_eq!(required, fields, "{}: required", kind.topic());
            } else {
                // Flight records skip their absent options; the samples have them all.
                assert!(
                    required.iter().all(|r| fields.contains(r)),
                    "{}",
                    kind.topic()
                );
                assert!(required.len() < fields.len(), "{}", kind.topic());
            }
            for (name, prop) in properties {
                assert!(
                    prop["description"].is_string(),
                    "{}.{name}: no description",
                    kind.topic()
                );
                check_value(&format!("{}.{name}", kind.topic()), prop, &object[name]);
            }
            // And the object decodes to the same record.
            assert_eq!(&decode(kind, &out).unwrap(), record);
        }
    }

    #[test]
    fn hash_is_lowercase_hex_both_ways() {
        let mut h = [0u8; 32];
        h[0] = 0xab;
        h[31] = 0x0f;
        let text = serde_json::to_string(&Hash32(h)).unwrap();
        assert_eq!(text, format!("\"ab{}0f\"", "0".repeat(60)));
        let back: Hash32 = serde_json::from_str(&text).unwrap();
        assert_eq!(back.0, h);
        assert!(serde_json::from_str::<Hash32>(&text.to_uppercase()).is_err());
        assert!(serde_json::from_str::<Hash32>("\"abc\"").is_err());
    }

    #[test]
    fn a_number_that_is_not_finite_is_left_out_and_reads_as_nan() {
        let Some(Record::Status(mut status)) = samples()
            .into_iter()
            .find(|r| matches!(r, Record::Status(_)))
        else {
            unreachable!("samples() has a status")
        };
        status.has_target = 0;
        status.target = [f64::NAN; 3];
        status.latent_error = f64::NAN;
        status.latent[1] = f64::INFINITY;
        let mut out = Vec::new();
        encode(&Record::Status(status), &mut out).unwrap();
        let value: Value = serde_json::from_slice(&out).unwrap();
        for gone in ["target", "latent_error", "latent"] {
            assert!(value.get(gone).is_none(), "{gone} in {value}");
        }
        assert!(value["pressure"].is_number());
        let Record::Status(back) = decode(Kind::Status, &out).unwrap() else {
            unreachable!()
        };
        assert!(back.latent_error.is_nan() && back.target.iter().all(|t| t.is_nan()));
        assert!(back.latent.iter().all(|t| t.is_nan()));
        assert_eq!(back.pressure.to_bits(), status.pressure.to_bits());
        // What version 1 wrote: null.
        let mut v1 = value.clone();
        v1["latent_error"] = Value::Null;
        v1["target"] = serde_json::json!([null, null, null]);
        v1["latent"] = serde_json::json!([0.5, null, 0.25]);
        let Record::Status(old) = decode(Kind::Status, v1.to_string().as_bytes()).unwrap() else {
            unreachable!()
        };
        assert!(old.latent_error.is_nan() && old.target.iter().all(|t| t.is_nan()));
        assert_eq!(old.latent[0], 0.5);
        assert!(old.latent[1].is_nan());
    }

    #[test]
    fn non_finite_numbers_are_null_and_read_as_nan() {
        for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(serde_json::to_string(&Num(v)).unwrap(), "null");
        }
        assert!(serde_json::from_str::<Num>("null").unwrap().0.is_nan());
        assert_eq!(serde_json::from_str::<Num>("3").unwrap().0, 3.0);
    }

    #[test]
    fn field_errors_name_the_field() {
        let e = parse::<TactileSampleJson>(br#"{"seq":1,"timestamp_ns":2}"#).unwrap_err();
        assert_eq!(e.field, "counts");
        let e = parse::<TactileSampleJson>(br#"{"seq":1,"timestamp_ns":2,"counts":[],"extra":1}"#)
            .unwrap_err();
        assert!(e.field == "extra" || e.field == "counts", "{e:?}");
        let e =
            parse::<TactileSampleJson>(br#"{"seq":"x","timestamp_ns":2,"counts":[]}"#).unwrap_err();
        assert_eq!(e.field, "seq");
        let mut counts = vec!["1"; 19];
        counts[3] = "-1";
        let text = format!(
            r#"{{"seq":1,"timestamp_ns":2,"counts":[{}]}}"#,
            counts.join(",")
        );
        let e = parse::<TactileSampleJson>(text.as_bytes()).unwrap_err();
        assert_eq!(e.field, "counts[3]");
        let valid = format!(
            r#"{{"seq":1,"timestamp_ns":2,"counts":[{}]}}"#,
            ["1"; 19].join(",")
        );
        assert!(parse::<TactileSampleJson>(valid.as_bytes()).is_ok());
        let e = parse::<TactileSampleJson>(format!("{valid} x").as_bytes()).unwrap_err();
        assert_eq!(e.field, ".", "{e:?}");
        assert!(e.reason.contains("trailing"), "{e:?}");
    }
}

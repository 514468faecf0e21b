//! The record this version writes for a fixed seed is, message for message,
//! the one committed in `tests/fixtures/`, written by `evolve --record
//! fixture.mcap --seed 7 --generations 2 --population 4 --pairs 2 --shielded
//! 1` (written again by 0.4.0, whose simulation changed on purpose: no
//! stabilization iteration, which made a resting robot creep, and four
//! solver iterations; by 0.3.0, whose record keeps poses on a 2⁻¹⁶ m grid;
//! 0.2.0's simulation had changed on purpose: a half-space ground, no
//! continuous collision detection, three solver iterations). Byte for byte on the topics that carry the run's results, and within 1e-9 on the
//! robot's description and the poses, whose arithmetic may change. Both
//! files are read with the `mcap` crate and decoded by the schemas embedded
//! in the fixture, not by this project's reader.

use std::borrow::Cow;

use prost_reflect::{DescriptorPool, DynamicMessage, MessageDescriptor, ReflectMessage, Value};

use crate::support;

/// The committed record of seed 7 (population 4, 2 generations).
pub const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/fixtures/seed7-population4-generations2.mcap"
);

/// Topics whose messages must not change by a single byte.
const EXACT: [&str; 7] = [
    "/run",
    "/genome",
    "/valves",
    "/sensors",
    "/evaluation",
    "/generation",
    "/checkpoint",
];

const TOLERANCE: f64 = 1e-9;

struct Message {
    topic: String,
    schema: String,
    schema_data: Vec<u8>,
    log_time: u64,
    publish_time: u64,
    data: Vec<u8>,
}

fn read(bytes: &[u8]) -> Vec<Message> {
    mcap::MessageStream::new(bytes)
        .expect("an MCAP file")
        .map(|message| {
            let message = message.expect("a whole message");
            let schema = message.channel.schema.as_ref().expect("a schema");
            Message {
                topic: message.channel.topic.clone(),
                schema: schema.name.clone(),
                schema_data: schema.data.to_vec(),
                log_time: message.log_time,
                publish_time: message.publish_time,
                data: message.data.to_vec(),
            }
        })
        .collect()
}

fn descriptor(message: &Message) -> MessageDescriptor {
    let pool = DescriptorPool::decode(message.schema_data.as_slice()).expect("a descriptor set");
    pool.get_message_by_name(&message.schema)
        .expect("the schema's message")
}

/// Where two values differ by more than the tolerance, or in anything
/// that is not a floating-point number.
fn differences(path: &str, a: &Value, b: &Value, out: &mut Vec<String>) {
    let near = |x: f64, y: f64| (x - y).abs() <= TOLERANCE;
    match (a, b) {
        (Value::F64(x), Value::F64(y)) if near(*x, *y) => {}
        (Value::F32(x), Value::F32(y)) if near(f64::from(*x), f64::from(*y)) => {}
        (Value::Message(x), Value::Message(y)) => message_differences(path, x, y, out),
        (Value::List(x), Value::List(y)) if x.len() == y.len() => {
            for (i, (x, y)) in x.iter().zip(y).enumerate() {
                differences(&format!("{path}[{i}]"), x, y, out);
            }
        }
        // A point cloud's points: float32 x, y, z and four colour bytes.
        (Value::Bytes(x), Value::Bytes(y)) if path.ends_with(".data") && x.len() == y.len() => {
            for (i, (x, y)) in x.chunks(4).zip(y.chunks(4)).enumerate() {
                let word = |w: &[u8]| f32::from_le_bytes(w.try_into().expect("4 bytes"));
                let color = i % 4 == 3;
                if (color && x != y) || (!color && !near(f64::from(word(x)), f64::from(word(y)))) {
                    out.push(format!("{path} word {i}: {x:?} != {y:?}"));
                }
            }
        }
        (x, y) if x == y => {}
        (x, y) => out.push(format!("{path}: {x:?} != {y:?}")),
    }
}

fn message_differences(path: &str, a: &DynamicMessage, b: &DynamicMessage, out: &mut Vec<String>) {
    for field in a.descriptor().fields() {
        let (x, y): (Cow<Value>, Cow<Value>) = (a.get_field(&field), b.get_field(&field));
        differences(&format!("{path}.{}", field.name()), &x, &y, out);
    }
}

/// The numbers of a URDF, in order, and the text between them.
fn urdf_tokens(cdr: &[u8]) -> Vec<Result<f64, String>> {
    let text = String::from_utf8_lossy(&cdr[8..]).into_owned();
    text.split(|c: char| c.is_whitespace() || c == '"')
        .filter(|t| !t.is_empty())
        .map(|t| t.parse::<f64>().map_err(|_| t.to_owned()))
        .collect()
}

#[test]
fn the_record_of_a_seed_is_the_committed_fixture() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("run.mcap");
    let mut settings = support::small_settings(7);
    settings.generations = 2;
    settings.ga.population_size = 4;
    settings.ga.pairs_per_generation = 2;
    settings.ga.shielded = 1;
    support::record_run(&path, &settings, 1);

    let expected = read(&std::fs::read(FIXTURE).expect("the fixture"));
    let got = read(&std::fs::read(&path).expect("the new record"));
    assert_eq!(got.len(), expected.len(), "message counts differ");
    let mut compared = std::collections::BTreeMap::<&str, usize>::new();
    for (i, (new, old)) in got.iter().zip(&expected).enumerate() {
        let at = format!("message {i} ({} at {})", old.topic, old.log_time);
        assert_eq!(new.topic, old.topic, "{at}");
        assert_eq!(new.schema, old.schema, "{at}");
        assert_eq!(
            (new.log_time, new.publish_time),
            (old.log_time, old.publish_time),
            "{at}"
        );
        *compared.entry(old.topic.as_str()).or_default() += 1;
        if EXACT.contains(&old.topic.as_str()) {
            assert!(new.data == old.data, "{at}: the bytes differ");
        } else if old.topic == "/robot_description" {
            let (new, old) = (urdf_tokens(&new.data), urdf_tokens(&old.data));
            assert_eq!(new.len(), old.len(), "{at}");
            for (n, o) in new.iter().zip(&old) {
                match (n, o) {
                    (Ok(n), Ok(o)) => assert!((n - o).abs() <= TOLERANCE, "{at}: {n} != {o}"),
                    _ => assert_eq!(n, o, "{at}"),
                }
            }
        } else {
            let descriptor = descriptor(old);
            let decode = |m: &Message| {
                DynamicMessage::decode(descriptor.clone(), m.data.as_slice()).expect("decodes")
            };
            let mut out = Vec::new();
            message_differences(&old.schema, &decode(new), &decode(old), &mut out);
            assert!(out.is_empty(), "{at}: {}", out.join("; "));
        }
    }
    // Every topic of the record was compared.
    for topic in [
        "/run",
        "/robot",
        "/robot_description",
        "/genome",
        "/valves",
        "/sensors",
        "/tf",
        "/robot/points",
        "/evaluation",
        "/generation",
        "/checkpoint",
    ] {
        assert!(compared.get(topic) > Some(&0), "no {topic} compared");
    }
    assert_eq!(compared["/evaluation"], 6);
    assert_eq!(compared["/sensors"], 6 * 210);
}

//! `analyze` on real records: its numbers against a second computation
//! written here, its figures decoded, its errors and exit codes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use nonaped_evolve::session::record_sim_run;
use nonaped_evolve::settings::RunSettings;
use nonaped_schemas::contract::{GaConfig, Topic};
use nonaped_schemas::foxglove_messages::FrameTransforms;
use nonaped_schemas::{RecordReader, Recorder, Recording, StreamOptions, proto};
use prost::Message;

mod study;
mod viewer;

fn analyze(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_analyze"))
        .args(args)
        .output()
        .expect("analyze runs")
}

fn s(path: &Path) -> &str {
    path.to_str().expect("utf-8 path")
}

/// Exit code 0; else the failure with what the command said.
fn assert_success(output: &Output) {
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// The Python of the test environment, with the MCAP reader, pyarrow and
/// the Rerun CLI.
fn python() -> PathBuf {
    PathBuf::from(std::env::var("NONAPED_PYTHON").unwrap_or_else(|_| {
        panic!("NONAPED_PYTHON is not set: run the tests with scripts/test, which installs the Python MCAP reader, pyarrow and the Rerun CLI")
    }))
}

/// A small real run: 8 genomes, 3 generations, recorded as `evolve` does.
/// A run small enough for a test: 8 genomes, 3 generations.
fn small_settings(seed: u64) -> RunSettings {
    RunSettings {
        seed,
        generations: 3,
        ga: GaConfig {
            population_size: 8,
            pairs_per_generation: 6,
            shielded: 2,
            ..GaConfig::default()
        },
        ..RunSettings::default()
    }
}

fn record_run(dir: &Path, name: &str, seed: u64) -> PathBuf {
    let path = dir.join(name);
    record_sim_run(&path, &small_settings(seed), 2, false).expect("run recorded");
    path
}

/// Section 3's unstable contact sets, listed out: two or fewer feet, the
/// left three, the right three, and the four corners.
fn unstable_by_enumeration(contact: &[bool]) -> bool {
    let on: Vec<&str> = ["LF", "RF", "LC", "RC", "LB", "RB"]
        .iter()
        .zip(contact)
        .filter(|(_, c)| **c)
        .map(|(n, _)| *n)
        .collect();
    let unstable_triplets: [[&str; 3]; 6] = [
        ["LF", "LC", "LB"],
        ["RF", "RC", "RB"],
        ["LF", "RF", "LC"],
        ["LF", "RF", "RC"],
        ["LC", "LB", "RB"],
        ["RC", "LB", "RB"],
    ];
    on.len() <= 2
        || (on.len() == 3
            && unstable_triplets
                .iter()
                .any(|t| t.iter().all(|f| on.contains(f))))
}

/// Outside the convex hull, by brute force: some line through two feet has
/// every foot on one side and the point strictly on the other; fewer than
/// three non-collinear feet hold nothing up.
fn outside_by_brute_force(p: [f64; 2], feet: &[[f64; 2]]) -> bool {
    let side = |a: [f64; 2], b: [f64; 2], q: [f64; 2]| {
        (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0])
    };
    let area = feet.iter().enumerate().any(|(i, a)| {
        feet.iter()
            .enumerate()
            .any(|(j, b)| j != i && feet.iter().any(|c| side(*a, *b, *c).abs() > 1e-12))
    });
    if !area {
        return true;
    }
    for (i, a) in feet.iter().enumerate() {
        for (j, b) in feet.iter().enumerate() {
            if i == j || (a[0] == b[0] && a[1] == b[1]) {
                continue;
            }
            let all_left = feet.iter().all(|c| side(*a, *b, *c) >= -1e-12);
            if all_left && side(*a, *b, p) < -1e-12 {
                return true;
            }
        }
    }
    false
}

fn rotate(q: &nonaped_schemas::foxglove_messages::Quaternion, v: [f64; 3]) -> [f64; 3] {
    // As a rotation matrix, a different route from the analysis code's.
    let (x, y, z, w) = (q.x, q.y, q.z, q.w);
    let m = [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
        ],
        [
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ];
    std::array::from_fn(|r| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2])
}

/// Per evaluation id: gait steps, steps unstable by section 3's rule (by
/// enumeration) and steps with the centre of mass outside the support
/// polygon (by brute force), from the record's raw /sensors and /tf.
fn fractions_by_enumeration(path: &Path) -> BTreeMap<u64, (u32, u32, u32)> {
    let recording = Recording::read(path, StreamOptions::SUMMARY).expect("reads");
    let robot = recording.robot.clone().expect("robot");
    // The samples and poses as recorded, decoded whole, each /tf after its
    // /sensors.
    let mut sensors: Vec<proto::SensorSample> = Vec::new();
    let mut transforms: Vec<FrameTransforms> = Vec::new();
    for message in RecordReader::open(path).expect("opens") {
        let message = message.expect("reads");
        match message.topic() {
            "/sensors" => sensors.push(proto::SensorSample::decode(message.data).expect("decodes")),
            "/tf" => transforms.push(FrameTransforms::decode(message.data).expect("decodes")),
            _ => {}
        }
    }
    assert_eq!(sensors.len(), transforms.len());
    let mut expected: BTreeMap<u64, (u32, u32, u32)> = BTreeMap::new();
    for (sample, tf) in sensors.iter().zip(&transforms) {
        if sample.step < 10 {
            continue;
        }
        let entry = expected.entry(sample.evaluation_id).or_default();
        entry.0 += 1;
        entry.1 += u32::from(unstable_by_enumeration(&sample.foot_contact[..6]));
        let feet: Vec<[f64; 2]> = robot
            .feet
            .iter()
            .zip(&sample.foot_contact)
            .filter(|(_, c)| **c)
            .map(|(foot, _)| {
                let t = &tf.transforms[foot.body_index as usize];
                let p = foot.position_m.as_ref().expect("foot");
                let w = rotate(t.rotation.as_ref().expect("q"), [p.x, p.y, p.z]);
                let o = t.translation.as_ref().expect("t");
                [o.x + w[0], o.y + w[1]]
            })
            .collect();
        let com = sample.center_of_mass_m.as_ref().expect("com");
        entry.2 += u32::from(outside_by_brute_force([com.x, com.y], &feet));
    }
    expected
}

#[test]
fn recomputed_dynamic_fractions_match_an_independent_computation() {
    let dir = tempfile::tempdir().expect("dir");
    let path = record_run(dir.path(), "run.mcap", 4);
    let recording = Recording::read(&path, StreamOptions::SUMMARY).expect("reads");
    let expected = fractions_by_enumeration(&path);
    let output = analyze(&["dynamic-fraction", s(&path), "--format", "json"]);
    assert_success(&output);
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&output.stdout).expect("json rows");
    assert_eq!(rows.len(), recording.evaluations.len());
    let mut some_unstable = false;
    for (row, record) in rows.iter().zip(&recording.evaluations) {
        let evaluation = &record.evaluation;
        let (steps, unstable, outside) = expected[&evaluation.id];
        assert_eq!(steps, 200);
        assert_eq!(row["evaluation_id"], evaluation.id);
        assert_eq!(row["generation"], evaluation.generation);
        assert_eq!(row["genome_id"], evaluation.genome_id);
        assert_eq!(row["fitness"].as_f64(), Some(evaluation.fitness));
        assert_eq!(
            row["cycle_period"],
            record.genome.as_ref().expect("genome").cycle_period
        );
        assert_eq!(row["run"], s(&path));
        let fraction = row["dynamic_fraction"].as_f64().expect("fraction");
        assert!(
            (fraction - f64::from(unstable) / 200.0).abs() < 1e-12,
            "evaluation {}",
            evaluation.id
        );
        let support = row["dynamic_fraction_support"]
            .as_f64()
            .expect("support fraction");
        assert!(
            (support - f64::from(outside) / 200.0).abs() < 1e-12,
            "evaluation {}",
            evaluation.id
        );
        some_unstable |= unstable > 0 || outside > 0;
    }
    assert!(
        some_unstable,
        "no unstable step at all: the check would be empty"
    );
}

#[test]
fn table_csv_and_parquet_outputs_hold_the_same_rows_and_filters_select() {
    let dir = tempfile::tempdir().expect("dir");
    let path = record_run(dir.path(), "run.mcap", 8);
    let table = analyze(&["dynamic-fraction", s(&path)]);
    assert!(table.status.success());
    let text = String::from_utf8_lossy(&table.stdout);
    let header = text.lines().next().expect("header");
    for column in [
        "run",
        "evaluation_id",
        "generation",
        "genome_id",
        "fitness",
        "cycle_period",
        "dynamic_fraction",
        "dynamic_fraction_support",
    ] {
        assert!(header.contains(column), "{column} missing: {header}");
    }
    let csv = analyze(&["dynamic-fraction", s(&path), "--format", "csv"]);
    let csv = String::from_utf8_lossy(&csv.stdout).to_string();
    assert_eq!(csv.lines().count(), text.lines().count());
    let parquet = dir.path().join("df.parquet");
    assert!(
        analyze(&[
            "dynamic-fraction",
            s(&path),
            "--format",
            "parquet",
            "-o",
            s(&parquet)
        ])
        .status
        .success()
    );
    assert_eq!(&std::fs::read(&parquet).expect("parquet")[..4], b"PAR1");
    let refused = analyze(&["dynamic-fraction", s(&path), "--format", "parquet"]);
    assert_eq!(refused.status.code(), Some(1));

    let best = analyze(&[
        "dynamic-fraction",
        s(&path),
        "--format",
        "json",
        "--best",
        "3",
    ]);
    let best: Vec<serde_json::Value> = serde_json::from_slice(&best.stdout).expect("json");
    assert_eq!(best.len(), 3);
    let all: Vec<serde_json::Value> = serde_json::from_slice(
        &analyze(&["dynamic-fraction", s(&path), "--format", "json"]).stdout,
    )
    .expect("json");
    let mut fitness: Vec<f64> = all
        .iter()
        .map(|r| r["fitness"].as_f64().expect("f"))
        .collect();
    fitness.sort_by(|a, b| b.total_cmp(a));
    let mut top: Vec<f64> = best
        .iter()
        .map(|r| r["fitness"].as_f64().expect("f"))
        .collect();
    top.sort_by(|a, b| b.total_cmp(a));
    assert_eq!(top, fitness[..3]);
    let generation = analyze(&[
        "dynamic-fraction",
        s(&path),
        "--format",
        "json",
        "--generation",
        "1",
    ]);
    let generation: Vec<serde_json::Value> =
        serde_json::from_slice(&generation.stdout).expect("json");
    assert!(!generation.is_empty() && generation.iter().all(|r| r["generation"] == 1));
    let one = analyze(&[
        "dynamic-fraction",
        s(&path),
        "--format",
        "json",
        "--evaluation",
        "2",
    ]);
    let one: Vec<serde_json::Value> = serde_json::from_slice(&one.stdout).expect("json");
    assert_eq!(one.len(), 1);
    assert_eq!(one[0]["evaluation_id"], 2);

    // Two files: rows of both, read in parallel, in the order given.
    let other = record_run(dir.path(), "other.mcap", 9);
    let both = analyze(&["dynamic-fraction", s(&path), s(&other), "--format", "json"]);
    let both: Vec<serde_json::Value> = serde_json::from_slice(&both.stdout).expect("json");
    assert_eq!(both.first().expect("rows")["run"], s(&path));
    assert_eq!(both.last().expect("rows")["run"], s(&other));
}

fn assert_png(path: &Path, size: (u32, u32)) {
    let image = image::open(path).expect("PNG decodes").to_rgb8();
    assert_eq!(image.dimensions(), size, "{}", path.display());
    let inked = image.pixels().filter(|p| p.0 != [255, 255, 255]).count();
    let share = inked as f64 / f64::from(size.0 * size.1);
    assert!(
        share > 0.01,
        "{} is nearly blank ({share:.4} inked)",
        path.display()
    );
}

fn assert_svg(path: &Path) {
    let text = std::fs::read_to_string(path).expect("svg");
    let document = roxmltree::Document::parse(&text).expect("SVG parses as XML");
    assert_eq!(document.root_element().tag_name().name(), "svg");
    assert!(document.descendants().count() > 50);
}

#[test]
fn every_figure_is_drawn_as_png_and_svg() {
    let dir = tempfile::tempdir().expect("dir");
    let path = record_run(dir.path(), "run.mcap", 6);
    let other = record_run(dir.path(), "other.mcap", 7);
    for extension in ["png", "svg"] {
        let out = |name: &str| dir.path().join(format!("{name}.{extension}"));
        let runs: [Vec<String>; 4] = [
            vec![
                "footprint".into(),
                s(&path).into(),
                "--best".into(),
                "3".into(),
                "-o".into(),
                s(&out("fig8")).into(),
            ],
            vec![
                "footprint".into(),
                s(&path).into(),
                "--evaluation".into(),
                "1".into(),
                "--evaluation".into(),
                "4".into(),
                "-o".into(),
                s(&out("fig8ids")).into(),
            ],
            vec![
                "progress".into(),
                s(&path).into(),
                "-o".into(),
                s(&out("fig4")).into(),
            ],
            vec![
                "gaits".into(),
                s(&path).into(),
                s(&other).into(),
                "-o".into(),
                s(&out("fig5")).into(),
            ],
        ];
        for args in &runs {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            let output = analyze(&args);
            assert!(
                output.status.success(),
                "{args:?}: {}",
                String::from_utf8_lossy(&output.stderr)
            );
        }
        if extension == "png" {
            assert_png(&out("fig8"), (1200, 90 + 110 * 3));
            assert_png(&out("fig8ids"), (1200, 90 + 110 * 2));
            assert_png(&out("fig4"), (1000, 1100));
            assert_png(&out("fig5"), (1400, 600));
        } else {
            for name in ["fig8", "fig8ids", "fig4", "fig5"] {
                assert_svg(&out(name));
            }
        }
    }
    let bad = analyze(&["progress", s(&path), "-o", s(&dir.path().join("fig.jpg"))]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains(".png or .svg"));
}

#[test]
fn summary_export_and_urdf_describe_the_record() {
    let dir = tempfile::tempdir().expect("dir");
    let path = record_run(dir.path(), "run.mcap", 5);
    let summary = analyze(&["summary", s(&path)]);
    assert!(summary.status.success());
    let text = String::from_utf8_lossy(&summary.stdout);
    for needle in [
        "state:        finished",
        "seed 5",
        "/sensors",
        "/robot_description",
        "best:",
        "best genome:",
        "poses:        on a grid of 2^-16 m (15.259 µm), quaternion components 2^-18",
    ] {
        assert!(text.contains(needle), "{needle} missing:\n{text}");
    }
    let out = dir.path().join("tables");
    let export = analyze(&["export", s(&path), "--parquet", s(&out)]);
    assert_success(&export);
    for table in ["genomes", "evaluations", "valve_commands", "sensor_samples"] {
        let bytes = std::fs::read(out.join(format!("{table}.parquet"))).expect("table written");
        assert_eq!(&bytes[..4], b"PAR1");
    }
    let recording = Recording::read(&path, StreamOptions::SUMMARY).expect("reads");
    let rows = format!(
        "sensor_samples.parquet: {} rows",
        recording.evaluations.len() * 210
    );
    assert!(String::from_utf8_lossy(&export.stdout).contains(&rows));
    let urdf = analyze(&["urdf", s(&path)]);
    let urdf = String::from_utf8_lossy(&urdf.stdout).to_string();
    let document = roxmltree::Document::parse(&urdf).expect("URDF parses");
    let links: Vec<&str> = document
        .descendants()
        .filter(|n| n.has_tag_name("link"))
        .filter_map(|n| n.attribute("name"))
        .collect();
    assert_eq!(links.len(), 28);
    assert!(
        links.contains(&"world") && links.contains(&"front") && links.contains(&"actuator12_rod")
    );
}

fn assert_error(output: &Output, code: i32, needle: &str) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(code), "{stderr}");
    assert!(stderr.contains(needle), "{needle:?} not in {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn bad_records_get_clear_errors_and_killed_ones_exit_3() {
    let dir = tempfile::tempdir().expect("dir");
    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, "not a record").expect("write");
    assert_error(
        &analyze(&["dynamic-fraction", s(&text)]),
        1,
        "is not an MCAP file",
    );

    // An MCAP written by another tool: valid, but no /run.
    let foreign = dir.path().join("foreign.mcap");
    {
        let file = std::io::BufWriter::new(std::fs::File::create(&foreign).expect("create"));
        let mut writer = mcap::Writer::new(file).expect("writer");
        let schema = writer
            .add_schema("Other", "jsonschema", b"{}")
            .expect("schema");
        let channel = writer
            .add_channel(schema, "/camera", "json", &Default::default())
            .expect("channel");
        writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: channel,
                    sequence: 1,
                    log_time: 1,
                    publish_time: 1,
                },
                b"{}",
            )
            .expect("message");
        writer.finish().expect("finish");
    }
    assert_error(
        &analyze(&["summary", s(&foreign)]),
        1,
        "is not a Nonaped record",
    );

    // A record from a newer version of the format.
    let newer = dir.path().join("newer.mcap");
    {
        let mut recorder = Recorder::create(&newer, false, &Default::default()).expect("create");
        let run = proto::Run {
            schema_version: 99,
            ..Default::default()
        };
        recorder.write(Topic::Run, 0, &run).expect("run");
        recorder.finish().expect("finish");
    }
    assert_error(
        &analyze(&["dynamic-fraction", s(&newer)]),
        1,
        "schema version 99, newer",
    );

    let path = record_run(dir.path(), "run.mcap", 3);
    assert_error(
        &analyze(&["dynamic-fraction", s(&path), "--evaluation", "999"]),
        1,
        "has no evaluation 999",
    );
    assert_error(
        &analyze(&[
            "footprint",
            s(&path),
            "--evaluation",
            "999",
            "-o",
            s(&dir.path().join("f.png")),
        ]),
        1,
        "has no evaluation 999",
    );
    assert_eq!(analyze(&["dynamic-fraction"]).status.code(), Some(2));

    // Killed: a prefix of the record. Analysed up to the cut, with a warning, exit 3.
    let bytes = std::fs::read(&path).expect("read");
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let recovered = Recording::read(&cut, StreamOptions::SUMMARY).expect("reads");
    let output = analyze(&["dynamic-fraction", s(&cut), "--format", "json"]);
    assert_error(&output, 3, "was not finished by its writer");
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&output.stdout).expect("json");
    assert!(!rows.is_empty());
    assert_eq!(rows.len(), recovered.evaluations.len());
    let ids: Vec<u64> = rows
        .iter()
        .map(|r| r["evaluation_id"].as_u64().expect("id"))
        .collect();
    let expected: Vec<u64> = recovered
        .evaluations
        .iter()
        .map(|e| e.evaluation.id)
        .collect();
    assert_eq!(ids, expected);
}

#[test]
fn exported_tables_read_back_in_pyarrow_with_list_columns() {
    let dir = tempfile::tempdir().expect("dir");
    let path = record_run(dir.path(), "run.mcap", 12);
    let out = dir.path().join("tables");
    let export = analyze(&["export", s(&path), "--parquet", s(&out)]);
    assert_success(&export);
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/python/check_export.py"
    );
    let checked = Command::new(python())
        .arg(script)
        .arg(&path)
        .arg(&out)
        .output()
        .expect("python runs");
    assert_success(&checked);
    let report: serde_json::Value = serde_json::from_slice(&checked.stdout).expect("JSON");
    // Bred genomes carry their parents: the lists are not empty.
    assert!(report["with_parents"].as_u64() > Some(0), "{report}");
    assert!(report["sensor_samples"].as_u64() > Some(0), "{report}");
}

#[test]
fn a_damaged_record_is_analysed_up_to_the_damage_with_exit_3() {
    let dir = tempfile::tempdir().expect("dir");
    let path = record_run(dir.path(), "run.mcap", 13);
    let mut bytes = std::fs::read(&path).expect("read");
    // Flip bytes in the middle of the chunk of the fifth evaluation (each
    // evaluation is a chunk of its own); its CRC no longer matches.
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("indexed");
    let fifth_end_ns = 5 * 210 * 25_000_000;
    let chunk = summary
        .chunk_indexes
        .iter()
        .find(|c| c.message_end_time == fifth_end_ns)
        .expect("the fifth evaluation's chunk");
    let middle = (chunk.chunk_start_offset + chunk.chunk_length / 2) as usize;
    for byte in &mut bytes[middle..middle + 16] {
        *byte ^= 0x5A;
    }
    let damaged = dir.path().join("damaged.mcap");
    std::fs::write(&damaged, &bytes).expect("write");
    let output = analyze(&["dynamic-fraction", s(&damaged), "--format", "json"]);
    assert_error(&output, 3, "is damaged at byte");
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&output.stdout).expect("json");
    let ids: Vec<u64> = rows
        .iter()
        .map(|r| r["evaluation_id"].as_u64().expect("id"))
        .collect();
    assert_eq!(ids, [1, 2, 3, 4]);
    let summary = analyze(&["summary", s(&damaged)]);
    assert_eq!(summary.status.code(), Some(3));
    assert!(
        String::from_utf8_lossy(&summary.stdout).contains("recovered: damaged at byte"),
        "{}",
        String::from_utf8_lossy(&summary.stdout)
    );
}

#[test]
fn view_follow_plays_a_record_as_its_writer_adds_to_it() {
    let dir = tempfile::tempdir().expect("dir");
    let whole = record_run(dir.path(), "whole.mcap", 4);
    let expected = Recording::read(&whole, StreamOptions::SUMMARY)
        .expect("reads")
        .evaluations
        .len();
    let bytes = std::fs::read(&whole).expect("read");
    // The first part of the file, as a writer that has not finished it
    // leaves it; the rest comes later.
    let growing = dir.path().join("growing.mcap");
    let pieces = 8;
    let cut = bytes.len() / pieces;
    std::fs::write(&growing, &bytes[..cut]).expect("write");
    let rrd = dir.path().join("out.rrd");
    let child = Command::new(env!("CARGO_BIN_EXE_analyze"))
        .args(["view", "--follow", "--save", s(&rrd), s(&growing)])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("analyze starts");
    // The rest in pieces, each after the viewer has read the last (it
    // polls every 0.5 s).
    for k in 1..pieces {
        std::thread::sleep(std::time::Duration::from_millis(1200));
        use std::io::Write;
        let mut file = std::fs::OpenOptions::new()
            .append(true)
            .open(&growing)
            .expect("open");
        let end = if k + 1 == pieces {
            bytes.len()
        } else {
            (k + 1) * cut
        };
        file.write_all(&bytes[k * cut..end]).expect("append");
    }
    let output = child.wait_with_output().expect("analyze ends");
    assert_success(&output);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains(&format!("({expected} evaluations")),
        "{stderr}"
    );
    // It read on from where it stopped: about the file once (a cut chunk
    // is read again when whole), not the file from its start at each of
    // the 8 growths (which would be 4.5 times it).
    let read: u64 = stderr
        .split("read ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no bytes read in {stderr}"));
    let len = bytes.len() as u64;
    println!("followed: read {read} bytes of {len}");
    assert!(
        read >= len && read < len + len / 2,
        "read {read} bytes of {len}"
    );
    // Sent once each: the count is the record's, not more.
    assert!(std::fs::metadata(&rrd).expect("rrd").len() > 0);
}

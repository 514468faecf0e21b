//! Damaged records through every command, and records of other MCAP
//! writers.
//!
//! A corpus is made from a finished record: cut at many bytes (inside and
//! at the end of chunks, inside the first chunks), bytes flipped inside a
//! chunk's compressed data, a chunk whose CRC does not match, length fields
//! that claim 6 GiB, a record of another writer cut inside a message, a
//! foreign MCAP and an empty file. Where each chunk lies comes from the
//! file's own chunk index, so what must survive is known independently of
//! our reader: every evaluation whose chunk ends before the damage.
//!
//! Every `analyze` subcommand, `evolve best` and `evolve --resume` run on
//! each file under a 3 GiB address-space limit (so an allocation of a
//! claimed size would fail): none panics or aborts; each exits 3 and names
//! the damage and its byte offset, or exits 1 when nothing of a record is
//! readable.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use nonaped_evolve::settings::RunSettings;
use nonaped_schemas::{Completion, Recording, StreamOptions};

use crate::support::{binary, chunk_spans, python_script, record_run, small_settings};

/// A claimed length no buffer may be made of.
const HUGE: u64 = 6 << 30;

/// Where a chunk lies and whether it holds an `/evaluation`.
#[derive(Debug, Clone, Copy)]
struct Chunk {
    start: u64,
    end: u64,
    evaluation: bool,
}

fn chunks(bytes: &[u8]) -> Vec<Chunk> {
    chunk_spans(bytes)
        .iter()
        .map(|c| Chunk {
            start: c.start,
            end: c.end,
            evaluation: c.holds("/evaluation"),
        })
        .collect()
}

/// What a damaged file must read as.
#[derive(Debug)]
struct Case {
    name: String,
    path: PathBuf,
    /// `None`: nothing of a record is readable. Otherwise the evaluations
    /// that must be read (those before the damage) and where the damage or
    /// the cut is reported.
    expect: Option<(usize, Loss)>,
}

#[derive(Debug, Clone, Copy)]
enum Loss {
    /// Cut off: the readable part ends between these bytes (the end of
    /// the last whole chunk, and the start of the next or the cut: the
    /// message indexes between chunks are whole or not).
    Cut(u64, u64),
    /// Damaged: reported at this byte (the damaged chunk's start).
    Damage(u64),
}

fn put_u64(bytes: &mut [u8], at: u64, value: u64) {
    bytes[at as usize..at as usize + 8].copy_from_slice(&value.to_le_bytes());
}

/// The corpus, written into `dir` from the finished record `base`.
fn corpus(dir: &Path, base: &Path) -> Vec<Case> {
    let bytes = std::fs::read(base).expect("read");
    let chunks = chunks(&bytes);
    let evaluations_before = |offset: u64| {
        chunks
            .iter()
            .filter(|c| c.evaluation && c.end <= offset)
            .count()
    };
    // The end of the last whole chunk before `offset` (the record's data
    // section has nothing but chunks).
    let last_end = |offset: u64| {
        chunks
            .iter()
            .map(|c| c.end)
            .filter(|&end| end <= offset)
            .max()
            .unwrap_or(8)
    };
    let next_start = |offset: u64| {
        chunks
            .iter()
            .map(|c| c.start)
            .filter(|&start| start >= last_end(offset))
            .min()
            .unwrap_or(offset)
            .min(offset)
    };
    let first_readable = chunks[1].end;
    let mut cases = Vec::new();
    let mut write = |name: String, data: &[u8], expect: Option<(usize, Loss)>| {
        let path = dir.join(format!("{name}.mcap"));
        std::fs::write(&path, data).expect("write");
        cases.push(Case { name, path, expect });
    };
    write("empty".to_owned(), &[], None);
    for cut in [4u64, 100, chunks[1].start + 40] {
        write(format!("cut-at-{cut}"), &bytes[..cut as usize], None);
    }
    let evaluation_chunks: Vec<Chunk> = chunks.iter().copied().filter(|c| c.evaluation).collect();
    for (i, chunk) in evaluation_chunks.iter().enumerate() {
        // Inside the chunk (inside one of its messages) and at its end.
        for cut in [chunk.start + (chunk.end - chunk.start) / 3, chunk.end] {
            write(
                format!("cut-at-{cut}"),
                &bytes[..cut as usize],
                Some((
                    evaluations_before(cut),
                    Loss::Cut(last_end(cut), next_start(cut)),
                )),
            );
        }
        if i % 2 == 1 {
            continue;
        }
        let kept = evaluations_before(chunk.start);
        let damage = Some((kept, Loss::Damage(chunk.start)));
        let mut flipped = bytes.clone();
        let at = (chunk.start + (chunk.end - chunk.start) / 2) as usize;
        for b in &mut flipped[at..at + 16] {
            *b ^= 0x5A;
        }
        write(format!("flipped-at-{at}"), &flipped, damage);
        // The chunk's CRC of its uncompressed records: after opcode,
        // length, start and end times and uncompressed size.
        let mut crc = bytes.clone();
        crc[chunk.start as usize + 33] ^= 0xFF;
        write(format!("crc-at-{}", chunk.start), &crc, damage);
        let mut long = bytes.clone();
        put_u64(&mut long, chunk.start + 1, HUGE);
        write(format!("chunk-length-at-{}", chunk.start), &long, damage);
        let mut size = bytes.clone();
        put_u64(&mut size, chunk.start + 25, HUGE);
        write(
            format!("uncompressed-size-at-{}", chunk.start),
            &size,
            damage,
        );
    }
    // The first chunk, of schemas and channels, claiming 6 GiB: nothing
    // of a record is readable.
    let mut first = bytes.clone();
    put_u64(&mut first, chunks[0].start + 1, HUGE);
    write("first-chunk-length".to_owned(), &first, None);
    assert!(first_readable < evaluation_chunks[0].end);
    cases
}

/// A foreign MCAP: valid, but not a record of ours.
fn foreign(dir: &Path) -> PathBuf {
    let path = dir.join("foreign.mcap");
    let file = std::io::BufWriter::new(std::fs::File::create(&path).expect("create"));
    let mut writer = mcap::Writer::new(file).expect("writer");
    let channel = writer
        .add_channel(0, "/chatter", "json", &Default::default())
        .expect("channel");
    for i in 0..10u64 {
        writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: channel,
                    sequence: i as u32,
                    log_time: i,
                    publish_time: i,
                },
                br#"{"hello": "world"}"#,
            )
            .expect("write");
    }
    writer.finish().expect("finish");
    path
}

/// Every command that reads a record, on `path`, each under the
/// address-space limit; the resume goes on to `generations`.
fn every_command(path: &Path, out: &Path, generations: &str) -> Vec<(String, Output)> {
    let file = path.to_str().expect("utf-8");
    let o = |name: &str| out.join(name).to_str().expect("utf-8").to_owned();
    let commands: Vec<(&str, Vec<String>)> = vec![
        ("analyze", vec!["dynamic-fraction".into(), file.into()]),
        (
            "analyze",
            vec![
                "footprint".into(),
                file.into(),
                "--best".into(),
                "2".into(),
                "-o".into(),
                o("f.png"),
            ],
        ),
        (
            "analyze",
            vec!["progress".into(), file.into(), "-o".into(), o("p.png")],
        ),
        (
            "analyze",
            vec!["gaits".into(), file.into(), "-o".into(), o("g.png")],
        ),
        ("analyze", vec!["summary".into(), file.into()]),
        (
            "analyze",
            vec!["export".into(), "--parquet".into(), o("pq"), file.into()],
        ),
        (
            "analyze",
            vec!["urdf".into(), file.into(), "-o".into(), o("robot.urdf")],
        ),
        (
            "analyze",
            vec!["view".into(), file.into(), "--save".into(), o("v.rrd")],
        ),
        ("evolve", vec!["best".into(), file.into()]),
        (
            "evolve",
            vec![
                "--resume".into(),
                file.into(),
                "--record".into(),
                o("resumed.mcap"),
                "--force".into(),
                "--generations".into(),
                generations.into(),
            ],
        ),
    ];
    commands
        .into_iter()
        .map(|(program, args)| {
            let output = Command::new("prlimit")
                .arg(format!("--as={}", 3u64 << 30))
                .arg("--")
                .arg(binary(program))
                .args(&args)
                .output()
                .expect("runs");
            (format!("{program} {}", args[0]), output)
        })
        .collect()
}

#[test]
fn every_command_reads_every_damaged_record_up_to_the_damage_and_says_where() {
    let dir = tempfile::tempdir().expect("temp dir");
    let base = dir.path().join("base.mcap");
    let settings = RunSettings {
        generations: 2,
        ..small_settings(41)
    };
    record_run(&base, &settings, 2);
    let whole = Recording::read(&base, StreamOptions::STEPS).expect("reads");
    let mut cases = corpus(dir.path(), &base);
    cases.push(Case {
        name: "foreign".to_owned(),
        path: foreign(dir.path()),
        expect: None,
    });
    let out = dir.path().join("out");
    std::fs::create_dir(&out).expect("mkdir");
    println!("{} damaged files", cases.len());
    assert!(cases.len() >= 40, "{}", cases.len());
    let mut kinds = std::collections::BTreeSet::new();
    for (n, case) in cases.iter().enumerate() {
        // Our reader, in-process: the evaluations before the damage, and
        // the damage where it is.
        let read = Recording::read(&case.path, StreamOptions::STEPS);
        match (&case.expect, &read) {
            (None, Err(_)) => {}
            (Some((kept, loss)), Ok(recording)) => {
                assert!(
                    recording.evaluations[..] == whole.evaluations[..*kept],
                    "{}: {} evaluations read, {kept} expected",
                    case.name,
                    recording.evaluations.len()
                );
                match (loss, &recording.completion) {
                    (Loss::Cut(low, high), Completion::Truncated { offset }) => {
                        assert!(low <= offset && offset <= high, "{}: {offset}", case.name)
                    }
                    (Loss::Damage(at), Completion::Damaged { offset, .. }) => {
                        assert_eq!(offset, at, "{}: {:?}", case.name, recording.completion)
                    }
                    (_, other) => panic!("{}: {other:?}", case.name),
                }
            }
            (expect, read) => panic!("{}: expected {expect:?}, read {read:?}", case.name),
        }
        // The commands: a third of the corpus, and the first of each kind.
        let kind = case
            .name
            .split("-at-")
            .next()
            .unwrap_or_default()
            .to_owned();
        if n % 3 != 0 && !kinds.insert(kind) {
            continue;
        }
        for (command, output) in every_command(&case.path, &out, "2") {
            let stderr = String::from_utf8_lossy(&output.stderr);
            let what = format!("{command} on {}: {stderr}", case.name);
            assert!(!stderr.contains("panicked"), "{what}");
            assert!(!stderr.contains("memory allocation"), "{what}");
            let code = output.status.code();
            match &case.expect {
                None => assert_eq!(code, Some(1), "{what}"),
                Some((kept, loss)) => {
                    // Resuming reruns what followed a cut (exit 0); what
                    // followed damage is lost to the record (exit 3).
                    let expected = match (command.as_str(), loss) {
                        ("evolve --resume", Loss::Cut(..)) => 0,
                        _ => 3,
                    };
                    assert_eq!(code, Some(expected), "{what}");
                    let at = read.as_ref().map(|r| match r.completion {
                        Completion::Truncated { offset } | Completion::Damaged { offset, .. } => {
                            offset
                        }
                        Completion::Finished => 0,
                    });
                    if let Ok(at) = at {
                        assert!(stderr.contains(&format!("byte {at}")), "{what}");
                    }
                    if command == "analyze dynamic-fraction" {
                        let rows = String::from_utf8_lossy(&output.stdout).lines().count();
                        assert_eq!(rows, kept + 1, "{what}");
                    }
                }
            }
        }
    }
}

/// `base` rewritten by the official Python writer in `style`.
fn rewritten(base: &Path, style: &str) -> PathBuf {
    let path = base.with_file_name(format!("{style}.mcap"));
    python_script(
        "rewrite.py",
        &[base.as_os_str(), path.as_os_str(), style.as_ref()],
    );
    path
}

fn stdout_of(program: &str, args: &[&str]) -> String {
    let output = Command::new(binary(program))
        .args(args)
        .output()
        .expect("runs");
    assert!(
        output.status.success(),
        "{program} {args:?}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout).into_owned()
}

#[test]
fn records_of_the_python_mcap_writer_read_as_ours_in_every_command() {
    let dir = tempfile::tempdir().expect("temp dir");
    let base = dir.path().join("base.mcap");
    record_run(&base, &small_settings(42), 2);
    let ours = Recording::read(&base, StreamOptions::ALL).expect("reads");
    let fractions = stdout_of(
        "analyze",
        &["dynamic-fraction", base.to_str().expect("utf-8")],
    );
    let best = stdout_of("evolve", &["best", base.to_str().expect("utf-8")]);
    for style in ["unchunked", "lz4"] {
        let path = rewritten(&base, style);
        let file = path.to_str().expect("utf-8");
        let theirs = Recording::read(&path, StreamOptions::ALL).expect("reads");
        assert!(theirs.completion.is_finished(), "{style}");
        assert!(
            theirs.evaluations == ours.evaluations,
            "{style}: the evaluations differ"
        );
        assert_eq!(theirs.generations, ours.generations, "{style}");
        assert_eq!(theirs.checkpoints, ours.checkpoints, "{style}");
        assert_eq!(theirs.metadata, ours.metadata, "{style}");
        // The same table, but for the file's name.
        let table = stdout_of("analyze", &["dynamic-fraction", file]);
        let names = |t: &str, name: &str| {
            t.replace(name, "RUN")
                .split_whitespace()
                .collect::<Vec<_>>()
                .join(" ")
        };
        assert_eq!(
            names(&table, file),
            names(&fractions, base.to_str().expect("utf-8")),
            "{style}"
        );
        assert_eq!(stdout_of("evolve", &["best", file]), best);
        for (command, output) in every_command(&path, dir.path(), "4") {
            let stderr = String::from_utf8_lossy(&output.stderr);
            assert_eq!(
                output.status.code(),
                Some(0),
                "{command} on {style}: {stderr}"
            );
        }
        // Resumed into a longer run, as one of ours would be.
        let resumed = Recording::read(&dir.path().join("resumed.mcap"), StreamOptions::SUMMARY)
            .expect("reads");
        assert_eq!(resumed.generations.len(), 4);
        let evaluations = |r: &Recording| -> Vec<_> {
            r.evaluations.iter().map(|e| e.evaluation.clone()).collect()
        };
        assert!(
            evaluations(&resumed)[..ours.evaluations.len()] == evaluations(&ours)[..],
            "{style}"
        );
    }
    // Cut inside a message of the unchunked file: read up to it.
    let unchunked = std::fs::read(dir.path().join("unchunked.mcap")).expect("read");
    let cut = dir.path().join("unchunked-cut.mcap");
    std::fs::write(&cut, &unchunked[..unchunked.len() * 2 / 3]).expect("write");
    let part = Recording::read(&cut, StreamOptions::STEPS).expect("reads");
    assert!(matches!(part.completion, Completion::Truncated { .. }));
    assert!(!part.evaluations.is_empty());
    let kept = part.evaluations.len();
    assert_eq!(
        part.evaluations[..],
        Recording::read(&base, StreamOptions::STEPS)
            .expect("reads")
            .evaluations[..kept]
    );
    let output = Command::new(binary("analyze"))
        .args(["summary", cut.to_str().expect("utf-8")])
        .output()
        .expect("runs");
    assert_eq!(output.status.code(), Some(3));
}

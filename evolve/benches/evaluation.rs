//! One evaluation (expand a genome, simulate 210 control steps); one
//! robot's trial simulated as a calibration sees it (the gait, then the
//! daemon's settle retracted, contacts read as the sensors read them: each
//! parameter set a calibration or a model step tries simulates every
//! fitted trial from `--replicas` starts, so 12 × 3 of these); one
//! generation (30 new genomes evaluated and recorded, on 1 and 2 threads:
//! the 2-core speed-up, and the record's size per evaluation) with the
//! default robot parameters; and that generation recorded to a file on disk
//! with and without syncing it after every evaluation.
//!
//! cargo bench -p nonaped-evolve --bench evaluation

use std::io::Cursor;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use nonaped_capture::sim::{SimRobot, Start};
use nonaped_evolve::run_loop::evolve;
use nonaped_evolve::session::{RecordOptions, RunPlan, record_run};
use nonaped_evolve::settings::{Mode, RecordSettings, RunSettings};
use nonaped_schemas::contract::{DEFAULT_POSE_GRID_BITS, Observation};
use nonaped_schemas::params::RobotParams;
use nonaped_schemas::{Recorder, proto};
use rand::SeedableRng;

/// As the `evolve` binary runs: see docs/design.md, "Speed".
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn evaluation(c: &mut Criterion) {
    let robot = SimRobot::new(RobotParams::default()).expect("defaults valid");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let genomes: Vec<_> = (0..8)
        .map(|_| nonaped_evolve::ga::random_genome(&mut rng))
        .collect();
    let mut group = c.benchmark_group("evaluation");
    group.sample_size(20);
    group.throughput(Throughput::Elements(1));
    let mut next = 0;
    group.bench_function("one_genome_one_core", |b| {
        b.iter(|| {
            let genome = &genomes[next % genomes.len()];
            next += 1;
            robot.simulate(&genome.expand()).expect("trial")
        })
    });
    let observation = Observation::DEFAULT;
    group.bench_function("one_robot_trial_observed_one_core", |b| {
        b.iter(|| {
            let genome = &genomes[next % genomes.len()];
            next += 1;
            robot
                .simulate_observed(&genome.expand(), &observation, Start::REST)
                .expect("trial")
        })
    });
    group.finish();
}

/// One generation recorded with `threads`, into memory, its poses on the
/// grid of `pose_grid_bits`: the record's bytes.
fn record_generation(threads: usize, pose_grid_bits: u32) -> Vec<u8> {
    let settings = RunSettings {
        seed: 7,
        generations: 1,
        record: RecordSettings { pose_grid_bits },
        ..RunSettings::default()
    };
    let mut robot = SimRobot::new(RobotParams::default()).expect("defaults valid");
    let mut recorder =
        Recorder::new(Cursor::new(Vec::new()), &Default::default()).expect("recorder");
    recorder
        .write_run(&settings.run_message(proto::RobotKind::Sim, Mode::Evolve))
        .expect("/run");
    evolve(&settings, &mut robot, &mut recorder, threads, &mut |_| {}).expect("generation");
    recorder.finish().expect("finish").0.into_inner()
}

/// The 2-core speed-up is `30_genomes_recorded/2` against `/1`; the record's
/// size is printed beside it (criterion times, it does not weigh), with
/// what a default run of 30 generations comes to at that rate, for the
/// default pose grid and for exact poses.
fn generation(c: &mut Criterion) {
    for (what, bits) in [("default", DEFAULT_POSE_GRID_BITS), ("exact poses", 0)] {
        let bytes = record_generation(2, bits).len() as f64;
        let per_evaluation = bytes / 30.0;
        // A default run evaluates 30 genomes, then the slots each
        // generation's breeding replaced: seed 1 evaluates 519.
        eprintln!(
            "record size ({what}): {:.2} MiB for 30 evaluations, {:.1} KiB an evaluation; a default run of 519 evaluations: {:.0} MiB",
            bytes / 1048576.0,
            per_evaluation / 1024.0,
            per_evaluation * 519.0 / 1048576.0
        );
    }
    let mut group = c.benchmark_group("generation");
    group.sample_size(10);
    group.throughput(Throughput::Elements(30));
    for threads in [1usize, 2] {
        group.bench_with_input(
            BenchmarkId::new("30_genomes_recorded", threads),
            &threads,
            |b, &threads| b.iter(|| record_generation(threads, DEFAULT_POSE_GRID_BITS)),
        );
    }
    group.finish();
}

/// The cost of durability: a generation recorded to a file on this
/// machine's disk (under the target directory), synced after each of its 30
/// evaluations or not.
fn durability(c: &mut Criterion) {
    let dir = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).expect("temp dir");
    let path = dir.path().join("bench.mcap");
    let mut group = c.benchmark_group("durability");
    group.sample_size(10);
    group.throughput(Throughput::Elements(30));
    for sync in [true, false] {
        let name = if sync { "synced" } else { "not_synced" };
        group.bench_function(BenchmarkId::new("30_genomes_to_disk", name), |b| {
            b.iter(|| {
                let settings = RunSettings {
                    seed: 7,
                    generations: 1,
                    ..RunSettings::default()
                };
                let mut robot = SimRobot::new(RobotParams::default()).expect("defaults valid");
                let options = RecordOptions {
                    overwrite: true,
                    sync,
                    ..RecordOptions::new(&path, 2, "bench")
                };
                record_run(RunPlan::new(settings), &mut robot, &options, &mut |_| {})
                    .expect("generation")
            })
        });
    }
    group.finish();
}

criterion_group!(benches, evaluation, generation, durability);
criterion_main!(benches);

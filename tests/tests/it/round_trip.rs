//! What a record holds equals what was run, checked by computing the
//! expectations here from the recorded genomes and samples.

use std::collections::BTreeMap;

use nonaped_schemas::foxglove_messages::FrameTransforms;
use nonaped_schemas::{Completion, RecordReader, Recording, StreamOptions, proto};
use prost::Message;

use crate::support::{record_run, small_settings};

/// Fig. 3's rule, written out independently of the genome code: valve i
/// holds init_i for steps 0-9, then init_i XOR ((s mod c) < a_i) at gait step s.
fn expected_valves(genome: &proto::Genome, step: u32) -> u32 {
    (0..24).fold(0, |word, valve| {
        let init = genome.init[valve] == 1;
        let on = if step < 10 {
            init
        } else {
            init ^ ((step - 10) % genome.cycle_period < genome.switch_a[valve])
        };
        word | (u32::from(on) << valve)
    })
}

#[test]
fn every_evaluation_has_its_210_commands_and_samples_matching_genome_and_fitness() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("run.mcap");
    let summary = record_run(&path, &small_settings(11), 2);
    let recording = Recording::read(&path, StreamOptions::STEPS).expect("reads");
    assert_eq!(recording.completion, Completion::Finished);
    assert_eq!(recording.evaluations.len() as u64, summary.evaluations);
    assert!(recording.evaluations.len() >= 8);

    for record in &recording.evaluations {
        let evaluation = &record.evaluation;
        assert_eq!(evaluation.status(), proto::EvaluationStatus::Ok);
        let genome = record.genome.as_ref().expect("its genome");
        assert_eq!(genome.id, evaluation.genome_id);
        assert!(
            genome
                .switch_a
                .iter()
                .zip(&genome.switch_b)
                .all(|(a, b)| a + b == genome.cycle_period)
        );
        let commands = &record.commands;
        let samples = &record.samples;
        assert_eq!(commands.len(), 210, "evaluation {}", evaluation.id);
        assert_eq!(samples.len(), 210, "evaluation {}", evaluation.id);
        for (step, (command, sample)) in commands.iter().zip(samples.iter()).enumerate() {
            let (command, sample) = (&command.command, &sample.sample);
            assert_eq!(command.evaluation_id, evaluation.id);
            assert_eq!(command.step as usize, step);
            assert_eq!(sample.step as usize, step);
            assert_eq!(
                command.valves,
                expected_valves(genome, step as u32),
                "evaluation {} step {step}",
                evaluation.id
            );
            assert_eq!(sample.foot_contact.len(), 9);
            assert_eq!(sample.actuator_extension_m.len(), 12);
        }
        // docs/record.md: fitness = centre-of-mass x at the end of step 209 minus at step 9.
        let x = |step: usize| samples[step].sample.center_of_mass_m.x;
        assert_eq!(
            evaluation.fitness,
            x(209) - x(9),
            "evaluation {}",
            evaluation.id
        );
    }
    // The summary's best is the best recorded evaluation.
    let best = recording
        .evaluations
        .iter()
        .map(|e| e.evaluation.fitness)
        .fold(f64::NEG_INFINITY, f64::max);
    assert_eq!(summary.best_fitness, best);
}

#[test]
fn generations_summarise_the_population_and_checkpoints_can_resume_it() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("run.mcap");
    let settings = small_settings(5);
    record_run(&path, &settings, 1);
    let recording = Recording::read(&path, StreamOptions::SUMMARY).expect("reads");
    assert_eq!(recording.generations.len(), 3);
    assert_eq!(recording.checkpoints.len(), 3);
    let fitness: BTreeMap<u64, f64> = recording
        .evaluations
        .iter()
        .map(|e| (e.evaluation.genome_id, e.evaluation.fitness))
        .collect();
    for generation in &recording.generations {
        assert_eq!(generation.population.len(), 8);
        let values: Vec<f64> = generation.population.iter().map(|id| fitness[id]).collect();
        assert_eq!(values, generation.fitness);
        let best = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(generation.best_fitness, best);
        assert_eq!(fitness[&generation.best_genome_id], best);
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        assert!((generation.mean_fitness - mean).abs() < 1e-12);
    }
    // Best fitness never falls: the top five are shielded.
    for pair in recording.generations.windows(2) {
        assert!(pair[1].best_fitness >= pair[0].best_fitness);
    }
    let last = recording.checkpoints.last().expect("checkpoint");
    assert_eq!(last.next_generation, 3);
    assert_eq!(last.population.len(), 8);
    let rng = last.rng.as_ref().expect("rng state");
    assert_eq!(rng.seed.len(), 32);
    assert_eq!(rng.word_pos.len(), 16);
    assert_eq!(last.total_evaluations, recording.evaluations.len() as u64);
    // Every slot of a checkpoint holds a valid genome.
    for slot in &last.population {
        let genome = slot.genome.as_ref().expect("genome");
        assert_eq!(genome.init.len(), 24);
        assert!(
            genome
                .switch_a
                .iter()
                .zip(&genome.switch_b)
                .all(|(a, b)| a + b == genome.cycle_period)
        );
    }
}

#[test]
fn transforms_name_every_body_of_the_robot_description_with_unit_quaternions() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("run.mcap");
    let settings = nonaped_evolve::settings::RunSettings {
        generations: 1,
        ..small_settings(2)
    };
    record_run(&path, &settings, 1);
    let recording = Recording::read(&path, StreamOptions::SUMMARY).expect("reads");
    let robot = recording.robot.as_ref().expect("/robot");
    assert_eq!(robot.bodies.len(), 27);
    let total: f64 = robot.bodies.iter().map(|b| b.mass_kg).sum();
    assert!((total - 8.97).abs() < 1e-9);
    let names: Vec<&str> = robot.bodies.iter().map(|b| b.name.as_str()).collect();
    // The /tf and /sensors messages as recorded, decoded whole.
    let mut transforms: Vec<FrameTransforms> = Vec::new();
    let mut samples: Vec<proto::SensorSample> = Vec::new();
    for message in RecordReader::open(&path).expect("opens") {
        let message = message.expect("reads");
        match message.topic() {
            "/tf" => transforms.push(FrameTransforms::decode(message.data).expect("decodes")),
            "/sensors" => samples.push(proto::SensorSample::decode(message.data).expect("decodes")),
            _ => {}
        }
    }
    assert_eq!(samples.len(), 210 * recording.evaluations.len());
    assert_eq!(transforms.len(), samples.len());
    for (message, sample) in transforms.iter().zip(&samples) {
        let children: Vec<&str> = message
            .transforms
            .iter()
            .map(|t| t.child_frame_id.as_str())
            .collect();
        assert_eq!(children, names);
        for transform in &message.transforms {
            assert_eq!(transform.parent_frame_id, "world");
            let q = transform.rotation.as_ref().expect("rotation");
            let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
            assert!((norm - 1.0).abs() < 1e-5, "quaternion norm {norm}");
        }
        // The marker rides on the front section's upper foot: it is above
        // the front section's origin.
        let front = message.transforms[0]
            .translation
            .as_ref()
            .expect("translation");
        let marker = sample.marker_m.as_ref().expect("marker");
        assert!(marker.z > front.z);
    }
}

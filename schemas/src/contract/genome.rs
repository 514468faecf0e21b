//! The genome (section 2, Fig. 3): a 3 × 24 integer matrix. Row 0 the
//! initial valve bits, rows 1 and 2 per valve the times `a` and `b` with
//! `a + b = c`, one cycle period `c` in [10, 100] for all valves.
//!
//! Its two outside forms are the `/genome` message and the JSON form
//! `{"init": [24], "switch_a": [24], "switch_b": [24]}` that `evolve replay`
//! reads and `evolve best` prints.

use serde::{Deserialize, Serialize};

use super::{GAIT_STEPS, INIT_STEPS, VALVE_COUNT, ValveSchedule};
use crate::proto;

/// Shortest cycle period (section 2).
pub const MIN_CYCLE_PERIOD: u32 = 10;
/// Longest cycle period (section 2).
pub const MAX_CYCLE_PERIOD: u32 = 100;

/// A valid genome: every column's `a + b` equals the cycle period.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Genome {
    init: [bool; VALVE_COUNT],
    switch_a: [u32; VALVE_COUNT],
    cycle_period: u32,
}

/// Why a matrix is not a genome.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GenomeError {
    #[error("row {row} ({name}) has {len} values, expected {VALVE_COUNT}")]
    Shape {
        row: usize,
        name: &'static str,
        len: usize,
    },
    #[error("init[{valve}] = {value}: initial valve bits must be 0 or 1")]
    Bit { valve: usize, value: u32 },
    #[error(
        "valve {valve}: a + b = {sum}, but valve 1 has a + b = {period}; all valves share one cycle period"
    )]
    Period { valve: usize, sum: u32, period: u32 },
    #[error("cycle period {0} is outside [{MIN_CYCLE_PERIOD}, {MAX_CYCLE_PERIOD}]")]
    PeriodRange(u32),
    #[error("valve {valve}: a = {a} must be in [1, c - 1] = [1, {max}]")]
    Switch { valve: usize, a: u32, max: u32 },
    #[error("the genome's cycle_period field says {field}, its rows say {rows}")]
    RecordedPeriod { field: u32, rows: u32 },
    #[error("{0}; a genome is {{\"init\": [24 × 0/1], \"switch_a\": [24], \"switch_b\": [24]}}")]
    Json(String),
}

/// The JSON form, `{"init": [24], "switch_a": [24], "switch_b": [24]}`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GenomeJson {
    pub init: Vec<u32>,
    pub switch_a: Vec<u32>,
    pub switch_b: Vec<u32>,
}

impl Genome {
    /// A genome from its three rows, validated.
    pub fn from_rows(
        init: &[u32],
        switch_a: &[u32],
        switch_b: &[u32],
    ) -> Result<Genome, GenomeError> {
        for (row, name, values) in [
            (0, "init", init),
            (1, "switch_a", switch_a),
            (2, "switch_b", switch_b),
        ] {
            if values.len() != VALVE_COUNT {
                return Err(GenomeError::Shape {
                    row,
                    name,
                    len: values.len(),
                });
            }
        }
        if let Some((valve, &value)) = init.iter().enumerate().find(|(_, v)| **v > 1) {
            return Err(GenomeError::Bit { valve, value });
        }
        let period = switch_a[0].saturating_add(switch_b[0]);
        for valve in 0..VALVE_COUNT {
            let sum = switch_a[valve].saturating_add(switch_b[valve]);
            if sum != period {
                return Err(GenomeError::Period {
                    valve: valve + 1,
                    sum,
                    period,
                });
            }
        }
        if !(MIN_CYCLE_PERIOD..=MAX_CYCLE_PERIOD).contains(&period) {
            return Err(GenomeError::PeriodRange(period));
        }
        let mut a = [0; VALVE_COUNT];
        for valve in 0..VALVE_COUNT {
            if !(1..period).contains(&switch_a[valve]) {
                return Err(GenomeError::Switch {
                    valve: valve + 1,
                    a: switch_a[valve],
                    max: period - 1,
                });
            }
            a[valve] = switch_a[valve];
        }
        Ok(Genome {
            init: std::array::from_fn(|i| init[i] == 1),
            switch_a: a,
            cycle_period: period,
        })
    }

    /// The nearest valid genome to these parts: the period clamped to
    /// [10, 100], then every `a` to [1, c − 1]. The GA's operators build
    /// their genomes with it; for parts already valid it changes nothing.
    pub fn clamped(
        init: [bool; VALVE_COUNT],
        switch_a: [u32; VALVE_COUNT],
        cycle_period: u32,
    ) -> Genome {
        let cycle_period = cycle_period.clamp(MIN_CYCLE_PERIOD, MAX_CYCLE_PERIOD);
        Genome {
            init,
            switch_a: switch_a.map(|a| a.clamp(1, cycle_period - 1)),
            cycle_period,
        }
    }

    /// The cycle period `c`.
    pub fn cycle_period(&self) -> u32 {
        self.cycle_period
    }

    /// Row 0: initial valve bits.
    pub fn init(&self) -> &[bool; VALVE_COUNT] {
        &self.init
    }

    /// Row 1: `a` per valve.
    pub fn switch_a(&self) -> &[u32; VALVE_COUNT] {
        &self.switch_a
    }

    /// Row 2: `b = c - a` per valve.
    pub fn switch_b(&self) -> [u32; VALVE_COUNT] {
        self.switch_a.map(|a| self.cycle_period - a)
    }

    /// Valve `i`'s state at control step `step` (0-based, 0-9 initialisation).
    ///
    /// Fig. 3: during initialisation each valve holds its row-0 bit; when the
    /// gait starts it inverts, holds for `a` steps, switches back for `b`
    /// steps, and repeats with period `c`.
    pub fn valve_at(&self, valve: usize, step: u32) -> bool {
        let init = self.init[valve];
        if step < INIT_STEPS {
            return init;
        }
        let s = step - INIT_STEPS;
        init ^ (s % self.cycle_period < self.switch_a[valve])
    }

    /// The valve word of control step `step`.
    pub fn valves_at(&self, step: u32) -> u32 {
        (0..VALVE_COUNT).fold(0u32, |word, valve| {
            word | u32::from(self.valve_at(valve, step)) << valve
        })
    }

    /// The 24-bit valve word of each of the 210 control steps.
    pub fn expand(&self) -> ValveSchedule {
        let steps = (0..INIT_STEPS + GAIT_STEPS)
            .map(|step| self.valves_at(step))
            .collect();
        // 210 words of 24 bits each: the one shape a schedule has.
        ValveSchedule::from_valid(steps)
    }

    /// The JSON form.
    pub fn to_json(&self) -> GenomeJson {
        GenomeJson {
            init: self.init.iter().map(|&b| u32::from(b)).collect(),
            switch_a: self.switch_a.to_vec(),
            switch_b: self.switch_b().to_vec(),
        }
    }

    /// Validates the JSON form.
    pub fn from_json(json: &GenomeJson) -> Result<Genome, GenomeError> {
        Genome::from_rows(&json.init, &json.switch_a, &json.switch_b)
    }

    /// The JSON form as text, on one line.
    pub fn to_json_string(&self) -> String {
        // A struct of three integer lists always serialises.
        serde_json::to_string(&self.to_json()).unwrap_or_default()
    }

    /// Parses and validates the JSON form's text.
    pub fn from_json_str(text: &str) -> Result<Genome, GenomeError> {
        let json: GenomeJson =
            serde_json::from_str(text).map_err(|err| GenomeError::Json(err.to_string()))?;
        Genome::from_json(&json)
    }

    /// Reads the genome of a recorded `/genome` message (or a checkpoint's slot).
    pub fn from_proto(message: &proto::Genome) -> Result<Genome, GenomeError> {
        let genome = Genome::from_rows(&message.init, &message.switch_a, &message.switch_b)?;
        if genome.cycle_period != message.cycle_period {
            return Err(GenomeError::RecordedPeriod {
                field: message.cycle_period,
                rows: genome.cycle_period,
            });
        }
        Ok(genome)
    }

    /// The `/genome` message of this genome: its rows and cycle period, the
    /// other fields (id, generation, lineage) left for the caller.
    pub fn to_proto(&self) -> proto::Genome {
        let json = self.to_json();
        proto::Genome {
            cycle_period: self.cycle_period,
            init: json.init,
            switch_a: json.switch_a,
            switch_b: json.switch_b,
            ..Default::default()
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Any valid genome.
    pub(crate) fn arb_genome() -> impl Strategy<Value = Genome> {
        (MIN_CYCLE_PERIOD..=MAX_CYCLE_PERIOD)
            .prop_flat_map(|c| {
                (
                    Just(c),
                    proptest::collection::vec(1..c, VALVE_COUNT),
                    proptest::collection::vec(any::<bool>(), VALVE_COUNT),
                )
            })
            .prop_map(|(c, a, init)| {
                let b: Vec<u32> = a.iter().map(|a| c - a).collect();
                let init: Vec<u32> = init.into_iter().map(u32::from).collect();
                Genome::from_rows(&init, &a, &b).expect("valid by construction")
            })
    }

    /// Fig. 3's example genome: valve 1 (init 1, a = 24, b = 36), valve 2
    /// (init 0, a = 1, b = 59), valve 3 (0, 30, 30), valve 24 (1, 15, 45).
    fn fig3() -> Genome {
        let mut init = vec![0; 24];
        let mut a = vec![30; 24];
        init[0] = 1;
        a[0] = 24;
        a[1] = 1;
        init[23] = 1;
        a[23] = 15;
        let b: Vec<u32> = a.iter().map(|a| 60 - a).collect();
        Genome::from_rows(&init, &a, &b).expect("Fig. 3 genome is valid")
    }

    #[test]
    fn fig3_expansion_matches_the_paper_at_the_steps_it_shows() {
        let genome = fig3();
        // Fig. 3's columns, steps counted from 1: (step, valve 1, valve 2).
        // The figure's 84t/85t columns read 0/1 for valve 1, which the
        // figure's own rule puts at 94t/95t (second cycle: 71t + 24 = 95t);
        // we check the rule there and the figure's 84t value, which agrees.
        let shown: [(u32, bool, bool); 10] = [
            (1, true, false),
            (10, true, false),
            (11, false, true),
            (12, false, false),
            (34, false, false),
            (35, true, false),
            (70, true, false),
            (71, false, true),
            (72, false, false),
            (84, false, false),
        ];
        for (step, v1, v2) in shown {
            assert_eq!(genome.valve_at(0, step - 1), v1, "valve 1 at {step}t");
            assert_eq!(genome.valve_at(1, step - 1), v2, "valve 2 at {step}t");
        }
        assert!(!genome.valve_at(0, 94 - 1) && genome.valve_at(0, 95 - 1));
        assert!(genome.valve_at(0, 130 - 1), "valve 1 at 130t");
        assert!(!genome.valve_at(1, 130 - 1), "valve 2 at 130t");
        // docs/design.md: valve 2 is on at 11 and 71 and off at 12 and 72.
        let schedule = genome.expand();
        for (step, on) in [(11, true), (71, true), (12, false), (72, false)] {
            assert_eq!(
                schedule.steps()[step - 1] >> 1 & 1 == 1,
                on,
                "valve 2 at {step}t"
            );
        }
    }

    #[test]
    fn expansion_is_periodic_with_the_cycle_period_and_inverts_at_the_gait_start() {
        let genome = fig3();
        let steps = genome.expand();
        let steps = steps.steps();
        assert_eq!(steps.len(), 210);
        for step in 10..150 {
            assert_eq!(steps[step], steps[step + 60], "step {step}");
        }
        // At the first gait step every valve is the inverse of its init bit.
        assert_eq!(steps[10], !steps[9] & 0xFF_FFFF);
    }

    #[test]
    fn bad_genomes_are_refused_with_what_is_wrong() {
        let ok_a = vec![5u32; 24];
        let ok_b = vec![15u32; 24];
        let init = vec![0u32; 24];
        assert!(matches!(
            Genome::from_rows(&init[..23], &ok_a, &ok_b),
            Err(GenomeError::Shape {
                row: 0,
                len: 23,
                ..
            })
        ));
        let mut bad_b = ok_b.clone();
        bad_b[7] = 16;
        assert_eq!(
            Genome::from_rows(&init, &ok_a, &bad_b),
            Err(GenomeError::Period {
                valve: 8,
                sum: 21,
                period: 20
            })
        );
        let a9 = vec![4u32; 24];
        let b9 = vec![5u32; 24];
        assert_eq!(
            Genome::from_rows(&init, &a9, &b9),
            Err(GenomeError::PeriodRange(9))
        );
        let a0 = vec![0u32; 24];
        let b0 = vec![20u32; 24];
        assert!(matches!(
            Genome::from_rows(&init, &a0, &b0),
            Err(GenomeError::Switch { valve: 1, a: 0, .. })
        ));
        let mut bits = init.clone();
        bits[3] = 2;
        assert_eq!(
            Genome::from_rows(&bits, &ok_a, &ok_b),
            Err(GenomeError::Bit { valve: 3, value: 2 })
        );
        let huge = vec![u32::MAX; 24];
        assert!(Genome::from_rows(&init, &huge, &huge).is_err());
        assert!(matches!(
            Genome::from_json_str("init = 3"),
            Err(GenomeError::Json(_))
        ));
        assert!(matches!(
            Genome::from_json_str(r#"{"init": [], "switch_a": [], "switch_b": [], "c": 3}"#),
            Err(GenomeError::Json(_))
        ));
        let mut message = fig3().to_proto();
        message.cycle_period = 61;
        assert_eq!(
            Genome::from_proto(&message),
            Err(GenomeError::RecordedPeriod {
                field: 61,
                rows: 60
            })
        );
    }

    #[test]
    fn clamping_gives_the_nearest_valid_genome() {
        let genome = Genome::clamped([true; 24], [0; 24], 5);
        assert_eq!(genome.cycle_period(), MIN_CYCLE_PERIOD);
        assert_eq!(genome.switch_a(), &[1; 24]);
        let genome = Genome::clamped([false; 24], [500; 24], 250);
        assert_eq!(genome.cycle_period(), MAX_CYCLE_PERIOD);
        assert_eq!(genome.switch_a(), &[99; 24]);
        assert_eq!(
            Genome::clamped(*fig3().init(), *fig3().switch_a(), 60),
            fig3()
        );
    }

    proptest! {
        #[test]
        fn genome_json_and_message_round_trip(genome in arb_genome()) {
            let text = genome.to_json_string();
            prop_assert_eq!(Genome::from_json_str(&text).expect("parses"), genome.clone());
            // The text is the documented form, whatever wrote it.
            let value: serde_json::Value = serde_json::from_str(&text).expect("JSON");
            prop_assert_eq!(value["switch_b"].as_array().map(Vec::len), Some(24));
            let message = genome.to_proto();
            prop_assert_eq!(Genome::from_proto(&message).expect("valid"), genome.clone());
            let bytes = prost::Message::encode_to_vec(&message);
            let decoded = <proto::Genome as prost::Message>::decode(bytes.as_slice()).expect("decodes");
            prop_assert_eq!(Genome::from_proto(&decoded).expect("valid"), genome);
        }
    }
}

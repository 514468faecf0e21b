//! Any text as a genome's JSON: refused with an error, or a genome that
//! expands to a schedule and reads back from its own JSON and protobuf.

#![no_main]

use libfuzzer_sys::fuzz_target;
use nonaped_schemas::contract::Genome;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(genome) = Genome::from_json_str(text) else {
        return;
    };
    let schedule = genome.expand();
    assert_eq!(schedule.steps().len(), 210);
    let again = Genome::from_json_str(&genome.to_json_string()).expect("its own JSON reads");
    assert_eq!(again, genome);
    let back = Genome::from_proto(&genome.to_proto()).expect("its own message reads");
    assert_eq!(back, genome);
});

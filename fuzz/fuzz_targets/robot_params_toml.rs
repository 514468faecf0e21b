//! Any text as robot parameters: refused with an error, or parameters that
//! validate and read back from their own TOML.

#![no_main]

use libfuzzer_sys::fuzz_target;
use nonaped_schemas::params::RobotParams;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(params) = RobotParams::from_toml_str(text) else {
        return;
    };
    params.validate().expect("accepted parameters are valid");
    let again = RobotParams::from_toml_str(&params.to_toml_string()).expect("its own TOML reads");
    assert_eq!(again, params);
});

//! Compiles `proto/nonaped/v1/*.proto` with protox (no system `protoc`) and
//! generates the Rust types with prost-build. The FileDescriptorSet is kept
//! in `OUT_DIR/nonaped_descriptor.bin` and embedded as every channel's schema;
//! `control.proto`, the robot link's protocol, is generated but not embedded
//! (`nonaped-capture` generates its gRPC services).

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let files = [
        "proto/nonaped/v1/common.proto",
        "proto/nonaped/v1/model.proto",
        "proto/nonaped/v1/run.proto",
        "proto/nonaped/v1/genome.proto",
        "proto/nonaped/v1/trial.proto",
        "proto/nonaped/v1/evaluation.proto",
        "proto/nonaped/v1/checkpoint.proto",
        "proto/nonaped/v1/camera.proto",
    ];
    // The robot's link protocol: generated here with the record's types,
    // but not embedded in records.
    let control = "proto/nonaped/v1/control.proto";
    for file in files.iter().chain([&control]) {
        println!("cargo:rerun-if-changed={file}");
    }
    let fds = protox::compile(files, ["proto"])?;
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out_dir.join("nonaped_descriptor.bin"),
        prost::Message::encode_to_vec(&fds),
    )?;
    let all: Vec<&str> = files.iter().copied().chain([control]).collect();
    prost_build::Config::new().compile_fds(protox::compile(all, ["proto"])?)?;
    Ok(())
}

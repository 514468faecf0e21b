//! Generates the robot link's gRPC services (`control.proto` in
//! nonaped-schemas) with tonic; their messages are nonaped-schemas' own.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let proto = "../schemas/proto";
    let control = "../schemas/proto/nonaped/v1/control.proto";
    println!("cargo:rerun-if-changed={control}");
    let fds = protox::compile([control], [proto])?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .extern_path(".nonaped.v1", "::nonaped_schemas::proto")
        .compile_fds(fds)?;
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto/irl.proto");
    let descriptors = protox::compile(["proto/irl.proto"], ["proto"])?;
    // Progress is also kept in the server's job store and in checkpoints.
    tonic_prost_build::configure()
        .type_attribute("irl.v1.Progress", "#[derive(serde::Serialize, serde::Deserialize)] #[serde(default)]")
        .compile_fds(descriptors)?;
    Ok(())
}

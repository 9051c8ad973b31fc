fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=irl/v1/irl.proto");
    let descriptors = protox::compile(["irl/v1/irl.proto"], ["."])?;
    // A policy's weights go to every worker that takes a task of its
    // version: as `Bytes`, each send shares one buffer instead of copying
    // the whole policy (a thousand workers, a thousand copies).
    tonic_prost_build::configure().bytes(".irl.v1.PolicyWeights.safetensors").compile_fds(descriptors)?;
    Ok(())
}

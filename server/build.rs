//! The binaries find libtorch without LD_LIBRARY_PATH: torch-sys's build
//! script says where the libtorch it linked lives, and that directory goes
//! into the binaries' RUNPATH (with `$ORIGIN/../lib`, for an installed
//! layout such as the container image's, which also sets LD_LIBRARY_PATH).

fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(dir) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg-bins=-Wl,-rpath,{dir}");
    }
    println!("cargo:rustc-link-arg-bins=-Wl,-rpath,$ORIGIN/../lib");
}

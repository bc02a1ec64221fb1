//! Embeds an rpath to the native libraries (libtorch, libmujoco) so that the binary and the
//! test executables run without LD_LIBRARY_PATH, and fails early with a fix-it message when
//! the dependency cache is missing.
use std::path::Path;

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let hint = "run `make deps` (it runs .ci/fetch-deps), or build through `make build`";
    let torch = std::env::var("LIBTORCH").unwrap_or_else(|_| panic!("LIBTORCH is not set: {hint}"));
    let mujoco = std::env::var("MUJOCO_DYNAMIC_LINK_DIR")
        .unwrap_or_else(|_| panic!("MUJOCO_DYNAMIC_LINK_DIR is not set: {hint}"));
    let torch_lib = Path::new(&torch).join("lib");
    for needed in [
        torch_lib.join("libtorch_cpu.so"),
        torch_lib.join("libcudart.so.13"),
        Path::new(&mujoco).join("libmujoco.so.3.17.0"),
    ] {
        if !needed.exists() {
            panic!("{} is missing: {hint}", needed.display());
        }
    }
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", torch_lib.display());
    println!("cargo:rustc-link-arg=-Wl,-rpath,{mujoco}");
}

// Included (include!) by the build scripts of the two packages whose binaries link libtorch: fomo-eval
// (the CLI and its integration tests) and fomo-fomovla (its own test binaries). tch's torch-sys finds
// libtorch through LIBTORCH (.cargo/config.toml: .deps/libtorch, which scripts/libtorch.sh fills).

/// Bakes libtorch's location into the binaries (they run without LD_LIBRARY_PATH) and, for a CUDA
/// libtorch, makes sure libtorch_cuda.so is loaded at all.
fn link_libtorch() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    let Ok(libtorch) = std::env::var("LIBTORCH") else { return };
    let lib = std::path::Path::new(&libtorch).join("lib");
    let lib = lib.canonicalize().unwrap_or(lib);
    // `make setup FOMO_TORCH=cuda` swaps the variant inside the same directory: relink when it does.
    println!("cargo:rerun-if-changed={}", lib.display());
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    if lib.join("libtorch_cuda.so").exists() {
        // No Rust code calls into libtorch_cuda.so, so the linker's default --as-needed would drop
        // it, and a libtorch without it registers no CUDA backend (tch::Cuda::is_available() is
        // false on any GPU). Keep it as a dependency of every binary.
        println!("cargo:rustc-link-search=native={}", lib.display());
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed,-ltorch_cuda,--as-needed");
    }
}

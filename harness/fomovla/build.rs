// The crate's own test binaries link libtorch (the binary's build.rs does the same for fomo-eval):
// bake its location in so they run without LD_LIBRARY_PATH.
fn main() {
    if let Ok(libtorch) = std::env::var("LIBTORCH") {
        let lib = std::path::Path::new(&libtorch).join("lib");
        let lib = lib.canonicalize().unwrap_or(lib);
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    }
    println!("cargo:rerun-if-env-changed=LIBTORCH");
}

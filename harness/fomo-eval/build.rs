// Bakes the git revision into the binary for run manifests, and links libtorch (the `native` feature).
include!("../libtorch_link.rs");

fn main() {
    let rev = std::process::Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    let dirty = std::process::Command::new("git")
        .args(["status", "--porcelain", "--untracked-files=no"])
        .output()
        .ok()
        .is_some_and(|o| !o.stdout.is_empty());
    println!("cargo:rustc-env=FOMO_GIT_REVISION={rev}{}", if dirty { "-dirty" } else { "" });
    if std::env::var_os("CARGO_FEATURE_NATIVE").is_some() {
        link_libtorch();
    }
    println!("cargo:rerun-if-changed=../../.git/HEAD");
    println!("cargo:rerun-if-changed=../../.git/index");
}

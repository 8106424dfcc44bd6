// The crate's own test binaries link libtorch (fomo-eval's build script does the same for the CLI).
include!("../libtorch_link.rs");

fn main() {
    link_libtorch();
}

//! The data of an evaluation, with no simulator, model or native library in sight: suites and their
//! task catalogues, the plan (which episodes a run holds), the journal (what finished), the run
//! manifest (run.json), results tables and their statistics, and the perturbation families' draws.
//! Every other fomo-eval crate builds on this one; it builds and tests in seconds.

pub mod catalog;
pub mod compute;
pub mod dispatch;
pub mod failure;
pub mod image;
pub mod inputs;
pub mod journal;
pub mod jpeg;
pub mod manifest;
pub mod merge;
pub mod outputs;
pub mod paths;
pub mod perturb;
pub mod plan;
pub mod policy_spec;
pub mod results;
pub mod rng;
pub mod rundir;
pub mod sequential;
pub mod shard;
pub mod solvability;
pub mod stats;
pub mod status;
pub mod suite;
pub mod tf_image;

/// fomo-eval's version (all crates of the workspace share it).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// An error caused by what the user asked for (exit code 2), as opposed to a failure while running.
#[derive(Debug)]
pub struct BadInput(pub anyhow::Error);

impl std::fmt::Display for BadInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:#}", self.0)
    }
}

impl std::error::Error for BadInput {}

impl From<anyhow::Error> for BadInput {
    fn from(e: anyhow::Error) -> Self {
        BadInput(e)
    }
}

//! What is made from finished run directories: reports (md / html / latex / csv), `compare` (the
//! regression gate), the SQLite run history and `nightly`.

pub mod compare;
pub mod history;
pub mod nightly;
pub mod report;

// Core modules under the names the modules here use.
use fomo_core::{manifest, perturb, plan, results, solvability, stats, BadInput};

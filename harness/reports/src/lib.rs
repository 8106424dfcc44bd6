//! What is made from finished run directories: reports (md / html / latex / csv), `view` (a page to
//! browse their episodes), `compare` (the regression gate), the SQLite run history and `nightly`.

pub mod compare;
pub mod history;
pub mod nightly;
pub mod report;
pub mod view;

// Core modules under the names the modules here use.
use fomo_core::{manifest, perturb, plan, results, solvability, stats, BadInput};

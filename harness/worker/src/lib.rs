//! Simulator workers: Python processes that each own one simulator, spoken to over ZeroMQ.
//!
//! `wire` is the framing, `process` starts and supervises one worker, `protocol` holds the
//! typed requests and replies of docs/protocol.md; `catalog` asks the simulator package for a
//! suite's tasks.

pub mod catalog;
pub mod process;
pub mod protocol;
pub mod wire;

pub use process::{WorkerError, WorkerHandle, WorkerLaunch};

// Core modules under the names the modules here use.
use fomo_core::{image, paths, plan, VERSION};

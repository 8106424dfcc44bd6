//! Simulator workers: Python processes that each own one simulator, spoken to over ZeroMQ.
//!
//! `wire` is the framing, `messages` every header of docs/protocol.md as a type (and the JSON
//! Schema made from them), `protocol` the request/reply exchanges on a worker, `process` starts and
//! supervises one worker, `render` says how it renders offscreen; `catalog` asks the simulator
//! package for a suite's tasks.

pub mod catalog;
pub mod messages;
pub mod process;
pub mod protocol;
pub mod render;
pub mod wire;

pub use process::{WorkerError, WorkerHandle, WorkerLaunch};
pub use render::RenderBackend;

// Core modules under the names the modules here use.
use fomo_core::{image, paths, VERSION};

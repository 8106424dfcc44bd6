//! The seam between an executor and the worker processes it keeps alive. The executor decides
//! when to start, replace, retry and retire; a `Workers` starts a worker and runs one episode on
//! it. `Simulators` is the real one (bridge_py processes, `episode::run`); the runner's unit tests
//! drive the executors and the dispatcher through an in-memory fake (run/tests.rs).

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use serde_json::Value;

use super::executor::DispatcherLink;
use crate::episode::{self, EpisodeSettings, WorkerFault, WorkerSlot};
use crate::journal::EpisodeRecord;
use crate::plan::EpisodePlan;
use crate::policy::runtime::PolicyClient;
use crate::worker::{WorkerError, WorkerHandle, WorkerLaunch};

pub trait Workers: Send + Sync + 'static {
    /// One started worker: owned by one executor until it is killed or shut down.
    type Worker: Send;

    /// Starts worker `index` (its `generation`-th process) and completes its handshake; `notes`
    /// is where its episodes' warnings go.
    fn spawn(
        &self,
        index: usize,
        generation: u32,
        notes: &DispatcherLink,
    ) -> impl Future<Output = Result<Self::Worker, WorkerError>> + Send;

    /// What the worker said about its simulator in its handshake (versions, render backend, GL).
    fn simulator(worker: &Self::Worker) -> Value;

    /// How the status line names the worker (its process id).
    fn name(worker: &Self::Worker) -> String;

    /// Runs one episode; `status` is the executor's status line for it. `Err`: the worker itself
    /// failed and must be replaced ([`episode::run`]).
    fn run(
        &self,
        worker: &mut Self::Worker,
        plan: &EpisodePlan,
        attempt: u32,
        status: String,
    ) -> impl Future<Output = Result<EpisodeRecord, WorkerFault>> + Send;

    /// A worker that failed: killed, not asked.
    fn kill(worker: Self::Worker) -> impl Future<Output = ()> + Send;

    /// A worker whose executor has no more work: asked to close, killed after `grace`.
    fn shutdown(worker: Self::Worker, grace: Duration) -> impl Future<Output = ()> + Send;
}

/// The real workers: bridge_py processes, each episode run by [`episode::run`] with the run's policy.
pub struct Simulators {
    pub launch: WorkerLaunch,
    pub episodes: Arc<EpisodeSettings>,
    pub client: PolicyClient,
}

impl Workers for Simulators {
    type Worker = WorkerSlot;

    async fn spawn(&self, index: usize, generation: u32, notes: &DispatcherLink) -> Result<WorkerSlot, WorkerError> {
        let handle = WorkerHandle::spawn(&self.launch, index, generation).await?;
        Ok(WorkerSlot::new(handle, std::sync::Arc::new(notes.clone()), index))
    }

    fn simulator(worker: &WorkerSlot) -> Value {
        let hello = &worker.handle.hello;
        let mut simulator = serde_json::json!(hello.versions);
        simulator["render_backend"] = hello.render_backend.clone().into();
        simulator["gl"] = serde_json::json!(hello.gl);
        simulator
    }

    fn name(worker: &WorkerSlot) -> String {
        format!("pid {}", worker.handle.pid().unwrap_or(0))
    }

    async fn run(&self, worker: &mut WorkerSlot, plan: &EpisodePlan, attempt: u32, status: String) -> Result<EpisodeRecord, WorkerFault> {
        worker.status = status;
        episode::run(worker, plan, &self.episodes, &self.client, attempt).await
    }

    async fn kill(worker: WorkerSlot) {
        worker.handle.kill().await;
    }

    async fn shutdown(worker: WorkerSlot, grace: Duration) {
        worker.handle.shutdown(grace).await;
    }
}

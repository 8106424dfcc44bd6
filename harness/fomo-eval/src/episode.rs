//! One episode on one worker, following the official LIBERO loop: seed and reset to the fixed init
//! state, `warmup_steps` no-op steps (their `done` ignored), then policy chunks until the BDDL
//! success check fires or the step budget is spent.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use sha2::{Digest, Sha256};

use crate::image::{Image, ResizeMethod};
use crate::journal::{EpisodeRecord, ErrorClass, Outcome};
use crate::perturb::sensor::{Corruption, SensorNoise};
use crate::plan::EpisodePlan;
use crate::policy::runtime::PolicyClient;
use crate::policy::{EpisodeEnd, Observation};
use crate::reporter::EventSink;
use crate::suite::Benchmark;
use crate::worker::protocol::{self, LiberoplusInstance, LiberoproInstance, LoadTask, RawObservation};
use crate::worker::{WorkerError, WorkerHandle};

/// Settings shared by every episode of a run.
#[derive(Debug, Clone)]
pub struct EpisodeSettings {
    pub warmup_steps: u32,
    pub warmup_action: Vec<f64>,
    pub render_size: [u32; 2],
    pub rotate_180: bool,
    pub resize: ResizeMethod,
    pub replan_every: usize,
    pub init_states: Option<Vec<Vec<f64>>>,
    pub timeouts: Timeouts,
    /// `--record`: where and which episodes to record.
    pub recording: Option<crate::recording::Recording>,
    /// The policy spec, for recordings' metadata.
    pub policy_name: String,
    /// `fomo-eval demos`: where successful expert episodes are written as part files.
    pub demos: Option<std::path::PathBuf>,
    /// `demos --scenes drawn`: episodes start from the scene their reset draws, no init state set.
    pub drawn_scenes: bool,
    pub reset_schedule: crate::plan::ResetSchedule,
}

#[derive(Debug, Clone)]
pub struct Timeouts {
    pub load: Duration,
    pub reset: Duration,
    /// Per executed action, on top of `step_base`.
    pub per_action: Duration,
    pub step_base: Duration,
}

/// A worker plus what it currently has loaded, so consecutive episodes of a task skip `load_task`.
pub struct WorkerSlot {
    pub handle: WorkerHandle,
    loaded: Option<(crate::suite::Benchmark, String, usize)>,
    /// Where this episode's warnings and step status go (the run's reporter, through the dispatcher).
    notes: std::sync::Arc<dyn EventSink>,
    /// The executor's index, and what its status line says about the episode it runs.
    index: usize,
    pub status: String,
}

impl WorkerSlot {
    pub fn new(handle: WorkerHandle, notes: std::sync::Arc<dyn EventSink>, index: usize) -> Self {
        Self { handle, loaded: None, notes, index, status: String::new() }
    }

    /// The status line with the episode's step, at most once a second (the JSON event stream
    /// carries each one).
    fn show_step(&self, steps: usize, budget: usize, last: &mut Instant) {
        if last.elapsed() >= std::time::Duration::from_secs(1) {
            *last = Instant::now();
            self.notes.status(self.index, format!("{}: step {steps}/{budget}", self.status));
        }
    }
}

/// Runs the episode. `Err` means the worker itself failed (crash, hang, broken socket) and the
/// episode should be retried on a fresh worker; every other problem is an `Error` record.
pub async fn run(
    slot: &mut WorkerSlot,
    plan: &EpisodePlan,
    settings: &EpisodeSettings,
    policy: &PolicyClient,
    attempts: u32,
) -> Result<EpisodeRecord, WorkerFault> {
    let started = Instant::now();
    // A recording that cannot be written never costs the episode: it is reported and dropped.
    let recorder = match settings.recording.as_ref().map(|r| r.start(plan)).transpose() {
        Ok(r) => r.flatten(),
        Err(e) => {
            slot.notes.note(format!("warning: not recording {}: {e:#}", plan.id()));
            None
        }
    };
    let mut so_far = SoFar {
        frames: Sha256::new(),
        steps: 0,
        recorder,
        applied: None,
        phase: None,
        env_built: None,
        drawn_scene: None,
        start_state: None,
        worker_cpu_s: None,
        policy_s: 0.0,
        goal: None,
    };
    let outcome = drive(slot, plan, settings, policy, &mut so_far).await;
    let SoFar { frames, steps, recorder, applied, phase, env_built, drawn_scene, start_state, worker_cpu_s, policy_s, goal } = so_far;
    let actor = Actor::of(policy);
    // A policy's per-episode state (a vla-eval session) ends with the episode, whatever the outcome.
    if let Actor::Policy(policy) = actor {
        let end = EpisodeEnd { success: matches!(outcome, Ok((true, _))), steps, wall_s: started.elapsed().as_secs_f64() };
        policy.episode_end(plan.key.clone(), end).await;
    }
    let (outcome, error, final_state) = match outcome {
        Ok((success, state)) => (if success { Outcome::Success } else { Outcome::Failure }, None, state),
        Err(EpisodeError::Worker(error)) if error.is_worker_fault() => {
            return Err(WorkerFault { error, steps, wall_s: started.elapsed().as_secs_f64() });
        }
        Err(EpisodeError::Worker(WorkerError::Remote { error_type, message, .. }))
            if ErrorClass::of_instance_exception(&error_type).is_some() =>
        {
            let class = ErrorClass::of_instance_exception(&error_type).expect("checked");
            (Outcome::Error, Some(class.message(&message)), String::new())
        }
        Err(EpisodeError::Worker(e)) => {
            let text = match &e {
                WorkerError::Remote { traceback, .. } if !traceback.is_empty() => {
                    format!("{e}\n{}", traceback.lines().rev().take(4).collect::<Vec<_>>().into_iter().rev().collect::<Vec<_>>().join("\n"))
                }
                _ => e.to_string(),
            };
            (Outcome::Error, Some(ErrorClass::SimulatorError.message(&text)), String::new())
        }
        Err(EpisodeError::Policy(e)) => (Outcome::Error, Some(ErrorClass::PolicyError.message(&e)), String::new()),
        Err(EpisodeError::Simulator(e)) => (Outcome::Error, Some(ErrorClass::SimulatorError.message(&e)), String::new()),
    };
    let mut base = plan.record(outcome, attempts, slot.handle.id.clone());
    if let (Some(p), Some(a)) = (base.perturbation.as_mut(), applied) {
        p.set_applied(a);
    }
    let record = EpisodeRecord {
        steps,
        wall_s: started.elapsed().as_secs_f64(),
        error,
        frames_sha256: hex::encode(frames.finalize()),
        final_state_sha256: final_state,
        expert_phase: phase,
        env_built,
        drawn_scene,
        start_state_sha256: start_state,
        worker_cpu_s,
        policy_s: matches!(actor, Actor::Policy(_)).then_some(policy_s),
        failure: fomo_core::failure::classify(outcome, goal.as_ref()),
        goal,
        ..base
    };
    if let Some(r) = recorder {
        if let Err(e) = r.finish(&record, &settings.policy_name) {
            slot.notes.note(format!("warning: the recording of {} is incomplete: {e:#}", plan.id()));
        }
    }
    Ok(record)
}

/// Feeds the recorder, if any; a failing recorder is dropped (its partial file removed).
fn feed_recorder(
    recorder: &mut Option<crate::recording::EpisodeRecorder>,
    notes: &dyn EventSink,
    plan: &EpisodePlan,
    f: impl FnOnce(&mut crate::recording::EpisodeRecorder) -> anyhow::Result<()>,
) {
    if let Some(r) = recorder.as_mut() {
        if let Err(e) = f(r) {
            notes.note(format!("warning: stopped recording {}: {e:#}", plan.id()));
            *recorder = None;
        }
    }
}

/// The worker itself failed (crash, hang, broken socket, malformed reply) during an episode: it is
/// retried on a fresh worker; how far it got is kept for the record if it never succeeds.
#[derive(Debug)]
pub struct WorkerFault {
    pub error: WorkerError,
    /// Policy steps executed before the fault.
    pub steps: usize,
    pub wall_s: f64,
}

impl std::fmt::Display for WorkerFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} (after {} steps, {:.1} s)", self.error, self.steps, self.wall_s)
    }
}

/// What an episode has produced so far; kept when it ends early (error records keep their steps).
struct SoFar {
    /// Over every rendered frame's digest, in order.
    frames: Sha256,
    /// Policy steps executed (warm-up excluded).
    steps: usize,
    recorder: Option<crate::recording::EpisodeRecorder>,
    /// What the worker did to apply a native perturbation.
    applied: Option<serde_json::Value>,
    /// The expert's last phase.
    phase: Option<String>,
    env_built: Option<bool>,
    drawn_scene: Option<fomo_core::journal::DrawnScene>,
    /// The state digest of the policy's first observation (the episode's starting scene).
    start_state: Option<String>,
    /// The worker's CPU seconds for this episode, as its last observation said.
    worker_cpu_s: Option<f64>,
    /// Wall seconds spent waiting for the policy.
    policy_s: f64,
    /// The goal facts of the episode's last observation.
    goal: Option<fomo_core::failure::GoalFacts>,
}

impl SoFar {
    /// What every observation updates: the worker's CPU seconds and the goal facts so far.
    fn observe(&mut self, obs: &mut RawObservation) {
        self.worker_cpu_s = obs.episode_cpu_s;
        self.goal = obs.goal_facts.take();
    }
}

enum EpisodeError {
    Worker(WorkerError),
    Policy(String),
    /// The simulator's reply was well-formed but unusable for this episode.
    Simulator(String),
}

impl From<WorkerError> for EpisodeError {
    fn from(e: WorkerError) -> Self {
        EpisodeError::Worker(e)
    }
}

/// Who chooses an episode's actions.
#[derive(Clone, Copy)]
enum Actor<'a> {
    /// A model: each observation goes to it (through the run's batching runtime), its chunk to
    /// the worker.
    Policy(&'a PolicyClient),
    /// The expert: it acts inside the worker (bridge_py's planner), which needs no observation
    /// from here; its episodes can be saved as demonstrations.
    Expert,
}

impl<'a> Actor<'a> {
    fn of(client: &'a PolicyClient) -> Self {
        if client.spec.runs_in_worker {
            Actor::Expert
        } else {
            Actor::Policy(client)
        }
    }

    /// Whether each step needs the observation's images and a policy observation: a model
    /// always, the expert only when they are recorded.
    fn observes(self, recording: bool) -> bool {
        matches!(self, Actor::Policy(_)) || recording
    }

    /// Asks for up to `left` actions and has the worker execute them: the next observation, the
    /// actions it executed, and how many it was given.
    async fn act(
        self,
        slot: &mut WorkerSlot,
        observation: Option<Observation>,
        left: usize,
        s: &EpisodeSettings,
        plan: &EpisodePlan,
        e: &mut SoFar,
    ) -> Result<(RawObservation, Vec<Vec<f64>>, usize), EpisodeError> {
        match self {
            Actor::Expert => {
                // It renders only when something records the frames.
                let k = s.replan_every.min(left);
                let (next, actions) = protocol::expert_step(&mut slot.handle, k, e.recorder.is_some(), step_timeout(s, k)).await?;
                e.phase = next.expert_phase.clone();
                Ok((next, actions, k))
            }
            Actor::Policy(policy) => {
                let o = observation.expect("built for model policies");
                let asked = Instant::now();
                let chunk = if e.recorder.is_some() {
                    let (chunk, visuals) = policy.act_with_visuals(o).await.map_err(|err| EpisodeError::Policy(format!("{err:#}")))?;
                    if let Some(v) = visuals {
                        feed_recorder(&mut e.recorder, &*slot.notes, plan, |r| r.visuals(e.steps, &v));
                    }
                    chunk
                } else {
                    policy.act(o).await.map_err(|err| EpisodeError::Policy(format!("{err:#}")))?
                };
                e.policy_s += asked.elapsed().as_secs_f64();
                let k = s.replan_every.min(chunk.len()).min(left);
                let next = protocol::step(&mut slot.handle, &chunk[..k], true, step_timeout(s, k)).await?;
                let executed = chunk[..next.executed.min(k)].to_vec();
                Ok((next, executed, k))
            }
        }
    }

    /// A successful episode of the expert is kept as a demonstration when the run asks for them
    /// (`fomo-eval demos`); writing one is a by-product and never changes the outcome.
    async fn keep_demonstration(self, slot: &mut WorkerSlot, plan: &EpisodePlan, s: &EpisodeSettings) {
        let (Actor::Expert, Some(dir)) = (self, &s.demos) else { return };
        let path = crate::demos::part_path(dir, &plan.key.suite, &plan.task.name, plan.key.trial);
        if let Err(e) = protocol::save_demo(&mut slot.handle, &path, &crate::demos::part_key(plan.key.trial), s.timeouts.reset).await {
            slot.notes.note(format!("warning: demonstration of {} not saved: {e}", plan.id()));
        }
    }
}

/// Loads the plan's task into the worker unless it holds it already (consecutive episodes of a
/// task skip `load_task`), and checks that the worker's catalogue is the plan's.
async fn load(slot: &mut WorkerSlot, plan: &EpisodePlan, s: &EpisodeSettings, cameras: &[String]) -> Result<(), EpisodeError> {
    let want = (plan.member.benchmark, plan.key.suite.clone(), plan.key.task_index);
    if slot.loaded.as_ref() == Some(&want) {
        return Ok(());
    }
    slot.loaded = None;
    let (sim_index, sim_name) = plan.task.simulator_task();
    let req = LoadTask {
        benchmark: plan.member.benchmark,
        suite: plan.member.suite.clone(),
        task_index: sim_index,
        cameras: cameras.to_vec(),
        image_size: s.render_size,
        // robosuite raises past its horizon; leave room for warm-up and the whole budget.
        horizon: s.warmup_steps + plan.max_steps + 1,
        liberoplus: (plan.member.benchmark == Benchmark::Liberoplus).then(|| LiberoplusInstance::of(&plan.task)),
        liberopro: LiberoproInstance::of(&plan.task),
    };
    let loaded = protocol::load_task(&mut slot.handle, &req, s.timeouts.load).await?;
    // The plan was made from the catalogue; a worker that disagrees has another LIBERO install.
    if loaded.task_name != sim_name || loaded.n_init_states != plan.task.n_init_states || loaded.instruction != plan.task.instruction {
        return Err(EpisodeError::Worker(WorkerError::Remote {
            worker: slot.handle.id.clone(),
            request: "load_task".into(),
            error_type: "CatalogMismatch".into(),
            message: format!(
                "worker loaded {:?} ({} init states), the plan expected {:?} ({} init states)",
                loaded.task_name, loaded.n_init_states, sim_name, plan.task.n_init_states
            ),
            traceback: String::new(),
        }));
    }
    slot.loaded = Some(want);
    Ok(())
}

/// Resets the env to the trial's scene and runs the warm-up: the policy's first observation.
async fn start(
    slot: &mut WorkerSlot,
    plan: &EpisodePlan,
    s: &EpisodeSettings,
    actor: Actor<'_>,
    e: &mut SoFar,
) -> Result<RawObservation, EpisodeError> {
    let renders = actor.observes(e.recorder.is_some());
    let init_state = s.init_states.as_ref().map(|rows| rows[plan.key.init_state_index % rows.len()].as_slice());
    // Only the native engine's parameters go to the worker: a LIBERO-Plus instance's are in its name.
    let perturbation = match &plan.task.perturbation {
        Some(crate::perturb::Perturbation::Native(n)) => Some(n.drawn.clone()),
        _ => None,
    };
    let mut obs = protocol::reset(
        &mut slot.handle,
        &protocol::Reset {
            init_state_index: plan.key.init_state_index,
            perturbation,
            seed: plan.key.seed,
            render: s.warmup_steps == 0 && renders,
            demo: s.demos.is_some() && matches!(actor, Actor::Expert),
            drawn_scene: s.drawn_scenes,
            trial: plan.key.trial,
            reset_schedule: s.reset_schedule,
        },
        init_state,
        s.timeouts.reset,
    )
    .await?;
    e.observe(&mut obs);
    e.applied = obs.perturbation_applied.take();
    e.env_built = obs.env_rebuilt;
    if s.drawn_scenes {
        let scene = obs.drawn_scene.take().ok_or_else(|| EpisodeError::Simulator("the worker did not report the drawn scene".into()))?;
        // A drawn scene that is an official init state would put a training scene into every
        // official evaluation: refused, never recorded.
        if scene.nearest_official.is_some_and(|d| d < 1e-6) {
            return Err(EpisodeError::Simulator(format!("the drawn scene equals official init state {:?}", scene.nearest_index)));
        }
        e.drawn_scene = Some(scene);
    }
    if s.warmup_steps > 0 {
        let noop = vec![s.warmup_action.clone(); s.warmup_steps as usize];
        obs = protocol::step(&mut slot.handle, &noop, renders, step_timeout(s, noop.len())).await?;
        // Official loop: success during warm-up is not counted; the budget starts after it.
    }
    hash_frames(&mut e.frames, &obs);
    e.observe(&mut obs);
    e.start_state = Some(obs.state_sha256.clone());
    Ok(obs)
}

/// The episode: load, reset and warm up, then the actor's chunks until the BDDL success check
/// fires or the step budget is spent. Ok: (success, the final state's digest).
async fn drive(
    slot: &mut WorkerSlot,
    plan: &EpisodePlan,
    s: &EpisodeSettings,
    policy: &PolicyClient,
    e: &mut SoFar,
) -> Result<(bool, String), EpisodeError> {
    let actor = Actor::of(policy);
    load(slot, plan, s, &policy.spec.cameras).await?;
    let mut obs = start(slot, plan, s, actor, e).await?;
    let budget = plan.max_steps as usize;
    let noise = SensorNoise::of(&plan.key.suite, &plan.task, plan.key.seed, plan.key.trial);
    let mut shown = Instant::now();
    while e.steps < budget {
        let observation = if actor.observes(e.recorder.is_some()) {
            // The images are this observation's only use of them: moved, never copied.
            let images = std::mem::take(&mut obs.images);
            let images = with_sensor_noise(&mut slot.handle, noise.as_ref(), e.steps, images, s.timeouts.step_base).await?;
            Some(to_policy_observation(plan, s, e.steps, images, &obs, &policy.spec.image_size))
        } else {
            None
        };
        if let Some(o) = &observation {
            feed_recorder(&mut e.recorder, &*slot.notes, plan, |r| r.observation(e.steps, o));
        }
        let (next, executed, k) = actor.act(slot, observation, budget - e.steps, s, plan, e).await?;
        obs = next;
        feed_recorder(&mut e.recorder, &*slot.notes, plan, |r| r.actions(e.steps, &executed));
        e.steps += obs.executed;
        slot.show_step(e.steps, budget, &mut shown);
        e.observe(&mut obs);
        hash_frames(&mut e.frames, &obs);
        if obs.done {
            actor.keep_demonstration(slot, plan, s).await;
            return Ok((true, obs.state_sha256));
        }
        if obs.executed < k {
            return Err(EpisodeError::Worker(WorkerError::Socket {
                worker: slot.handle.id.clone(),
                detail: format!("worker executed {} of {k} actions without finishing the episode", obs.executed),
            }));
        }
    }
    Ok((false, obs.state_sha256))
}

fn step_timeout(s: &EpisodeSettings, actions: usize) -> Duration {
    s.timeouts.step_base + s.timeouts.per_action * actions as u32
}

fn hash_frames(frames: &mut Sha256, obs: &RawObservation) {
    for (cam, digest) in &obs.image_sha256 {
        frames.update(cam.as_bytes());
        frames.update(digest.as_bytes());
    }
}

/// The camera images as the policy's observation gets them: each image as rendered, corrupted where
/// the episode's sensor noise says (fomo_core::perturb::sensor: the one place noise is applied,
/// before the rotation and the resize). LIBERO-Plus' corruptions are upstream's functions, computed
/// by the worker.
async fn with_sensor_noise(
    worker: &mut WorkerHandle,
    noise: Option<&SensorNoise>,
    step: usize,
    mut images: BTreeMap<String, Image>,
    timeout: Duration,
) -> Result<BTreeMap<String, Image>, EpisodeError> {
    let Some(n) = noise else { return Ok(images) };
    for (cam, img) in images.iter_mut() {
        if n.corrupts(cam) {
            *img = match n.corruption {
                Corruption::Native { kind, severity } => crate::perturb::noise::apply(img, kind, severity, &mut n.frame_rng(cam, step)),
                Corruption::Upstream { id } => protocol::corrupt(worker, id, n.numpy_seed(cam, step), img, timeout).await?,
            };
        }
    }
    Ok(images)
}

/// `images`: the observation's camera images, sensor noise applied ([`with_sensor_noise`]).
fn to_policy_observation(
    plan: &EpisodePlan,
    s: &EpisodeSettings,
    step: usize,
    images: BTreeMap<String, Image>,
    obs: &RawObservation,
    size: &[u32; 2],
) -> Observation {
    let images: BTreeMap<String, Image> = images
        .into_iter()
        .map(|(cam, img)| {
            let view = img.policy_view(s.rotate_180, size[0] as usize, size[1] as usize, s.resize);
            (cam, view)
        })
        .collect();
    Observation { episode: plan.key.clone(), step, instruction: plan.prompt.clone(), images, proprio: obs.proprio.clone() }
}

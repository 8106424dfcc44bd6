//! Every header of the worker protocol as a type: the requests the orchestrator sends (serialized
//! from these structs, never assembled key by key) and the replies it reads. The JSON Schema of the
//! protocol, `docs/protocol.schema.json`, is generated from them ([`schema`]); a unit test keeps the
//! committed file equal to what the types say, and `bridge_py/tests/test_protocol_schema.py` checks the
//! Python worker against it: it accepts the requests made here and answers with replies that validate.
//!
//! Blobs (images, actions, states) travel as frames after the header and are described in
//! docs/protocol.md; the schema covers the headers, including the `blobs` descriptor list.

use std::collections::BTreeMap;

use fomo_core::plan::ResetSchedule;
use fomo_core::suite::Benchmark;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::process::PROTOCOL_VERSION;
use crate::wire::Message;

/// A request: its `type` on the wire and its header fields.
pub trait Request: Serialize {
    const TYPE: &'static str;

    /// The request as a message (no blobs yet); `id` is added when it is sent.
    fn message(&self) -> Message {
        let mut m = Message::new(Self::TYPE);
        match serde_json::to_value(self).expect("a request header is plain data") {
            Value::Object(fields) => m.header.extend(fields),
            other => unreachable!("a request serializes to an object, not {other}"),
        }
        m
    }
}

/// First request after `ready`: both sides must speak the same protocol version.
#[derive(Debug, Serialize, JsonSchema)]
pub struct Hello {
    pub protocol: u64,
    pub harness_version: String,
}

impl Hello {
    pub fn ours() -> Self {
        Hello { protocol: PROTOCOL_VERSION, harness_version: crate::VERSION.into() }
    }
}

/// Load one task of a suite (closes the env of the previous one).
#[derive(Debug, Serialize, JsonSchema)]
pub struct LoadTask {
    /// Whose task list `task_index` indexes.
    pub benchmark: Benchmark,
    pub suite: String,
    pub task_index: usize,
    /// The only cameras the worker renders (the policy's).
    pub cameras: Vec<String>,
    /// Render size, [height, width].
    pub image_size: [u32; 2],
    /// robosuite's hard step limit: warm-up + budget + 1.
    pub horizon: u32,
    /// LIBERO-Plus: the instance as read from its name here (the worker never parses names).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub liberoplus: Option<LiberoplusInstance>,
    /// LIBERO-PRO: the folder and base task of the instance (fomo_core::perturb::liberopro).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub liberopro: Option<LiberoproInstance>,
}

/// What a worker needs to build a LIBERO-PRO instance: its files are `<folder>/<task>.bddl` and
/// `<folder>/<task>.pruned_init` of the installed package.
#[derive(Debug, Serialize, JsonSchema)]
pub struct LiberoproInstance {
    pub folder: String,
    pub task: String,
    /// The instruction the policy gets (reported back in `task_loaded` and recorded with demos).
    pub instruction: String,
}

impl LiberoproInstance {
    /// None for a task that is not a LIBERO-PRO instance.
    pub fn of(task: &fomo_core::catalog::TaskEntry) -> Option<Self> {
        match &task.perturbation {
            Some(fomo_core::perturb::Perturbation::Liberopro(p)) => {
                Some(LiberoproInstance { folder: p.folder.clone(), task: p.task.clone(), instruction: task.instruction.clone() })
            }
            _ => None,
        }
    }
}

/// What a worker needs to build a LIBERO-Plus instance (fomo_core::perturb::liberoplus reads it
/// from the name).
#[derive(Debug, Serialize, JsonSchema)]
pub struct LiberoplusInstance {
    /// The instance name; the worker checks it against its own task map at `task_index`.
    pub name: String,
    /// The BDDL file (stem) that describes the scene.
    pub scene: String,
    /// The base LIBERO task, whose init-state file the instance uses unless it has its own.
    pub base: String,
    /// Layout instances: one init state in the instance's own file.
    pub own_init_state: bool,
    /// Upstream's robot variant (Panda<k>), 0 for none.
    pub robot_variant: u32,
    /// The instruction the policy gets (reported back in `task_loaded` and recorded with demos).
    pub instruction: String,
    /// The instances one env serves (`fomo_core::perturb::liberoplus::env_group`; since version
    /// 9): a worker whose env was built for an instance of this group serves this one with it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub env_group: Option<String>,
}

impl LiberoplusInstance {
    pub fn of(task: &fomo_core::catalog::TaskEntry) -> Self {
        use fomo_core::perturb::liberoplus as lp;
        LiberoplusInstance {
            name: task.name.clone(),
            scene: lp::scene_name(&task.name).into(),
            base: lp::base_name(&task.name).into(),
            own_init_state: lp::has_own_init_state(&task.name),
            robot_variant: lp::robot_variant(&task.name),
            instruction: task.instruction.clone(),
            env_group: lp::env_group(&task.name).map(str::to_string),
        }
    }
}

/// Start an episode: bring the env to `trial`'s scene under the schedule, then apply the init state.
/// An optional `float64` blob `init_state` replaces the fixed init state.
#[derive(Debug, Serialize, JsonSchema)]
pub struct Reset {
    pub init_state_index: usize,
    pub seed: u64,
    pub render: bool,
    pub trial: u32,
    pub reset_schedule: ResetSchedule,
    /// The native engine's parameters (docs/perturbations.md): family, severity and the family's
    /// parameters under its key.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub perturbation: Option<fomo_core::perturb::native::Drawn>,
    /// Buffer the episode for `save_demo`.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    #[schemars(default)]
    pub demo: bool,
    /// Keep the scene the reset drew from the BDDL's placement regions instead of setting the
    /// fixed init state (`demos --scenes drawn`; protocol 10). The reply says how far it is from the
    /// nearest official init state (`drawn_scene`).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    #[schemars(default)]
    pub drawn_scene: bool,
}

/// Execute a `float64 [k, action_dim]` blob `actions`, stopping when the env reports done.
#[derive(Debug, Serialize, JsonSchema)]
pub struct Step {
    pub render: bool,
}

/// Let the privileged expert choose and execute up to `max_actions` actions (docs/expert.md).
#[derive(Debug, Serialize, JsonSchema)]
pub struct ExpertStep {
    pub max_actions: usize,
    pub render: bool,
}

/// Write the episode buffered since a `reset` with `demo` as group `data/KEY` of a new HDF5 file.
#[derive(Debug, Serialize, JsonSchema)]
pub struct SaveDemo {
    pub path: String,
    pub key: String,
}

/// Corrupt the `uint8 [H, W, 3]` blob `image` with LIBERO-Plus' sensor noise `noise` (1-50), by
/// upstream's own function with numpy's global RNG seeded `seed` for the call
/// (fomo_core::perturb::sensor: the harness decides which frames, with which seed). Needs no task.
#[derive(Debug, Serialize, JsonSchema)]
pub struct Corrupt {
    pub noise: u32,
    pub seed: u32,
}

/// Close the env and exit.
#[derive(Debug, Serialize, JsonSchema)]
pub struct Close {}

/// Each request's `type` on the wire, and the list of their header schemas for [`schema`].
macro_rules! request_types {
    ($($request:ty => $name:literal),* $(,)?) => {
        $(impl Request for $request {
            const TYPE: &'static str = $name;
        })*

        fn request_schemas() -> BTreeMap<&'static str, Value> {
            [$(($name, header_schema::<$request>($name, true))),*].into()
        }
    };
}

request_types!(
    Hello => "hello",
    LoadTask => "load_task",
    Reset => "reset",
    Step => "step",
    ExpertStep => "expert_step",
    SaveDemo => "save_demo",
    Corrupt => "corrupt",
    Close => "close",
);

/// Sent by the worker, unsolicited, once it has connected.
#[derive(Debug, Deserialize, JsonSchema)]
pub struct Ready {
    pub protocol: u64,
    pub pid: u32,
    /// The secret the orchestrator wrote to the worker's stdin (docs/protocol.md, Transport).
    pub secret: String,
}

/// The worker's answer to `hello`; the orchestrator copies `versions`, `render_backend` and `gl`
/// into run.json (`simulator`).
#[derive(Debug, Clone, Default, Deserialize, JsonSchema)]
pub struct HelloReply {
    pub protocol: u64,
    pub worker_version: String,
    pub worker_id: String,
    pub pid: u32,
    pub render_backend: String,
    /// The OpenGL implementation MuJoCo renders with (`GL_VENDOR`, `GL_RENDERER`, `GL_VERSION`):
    /// Mesa's llvmpipe on a CPU, the GPU's driver elsewhere. Frames may differ between the two.
    pub gl: GlInfo,
    pub versions: BTreeMap<String, String>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize, JsonSchema)]
pub struct GlInfo {
    pub vendor: String,
    pub renderer: String,
    pub version: String,
}

/// What the worker reports about a loaded task.
#[derive(Debug, Clone, Deserialize, JsonSchema)]
pub struct TaskLoaded {
    pub task_name: String,
    pub instruction: String,
    pub n_init_states: usize,
    /// The BDDL file the task was built from.
    #[serde(default)]
    pub bddl_file: Option<String>,
}

/// The header of an `observation` reply; blobs: one `uint8 [H, W, 3]` image per rendered camera and
/// `float64` proprioception (docs/protocol.md).
#[derive(Debug, Deserialize, JsonSchema)]
pub struct ObservationHeader {
    pub executed: usize,
    pub done: bool,
    pub state_sha256: String,
    /// Present when the request asked for images.
    #[serde(default)]
    pub image_sha256: BTreeMap<String, String>,
    #[serde(default)]
    pub success: Option<bool>,
    #[serde(default)]
    pub reward: Option<f64>,
    #[serde(default)]
    pub render_s: Option<f64>,
    /// CPU seconds of the worker process (every thread) since the episode's `reset` (since 11).
    #[serde(default)]
    pub episode_cpu_s: Option<f64>,
    /// What the episode did towards its goal so far, from privileged state (since 11).
    #[serde(default)]
    pub goal_facts: Option<fomo_core::failure::GoalFacts>,
    /// `reset` with a perturbation: what the worker did.
    #[serde(default)]
    pub perturbation_applied: Option<Value>,
    /// `expert_step`: the expert's phase after the last executed action.
    #[serde(default)]
    pub expert_phase: Option<String>,
    /// `reset`: whether a new env was built for this episode, and how often it was reset since.
    #[serde(default)]
    pub env_rebuilt: Option<bool>,
    #[serde(default)]
    pub resets: Option<u64>,
    /// `reset` with `drawn_scene`: the official init state nearest to the drawn scene.
    #[serde(default)]
    pub drawn_scene: Option<fomo_core::journal::DrawnScene>,
}

#[derive(Debug, Deserialize, JsonSchema)]
pub struct DemoSaved {
    pub samples: u64,
}

/// The answer to `corrupt`: the corrupted image in the blob `image`, of the request's shape.
#[derive(Debug, Deserialize, JsonSchema)]
#[allow(dead_code)] // the reply's type and blob are what is read; here for the schema
pub struct Corrupted {}

#[derive(Debug, Deserialize, JsonSchema)]
#[allow(dead_code)] // the reply's type is all that is read; here for the schema
pub struct Closed {}

/// Any exception while handling a request; the worker stays up.
#[derive(Debug, Deserialize, JsonSchema)]
pub struct ErrorReply {
    pub error_type: String,
    pub message: String,
    #[serde(default)]
    pub traceback: Option<String>,
}

/// The schema of one header: the type's own fields plus `type` (fixed), `id` (requests and their
/// replies; `ready` has none) and `blobs`.
fn header_schema<T: JsonSchema>(kind: &str, has_id: bool) -> Value {
    let mut s = serde_json::to_value(schemars::schema_for!(T)).expect("a schema serializes");
    let obj = s.as_object_mut().expect("an object schema");
    obj.remove("$schema");
    let props = obj.entry("properties").or_insert_with(|| Value::Object(Default::default()));
    let props = props.as_object_mut().expect("properties is an object");
    props.insert("type".into(), serde_json::json!({"const": kind}));
    props.insert(
        "blobs".into(),
        serde_json::json!({"type": "array", "items": {
            "type": "object",
            "required": ["name", "dtype", "shape"],
            "properties": {
                "name": {"type": "string"},
                "dtype": {"enum": ["uint8", "float32", "float64"]},
                "shape": {"type": "array", "items": {"type": "integer", "minimum": 0}}
            }
        }}),
    );
    let mut required = vec![Value::from("type"), Value::from("blobs")];
    if has_id {
        props.insert("id".into(), serde_json::json!({"type": ["integer", "null"]}));
        required.push("id".into());
    }
    let list = obj.entry("required").or_insert_with(|| Value::Array(Vec::new()));
    list.as_array_mut().expect("required is a list").extend(required);
    s
}

/// The whole protocol: per request type its header, per reply type its header, and which replies a
/// request may get. Written to docs/protocol.schema.json.
pub fn schema() -> Value {
    let requests = request_schemas();
    let replies: BTreeMap<&str, Value> = [
        ("ready", header_schema::<Ready>("ready", false)),
        ("hello", header_schema::<HelloReply>("hello", true)),
        ("task_loaded", header_schema::<TaskLoaded>("task_loaded", true)),
        ("observation", header_schema::<ObservationHeader>("observation", true)),
        ("demo_saved", header_schema::<DemoSaved>("demo_saved", true)),
        ("corrupted", header_schema::<Corrupted>("corrupted", true)),
        ("closed", header_schema::<Closed>("closed", true)),
        ("error", header_schema::<ErrorReply>("error", true)),
    ]
    .into();
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": format!("fomo-eval worker protocol {PROTOCOL_VERSION}"),
        "description": "Generated from harness/worker/src/messages.rs (see docs/protocol.md); do not edit by hand.",
        "protocol": PROTOCOL_VERSION,
        "requests": requests,
        "replies": replies,
        "answers": {
            "hello": ["hello", "error"],
            "load_task": ["task_loaded", "error"],
            "reset": ["observation", "error"],
            "step": ["observation", "error"],
            "expert_step": ["observation", "error"],
            "save_demo": ["demo_saved", "error"],
            "corrupt": ["corrupted", "error"],
            "close": ["closed", "error"]
        },
        // One request of each type as the orchestrator makes it, for the Python side's test.
        "examples": examples(),
    })
}

/// One header per request type, serialized from the types (what `fomo-eval run` sends).
fn examples() -> Value {
    let load = LoadTask {
        benchmark: Benchmark::Libero,
        suite: "libero_goal".into(),
        task_index: 0,
        cameras: vec!["agentview".into(), "robot0_eye_in_hand".into()],
        image_size: [64, 64],
        horizon: 20,
        liberoplus: None,
        liberopro: None,
    };
    let reset = Reset {
        init_state_index: 0,
        seed: 7,
        render: true,
        trial: 0,
        reset_schedule: ResetSchedule::Reference,
        perturbation: None,
        demo: false,
        drawn_scene: false,
    };
    let header = |m: Message| Value::Object(m.header);
    serde_json::json!([
        header(Hello::ours().message()),
        header(load.message()),
        header(reset.message()),
        header(Step { render: true }.message()),
        header(ExpertStep { max_actions: 2, render: false }.message()),
        header(Corrupt { noise: 15, seed: 7 }.message()),
        header(Close {}.message()),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    const COMMITTED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/protocol.schema.json");

    /// The committed schema is what the types make. After changing a message type, regenerate it:
    /// `FOMO_WRITE_SCHEMA=1 cargo test -p fomo-worker --lib committed_schema`.
    #[test]
    fn the_committed_schema_is_the_one_the_types_make() {
        let made = serde_json::to_string_pretty(&schema()).unwrap() + "\n";
        if std::env::var_os("FOMO_WRITE_SCHEMA").is_some() {
            std::fs::write(COMMITTED, &made).unwrap();
        }
        let committed = std::fs::read_to_string(COMMITTED).unwrap_or_default();
        assert!(committed == made, "docs/protocol.schema.json is stale: regenerate it with FOMO_WRITE_SCHEMA=1 (see this test)");
    }

    #[test]
    fn requests_carry_their_type_and_only_the_fields_they_set() {
        let m = Reset {
            init_state_index: 3,
            seed: 1,
            render: false,
            trial: 2,
            reset_schedule: ResetSchedule::Rebuild,
            perturbation: None,
            demo: false,
            drawn_scene: false,
        }
        .message();
        assert_eq!(m.kind(), "reset");
        let mut keys: Vec<&str> = m.header.keys().map(String::as_str).collect();
        keys.sort_unstable();
        assert_eq!(keys, ["init_state_index", "render", "reset_schedule", "seed", "trial", "type"]);
        assert_eq!(m.header["reset_schedule"], "rebuild");
        assert_eq!(Close {}.message().header.len(), 1);
    }
}

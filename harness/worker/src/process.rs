//! One worker process: spawn, handshake, request/reply with timeouts, crash detection, kill.

use std::path::PathBuf;
use std::process::{ExitStatus, Stdio};
use std::time::Duration;

use serde_json::Value;
use tokio::process::{Child, Command};
use zeromq::{RouterSocket, Socket, SocketRecv, SocketSend, ZmqMessage};

use super::wire::{Message, WireError};
use crate::paths::Paths;

pub const PROTOCOL_VERSION: u64 = 11;

#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    #[error("worker {worker} did not answer {request} within {timeout:.1?} (log: {log})")]
    Timeout { worker: String, request: String, timeout: Duration, log: String },
    #[error("worker {worker} exited during {request} ({status}); last log lines:\n{tail}")]
    Crashed {
        worker: String,
        request: String,
        status: String,
        tail: String,
        /// The process's own exit code; None when a signal killed it (OOM killer, a kill).
        exit_code: Option<i32>,
    },
    #[error("worker {worker} raised {error_type} during {request}: {message}")]
    Remote { worker: String, request: String, error_type: String, message: String, traceback: String },
    #[error("worker {worker}: protocol version mismatch: {detail}")]
    VersionMismatch { worker: String, detail: String },
    #[error("worker {worker}: {source}")]
    Wire { worker: String, source: WireError },
    #[error("worker {worker}: socket error: {detail}")]
    Socket { worker: String, detail: String },
    /// A reply that lacks a required field or has one of the wrong type: the worker is broken,
    /// not the episode (treated like a crash, never as the episode's outcome).
    #[error("worker {worker} sent a malformed `{reply}` reply: {detail}")]
    Malformed { worker: String, reply: String, detail: String },
    #[error("cannot start worker {worker}: {detail}")]
    Spawn { worker: String, detail: String },
}

impl WorkerError {
    /// Crashes, hangs and broken sockets are retried on a fresh worker; a Python exception is the
    /// episode's own outcome (it would happen again), and a version mismatch is fatal.
    pub fn is_worker_fault(&self) -> bool {
        matches!(self, Self::Timeout { .. } | Self::Crashed { .. } | Self::Socket { .. } | Self::Wire { .. } | Self::Malformed { .. })
    }

    /// The process ended by itself with an exit code (an import error, a broken install): it would
    /// do so again. A worker killed by a signal or hung is a flaky start, not a broken environment.
    pub fn exited_by_itself(&self) -> bool {
        matches!(self, Self::Crashed { exit_code: Some(_), .. })
    }
}

/// How to start workers; shared by every worker of a run.
#[derive(Debug, Clone)]
pub struct WorkerLaunch {
    pub paths: Paths,
    pub sock_dir: PathBuf,
    pub log_dir: PathBuf,
    pub render_backend: crate::RenderBackend,
    /// `--render-devices`: the EGL devices, given to workers round-robin (empty: the default one).
    pub render_devices: Vec<u32>,
    pub tcp: Option<String>,
    pub startup_timeout: Duration,
    /// Mesa llvmpipe rasterizer threads per worker (LP_NUM_THREADS), unless the user set it.
    pub render_threads: usize,
}

/// The largest frame a peer of the worker endpoint may announce: a worker's largest message is an
/// observation, one frame per camera image (64 MiB holds a 4096x4096 RGB render). Anyone who can
/// reach the endpoint (the same user on ipc, any local user with `--tcp`) can send a frame header
/// before authenticating; the length it announces is checked before anything is allocated
/// (harness/vendor/README.md), and a longer one disconnects that peer only.
pub const MAX_FRAME_BYTES: usize = 64 << 20;

fn socket_options() -> zeromq::SocketOptions {
    let mut options = zeromq::SocketOptions::default();
    options.max_frame_size(Some(MAX_FRAME_BYTES));
    options
}

pub struct WorkerHandle {
    pub id: String,
    child: Child,
    /// A ROUTER: every message names its peer, so requests go to the authenticated worker only,
    /// never to another process that connected to the endpoint (a DEALER would deal them out).
    socket: RouterSocket,
    /// The peer that presented this worker's secret in its `ready`; None until then.
    peer: Option<bytes::Bytes>,
    /// Given to the worker alone (its environment); its `ready` must carry it.
    secret: String,
    /// Messages from peers without the secret, ignored.
    rejected: usize,
    next_id: u64,
    log_path: PathBuf,
    /// The worker's answer to `hello` (its versions, renderer and OpenGL implementation).
    pub hello: crate::messages::HelloReply,
    exited: Option<ExitStatus>,
}

impl WorkerHandle {
    /// Starts a worker and completes the version handshake. `generation` distinguishes restarts so a
    /// restarted worker never shares an endpoint (or stale replies) with its predecessor.
    pub async fn spawn(launch: &WorkerLaunch, index: usize, generation: u32) -> Result<Self, WorkerError> {
        let id = format!("w{index}");
        let spawn_err = |detail: String| WorkerError::Spawn { worker: id.clone(), detail };
        let endpoint = match &launch.tcp {
            Some(host) => format!("tcp://{host}:0"),
            None => format!("ipc://{}/w{index}-g{generation}.sock", launch.sock_dir.display()),
        };
        let mut socket = RouterSocket::with_options(socket_options());
        let bound = socket.bind(&endpoint).await.map_err(|e| spawn_err(format!("bind {endpoint}: {e}")))?;
        let bound = bound.to_string();

        std::fs::create_dir_all(&launch.log_dir).map_err(|e| spawn_err(e.to_string()))?;
        let log_path = launch.log_dir.join(format!("{id}.log"));
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .map_err(|e| spawn_err(format!("{}: {e}", log_path.display())))?;
        let log_err = log.try_clone().map_err(|e| spawn_err(e.to_string()))?;
        let mut cmd = Command::from(launch.paths.bridge_command(&[
            "worker",
            "--endpoint",
            &bound,
            "--worker-id",
            &id,
            "--parent-pid",
            &std::process::id().to_string(),
        ]));
        let secret = worker_secret().map_err(|e| spawn_err(format!("cannot read /dev/urandom: {e}")))?;
        cmd.envs(launch.render_backend.env(crate::render::device_of(&launch.render_devices, index)));
        cmd.env("LP_NUM_THREADS", std::env::var("LP_NUM_THREADS").unwrap_or_else(|_| launch.render_threads.to_string()))
            .stdin(Stdio::piped())
            .stdout(Stdio::from(log))
            .stderr(Stdio::from(log_err))
            .kill_on_drop(true);
        let mut child = cmd.spawn().map_err(|e| spawn_err(format!("{}: {e}", launch.paths.python.display())))?;
        // The secret goes down a pipe, one line, then the pipe closes: an environment variable
        // would stay readable in /proc/PID/environ for the worker's whole life. A worker that
        // died before reading it is reported by the handshake below.
        if let Some(mut stdin) = child.stdin.take() {
            use tokio::io::AsyncWriteExt;
            let _ = stdin.write_all(format!("{secret}\n").as_bytes()).await;
        }

        let mut handle = WorkerHandle {
            id: id.clone(),
            child,
            socket,
            peer: None,
            secret,
            rejected: 0,
            next_id: 1,
            log_path,
            hello: Default::default(),
            exited: None,
        };
        let ready = handle.receive("startup", launch.startup_timeout).await?;
        if ready.kind() != "ready" {
            return Err(WorkerError::Socket { worker: id, detail: format!("expected `ready`, got `{}`", ready.kind()) });
        }
        let hello = handle
            .request(crate::messages::Request::message(&crate::messages::Hello::ours()), Duration::from_secs(30))
            .await
            .map_err(|e| match e {
                WorkerError::Remote { worker, error_type, message, .. } if error_type == "ProtocolMismatch" => {
                    WorkerError::VersionMismatch { worker, detail: message }
                }
                other => other,
            })?;
        // The version first, from the raw header: a worker of another version may lack fields of
        // this one's reply, and must be refused as such, not as a malformed reply.
        let theirs = hello.header.get("protocol").and_then(Value::as_u64);
        if theirs != Some(PROTOCOL_VERSION) {
            return Err(WorkerError::VersionMismatch {
                worker: handle.id.clone(),
                detail: format!("orchestrator speaks protocol {PROTOCOL_VERSION}, worker answered {theirs:?}"),
            });
        }
        handle.hello = crate::protocol::header(&handle.id, &hello, "hello")?;
        Ok(handle)
    }

    pub fn pid(&self) -> Option<u32> {
        self.child.id()
    }

    /// Sends one request and waits for its reply; only one request is ever in flight.
    pub async fn request(&mut self, mut msg: Message, timeout: Duration) -> Result<Message, WorkerError> {
        let request = msg.kind().to_string();
        let id = self.next_id;
        self.next_id += 1;
        msg.header.insert("id".into(), Value::from(id));
        if let Some(status) = self.exited {
            return Err(self.crashed(&request, status));
        }
        let Some(peer) = self.peer.clone() else {
            return Err(WorkerError::Socket { worker: self.id.clone(), detail: "no authenticated worker to send to".into() });
        };
        let mut frames = msg.encode();
        frames.push_front(peer);
        self.socket.send(frames).await.map_err(|e| WorkerError::Socket { worker: self.id.clone(), detail: e.to_string() })?;
        loop {
            let reply = self.receive(&request, timeout).await?;
            // A reply to an older request can only follow a timeout we already gave up on: drop it.
            if reply.header.get("id").and_then(Value::as_u64) != Some(id) && reply.kind() != "error" {
                continue;
            }
            if reply.kind() == "error" {
                let e: crate::messages::ErrorReply = crate::protocol::header(&self.id, &reply, "error")?;
                return Err(WorkerError::Remote {
                    worker: self.id.clone(),
                    request,
                    error_type: e.error_type,
                    message: e.message,
                    traceback: e.traceback.unwrap_or_default(),
                });
            }
            return Ok(reply);
        }
    }

    /// The next message of this worker's authenticated peer within `timeout`. Before the peer is
    /// known, only a `ready` that carries the secret is taken (and names the peer); messages of any
    /// other peer are counted and dropped, never answered.
    async fn receive(&mut self, request: &str, timeout: Duration) -> Result<Message, WorkerError> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let outcome = tokio::select! {
                r = tokio::time::timeout_at(deadline, self.socket.recv()) => Ok(r),
                status = self.child.wait() => Err(status),
            };
            let frames = match outcome {
                Ok(Ok(Ok(frames))) => frames,
                Ok(Ok(Err(e))) => return Err(WorkerError::Socket { worker: self.id.clone(), detail: e.to_string() }),
                Ok(Err(_)) => {
                    let log = match self.rejected {
                        0 => self.log_path.display().to_string(),
                        n => format!(
                            "{}; {n} message(s) came from peers without this worker's secret: another process on the endpoint, \
                             or a fomo_bridge older than protocol 5",
                            self.log_path.display()
                        ),
                    };
                    return Err(WorkerError::Timeout { worker: self.id.clone(), request: request.to_string(), timeout, log });
                }
                Err(status) => {
                    let status = status.map_err(|e| WorkerError::Socket { worker: self.id.clone(), detail: e.to_string() })?;
                    self.exited = Some(status);
                    return Err(self.crashed(request, status));
                }
            };
            let (from, payload) = split_peer(frames);
            match &self.peer {
                Some(peer) if from.as_ref() == Some(peer) => {
                    return Message::decode(payload).map_err(|source| WorkerError::Wire { worker: self.id.clone(), source });
                }
                Some(_) => self.rejected += 1,
                None => match Message::decode(payload) {
                    Ok(m) if m.kind() == "ready" && secret_matches(&m, &self.secret) => {
                        self.peer = from;
                        return Ok(m);
                    }
                    _ => self.rejected += 1,
                },
            }
        }
    }

    fn crashed(&self, request: &str, status: ExitStatus) -> WorkerError {
        WorkerError::Crashed {
            worker: self.id.clone(),
            request: request.to_string(),
            status: describe_exit(status),
            exit_code: status.code(),
            tail: log_tail(&self.log_path, 8),
        }
    }

    /// Asks the worker to close its simulator and exit; kills it if it does not within the grace period.
    pub async fn shutdown(mut self, grace: Duration) {
        if self.exited.is_none() {
            let _ = self.request(crate::messages::Request::message(&crate::messages::Close {}), grace).await;
            if tokio::time::timeout(grace, self.child.wait()).await.is_err() {
                let _ = self.child.kill().await;
            }
        }
        let _ = self.socket.close().await;
    }

    pub async fn kill(mut self) {
        let _ = self.child.kill().await;
        let _ = self.socket.close().await;
    }
}

/// A ROUTER message: the peer's identity frame, then the message's own frames.
fn split_peer(message: ZmqMessage) -> (Option<bytes::Bytes>, ZmqMessage) {
    let mut frames = message.into_vecdeque();
    let peer = frames.pop_front();
    let payload = ZmqMessage::try_from(frames).unwrap_or_else(|_| ZmqMessage::from(bytes::Bytes::new()));
    (peer, payload)
}

/// 128 random bits, hex: what a worker's `ready` must echo.
fn worker_secret() -> std::io::Result<String> {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Compared in constant time: how long a wrong guess takes says nothing about the secret.
/// A `ready` that does not parse as one carries no secret.
fn secret_matches(ready: &Message, secret: &str) -> bool {
    let ready: Option<crate::messages::Ready> = serde_json::from_value(Value::Object(ready.header.clone())).ok();
    let given = ready.as_ref().map_or(&b""[..], |r| r.secret.as_bytes());
    given.len() == secret.len() && given.iter().zip(secret.as_bytes()).fold(0u8, |acc, (a, b)| acc | (a ^ b)) == 0
}

fn describe_exit(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit code {code}"),
        (None, Some(sig)) => format!("killed by signal {sig}"),
        _ => status.to_string(),
    }
}

/// The last `lines` meaningful lines of a worker log, each cut to 300 characters: the banners every
/// simulator import prints (robosuite's macro warnings, gym's deprecation notice) are left out, so
/// an error record holds the error.
pub fn log_tail(path: &std::path::Path, lines: usize) -> String {
    const BANNERS: [&str; 6] = [
        "[robosuite WARNING]",
        "Gym has been unmaintained",
        "Please upgrade to Gymnasium",
        "Users of this version of Gym",
        "See the migration guide",
        "[robosuite INFO]",
    ];
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let meaningful: Vec<String> = text
        .lines()
        .filter(|l| !l.trim().is_empty() && !BANNERS.iter().any(|b| l.trim_start().starts_with(b)))
        .map(|l| if l.chars().count() > 300 { format!("{}...", l.chars().take(300).collect::<String>()) } else { l.to_string() })
        .collect();
    meaningful[meaningful.len().saturating_sub(lines)..].join("\n")
}

#[cfg(test)]
mod tests {
    #[test]
    fn log_tail_leaves_out_banners_and_cuts_long_lines() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("w0.log");
        let long = "x".repeat(400);
        std::fs::write(
            &log,
            format!(
                "[robosuite WARNING] No private macro file found! (macros.py:53)\nGym has been unmaintained since 2022\n\
                 Traceback (most recent call last):\n  File \"env.py\", line 3\nMemoryError\n{long}\n\n"
            ),
        )
        .unwrap();
        let tail = super::log_tail(&log, 3);
        assert_eq!(tail, format!("  File \"env.py\", line 3\nMemoryError\n{}...", "x".repeat(300)));
        assert!(!super::log_tail(&log, 10).contains("robosuite"));
    }
}

//! Runs a policy for all workers: requests that arrive while the policy is busy are served together
//! in the next batch, so a GPU policy sees batch sizes up to the number of workers.

use std::sync::Arc;

use anyhow::{anyhow, bail, Result};
use tokio::sync::{mpsc, oneshot};

use super::{ActionChunk, EpisodeEnd, EpisodeKey, Observation, Policy, PolicySpec, PolicyVisuals};

type Reply = Result<(ActionChunk, Option<PolicyVisuals>), String>;

struct Request {
    obs: Observation,
    /// The episode is recorded: ask the policy for its visual outputs too.
    visuals: bool,
    reply: oneshot::Sender<Reply>,
}

#[derive(Clone)]
pub struct PolicyClient {
    tx: mpsc::Sender<Request>,
    pub spec: PolicySpec,
    policy: Arc<dyn Policy>,
}

impl PolicyClient {
    pub async fn act(&self, obs: Observation) -> Result<ActionChunk> {
        Ok(self.request(obs, false).await?.0)
    }

    /// The chunk and, if the policy has any, its visual outputs (for a recorded episode).
    pub async fn act_with_visuals(&self, obs: Observation) -> Result<crate::ChunkWithVisuals> {
        self.request(obs, true).await
    }

    /// Tells the policy an episode has ended (on a blocking thread: a remote policy may send a message).
    pub async fn episode_end(&self, episode: EpisodeKey, end: EpisodeEnd) {
        let policy = self.policy.clone();
        let _ = tokio::task::spawn_blocking(move || policy.episode_end(&episode, &end)).await;
    }

    async fn request(&self, obs: Observation, visuals: bool) -> Result<crate::ChunkWithVisuals> {
        let (reply, rx) = oneshot::channel();
        self.tx.send(Request { obs, visuals, reply }).await.map_err(|_| anyhow!("policy runtime has stopped"))?;
        rx.await.map_err(|_| anyhow!("policy runtime dropped the request"))?.map_err(|e| anyhow!(e))
    }
}

/// Starts the batching loop; it ends when every client is dropped.
pub fn start(policy: Arc<dyn Policy>) -> PolicyClient {
    let spec = policy.spec().clone();
    let (tx, mut rx) = mpsc::channel::<Request>(1024);
    let max_batch = spec.max_batch.max(1);
    let action_dim = spec.action_dim;
    let hooks = policy.clone();
    tokio::spawn(async move {
        while let Some(first) = rx.recv().await {
            let mut batch = vec![first];
            while batch.len() < max_batch {
                match rx.try_recv() {
                    Ok(r) => batch.push(r),
                    Err(_) => break,
                }
            }
            let visuals = batch.iter().any(|r| r.visuals);
            let (observations, replies): (Vec<Observation>, Vec<_>) = batch.into_iter().map(|r| (r.obs, r.reply)).unzip();
            let p = policy.clone();
            let result = tokio::task::spawn_blocking(move || {
                let chunks = if visuals {
                    p.act_with_visuals(&observations)
                } else {
                    p.act(&observations).into_iter().map(|r| r.map(|c| (c, None))).collect()
                };
                if chunks.len() != observations.len() {
                    bail!("policy returned {} results for {} observations", chunks.len(), observations.len());
                }
                Ok(chunks)
            })
            .await
            .map_err(|e| anyhow!("policy panicked: {e}"))
            .and_then(|r| r);
            match result {
                Ok(chunks) => {
                    for (chunk, reply) in chunks.into_iter().zip(replies) {
                        let _ = reply
                            .send(chunk.map_err(|e| format!("{e:#}")).and_then(|(c, v)| Ok((check_chunk(action_dim, c, "policy")?, v))));
                    }
                }
                Err(e) => {
                    for reply in replies {
                        let _ = reply.send(Err(format!("{e:#}")));
                    }
                }
            }
        }
    });
    PolicyClient { tx, spec, policy: hooks }
}

/// The largest action value a chunk may hold. The env's actions are in [-1, 1] and robosuite
/// clips what is outside; a value beyond this is no action but a broken policy or server (a
/// unit mix-up, garbage decoded as floats), so its episode fails instead of being clipped quietly.
pub const MAX_ACTION_MAGNITUDE: f64 = 1e6;

/// A chunk that is empty, has the wrong width or holds NaN/inf (or a value beyond
/// [`MAX_ACTION_MAGNITUDE`]) never reaches a simulator. `who` names the source in the message
/// ("policy", "the server").
pub fn check_chunk(action_dim: usize, chunk: ActionChunk, who: &str) -> Result<ActionChunk, String> {
    if chunk.is_empty() {
        return Err(format!("{who} returned an empty action chunk"));
    }
    for (t, a) in chunk.iter().enumerate() {
        if a.len() != action_dim {
            return Err(format!("{who} returned an action of dimension {} at chunk index {t}, expected {action_dim}", a.len()));
        }
        if let Some(d) = a.iter().position(|v| !v.is_finite()) {
            return Err(format!("{who} returned a non-finite action (value {} at chunk index {t}, dim {d})", a[d]));
        }
        if let Some(d) = a.iter().position(|v| v.abs() > MAX_ACTION_MAGNITUDE) {
            return Err(format!(
                "{who} returned an action value {:e} at chunk index {t}, dim {d}: beyond ±{MAX_ACTION_MAGNITUDE:e} (env actions are in [-1, 1])",
                a[d]
            ));
        }
    }
    Ok(chunk)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_actions_are_rejected() {
        let err = check_chunk(2, vec![vec![0.0, f64::NAN]], "policy").unwrap_err();
        assert!(err.contains("non-finite") && err.contains("dim 1"), "{err}");
        assert!(check_chunk(2, vec![vec![0.0]], "policy").unwrap_err().contains("dimension 1"));
        assert!(check_chunk(2, vec![], "policy").is_err());
        assert!(check_chunk(2, vec![vec![0.1, -1.0]], "policy").is_ok());
        let huge = check_chunk(2, vec![vec![0.0, 0.5], vec![1e300, 0.0]], "the server").unwrap_err();
        assert!(huge.contains("action value 1e300 at chunk index 1, dim 0"), "{huge}");
        assert!(check_chunk(1, vec![vec![-1e6]], "policy").is_ok(), "large but clipped by the env: still an action");
    }
}

//! Splitting one plan into N shards (`--shard I/N`) and putting them back together.
//!
//! The full plan is built exactly as for an unsharded run; `assign` then gives every episode one
//! shard. The unit of assignment is a block of consecutive trials of one task, because a worker
//! keeps its env per task and, under the reference reset schedule, reaches trial k by resets
//! (docs/evaluation.md): a shard holding trials 0..25 of a task pays for 25 resets once, a shard
//! holding every third trial would pay them again and again. Tasks are split into blocks only when
//! there are fewer tasks than shards. Blocks go to shards by longest-processing-time-first on their
//! step budget (trials x max_steps), so the long libero_10 tasks are dealt out first and spread over
//! every shard, and no shard's budget exceeds another's by more than one block.
//!
//! Every shard writes the full plan as `plan.tsv` (one line per episode: id, shard, init state,
//! step budget, prompt), so `merge` and `status` know each shard's episodes, also those of a shard
//! that never started, without rebuilding the plan. Its SHA-256 is the plan digest of run.json.

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::plan::{EpisodePlan, RunConfig};

/// `--shard I/N`: this run holds shard I of N (0 <= I < N).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("expected I/N with 0 <= I < N (e.g. 0/4), got {s:?}");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (usize, usize) = (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
        if count == 0 {
            return Err(format!("the shard count must be at least 1, got {s:?}"));
        }
        if index >= count {
            return Err(format!("shard index {index} is out of range for {count} shards (0..={}), got {s:?}", count - 1));
        }
        Ok(Shard { index, count })
    }
}

/// The shard of every episode of `plan` (the canonical, unshuffled plan), for `count` shards.
pub fn assign(plan: &[EpisodePlan], count: usize) -> Vec<usize> {
    let count = count.max(1);
    // Runs of consecutive episodes of one task: the canonical plan lists a task's trials together.
    let mut tasks: Vec<std::ops::Range<usize>> = Vec::new();
    for (i, p) in plan.iter().enumerate() {
        match tasks.last_mut() {
            Some(r) if plan[r.start].key.suite == p.key.suite && plan[r.start].key.task_index == p.key.task_index => r.end = i + 1,
            _ => tasks.push(i..i + 1),
        }
    }
    let blocks_per_task = count.div_ceil(tasks.len().max(1));
    let mut blocks: Vec<std::ops::Range<usize>> = Vec::new();
    for t in &tasks {
        let (len, b) = (t.len(), blocks_per_task.min(t.len()));
        blocks.extend((0..b).map(|j| t.start + j * len / b..t.start + (j + 1) * len / b));
    }
    let weight = |r: &std::ops::Range<usize>| plan[r.clone()].iter().map(|p| u64::from(p.max_steps)).sum::<u64>();
    let mut order: Vec<usize> = (0..blocks.len()).collect();
    order.sort_by_key(|&b| std::cmp::Reverse(weight(&blocks[b]))); // stable: canonical order among equals
    let mut load = vec![0u64; count];
    let mut out = vec![0usize; plan.len()];
    for b in order {
        let shard = (0..count).min_by_key(|&s| (load[s], s)).expect("count >= 1");
        load[shard] += weight(&blocks[b]);
        blocks[b].clone().for_each(|i| out[i] = shard);
    }
    out
}

/// What run.json records of a run's plan: the full plan's digest and size, the digest of the
/// protocol configuration (without the shard), and the shard, if any.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanDigest {
    /// Episodes of the full (unsharded) plan.
    pub full_episodes: usize,
    /// SHA-256 of plan.tsv.
    pub full_sha256: String,
    /// SHA-256 of the protocol configuration with the shard left out: equal for every shard.
    pub config_sha256: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<Shard>,
    /// Episodes this run holds (its shard's, or the full plan).
    pub episodes: usize,
}

/// What `fomo-eval merge` put together (run.json `merged`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Merged {
    pub shard_count: usize,
    pub shards: Vec<MergedShard>,
    /// Shards no directory was given for.
    pub missing_shards: Vec<usize>,
    /// Planned episodes no shard's journal holds (`--allow-missing` only).
    pub missing_episodes: Vec<String>,
    pub planned_episodes: usize,
    /// Every planned episode is in the merged journal.
    pub complete: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MergedShard {
    pub index: usize,
    /// The shard's run directory, as given to merge.
    pub dir: String,
    /// Its run.json status when merged.
    pub status: crate::manifest::RunStatus,
    /// Episodes its journal holds / its share of the plan.
    pub finished: usize,
    pub planned: usize,
}

/// One line of plan.tsv.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedEpisode {
    pub id: String,
    pub shard: usize,
}

pub const PLAN_FILE: &str = "plan.tsv";

/// plan.tsv of a canonical plan assigned to `count` shards (1: an unsharded run).
pub fn plan_text(plan: &[EpisodePlan], count: usize) -> String {
    let shards = assign(plan, count);
    let mut s = String::from("# episode\tshard\tinit_state\tmax_steps\tprompt\n");
    for (p, shard) in plan.iter().zip(shards) {
        let prompt = serde_json::to_string(&p.prompt).unwrap_or_default();
        s.push_str(&format!("{}\t{shard}\t{}\t{}\t{prompt}\n", p.id(), p.key.init_state_index, p.max_steps));
    }
    s
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// The digest of a protocol configuration, shard left out (every shard of one plan has the same).
pub fn config_digest(config: &RunConfig) -> String {
    let mut c = config.clone();
    c.shard = None;
    sha256_hex(serde_json::to_string(&c).unwrap_or_default().as_bytes())
}

/// Reads DIR/plan.tsv, checking it against the digest run.json recorded.
pub fn read_plan(dir: &Path, digest: &PlanDigest) -> Result<Vec<PlannedEpisode>> {
    let path = dir.join(PLAN_FILE);
    let bytes = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
    if sha256_hex(&bytes) != digest.full_sha256 {
        bail!("{} does not match the plan digest in run.json (edited or damaged)", path.display());
    }
    let text = String::from_utf8(bytes).with_context(|| format!("{} is not UTF-8", path.display()))?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate().filter(|(_, l)| !l.starts_with('#')) {
        let mut cols = line.split('\t');
        match (cols.next(), cols.next().and_then(|s| s.parse().ok())) {
            (Some(id), Some(shard)) => out.push(PlannedEpisode { id: id.to_string(), shard }),
            _ => bail!("{}: line {} is not `episode<TAB>shard<TAB>...`", path.display(), n + 1),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::catalog::TaskEntry;
    use crate::plan::EpisodeKey;
    use crate::rng::SplitMix64;
    use crate::suite::{Benchmark, Member};

    /// A canonical plan: for each (suite, max_steps, tasks), `trials` trials of every task.
    fn plan(suites: &[(&str, u32, usize)], trials: u32) -> Vec<EpisodePlan> {
        let mut out = Vec::new();
        for &(suite, max_steps, tasks) in suites {
            let member = Member { benchmark: Benchmark::Libero, suite: suite.into(), max_steps };
            for t in 0..tasks {
                for trial in 0..trials {
                    out.push(EpisodePlan {
                        key: EpisodeKey { suite: suite.into(), task_index: t, trial, init_state_index: trial as usize, seed: 7 },
                        member: member.clone(),
                        task: TaskEntry::new(t, "t", "", 50),
                        max_steps,
                        prompt: "p".into(),
                    });
                }
            }
        }
        out
    }

    #[test]
    fn shard_specs_parse_and_bad_ones_say_why() {
        assert_eq!("2/5".parse::<Shard>(), Ok(Shard { index: 2, count: 5 }));
        assert_eq!("0/1".parse::<Shard>().unwrap().to_string(), "0/1");
        for (bad, why) in
            [("3/3", "out of range"), ("0/0", "at least 1"), ("x", "expected I/N"), ("1/", "expected I/N"), ("-1/2", "expected")]
        {
            let e = bad.parse::<Shard>().unwrap_err();
            assert!(e.contains(why), "{bad}: {e}");
        }
    }

    /// The property: for many plans and shard counts, every episode lands in exactly one shard
    /// (so the union of the shards is the plan, without overlap), the shards' step budgets differ by
    /// at most one block, a task is cut into blocks only when there are fewer tasks than shards, and
    /// the assignment is a function of the plan alone.
    #[test]
    fn shards_partition_every_plan_and_balance_the_step_budget() {
        let mut rng = SplitMix64::new(2026);
        for case in 0..300 {
            let n_suites = 1 + (rng.next_u64() % 4) as usize;
            let suites: Vec<(String, u32, usize)> =
                (0..n_suites).map(|s| (format!("s{s}"), [220, 280, 300, 520][s], 1 + (rng.next_u64() % 12) as usize)).collect();
            let refs: Vec<(&str, u32, usize)> = suites.iter().map(|(a, b, c)| (a.as_str(), *b, *c)).collect();
            let trials = 1 + (rng.next_u64() % 10) as u32;
            let p = plan(&refs, trials);
            let n = 1 + (rng.next_u64() % (p.len() as u64 + 5)) as usize; // up to beyond the plan's size
            let a = assign(&p, n);
            assert_eq!(a.len(), p.len());
            assert!(a.iter().all(|&s| s < n), "case {case}");
            assert_eq!(a, assign(&p, n), "deterministic");
            let n_tasks: usize = refs.iter().map(|s| s.2).sum();
            let blocks = n.div_ceil(n_tasks).min(trials as usize);
            let max_block = refs.iter().map(|s| u64::from(s.1) * u64::from(trials).div_ceil(blocks as u64)).max().unwrap();
            let mut load = vec![0u64; n];
            p.iter().zip(&a).for_each(|(e, &s)| load[s] += u64::from(e.max_steps));
            let (lo, hi) = (*load.iter().min().unwrap(), *load.iter().max().unwrap());
            // With fewer blocks than shards some shards are empty; the others hold one block each.
            if n_tasks * blocks >= n {
                assert!(hi - lo <= max_block, "case {case}: loads {load:?}, block {max_block}");
            } else {
                assert!(hi <= max_block, "case {case}");
            }
            if n <= n_tasks {
                // Whole tasks: every trial of a task in one shard.
                for w in p.windows(2).zip(a.windows(2)) {
                    if w.0[0].key.task_index == w.0[1].key.task_index && w.0[0].key.suite == w.0[1].key.suite {
                        assert_eq!(w.1[0], w.1[1], "case {case}: a task was split with {n} shards and {n_tasks} tasks");
                    }
                }
            }
        }
    }

    #[test]
    fn long_tasks_are_spread_over_every_shard() {
        // The four LIBERO suites; libero_10 (520 steps) must not land on one shard.
        let p = plan(&[("libero_spatial", 220, 10), ("libero_object", 280, 10), ("libero_goal", 300, 10), ("libero_10", 520, 10)], 50);
        for n in [2, 3, 4, 5, 7, 10] {
            let a = assign(&p, n);
            let mut long = vec![0usize; n];
            p.iter().zip(&a).filter(|(e, _)| e.key.suite == "libero_10").for_each(|(_, &s)| long[s] += 1);
            let (lo, hi) = (*long.iter().min().unwrap(), *long.iter().max().unwrap());
            assert!(lo > 0 && hi - lo <= 50, "{n} shards: libero_10 episodes per shard {long:?}");
        }
        // More shards than tasks: tasks are cut into blocks of consecutive trials.
        let a = assign(&p, 100);
        let first: Vec<usize> = (0..50).map(|t| a[t]).collect();
        assert!(first.windows(2).filter(|w| w[0] != w[1]).count() <= 2, "{first:?}");
    }

    #[test]
    fn plan_file_round_trips_and_refuses_an_edited_copy() {
        let p = plan(&[("libero_goal", 300, 3)], 2);
        let dir = tempfile::tempdir().unwrap();
        let text = plan_text(&p, 2);
        std::fs::write(dir.path().join(PLAN_FILE), &text).unwrap();
        let mut digest = PlanDigest {
            full_episodes: p.len(),
            full_sha256: sha256_hex(text.as_bytes()),
            config_sha256: String::new(),
            shard: None,
            episodes: p.len(),
        };
        let read = read_plan(dir.path(), &digest).unwrap();
        assert_eq!(read.iter().map(|e| e.id.as_str()).collect::<Vec<_>>(), p.iter().map(|e| e.id()).collect::<Vec<_>>());
        assert_eq!(read.iter().map(|e| e.shard).collect::<Vec<_>>(), assign(&p, 2));
        digest.full_sha256 = "0".repeat(64);
        assert!(read_plan(dir.path(), &digest).unwrap_err().to_string().contains("does not match the plan digest"));
    }
}

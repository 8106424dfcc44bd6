//! `fomo-eval merge`: the shards of one plan (`--shard I/N` runs) put back together into an
//! ordinary run directory that report, compare, history and validate's oracle read unchanged.
//!
//! Shards are merged only when they are parts of one run: the same protocol, plan, shard count,
//! fomo-eval version, simulator versions and unavailable instances (each difference is named).
//! An episode is counted once: as in a resumed run, its first evaluated record wins, whichever
//! shard directory holds it (a shard run again into a second directory may repeat episodes).
//! Missing shards or episodes stop the merge unless `--allow-missing`, which marks the result
//! incomplete in run.json (`merged.complete`, status `incomplete`) and in every table.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};

use crate::journal::{self, EpisodeRecord, Outcome};
use crate::manifest::{self, Manifest, RunStatus};
use crate::results;
use crate::rundir::{LockError, RunLock};
use crate::shard::{self, Merged, MergedShard, PlanDigest, PlannedEpisode, Shard};
use crate::BadInput;

/// One shard directory, read.
struct ShardRun {
    dir: PathBuf,
    manifest: Manifest,
    digest: PlanDigest,
    shard: Shard,
}

/// What merging found, written or not.
pub struct MergeReport {
    pub merged: Merged,
    /// Shards that hold fewer episodes than their share (missing or unfinished), to run again.
    pub to_rerun: Vec<usize>,
    pub written: bool,
}

/// The run directories named by `inputs`: each one itself if it holds a run.json, else its
/// subfolders that do (a parent of shard directories, e.g. OUT/shards).
pub fn find_runs(inputs: &[PathBuf]) -> Result<Vec<PathBuf>, BadInput> {
    let mut out = Vec::new();
    for dir in inputs {
        if dir.join("run.json").is_file() {
            out.push(dir.clone());
            continue;
        }
        let found = crate::rundir::runs_in(dir).map_err(|e| BadInput(anyhow!("cannot read {}: {e}", dir.display())))?;
        if found.is_empty() {
            return Err(BadInput(anyhow!("{} holds no fomo-eval run (no run.json in it or in its subfolders)", dir.display())));
        }
        out.extend(found);
    }
    Ok(out)
}

fn read_shard(dir: &Path) -> Result<ShardRun, BadInput> {
    let manifest = Manifest::load(dir).map_err(BadInput::from)?;
    let (Some(digest), Some(shard)) = (manifest.plan.clone(), manifest.config.shard) else {
        return Err(BadInput(anyhow!("{} is not a shard (a run made with --shard I/N); there is nothing to merge it with", dir.display())));
    };
    Ok(ShardRun { dir: dir.to_path_buf(), manifest, digest, shard })
}

/// Every way `b` is not a part of the same run as `a`, named.
fn differences(a: &ShardRun, b: &ShardRun) -> Vec<String> {
    let mut d = Vec::new();
    let mut check = |what: &str, x: String, y: String| {
        if x != y {
            d.push(format!("{what}: {} has {x}, {} has {y}", a.dir.display(), b.dir.display()));
        }
    };
    check("shard count", a.shard.count.to_string(), b.shard.count.to_string());
    let (mut ca, mut cb) = (a.manifest.config.clone(), b.manifest.config.clone());
    ca.shard = None;
    cb.shard = None;
    for (key, x, y) in ca.differences(&cb) {
        check(&format!("configuration `{key}`"), x, y);
    }
    check("plan digest", a.digest.full_sha256.clone(), b.digest.full_sha256.clone());
    check("fomo-eval version", a.manifest.fomo_eval_version.clone(), b.manifest.fomo_eval_version.clone());
    // A shard that ran no episode never met a worker: it has no simulator versions to compare.
    let (sa, sb) = (&a.manifest.simulator, &b.manifest.simulator);
    if !sa.is_null() && !sb.is_null() && sa != sb {
        let keys: BTreeSet<&String> = sa.as_object().into_iter().chain(sb.as_object()).flat_map(|o| o.keys()).collect();
        let differing: Vec<&str> = keys.into_iter().filter(|k| sa.get(k.as_str()) != sb.get(k.as_str())).map(|k| k.as_str()).collect();
        check("simulator versions", "theirs".into(), format!("other {}", differing.join(", ")));
    }
    let unavailable = |m: &Manifest| m.unavailable.iter().map(|u| format!("{}/{}", u.suite, u.task_index)).collect::<Vec<_>>().join(",");
    check("unavailable instances (assets installed)", unavailable(&a.manifest), unavailable(&b.manifest));
    d
}

/// Merges the shard directories `dirs` into `out` (written only when complete or `allow_missing`).
/// `expect`: the shard count the caller was told (`--expect-shards`); a different one is refused
/// before anything is written.
pub fn merge(dirs: &[PathBuf], out: &Path, allow_missing: bool, expect: Option<usize>) -> Result<MergeReport> {
    let mut shards: Vec<ShardRun> = dirs.iter().map(|d| read_shard(d)).collect::<Result<_, _>>()?;
    shards.sort_by(|a, b| (a.shard.index, &a.dir).cmp(&(b.shard.index, &b.dir)));
    let Some(first) = shards.first() else { bail!(BadInput(anyhow!("no shard directories given"))) };
    let d: Vec<String> = shards[1..].iter().flat_map(|s| differences(first, s)).collect();
    if !d.is_empty() {
        bail!(BadInput(anyhow!("these directories are not shards of one run:\n  {}", d.join("\n  "))));
    }
    if let Some(s) = shards.iter().find(|s| std::fs::canonicalize(&s.dir).ok() == std::fs::canonicalize(out).ok()) {
        bail!(BadInput(anyhow!("--out {} is one of the shards", s.dir.display())));
    }
    let count = first.shard.count;
    if let Some(n) = expect.filter(|&n| n != count) {
        bail!(BadInput(anyhow!("--expect-shards {n}, but the shards were made for {count}")));
    }
    let plan: Vec<PlannedEpisode> = shard::read_plan(&first.dir, &first.digest).map_err(BadInput::from)?;
    let owner: BTreeMap<&str, usize> = plan.iter().map(|e| (e.id.as_str(), e.shard)).collect();

    let mut records: BTreeMap<String, EpisodeRecord> = BTreeMap::new();
    let mut shard_rows = Vec::new();
    for s in &shards {
        let journal = s.dir.join("episodes.jsonl");
        let held = if journal.exists() { journal::read(&journal).map_err(BadInput::from)? } else { BTreeMap::new() };
        for (id, rec) in &held {
            match owner.get(id.as_str()) {
                None => bail!(BadInput(anyhow!("{} holds episode {id}, which the plan does not contain", s.dir.display()))),
                Some(&o) if o != s.shard.index => bail!(BadInput(anyhow!(
                    "{} (shard {}) holds episode {id}, which belongs to shard {o}/{count}",
                    s.dir.display(),
                    s.shard
                ))),
                Some(_) => {}
            }
            // The journal's own rule, across directories: the first evaluated record wins.
            let keep = records.get(id).is_none_or(|r| r.outcome == Outcome::Error && rec.outcome != Outcome::Error);
            if keep {
                records.insert(id.clone(), rec.clone());
            }
        }
        let planned = plan.iter().filter(|e| e.shard == s.shard.index).count();
        shard_rows.push(MergedShard {
            index: s.shard.index,
            dir: s.dir.display().to_string(),
            status: s.manifest.status,
            finished: held.len(),
            planned,
        });
    }
    let present: BTreeSet<usize> = shards.iter().map(|s| s.shard.index).collect();
    let missing_shards: Vec<usize> = (0..count).filter(|i| !present.contains(i)).collect();
    let missing_episodes: Vec<String> = plan.iter().filter(|e| !records.contains_key(&e.id)).map(|e| e.id.clone()).collect();
    // A shard holds only its own episodes (checked above): those missing name the shards to run.
    let to_rerun: Vec<usize> =
        plan.iter().filter(|e| !records.contains_key(&e.id)).map(|e| e.shard).collect::<BTreeSet<_>>().into_iter().collect();
    let complete = missing_episodes.is_empty();
    let merged =
        Merged { shard_count: count, shards: shard_rows, missing_shards, missing_episodes, planned_episodes: plan.len(), complete };
    if !complete && !allow_missing {
        return Ok(MergeReport { merged, to_rerun, written: false });
    }
    write(&shards, &plan, records, &merged, out)?;
    Ok(MergeReport { merged, to_rerun, written: true })
}

/// Writes the merged run directory: journal in plan order, plan.tsv, results.json, run.json,
/// recordings and worker logs (hard links where the file system allows, else copies).
fn write(
    shards: &[ShardRun],
    plan: &[PlannedEpisode],
    records: BTreeMap<String, EpisodeRecord>,
    merged: &Merged,
    out: &Path,
) -> Result<()> {
    let _merging = merge_lock(out)?;
    prepare_out(out)?;
    let _lock = RunLock::acquire(out).map_err(|e| anyhow!("cannot lock {}: {e:?}", out.display()))?;
    let first = &shards[0];
    let ordered: Vec<&EpisodeRecord> = plan.iter().filter_map(|e| records.get(&e.id)).collect();
    let mut journal = Vec::new();
    for r in &ordered {
        journal.extend(serde_json::to_vec(r)?);
        journal.push(b'\n');
    }
    manifest::write_atomic(&out.join("episodes.jsonl"), &journal)?;
    let plan_text = std::fs::read(first.dir.join(shard::PLAN_FILE))?;
    manifest::write_atomic(&out.join(shard::PLAN_FILE), &plan_text)?;
    let m = &first.manifest;
    let suite_order: Vec<String> = m.config.suite.members.iter().map(|x| x.suite.clone()).collect();
    let table = results::aggregate(ordered.iter().copied(), &suite_order, plan.len(), &m.unavailable);
    manifest::write_json_atomic(&out.join("results.json"), &table)?;
    manifest::write_json_atomic(&out.join(results::CostFile::FILE), &results::CostFile::of(&table))?;

    let mut manifest = m.clone();
    manifest.config.shard = None;
    manifest.plan = Some(PlanDigest { shard: None, episodes: plan.len(), ..first.digest.clone() });
    manifest.simulator = shards.iter().map(|s| s.manifest.simulator.clone()).find(|v| !v.is_null()).unwrap_or_default();
    manifest.sessions = Vec::new();
    for s in shards {
        for session in &s.manifest.sessions {
            manifest.sessions.push(manifest::Session { shard: Some(s.shard.index), ..session.clone() });
        }
    }
    manifest.started_at = shards.iter().map(|s| s.manifest.started_at.clone()).min().unwrap_or_default();
    manifest.ended_at = shards.iter().filter_map(|s| s.manifest.ended_at.clone()).max();
    let all_completed = shards.iter().all(|s| s.manifest.status == RunStatus::Completed);
    manifest.status = if merged.complete && all_completed { RunStatus::Completed } else { RunStatus::Incomplete };
    manifest.merged = Some(merged.clone());
    manifest.save(out)?;
    if manifest.policy.name == "expert" {
        // A sharded `validate`: the solvability table of the whole plan (each shard wrote its own).
        let records: Vec<EpisodeRecord> = ordered.iter().map(|r| (*r).clone()).collect();
        crate::solvability::write(out, &crate::solvability::from_records(&records), &manifest.config.suite.name)?;
    }

    for s in shards {
        link_tree(&s.dir.join("recordings"), &out.join("recordings"))?;
        link_tree(&s.dir.join("workers"), &out.join("workers").join(format!("shard-{}", s.shard.index)))?;
    }
    Ok(())
}

/// `--out` must be new, empty, or an earlier merge (replaced).
/// One merge into `out` at a time. The lock is a hidden file beside it (`.NAME.merging`), since
/// `out` itself may be an earlier merge that this one replaces; a second merge started meanwhile
/// is refused, naming the first, before it touches anything.
fn merge_lock(out: &Path) -> Result<RunLock> {
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "out".into());
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).with_context(|| format!("cannot create {}", parent.display()))?;
    match RunLock::acquire_at(&parent.join(format!(".{name}.merging"))) {
        Ok(lock) => Ok(lock),
        Err(LockError::Held { pid }) => Err(BadInput(anyhow!(
            "{} is being merged into by {}; wait for it to finish, then merge again",
            out.display(),
            LockError::holder(pid)
        ))
        .into()),
        Err(LockError::Io(e)) => Err(anyhow!("cannot lock {}: {e}", parent.join(format!(".{name}.merging")).display())),
    }
}

fn prepare_out(out: &Path) -> Result<()> {
    if out.exists() {
        if !out.is_dir() {
            bail!(BadInput(anyhow!("--out {} is a file, not a directory", out.display())));
        }
        let empty = std::fs::read_dir(out)?.next().is_none();
        if !empty {
            let earlier = Manifest::load(out).is_ok_and(|m| m.merged.is_some());
            if !earlier {
                bail!(BadInput(anyhow!("--out {} already exists and is not an earlier merge; choose another --out", out.display())));
            }
            std::fs::remove_dir_all(out).with_context(|| format!("cannot replace the earlier merge {}", out.display()))?;
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))
}

/// Links every file under `from` to the same place under `to` (copies across file systems); an
/// existing target is kept (the same episode's recording from an earlier shard directory).
fn link_tree(from: &Path, to: &Path) -> Result<()> {
    if !from.is_dir() {
        return Ok(());
    }
    std::fs::create_dir_all(to)?;
    for e in std::fs::read_dir(from)? {
        let e = e?;
        let (src, dst) = (e.path(), to.join(e.file_name()));
        if e.file_type()?.is_dir() {
            link_tree(&src, &dst)?;
        } else if !dst.exists() && std::fs::hard_link(&src, &dst).is_err() {
            std::fs::copy(&src, &dst).with_context(|| format!("cannot copy {} to {}", src.display(), dst.display()))?;
        }
    }
    Ok(())
}

//! The append-only episode journal (`episodes.jsonl`): one JSON line per finished episode, written
//! and fsynced as it finishes, so a killed run loses at most the episodes still in flight.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Success,
    Failure,
    /// The episode could not be evaluated (worker fault after retries, simulator exception, policy
    /// error). Never counted as a failure: tables report errors separately.
    Error,
}

/// Why an `error` episode could not be evaluated. The journal stores it as the first word of the
/// record's `error` text (`expert_no_grasp: no collision-free grasp of plate_1`), so journals
/// written before the type existed read the same; [`ErrorClass::of`] is the one parser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum ErrorClass {
    /// The worker crashed, hung or broke the protocol on every attempt.
    WorkerFault,
    /// The simulator raised an exception (it would raise it again).
    SimulatorError,
    /// The policy failed or returned an invalid chunk.
    PolicyError,
    /// The perturbation could not be applied to this scene (docs/perturbations.md).
    PerturbationInfeasible,
    /// The scripted expert has no skill for a goal predicate (docs/expert.md).
    ExpertUnsupported,
    /// The scripted expert found no collision-free grasp (docs/expert.md).
    ExpertNoGrasp,
}

impl ErrorClass {
    const ALL: [ErrorClass; 6] = [
        ErrorClass::WorkerFault,
        ErrorClass::SimulatorError,
        ErrorClass::PolicyError,
        ErrorClass::PerturbationInfeasible,
        ErrorClass::ExpertUnsupported,
        ErrorClass::ExpertNoGrasp,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            ErrorClass::WorkerFault => "worker_fault",
            ErrorClass::SimulatorError => "simulator_error",
            ErrorClass::PolicyError => "policy_error",
            ErrorClass::PerturbationInfeasible => "perturbation_infeasible",
            ErrorClass::ExpertUnsupported => "expert_unsupported",
            ErrorClass::ExpertNoGrasp => "expert_no_grasp",
        }
    }

    /// The class of a worker exception that says the instance cannot be attempted as given (not a
    /// simulator fault, not a failure of the task); other exceptions are `SimulatorError`.
    pub fn of_instance_exception(python_type: &str) -> Option<ErrorClass> {
        match python_type {
            "PerturbationInfeasible" => Some(ErrorClass::PerturbationInfeasible),
            "ExpertUnsupported" => Some(ErrorClass::ExpertUnsupported),
            "ExpertNoGrasp" => Some(ErrorClass::ExpertNoGrasp),
            _ => None,
        }
    }

    /// The journal's `error` text for this class.
    pub fn message(self, detail: &str) -> String {
        format!("{}: {detail}", self.as_str())
    }

    /// The class an `error` text starts with (its first word, up to `:` or a space).
    pub fn of(error: &str) -> Option<ErrorClass> {
        let word = error.split([':', ' ']).next().unwrap_or_default();
        ErrorClass::ALL.into_iter().find(|c| c.as_str() == word)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub suite: String,
    pub task_index: usize,
    pub task_name: String,
    pub instruction: String,
    pub trial: u32,
    pub init_state_index: usize,
    pub seed: u64,
    pub outcome: Outcome,
    pub success: bool,
    /// Policy steps executed (warm-up excluded).
    pub steps: usize,
    pub max_steps: u32,
    pub wall_s: f64,
    /// Why the episode did not end normally (error outcomes only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// SHA-256 over the per-frame digests of every rendered frame, in order.
    pub frames_sha256: String,
    /// SHA-256 of the final simulator state.
    pub final_state_sha256: String,
    pub attempts: u32,
    pub worker: String,
    /// Perturbation suites: the family, difficulty (1-5) and exact parameters of this episode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub family: Option<crate::perturb::Family>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub difficulty: Option<u8>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub perturbation: Option<crate::perturb::Perturbation>,
    /// `--policy expert`: the expert's phase when the episode ended (what failed, for failures).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expert_phase: Option<String>,
    /// Whether the worker built a new env for this episode (false: it reset the one it had for the
    /// same scene; the outcome is the same either way, this only explains the wall time).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub env_built: Option<bool>,
    /// `demos --scenes drawn`: the episode started from the scene its reset drew, this far from
    /// the nearest official init state.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drawn_scene: Option<DrawnScene>,
    /// SHA-256 of the simulator state the policy's first observation was rendered from (after the
    /// init state and the warm-up, before any policy action): two runs' episodes with equal
    /// digests started from the same scene, so `compare` can pair them. None for episodes that
    /// ended before it (errors) and for journals written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_state_sha256: Option<String>,
    /// CPU seconds of the worker process (all its threads: physics, rendering, the expert) from
    /// the episode's reset to its last observation. None before protocol 11.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worker_cpu_s: Option<f64>,
    /// Wall seconds the orchestrator waited for the policy's actions (inference, transport);
    /// None for the expert, which acts inside the worker.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy_s: Option<f64>,
    /// What the episode did towards its BDDL goal, from privileged state (worker protocol 11).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal: Option<crate::failure::GoalFacts>,
    /// Why it failed (crate::failure::classify); None for successes and for failures without facts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<crate::failure::FailureClass>,
}

/// A scene drawn by the env's own reset (the BDDL's placement regions) instead of a fixed init
/// state, and the official init state nearest to it (largest absolute difference over the
/// flattened sim state, time excluded). `nearest_official` is None for a task without init states.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct DrawnScene {
    pub nearest_official: Option<f64>,
    pub nearest_index: Option<usize>,
}

impl EpisodeRecord {
    /// Why an `error` episode was not evaluated; None for evaluated ones.
    pub fn error_class(&self) -> Option<ErrorClass> {
        self.error.as_deref().and_then(ErrorClass::of)
    }
}

impl EpisodeRecord {
    pub fn key(&self) -> String {
        episode_id(&self.suite, self.task_index, self.trial)
    }
}

pub fn episode_id(suite: &str, task_index: usize, trial: u32) -> String {
    format!("{suite}/{task_index}/{trial}")
}

/// The finished episodes of a journal, read-only (reports, comparisons): the first record of an
/// episode wins and a torn last line is ignored, exactly as a resumed run would see them.
/// The records of a journal, for readers (report, compare, history): a damaged last line is
/// skipped with a warning saying what it was, never changed (only a run, under its lock, cuts it).
pub fn read(path: &Path) -> Result<BTreeMap<String, EpisodeRecord>> {
    let parsed = parse(path)?;
    if let Some(d) = &parsed.damage {
        eprintln!("warning: {}: ignoring {d}", path.display());
    }
    if let Some(c) = conflicts_note(path, &parsed.conflicts) {
        eprintln!("warning: {c}");
    }
    Ok(parsed.records)
}

/// Episodes with a second evaluated record that differs from the first: the harness runs an
/// episode once, so such a line came from an edit or a journal pasted together. The first record
/// is the one counted; this says so, and how to move the others aside.
fn conflicts_note(path: &Path, conflicts: &[(usize, String)]) -> Option<String> {
    let (first, _) = conflicts.first()?;
    let keys: Vec<&str> = conflicts.iter().take(5).map(|(_, k)| k.as_str()).collect();
    let more = if conflicts.len() > 5 { ", ..." } else { "" };
    Some(format!(
        "{}: {} line(s) (the first: line {first}) record episodes already recorded with another result ({}{more}); \
         the first record of each is counted. `fomo-eval repair {}` moves the later ones to episodes.rejected.jsonl",
        path.display(),
        conflicts.len(),
        keys.join(", "),
        path.parent().unwrap_or(Path::new(".")).display()
    ))
}

/// The records of a journal another process may be appending to (`status`): a torn last line is
/// what a write in progress looks like, so it is left out without a word.
pub fn read_live(path: &Path) -> Result<BTreeMap<String, EpisodeRecord>> {
    Ok(parse(path)?.records)
}

struct Parsed {
    records: BTreeMap<String, EpisodeRecord>,
    /// Bytes up to the end of the last whole, readable line.
    valid_len: usize,
    /// What follows them, described (bytes, line, why), if anything.
    damage: Option<String>,
    /// (line, episode) of every evaluated record of an episode that already had a different one.
    conflicts: Vec<(usize, String)>,
}

fn parse(path: &Path) -> Result<Parsed> {
    let text = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut records = BTreeMap::new();
    let mut valid_len = 0usize;
    let mut damage = None;
    let mut conflicts = Vec::new();
    for (i, line) in text.split_inclusive(|b| *b == b'\n').enumerate() {
        let n = i + 1;
        if !line.ends_with(b"\n") {
            damage = Some(format!("a torn last line (line {n}, {} bytes from byte {valid_len}: an interrupted write)", line.len()));
            break;
        }
        match serde_json::from_slice::<EpisodeRecord>(line) {
            Ok(rec) => {
                // An episode is never counted twice: its first evaluated record wins, else its
                // first record (an `error` is superseded only by a `--retry-errors` rerun).
                match records.entry(rec.key()) {
                    std::collections::btree_map::Entry::Vacant(v) => {
                        v.insert(rec);
                    }
                    std::collections::btree_map::Entry::Occupied(mut o) => {
                        if o.get().outcome == Outcome::Error && rec.outcome != Outcome::Error {
                            o.insert(rec);
                        } else if conflicting(o.get(), &rec) {
                            conflicts.push((n, rec.key()));
                        }
                    }
                }
                valid_len += line.len();
            }
            Err(e) if valid_len + line.len() == text.len() => {
                damage = Some(format!("an unreadable last line (line {n}, {} bytes from byte {valid_len}): {e}", line.len()));
                break;
            }
            Err(e) => anyhow::bail!(
                "{} is damaged at line {n} (byte {valid_len}): {e}\n  fix: `fomo-eval repair {}` moves unreadable lines to a side file \
                 and keeps the rest (--dry-run shows what it would do)",
                path.display(),
                path.parent().unwrap_or(Path::new(".")).display()
            ),
        }
    }
    Ok(Parsed { records, valid_len, damage, conflicts })
}

/// A later evaluated record of an evaluated episode that says something else (an exact copy of
/// the line is harmless: it counts once).
fn conflicting(first: &EpisodeRecord, later: &EpisodeRecord) -> bool {
    first.outcome != Outcome::Error && later.outcome != Outcome::Error && first != later
}

/// What `repair` found (and, unless a dry run, did).
#[derive(Debug)]
pub struct Repair {
    pub kept: usize,
    /// (line number, bytes) of every line moved aside.
    pub moved: Vec<(usize, usize)>,
    pub side_file: PathBuf,
}

/// `fomo-eval repair`: every line of the journal that is not a whole, readable record is appended
/// to `episodes.rejected.jsonl` beside it and the journal keeps the rest, in order (rewritten
/// atomically). The caller holds the run's lock.
pub fn repair(path: &Path, dry_run: bool) -> Result<Repair> {
    use std::io::Write;
    let text = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let (mut kept, mut rejected, mut moved) = (Vec::new(), Vec::new(), Vec::new());
    let mut n_kept = 0;
    // The first evaluated record of each episode; a later one that differs goes aside too.
    let mut evaluated: BTreeMap<String, EpisodeRecord> = BTreeMap::new();
    for (i, line) in text.split_inclusive(|b| *b == b'\n').enumerate() {
        let rec = line.ends_with(b"\n").then(|| serde_json::from_slice::<EpisodeRecord>(line).ok()).flatten();
        let conflict = rec.as_ref().is_some_and(|r| evaluated.get(&r.key()).is_some_and(|first| conflicting(first, r)));
        if let (Some(r), false) = (rec, conflict) {
            if r.outcome != Outcome::Error {
                evaluated.entry(r.key()).or_insert(r);
            }
            kept.extend_from_slice(line);
            n_kept += 1;
        } else {
            moved.push((i + 1, line.len()));
            rejected.extend_from_slice(line);
            if !line.ends_with(b"\n") {
                rejected.push(b'\n');
            }
        }
    }
    let side_file = path.with_file_name("episodes.rejected.jsonl");
    if !dry_run && !moved.is_empty() {
        let mut side = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&side_file)
            .with_context(|| format!("cannot write {}", side_file.display()))?;
        side.write_all(&rejected).and_then(|_| side.sync_all()).with_context(|| format!("cannot write {}", side_file.display()))?;
        let tmp = path.with_file_name(format!(".episodes.jsonl.{}.repair", std::process::id()));
        let mut f = File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
        f.write_all(&kept).and_then(|_| f.sync_all()).with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("cannot replace {}", path.display()))?;
        if let Some(dir) = path.parent() {
            File::open(dir).and_then(|d| d.sync_all())?;
        }
    }
    Ok(Repair { kept: n_kept, moved, side_file })
}

pub struct Journal {
    path: PathBuf,
    file: File,
    cut: Option<String>,
    conflicts: Option<String>,
}

impl Journal {
    /// Opens (creating if needed) the journal and returns the episodes already finished. A torn last
    /// line from a killed process is cut off so the next append starts on a clean line.
    pub fn open(path: &Path) -> Result<(Self, BTreeMap<String, EpisodeRecord>)> {
        let mut done = BTreeMap::new();
        let (mut cut, mut conflicts) = (None, None);
        if path.exists() {
            let parsed = parse(path)?;
            conflicts = conflicts_note(path, &parsed.conflicts);
            done = parsed.records;
            if let Some(d) = parsed.damage {
                OpenOptions::new().write(true).open(path)?.set_len(parsed.valid_len as u64)?;
                cut = Some(format!("cut {d} from {}", path.display()));
            }
        }
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("cannot open the journal {}", path.display()))?;
        Ok((Self { path: path.to_path_buf(), file, cut, conflicts }, done))
    }

    /// What opening the journal cut from its end, if anything (for the run's log).
    pub fn cut(&self) -> Option<&str> {
        self.cut.as_deref()
    }

    /// Records of episodes already recorded with another result, if any (for the run's log).
    pub fn conflicts(&self) -> Option<&str> {
        self.conflicts.as_deref()
    }

    /// Appends one line, durably. A failed append (a full disk) is undone: the file is cut back to
    /// its length before it, so the journal never holds a partial line.
    pub fn append(&mut self, rec: &EpisodeRecord) -> Result<()> {
        let mut line = serde_json::to_vec(rec)?;
        line.push(b'\n');
        let before = self.file.metadata().with_context(|| format!("cannot read {}", self.path.display()))?.len();
        if let Err(e) = self.file.write_all(&line).and_then(|_| self.file.sync_data()) {
            // Truncating needs no free space; if even that fails, the next open cuts the torn tail.
            let _ = self.file.set_len(before).and_then(|_| self.file.sync_data());
            return Err(anyhow::Error::new(e).context(format!("cannot append to {}", self.path.display())));
        }
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn an_error_text_names_its_class_in_its_first_word() {
        assert_eq!(ErrorClass::of("expert_no_grasp: no collision-free grasp of plate_1"), Some(ErrorClass::ExpertNoGrasp));
        assert_eq!(ErrorClass::of("worker_fault after 3 attempts: worker w0 exited"), Some(ErrorClass::WorkerFault));
        assert_eq!(ErrorClass::of(&ErrorClass::PolicyError.message("bad chunk")), Some(ErrorClass::PolicyError));
        assert_eq!(ErrorClass::of("expert_no_grasping: x"), None);
        assert_eq!(ErrorClass::of_instance_exception("ExpertUnsupported"), Some(ErrorClass::ExpertUnsupported));
        assert_eq!(ErrorClass::of_instance_exception("ValueError"), None);
    }

    pub fn record(task: usize, trial: u32, outcome: Outcome) -> EpisodeRecord {
        EpisodeRecord {
            suite: "libero_goal".into(),
            task_index: task,
            task_name: format!("task{task}"),
            instruction: "do it".into(),
            trial,
            init_state_index: trial as usize,
            seed: 7,
            outcome,
            success: outcome == Outcome::Success,
            steps: 3,
            max_steps: 300,
            wall_s: 1.0,
            error: None,
            frames_sha256: "ab".into(),
            final_state_sha256: "cd".into(),
            attempts: 1,
            worker: "w0".into(),
            family: None,
            difficulty: None,
            perturbation: None,
            expert_phase: None,
            env_built: None,
            drawn_scene: None,
            start_state_sha256: None,
            worker_cpu_s: None,
            policy_s: None,
            goal: None,
            failure: None,
        }
    }

    #[test]
    fn torn_last_line_is_cut_and_appends_continue() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("episodes.jsonl");
        {
            let (mut j, done) = Journal::open(&path).unwrap();
            assert!(done.is_empty());
            j.append(&record(0, 0, Outcome::Success)).unwrap();
        }
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"{\"suite\":\"libero_go").unwrap();
        drop(f);
        let (mut j, done) = Journal::open(&path).unwrap();
        assert_eq!(done.len(), 1);
        j.append(&record(0, 1, Outcome::Failure)).unwrap();
        let (_, done) = Journal::open(&path).unwrap();
        assert_eq!(done.keys().cloned().collect::<Vec<_>>(), vec!["libero_goal/0/0", "libero_goal/0/1"]);
    }

    #[test]
    fn duplicate_lines_count_once() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("episodes.jsonl");
        let (mut j, _) = Journal::open(&path).unwrap();
        j.append(&record(1, 0, Outcome::Success)).unwrap();
        j.append(&record(1, 0, Outcome::Failure)).unwrap();
        let (_, done) = Journal::open(&path).unwrap();
        assert_eq!(done.len(), 1);
        assert_eq!(done["libero_goal/1/0"].outcome, Outcome::Success);
        // Said (the first record is counted), and repair moves the conflicting line aside.
        let parsed = parse(&path).unwrap();
        assert_eq!(parsed.conflicts, vec![(2, "libero_goal/1/0".to_string())]);
        let note = conflicts_note(&path, &parsed.conflicts).unwrap();
        assert!(note.contains("1 line(s) (the first: line 2)") && note.contains("fomo-eval repair"), "{note}");
        let fixed = repair(&path, false).unwrap();
        assert_eq!((fixed.kept, fixed.moved.len()), (1, 1));
        assert!(parse(&path).unwrap().conflicts.is_empty());
        // An exact copy of a line is no conflict.
        let line = std::fs::read(&path).unwrap();
        std::fs::write(&path, [&line[..], &line[..]].concat()).unwrap();
        assert!(parse(&path).unwrap().conflicts.is_empty());
    }

    #[test]
    fn repair_moves_unreadable_lines_aside_and_keeps_the_rest_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("episodes.jsonl");
        let (mut j, _) = Journal::open(&path).unwrap();
        j.append(&record(1, 0, Outcome::Success)).unwrap();
        drop(j);
        let good = std::fs::read(&path).unwrap();
        let third = serde_json::to_vec(&record(3, 0, Outcome::Failure)).unwrap();
        std::fs::write(&path, [&good[..], b"{\"suite\": broken\n", &third[..], b"\n", b"{\"torn"].concat()).unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains("damaged at line 2") && e.contains("fomo-eval repair"), "{e}");

        let dry = repair(&path, true).unwrap();
        assert_eq!((dry.kept, dry.moved.clone()), (2, vec![(2, 17), (4, 6)]));
        assert!(!dry.side_file.exists(), "a dry run changes nothing");
        repair(&path, false).unwrap();
        let done = read(&path).unwrap();
        assert_eq!(done.keys().cloned().collect::<Vec<_>>(), vec!["libero_goal/1/0", "libero_goal/3/0"]);
        assert_eq!(std::fs::read_to_string(&dry.side_file).unwrap(), "{\"suite\": broken\n{\"torn\n");
        assert!(repair(&path, false).unwrap().moved.is_empty());
    }

    #[test]
    fn opening_cuts_a_torn_tail_and_says_what_it_cut() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("episodes.jsonl");
        let (mut j, _) = Journal::open(&path).unwrap();
        j.append(&record(1, 0, Outcome::Success)).unwrap();
        drop(j);
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"{\"sui").unwrap();
        let (j, done) = Journal::open(&path).unwrap();
        assert_eq!(done.len(), 1);
        assert!(j.cut().unwrap().contains("a torn last line (line 2, 5 bytes"), "{:?}", j.cut());
    }

    #[test]
    fn an_error_is_superseded_by_a_later_evaluated_record_only() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("episodes.jsonl");
        let (mut j, _) = Journal::open(&path).unwrap();
        j.append(&record(1, 0, Outcome::Error)).unwrap();
        j.append(&record(1, 0, Outcome::Error)).unwrap();
        j.append(&record(1, 0, Outcome::Failure)).unwrap();
        j.append(&record(1, 0, Outcome::Success)).unwrap();
        j.append(&record(2, 0, Outcome::Error)).unwrap();
        let done = read(&path).unwrap();
        assert_eq!((done["libero_goal/1/0"].outcome, done["libero_goal/2/0"].outcome), (Outcome::Failure, Outcome::Error));
    }
}

//! Reading a run directory back (run.json + episodes.jsonl), for everything that reads finished or
//! running runs without writing them: report, compare, history, nightly, status.

use std::path::{Path, PathBuf};

use anyhow::Result;

use crate::journal::{self, EpisodeRecord};
use crate::manifest::Manifest;
use crate::results::{self, Results};

/// One run directory, read back.
pub struct RunData {
    pub dir: PathBuf,
    /// The method's name in tables (`--labels`, else the policy spec).
    pub label: String,
    pub manifest: Manifest,
    pub records: Vec<EpisodeRecord>,
    pub results: Results,
}

impl RunData {
    pub fn load(dir: &Path) -> Result<Self> {
        let manifest = Manifest::load(dir)?;
        let journal = dir.join("episodes.jsonl");
        let records: Vec<EpisodeRecord> = if journal.exists() { journal::read(&journal)?.into_values().collect() } else { Vec::new() };
        let order: Vec<String> = manifest.config.suite.members.iter().map(|m| m.suite.clone()).collect();
        // A merge made with --allow-missing knows its plan: its tables say how much is missing.
        let planned = manifest.merged.as_ref().map_or(records.len(), |m| m.planned_episodes);
        let results = results::aggregate(&records, &order, planned, &manifest.unavailable);
        Ok(RunData { dir: dir.to_path_buf(), label: manifest.policy.name.clone(), manifest, records, results })
    }

    /// The same run with only the episodes `keep` accepts, its tables aggregated again (a
    /// baseline cut to the episodes a run stopped early by its sequential check ran).
    pub fn only(mut self, keep: impl Fn(&EpisodeRecord) -> bool) -> Self {
        self.records.retain(|r| keep(r));
        let order: Vec<String> = self.manifest.config.suite.members.iter().map(|m| m.suite.clone()).collect();
        self.results = results::aggregate(&self.records, &order, self.records.len(), &self.manifest.unavailable);
        self
    }

    pub fn suite(&self, suite: &str) -> Option<&results::SuiteRow> {
        self.results.suites.iter().find(|s| s.suite == suite)
    }

    pub fn task(&self, suite: &str, task: usize) -> Option<&results::TaskRow> {
        self.suite(suite)?.tasks.iter().find(|t| t.task_index == task)
    }
}

/// The subfolders of `dir` that hold a run (a run.json), sorted: the shards of a sharded run.
pub fn runs_in(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)?.flatten().map(|e| e.path()).filter(|p| p.join("run.json").is_file()).collect();
    found.sort();
    Ok(found)
}

/// The one writer of a run directory: an advisory lock on `DIR/.lock`, held for the whole run and
/// released when dropped (or when the process dies, however it dies). Readers (report, compare,
/// history) never take it.
pub struct RunLock {
    _file: std::fs::File,
}

/// Why a run directory could not be locked.
#[derive(Debug)]
pub enum LockError {
    /// Another process holds it; its pid, as it wrote it (None: it took the lock a moment ago
    /// and has not written it yet).
    Held {
        pid: Option<u32>,
    },
    Io(std::io::Error),
}

impl LockError {
    /// Who holds the lock, for a message: "another fomo-eval (pid N)".
    pub fn holder(pid: Option<u32>) -> String {
        match pid {
            Some(pid) => format!("another fomo-eval (pid {pid})"),
            None => "another fomo-eval, started a moment ago".into(),
        }
    }
}

impl RunLock {
    pub const FILE: &'static str = ".lock";

    pub fn acquire(dir: &Path) -> std::result::Result<Self, LockError> {
        Self::acquire_at(&dir.join(Self::FILE))
    }

    /// The same lock on the file `path` (created if needed): for a writer of something that
    /// cannot hold its own lock file (a directory `merge` replaces).
    pub fn acquire_at(path: &Path) -> std::result::Result<Self, LockError> {
        use std::io::{Read, Seek, Write};
        let mut file = std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(false).open(path).map_err(LockError::Io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                // The holder writes its pid right after it locks: a writer started at the same
                // moment may read before that, so it looks again for a little while.
                for _ in 0..20 {
                    let mut pid = String::new();
                    let _ = file.rewind().and_then(|_| file.read_to_string(&mut pid));
                    if let Ok(pid) = pid.trim().parse::<u32>() {
                        return Err(LockError::Held { pid: Some(pid) });
                    }
                    std::thread::sleep(std::time::Duration::from_millis(10));
                }
                return Err(LockError::Held { pid: None });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(LockError::Io(e)),
        }
        // The pid is for the message a second writer gets; the lock itself is what excludes it.
        file.set_len(0).and_then(|_| file.rewind()).and_then(|_| write!(file, "{}", std::process::id())).map_err(LockError::Io)?;
        Ok(RunLock { _file: file })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_writer_is_refused_with_the_holders_pid_until_the_first_lets_go() {
        let dir = tempfile::tempdir().unwrap();
        let first = RunLock::acquire(dir.path()).unwrap();
        match RunLock::acquire(dir.path()) {
            Err(LockError::Held { pid }) => assert_eq!(pid, Some(std::process::id())),
            Err(LockError::Io(e)) => panic!("{e}"),
            Ok(_) => panic!("two writers hold one run directory"),
        }
        drop(first);
        assert!(RunLock::acquire(dir.path()).is_ok());
    }

    #[test]
    fn a_holder_that_has_not_written_its_pid_yet_is_named_without_one() {
        let dir = tempfile::tempdir().unwrap();
        // Locked, the pid not written: as a writer is between its lock and its write.
        let held = std::fs::File::create(dir.path().join(RunLock::FILE)).unwrap();
        held.try_lock().unwrap();
        match RunLock::acquire(dir.path()) {
            Err(LockError::Held { pid: None }) => {}
            other => panic!("{:?}", other.map(|_| ())),
        }
        assert_eq!(LockError::holder(None), "another fomo-eval, started a moment ago");
        assert_eq!(LockError::holder(Some(7)), "another fomo-eval (pid 7)");
    }
}

//! The run history: an embedded SQLite database (bundled, no server) in which every finished run is
//! registered with its manifest and aggregates, so trends and the last accepted baseline can be
//! found without walking run directories. Registration is one transaction: a process killed
//! half-way leaves the previous state; concurrent registrations wait for each other (WAL + busy
//! timeout).

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result};
use rusqlite::{params, Connection, OptionalExtension};

use crate::report::{pct, RunData};

pub const DEFAULT_DB: &str = "runs/history.sqlite";

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY,
    run_dir TEXT NOT NULL UNIQUE,
    suite TEXT NOT NULL,
    policy TEXT NOT NULL,
    label TEXT NOT NULL,
    status TEXT NOT NULL,
    started_at TEXT NOT NULL,
    registered_at TEXT NOT NULL,
    git_revision TEXT NOT NULL,
    evaluated INTEGER NOT NULL,
    successes INTEGER NOT NULL,
    errors INTEGER NOT NULL,
    success_rate REAL NOT NULL,
    accepted INTEGER NOT NULL DEFAULT 0,
    manifest TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS cells (
    run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    suite TEXT NOT NULL,
    task_index INTEGER,
    task_name TEXT,
    evaluated INTEGER NOT NULL,
    successes INTEGER NOT NULL,
    errors INTEGER NOT NULL,
    success_rate REAL NOT NULL,
    ci95_low REAL NOT NULL,
    ci95_high REAL NOT NULL,
    failures TEXT
);
CREATE INDEX IF NOT EXISTS cells_run ON cells(run_id);
";

pub struct History {
    conn: Connection,
}

/// One run's rate on one member suite (`history --json` prints a list of these).
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrendPoint {
    pub suite: String,
    pub started_at: String,
    pub label: String,
    pub accepted: bool,
    pub evaluated: u64,
    pub successes: u64,
    pub rate: f64,
    pub ci95: [f64; 2],
    /// The run's status (`completed`, or `decided`: a nightly its sequential check stopped early).
    pub status: String,
    /// Failure classes and their counts (empty for runs registered before histories kept them,
    /// or whose journals predate protocol 11).
    pub failures: std::collections::BTreeMap<fomo_core::failure::FailureClass, u64>,
}

impl History {
    pub fn open(path: &Path) -> Result<Self> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        }
        let conn = Connection::open(path).with_context(|| format!("cannot open the run history {}", path.display()))?;
        // A file that is not SQLite fails at the first statement: name it there.
        let setup = |conn: &Connection| -> rusqlite::Result<()> {
            conn.busy_timeout(Duration::from_secs(30))?;
            conn.pragma_update(None, "journal_mode", "WAL")?;
            conn.pragma_update(None, "foreign_keys", "ON")?;
            conn.execute_batch(SCHEMA)?;
            // Histories made before failure classes were kept get the column (NULL for old rows).
            let has_failures: bool =
                conn.query_row("SELECT COUNT(*) FROM pragma_table_info('cells') WHERE name = 'failures'", [], |r| r.get(0))?;
            if !has_failures {
                conn.execute_batch("ALTER TABLE cells ADD COLUMN failures TEXT")?;
            }
            Ok(())
        };
        setup(&conn).with_context(|| format!("{} is not a fomo-eval run history", path.display()))?;
        Ok(History { conn })
    }

    /// Registers (or re-registers, replacing its aggregates) a run directory; returns its id.
    pub fn register(&mut self, run: &RunData) -> Result<i64> {
        let dir = std::path::absolute(&run.dir).unwrap_or_else(|_| run.dir.clone());
        let m = &run.manifest;
        let o = &run.results.overall;
        // IMMEDIATE: take the write lock up front; a deferred transaction that reads first cannot
        // wait for the lock when it upgrades and fails with "database is locked" under concurrency.
        let tx = self.conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
        let accepted: bool = tx
            .query_row("SELECT accepted FROM runs WHERE run_dir = ?1", [dir.to_string_lossy()], |r| r.get(0))
            .optional()?
            .unwrap_or(false);
        tx.execute("DELETE FROM runs WHERE run_dir = ?1", [dir.to_string_lossy()])?;
        tx.execute(
            "INSERT INTO runs (run_dir, suite, policy, label, status, started_at, registered_at, git_revision, evaluated, successes, errors, success_rate, accepted, manifest)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
            params![
                dir.to_string_lossy(),
                m.config.suite.name,
                m.policy.name,
                run.label,
                m.status.as_str(),
                m.started_at,
                crate::manifest::now(),
                m.git_revision,
                o.n as i64,
                o.successes as i64,
                o.errors as i64,
                o.success_rate,
                accepted,
                serde_json::to_string(m)?,
            ],
        )?;
        let id = tx.last_insert_rowid();
        {
            let mut cell = tx.prepare(
                "INSERT INTO cells (run_id, suite, task_index, task_name, evaluated, successes, errors, success_rate, ci95_low, ci95_high, failures) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
            )?;
            for s in &run.results.suites {
                let c = &s.cell;
                cell.execute(params![
                    id,
                    s.suite,
                    None::<i64>,
                    None::<String>,
                    c.n as i64,
                    c.successes as i64,
                    c.errors as i64,
                    c.success_rate,
                    c.ci95[0],
                    c.ci95[1],
                    serde_json::to_string(&c.failures)?
                ])?;
                for t in &s.tasks {
                    let c = &t.cell;
                    cell.execute(params![
                        id,
                        s.suite,
                        t.task_index as i64,
                        t.task_name,
                        c.n as i64,
                        c.successes as i64,
                        c.errors as i64,
                        c.success_rate,
                        c.ci95[0],
                        c.ci95[1],
                        serde_json::to_string(&c.failures)?
                    ])?;
                }
            }
        }
        tx.commit()?;
        Ok(id)
    }

    /// Marks a registered run as the accepted baseline of its suite (a passed nightly gate).
    pub fn accept(&mut self, run_dir: &Path) -> Result<()> {
        let dir = std::path::absolute(run_dir).unwrap_or_else(|_| run_dir.to_path_buf());
        let n = self.conn.execute("UPDATE runs SET accepted = 1 WHERE run_dir = ?1", [dir.to_string_lossy()])?;
        anyhow::ensure!(n == 1, "{} is not registered in the history", dir.display());
        Ok(())
    }

    /// The newest accepted run of `suite`, other than `except`.
    pub fn last_accepted(&self, suite: &str, except: &Path) -> Result<Option<PathBuf>> {
        let except = std::path::absolute(except).unwrap_or_else(|_| except.to_path_buf());
        Ok(self
            .conn
            .query_row(
                "SELECT run_dir FROM runs WHERE suite = ?1 AND accepted = 1 AND run_dir != ?2 ORDER BY started_at DESC, id DESC LIMIT 1",
                params![suite, except.to_string_lossy()],
                |r| r.get::<_, String>(0),
            )
            .optional()?
            .map(PathBuf::from))
    }

    /// Per member suite, every registered run's suite-level cell, oldest first.
    pub fn trend_points(&self, suite: Option<&str>) -> Result<Vec<TrendPoint>> {
        let mut q = self.conn.prepare(
            "SELECT r.started_at, r.label, r.accepted, c.suite, c.evaluated, c.successes, c.success_rate, c.ci95_low, c.ci95_high,
                    r.status, c.failures
             FROM cells c JOIN runs r ON r.id = c.run_id
             WHERE c.task_index IS NULL AND (?1 IS NULL OR r.suite = ?1 OR c.suite = ?1)
             ORDER BY c.suite, r.started_at, r.id",
        )?;
        let rows = q.query_map([suite], |r| {
            Ok(TrendPoint {
                started_at: r.get(0)?,
                label: r.get(1)?,
                accepted: r.get(2)?,
                suite: r.get(3)?,
                evaluated: r.get::<_, i64>(4)? as u64,
                successes: r.get::<_, i64>(5)? as u64,
                rate: r.get(6)?,
                ci95: [r.get(7)?, r.get(8)?],
                status: r.get(9)?,
                failures: r.get::<_, Option<String>>(10)?.and_then(|j| serde_json::from_str(&j).ok()).unwrap_or_default(),
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<Vec<_>>>()?)
    }

    /// Per suite, one line per registered run with its per-suite rates: the trend.
    pub fn trend(&self, suite: Option<&str>) -> Result<String> {
        let mut out = String::new();
        let mut current = String::new();
        for p in self.trend_points(suite)? {
            if p.suite != current {
                out.push_str(&format!(
                    "\n{}\n  {:<22} {:<40} {:>9}  {:>6}  Wilson 95%   accepted  failures\n",
                    p.suite, "started", "method", "succ/n", "rate"
                ));
                current = p.suite.clone();
            }
            out.push_str(&format!(
                "  {:<22} {:<40} {:>9}  {:>5}%  [{}, {}]  {:<8}  {}\n",
                p.started_at,
                p.label.chars().take(40).collect::<String>(),
                format!("{}/{}", p.successes, p.evaluated),
                pct(p.rate),
                pct(p.ci95[0]),
                pct(p.ci95[1]),
                match (p.accepted, p.status.as_str()) {
                    (true, _) => "yes",
                    (false, "decided") => "decided",
                    _ => "",
                },
                fomo_core::failure::summary(&p.failures)
            ));
        }
        if out.is_empty() {
            out.push_str("no runs registered yet\n");
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::tests::constructed_run;

    #[test]
    fn concurrent_registrations_all_land() {
        let tmp = tempfile::tempdir().unwrap();
        let db = tmp.path().join("history.sqlite");
        History::open(&db).unwrap();
        let runs: Vec<PathBuf> = (0..8)
            .map(|i| {
                let d = tmp.path().join(format!("run{i}"));
                constructed_run(&d, &format!("p{i}"), &[("libero_spatial", 0, i, 8 - i, 0), ("libero_spatial", 1, 1, 1, 0)]);
                d
            })
            .collect();
        std::thread::scope(|s| {
            for d in &runs {
                let db = &db;
                s.spawn(move || {
                    let mut h = History::open(db).unwrap();
                    h.register(&RunData::load(d).unwrap()).unwrap();
                });
            }
        });
        let h = History::open(&db).unwrap();
        assert_eq!(h.trend_points(Some("libero-spatial")).unwrap().len(), 8);
        let cells: i64 = h.conn.query_row("SELECT COUNT(*) FROM cells", [], |r| r.get(0)).unwrap();
        assert_eq!(cells, 8 * 3, "one suite row and two task rows per run");
        let trend = h.trend(Some("libero-spatial")).unwrap();
        assert!(trend.contains("p3") && trend.contains("4/10"), "{trend}");
        let page = crate::report::html::trend_page(&h.trend_points(None).unwrap());
        assert_eq!(page.matches("<circle").count(), 8, "one point per run");
        assert!(page.contains("<polygon"));
    }

    #[test]
    fn failure_classes_are_kept_and_old_histories_gain_the_column() {
        use fomo_core::failure::FailureClass;
        let tmp = tempfile::tempdir().unwrap();
        let db = tmp.path().join("history.sqlite");
        // A history as fomo-eval wrote it before failure classes: no `failures` column.
        {
            let old = Connection::open(&db).unwrap();
            old.execute_batch(&SCHEMA.replace(",\n    failures TEXT", "")).unwrap();
            old.execute(
                "INSERT INTO runs (run_dir, suite, policy, label, status, started_at, registered_at, git_revision, evaluated, successes, errors, success_rate, manifest)
                 VALUES ('/old', 'libero-spatial', 'zero', 'old', 'completed', '2026-01-01', '2026-01-01', 'x', 2, 1, 0, 0.5, '{}')",
                [],
            )
            .unwrap();
            old.execute("INSERT INTO cells VALUES (1, 'libero_spatial', NULL, NULL, 2, 1, 0, 0.5, 0.1, 0.9)", []).unwrap();
        }
        let mut h = History::open(&db).unwrap();
        let d = tmp.path().join("new");
        let mut run = constructed_run(&d, "zero", &[("libero_spatial", 0, 1, 2, 0)]);
        for r in run.records.iter_mut().filter(|r| !r.success) {
            r.failure = Some(FailureClass::GraspLost);
        }
        run.results = crate::results::aggregate(&run.records, &["libero_spatial".into()], 3, &[]);
        h.register(&run).unwrap();
        let points = h.trend_points(None).unwrap();
        assert_eq!(points.len(), 2);
        assert!(points[0].failures.is_empty(), "an old row has none");
        assert_eq!(points[1].failures.get(&FailureClass::GraspLost), Some(&2));
        let trend = h.trend(None).unwrap();
        assert!(trend.contains("accepted  failures") && trend.contains("2 grasp_lost"), "{trend}");
    }

    #[test]
    fn re_registering_replaces_and_keeps_acceptance() {
        let tmp = tempfile::tempdir().unwrap();
        let db = tmp.path().join("h.sqlite");
        let d = tmp.path().join("run");
        let run = constructed_run(&d, "p", &[("libero_spatial", 0, 1, 1, 0)]);
        let mut h = History::open(&db).unwrap();
        h.register(&run).unwrap();
        assert_eq!(h.last_accepted("libero-spatial", Path::new("/elsewhere")).unwrap(), None);
        h.accept(&d).unwrap();
        h.register(&run).unwrap();
        assert_eq!(h.trend_points(None).unwrap().len(), 1);
        assert_eq!(h.last_accepted("libero-spatial", Path::new("/elsewhere")).unwrap(), Some(std::path::absolute(&d).unwrap()));
        assert_eq!(h.last_accepted("libero-spatial", &d).unwrap(), None, "a run is never its own baseline");
    }
}

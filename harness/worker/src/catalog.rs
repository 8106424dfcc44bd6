//! Reads a suite's task catalogue from the simulator package (one short worker-Python process).

use anyhow::{bail, Context, Result};

use fomo_core::catalog::Catalog;
use fomo_core::paths::Paths;
use fomo_core::suite::Benchmark;

pub async fn suite_tasks(paths: &Paths, benchmark: Benchmark, suite: &str) -> Result<Catalog> {
    paths.check_python()?;
    let out = tokio::process::Command::from(paths.bridge_command(&["catalog", suite, "--benchmark", benchmark.as_str()]))
        .output()
        .await
        .with_context(|| format!("cannot run {}", paths.python.display()))?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        let last: Vec<&str> = stderr.lines().rev().take(6).collect();
        bail!(
            "reading the task list of {benchmark} {suite} failed ({}):\n{}\n  fix: run `fomo-eval doctor`",
            out.status,
            last.into_iter().rev().collect::<Vec<_>>().join("\n")
        );
    }
    Catalog::from_bridge_stdout(benchmark, suite, &String::from_utf8_lossy(&out.stdout))
}

//! Where fomo-eval finds its Python worker environment, the bridge package and the suites.
//!
//! Resolution order for each: command-line flag, environment variable, then the install
//! location baked in at build time (the repository checkout that `make setup` prepared).

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};

/// The repository root this binary was built from; `make setup` puts the worker virtualenv there.
pub const BUILD_ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");

#[derive(Debug, Clone)]
pub struct Paths {
    pub python: PathBuf,
    pub bridge_dir: PathBuf,
    pub suites_dir: PathBuf,
}

impl Paths {
    pub fn resolve(python: Option<PathBuf>, suites: Option<PathBuf>) -> Self {
        let home = std::env::var_os("FOMO_EVAL_HOME").map(PathBuf::from).unwrap_or_else(|| PathBuf::from(BUILD_ROOT));
        let home = home.canonicalize().unwrap_or(home);
        let python =
            python.or_else(|| std::env::var_os("FOMO_EVAL_PYTHON").map(PathBuf::from)).unwrap_or_else(|| home.join(".venv/bin/python"));
        let suites_dir = suites.or_else(|| std::env::var_os("FOMO_EVAL_SUITES").map(PathBuf::from)).unwrap_or_else(|| home.join("suites"));
        Self { python, bridge_dir: home.join("bridge_py"), suites_dir }
    }

    pub fn check_python(&self) -> Result<()> {
        if !self.python.exists() {
            bail!(
                "the worker Python {} does not exist.\n  fix: run `make setup` in the fomo-eval checkout, or point \
                 --python / FOMO_EVAL_PYTHON at a Python with the simulator packages",
                self.python.display()
            );
        }
        if !self.bridge_dir.join("fomo_bridge").is_dir() {
            bail!("the worker package is missing at {}.\n  fix: set FOMO_EVAL_HOME to the fomo-eval checkout", self.bridge_dir.display());
        }
        Ok(())
    }

    /// A command that runs the bridge package with the worker Python (a std command, so that this
    /// crate needs no async runtime; `tokio::process::Command::from` turns it into an async one).
    pub fn bridge_command(&self, args: &[&str]) -> std::process::Command {
        let mut cmd = std::process::Command::new(&self.python);
        cmd.arg("-m").arg("fomo_bridge").args(args);
        cmd.env("PYTHONPATH", prepend_path(&self.bridge_dir));
        cmd.env("PYTHONUNBUFFERED", "1");
        cmd
    }
}

fn prepend_path(dir: &Path) -> std::ffi::OsString {
    let mut out = dir.as_os_str().to_os_string();
    if let Some(old) = std::env::var_os("PYTHONPATH") {
        out.push(":");
        out.push(old);
    }
    out
}

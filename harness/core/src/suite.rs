//! Declarative suite definitions (`suites/*.toml`): which simulator suites, step budgets, warm-up,
//! trials, seeds and image conventions. Nothing about a protocol is hard-coded in the runner.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::image::ResizeMethod;

/// Which simulator package a member's tasks come from (the worker wraps both).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Benchmark {
    Libero,
    /// LIBERO-Plus: its instances carry their perturbation (docs/liberoplus.md).
    Liberoplus,
    /// LIBERO-PRO: a base suite's tasks in the package's perturbed folders (docs/liberopro.md).
    Liberopro,
}

impl Benchmark {
    /// The name in suite files, run.json and the worker protocol.
    pub fn as_str(self) -> &'static str {
        match self {
            Benchmark::Libero => "libero",
            Benchmark::Liberoplus => "liberoplus",
            Benchmark::Liberopro => "liberopro",
        }
    }

    /// Whether its instances carry their own perturbation (the run's perturbation options apply).
    pub fn is_perturbed(self) -> bool {
        self != Benchmark::Libero
    }
}

impl std::fmt::Display for Benchmark {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SuiteDefaults {
    pub trials: u32,
    pub seed: u64,
    pub warmup_steps: u32,
    pub warmup_action: Vec<f64>,
    pub render_size: [u32; 2],
    pub rotate_180: bool,
    pub resize: ResizeMethod,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Member {
    /// Which simulator package the worker wraps.
    pub benchmark: Benchmark,
    /// The simulator's own suite name, e.g. `libero_spatial`.
    pub suite: String,
    pub max_steps: u32,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SuiteDef {
    pub name: String,
    pub description: String,
    pub defaults: SuiteDefaults,
    pub members: Vec<Member>,
    /// The harness's own perturbation engine: every member task x family x severity becomes an
    /// instance (suite `fomo-plus`; docs/perturbations.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub perturbations: Option<crate::perturb::native::PerturbationSpec>,
}

impl SuiteDef {
    pub fn validate(&self) -> Result<()> {
        if self.members.is_empty() {
            bail!("suite {} has no members", self.name);
        }
        for m in &self.members {
            if m.max_steps == 0 {
                bail!("suite {}: member {} has max_steps = 0", self.name, m.suite);
            }
        }
        if let Some(p) = &self.perturbations {
            p.validate()?;
            if self.members.iter().any(|m| m.benchmark != Benchmark::Libero) {
                bail!(
                    "suite {}: [perturbations] apply to LIBERO members (LIBERO-Plus and LIBERO-PRO instances carry their own)",
                    self.name
                );
            }
        }
        if self.defaults.warmup_action.is_empty() {
            bail!("suite {}: warmup_action is empty", self.name);
        }
        if self.defaults.render_size.contains(&0) {
            bail!("suite {}: render_size must be positive", self.name);
        }
        Ok(())
    }
}

/// All suites found in a directory, keyed by name.
pub struct SuiteDir {
    pub dir: PathBuf,
    pub suites: BTreeMap<String, SuiteDef>,
}

impl SuiteDir {
    pub fn load(dir: &Path) -> Result<Self> {
        let mut suites = BTreeMap::new();
        let mut files: BTreeMap<String, PathBuf> = BTreeMap::new();
        let entries = std::fs::read_dir(dir).with_context(|| format!("cannot read the suites directory {}", dir.display()))?;
        let mut paths: Vec<PathBuf> =
            entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.extension().is_some_and(|x| x == "toml")).collect();
        paths.sort();
        for path in paths {
            let text = std::fs::read_to_string(&path)?;
            let def: SuiteDef = toml::from_str(&text).with_context(|| format!("invalid suite file {}", path.display()))?;
            def.validate().with_context(|| format!("invalid suite file {}", path.display()))?;
            // A second definition of a name would silently replace the first (an official suite
            // with another step budget, say): refused, naming both files.
            if let Some(first) = files.insert(def.name.clone(), path.clone()) {
                bail!("suite {:?} is defined twice: in {} and in {}; rename one", def.name, first.display(), path.display());
            }
            suites.insert(def.name.clone(), def);
        }
        Ok(Self { dir: dir.to_path_buf(), suites })
    }

    pub fn get(&self, name: &str) -> Result<&SuiteDef> {
        self.suites.get(name).ok_or_else(|| {
            let known: Vec<&str> = self.suites.keys().map(String::as_str).collect();
            anyhow::anyhow!("unknown suite {name:?}; known suites: {} (from {})", known.join(", "), self.dir.display())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo_suites() -> SuiteDir {
        SuiteDir::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../suites")).unwrap()
    }

    #[test]
    fn a_suite_defined_twice_is_refused_naming_both_files() {
        let tmp = tempfile::tempdir().unwrap();
        let official = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../suites/libero-spatial.toml");
        let text = std::fs::read_to_string(official).unwrap();
        std::fs::write(tmp.path().join("libero-spatial.toml"), &text).unwrap();
        std::fs::write(tmp.path().join("my-copy.toml"), text.replace("max_steps = 220", "max_steps = 5")).unwrap();
        let e = format!("{:#}", SuiteDir::load(tmp.path()).err().expect("a duplicate name is refused"));
        assert!(
            e.contains("\"libero-spatial\" is defined twice") && e.contains("my-copy.toml") && e.contains("libero-spatial.toml"),
            "{e}"
        );
    }

    #[test]
    fn official_step_budgets() {
        let cat = repo_suites();
        let budget = |s: &str| cat.get(s).unwrap().members[0].max_steps;
        assert_eq!(budget("libero-spatial"), 220);
        assert_eq!(budget("libero-object"), 280);
        assert_eq!(budget("libero-goal"), 300);
        assert_eq!(budget("libero-10"), 520);
        assert_eq!(budget("libero-90"), 400);
        let all: Vec<(String, u32)> = cat.get("libero").unwrap().members.iter().map(|m| (m.suite.clone(), m.max_steps)).collect();
        assert_eq!(
            all,
            vec![("libero_spatial".into(), 220), ("libero_object".into(), 280), ("libero_goal".into(), 300), ("libero_10".into(), 520)]
        );
    }

    #[test]
    fn official_protocol_defaults() {
        for def in repo_suites().suites.values() {
            let d = &def.defaults;
            assert_eq!(d.warmup_steps, 10, "{}", def.name);
            assert_eq!(d.warmup_action, vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0], "{}", def.name);
            // LIBERO: one trial per fixed init state (50); perturbation suites: one trial per instance.
            let trials =
                if def.perturbations.is_some() || def.members.iter().all(|m| m.benchmark == Benchmark::Liberoplus) { 1 } else { 50 };
            assert_eq!(d.trials, trials, "{}", def.name);
            assert_eq!(d.render_size, [256, 256], "{}", def.name);
            assert!(d.rotate_180, "{}", def.name);
        }
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let text = r#"
name = "x"
description = "x"
typo_key = 1
[defaults]
trials = 1
seed = 0
warmup_steps = 0
warmup_action = [0.0]
render_size = [8, 8]
rotate_180 = false
resize = "bilinear"
[[members]]
benchmark = "libero"
suite = "libero_goal"
max_steps = 3
"#;
        let err = toml::from_str::<SuiteDef>(text).unwrap_err().to_string();
        assert!(err.contains("typo_key"), "{err}");
    }
}

//! Sweeps: the paper's protocol (seeds × datasets × settings) as one DAG of content-hashed stage instances.
//!
//! A sweep file (`sweeps/<name>.toml`) names pipeline files, a profile, training seeds and any number of axes
//! over settings. Each combination is a run; each run's stages resolve to the same content-hashed instances
//! `gas-etl run` builds ([`pipeline::instances`]), so the sweep builds each instance once however many runs
//! share it (one ingest per dataset, one ψ per dataset and seed, a θ_TE axis reusing ψ and the policy). The
//! executors ([`exec`]) run the instances on this machine or submit them to Slurm as dependent jobs; every
//! instance is built by `gas-etl sweep exec`, under the tree's per-instance lock, so two sweeps (or a sweep and
//! `gas-etl run`) on one tree never build an instance twice. [`results`] gathers the evaluations into
//! `results.parquet` and a mean ± std table per dataset and setting.

pub mod exec;
pub mod results;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::pipeline::{self, Pipeline, PipelineError, Stage, StageInstance};

#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error("{path}: {msg}; fix: {fix}")]
    Config {
        path: PathBuf,
        msg: String,
        fix: String,
    },
    #[error("{path}: run {run}: {source}")]
    Run {
        path: PathBuf,
        run: String,
        #[source]
        source: PipelineError,
    },
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    #[error("{what}: {msg}; fix: {fix}")]
    Executor {
        what: String,
        msg: String,
        fix: String,
    },
    #[error(transparent)]
    Artifact(#[from] crate::artifact::ArtifactError),
}

fn config_err(path: &Path, msg: impl Into<String>, fix: impl Into<String>) -> SweepError {
    SweepError::Config {
        path: path.to_path_buf(),
        msg: msg.into(),
        fix: fix.into(),
    }
}

/// The keys a sweep file may hold.
const KEYS: [&str; 7] = [
    "pipelines",
    "profile",
    "data_dir",
    "seeds",
    "seed_keys",
    "axes",
    "slurm",
];

/// The settings a training seed sets, unless the file names its own `seed_keys`.
pub const SEED_KEYS: [&str; 3] = ["tdr.seed", "cluster.seed", "policy.seed"];

/// One sweep file, checked.
#[derive(Debug, Clone)]
pub struct Sweep {
    pub path: PathBuf,
    /// The file's stem: the sweep's directory is `ARTIFACTS/sweeps/<name>`.
    pub name: String,
    /// Pipeline files, as written (relative to the working directory, like `gas-etl run`'s argument).
    pub pipelines: Vec<PathBuf>,
    pub profile: Option<String>,
    pub data_dir: Option<PathBuf>,
    pub seeds: Vec<u64>,
    pub seed_keys: Vec<String>,
    /// `(setting, values)`, sorted by setting; the runs are their product.
    pub axes: Vec<(String, Vec<toml::Value>)>,
    /// sbatch resources: `default` and per stage name (`cpus_per_task`, `mem`, `time`, `gpus`).
    pub slurm: BTreeMap<String, toml::Table>,
}

/// The sweep file as a TOML table.
fn read_doc(path: &Path) -> Result<toml::Table, SweepError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        config_err(
            path,
            format!("cannot read the sweep file: {e}"),
            "pass the path of a sweeps/<name>.toml file",
        )
    })?;
    toml::from_str(&text).map_err(|e| {
        config_err(
            path,
            format!("not valid TOML: {}", e.to_string().trim()),
            "correct the line named",
        )
    })
}

/// `key` as a non-empty list of strings, if present.
fn strings(path: &Path, doc: &toml::Table, key: &str) -> Result<Option<Vec<String>>, SweepError> {
    match doc.get(key) {
        None => Ok(None),
        Some(toml::Value::Array(a)) if !a.is_empty() => a
            .iter()
            .map(|v| {
                v.as_str().map(String::from).ok_or_else(|| {
                    config_err(path, format!("`{key}` holds {v}, not a string"), "quote it")
                })
            })
            .collect::<Result<Vec<_>, _>>()
            .map(Some),
        Some(_) => Err(config_err(
            path,
            format!("`{key}` is not a non-empty list of strings"),
            format!("write {key} = [\"...\", ...]"),
        )),
    }
}

/// `key` as a string, if present.
fn string(path: &Path, doc: &toml::Table, key: &str) -> Result<Option<String>, SweepError> {
    match doc.get(key) {
        None => Ok(None),
        Some(toml::Value::String(s)) => Ok(Some(s.clone())),
        Some(v) => Err(config_err(
            path,
            format!("`{key}` is {v}, not a string"),
            "quote it",
        )),
    }
}

/// `seeds`: distinct non-negative integers (default `[0]`).
fn seeds(path: &Path, doc: &toml::Table) -> Result<Vec<u64>, SweepError> {
    let seeds = match doc.get("seeds") {
        None => vec![0],
        Some(toml::Value::Array(a)) if !a.is_empty() => a
            .iter()
            .map(|v| v.as_integer().and_then(|i| u64::try_from(i).ok()))
            .collect::<Option<Vec<u64>>>()
            .ok_or_else(|| {
                config_err(
                    path,
                    "`seeds` holds a value that is not a non-negative integer",
                    "write seeds = [0, 1, 2, ...]",
                )
            })?,
        Some(_) => {
            return Err(config_err(
                path,
                "`seeds` is not a non-empty list",
                "write seeds = [0, 1, 2, ...]",
            ));
        }
    };
    let mut sorted = seeds.clone();
    sorted.sort_unstable();
    sorted.dedup();
    if sorted.len() != seeds.len() {
        return Err(config_err(
            path,
            "`seeds` names a seed twice",
            "list each seed once",
        ));
    }
    Ok(seeds)
}

/// `[axes]`: each a non-empty list of values, in the file's order.
fn axes(path: &Path, doc: &toml::Table) -> Result<Vec<(String, Vec<toml::Value>)>, SweepError> {
    let mut axes = Vec::new();
    match doc.get("axes") {
        None => {}
        Some(toml::Value::Table(t)) => {
            for (k, v) in t {
                match v {
                    toml::Value::Array(a) if !a.is_empty() => axes.push((k.clone(), a.clone())),
                    _ => {
                        return Err(config_err(
                            path,
                            format!("axis `{k}` is not a non-empty list of values"),
                            format!("write \"{k}\" = [value, value, ...] under [axes]"),
                        ));
                    }
                }
            }
        }
        Some(_) => {
            return Err(config_err(
                path,
                "`axes` is not a table",
                "write [axes] with \"section.key\" = [values] lines",
            ));
        }
    }
    Ok(axes)
}

/// `[slurm]` and `[slurm.<stage>]`: the sbatch resources, by `default` and stage name.
fn slurm(path: &Path, doc: &toml::Table) -> Result<BTreeMap<String, toml::Table>, SweepError> {
    let mut slurm = BTreeMap::new();
    if let Some(v) = doc.get("slurm") {
        let Some(t) = v.as_table() else {
            return Err(config_err(
                path,
                "`slurm` is not a table",
                "write [slurm] with cpus_per_task, mem, time",
            ));
        };
        let (stages, default): (toml::Table, toml::Table) =
            t.clone().into_iter().partition(|(_, v)| v.is_table());
        slurm.insert("default".to_string(), default);
        for (k, v) in stages {
            if k.parse::<Stage>().is_err() {
                return Err(config_err(
                    path,
                    format!("[slurm.{k}] names no stage"),
                    format!("name one of {}", Stage::ALL.map(|s| s.name()).join(", ")),
                ));
            }
            slurm.insert(k, v.as_table().cloned().unwrap_or_default());
        }
        for (k, t) in &slurm {
            if let Some(bad) = t.keys().find(|x| !exec::SLURM_KEYS.contains(&x.as_str())) {
                return Err(config_err(
                    path,
                    format!(
                        "[slurm{}] has the unknown key `{bad}`",
                        if k == "default" {
                            String::new()
                        } else {
                            format!(".{k}")
                        }
                    ),
                    format!("its keys are {}", exec::SLURM_KEYS.join(", ")),
                ));
            }
        }
    }
    Ok(slurm)
}

impl Sweep {
    /// Read and check `path` (unknown keys, empty lists, axes of no setting are refused here, before any work).
    pub fn load(path: &Path) -> Result<Self, SweepError> {
        let doc = read_doc(path)?;
        if let Some(k) = doc.keys().find(|k| !KEYS.contains(&k.as_str())) {
            return Err(config_err(
                path,
                format!("unknown key `{k}`"),
                format!("the keys of a sweep file are {}", KEYS.join(", ")),
            ));
        }
        let pipelines = strings(path, &doc, "pipelines")?.ok_or_else(|| {
            config_err(
                path,
                "`pipelines` is missing",
                "add pipelines = [\"pipelines/<dataset>.toml\", ...]",
            )
        })?;
        let seeds = seeds(path, &doc)?;
        let axes = axes(path, &doc)?;
        let seed_keys = strings(path, &doc, "seed_keys")?
            .unwrap_or_else(|| SEED_KEYS.iter().map(|s| s.to_string()).collect());
        if let Some((k, _)) = axes.iter().find(|(k, _)| seed_keys.contains(k)) {
            return Err(config_err(
                path,
                format!("axis `{k}` is a seed key, which `seeds` sets"),
                "list its values under seeds (or name other seed_keys)",
            ));
        }
        let slurm = slurm(path, &doc)?;
        let name = path
            .file_stem()
            .and_then(|s| s.to_str())
            .filter(|s| !s.is_empty())
            .ok_or_else(|| config_err(path, "the file has no UTF-8 name", "rename it"))?
            .to_string();
        Ok(Sweep {
            path: path.to_path_buf(),
            name,
            pipelines: pipelines.into_iter().map(PathBuf::from).collect(),
            profile: string(path, &doc, "profile")?,
            data_dir: string(path, &doc, "data_dir")?.map(PathBuf::from),
            seeds,
            seed_keys,
            axes,
            slurm,
        })
    }

    /// `ARTIFACTS/sweeps/<name>`: the sweep's job list, logs and results.
    pub fn dir(&self, artifacts: &Path) -> PathBuf {
        artifacts.join("sweeps").join(&self.name)
    }
}

/// One run of a sweep: a pipeline file with a seed and one value of each axis.
#[derive(Debug, Clone)]
pub struct SweepRun {
    /// `<file>/seed=S[,key=value...]`.
    pub id: String,
    pub pipeline: Pipeline,
    pub seed: u64,
    /// The axis values of this run, sorted by setting.
    pub settings: Vec<(String, toml::Value)>,
    /// Index into [`Plan::instances`] of each stage, in [`Stage::ALL`] order.
    pub stages: Vec<usize>,
}

/// One distinct stage instance of the sweep.
#[derive(Debug, Clone, Serialize)]
pub struct Instance {
    pub stage: Stage,
    pub file: String,
    pub hash: String,
    pub dir: PathBuf,
    /// Instances it reads (indices into [`Plan::instances`], all earlier).
    pub deps: Vec<usize>,
    /// Runs that need it (indices into [`Plan::runs`]); the first is the one its job runs.
    pub runs: Vec<usize>,
}

impl Instance {
    /// `<file>/<stage>/<hash>`: the instance's name in messages, logs and the job list.
    pub fn key(&self) -> String {
        format!("{}/{}/{}", self.file, self.stage, self.hash)
    }

    /// Whether it is built (its `stage.json` is written last, at the rename into place).
    pub fn done(&self) -> bool {
        self.dir.join("stage.json").exists()
    }
}

/// The whole sweep: runs and the distinct stage instances they resolve to.
#[derive(Debug, Clone)]
pub struct Plan {
    pub sweep: Sweep,
    pub artifacts: PathBuf,
    pub runs: Vec<SweepRun>,
    pub instances: Vec<Instance>,
}

/// A TOML value as written in a run id or a table cell (`0.95`, `"ward"` as `ward`).
pub fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Resolve every run of `sweep` (each pipeline loaded and checked with its seed and axis values) and
/// deduplicate their stage instances under `artifacts`.
pub fn plan(sweep: &Sweep, artifacts: &Path) -> Result<Plan, SweepError> {
    plan_runs(sweep, artifacts, None)
}

/// [`plan`] with only the run `only` resolved to its instances (the others are skipped once their id is
/// known): what one instance's job needs, without checking every data file of the sweep again.
pub fn plan_runs(sweep: &Sweep, artifacts: &Path, only: Option<&str>) -> Result<Plan, SweepError> {
    let mut combos: Vec<Vec<(String, toml::Value)>> = vec![Vec::new()];
    for (k, values) in &sweep.axes {
        combos = combos
            .into_iter()
            .flat_map(|c| {
                values.iter().map(move |v| {
                    let mut c = c.clone();
                    c.push((k.clone(), v.clone()));
                    c
                })
            })
            .collect();
    }
    let mut runs = Vec::new();
    let mut instances: Vec<Instance> = Vec::new();
    let mut index: BTreeMap<PathBuf, usize> = BTreeMap::new();
    for file in &sweep.pipelines {
        for &seed in &sweep.seeds {
            for combo in &combos {
                let mut sets: Vec<(String, toml::Value)> = sweep
                    .seed_keys
                    .iter()
                    .map(|k| (k.clone(), toml::Value::Integer(seed as i64)))
                    .collect();
                sets.extend(combo.iter().cloned());
                let p = Pipeline::load_with(
                    file,
                    sweep.profile.as_deref(),
                    sweep.data_dir.as_deref(),
                    None,
                    &sets,
                )
                .map_err(|e| match e {
                    PipelineError::Config { msg, fix, .. } => config_err(
                        &sweep.path,
                        format!(
                            "pipeline {} with seed {seed}{}: {msg}",
                            file.display(),
                            combo_text(combo, ", ")
                        ),
                        fix,
                    ),
                    other => SweepError::Pipeline(other),
                })?;
                let id = format!("{}/seed={seed}{}", p.file, combo_text(combo, ","));
                if only.is_some_and(|o| o != id) {
                    continue;
                }
                let stage_instances =
                    pipeline::instances(&p, artifacts).map_err(|source| SweepError::Run {
                        path: sweep.path.clone(),
                        run: id.clone(),
                        source,
                    })?;
                let r = runs.len();
                let mut stages = Vec::new();
                let mut by_stage: BTreeMap<Stage, usize> = BTreeMap::new();
                for StageInstance {
                    stage, hash, dir, ..
                } in stage_instances
                {
                    let i = *index.entry(dir.clone()).or_insert_with(|| {
                        instances.push(Instance {
                            stage,
                            file: p.file.clone(),
                            hash,
                            dir,
                            deps: stage.deps().iter().map(|d| by_stage[d]).collect(),
                            runs: Vec::new(),
                        });
                        instances.len() - 1
                    });
                    instances[i].runs.push(r);
                    by_stage.insert(stage, i);
                    stages.push(i);
                }
                runs.push(SweepRun {
                    id,
                    pipeline: p,
                    seed,
                    settings: combo.clone(),
                    stages,
                });
            }
        }
    }
    Ok(Plan {
        sweep: sweep.clone(),
        artifacts: artifacts.to_path_buf(),
        runs,
        instances,
    })
}

/// `,key=value` for each axis value (`sep` between them and before the first).
fn combo_text(combo: &[(String, toml::Value)], sep: &str) -> String {
    combo
        .iter()
        .map(|(k, v)| format!("{sep}{k}={}", value_text(v)))
        .collect()
}

impl Plan {
    /// The instance of `stage` in run `r`.
    pub fn instance(&self, r: usize, stage: Stage) -> &Instance {
        let at = Stage::ALL
            .iter()
            .position(|s| *s == stage)
            .expect("a stage");
        &self.instances[self.runs[r].stages[at]]
    }

    /// The runs, then the distinct instances per stage, as `gas-etl sweep plan` prints them.
    pub fn describe(&self) -> String {
        let mut out = format!(
            "sweep {} ({}): {} runs, {} stage instances\n",
            self.sweep.name,
            self.sweep.path.display(),
            self.runs.len(),
            self.instances.len()
        );
        for r in &self.runs {
            out.push_str(&format!("  run {}\n", r.id));
        }
        for stage in Stage::ALL {
            let of: Vec<&Instance> = self.instances.iter().filter(|i| i.stage == stage).collect();
            let done = of.iter().filter(|i| i.done()).count();
            out.push_str(&format!(
                "  {:<13} {:>3} instance{} ({} built)\n",
                stage.name(),
                of.len(),
                if of.len() == 1 { "" } else { "s" },
                done
            ));
            for i in of {
                let runs: Vec<&str> = i.runs.iter().map(|&r| self.runs[r].id.as_str()).collect();
                out.push_str(&format!(
                    "      {} {}  for {}\n",
                    i.hash,
                    if i.done() { "built  " } else { "to build" },
                    runs.join(", ")
                ));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn bad_sweep_files_are_refused_naming_the_key() {
        let dir = tempfile::tempdir().unwrap();
        for (text, expect) in [
            (
                "pipelines = [\"a.toml\"]\nseed = [1]\n",
                "unknown key `seed`",
            ),
            ("seeds = [1]\n", "`pipelines` is missing"),
            ("pipelines = []\n", "`pipelines` is not a non-empty list"),
            (
                "pipelines = [\"a.toml\"]\nseeds = [1, 1]\n",
                "names a seed twice",
            ),
            (
                "pipelines = [\"a.toml\"]\nseeds = [-1]\n",
                "not a non-negative integer",
            ),
            (
                "pipelines = [\"a.toml\"]\n[axes]\n\"te.thresh\" = []\n",
                "axis `te.thresh` is not a non-empty list",
            ),
            (
                "pipelines = [\"a.toml\"]\n[axes]\n\"tdr.seed\" = [1, 2]\n",
                "is a seed key",
            ),
            (
                "pipelines = [\"a.toml\"]\n[slurm.train]\ntime = \"1:00:00\"\n",
                "[slurm.train] names no stage",
            ),
            (
                "pipelines = [\"a.toml\"]\n[slurm]\nmemory = \"1G\"\n",
                "unknown key `memory`",
            ),
        ] {
            let p = write(dir.path(), "s.toml", text);
            let e = Sweep::load(&p).unwrap_err().to_string();
            assert!(e.contains(expect), "{text}: {e}");
            assert!(e.starts_with(&p.display().to_string()), "{e}");
            assert!(e.contains("fix: "), "{e}");
        }
        let p = write(
            dir.path(),
            "ok.toml",
            "pipelines = [\"a.toml\"]\nseeds = [3, 1]\n[axes]\n\"te.thresh\" = [0.9, 0.99]\nway_steps = [20]\n[slurm]\ncpus_per_task = 2\n[slurm.train-tdr]\ntime = \"2:00:00\"\n",
        );
        let s = Sweep::load(&p).unwrap();
        assert_eq!(s.name, "ok");
        assert_eq!(s.seeds, [3, 1]);
        assert_eq!(s.axes.len(), 2);
        assert_eq!(s.seed_keys, SEED_KEYS);
        assert_eq!(s.slurm["train-tdr"]["time"].as_str(), Some("2:00:00"));
        assert_eq!(s.slurm["default"]["cpus_per_task"].as_integer(), Some(2));
    }
}

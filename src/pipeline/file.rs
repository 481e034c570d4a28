//! Pipeline files: reading `pipelines/<dataset>.toml`, applying a profile, overlaying the per-dataset defaults
//! and validating every stage's settings into a [`Pipeline`] before any work starts.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

mod keys;

use super::{PipelineError, Stage, io_err};
use crate::eval::{EvalConfig, EvalKnobs, EvalParams};
use crate::graph::cluster::{ClusterConfig, ClusterParams};
use crate::graph::edges::{GraphConfig, GraphParams};
use crate::graph::te::{TeConfig, TeParams};
use crate::ingest::{IngestConfig, IngestParams};
use crate::params::ParamError;
use crate::policy::{PolicyConfig, PolicyParams, Subgoal};
use crate::settings;
use crate::tdr::{TdrConfig, TdrParams};
use keys::{sections as section_names, top_keys};

/// A pipeline file, read and validated: every stage's checked settings (the linfa pattern: validated once, at
/// load, before any work). Only these are run with and hashed.
#[derive(Debug, Clone)]
pub struct Pipeline {
    /// The file it was read from.
    pub path: PathBuf,
    pub profile: Option<String>,
    /// The top-level keys `dataset`, `file` and `data_dir` (described once, in `FileKeys` of `file/keys.rs`).
    pub dataset: String,
    pub file: String,
    pub data_dir: PathBuf,
    pub ingest: IngestConfig,
    pub tdr: TdrConfig,
    pub te: TeConfig,
    pub cluster: ClusterConfig,
    pub graph: GraphConfig,
    pub policy: PolicyConfig,
    pub eval: EvalConfig,
    /// How the evaluation runs (workers, time-outs, trajectories); the results do not depend on it but for
    /// `save_trajectories`, which adds a table.
    pub eval_knobs: EvalKnobs,
    /// The sections' keys as resolved before checking, for `gas-etl defaults` (see [`Pipeline::reference`]).
    sections: Vec<(&'static str, Value)>,
}

/// Merge `over` into `base`: tables key by key (recursively), anything else replaced.
pub(super) fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

/// The profiles every pipeline file can use, `pipelines/profiles.toml` (built into the binary, so a pipeline
/// file copied elsewhere keeps them).
const SHARED_PROFILES: &str = include_str!("../../pipelines/profiles.toml");

fn shared_profiles() -> toml::Table {
    toml::from_str(SHARED_PROFILES).expect("pipelines/profiles.toml is valid TOML (tested)")
}

fn read_doc(path: &Path) -> Result<toml::Table, PipelineError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    toml::from_str(&text).map_err(|e| PipelineError::Config {
        path: path.to_path_buf(),
        msg: format!("not valid TOML ({})", e.to_string().replace('\n', " ")),
        fix: "correct the syntax at the position shown".into(),
    })
}

fn config_err(path: &Path, msg: String, fix: &str) -> PipelineError {
    PipelineError::Config {
        path: path.to_path_buf(),
        msg,
        fix: fix.to_string(),
    }
}

/// Set `key` (`section.name` or a top-level name) to `value` in `doc`; which keys exist is checked later,
/// with the file's own.
fn set_key(
    doc: &mut toml::Table,
    key: &str,
    value: toml::Value,
    path: &Path,
) -> Result<(), PipelineError> {
    match key.split_once('.') {
        None if top_keys().contains(&key) => {
            doc.insert(key.to_string(), value);
            Ok(())
        }
        Some((section, name)) if section_names().contains(&section) && !name.contains('.') => {
            match doc
                .entry(section)
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            {
                toml::Value::Table(t) => {
                    t.insert(name.to_string(), value);
                    Ok(())
                }
                _ => Err(config_err(
                    path,
                    format!("`{section}` is not a table"),
                    "write it as a [section] table",
                )),
            }
        }
        _ => Err(config_err(
            path,
            format!("`{key}` is no setting"),
            &format!(
                "name a setting as SECTION.KEY with SECTION one of {} (`gas-etl defaults DATASET` lists them), \
                 or one of the top-level keys {}",
                section_names().join(", "),
                top_keys().join(", ")
            ),
        )),
    }
}

/// The names of `dataset`'s family tables in `pipelines/profiles.toml`'s `[family]`, in the order they apply:
/// the family (`antmaze`), then the family with the kind of data (`antmaze-stitch`).
fn family_keys(dataset: &str) -> [String; 2] {
    let id = crate::ogbench::DatasetId::parse(dataset);
    let visual = if id.visual { "visual-" } else { "" };
    let family = format!("{visual}{}", id.base.split('-').next().unwrap_or(""));
    let with_kind = format!("{family}-{}", id.kind());
    [family, with_kind]
}

/// The tables of `shared` that apply under `profile` to `dataset`, in order: `[NAME]`, then
/// `[family.FAMILY.NAME]` and `[family.FAMILY-KIND.NAME]` (what was measured on one dataset of a family and
/// carries to its siblings).
fn shared_layers<'a>(
    shared: &'a toml::Table,
    name: &str,
    dataset: Option<&str>,
) -> Vec<&'a toml::Value> {
    if name == FAMILY_KEY {
        return Vec::new();
    }
    let mut layers: Vec<&toml::Value> = shared.get(name).into_iter().collect();
    if let (Some(dataset), Some(toml::Value::Table(families))) = (dataset, shared.get(FAMILY_KEY)) {
        for key in family_keys(dataset) {
            if let Some(p) = families.get(&key).and_then(|f| f.get(name)) {
                layers.push(p);
            }
        }
    }
    layers
}

/// `pipelines/profiles.toml`'s table of per-family profile layers (not itself a profile).
const FAMILY_KEY: &str = "family";

/// Take the file's `[profile.*]` tables out of `doc` and apply `profile`: the shared profile of that name first,
/// then its family layers for the file's dataset, then the file's own on top.
fn apply_profile(
    doc: &mut toml::Table,
    profile: Option<&str>,
    path: &Path,
) -> Result<(), PipelineError> {
    let own = match doc.remove("profile") {
        None => toml::Table::new(),
        Some(toml::Value::Table(t)) => t,
        Some(_) => {
            return Err(config_err(
                path,
                "`profile` is not a table".into(),
                "write profiles as [profile.NAME] tables",
            ));
        }
    };
    let Some(name) = profile else {
        return Ok(());
    };
    let shared = shared_profiles();
    let dataset = doc
        .get("dataset")
        .and_then(toml::Value::as_str)
        .map(String::from);
    let mut layers = shared_layers(&shared, name, dataset.as_deref());
    let found_shared = !layers.is_empty();
    layers.extend(own.get(name));
    for layer in &layers {
        match layer {
            toml::Value::Table(p) => merge(doc, p),
            _ => {
                return Err(config_err(
                    path,
                    format!("[profile.{name}] is not a table"),
                    "write it as [profile.NAME] with [profile.NAME.SECTION] tables",
                ));
            }
        }
    }
    if !found_shared && !own.contains_key(name) {
        let mut known: Vec<&str> = shared
            .keys()
            .filter(|k| *k != FAMILY_KEY)
            .chain(own.keys())
            .map(String::as_str)
            .collect();
        known.sort();
        known.dedup();
        return Err(config_err(
            path,
            format!("no [profile.{name}]"),
            &format!("use one of: {}", known.join(", ")),
        ));
    }
    Ok(())
}

/// Each section: the defaults (for the dataset) as JSON, overlaid with the file's keys, then deserialised into
/// the stage's own settings type (unknown keys are refused there). `fixed` keys come from the data.
fn overlay<T: Serialize + for<'de> Deserialize<'de>>(
    defaults: &T,
    keys: &toml::Table,
    section: &str,
    fixed: &[&str],
    path: &Path,
) -> Result<T, PipelineError> {
    let with = |extra: &mut dyn Iterator<Item = (&String, &toml::Value)>| {
        let mut v = serde_json::to_value(defaults).expect("settings serialise");
        let obj = v.as_object_mut().expect("settings are a struct");
        for (k, val) in extra {
            obj.insert(
                k.clone(),
                serde_json::to_value(val).expect("TOML values map to JSON"),
            );
        }
        serde_json::from_value::<T>(v)
    };
    if let Some(k) = keys.keys().find(|k| fixed.contains(&k.as_str())) {
        return Err(config_err(
            path,
            format!("[{section}] {k} is taken from the data"),
            &format!("remove `{k}`"),
        ));
    }
    // JSON, which the settings pass through, has no nan or inf: name them here, not as a type error
    fn finite(v: &toml::Value) -> bool {
        match v {
            toml::Value::Float(f) => f.is_finite(),
            toml::Value::Array(a) => a.iter().all(finite),
            toml::Value::Table(t) => t.values().all(finite),
            _ => true,
        }
    }
    if let Some((k, val)) = keys.iter().find(|(_, v)| !finite(v)) {
        return Err(config_err(
            path,
            format!("[{section}] {k} = {val}: not a finite number"),
            &format!(
                "give `{k}` a finite value (`gas-etl defaults DATASET` lists each key's range)"
            ),
        ));
    }
    with(&mut keys.iter()).map_err(|e| {
        // serde does not name the field of a type error: find the key that breaks it alone.
        let culprit = keys
            .iter()
            .find(|kv| with(&mut std::iter::once(*kv)).is_err());
        let msg = match culprit {
            Some((k, val)) => format!("[{section}] {k} = {val}: {e}"),
            None => format!("[{section}]: {e}"),
        };
        config_err(
            path,
            msg,
            &format!(
                "use the keys and value types of [{section}] (`gas-etl defaults DATASET` lists them)"
            ),
        )
    })
}

/// The top-level keys and the sections of a pipeline file, after the profile is applied.
struct Doc<'a> {
    doc: toml::Table,
    path: &'a Path,
}

impl Doc<'_> {
    fn string(&self, key: &str) -> Result<Option<String>, PipelineError> {
        match self.doc.get(key) {
            None => Ok(None),
            Some(toml::Value::String(s)) => Ok(Some(s.clone())),
            Some(_) => Err(config_err(
                self.path,
                format!("`{key}` must be a string"),
                "quote the value",
            )),
        }
    }

    fn section(&self, name: &str) -> Result<toml::Table, PipelineError> {
        match self.doc.get(name) {
            None => Ok(toml::Table::new()),
            Some(toml::Value::Table(t)) => Ok(t.clone()),
            Some(_) => Err(config_err(
                self.path,
                format!("`{name}` is not a table"),
                &format!("write it as a [{name}] section"),
            )),
        }
    }

    fn check_keys(&self) -> Result<(), PipelineError> {
        match self
            .doc
            .keys()
            .find(|k| !top_keys().contains(&k.as_str()) && !section_names().contains(&k.as_str()))
        {
            None => Ok(()),
            Some(k) => Err(config_err(
                self.path,
                format!("unknown key `{k}`"),
                &format!(
                    "the top-level keys are {} and the sections [{}]",
                    top_keys().join(", "),
                    section_names().join("], [")
                ),
            )),
        }
    }

    /// The dataset's defaults, with the file's top-level `way_steps` (H_TD for every stage) applied.
    fn dataset(&self) -> Result<(String, settings::DatasetSettings), PipelineError> {
        let dataset = self.string("dataset")?.ok_or_else(|| {
            config_err(
                self.path,
                "`dataset` is missing".into(),
                "add dataset = \"pointmaze-medium-stitch-v0\" (the OGBench name)",
            )
        })?;
        let mut d = settings::for_dataset(&dataset).ok_or_else(|| {
            config_err(
                self.path,
                format!(
                    "unknown dataset `{dataset}` (did you mean {}?)",
                    settings::closest_dataset(&dataset)
                ),
                "use an exact OGBench name",
            )
        })?;
        match self.doc.get("way_steps") {
            None => {}
            Some(toml::Value::Integer(h)) if *h >= 1 && *h <= u32::MAX as i64 => {
                d.way_steps = *h as u32;
            }
            Some(v) => {
                return Err(config_err(
                    self.path,
                    format!("way_steps = {v}: H_TD must be a positive whole number of steps"),
                    "write e.g. way_steps = 8",
                ));
            }
        }
        Ok((dataset, d))
    }
}

/// Every section's settings, unchecked: the file's keys over the dataset's defaults.
struct Sections {
    ingest: IngestParams,
    tdr: TdrParams,
    te: TeParams,
    cluster: ClusterParams,
    graph: GraphParams,
    policy: PolicyParams,
    eval: EvalParams,
}

impl Sections {
    /// The sections as JSON objects in file order, for [`Pipeline::reference`].
    fn json(&self) -> Vec<(&'static str, Value)> {
        let v = |r: Result<Value, serde_json::Error>| r.expect("settings serialise");
        vec![
            ("ingest", v(serde_json::to_value(&self.ingest))),
            ("tdr", v(serde_json::to_value(&self.tdr))),
            ("embed", json!({})),
            ("te", v(serde_json::to_value(&self.te))),
            ("cluster", v(serde_json::to_value(&self.cluster))),
            ("graph", v(serde_json::to_value(&self.graph))),
            ("policy", v(serde_json::to_value(&self.policy))),
            ("eval", v(serde_json::to_value(&self.eval))),
        ]
    }
}

impl Doc<'_> {
    /// Section `name` of the file over `defaults` (see [`overlay`]).
    fn overlay<T: Serialize + for<'de> Deserialize<'de>>(
        &self,
        defaults: &T,
        name: &str,
        fixed: &[&str],
    ) -> Result<T, PipelineError> {
        overlay(defaults, &self.section(name)?, name, fixed, self.path)
    }

    /// Each section's keys over `dataset`'s defaults `d`, into the stage's settings type.
    fn sections(
        &self,
        dataset: &str,
        d: &settings::DatasetSettings,
    ) -> Result<Sections, PipelineError> {
        let ingest = self.overlay(&IngestParams::default(), "ingest", &[])?;
        let tdr = self.overlay(&TdrParams::for_dataset(d), "tdr", &["obs_dim"])?;
        let te = self.overlay(&TeParams::for_dataset(d), "te", &[])?;
        let cluster = self.overlay(&ClusterParams::for_dataset(dataset, d), "cluster", &[])?;
        let graph = self.overlay(&GraphParams::for_dataset(d), "graph", &[])?;
        let policy = policy_section(self, d)?;
        let eval = self.overlay(&EvalParams::for_dataset(d), "eval", &[])?;
        Ok(Sections {
            ingest,
            tdr,
            te,
            cluster,
            graph,
            policy,
            eval,
        })
    }
}

impl Pipeline {
    /// The profiles `path` can be run with (`--profile NAME`): the shared ones and the file's own, sorted.
    pub fn profile_names(path: &Path) -> Result<Vec<String>, PipelineError> {
        let doc = read_doc(path)?;
        let mut names: Vec<String> = shared_profiles()
            .keys()
            .filter(|k| *k != FAMILY_KEY)
            .cloned()
            .collect();
        if let Some(toml::Value::Table(t)) = doc.get("profile") {
            names.extend(t.keys().cloned());
        }
        names.sort();
        names.dedup();
        Ok(names)
    }

    /// Read `path`, apply `--profile` (the shared `pipelines/profiles.toml` entry, then the file's own
    /// `[profile.NAME]`) and validate every stage's settings over the dataset's defaults. `data_dir` and `file`
    /// override the file's own settings.
    pub fn load(
        path: &Path,
        profile: Option<&str>,
        data_dir: Option<&Path>,
        file: Option<&str>,
    ) -> Result<Self, PipelineError> {
        Self::load_with(path, profile, data_dir, file, &[])
    }

    /// [`Pipeline::load`], then each `(key, value)` of `sets` set over the profile (`te.thresh` for a section's
    /// key, `way_steps` for a top-level one) and validated with the rest: a sweep's seeds and axis values.
    pub fn load_with(
        path: &Path,
        profile: Option<&str>,
        data_dir: Option<&Path>,
        file: Option<&str>,
        sets: &[(String, toml::Value)],
    ) -> Result<Self, PipelineError> {
        let mut doc = read_doc(path)?;
        apply_profile(&mut doc, profile, path)?;
        for (key, value) in sets {
            set_key(&mut doc, key, value.clone(), path)?;
        }
        Self::from_doc(doc, path, None, data_dir, file).map(|mut p| {
            p.profile = profile.map(String::from);
            p
        })
    }

    /// Every setting of a pipeline for `dataset` with nothing but the defaults (and `profile`).
    pub fn defaults(dataset: &str, profile: Option<&str>) -> Result<Self, PipelineError> {
        let mut doc = toml::Table::new();
        doc.insert("dataset".into(), toml::Value::String(dataset.into()));
        Self::from_doc(doc, Path::new("(defaults)"), profile, None, None)
    }

    fn from_doc(
        mut doc: toml::Table,
        path: &Path,
        profile: Option<&str>,
        data_dir: Option<&Path>,
        file: Option<&str>,
    ) -> Result<Self, PipelineError> {
        apply_profile(&mut doc, profile, path)?;
        let doc = Doc { doc, path };
        doc.check_keys()?;
        let (dataset, d) = doc.dataset()?;
        let file = match file {
            Some(f) => f.to_string(),
            None => doc.string("file")?.unwrap_or_else(|| dataset.clone()),
        };
        let data_dir = match data_dir {
            Some(p) => p.to_path_buf(),
            None => PathBuf::from(doc.string("data_dir")?.unwrap_or_else(|| ".".into())),
        };
        if !doc.section("embed")?.is_empty() {
            return Err(config_err(
                path,
                "[embed] takes no keys (ψ₀ of every state)".into(),
                "remove them",
            ));
        }
        let read = doc.sections(&dataset, &d)?;
        let sections = read.json();
        let Sections {
            ingest,
            tdr,
            te,
            cluster,
            graph,
            policy,
            eval,
        } = read;
        if file.is_empty() || file.contains('/') {
            return Err(PipelineError::Config {
                path: path.to_path_buf(),
                msg: format!("file = {file:?} is not a file stem"),
                fix: "give the name without directory or .npz (set data_dir for the directory)"
                    .into(),
            });
        }
        let bad = |section: &'static str| move |e: ParamError| check_err(path, section, e);
        let graph = graph.check().map_err(bad("graph"))?;
        Ok(Pipeline {
            path: path.to_path_buf(),
            profile: profile.map(String::from),
            ingest: ingest.check().map_err(bad("ingest"))?,
            tdr: tdr.check().map_err(bad("tdr"))?,
            te: te.check().map_err(bad("te"))?,
            cluster: cluster.check().map_err(bad("cluster"))?,
            policy: policy.check().map_err(bad("policy"))?,
            eval: eval
                .check(&dataset, graph.way_steps as u32)
                .map_err(bad("eval"))?,
            eval_knobs: eval.knobs(),
            graph,
            dataset,
            file,
            data_dir,
            sections,
        })
    }

    /// `data_dir/<file>.npz` and, when it exists, `data_dir/<file>-val.npz`.
    pub fn data_files(&self) -> (PathBuf, Option<PathBuf>) {
        let train = self.data_dir.join(format!("{}.npz", self.file));
        let val = self.data_dir.join(format!("{}-val.npz", self.file));
        (train, val.exists().then_some(val))
    }

    /// The part of a stage's settings that determines its output (hashed into its directory name): its
    /// checked settings.
    pub fn stage_config(&self, stage: Stage) -> Value {
        let v = |r: Result<Value, serde_json::Error>| r.expect("settings serialise");
        match stage {
            Stage::Ingest => v(serde_json::to_value(&self.ingest)),
            Stage::TrainTdr => v(serde_json::to_value(&self.tdr)),
            Stage::Embed => json!({"member": 0}),
            Stage::TeFilter => v(serde_json::to_value(self.te)),
            Stage::Cluster => v(serde_json::to_value(&self.cluster)),
            Stage::Graph => v(serde_json::to_value(self.graph)),
            Stage::TrainPolicy => v(serde_json::to_value(&self.policy)),
            Stage::Eval => json!({
                "eval": self.eval,
                "save_trajectories": self.eval_knobs.save_trajectories,
            }),
        }
    }
}

/// `[policy]` over the dataset's defaults; `subgoal` is parsed from its text form (`ref`, `step:C`, …).
fn policy_section(doc: &Doc, d: &settings::DatasetSettings) -> Result<PolicyParams, PipelineError> {
    let mut keys = doc.section("policy")?;
    if let Some(toml::Value::String(sg)) = keys.get("subgoal").cloned() {
        let parsed: Subgoal = sg.parse().map_err(|e: String| {
            config_err(
                doc.path,
                format!("[policy] subgoal: {e}"),
                "use ref, paper, step:C or random",
            )
        })?;
        let as_toml: toml::Value = toml::Value::try_from(parsed).expect("subgoal serialises");
        keys.insert("subgoal".into(), as_toml);
    }
    overlay(
        &PolicyParams::for_dataset(d),
        &keys,
        "policy",
        &["obs_dim", "action_dim", "psi_dim"],
        doc.path,
    )
}

/// A stage's parameter error as a pipeline error naming the section and key.
fn check_err(path: &Path, section: &str, e: ParamError) -> PipelineError {
    PipelineError::Config {
        path: path.to_path_buf(),
        msg: format!("[{section}] {} {}", e.field, e.problem),
        fix: format!("{} (in [{section}] or in the profile that sets it)", e.fix),
    }
}

#[cfg(test)]
mod tests {
    use super::keys::section_keys;
    use super::*;
    use crate::eval::plan::StallCount;

    #[test]
    fn the_reference_documents_every_key_and_parses_back() {
        for dataset in [
            "pointmaze-medium-stitch-v0",
            "scene-play-v0",
            "visual-antmaze-medium-navigate-v0",
        ] {
            let p = Pipeline::defaults(dataset, None).unwrap();
            for (section, values) in p.sections() {
                let mut have: Vec<&str> = values
                    .as_object()
                    .unwrap()
                    .keys()
                    .map(String::as_str)
                    .collect();
                let mut documented: Vec<&str> =
                    section_keys(section).into_iter().map(|(k, _)| k).collect();
                // keys that settings leave out when unset, so that the stages' hashes stay as they were
                // before the key existed
                let omitted_when_unset = [
                    ("policy", "actor_hidden"),
                    ("tdr", "trainer"),
                    ("policy", "trainer"),
                ];
                documented
                    .retain(|k| have.contains(k) || !omitted_when_unset.contains(&(*section, *k)));
                have.sort();
                documented.sort();
                assert_eq!(have, documented, "[{section}] keys and their docs");
            }
            let text = p.reference();
            assert!(text.contains("# actor_hidden = (none)"), "{text}");
            assert!(text.contains("trainer = \"autodiff\""), "{text}");
            let doc: toml::Table = toml::from_str(&text).unwrap();
            let again =
                Pipeline::from_doc(doc, Path::new("(reference)"), None, None, None).unwrap();
            for s in Stage::ALL {
                assert_eq!(again.stage_config(s), p.stage_config(s), "{dataset} {s}");
            }
        }
    }

    #[test]
    fn a_family_layer_reaches_the_unmeasured_files_of_its_family_and_a_file_overrides_it() {
        let cpu = |f: &str| Pipeline::load(Path::new(f), Some("cpu"), None, None).unwrap();
        let tdr = |p: &Pipeline, k: &str| p.stage_config(Stage::TrainTdr)[k].clone();
        let policy = |p: &Pipeline, k: &str| p.stage_config(Stage::TrainPolicy)[k].clone();
        let shared = Pipeline::defaults("antmaze-large-navigate-v0", Some("cpu")).unwrap();
        // No measured profile of its own: the stitch layer's ψ and policy and the antmaze layer's stall handling.
        let large_stitch = cpu("pipelines/antmaze-large-stitch.toml");
        assert_eq!(tdr(&large_stitch, "steps"), json!(50000));
        assert_eq!(tdr(&large_stitch, "gamma"), json!(0.995));
        assert_eq!(policy(&large_stitch, "steps"), json!(100000));
        assert_eq!(large_stitch.eval.stall_decisions, 8);
        assert_eq!(large_stitch.eval.stall_count, StallCount::Total);
        assert_eq!(large_stitch.eval.final_goal_nodes, 1);
        let medium_explore = cpu("pipelines/antmaze-medium-explore.toml");
        assert_eq!(policy(&medium_explore, "alpha"), json!(1.0));
        assert_eq!(policy(&medium_explore, "steps"), json!(200000));
        let medium_navigate = cpu("pipelines/antmaze-medium-navigate.toml");
        assert_eq!(medium_navigate.eval.stall_decisions, 8);
        assert_eq!(tdr(&medium_navigate, "steps"), tdr(&shared, "steps"));
        // The file's own [profile.cpu] goes on top of its layers: its shorter ψ, the layer's policy.
        let giant_stitch = cpu("pipelines/antmaze-giant-stitch.toml");
        assert_eq!(tdr(&giant_stitch, "steps"), json!(25000));
        assert_eq!(policy(&giant_stitch, "steps"), json!(100000));
        // Layers belong to their profile and family: not under `paper`, not for the visual family or PointMaze.
        let paper = Pipeline::load(
            Path::new("pipelines/antmaze-large-stitch.toml"),
            Some("paper"),
            None,
            None,
        )
        .unwrap();
        assert_eq!(paper.eval.stall_decisions, 0);
        assert_eq!(paper.eval.stall_count, StallCount::Consecutive);
        assert_eq!(paper.eval.final_goal_nodes, 2);
        let visual = cpu("pipelines/visual-antmaze-medium-navigate.toml");
        assert_eq!(visual.eval.stall_decisions, 0);
        assert_eq!(
            cpu("pipelines/pointmaze-large-stitch.toml")
                .eval
                .stall_decisions,
            0
        );
        // `family` holds layers; it is no profile.
        let names =
            Pipeline::profile_names(Path::new("pipelines/antmaze-large-stitch.toml")).unwrap();
        assert!(!names.iter().any(|n| n == FAMILY_KEY), "{names:?}");
        let err = Pipeline::load(
            Path::new("pipelines/antmaze-large-stitch.toml"),
            Some(FAMILY_KEY),
            None,
            None,
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("no [profile.family]") && err.contains("cpu"),
            "{err}"
        );
    }

    #[test]
    fn shared_profiles_parse_and_cpu_and_paper_exist() {
        let t = shared_profiles();
        assert!(t.contains_key("cpu") && t.contains_key("paper"));
        let cpu = Pipeline::defaults("antmaze-large-navigate-v0", Some("cpu")).unwrap();
        let paper = Pipeline::defaults("antmaze-large-navigate-v0", Some("paper")).unwrap();
        let base = Pipeline::defaults("antmaze-large-navigate-v0", None).unwrap();
        assert_eq!(paper.tdr, base.tdr);
        assert!(cpu.tdr.steps < base.tdr.steps);
    }
}

//! The reference of every pipeline key (what `gas-etl defaults` prints). Each key is described once, by the doc
//! comment of its field: the top-level keys and the sections in [`FileKeys`], a section's keys in its stage's
//! settings type (`TdrParams`, …), read at run time through `documented`; clap's flags for the same settings read
//! the same texts (see [`crate::params::doc`]).

use documented::DocumentedFields;
use serde_json::{Value, json};

use super::Pipeline;
use crate::eval::EvalParams;
use crate::graph::cluster::ClusterParams;
use crate::graph::edges::GraphParams;
use crate::graph::te::TeParams;
use crate::ingest::IngestParams;
use crate::params::one_line;
use crate::policy::PolicyParams;
use crate::tdr::TdrParams;

/// The layout of a pipeline file, in the order `gas-etl defaults` prints it: the top-level keys, then one
/// section per stage. Never built; its fields' docs are the descriptions.
#[derive(DocumentedFields)]
#[allow(dead_code)]
pub(super) struct FileKeys {
    /// OGBench name: the evaluation environment and the per-dataset defaults.
    dataset: String,
    /// Stem of the data files: data_dir/FILE.npz and (optional) data_dir/FILE-val.npz; default: dataset.
    file: String,
    /// Where the data files are read from, relative to the working directory (--data-dir overrides).
    data_dir: String,
    /// H_TD, the one subgoal horizon of TE, cluster, graph, policy and planner (a section's own way_steps
    /// overrides it).
    way_steps: u32,
    /// The dataset file into transitions.parquet.
    ingest: IngestParams,
    /// The temporal distance representation ψ (paper §3.3).
    tdr: TdrParams,
    /// ψ₀ of every state (no settings).
    embed: (),
    /// Temporal Efficiency filter (paper §4.2).
    te: TeParams,
    /// TD-aware clustering into graph nodes (paper §4.1).
    cluster: ClusterParams,
    /// Edges and connectivity repair (docs/method.md, Graph edges).
    graph: GraphParams,
    /// Value, 2 critics and the DDPG+BC actor on the frozen ψ (paper §4.3).
    policy: PolicyParams,
    /// The real OGBench environment (paper §5).
    eval: EvalParams,
}

/// How many of [`FileKeys`]' fields are top-level keys (the rest are sections).
const TOP: usize = 4;

/// The top-level keys, in file order.
pub(super) fn top_keys() -> &'static [&'static str] {
    &FileKeys::FIELD_NAMES[..TOP]
}

/// The sections, in file order.
pub(super) fn sections() -> &'static [&'static str] {
    &FileKeys::FIELD_NAMES[TOP..]
}

/// A section's keys with their descriptions, in field order (none for `embed`, and for a name that is not a
/// section).
pub(super) fn section_keys(section: &str) -> Vec<(&'static str, String)> {
    fn of<T: DocumentedFields>() -> Vec<(&'static str, String)> {
        T::FIELD_NAMES
            .iter()
            .zip(T::FIELD_DOCS)
            .map(|(k, d)| (*k, one_line(d)))
            .collect()
    }
    match section {
        "ingest" => of::<IngestParams>(),
        "tdr" => of::<TdrParams>(),
        "te" => of::<TeParams>(),
        "cluster" => of::<ClusterParams>(),
        "graph" => of::<GraphParams>(),
        "policy" => of::<PolicyParams>(),
        "eval" => of::<EvalParams>(),
        _ => Vec::new(),
    }
}

/// The description of a top-level key or of a section.
fn file_doc(name: &str) -> String {
    one_line(FileKeys::get_field_docs(name).expect("a key of FileKeys"))
}

/// The value of a key that settings leave out when it holds its default (so that older runs keep their
/// hashes): `trainer`, whose default is `"autodiff"`.
fn left_out_default(key: &str) -> Option<Value> {
    (key == "trainer").then(|| {
        serde_json::to_value(crate::training::Trainer::default()).expect("a trainer serialises")
    })
}

/// One `key = value  # doc` line; a missing (none) value is written commented out.
fn reference_line(out: &mut String, key: &str, value: Option<&Value>, doc: &str) {
    let shown = match value {
        Some(v) if !v.is_null() => {
            let t: toml::Value = serde_json::from_value(v.clone()).expect("settings map to TOML");
            format!("{key} = {t}")
        }
        _ => format!("# {key} = (none)"),
    };
    out.push_str(&format!("{shown:<28} # {doc}\n"));
}

impl Pipeline {
    /// The sections' settings as JSON objects, in file order (the keys a pipeline file may set).
    pub fn sections(&self) -> &[(&'static str, Value)] {
        &self.sections
    }

    /// The full, commented reference of every key with this pipeline's values: what `gas-etl defaults DATASET`
    /// prints (a valid pipeline file).
    pub fn reference(&self) -> String {
        let mut out = format!(
            "# Every key of a gas-etl pipeline file for {}{}, with its value. A pipeline file needs only\n\
             # `dataset` and the keys that differ; [profile.NAME] tables override keys under --profile NAME.\n\n",
            self.dataset,
            self.profile
                .as_deref()
                .map(|p| format!(" under --profile {p}"))
                .unwrap_or_default()
        );
        let top = json!({
            "dataset": self.dataset,
            "file": self.file,
            "data_dir": self.data_dir,
            "way_steps": self.graph.way_steps as u64,
        });
        for key in top_keys() {
            reference_line(&mut out, key, top.get(*key), &file_doc(key));
        }
        for (section, values) in self.sections() {
            let head = file_doc(section);
            out.push_str(&format!("\n{:<28} # {head}\n", format!("[{section}]")));
            for (key, doc) in section_keys(section) {
                let value = values.get(key).cloned().or_else(|| left_out_default(key));
                reference_line(&mut out, key, value.as_ref(), &doc);
            }
        }
        out
    }
}

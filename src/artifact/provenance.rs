//! Content hashing and provenance: the sha256 of files and bytes, and the `gas.*` metadata of a table.

use std::collections::BTreeMap;
use std::io::{BufReader, Read};
use std::path::Path;

use parquet::file::metadata::KeyValue;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::*;

/// Streaming sha256 of a file, hex encoded.
pub fn file_sha256(path: &Path) -> Result<String> {
    let f = open_regular(path).map_err(|e| ArtifactError::io(path, e))?;
    let mut r = BufReader::with_capacity(1 << 20, f);
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = r.read(&mut buf).map_err(|e| ArtifactError::io(path, e))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex(&h.finalize()))
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Provenance of one table: what the `gas.*` metadata says.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Provenance {
    pub schema: String,
    pub version: String,
    /// Canonical JSON of the stage config.
    pub config: String,
    /// Input name → sha256 (or the content hash of an upstream artifact).
    pub inputs: BTreeMap<String, String>,
    pub content_hash: String,
}

impl Provenance {
    /// Build the provenance for a table from its schema id, config and input checksums.
    pub fn new<C: Serialize>(schema: &str, config: &C, inputs: BTreeMap<String, String>) -> Self {
        let config = canonical_json(config);
        let inputs_json = canonical_json(&inputs);
        let content_hash = sha256_hex(format!("{schema}\n{config}\n{inputs_json}").as_bytes());
        Self {
            schema: schema.to_string(),
            version: tool_version(),
            config,
            inputs,
            content_hash,
        }
    }

    pub(super) fn key_values(&self) -> Vec<KeyValue> {
        vec![
            KeyValue::new("gas.schema".into(), self.schema.clone()),
            KeyValue::new("gas.version".into(), self.version.clone()),
            KeyValue::new("gas.config".into(), self.config.clone()),
            KeyValue::new("gas.inputs".into(), canonical_json(&self.inputs)),
            KeyValue::new("gas.content_hash".into(), self.content_hash.clone()),
        ]
    }

    /// Read the provenance back from a table's key-value metadata (None when it has none).
    pub fn from_key_values(kv: &BTreeMap<String, String>) -> Option<Self> {
        Some(Self {
            schema: kv.get("gas.schema")?.clone(),
            version: kv.get("gas.version").cloned().unwrap_or_default(),
            config: kv.get("gas.config").cloned().unwrap_or_default(),
            inputs: kv
                .get("gas.inputs")
                .and_then(|s| serde_json::from_str(s).ok())
                .unwrap_or_default(),
            content_hash: kv.get("gas.content_hash")?.clone(),
        })
    }
}

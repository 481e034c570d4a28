//! A trained policy read back from its run directory, and its training curve as a table.

use super::*;

/// The policy's training curve beside its checkpoints (schema policy_metrics.v1).
pub const METRICS: &str = "metrics.parquet";

pub(super) fn metrics_table(
    rows: &[PolicyMetricRow],
    path: &Path,
    prov: artifact::Provenance,
) -> Result<artifact::TableSummary, artifact::ArtifactError> {
    use arrow_array::{ArrayRef, Float64Array, RecordBatch, UInt64Array};
    use std::sync::Arc;
    let f = |pick: fn(&PolicyMetricRow) -> f64| -> ArrayRef {
        Arc::new(Float64Array::from(
            rows.iter().map(pick).collect::<Vec<_>>(),
        ))
    };
    let cols: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from(
            rows.iter().map(|r| r.step).collect::<Vec<_>>(),
        )),
        f(|r| r.loss),
        f(|r| r.value_loss),
        f(|r| r.critic_loss),
        f(|r| r.actor_loss),
    ];
    let schema = crate::artifact::schema::policy_metrics();
    let batch = RecordBatch::try_new(schema.clone(), cols).map_err(|source| {
        artifact::ArtifactError::Arrow {
            path: path.to_path_buf(),
            source,
        }
    })?;
    artifact::write_table(path, schema, &[batch], prov)
}

/// A trained policy for execution: the actor and its config.
pub struct Policy {
    pub config: RunConfig,
    pub agent: Agent,
    pub device: Device,
    pub tdr_sha256: String,
}

impl Policy {
    pub fn load(dir: &Path) -> Result<Self, PolicyError> {
        let fix = "point --policy at a directory written by `gas-etl train-policy`";
        let (config, state): (RunConfig, Option<PolicyState>) = read_run(dir, "policy", fix)?;
        let tdr_sha256 = state
            .and_then(|st| st.tdr_sha256)
            .ok_or_else(|| TrainError::Checkpoint {
                path: dir.join("state.json"),
                msg: "no state.json with the ψ it was trained on (tdr_sha256): not a policy directory".into(),
                fix: fix.into(),
            })?;
        let device = Device::default();
        let mut rng = ChaCha8Rng::seed_from_u64(config.params.seed);
        let agent = load_weights(config.net().init(&mut rng, &device), dir)?;
        Ok(Self {
            config,
            agent,
            device,
            tdr_sha256,
        })
    }

    /// clip(actor mean(obs, unit(target − h)), −1, 1) for one observation.
    pub fn action(&self, obs: &[f32], h: &[f32], target: &[f32]) -> Vec<f32> {
        let mut z: Vec<f32> = target.iter().zip(h).map(|(t, x)| t - x).collect();
        unit(&mut z);
        let o = tensor2(obs, 1, obs.len(), &self.device);
        let zt = tensor2(&z, 1, z.len(), &self.device);
        self.agent
            .act(o, zt)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap_or_default()
    }
}

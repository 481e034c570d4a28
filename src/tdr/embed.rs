//! `gas-etl embed`: ψ₀ of every observation of a transitions table into an embeddings table.

use super::*;

/// `gas-etl embed`: ψ₀ of every observation of a transitions table → embeddings table.
pub fn embed(
    tdr_dir: &Path,
    transitions: &Path,
    out: &Path,
    force: bool,
    progress: &ProgressBar,
) -> Result<artifact::Outcome<TableSummary>, TdrError> {
    let model = TdrModel::load(tdr_dir)?;
    let mut inputs = BTreeMap::new();
    inputs.insert("tdr".to_string(), model.weights_sha256.clone());
    inputs.insert(
        "transitions".to_string(),
        artifact::file_sha256(transitions)?,
    );
    #[derive(Serialize)]
    struct EmbedConfig<'a> {
        tdr: &'a RunConfig,
        member: usize,
    }
    let prov = Provenance::new(
        schema::EMBEDDINGS,
        &EmbedConfig {
            tdr: &model.config,
            member: 0,
        },
        inputs,
    );
    if let Some(done) = artifact::current(&[(out, &prov)], &[transitions], force, out)? {
        return Ok(done);
    }
    let data = read_transitions(transitions)?;
    if data.dim != model.config.obs_dim {
        return Err(TdrError::Data {
            path: transitions.to_path_buf(),
            msg: format!(
                "observation width {} but the TDR was trained on width {}; fix: embed the dataset the TDR was trained on",
                data.dim, model.config.obs_dim
            ),
        });
    }
    progress.set_length(data.len() as u64);
    let psi = model.embed_rows(&data.obs, progress);
    let emb = Embeddings {
        episode: data.episode,
        t: data.t,
        psi,
        dim: model.config.params.out_dim,
    };
    Ok(artifact::Outcome::Written(crate::graph::embeddings::write(
        &emb, out, prov,
    )?))
}

//! Reading a finished training directory (`config.json`, `state.json`, `model.bpk`) for use, the same way for
//! ψ and the policy: a directory written by another burn backend is refused, by name, before its weights are
//! read.

use std::path::Path;

use burn::module::Module;
use serde::de::DeserializeOwned;

use super::{CheckpointState, TrainError, backend_name, rec_err};

/// A training directory's `config.json` as `C`, and its `state.json` (None if it has none), refusing one of
/// another backend. `what` names the trainer in errors ("TDR", "policy"); `fix` says what to point at instead.
pub fn read_run<C: DeserializeOwned, R: DeserializeOwned>(
    dir: &Path,
    what: &str,
    fix: &str,
) -> Result<(C, Option<CheckpointState<R>>), TrainError> {
    let cfg_path = dir.join("config.json");
    let checkpoint_err = |path: &Path, msg: String| TrainError::Checkpoint {
        path: path.to_path_buf(),
        msg,
        fix: fix.into(),
    };
    let text =
        std::fs::read_to_string(&cfg_path).map_err(|e| checkpoint_err(&cfg_path, e.to_string()))?;
    let config: C = serde_json::from_str(&text)
        .map_err(|e| checkpoint_err(&cfg_path, format!("not a {what} config ({e})")))?;
    let state_path = dir.join("state.json");
    let state = match std::fs::read_to_string(&state_path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => return Err(checkpoint_err(&state_path, e.to_string())),
        Ok(s) => Some(
            serde_json::from_str::<CheckpointState<R>>(&s)
                .map_err(|e| checkpoint_err(&state_path, format!("not a {what} state ({e})")))?,
        ),
    };
    if let Some(st) = &state
        && st.backend != backend_name()
    {
        return Err(TrainError::Checkpoint {
            path: state_path,
            msg: format!(
                "written by the `{}` backend, this build runs `{}`",
                st.backend,
                backend_name()
            ),
            fix: "use a build with that backend feature, or retrain".into(),
        });
    }
    Ok((config, state))
}

/// `net` (freshly built from the directory's config) with the weights of `dir/model.bpk`.
pub fn load_weights<M: Module>(net: M, dir: &Path) -> Result<M, TrainError> {
    let path = dir.join("model.bpk");
    let fix = "the checkpoint does not match its config.json (another config?); retrain or restore the directory";
    let record = burn::store::ModuleRecord::load(&path).map_err(rec_err(&path, fix))?;
    net.try_load_record(record).map_err(rec_err(&path, fix))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_core::SeedableRng;

    fn write_run(dir: &Path, backend: &str) {
        std::fs::write(dir.join("config.json"), r#"{"seed": 3}"#).unwrap();
        let rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut st = CheckpointState::<u64>::now(
            7,
            &rng,
            crate::nn::linear::Matmul::F32,
            "abc",
            Some("def"),
            &[1, 2],
        );
        st.backend = backend.into();
        std::fs::write(dir.join("state.json"), serde_json::to_vec(&st).unwrap()).unwrap();
    }

    #[test]
    fn a_run_of_this_backend_reads_and_another_backend_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        write_run(dir.path(), backend_name());
        let (cfg, st): (serde_json::Value, Option<CheckpointState<u64>>) =
            read_run(dir.path(), "policy", "retrain").unwrap();
        assert_eq!(cfg["seed"], 3);
        let st = st.unwrap();
        assert_eq!(
            (st.step, st.metrics, st.tdr_sha256.as_deref()),
            (7, vec![1, 2], Some("def"))
        );
        write_run(dir.path(), "some-gpu");
        let e = read_run::<serde_json::Value, u64>(dir.path(), "policy", "retrain")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("state.json") && e.contains("`some-gpu` backend"),
            "{e}"
        );
        // a damaged state.json is an error naming the file, not a run without state
        std::fs::write(dir.path().join("state.json"), b"{\"step\": ").unwrap();
        let e = read_run::<serde_json::Value, u64>(dir.path(), "policy", "retrain")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("state.json") && e.contains("not a policy state"),
            "{e}"
        );
        std::fs::remove_file(dir.path().join("state.json")).unwrap();
        let (_, st): (serde_json::Value, Option<CheckpointState<u64>>) =
            read_run(dir.path(), "TDR", "retrain").unwrap();
        assert!(st.is_none());
    }
}

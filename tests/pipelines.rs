//! `pipelines/*.toml` carry the paper's settings (paper App. D) exactly as `gas_etl::settings` knows them.

use gas_etl::pipeline::Pipeline;
use gas_etl::settings::for_dataset;

#[test]
fn every_pipeline_matches_the_paper_table() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") || path.ends_with("profiles.toml") {
            continue;
        }
        n += 1;
        let p = Pipeline::load(&path, None, None, None).unwrap();
        let name = p.dataset.as_str();
        assert_eq!(
            path.file_stem().unwrap().to_str().unwrap(),
            name.trim_end_matches("-v0"),
            "{}",
            path.display()
        );
        let s = for_dataset(name).unwrap_or_else(|| panic!("{name}: no settings"));
        let h = s.way_steps;
        assert_eq!(p.tdr.gamma, s.gamma, "{name}");
        assert_eq!(p.tdr.expectile, s.tdr_expectile, "{name}");
        assert_eq!(p.tdr.batch, s.batch, "{name}");
        assert_eq!(p.tdr.steps, s.tdr_steps, "{name}");
        assert_eq!((p.te.way_steps, p.te.thresh), (h, s.te_thresh), "{name}");
        assert_eq!(p.cluster.way_steps, h as f64, "{name}");
        assert_eq!(p.graph.way_steps, h as f64, "{name}");
        assert_eq!(p.eval.way_steps, h as f64, "{name}");
        assert_eq!(p.policy.alpha, s.alpha, "{name}");
        assert_eq!(p.policy.way_steps, h, "{name}");
        assert!(
            std::fs::read_to_string(&path).unwrap().lines().count() <= 30,
            "{}: a pipeline file holds only its deltas",
            path.display()
        );
    }
    assert_eq!(n, 18);
}

/// Every pipeline file under every profile, resolved to what the stages run with (each stage's hashed settings,
/// the dataset and the data files). `tests/fixtures/pipelines-resolved.json` holds what the files resolved to when
/// they were rewritten as deltas over the per-dataset defaults; any change to a file, a profile or a default
/// that moves a resolved value fails here. After an intended change, rewrite the fixture with
/// `GAS_BLESS_PIPELINES=1 cargo test --test pipelines` and review its diff.
#[test]
fn every_pipeline_resolves_to_the_recorded_settings() {
    use gas_etl::pipeline::{Pipeline, Stage};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files: Vec<_> = std::fs::read_dir(root.join("pipelines"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.extension().is_some_and(|e| e == "toml")
                && p.file_stem().is_some_and(|s| s != "profiles")
        })
        .collect();
    files.sort();
    let mut got = serde_json::Map::new();
    for path in &files {
        let stem = path.file_stem().unwrap().to_str().unwrap().to_string();
        let mut profiles: Vec<Option<String>> = vec![None];
        profiles.extend(
            Pipeline::profile_names(path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
                .into_iter()
                .map(Some),
        );
        for profile in profiles {
            let p = Pipeline::load(path, profile.as_deref(), None, None)
                .unwrap_or_else(|e| panic!("{stem} {profile:?}: {e}"));
            let stages: serde_json::Map<String, serde_json::Value> = Stage::ALL
                .into_iter()
                .map(|s| (s.name().to_string(), p.stage_config(s)))
                .collect();
            let key = format!(
                "{stem} --profile {}",
                profile.as_deref().unwrap_or("(none)")
            );
            got.insert(
                key,
                serde_json::json!({
                    "dataset": p.dataset,
                    "file": p.file,
                    "data_dir": p.data_dir,
                    "stages": stages,
                }),
            );
        }
    }
    let got = serde_json::Value::Object(got);
    let fixture = root.join("tests/fixtures/pipelines-resolved.json");
    if std::env::var_os("GAS_BLESS_PIPELINES").is_some() {
        std::fs::create_dir_all(fixture.parent().unwrap()).unwrap();
        std::fs::write(&fixture, serde_json::to_string_pretty(&got).unwrap() + "\n").unwrap();
        return;
    }
    let want: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&fixture).unwrap()).unwrap();
    let (w, g) = (want.as_object().unwrap(), got.as_object().unwrap());
    let wk: Vec<_> = w.keys().collect();
    let gk: Vec<_> = g.keys().collect();
    assert_eq!(gk, wk, "the set of files and profiles changed");
    for (k, v) in w {
        assert_eq!(&g[k], v, "{k} resolves differently");
    }
}

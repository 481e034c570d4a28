//! `pipelines/*.toml` carry the paper's settings (paper App. D) exactly as `gas_etl::settings` knows them.

use gas_etl::settings::for_dataset;

#[test]
fn every_pipeline_matches_the_paper_table() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        n += 1;
        let doc: toml::Table = toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let name = doc["dataset"].as_str().unwrap();
        assert_eq!(
            path.file_stem().unwrap().to_str().unwrap(),
            name.trim_end_matches("-v0"),
            "{}",
            path.display()
        );
        let s = for_dataset(name).unwrap_or_else(|| panic!("{name}: no settings"));
        let f = |sec: &str, key: &str| {
            let v = &doc[sec][key];
            v.as_float()
                .or_else(|| v.as_integer().map(|i| i as f64))
                .unwrap_or_else(|| panic!("{name}: [{sec}] {key}"))
        };
        assert_eq!(f("tdr", "gamma"), s.gamma, "{name}");
        assert_eq!(f("tdr", "expectile"), s.tdr_expectile, "{name}");
        assert_eq!(f("tdr", "batch"), s.batch as f64, "{name}");
        assert_eq!(f("tdr", "steps"), s.tdr_steps as f64, "{name}");
        assert_eq!(f("te", "way_steps"), s.way_steps as f64, "{name}");
        assert_eq!(f("te", "thresh"), s.te_thresh, "{name}");
        assert_eq!(f("cluster", "way_steps"), s.way_steps as f64, "{name}");
        assert_eq!(f("graph", "way_steps"), s.way_steps as f64, "{name}");
        assert_eq!(f("policy", "alpha"), s.alpha, "{name}");
    }
    assert_eq!(n, 18);
}

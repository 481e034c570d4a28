//! Shared by the bench binaries: peak resident memory of this process, and the smoke mode.
#![allow(dead_code)] // each bench uses part of it

/// Peak RSS (VmHWM) of this process in MiB, NaN where /proc is not available.
pub fn peak_rss_mib() -> f64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse::<f64>().ok())
        .map(|kb| kb / 1024.0)
        .unwrap_or(f64::NAN)
}

/// `GAS_BENCH_SMOKE=1`: run each measurement once at a tiny size over the repository's `data/` samples, so that
/// the test suite (`cargo test --benches`) shows that every bench still runs. Its figures mean nothing.
pub fn smoke() -> bool {
    std::env::var_os("GAS_BENCH_SMOKE").is_some_and(|v| v != "0")
}

/// `full` normally, `tiny` in a smoke run.
pub fn size<T>(full: T, tiny: T) -> T {
    if smoke() { tiny } else { full }
}

/// The dataset a bench reads: `<GAS_DATASETS or datasets/>/<full>` normally (whole datasets from
/// `scripts/ogbench-generate.sh`), the repository's `data/<sample>` in a smoke run.
/// A missing file is an error in a smoke run (the samples are committed) and a loud notice otherwise.
pub fn dataset(full: &str, sample: &str) -> Option<std::path::PathBuf> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let p = if smoke() {
        root.join("data").join(sample)
    } else {
        std::env::var_os("GAS_DATASETS")
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|| root.join("datasets"))
            .join(full)
    };
    if p.exists() {
        return Some(p);
    }
    assert!(
        !smoke(),
        "{} is missing: the smoke run needs the committed samples",
        p.display()
    );
    println!(
        "SKIP: {} not found; this bench measures nothing without it",
        p.display()
    );
    None
}

//! Records the git commit (when building inside a git checkout) for `gas.version`.
use std::process::Command;

fn main() {
    // Rerun when HEAD moves (a checkout) and when the branch it names moves (a commit): watching `.git/refs`
    // alone misses commits, because a ref file changing inside `refs/heads/` does not touch that directory.
    println!("cargo:rerun-if-changed=.git/HEAD");
    if let Ok(head) = std::fs::read_to_string(".git/HEAD")
        && let Some(branch) = head.trim().strip_prefix("ref: ")
    {
        println!("cargo:rerun-if-changed=.git/{branch}");
    }
    if std::path::Path::new(".git/packed-refs").exists() {
        println!("cargo:rerun-if-changed=.git/packed-refs");
    }
    // A build of edited sources says so: the commit alone would claim code it does not hold. Watching the
    // folders that go into the binary reruns this script on every edit there.
    const SOURCES: [&str; 5] = ["src", "python", "schemas", "Cargo.toml", "build.rs"];
    for p in SOURCES {
        println!("cargo:rerun-if-changed={p}");
    }
    let git = |args: &[&str]| {
        Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let mut commit = git(&["rev-parse", "--short=12", "HEAD"]).unwrap_or_default();
    let mut status = vec!["status", "--porcelain", "--untracked-files=no", "--"];
    status.extend(SOURCES);
    if !commit.is_empty() && git(&status).is_some_and(|s| !s.is_empty()) {
        commit.push_str("+dirty");
    }
    println!("cargo:rustc-env=GAS_GIT_COMMIT={commit}");
}

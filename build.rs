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
    let commit = Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default();
    println!("cargo:rustc-env=GAS_GIT_COMMIT={commit}");
}

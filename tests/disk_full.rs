//! A full disk, for real: a small tmpfs (mounted in a private mount namespace with `unshare`, so no root
//! is needed where user namespaces are allowed) holds a table and a checkpoint; the disk is then filled and
//! the same commands run again. They must fail with one message that says the disk is full, exit 2, and
//! leave the previous table, manifest and checkpoint byte for byte as they were, with no temporary files.

mod common;

use std::process::Command;

use common::{repo, sample};

/// Run `script` with `$D` a fresh 16 MB tmpfs and `$BIN` the gas-etl binary; None when this machine cannot
/// mount one (no user namespaces).
fn on_tmpfs(script: &str) -> Option<String> {
    let mount = tempfile::tempdir().unwrap();
    let full = format!(
        "set -u\nmount -t tmpfs -o size=16m tmpfs \"$D\" || exit 97\ncd \"$D\"\n{script}\n"
    );
    let out = Command::new("unshare")
        .args(["--user", "--map-root-user", "--mount", "sh", "-c", &full])
        .env("D", mount.path())
        .env("BIN", env!("CARGO_BIN_EXE_gas-etl"))
        .env("RUST_LOG", "error")
        .current_dir(repo())
        .output();
    let o = match out {
        Ok(o) => o,
        Err(e) => {
            println!("SKIP: no unshare ({e})");
            return None;
        }
    };
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    let no_namespace = o.stdout.is_empty() && stderr.starts_with("unshare:");
    if o.status.code() == Some(97) || no_namespace {
        println!("SKIP: cannot mount a tmpfs here ({})", stderr.trim());
        return None;
    }
    Some(String::from_utf8_lossy(&o.stdout).into_owned() + &stderr)
}

/// Lines between `BEGIN name` and `END name` in the script's output.
fn block<'a>(out: &'a str, name: &str) -> Vec<&'a str> {
    out.lines()
        .skip_while(|l| *l != format!("BEGIN {name}"))
        .skip(1)
        .take_while(|l| *l != format!("END {name}"))
        .collect()
}

const FILL: &str = "head -c 64m /dev/zero > filler 2>/dev/null; true";

#[test]
fn a_full_disk_keeps_the_previous_table() {
    let script = format!(
        r#"
"$BIN" ingest --input {small} --out t > /dev/null || echo "first ingest failed"
sha256sum t/transitions.parquet t/manifest.json > before
{FILL}
echo BEGIN err
"$BIN" ingest --input {big} --out t 2>&1 >/dev/null
echo "rc=$?"
echo END err
echo BEGIN check
sha256sum -c before
ls -A t
echo END check
"#,
        small = sample("pointmaze-medium-stitch-100ep.npz").display(),
        big = sample("pointmaze-medium-stitch-500ep.npz").display(),
    );
    let Some(out) = on_tmpfs(&script) else { return };
    assert!(!out.contains("first ingest failed"), "{out}");
    let err = block(&out, "err");
    assert_eq!(err.last().copied(), Some("rc=2"), "{out}");
    let msg: Vec<&&str> = err.iter().filter(|l| !l.starts_with("rc=")).collect();
    assert_eq!(msg.len(), 1, "one error line: {msg:?}");
    assert!(msg[0].contains("the disk is full"), "{}", msg[0]);
    assert!(msg[0].contains("fix:"), "{}", msg[0]);
    let check = block(&out, "check");
    assert!(check.contains(&"t/transitions.parquet: OK"), "{out}");
    assert!(check.contains(&"t/manifest.json: OK"), "{out}");
    let files: Vec<&&str> = check.iter().filter(|l| !l.contains(": OK")).collect();
    assert_eq!(files, [&"manifest.json", &"transitions.parquet"], "{out}");
}

#[test]
fn a_full_disk_keeps_the_previous_checkpoint() {
    let script = format!(
        r#"
"$BIN" ingest --input {small} --out t > /dev/null || echo "ingest failed"
train() {{ "$BIN" train-tdr --transitions t/transitions.parquet --out tdr --dataset pointmaze-medium-stitch-v0 \
  --hidden 256,256 --batch 16 --checkpoint-every 10 --resume --steps "$1"; }}
train 10 > /dev/null 2>&1 || echo "first training failed"
cat tdr/checkpoints/latest > latest-before; echo >> latest-before
( cd tdr/checkpoints/step-0000000010 && sha256sum * ) > before
{FILL}
echo BEGIN err
train 20 2>&1 >/dev/null | grep -v '^\s*$'
echo END err
echo BEGIN check
cat tdr/checkpoints/latest; echo
( cd tdr/checkpoints/step-0000000010 && sha256sum -c ../../../before )
ls -A tdr/checkpoints
echo END check
"#,
        small = sample("pointmaze-medium-stitch-100ep.npz").display(),
    );
    let Some(out) = on_tmpfs(&script) else { return };
    assert!(!out.contains("failed"), "{out}");
    let err = block(&out, "err");
    assert_eq!(err.len(), 1, "one error line: {out}");
    assert!(err[0].contains("the disk is full"), "{}", err[0]);
    let check = block(&out, "check");
    assert_eq!(check[0], "step-0000000010", "{out}");
    for f in [
        "model.bpk",
        "target.bpk",
        "optim.bpk",
        "state.json",
        "config.json",
    ] {
        assert!(check.contains(&format!("{f}: OK").as_str()), "{f}: {out}");
    }
    let entries: Vec<&&str> = check
        .iter()
        .skip(1)
        .filter(|l| !l.contains(": OK"))
        .collect();
    assert_eq!(entries, [&"latest", &"step-0000000010"], "{out}");
}

//! Client of the OGBench environment bridge (`python/ogbench_bridge.py`, protocol `gas-bridge/1`): JSON lines
//! over the child's stdin/stdout, every reply awaited with a timeout so that a dead or hung bridge becomes an
//! error instead of a stuck evaluation.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::Duration;

use serde::Deserialize;

pub const PROTOCOL: &str = "gas-bridge/1";

/// The bridge script shipped with the crate, embedded so that an installed binary can still find it.
const BRIDGE_PY: &str = include_str!("../../python/ogbench_bridge.py");

/// The pinned Python requirements of the bridge (ogbench 1.2.2 and everything it imports, frozen).
pub const REQUIREMENTS: &str = include_str!("../../python/requirements-ogbench.txt");

/// The ogbench version the bridge is pinned to.
pub const OGBENCH_VERSION: &str = "1.2.2";

/// The bridge script: the source checkout's copy when it exists, else the embedded copy written to a
/// per-version temporary directory.
pub fn bridge_script() -> PathBuf {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("python/ogbench_bridge.py");
    if src.exists() {
        return src;
    }
    let dir = std::env::temp_dir().join(format!("gas-etl-{}", env!("CARGO_PKG_VERSION")));
    let dest = dir.join("ogbench_bridge.py");
    if std::fs::read_to_string(&dest).ok().as_deref() != Some(BRIDGE_PY) {
        let _ = std::fs::create_dir_all(&dir);
        let _ = crate::artifact::write_atomic(&dest, BRIDGE_PY.as_bytes());
    }
    dest
}

/// Where gas-etl keeps its Python: `$GAS_ETL_VENV`, else `.venv-ogbench` in the source checkout (or in the
/// current directory for an installed binary).
pub fn default_venv() -> PathBuf {
    if let Some(v) = std::env::var_os("GAS_ETL_VENV") {
        return PathBuf::from(v);
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    if root.join("Cargo.toml").exists() {
        root.join(".venv-ogbench")
    } else {
        PathBuf::from(".venv-ogbench")
    }
}

/// The ogbench version importable by `python`, if any.
pub fn ogbench_version(python: &Path) -> Option<String> {
    let out = Command::new(python)
        .args([
            "-c",
            "import ogbench, importlib.metadata as m; print(m.version('ogbench'))",
        ])
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// `python` when given, else the python of gas-etl's venv ([`default_venv`], created on first use).
pub fn resolve_python(python: Option<&Path>, say: &dyn Fn(&str)) -> Result<PathBuf, EnvError> {
    match python {
        Some(p) => Ok(p.to_path_buf()),
        None => ensure_venv(&default_venv(), say),
    }
}

/// Marker file of a venv that gas-etl created (and may therefore rebuild).
const VENV_MARKER: &str = "gas-etl-venv.txt";

/// Run one set-up command of the venv; its failure names the command, the last lines of its stderr and a fix.
fn run_setup(dir: &Path, cmd: &mut Command, what: &str) -> Result<(), EnvError> {
    let out = cmd
        .stdin(Stdio::null())
        .output()
        .map_err(|e| EnvError::Setup {
            dir: dir.to_path_buf(),
            detail: format!("{what}: {e}"),
            fix: "install python3 with the venv module (Debian: apt install python3-venv), or pass --python PATH".into(),
        })?;
    if out.status.success() {
        return Ok(());
    }
    let err = String::from_utf8_lossy(&out.stderr);
    let tail: Vec<&str> = err.lines().rev().take(3).collect();
    Err(EnvError::Setup {
        dir: dir.to_path_buf(),
        detail: format!(
            "{what} failed ({}): {}",
            out.status,
            tail.into_iter().rev().collect::<Vec<_>>().join(" | ")
        ),
        fix: "check the network access to PyPI and python3-venv, or pass --python PATH to a python with ogbench==1.2.2".into(),
    })
}

/// The python of the venv `dir`, created with the pinned requirements on first use. `say` reports each
/// step (creation takes a minute or two: it downloads mujoco, jax and ogbench).
pub fn ensure_venv(dir: &Path, say: &dyn Fn(&str)) -> Result<PathBuf, EnvError> {
    let python = dir.join("bin/python");
    if let Some(v) = ogbench_version(&python) {
        if v == OGBENCH_VERSION {
            return Ok(python);
        }
        return Err(EnvError::Setup {
            dir: dir.to_path_buf(),
            detail: format!("it has ogbench {v}, not {OGBENCH_VERSION}"),
            fix: "remove it, or pass --python PATH to a python with ogbench==1.2.2".into(),
        });
    }
    if dir.exists() {
        if !dir.join(VENV_MARKER).exists() {
            return Err(EnvError::Setup {
                dir: dir.to_path_buf(),
                detail: "it exists but has no working ogbench, and gas-etl did not create it"
                    .into(),
                fix: "remove it, or pass --python PATH to a python with ogbench==1.2.2".into(),
            });
        }
        say(&format!(
            "{}: an unfinished gas-etl venv; rebuilding it",
            dir.display()
        ));
        std::fs::remove_dir_all(dir).map_err(|e| EnvError::Setup {
            dir: dir.to_path_buf(),
            detail: format!("cannot remove it: {e}"),
            fix: "remove it by hand".into(),
        })?;
    }
    let base = std::env::var_os("GAS_ETL_PYTHON3").unwrap_or_else(|| "python3".into());
    say(&format!(
        "setting up the OGBench environment (first use): {} -m venv {}",
        Path::new(&base).display(),
        dir.display()
    ));
    run_setup(
        dir,
        Command::new(&base).arg("-m").arg("venv").arg(dir),
        "python3 -m venv",
    )?;
    let marker = format!(
        "created by gas-etl {} with the pinned requirements below\n{REQUIREMENTS}",
        env!("CARGO_PKG_VERSION")
    );
    std::fs::write(dir.join(VENV_MARKER), &marker).map_err(|e| EnvError::Setup {
        dir: dir.to_path_buf(),
        detail: e.to_string(),
        fix: "check that the directory is writable".into(),
    })?;
    let req = dir.join("requirements-ogbench.txt");
    std::fs::write(&req, REQUIREMENTS).map_err(|e| EnvError::Setup {
        dir: dir.to_path_buf(),
        detail: e.to_string(),
        fix: "check that the directory is writable".into(),
    })?;
    say(&format!(
        "installing ogbench=={OGBENCH_VERSION} and its pinned dependencies into {} (a minute or two)",
        dir.display()
    ));
    run_setup(
        dir,
        Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
                "-r",
            ])
            .arg(&req),
        "pip install -r requirements-ogbench.txt",
    )?;
    match ogbench_version(&python) {
        Some(v) if v == OGBENCH_VERSION => {
            say(&format!("OGBench environment ready: {}", python.display()));
            Ok(python)
        }
        other => Err(EnvError::Setup {
            dir: dir.to_path_buf(),
            detail: format!("after installing, ogbench is {other:?}"),
            fix: "remove the directory and retry, or pass --python PATH".into(),
        }),
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("cannot set up the OGBench python in {dir}: {detail}; fix: {fix}")]
    Setup {
        dir: PathBuf,
        detail: String,
        fix: String,
    },
    #[error(
        "cannot start the OGBench bridge with {python}: {source}; fix: pass --python PATH to a python with ogbench==1.2.2"
    )]
    Spawn {
        python: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "the OGBench bridge for {env} died ({detail}); fix: check that {python} has ogbench==1.2.2 (run it by hand: {python} python/ogbench_bridge.py {env})"
    )]
    Died {
        env: String,
        python: PathBuf,
        detail: String,
    },
    #[error("the OGBench bridge for {env} did not answer within {secs} s (hung); it was killed")]
    Timeout { env: String, secs: u64 },
    #[error("the OGBench bridge for {env} reported: {msg}")]
    Remote { env: String, msg: String },
    #[error(
        "the OGBench bridge for {env} speaks {found:?}, gas-etl speaks {PROTOCOL}; fix: use the bridge script of this gas-etl version"
    )]
    Protocol { env: String, found: String },
}

/// What the bridge says about its environment when it starts.
#[derive(Debug, Clone, Deserialize)]
pub struct EnvInfo {
    pub protocol: String,
    pub env: String,
    pub obs_dim: usize,
    pub action_dim: usize,
    pub num_tasks: usize,
    pub max_episode_steps: usize,
    pub ogbench: String,
}

/// Reply to `reset`.
#[derive(Debug, Clone, Deserialize)]
pub struct ResetReply {
    pub obs: Vec<f32>,
    pub goal: Vec<f32>,
}

/// Reply to `step`.
#[derive(Debug, Clone, Deserialize)]
pub struct StepReply {
    pub obs: Vec<f32>,
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
    pub success: bool,
}

/// A running bridge process hosting one environment.
pub struct Bridge {
    child: Child,
    stdin: ChildStdin,
    lines: Receiver<std::io::Result<String>>,
    pub info: EnvInfo,
    env: String,
    python: PathBuf,
    timeout: Duration,
}

impl Bridge {
    /// Start `python script env_name` and read its hello line.
    pub fn start(
        python: &Path,
        script: &Path,
        env_name: &str,
        timeout: Duration,
    ) -> Result<Self, EnvError> {
        let mut cmd = Command::new(python);
        cmd.arg(script)
            .arg(env_name)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        // its own process group, ended as a whole (the bridge and whatever it started); a terminal's Ctrl-C
        // reaches gas-etl only, which then closes the bridges itself
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        if std::env::var_os("MUJOCO_GL").is_none() {
            cmd.env("MUJOCO_GL", "egl");
        }
        let mut child = cmd.spawn().map_err(|source| EnvError::Spawn {
            python: python.to_path_buf(),
            source,
        })?;
        let stdin = child.stdin.take().expect("piped stdin");
        let stdout = child.stdout.take().expect("piped stdout");
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut b = Self {
            child,
            stdin,
            lines: rx,
            info: EnvInfo {
                protocol: String::new(),
                env: env_name.into(),
                obs_dim: 0,
                action_dim: 0,
                num_tasks: 0,
                max_episode_steps: 0,
                ogbench: String::new(),
            },
            env: env_name.to_string(),
            python: python.to_path_buf(),
            timeout,
        };
        let hello = b.read_reply()?;
        if let Some(err) = hello.get("error").and_then(|e| e.as_str()) {
            return Err(EnvError::Remote {
                env: b.env.clone(),
                msg: err.to_string(),
            });
        }
        let info: EnvInfo =
            serde_json::from_value(hello.clone()).map_err(|_| EnvError::Protocol {
                env: b.env.clone(),
                found: hello.to_string(),
            })?;
        if info.protocol != PROTOCOL {
            return Err(EnvError::Protocol {
                env: b.env.clone(),
                found: info.protocol,
            });
        }
        b.info = info;
        Ok(b)
    }

    /// Kill the bridge's whole process group (it leads it: its pid is the group's id), then reap it.
    fn kill_group(&mut self) {
        let _ = Command::new("kill")
            .args(["-KILL", "--", &format!("-{}", self.child.id())])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    fn died(&mut self, detail: String) -> EnvError {
        let status = self
            .child
            .try_wait()
            .ok()
            .flatten()
            .map(|s| format!(", {s}"))
            .unwrap_or_default();
        EnvError::Died {
            env: self.env.clone(),
            python: self.python.clone(),
            detail: format!("{detail}{status}"),
        }
    }

    fn read_reply(&mut self) -> Result<serde_json::Value, EnvError> {
        match self.lines.recv_timeout(self.timeout) {
            Ok(Ok(line)) => serde_json::from_str(&line).map_err(|_| EnvError::Protocol {
                env: self.env.clone(),
                found: line,
            }),
            Ok(Err(e)) => Err(self.died(e.to_string())),
            Err(RecvTimeoutError::Disconnected) => {
                let _ = self.child.wait();
                Err(self.died("its output closed".into()))
            }
            Err(RecvTimeoutError::Timeout) => {
                self.kill_group();
                Err(EnvError::Timeout {
                    env: self.env.clone(),
                    secs: self.timeout.as_secs(),
                })
            }
        }
    }

    fn call(&mut self, msg: serde_json::Value) -> Result<serde_json::Value, EnvError> {
        let line = format!("{msg}\n");
        if let Err(e) = self
            .stdin
            .write_all(line.as_bytes())
            .and_then(|_| self.stdin.flush())
        {
            return Err(self.died(format!("cannot write to it: {e}")));
        }
        let reply = self.read_reply()?;
        if reply.get("ok").and_then(|v| v.as_bool()) != Some(true) {
            let msg = reply
                .get("error")
                .and_then(|e| e.as_str())
                .unwrap_or("malformed reply")
                .to_string();
            return Err(EnvError::Remote {
                env: self.env.clone(),
                msg,
            });
        }
        Ok(reply)
    }

    /// Reset to task `task_id` (1-based, as OGBench numbers them) with `seed`.
    pub fn reset(&mut self, task_id: usize, seed: u64) -> Result<ResetReply, EnvError> {
        let r = self.call(serde_json::json!({"op": "reset", "task_id": task_id, "seed": seed}))?;
        serde_json::from_value(r.clone()).map_err(|_| EnvError::Protocol {
            env: self.env.clone(),
            found: r.to_string(),
        })
    }

    /// After a reset, put the simulator in a dataset state (`button_states` for scene and puzzle); returns the
    /// observation of that state.
    pub fn set_state(
        &mut self,
        qpos: &[f32],
        qvel: &[f32],
        button_states: Option<&[i64]>,
    ) -> Result<Vec<f32>, EnvError> {
        #[derive(Deserialize)]
        struct Reply {
            obs: Vec<f32>,
        }
        let r = self.call(serde_json::json!({
            "op": "set_state", "qpos": qpos, "qvel": qvel, "button_states": button_states
        }))?;
        serde_json::from_value::<Reply>(r.clone())
            .map(|x| x.obs)
            .map_err(|_| EnvError::Protocol {
                env: self.env.clone(),
                found: r.to_string(),
            })
    }

    pub fn step(&mut self, action: &[f32]) -> Result<StepReply, EnvError> {
        let r = self.call(serde_json::json!({"op": "step", "action": action}))?;
        serde_json::from_value(r.clone()).map_err(|_| EnvError::Protocol {
            env: self.env.clone(),
            found: r.to_string(),
        })
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        let _ = self.stdin.write_all(b"{\"op\": \"close\"}\n");
        let _ = self.stdin.flush();
        for _ in 0..100 {
            if self.child.try_wait().ok().flatten().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.kill_group();
    }
}

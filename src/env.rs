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

/// The bridge script shipped with the crate.
pub fn bridge_script() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("python/ogbench_bridge.py")
}

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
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
                let _ = self.child.kill();
                let _ = self.child.wait();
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
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

"""gas-etl's bridge to the real OGBench environments (protocol `gas-bridge/1`).

    python ogbench_bridge.py ENV_NAME

Hosts `ogbench.make_env_and_datasets(ENV_NAME, env_only=True)` and speaks JSON lines on stdin/stdout, one
object per line (floats are written with repr, so float32 values round-trip exactly):

  on start   <- {"protocol": "gas-bridge/1", "env": NAME, "obs_dim": D, "action_dim": A,
                 "num_tasks": K, "max_episode_steps": T, "ogbench": VERSION}
  reset      -> {"op": "reset", "task_id": k, "seed": s}        (k in 1..K, as OGBench numbers tasks;
                 s seeds numpy's global RNG, the action space and env.reset, so it fixes the episode)
             <- {"ok": true, "obs": [...], "goal": [...]}
  step       -> {"op": "step", "action": [...]}
             <- {"ok": true, "obs": [...], "reward": r, "terminated": b, "truncated": b, "success": b}
  set_state  -> {"op": "set_state", "qpos": [...], "qvel": [...], "button_states": [...] | null}
                 (after a reset: put the simulator in a dataset state; button_states for scene and puzzle;
                 a manipspace gripper-contact reading depends on the controller's last command, which a
                 state does not hold, so that one value may differ from the dataset's)
             <- {"ok": true, "obs": [...]}                      (the observation of that state)
  close      -> {"op": "close"}                                  (the bridge exits 0)
  any error  <- {"ok": false, "error": "..."}                    (the bridge keeps serving)

Anything the environment libraries print goes to stderr, so stdout carries the protocol only.
"""
import json
import os
import sys

PROTOCOL = "gas-bridge/1"


def _version(pkg):
    try:
        from importlib.metadata import version

        return version(pkg)
    except Exception:
        return "unknown"


def main():
    # Keep the real stdout for the protocol; everything else printed goes to stderr.
    proto = os.fdopen(os.dup(sys.stdout.fileno()), "w", buffering=1)
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    os.environ.setdefault("MUJOCO_GL", "egl")

    def send(obj):
        proto.write(json.dumps(obj) + "\n")
        proto.flush()

    if len(sys.argv) != 2:
        send({"ok": False, "error": "usage: ogbench_bridge.py ENV_NAME"})
        return 2
    name = sys.argv[1]
    try:
        import numpy as np
        import ogbench

        env = ogbench.make_env_and_datasets(name, env_only=True)
    except Exception as e:  # report and stop: nothing can be served
        send({"ok": False, "error": f"cannot create {name}: {e.__class__.__name__}: {e}"})
        return 1

    def vec(x):
        return [float(v) for v in np.asarray(x, dtype=np.float32).ravel()]

    unwrapped = env.unwrapped
    # manipspace's `action_space` is a property that builds a fresh, unseeded Box at every call, and its reset
    # samples two random settling steps from one when it builds the goal observation: the goal's arm pose would
    # change from run to run under one seed. One fixed Box (seeded at every reset below) makes it reproducible.
    import inspect

    if isinstance(inspect.getattr_static(type(unwrapped), "action_space", None), property):
        fixed_space = unwrapped.action_space
        type(unwrapped).action_space = property(lambda self: fixed_space)
    send({
        "protocol": PROTOCOL,
        "env": name,
        "obs_dim": int(np.prod(env.observation_space.shape)),
        "action_dim": int(np.prod(env.action_space.shape)),
        "num_tasks": int(getattr(unwrapped, "num_tasks", len(getattr(unwrapped, "task_infos", [])) or 5)),
        "max_episode_steps": int(getattr(env.spec, "max_episode_steps", 0) or 0) if env.spec else 0,
        "ogbench": _version("ogbench"),
    })
    low, high = env.action_space.low, env.action_space.high
    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        try:
            msg = json.loads(line)
            op = msg.get("op")
            if op == "reset":
                # OGBench draws the start noise from the global numpy RNG and its settling steps from the
                # action space's RNG: seed both, so that an episode seed fixes the episode.
                seed = int(msg["seed"])
                np.random.seed(seed)
                env.action_space.seed(seed)
                unwrapped.action_space.seed(seed)
                obs, info = env.reset(seed=seed, options={"task_id": int(msg["task_id"])})
                send({"ok": True, "obs": vec(obs), "goal": vec(info["goal"])})
            elif op == "step":
                a = np.clip(np.asarray(msg["action"], dtype=np.float32), low, high)
                obs, reward, terminated, truncated, info = env.step(a)
                send({
                    "ok": True,
                    "obs": vec(obs),
                    "reward": float(reward),
                    "terminated": bool(terminated),
                    "truncated": bool(truncated),
                    "success": bool(info.get("success", False)),
                })
            elif op == "set_state":
                qpos = np.asarray(msg["qpos"], dtype=np.float64)
                qvel = np.asarray(msg["qvel"], dtype=np.float64)
                buttons = msg.get("button_states")
                if buttons is not None:
                    unwrapped.set_state(qpos, qvel, np.asarray(buttons, dtype=np.int64))
                else:
                    unwrapped.set_state(qpos, qvel)
                if hasattr(unwrapped, "compute_observation"):
                    # manipspace reads the gripper's contact force from cfrc_ext, which MuJoCo fills only in
                    # mj_rnePostConstraint (the env's step calls it; set_state does not)
                    import mujoco

                    mujoco.mj_rnePostConstraint(unwrapped._model, unwrapped._data)
                    obs = unwrapped.compute_observation()
                else:
                    obs = unwrapped.get_ob()
                send({"ok": True, "obs": vec(obs)})
            elif op == "close":
                env.close()
                return 0
            else:
                send({"ok": False, "error": f"unknown op {op!r}"})
        except Exception as e:
            send({"ok": False, "error": f"{e.__class__.__name__}: {e}"})
    return 0


if __name__ == "__main__":
    sys.exit(main())

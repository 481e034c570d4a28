"""The low-level agent update of gas-etl (paper §3.4 and App. D) in JAX on CPU — the authors' framework — for a
speed comparison with the policy rows of `cargo bench --bench tdr_speed` on the same machine.

Same networks as `gas_etl::policy` (value V(s, z) and two critics Q(s, a, z): MLPs whose hidden layers are
Linear -> GELU(tanh) -> LayerNorm(eps 1e-6) with a 1-wide head; the actor pi(s, z): Linear -> GELU, no
LayerNorm, head weights scaled by 1e-2), same losses (expectile 0.7 value towards min of the target critics,
critics towards r + gamma V(s'), DDPG on the clipped mean against the frozen critics plus the BC log-likelihood
with sigma 1), one Adam step (3e-4) over all three and Polyak 0.005 on the target critics, jit-compiled as one
update. Prints steps/s at the paper's size (512x3, batch 1024) and at the CPU profile (256x2, batch 256), for
the ant's shapes (29-d observations, 8-d actions) and scene's (40-d, 5-d); a 32-d direction z.

    .venv-ogbench/bin/python benches/jax_policy.py [quick]
"""
import sys
import time

import jax
import jax.numpy as jnp
import optax


def init_mlp(key, sizes, head_scale=1.0):
    params = []
    for i, (din, dout) in enumerate(zip(sizes[:-1], sizes[1:])):
        key, k = jax.random.split(key)
        lim = (6.0 / (din + dout)) ** 0.5
        if i == len(sizes) - 2:
            lim *= head_scale
        w = jax.random.uniform(k, (din, dout), minval=-lim, maxval=lim)
        params.append({"w": w, "b": jnp.zeros(dout), "g": jnp.ones(dout), "beta": jnp.zeros(dout)})
    return params


def mlp(params, x, layer_norm=True):
    for layer in params[:-1]:
        h = jax.nn.gelu(x @ layer["w"] + layer["b"], approximate=True)
        if layer_norm:
            mu = h.mean(-1, keepdims=True)
            var = ((h - mu) ** 2).mean(-1, keepdims=True)
            h = (h - mu) / jnp.sqrt(var + 1e-6) * layer["g"] + layer["beta"]
        x = h
    last = params[-1]
    return x @ last["w"] + last["b"]


def run(hidden, batch, steps, obs_dim, action_dim, zdim=32, gamma=0.99, expectile=0.7, alpha=1.0):
    key = jax.random.PRNGKey(0)
    kv, kc1, kc2, ka, kd = jax.random.split(key, 5)
    agent = {
        "value": init_mlp(kv, [obs_dim + zdim] + hidden + [1]),
        "critics": [init_mlp(k, [obs_dim + action_dim + zdim] + hidden + [1]) for k in (kc1, kc2)],
        "actor": init_mlp(ka, [obs_dim + zdim] + hidden + [action_dim], head_scale=1e-2),
    }
    target = jax.tree_util.tree_map(lambda x: x, agent["critics"])
    opt = optax.adam(3e-4, b1=0.9, b2=0.999, eps=1e-8)
    opt_state = opt.init(agent)

    def loss_fn(agent, target, s, s2, a, z, za, r):
        saz = jnp.concatenate([s, a, z], -1)
        q_t = jnp.minimum(*[mlp(c, saz) for c in target])
        v = mlp(agent["value"], jnp.concatenate([s, z], -1))
        diff = q_t - v
        w = jnp.where(diff >= 0, expectile, 1 - expectile)
        l_v = (w * diff**2).mean()
        y = jax.lax.stop_gradient(r + gamma * mlp(agent["value"], jnp.concatenate([s2, z], -1)))
        l_q = sum(((mlp(c, saz) - y) ** 2).mean() for c in agent["critics"])
        mean = mlp(agent["actor"], jnp.concatenate([s, za], -1), layer_norm=False)
        a_pi = jnp.clip(mean, -1, 1)
        frozen = jax.lax.stop_gradient(agent["critics"])
        sapz = jnp.concatenate([s, a_pi, za], -1)
        q = jnp.minimum(*[mlp(c, sapz) for c in frozen])
        scale = jax.lax.stop_gradient(jnp.abs(q).mean() + 1e-6)
        log_prob = (-0.5 * (a - mean) ** 2 - 0.5 * jnp.log(2 * jnp.pi)).sum(-1)
        l_pi = -q.mean() / scale - alpha * log_prob.mean()
        return l_v + l_q + l_pi

    @jax.jit
    def update(agent, target, opt_state, s, s2, a, z, za, r):
        l, grads = jax.value_and_grad(loss_fn)(agent, jax.lax.stop_gradient(target), s, s2, a, z, za, r)
        upd, opt_state = opt.update(grads, opt_state, agent)
        agent = optax.apply_updates(agent, upd)
        target = jax.tree_util.tree_map(lambda o, t: 0.005 * o + 0.995 * t, agent["critics"], target)
        return agent, target, opt_state, l

    ks = jax.random.split(kd, 4)
    s = jax.random.normal(ks[0], (batch, obs_dim))
    s2 = s + 0.1
    a = jnp.clip(jax.random.normal(ks[1], (batch, action_dim)), -1, 1)
    unit = lambda x: x / jnp.linalg.norm(x, axis=-1, keepdims=True)
    z = unit(jax.random.normal(ks[2], (batch, zdim)))
    za = unit(jax.random.normal(ks[3], (batch, zdim)))
    r = (z[:, :1] * 0.1).reshape(batch, 1)
    for _ in range(3):
        agent, target, opt_state, l = update(agent, target, opt_state, s, s2, a, z, za, r)
    l.block_until_ready()
    t = time.perf_counter()
    for _ in range(steps):
        agent, target, opt_state, l = update(agent, target, opt_state, s, s2, a, z, za, r)
    l.block_until_ready()
    return steps / (time.perf_counter() - t)


if __name__ == "__main__":
    quick = "quick" in sys.argv
    print(f"JAX {jax.__version__} on {jax.devices()[0].platform}, policy update")
    sizes = [("cpu profile 256x2, batch 256", [256, 256], 256)]
    if not quick:
        sizes = [("paper 512x3, batch 1024", [512, 512, 512], 1024)] + sizes
    for name, hidden, batch in sizes:
        for obs, act in [(29, 8), (40, 5)]:
            rate = run(hidden, batch, 5 if batch >= 1024 else 40, obs, act)
            print(f"  {name:<32} obs {obs:>2}, action {act} {rate:7.2f} steps/s", flush=True)
    # scene's wide policy (512x3, batch 256)
    print(f"  {'wide 512x3, batch 256':<32} obs 40, action 5 {run([512, 512, 512], 256, 20, 40, 5):7.2f} steps/s")

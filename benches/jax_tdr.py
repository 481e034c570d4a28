"""The TDR update of gas-etl (paper §3.3) in JAX on CPU — the authors' framework — for a speed comparison with
`cargo bench --bench tdr_speed` on the same machine.

Same network (MLP, hidden layers Linear -> GELU(tanh) -> LayerNorm(eps 1e-6), 32-d head, ensemble of 2), same
loss (expectile value loss with min-target / mean-target advantage), Adam 3e-4 and Polyak 0.005 after every
step, jit-compiled as one update. Prints steps/s at the paper's size (512x3, batch 1024) and at the CPU
profile (256x2, batch 256).

    python3 -m venv /tmp/jaxvenv && /tmp/jaxvenv/bin/pip install "jax[cpu]" optax
    /tmp/jaxvenv/bin/python benches/jax_tdr.py
"""
import sys
import time

import jax
import jax.numpy as jnp
import optax


def init_mlp(key, sizes):
    params = []
    for din, dout in zip(sizes[:-1], sizes[1:]):
        key, k = jax.random.split(key)
        lim = (6.0 / (din + dout)) ** 0.5
        w = jax.random.uniform(k, (din, dout), minval=-lim, maxval=lim)
        params.append({"w": w, "b": jnp.zeros(dout), "g": jnp.ones(dout), "beta": jnp.zeros(dout)})
    return params


def mlp(params, x):
    for layer in params[:-1]:
        h = jax.nn.gelu(x @ layer["w"] + layer["b"], approximate=True)
        mu = h.mean(-1, keepdims=True)
        var = ((h - mu) ** 2).mean(-1, keepdims=True)
        x = (h - mu) / jnp.sqrt(var + 1e-6) * layer["g"] + layer["beta"]
    last = params[-1]
    return x @ last["w"] + last["b"]


def value(p, s, g):
    d2 = ((mlp(p, s) - mlp(p, g)) ** 2).sum(-1)
    return -jnp.sqrt(jnp.maximum(d2, 1e-6))


def run(hidden, batch, steps=20, obs_dim=2, gamma=0.99, tau=0.999):
    key = jax.random.PRNGKey(0)
    sizes = [obs_dim] + hidden + [32]
    keys = jax.random.split(key, 3)
    online = [init_mlp(keys[0], sizes), init_mlp(keys[1], sizes)]
    target = jax.tree_util.tree_map(lambda x: x, online)
    opt = optax.adam(3e-4, b1=0.9, b2=0.999, eps=1e-8)
    opt_state = opt.init(online)

    def loss_fn(online, target, s, s2, g, r, m):
        vn = jnp.stack([value(t, s2, g) for t in target])
        vc = jnp.stack([value(t, s, g) for t in target])
        adv = r + gamma * m * vn.min(0) - vc.mean(0)
        w = jnp.where(adv >= 0, tau, 1 - tau)
        total = 0.0
        for k, p in enumerate(online):
            q = r + gamma * m * vn[k]
            total = total + (w * (q - value(p, s, g)) ** 2).mean()
        return total

    @jax.jit
    def update(online, target, opt_state, s, s2, g, r, m):
        l, grads = jax.value_and_grad(loss_fn)(online, jax.lax.stop_gradient(target), s, s2, g, r, m)
        upd, opt_state = opt.update(grads, opt_state, online)
        online = optax.apply_updates(online, upd)
        target = jax.tree_util.tree_map(lambda a, b: 0.005 * a + 0.995 * b, online, target)
        return online, target, opt_state, l

    k1, k2, k3 = jax.random.split(key, 3)
    s = jax.random.normal(k1, (batch, obs_dim))
    s2 = s + 0.1
    g = jax.random.normal(k2, (batch, obs_dim))
    r = -jnp.ones(batch)
    m = jnp.ones(batch)
    for _ in range(3):
        online, target, opt_state, l = update(online, target, opt_state, s, s2, g, r, m)
    l.block_until_ready()
    t = time.perf_counter()
    for _ in range(steps):
        online, target, opt_state, l = update(online, target, opt_state, s, s2, g, r, m)
    l.block_until_ready()
    return steps / (time.perf_counter() - t)


if __name__ == "__main__":
    print(f"JAX {jax.__version__} on {jax.devices()[0].platform}")
    quick = "quick" in sys.argv
    cases = [("cpu profile 256x2, batch 256", [256, 256], 256)]
    if not quick:
        cases.insert(0, ("paper 512x3, batch 1024", [512, 512, 512], 1024))
    for name, hidden, batch in cases:
        print(f"  {name:<32} {run(hidden, batch, steps=10 if batch >= 1024 else 40):7.2f} steps/s")

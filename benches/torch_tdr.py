"""The TDR update of gas-etl (paper §3.3) in PyTorch on CPU, the twin of `benches/jax_tdr.py`, for a speed comparison
with `cargo bench --bench tdr_speed` on the same machine.

Same network (ensemble of 2 MLPs, hidden layers Linear -> GELU(tanh) -> LayerNorm(eps 1e-6), 32-d head,
Glorot-uniform weights, zero biases), same loss (expectile value loss, target nets over s' and s without
gradient, min over target members for the advantage, mean for the baseline), Adam 3e-4 and Polyak 0.005 after
every step. Each shape runs twice: f32, and bf16 autocast (`torch.autocast("cpu", dtype=torch.bfloat16)` around
the forward and loss; the embeddings are cast to f32 before the distance; master weights and Adam stay f32).
Plain eager mode, no torch.compile. Prints steps/s at the paper's size (512x3, batch 1024) and at the CPU
profile (256x2, batch 256); `quick` runs only the CPU profile.

    python3 -m venv /tmp/torchvenv && /tmp/torchvenv/bin/pip install torch numpy
    /tmp/torchvenv/bin/python benches/torch_tdr.py [quick]
"""
import contextlib
import sys
import time

import torch
import torch.nn.functional as F


def init_mlp(sizes):
    params = []
    for din, dout in zip(sizes[:-1], sizes[1:]):
        w = torch.empty(dout, din)
        torch.nn.init.xavier_uniform_(w)  # U(-lim, lim), lim = sqrt(6 / (din + dout))
        params += [w, torch.zeros(dout), torch.ones(dout), torch.zeros(dout)]  # w, b, LayerNorm gain and bias
    return params[:-2]  # the head has no LayerNorm


def mlp(params, x):
    n = len(params) // 4
    for i in range(n):
        w, b, g, beta = params[4 * i : 4 * i + 4]
        h = F.gelu(F.linear(x, w, b), approximate="tanh")
        x = F.layer_norm(h, (h.shape[-1],), g, beta, eps=1e-6)
    return F.linear(x, params[4 * n], params[4 * n + 1]).float()


def dist_value(a, b):
    d2 = ((a - b) ** 2).sum(-1)
    return -torch.sqrt(torch.clamp(d2, min=1e-6))


def run(hidden, batch, steps, bf16, obs_dim=2, gamma=0.99, tau=0.999):
    torch.manual_seed(0)
    sizes = [obs_dim] + hidden + [32]
    online = [[p.requires_grad_() for p in init_mlp(sizes)] for _ in range(2)]
    target = [[p.detach().clone() for p in member] for member in online]
    flat_online = [p for member in online for p in member]
    flat_target = [p for member in target for p in member]
    opt = torch.optim.Adam(flat_online, lr=3e-4, betas=(0.9, 0.999), eps=1e-8, foreach=True)

    s = torch.randn(batch, obs_dim)
    s2 = s + 0.1
    g = torch.randn(batch, obs_dim)
    r = -torch.ones(batch)
    m = torch.ones(batch)
    sg = torch.cat([s, g])  # one forward for psi(s) and psi(g): LayerNorm is per row, so this is exact
    s2sg = torch.cat([s2, s, g])  # target: psi(s'), psi(s), psi(g) in one forward

    def amp():
        return torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()

    def update():
        with amp():
            with torch.no_grad():
                vn, vc = [], []
                for t in target:
                    e2, e, eg = mlp(t, s2sg).split(batch)
                    vn.append(dist_value(e2, eg))
                    vc.append(dist_value(e, eg))
                vn = torch.stack(vn)
                vc = torch.stack(vc)
                adv = r + gamma * m * vn.min(0).values - vc.mean(0)
                w = torch.where(adv >= 0, tau, 1 - tau)
            total = 0.0
            for k, p in enumerate(online):
                q = r + gamma * m * vn[k]
                es, eg = mlp(p, sg).split(batch)
                total = total + (w * (q - dist_value(es, eg)) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(flat_target, flat_online, 0.005)  # target = 0.995 target + 0.005 online
        return total

    for _ in range(3):
        update()
    t = time.perf_counter()
    for _ in range(steps):
        loss = update()
    elapsed = time.perf_counter() - t
    assert torch.isfinite(loss).item()
    return steps / elapsed


if __name__ == "__main__":
    caps = getattr(torch.cpu, "get_capabilities", lambda: {})()
    amx = caps.get("amx_bf16", False) and caps.get("amx_tile", False)
    print(
        f"PyTorch {torch.__version__} on cpu, {torch.get_num_threads()} threads, "
        f"capability {torch.backends.cpu.get_cpu_capability()}, AMX bf16 {'yes' if amx else 'no'}"
    )
    quick = "quick" in sys.argv
    cases = [("cpu profile 256x2, batch 256", [256, 256], 256)]
    if not quick:
        cases.insert(0, ("paper 512x3, batch 1024", [512, 512, 512], 1024))
    for name, hidden, batch in cases:
        steps = 10 if batch >= 1024 else 40
        for bf16 in (False, True):
            label = f"{name}, {'bf16 autocast' if bf16 else 'f32'}"
            print(f"  {label:<44} {run(hidden, batch, steps, bf16):7.2f} steps/s", flush=True)

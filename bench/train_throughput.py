"""Training throughput: our native trainer against the same model, loss and batch in PyTorch (CPU).

Both run teacher-forced updates of `--batch` sequences x `--steps` transitions (one Adam step per
update) of the same architecture with the same losses: reconstruction of x and g, the two KL terms,
contact BCE, the consistency of g with the predicted joints and the FK joint consistency. Each
side uses the same number of threads. PyTorch gets its residual targets precomputed (outside its
timing); ours computes them inside every step, so the ratio is if anything conservative.

    pip install torch==2.13.0        # the CPU build on this machine's disk
    python bench/train_throughput.py [--size medium] [--variant grammar] [--threads 2]

Prints transitions per second for each and the ratio ours / PyTorch.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "python"))
import grammar  # noqa: E402
from grammar import _native, train  # noqa: E402
from grammar.mocap import convert_bvh  # noqa: E402

EXAMPLE = os.path.join(os.path.dirname(__file__), "..", "examples", "cmu_01_01_walk.bvh")


def transitions():
    cap = convert_bvh(EXAMPLE)
    s = _native.TransitionSet()
    s.add_clip(cap.clip, cap.contacts.astype(np.float64))
    return s


def torch_model(config, norm, torch):
    nn = torch.nn

    class Mlp(nn.Module):
        def __init__(self, inp, skip, hidden, depth, out):
            super().__init__()
            self.layers = nn.ModuleList()
            self.norms = nn.ModuleList()
            w = inp
            for _ in range(depth):
                self.layers.append(nn.Linear(w + skip, hidden))
                self.norms.append(nn.LayerNorm(hidden))
                w = hidden
            self.out = nn.Linear(w + skip, out)

        def forward(self, x, s=None):
            h = x
            for lin, ln in zip(self.layers, self.norms):
                h = torch.nn.functional.silu(ln(lin(h if s is None else torch.cat([h, s], 1))))
            return self.out(h if s is None else torch.cat([h, s], 1))

    c = config
    Lm, Lg = c["latent_motion"], c["latent_interaction"] if c["interaction"] else 0
    gi = c["interaction"]
    m = nn.Module()
    m.enc_m = Mlp(678, 0, c["hidden"], c["depth"], 2 * Lm)
    m.prior_m = Mlp(339, 0, c["hidden"], c["depth"], 2 * Lm)
    if gi:
        m.enc_g = Mlp(88, 0, c["interaction_hidden"], c["depth"], 2 * Lg)
        m.prior_g = Mlp(44, 0, c["interaction_hidden"], c["depth"], 2 * Lg)
    m.dec = Mlp(339 + (44 if gi else 0), Lm + Lg, c["decoder_hidden"], c["decoder_depth"], 207 + (44 if gi else 0) + 9)
    return m


def rodrigues(a, torch):
    theta = a.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    k = a / theta
    K = torch.zeros(a.shape[:-1] + (3, 3), dtype=a.dtype)
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 0] = -k[..., 2], k[..., 1], k[..., 2]
    K[..., 1, 2], K[..., 2, 0], K[..., 2, 1] = -k[..., 0], -k[..., 1], k[..., 0]
    s, c = torch.sin(theta)[..., None], torch.cos(theta)[..., None]
    return torch.eye(3) + s * K + (1 - c) * K @ K


def torch_loss(m, batch, norm, gi, torch):
    xp_raw, xn_raw = batch["x_prev"], batch["x_next"]
    xp = (xp_raw - norm["x_mean"]) / norm["x_std"]
    xn = (xn_raw - norm["x_mean"]) / norm["x_std"]
    qm, pm = m.enc_m(torch.cat([xp, xn], 1)), m.prior_m(xp)
    Lm = qm.shape[1] // 2
    kl = lambda q, p: 0.5 * (p[:, q.shape[1] // 2:] - q[:, q.shape[1] // 2:] + (q[:, q.shape[1] // 2:].exp() + (
        q[:, :q.shape[1] // 2] - p[:, :q.shape[1] // 2]) ** 2) / p[:, q.shape[1] // 2:].exp() - 1).sum(1).mean()
    loss = 0.01 * kl(qm, pm)
    z = qm[:, :Lm] + (0.5 * qm[:, Lm:]).exp() * torch.randn(len(xp), Lm)
    inp = xp
    if gi:
        gp = (batch["g_prev"] - norm["g_mean"]) / norm["g_std"]
        gn = (batch["g_next"] - norm["g_mean"]) / norm["g_std"]
        qg, pg = m.enc_g(torch.cat([gp, gn], 1)), m.prior_g(gp)
        Lg = qg.shape[1] // 2
        loss = loss + 0.01 * kl(qg, pg)
        z = torch.cat([z, qg[:, :Lg] + (0.5 * qg[:, Lg:]).exp() * torch.randn(len(xp), Lg)], 1)
        inp = torch.cat([xp, gp], 1)
    out = m.dec(inp, z)
    r = out[:, :207]
    loss = loss + ((r - batch["target_x"]) ** 2).sum(1).mean()
    logits = out[:, -9:]
    loss = loss + torch.nn.functional.binary_cross_entropy_with_logits(logits, batch["contacts"], reduction="sum") / len(xp)
    phys = r * norm["dx_std"] + norm["dx_mean"]
    B = len(xp)
    rots_prev = torch.cat([xp_raw[:, 6:15], xp_raw[:, 18:207]], 1).reshape(B, 22, 3, 3)
    aa = torch.cat([phys[:, 6:9], phys[:, 12:75]], 1).reshape(B, 22, 3)
    R = rodrigues(aa, torch) @ rots_prev
    trans = xp_raw[:, :3] + phys[:, :3]
    joints = (xp_raw[:, 207:273] + phys[:, 75:141]).reshape(B, 22, 3)
    jvel = (xp_raw[:, 273:] + phys[:, 141:]).reshape(B, 22, 3)
    off = batch["offsets"].reshape(B, 22, 3)
    G, p = [R[:, 0]], [trans]
    for j in range(1, 22):
        par = grammar.PARENTS[j]
        G.append(G[par] @ R[:, j])
        p.append(p[par] + (G[par] @ off[:, j, :, None])[..., 0])
    fk_scale = norm["dx_std"][75:141].mean()
    loss = loss + (((joints - torch.stack(p, 1)) / fk_scale) ** 2).sum((1, 2)).mean()
    if gi:
        rg = out[:, 207:251]
        loss = loss + ((rg - batch["target_g"]) ** 2).sum(1).mean()
        g_hat = batch["g_prev"] + rg * norm["dg_std"] + norm["dg_mean"]
        f = torch.stack([joints[..., 2], jvel[..., 2]], 2).reshape(B, 44)
        loss = loss + (((g_hat - f) / norm["dg_std"]) ** 2).sum(1).mean()
    return loss


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--size", default="medium", choices=tuple(train.SIZES))
    p.add_argument("--variant", default="grammar", choices=train.VARIANTS)
    p.add_argument("--batch", type=int, default=100, help="sequences per update")
    p.add_argument("--steps", type=int, default=10, help="transitions per sequence")
    p.add_argument("--updates", type=int, default=20)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    import torch
    torch.set_num_threads(a.threads)
    _native.set_num_threads(a.threads)
    torch.manual_seed(0)
    s = transitions()
    config = train.model_config(a.variant, a.size)
    model = _native.MotionModel.create(config, s, 1)
    trainer = _native.Trainer(model, s, s, dict(train.DEFAULTS, epochs=1, rollout_steps=a.steps,
                                                batch_sequences=a.batch, validation_transitions=10))
    starts = np.array(s.window_starts(a.steps))
    rng = np.random.default_rng(0)
    batches = [rng.choice(starts, a.batch) for _ in range(a.updates + 2)]

    def ours():
        for i, b in enumerate(batches):
            if i == 2:
                t = time.perf_counter()
            trainer.step(list(b), 0.0, 0.01, i)
        return (time.perf_counter() - t) / a.updates

    # PyTorch: same architecture, normalisation (from our model's file) and batches.
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        model.save(os.path.join(d, "m.grmw"))
        tensors = _native.read_weight_file(os.path.join(d, "m.grmw"))["tensors"]
    norm = {k[5:]: torch.from_numpy(v[:, 0].copy()) for k, v in tensors.items() if k.startswith("norm.")}
    tm = torch_model(config, norm, torch)
    opt = torch.optim.Adam(tm.parameters(), lr=1e-3)
    gi = config["interaction"]

    def tensors_of(b):
        out = []
        for k in range(a.steps):
            t = s.gather(list(b + k))
            d = {key: torch.from_numpy(v) for key, v in t.items()}
            d["target_x"] = (torch.from_numpy(_native.residual_targets(t["x_prev"], t["x_next"])) - norm["dx_mean"]) / norm["dx_std"]
            if gi:
                d["target_g"] = (d["g_next"] - d["g_prev"] - norm["dg_mean"]) / norm["dg_std"]
            out.append(d)
        return out

    torch_batches = [tensors_of(b) for b in batches]

    def theirs():
        for i, seq in enumerate(torch_batches):
            if i == 2:
                t = time.perf_counter()
            opt.zero_grad()
            loss = sum(torch_loss(tm, d, norm, gi, torch) for d in seq) / a.steps
            loss.backward()
            torch.nn.utils.clip_grad_norm_(tm.parameters(), 10.0)
            opt.step()
        return (time.perf_counter() - t) / a.updates

    n = a.batch * a.steps
    t_ours, t_torch = ours(), theirs()
    print(f"model: {model.description}, {model.parameter_count:,} parameters "
          f"(PyTorch: {sum(p.numel() for p in tm.parameters()):,})")
    print(f"batch: {a.batch} sequences x {a.steps} steps = {n} transitions per update, {a.threads} threads, "
          f"{a.updates} updates timed")
    print(f"ours    : {n / t_ours:10.0f} transitions/s  ({1000 * t_ours:.1f} ms per update)")
    print(f"PyTorch : {n / t_torch:10.0f} transitions/s  ({1000 * t_torch:.1f} ms per update, torch {torch.__version__})")
    print(f"ratio ours / PyTorch: {t_torch / t_ours:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Test-time fitting objective: our native RolloutObjective against the same objective in PyTorch (CPU).

`TorchObjective` is a PyTorch reimplementation of the fitter's objective, `RolloutObjective` in
native/src/fit.cpp: the decoder's autoregressive rollout from an initial state, re-canonicalised
every step and tracked in the world by a yaw and an origin, forward kinematics on the fitted bone
lengths, and the eight loss terms of `FitWeights`. It mirrors fit.cpp term by term, with the same
parameter layout (per window: 141 initial-state numbers, 21 bone lengths, then (T - 1) x
latent_size latents) and the same networks (read from the shipped weight file). The gradient is
torch autograd instead of fit.cpp's hand-written backward pass, so the comparison below is also an
independent check of that backward pass.

Precision follows the C++: the networks run in float32, and the states handed from one step to
the next are stored in float32 (nn::Matrix); the glue (rotations, re-canonicalisation, world
tracking, FK, loss terms) runs in float64. All windows go through one network call per step, as
in the C++. What differs, with the same mathematics:
  * FK, the world tracking and the loss terms run once over all frames after the rollout loop
    (they do not feed the recurrence); fit.cpp does them frame by frame inside it. A per-frame
    Python loop would only time the interpreter.
  * the world tracking is a cumulative sum: theta_t = sum psi, origin_t = sum rot_z(theta_{s-1}) o_s.
  * `batch_prior=True` also hoists the dual prior's networks out of the loop (one call over all
    steps). The default, False, runs them per step like fit.cpp.

    PYTHONPATH=python python3 bench/fit_speed_torch.py            # timings, T = 90, B = 1 and 8
    PYTHONPATH=python python3 bench/fit_speed_torch.py --check    # values, terms, gradients vs native

    from fit_speed_torch import TorchObjective, time_evaluations
    obj = TorchObjective("models/grammar.grmw", prior, windows)   # windows: B arrays T x 22 x 3
    value, gradient = obj.evaluate(params)                          # params as RolloutObjective's
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "python"))
from grammar import _native  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")

# ---- layouts (state.h, model.cpp, fit.h) ----

NUM_JOINTS = 22
PARENTS = list(_native.PARENTS)              # parents precede children
CONTACT_JOINTS = list(_native.CONTACT_JOINTS)  # pelvis, knees, ankles, toes, wrists
# Contact heights (motion.h ContactOptions, fit.cpp contact_height()): pelvis 0.20 m, toes 0.06 m, others 0.08 m.
CONTACT_HEIGHTS = [0.20 if j == 0 else 0.06 if j in (10, 11) else 0.08 for j in CONTACT_JOINTS]

# Motion state x (339): trans 3, trans velocity 3, root matrix 9 (row-major), angular velocity 3,
# 21 local matrices 189, joints 66, joint velocities 66.
X_TRANS, X_VEL, X_ROOT, X_ANGVEL, X_LOCALS, X_JOINTS, X_JOINTVEL, X_SIZE = 0, 3, 6, 15, 18, 207, 273, 339
G_SIZE = 2 * NUM_JOINTS  # [height, vertical velocity] per joint, interleaved
# Decoder residual (207): trans 3, velocity 3, root axis-angle 3, angular velocity 3, 21 axis-angles 63,
# joints 66, joint velocities 66. Additive parts as (x index, residual index, count) — model.cpp kAdditive.
R_SIZE = 207
ADDITIVE = [(0, 0, 3), (3, 3, 3), (15, 9, 3), (207, 75, 66), (273, 141, 66)]
NUM_CONTACTS = 9
# Parameters per window (fit.h RolloutObjective).
STATE_PARAMETERS, BONE_PARAMETERS = 141, 21
LOG_2PI = 1.8378770664093453

# FitWeights defaults (fit.h).
DEFAULT_WEIGHTS = dict(data=1.0, motion_prior=1e-3, initial_prior=1e-3, joint_consistency=1.0, bone_length=10.0,
                       contact_velocity=1.0, contact_height=1.0, prior_consistency=1.0)
TERMS = list(DEFAULT_WEIGHTS)

SMALL_ANGLE = 1e-4  # rotation.cpp kSmallAngle: below it, Taylor series


# ---- rotations (rotation.cpp), float64 ----

def hat(w: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) with hat(a) b = a x b."""
    x, y, z = w.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], -1).reshape(*w.shape[:-1], 3, 3)


def exp_so3(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula, (..., 3) -> (..., 3, 3); the Taylor branch keeps gradients finite at 0."""
    t2 = (w * w).sum(-1)
    small = t2 < SMALL_ANGLE * SMALL_ANGLE
    t = torch.sqrt(torch.where(small, torch.ones_like(t2), t2))  # safe where small
    sinc = torch.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, torch.sin(t) / t)
    s = torch.sin(0.5 * t)
    cosc = torch.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 2.0 * s * s / (t * t))
    K = hat(w)
    eye = torch.eye(3, dtype=w.dtype).expand_as(K)
    return eye + sinc[..., None, None] * K + cosc[..., None, None] * (K @ K)


def rot_z(a: torch.Tensor) -> torch.Tensor:
    """Rotation about z by a, (...) -> (..., 3, 3)."""
    c, s = torch.cos(a), torch.sin(a)
    o, i = torch.zeros_like(a), torch.ones_like(a)
    return torch.stack([c, -s, o, s, c, o, o, o, i], -1).reshape(*a.shape, 3, 3)


def forward_kinematics(trans: torch.Tensor, locals_: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """skeleton.cpp forward_kinematics with rotation matrices: trans (..., 3), locals (..., 22, 3, 3)
    (not necessarily orthonormal: decoded matrices are used as they are), offsets (..., 21, 3) of
    joints 1..21; returns joint positions (..., 22, 3)."""
    G = [locals_[..., 0, :, :]]
    P = [trans]
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        P.append(P[p] + (G[p] @ offsets[..., j - 1, :, None])[..., 0])
        G.append(G[p] @ locals_[..., j, :, :])
    return torch.stack(P, -2)


def canonicalize(xh: torch.Tensor):
    """fit.cpp canonicalize: a state (B, 339, float64) in the previous frame into its own canonical
    frame. Returns (x, psi, origin): the rotated state, its yaw psi and origin (x, y, 0) in the old frame."""
    B = xh.shape[0]
    R = xh[:, X_ROOT:X_ROOT + 9].reshape(B, 3, 3)
    psi = torch.atan2(-R[:, 0, 1], R[:, 1, 1])  # state.cpp canonical_frame: the body's y axis to +y
    origin = torch.stack([xh[:, 0], xh[:, 1], torch.zeros_like(psi)], -1)
    Yt = rot_z(-psi)

    def vectors(v):  # (B, n*3) rotated by Yt
        return (v.reshape(B, -1, 3) @ Yt.transpose(1, 2)).reshape(B, -1)

    def points(v):
        return ((v.reshape(B, -1, 3) - origin[:, None]) @ Yt.transpose(1, 2)).reshape(B, -1)

    x = torch.cat([points(xh[:, X_TRANS:X_VEL]), vectors(xh[:, X_VEL:X_ROOT]), (Yt @ R).reshape(B, 9),
                   vectors(xh[:, X_ANGVEL:X_LOCALS]), xh[:, X_LOCALS:X_JOINTS], points(xh[:, X_JOINTS:X_JOINTVEL]),
                   vectors(xh[:, X_JOINTVEL:X_SIZE])], 1)
    return x, psi, origin


# ---- the networks (nn.cpp Mlp, model.cpp MotionModel), float32, one sample per row ----

class Mlp:
    """h_0 = x; h_{i+1} = silu(layernorm(W_i [h_i; s] + b_i)); y = W_out [h_depth; s] + b_out.
    The skip input s (the decoder's latent) is concatenated to the input of every dense layer,
    the output layer included. Parameter names as nn::Mlp: NAME.layerI.{weight,bias},
    NAME.normI.{gain,bias}, NAME.out.{weight,bias}; biases and gains are stored as columns."""

    def __init__(self, tensors: dict, name: str):
        t = lambda k: torch.from_numpy(np.ascontiguousarray(tensors[k], dtype=np.float32))  # noqa: E731
        self.layers = []
        i = 0
        while f"{name}.layer{i}.weight" in tensors:
            self.layers.append((t(f"{name}.layer{i}.weight"), t(f"{name}.layer{i}.bias")[:, 0],
                                t(f"{name}.norm{i}.gain")[:, 0], t(f"{name}.norm{i}.bias")[:, 0]))
            i += 1
        self.out = (t(f"{name}.out.weight"), t(f"{name}.out.bias")[:, 0])

    def __call__(self, x: torch.Tensor, skip: torch.Tensor | None = None) -> torch.Tensor:
        h = x
        for W, b, gain, beta in self.layers:
            a = F.linear(h if skip is None else torch.cat([h, skip], 1), W, b)
            h = F.silu(F.layer_norm(a, (a.shape[1],), gain, beta, eps=1e-5))  # nn.h LayerNorm::kEpsilon
        W, b = self.out
        return F.linear(h if skip is None else torch.cat([h, skip], 1), W, b)


class Model:
    """The parts of MotionModel the fitter uses: the two conditional priors and the decoder."""

    def __init__(self, path: str):
        f = _native.read_weight_file(path)
        if f["kind"] != "grammar-motion-model":
            raise ValueError(f"{path}: not a motion model (kind {f['kind']!r})")
        meta, T = f["metadata"], f["tensors"]
        self.interaction = meta["interaction"] == "1"
        self.latent_motion = int(meta["latent_motion"])
        self.latent_interaction = int(meta["latent_interaction"]) if self.interaction else 0
        self.latent_size = self.latent_motion + self.latent_interaction
        v = lambda k: torch.from_numpy(np.ascontiguousarray(T[k][:, 0], dtype=np.float32))  # noqa: E731
        self.x_mean, self.x_std, self.dx_mean, self.dx_std = (v(f"norm.{k}") for k in ("x_mean", "x_std", "dx_mean", "dx_std"))
        self.motion_prior = Mlp(T, "motion_prior")
        self.decoder = Mlp(T, "decoder")
        if self.interaction:
            self.g_mean, self.g_std, self.dg_mean, self.dg_std = (v(f"norm.{k}") for k in ("g_mean", "g_std", "dg_mean", "dg_std"))
            self.interaction_prior = Mlp(T, "interaction_prior")

    def prior_nll(self, z: torch.Tensor, x_prev: torch.Tensor, g_prev: torch.Tensor | None) -> torch.Tensor:
        """model.cpp prior_nll: -log N(z | prior(x_prev, g_prev)) per row, both branches summed (float32)."""
        def branch(out, zp, L):
            mean, log_var = out[:, :L], out[:, L:]
            d = zp - mean
            return (0.5 * (d * d * torch.exp(-log_var) + log_var + LOG_2PI)).sum(1)
        Lm = self.latent_motion
        nll = branch(self.motion_prior((x_prev - self.x_mean) / self.x_std), z[:, :Lm], Lm)
        if self.interaction:
            nll = nll + branch(self.interaction_prior((g_prev - self.g_mean) / self.g_std), z[:, Lm:],
                               self.latent_interaction)
        return nll

    def decode(self, z: torch.Tensor, x_prev: torch.Tensor, g_prev: torch.Tensor | None):
        """model.cpp decode: (x_hat 339, g_hat 44 or None, contact logits 9), all float32, x_hat in
        x_prev's frame. Rotation residuals left-multiply: R = exp(a) R_prev, the product in float64
        as apply_residuals does; the rest is added in float32."""
        B = x_prev.shape[0]
        inp = (x_prev - self.x_mean) / self.x_std
        if self.interaction:
            inp = torch.cat([inp, (g_prev - self.g_mean) / self.g_std], 1)
        out = self.decoder(inp, z)
        r = out[:, :R_SIZE] * self.dx_std + self.dx_mean  # physical residuals
        a = torch.cat([r[:, 6:9], r[:, 12:75]], 1).reshape(B, NUM_JOINTS, 3)
        P = torch.cat([x_prev[:, X_ROOT:X_ANGVEL], x_prev[:, X_LOCALS:X_JOINTS]], 1).reshape(B, NUM_JOINTS, 3, 3)
        rot = (exp_so3(a.double()) @ P.double()).float().reshape(B, NUM_JOINTS * 9)
        add = {xi: x_prev[:, xi:xi + n] + r[:, ri:ri + n] for xi, ri, n in ADDITIVE}
        x_hat = torch.cat([add[0], add[3], rot[:, :9], add[15], rot[:, 9:], add[207], add[273]], 1)
        g_hat = None
        if self.interaction:
            g_hat = g_prev + (out[:, R_SIZE:R_SIZE + G_SIZE] * self.dg_std + self.dg_mean)
        return x_hat, g_hat, out[:, -NUM_CONTACTS:]


# ---- the objective ----

class TorchObjective:
    """fit.cpp RolloutObjective in PyTorch: evaluate(params) -> (value, gradient by autograd).

    weight_path: a motion model weight file (models/grammar.grmw or models/humor.grmw).
    prior: a grammar._native.PosePrior; its rest pose (bone_directions) is used, and its Gaussian
      mixture is read from prior_path (the same file PosePrior.load read).
    windows: B arrays T x 22 x 3 of observed joints, NaN where missing, ground z = 0.
    weights: FitWeights fields to override (dict). threads: torch.set_num_threads if given.
    batch_prior: run the dual prior once over all steps after the loop instead of per step.
    """

    def __init__(self, weight_path, prior, windows, weights=None, threads=None, *,
                 prior_path=os.path.join(ROOT, "models", "pose_prior.grmw"), batch_prior=False):
        if threads is not None:
            torch.set_num_threads(threads)
        self.model = Model(weight_path)
        unknown = set(weights or {}) - set(DEFAULT_WEIGHTS)
        if unknown:
            raise ValueError(f"unknown fit weights {sorted(unknown)}")
        self.weights = {**DEFAULT_WEIGHTS, **(weights or {})}
        self.batch_prior = batch_prior
        obs = np.stack([np.asarray(w, dtype=np.float64).reshape(-1, NUM_JOINTS, 3) for w in windows])  # B T 22 3
        if obs.shape[1] < 2:
            raise ValueError("windows need at least 2 frames")
        self.B, self.T = obs.shape[:2]
        # fit.cpp tests only a joint's x coordinate for NaN.
        self.mask = torch.from_numpy(~np.isnan(obs[..., 0])).transpose(0, 1).double()   # T B 22
        self.obs = torch.from_numpy(np.where(np.isnan(obs[..., :1]), 0.0, obs)).transpose(0, 1)  # T B 22 3
        self.directions = torch.from_numpy(np.asarray(prior.bone_directions, dtype=np.float64)[1:])  # 21 x 3
        g = _native.read_weight_file(prior_path)["tensors"]
        K = g["means"].shape[0]
        self.gmm_means = torch.from_numpy(g["means"].astype(np.float64))                        # K 63
        self.gmm_chol = torch.from_numpy(g["precision_cholesky"].astype(np.float64)).reshape(K, 63, 63)  # L_k
        self.gmm_log_norm = torch.from_numpy(g["log_norm"][:, 0].astype(np.float64))            # K
        self.contact_heights = torch.tensor(CONTACT_HEIGHTS, dtype=torch.float64)
        self.bone_parents = torch.tensor(PARENTS[1:])
        self.terms: dict[str, float] = {}

    @property
    def latent_size(self) -> int:
        return self.model.latent_size

    @property
    def parameters_per_window(self) -> int:
        return STATE_PARAMETERS + BONE_PARAMETERS + (self.T - 1) * self.latent_size

    @property
    def num_parameters(self) -> int:
        return self.B * self.parameters_per_window

    def pose_prior_cost(self, body: torch.Tensor) -> torch.Tensor:
        """pose_prior.cpp cost: min_k log_norm_k + 0.5 |L_k^T (x - mu_k)|^2 per row of body (B, 63)."""
        d = body[:, None, :] - self.gmm_means                       # B K 63
        r = torch.einsum("kij,bki->bkj", self.gmm_chol, d)          # L_k^T d
        return (self.gmm_log_norm + 0.5 * (r * r).sum(-1)).min(1).values

    def loss(self, params: torch.Tensor, frames: int = 0):
        """The weighted loss over the first `frames` frames (all when <= 0) and the unweighted terms
        (tensors), from params (B, parameters_per_window) float64."""
        m = self.model
        gi = m.interaction
        B, T, L = self.B, self.T if frames <= 0 else min(frames, self.T), m.latent_size
        init = params[:, :STATE_PARAMETERS]
        lengths = params[:, STATE_PARAMETERS:STATE_PARAMETERS + BONE_PARAMETERS]          # B 21
        z = params[:, STATE_PARAMETERS + BONE_PARAMETERS:].reshape(B, self.T - 1, L)[:, :T - 1].float()
        offsets = self.directions * lengths[..., None]                                     # B 21 3

        # Step 0: the initial state from its parameters, in the world (fit.cpp forward, step 0).
        trans0, vel0, angvel0 = init[:, 0:3], init[:, 69:72], init[:, 72:75]
        rot0 = exp_so3(init[:, 3:69].reshape(B, NUM_JOINTS, 3))                            # B 22 3 3
        jvel0 = init[:, 75:141].reshape(B, NUM_JOINTS, 3)
        fk0 = forward_kinematics(trans0, rot0, offsets)                                    # B 22 3
        xh0 = torch.cat([trans0, vel0, rot0[:, 0].reshape(B, 9), angvel0, rot0[:, 1:].reshape(B, 189),
                         fk0.reshape(B, 66), jvel0.reshape(B, 66)], 1)
        x0, psi0, origin0 = canonicalize(xh0)
        g0 = torch.stack([fk0[..., 2], jvel0[..., 2]], -1).reshape(B, G_SIZE)

        # Steps 1 .. T-1: the decoder rolled out, all windows in one network call per step. The
        # state handed to the next step is float32, as fit.cpp's Step::x and Step::g.
        x, g = x0.float(), g0.float() if gi else None
        x_hats, g_hats, logits, psis, origins, nlls, x_prevs, g_prevs = [], [], [], [psi0], [origin0], [], [], []
        for t in range(1, T):
            zt = z[:, t - 1]
            if self.batch_prior:
                x_prevs.append(x)
                g_prevs.append(g)
            else:
                nlls.append(m.prior_nll(zt, x, g))
            x_hat, g_hat, logit = m.decode(zt, x, g)
            xc, psi, origin = canonicalize(x_hat.double())
            x_hats.append(x_hat)
            g_hats.append(g_hat)
            logits.append(logit)
            psis.append(psi)
            origins.append(origin)
            x, g = xc.float(), g_hat

        terms = {}
        terms["initial_prior"] = self.pose_prior_cost(init[:, 6:69]).sum()
        data0 = (self.mask[0][..., None] * (fk0 - self.obs[0]) ** 2).sum()
        if T == 1:
            zero = params.new_zeros(())
            terms.update(data=data0, **{k: zero for k in TERMS if k not in ("data", "initial_prior")})
            return self._total(terms, gi), terms

        if self.batch_prior:
            nll = m.prior_nll(z.transpose(0, 1).reshape(-1, L), torch.cat(x_prevs), torch.cat(g_prevs) if gi else None)
        else:
            nll = torch.cat(nlls)
        terms["motion_prior"] = nll.double().sum()

        # World tracking: the frame of step t is theta_t = theta_{t-1} + psi_t, origin_t =
        # origin_{t-1} + rot_z(theta_{t-1}) o_t; step t's joints live in the frame of step t - 1.
        psi = torch.stack(psis)                                                            # T B
        theta_prev = torch.cat([torch.zeros_like(psi[:1]), torch.cumsum(psi, 0)[:-1]])      # theta_{t-1}
        moved = (rot_z(theta_prev) @ torch.stack(origins)[..., None])[..., 0]              # T B 3
        origin_prev = torch.cat([torch.zeros_like(moved[:1]), torch.cumsum(moved, 0)[:-1]])

        # FK of the decoded rotations (the matrices as decoded) in the previous step's frame.
        xh = torch.stack(x_hats).double()                                                  # T-1 B 339
        locals_ = torch.cat([xh[..., X_ROOT:X_ANGVEL], xh[..., X_LOCALS:X_JOINTS]], -1).reshape(T - 1, B, NUM_JOINTS, 3, 3)
        fk = forward_kinematics(xh[..., X_TRANS:X_VEL], locals_, offsets)                  # T-1 B 22 3
        world = torch.cat([fk0[None], fk @ rot_z(theta_prev[1:]).transpose(-1, -2) + origin_prev[1:, :, None]])  # T B 22 3

        terms["data"] = (self.mask[:T][..., None] * (world - self.obs[:T]) ** 2).sum()
        dec = xh[..., X_JOINTS:X_JOINTVEL].reshape(T - 1, B, NUM_JOINTS, 3)                # decoded joints
        terms["joint_consistency"] = ((dec - fk) ** 2).sum()
        bone = torch.linalg.vector_norm(dec[..., 1:, :] - dec[..., self.bone_parents, :], dim=-1)
        terms["bone_length"] = ((bone - lengths) ** 2).sum()
        if gi:
            gh = torch.stack(g_hats).double().reshape(T - 1, B, NUM_JOINTS, 2)
            vz = xh[..., X_JOINTVEL:X_SIZE].reshape(T - 1, B, NUM_JOINTS, 3)[..., 2]
            terms["prior_consistency"] = ((gh[..., 0] - dec[..., 2]) ** 2 + (gh[..., 1] - vz) ** 2).sum()
        else:
            terms["prior_consistency"] = params.new_zeros(())
        pc = torch.sigmoid(torch.stack(logits)).double()                                   # T-1 B 9 (float32 sigmoid)
        cw = world[:, :, CONTACT_JOINTS]                                                   # T B 9 3
        terms["contact_velocity"] = (pc * ((cw[1:] - cw[:-1]) ** 2).sum(-1)).sum()
        h = cw[1:, ..., 2]
        above, below = torch.clamp(h - self.contact_heights, min=0.0), torch.clamp(h, max=0.0)
        terms["contact_height"] = (pc * (above * above + below * below)).sum()
        return self._total(terms, gi), terms

    def _total(self, terms, gi):
        return sum(self.weights[k] * terms[k] for k in TERMS if gi or k != "prior_consistency")

    def evaluate(self, params: np.ndarray, frames: int = 0):
        """(value, gradient) for RolloutObjective's parameter vector (num_parameters float64);
        self.terms receives the unweighted terms and the total, as RolloutObjective.terms."""
        p = torch.tensor(np.asarray(params, dtype=np.float64).reshape(self.B, -1), requires_grad=True)
        total, terms = self.loss(p, frames)
        total.backward()
        self.terms = {k: float(v.detach()) for k, v in terms.items()} | {"total": float(total.detach())}
        return float(total.detach()), p.grad.numpy().reshape(-1).copy()


# ---- benchmark helpers ----

def time_evaluations(objective, params, repeats: int) -> float:
    """Seconds per evaluate(params) (value and gradient) of either objective, after one warm-up call."""
    objective.evaluate(params)
    start = time.perf_counter()
    for _ in range(repeats):
        objective.evaluate(params)
    return (time.perf_counter() - start) / repeats


def test_windows(count: int, frames: int = 90, noise: float = 0.04, seed: int = 0):
    """`count` noisy observation windows (frames x 22 x 3) from distinct test-split clips of the
    data set, and the initialiser's clips for them."""
    from grammar import dataset
    d = dataset.read(os.path.join(ROOT, "build", "data", "motion_v1.grmd"))
    prior = _native.PosePrior.load(os.path.join(ROOT, "models", "pose_prior.grmw"))
    rng = np.random.default_rng(seed)
    windows, inits = [], []
    for i, c in enumerate(d.clips):
        if len(windows) == count:
            break
        if c.split != "test" or c.frames < frames:
            continue
        obs = d.clip_arrays(i)["joints"][:frames].astype(np.float64) + rng.normal(0.0, noise, (frames, NUM_JOINTS, 3))
        windows.append(obs)
        inits.append(_native.fit_initial(obs, 30.0, prior)["clip"])
    return prior, windows, inits


def native_objective(model_path, prior, windows, weights=None):
    model = _native.MotionModel.load(model_path)
    return _native.RolloutObjective(model, prior, windows, weights or {})


def check(model_names=("grammar", "humor"), batches=(1, 4), frames=90):
    """Prints the native and torch values, terms and gradients side by side."""
    prior, windows, inits = test_windows(max(batches), frames)
    worst = 0.0
    for name in model_names:
        path = os.path.join(ROOT, "models", f"{name}.grmw")
        for B in batches:
            native = native_objective(path, prior, windows[:B])
            params = native.initial_parameters(inits[:B])
            v, g = native.evaluate(params)
            ours = TorchObjective(path, prior, windows[:B])
            tv, tg = ours.evaluate(params)
            print(f"\n{name}, B = {B}, T = {frames}: {params.size} parameters")
            print(f"  {'term':18s} {'native':>16s} {'torch':>16s} {'rel. diff':>10s}")
            for k in TERMS + ["total"]:
                a, b = native.terms[k], ours.terms[k]
                print(f"  {k:18s} {a:16.8g} {b:16.8g} {abs(a - b) / max(abs(a), 1e-30):10.2e}")
            rel_v = abs(v - tv) / abs(v)
            rel_g = np.linalg.norm(g - tg) / np.linalg.norm(g)
            print(f"  value rel. diff {rel_v:.2e}; gradient rel. norm diff {rel_g:.2e} (|g| = {np.linalg.norm(g):.6g})")
            P = ours.parameters_per_window
            blocks = {"trans": slice(0, 3), "root": slice(3, 6), "body": slice(6, 69), "trans vel": slice(69, 72),
                      "ang vel": slice(72, 75), "joint vel": slice(75, 141), "bones": slice(141, 162),
                      "latents": slice(162, P)}
            gw, tw = g.reshape(B, P), tg.reshape(B, P)
            for k, s in blocks.items():
                n = np.linalg.norm(gw[:, s])
                print(f"    {k:10s} |g| {n:12.6g}  rel. diff {np.linalg.norm(gw[:, s] - tw[:, s]) / max(n, 1e-30):.2e}")
            worst = max(worst, rel_v, rel_g)
    return worst


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare values, terms and gradients with the native objective")
    ap.add_argument("--model", default="grammar", choices=["grammar", "humor"])
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--repeats", type=int, default=5, help="evaluations per timing round")
    ap.add_argument("--rounds", type=int, default=3, help="timing rounds, interleaved; the fastest round counts")
    ap.add_argument("--threads", type=int, default=2,
                    help="torch threads (torch.set_num_threads also sets the native module's OpenMP threads: "
                         "one runtime serves both)")
    ap.add_argument("--native-threads", type=int, default=0, help="then grammar._native.set_num_threads, if > 0")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.native_threads > 0:
        _native.set_num_threads(args.native_threads)
    if args.check:
        check()
        return
    path = os.path.join(ROOT, "models", f"{args.model}.grmw")
    prior, windows, inits = test_windows(max(args.batches), args.frames)
    # Both sides share one OpenMP runtime here (torch's libgomp, loaded first, also serves the
    # native module). On a machine with other load, spinning OpenMP threads can slow either side
    # by 10x or more: check the load average, or compare with --threads 1 --native-threads 1.
    print(f"{args.model}, T = {args.frames}; native threads {_native.num_threads()}, torch threads "
          f"{torch.get_num_threads()}; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(f"{'B':>3s} {'native s/eval':>14s} {'torch s/eval':>13s} {'torch/native':>13s} "
          f"{'torch, batched prior':>21s} {'its ratio':>10s}")
    for B in args.batches:
        native = native_objective(path, prior, windows[:B])
        params = native.initial_parameters(inits[:B])
        sides = [native, TorchObjective(path, prior, windows[:B]),
                 TorchObjective(path, prior, windows[:B], batch_prior=True)]
        best = [math.inf] * len(sides)
        for _ in range(args.rounds):
            for k, side in enumerate(sides):
                best[k] = min(best[k], time_evaluations(side, params, args.repeats))
        tn, tt, tb = best
        print(f"{B:3d} {tn:14.4f} {tt:13.4f} {tt / tn:13.1f} {tb:21.4f} {tb / tn:10.1f}")


if __name__ == "__main__":
    main()

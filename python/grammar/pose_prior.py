"""Gaussian-mixture pose prior over the 21 local body-joint rotations (axis-angle, joints 1..21):
EM fitting (numpy only), exact NLL, the `grammar-pose-prior` weight file and its CLI.

Weight file (kind "grammar-pose-prior"), tensors as float32, in this order, for K components of
dimension D (63 for the shipped prior):

    weights             K x 1        mixture weights w_k (sum 1)
    means               K x D        mu_k
    precision_cholesky  (K*D) x D    rows k*D .. k*D+D-1 hold L_k, LOWER triangular,
                                     L_k @ L_k.T == inverse(covariance_k)
    log_norm            K x 1        -log(w_k) - sum(log(diag(L_k))) + 0.5*D*log(2*pi)

so that component k's weighted negative log density is log_norm_k + 0.5*||L_k.T @ (x - mu_k)||^2;
the exact NLL is -log(sum_k exp(-that)) and the fitter uses the min over k (SMPLify's approximation).
Metadata (strings): components, dim, frames, seed, iterations, converged, reg, data, commit, plus
the caller's entries.

    python -m grammar.pose_prior --data build/data/motion_v1.grmd --out models/pose_prior.grmw \
        [--components 8] [--seed 0] [--max-frames 100000] [--iterations 100]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time

import numpy as np

KIND = "grammar-pose-prior"
_LOG_2PI = math.log(2.0 * math.pi)
_TENSORS = ("weights", "means", "precision_cholesky", "log_norm")


# ----------------------------------------------------------------------------------------- maths
def _check_data(x, name="rotations") -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array (frames x dimension), got shape {x.shape}")
    if x.shape[1] < 1:
        raise ValueError(f"{name} has no columns (shape {x.shape})")
    if not np.all(np.isfinite(x)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(x), axis=1)))
        raise ValueError(f"{name} holds NaN or infinite values ({bad} of {len(x)} rows)")
    return x


def _precision_cholesky(cov: np.ndarray) -> np.ndarray:
    """Lower-triangular L with L @ L.T == inverse(cov), without forming the inverse explicitly.

    With J the exchange (reversal) matrix, J cov J = M M^T (M lower); then cov^-1 = J M^-T M^-1 J =
    L L^T for L = J M^-T J, which is lower triangular because M^-T is upper."""
    d = cov.shape[0]
    try:
        m = np.linalg.cholesky(cov[::-1, ::-1])
    except np.linalg.LinAlgError as e:
        raise ValueError(f"covariance is not positive definite ({e}); increase reg") from e
    m_inv = np.tril(np.linalg.solve(m, np.eye(d)))  # exactly lower: drop the solver's round-off above
    return np.ascontiguousarray(m_inv.T[::-1, ::-1])


def _components(gmm: dict):
    w = np.asarray(gmm["weights"], np.float64).reshape(-1)
    mu = np.asarray(gmm["means"], np.float64)
    cov = np.asarray(gmm["covariances"], np.float64)
    k = len(w)
    if mu.ndim != 2 or mu.shape[0] != k or cov.shape != (k, mu.shape[1], mu.shape[1]):
        raise ValueError(f"inconsistent mixture: weights {w.shape}, means {mu.shape}, covariances {cov.shape}")
    return w, mu, cov


def _weighted_log_density(x: np.ndarray, w, mu, prec_chol) -> np.ndarray:
    """N x K: log(w_k) + log N(x | mu_k, Sigma_k), Sigma_k^-1 = L_k L_k^T."""
    n, d = x.shape
    out = np.empty((n, len(w)))
    with np.errstate(divide="ignore"):
        log_w = np.log(w)
    for k in range(len(w)):
        z = (x - mu[k]) @ prec_chol[k]  # rows are (L_k^T (x - mu_k))^T
        out[:, k] = (log_w[k] + np.sum(np.log(np.diag(prec_chol[k]))) - 0.5 * d * _LOG_2PI
                     - 0.5 * np.einsum("ij,ij->i", z, z))
    return out


def _logsumexp(a: np.ndarray) -> np.ndarray:
    m = np.max(a, axis=1, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    return (m + np.log(np.sum(np.exp(a - m), axis=1, keepdims=True)))[:, 0]


def _kmeans_pp(x: np.ndarray, k: int, rng: np.random.Generator, lloyd_steps: int = 10) -> np.ndarray:
    """k-means++ seeding followed by a few Lloyd steps; returns the hard labels (N,)."""
    n = len(x)
    sq = np.einsum("ij,ij->i", x, x)
    centres = np.empty((k, x.shape[1]))
    centres[0] = x[rng.integers(n)]
    d2 = np.maximum(sq - 2.0 * x @ centres[0] + centres[0] @ centres[0], 0.0)
    for c in range(1, k):
        total = d2.sum()
        i = rng.integers(n) if not total > 0 else rng.choice(n, p=d2 / total)
        centres[c] = x[i]
        d2 = np.minimum(d2, np.maximum(sq - 2.0 * x @ centres[c] + centres[c] @ centres[c], 0.0))
    labels = None
    for _ in range(lloyd_steps):
        dist = sq[:, None] - 2.0 * x @ centres.T + np.einsum("ij,ij->i", centres, centres)[None, :]
        new = np.argmin(dist, axis=1)
        if labels is not None and np.array_equal(new, labels):
            break
        labels = new
        for c in range(k):
            members = labels == c
            if members.any():
                centres[c] = x[members].mean(axis=0)
    dist = sq[:, None] - 2.0 * x @ centres.T + np.einsum("ij,ij->i", centres, centres)[None, :]
    return np.argmin(dist, axis=1)


def _m_step(x, resp, reg, previous=None):
    n, d = x.shape
    nk = resp.sum(axis=0)
    k = resp.shape[1]
    means = np.empty((k, d))
    covs = np.empty((k, d, d))
    global_cov = None
    for c in range(k):
        if nk[c] < 1e-8 * n or nk[c] < 1e-10:  # a collapsed component keeps what it had
            if previous is not None:
                means[c], covs[c] = previous[1][c], previous[2][c]
            else:
                if global_cov is None:
                    global_cov = np.cov(x.T, bias=True).reshape(d, d) + reg * np.eye(d)
                means[c], covs[c] = x.mean(axis=0), global_cov
            continue
        means[c] = resp[:, c] @ x / nk[c]
        diff = x - means[c]
        covs[c] = (resp[:, c, None] * diff).T @ diff / nk[c]
        covs[c] = 0.5 * (covs[c] + covs[c].T)
        covs[c].flat[:: d + 1] += reg
    weights = np.maximum(nk, np.finfo(np.float64).tiny)
    return weights / weights.sum(), means, covs


def fit(rotations, components: int = 8, iterations: int = 100, seed: int = 0, reg: float = 1e-4,
        tol: float = 1e-6) -> dict:
    """Fits a K-component full-covariance Gaussian mixture to the rows of `rotations` (N x D) by EM.

    Initialisation: k-means++ seeding (np.random.default_rng(seed)) and up to 10 Lloyd steps, then
    weights, means and covariances from those hard labels. `reg` is added to every covariance
    diagonal; EM stops after `iterations` steps or when the mean log-likelihood per row improves by
    less than `tol`. Deterministic for a seed. Returns dict(weights (K,), means (K, D), covariances
    (K, D, D)) plus iterations (EM steps run), converged, log_likelihood (mean per row, of the
    returned parameters), frames, seed and reg."""
    x = _check_data(rotations)
    n, d = x.shape
    if isinstance(components, bool) or int(components) != components or components < 1:
        raise ValueError(f"components must be a positive integer, got {components!r}")
    components = int(components)
    if n < components:
        raise ValueError(f"{n} rows are fewer than the {components} components asked for")
    if int(iterations) != iterations or iterations < 1:
        raise ValueError(f"iterations must be a positive integer, got {iterations!r}")
    if not (np.isfinite(reg) and reg > 0):
        raise ValueError(f"reg must be a positive number, got {reg!r}")
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol must be a non-negative number, got {tol!r}")
    rng = np.random.default_rng(seed)
    labels = _kmeans_pp(x, components, rng)
    resp = np.zeros((n, components))
    resp[np.arange(n), labels] = 1.0
    params = _m_step(x, resp, reg)
    previous_ll = -np.inf
    converged = False
    steps = 0
    for steps in range(1, int(iterations) + 1):
        w, mu, cov = params
        chol = np.stack([_precision_cholesky(c) for c in cov])
        log_p = _weighted_log_density(x, w, mu, chol)
        log_total = _logsumexp(log_p)
        ll = float(np.mean(log_total))
        resp = np.exp(log_p - log_total[:, None])
        params = _m_step(x, resp, reg, params)
        if abs(ll - previous_ll) < tol:
            converged = True
            break
        previous_ll = ll
    w, mu, cov = params
    gmm = dict(weights=w, means=mu, covariances=cov)
    ll = -float(np.mean(nll(gmm, x)))
    gmm.update(iterations=steps, converged=converged, log_likelihood=ll, frames=n, seed=int(seed), reg=float(reg))
    return gmm


def fit_gaussian(rotations, reg: float = 1e-4) -> dict:
    """The single full-covariance Gaussian (maximum likelihood, `reg` on the diagonal) as a K = 1 mixture."""
    x = _check_data(rotations)
    if len(x) < 2:
        raise ValueError(f"a Gaussian needs at least 2 rows, got {len(x)}")
    d = x.shape[1]
    cov = np.cov(x.T, bias=True).reshape(d, d) + reg * np.eye(d)
    return dict(weights=np.ones(1), means=x.mean(axis=0)[None], covariances=cov[None], frames=len(x), reg=float(reg))


def nll(gmm: dict, x) -> np.ndarray:
    """Exact negative log-likelihood of each row of x (N x D, or one row D) under the mixture."""
    w, mu, cov = _components(gmm)
    x = np.asarray(x, np.float64)
    single = x.ndim == 1
    x = _check_data(x[None] if single else x, "x")
    if x.shape[1] != mu.shape[1]:
        raise ValueError(f"x has dimension {x.shape[1]}, the mixture {mu.shape[1]}")
    chol = np.stack([_precision_cholesky(c) for c in cov])
    out = -_logsumexp(_weighted_log_density(x, w, mu, chol))
    return out[0] if single else out


def component_nll(tensors: dict, x) -> np.ndarray:
    """N x K per-component weighted negative log densities from to_tensors' layout:
    log_norm_k + 0.5 * ||L_k^T (x - mu_k)||^2 (the C++ side takes the min over k)."""
    mu = np.asarray(tensors["means"], np.float64)
    k, d = mu.shape
    chol = np.asarray(tensors["precision_cholesky"], np.float64).reshape(k, d, d)
    log_norm = np.asarray(tensors["log_norm"], np.float64).reshape(k)
    x = _check_data(np.atleast_2d(np.asarray(x, np.float64)), "x")
    out = np.empty((len(x), k))
    for c in range(k):
        z = (x - mu[c]) @ chol[c]
        out[:, c] = log_norm[c] + 0.5 * np.einsum("ij,ij->i", z, z)
    return out


def to_tensors(gmm: dict) -> dict:
    """The weight file's tensors (2-D float64 arrays; the file stores float32), layout in the module docstring."""
    w, mu, cov = _components(gmm)
    k, d = mu.shape
    if np.any(w <= 0):
        raise ValueError("mixture weights must be positive")
    chol = np.stack([_precision_cholesky(c) for c in cov])
    log_norm = -np.log(w) - np.array([np.sum(np.log(np.diag(c))) for c in chol]) + 0.5 * d * _LOG_2PI
    return {"weights": w.reshape(k, 1).copy(), "means": mu.copy(),
            "precision_cholesky": chol.reshape(k * d, d), "log_norm": log_norm.reshape(k, 1)}


# ------------------------------------------------------------------------------------ weight file
def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=os.path.dirname(os.path.abspath(__file__)), timeout=5).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def rest_pose(data, split: str = "train") -> dict:
    """The rest pose the rotations are relative to: per bone the mean unit direction of the clips'
    offsets (renormalised) and the mean length, frame-weighted; 22 x 3 and 22 x 1 (row 0 zero)."""
    offsets = np.array([c.offsets for c in data.clips if c.split == split], np.float64)
    frames = np.array([c.frames for c in data.clips if c.split == split], np.float64)
    if len(offsets) == 0:
        raise ValueError(f"the data set has no {split} clips")
    lengths = np.linalg.norm(offsets, axis=2)
    units = offsets / np.maximum(lengths, 1e-12)[..., None]
    directions = np.einsum("c,cjk->jk", frames, units)
    directions /= np.maximum(np.linalg.norm(directions, axis=1, keepdims=True), 1e-12)
    directions[0] = 0.0
    mean_lengths = (frames @ lengths / frames.sum())[:, None]
    return {"bone_directions": directions, "bone_lengths": mean_lengths}


def write(path: str, gmm: dict, metadata: dict | None = None, rest: dict | None = None) -> None:
    """Writes the mixture as a `grammar-pose-prior` weight file (atomically, by the native writer),
    with the rest pose (rest_pose()) when given."""
    from . import _native
    tensors = to_tensors(gmm)
    if rest is not None:
        tensors.update(rest)
    k, d = tensors["means"].shape
    meta = {"components": str(k), "dim": str(d), "frames": str(gmm.get("frames", "unknown")),
            "seed": str(gmm.get("seed", "unknown")), "iterations": str(gmm.get("iterations", "unknown")),
            "converged": str(gmm.get("converged", "unknown")).lower(), "reg": repr(gmm.get("reg", "unknown")),
            "data": "unknown", "commit": _git_commit()}
    for key, value in (metadata or {}).items():
        key, value = str(key), str(value)
        if key in ("components", "dim") and value != meta[key]:
            raise ValueError(f"metadata {key}={value!r} contradicts the mixture ({meta[key]})")
        meta[key] = value
    _native.write_weight_file(str(path), KIND, meta, tensors)


def read(path: str) -> dict:
    """Reads a `grammar-pose-prior` weight file: dict(weights, means, covariances, metadata, tensors)."""
    from . import _native
    f = _native.read_weight_file(str(path))
    if f["kind"] != KIND:
        raise ValueError(f"{path}: weight file of kind {f['kind']!r}, not {KIND!r}")
    t = f["tensors"]
    missing = [name for name in _TENSORS if name not in t]
    if missing:
        raise ValueError(f"{path}: missing tensors {', '.join(missing)}")
    mu = np.asarray(t["means"], np.float64)
    k, d = mu.shape
    w = np.asarray(t["weights"], np.float64)
    if w.shape == (k, 1) and not np.all(w > 0):
        raise ValueError(f"{path}: mixture weights must be positive, got {w[:, 0]}")
    chol = np.asarray(t["precision_cholesky"], np.float64)
    if w.shape != (k, 1) or chol.shape != (k * d, d) or np.asarray(t["log_norm"]).shape != (k, 1):
        raise ValueError(f"{path}: tensor shapes weights {w.shape}, precision_cholesky {chol.shape}, "
                         f"log_norm {np.asarray(t['log_norm']).shape} do not fit means {mu.shape}")
    chol = chol.reshape(k, d, d)
    covs = np.empty((k, d, d))
    for c in range(k):
        if np.any(np.triu(chol[c], 1) != 0) or not np.all(np.diag(chol[c]) > 0):
            raise ValueError(f"{path}: precision_cholesky block {c} is not lower triangular with a positive diagonal")
        l_inv = np.linalg.solve(chol[c], np.eye(d))  # Sigma = (L L^T)^-1 = L^-T L^-1
        covs[c] = l_inv.T @ l_inv
    log_norm = np.asarray(t["log_norm"], np.float64)[:, 0]
    expected = -np.log(w[:, 0]) - np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1) + 0.5 * d * _LOG_2PI
    if np.any(np.abs(log_norm - expected) > 1e-3 + 1e-5 * np.abs(expected)):
        raise ValueError(f"{path}: log_norm {log_norm} does not match the weights and precision_cholesky ({expected})")
    meta = dict(f["metadata"])
    return dict(weights=w[:, 0], means=mu, covariances=covs, metadata=meta,
                tensors={name: np.asarray(t[name]) for name in _TENSORS})


# ------------------------------------------------------------------------------------------- CLI
def body_rotations(data, split: str) -> np.ndarray:
    """Frames x 63 (float64): joints 1..21's local axis-angle rotations of every clip of a split."""
    parts = [data.clip_arrays(i)["rotations"] for i, c in enumerate(data.clips) if c.split == split]
    if not parts:
        return np.zeros((0, 63))
    r = np.concatenate(parts)
    if r.ndim != 3 or r.shape[1:] != (22, 3):
        raise ValueError(f"expected rotations of shape T x 22 x 3, got {r.shape}")
    return r[:, 1:, :].reshape(len(r), 63).astype(np.float64)


def even_subsample(n: int, m: int) -> np.ndarray:
    """Indices of m frames spread evenly over n (all n when m >= n)."""
    if m >= n:
        return np.arange(n)
    return (np.arange(m) * n) // m


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m grammar.pose_prior", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default="build/data/motion_v1.grmd")
    p.add_argument("--out", default="models/pose_prior.grmw")
    p.add_argument("--components", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-frames", type=int, default=100000)
    p.add_argument("--iterations", type=int, default=100)
    p.add_argument("--reg", type=float, default=1e-4)
    p.add_argument("--tol", type=float, default=1e-6)
    a = p.parse_args(argv)
    from . import dataset

    t0 = time.time()
    data = dataset.read(a.data)
    train_all = body_rotations(data, "train")
    val = body_rotations(data, "val")
    if len(train_all) == 0 or len(val) == 0:
        print(f"{a.data}: the data set has no train or no val frames", file=sys.stderr)
        return 2
    train = train_all[even_subsample(len(train_all), a.max_frames)]
    print(f"{len(train)} of {len(train_all)} training frames (evenly spaced), {len(val)} validation frames")
    gmm = fit(train, a.components, a.iterations, a.seed, a.reg, a.tol)
    fit_s = time.time() - t0
    print(f"EM: {gmm['iterations']} iterations, converged {gmm['converged']}, {fit_s:.1f} s")
    gauss = fit_gaussian(train, a.reg)
    tensors = to_tensors(gmm)
    res = dict(
        train_nll_gmm=float(np.mean(nll(gmm, train))), val_nll_gmm=float(np.mean(nll(gmm, val))),
        train_nll_gaussian=float(np.mean(nll(gauss, train))), val_nll_gaussian=float(np.mean(nll(gauss, val))),
        train_min_component_nll=float(np.mean(component_nll(tensors, train).min(axis=1))),
        val_min_component_nll=float(np.mean(component_nll(tensors, val).min(axis=1))))
    print(f"mean NLL per frame (nats, 63-D): GMM K={a.components} train {res['train_nll_gmm']:.3f} "
          f"val {res['val_nll_gmm']:.3f}; single Gaussian train {res['train_nll_gaussian']:.3f} "
          f"val {res['val_nll_gaussian']:.3f}; min-over-components (C++) val {res['val_min_component_nll']:.3f}")
    command = "python -m grammar.pose_prior " + " ".join(sys.argv[1:] if argv is None else argv)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    write(a.out, gmm, rest=rest_pose(data, "train"), metadata={"data": a.data, "split": "train", "train_frames_total": str(len(train_all)),
                       "subsample": "even", "max_iterations": str(a.iterations), "tol": repr(a.tol),
                       "val_nll_gmm": f"{res['val_nll_gmm']:.6f}", "val_nll_gaussian": f"{res['val_nll_gaussian']:.6f}",
                       "joints": "SMPL-22 joints 1..21, local axis-angle, joint-major (x, y, z)"})
    summary = dict(kind=KIND, command=command, commit=_git_commit(), data=a.data, components=a.components,
                   dim=train.shape[1], seed=a.seed, reg=a.reg, tol=a.tol, max_iterations=a.iterations,
                   iterations=gmm["iterations"], converged=gmm["converged"], train_frames=len(train),
                   train_frames_total=len(train_all), val_frames=len(val), seconds=round(time.time() - t0, 1),
                   weights=[round(float(w), 6) for w in gmm["weights"]], **res)
    json_path = os.path.splitext(a.out)[0] + ".json"
    from .atomic import atomic_write
    atomic_write(json_path, lambda f: (json.dump(summary, f, indent=1), f.write("\n")), mode="w")
    print(f"wrote {a.out} and {json_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

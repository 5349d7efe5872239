"""The Gaussian-mixture pose prior (grammar.pose_prior): EM on synthetic mixtures, the exact NLL
against a direct density, the weight-file tensor layout against the exact per-component density, the
write/read round trip, refusal of bad input, and the shipped models/pose_prior.grmw against a single
Gaussian on the real data set's validation split (skipped when build/data/motion_v1.grmd is absent)."""
# Tolerances: EM on 6000 samples of a known mixture recovers its means to 0.08, weights to 0.03
# and covariances to 0.12: a few standard errors of estimates from that many samples. 1e-9 ..
# 1e-12 (relative or absolute) where the same density is computed two ways in double; 1e-6 and
# 1e-4 after the float32 weight file (7 digits; a log-density of O(100) loses 4 of them);
# log K + 1e-3 is the bound of the min-over-components approximation of the NLL.
from __future__ import annotations

import math
import pathlib

import numpy as np
import pytest

from grammar import _native, pose_prior

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
DATA = REPO_ROOT / "build" / "data" / "motion_v1.grmd"
SHIPPED = REPO_ROOT / "models" / "pose_prior.grmw"

MEANS = np.array([[0.0, 0.0], [8.0, 1.0], [-2.0, 9.0]])
WEIGHTS = np.array([0.5, 0.3, 0.2])
COVS = np.array([[[1.0, 0.3], [0.3, 0.5]], [[0.4, -0.1], [-0.1, 0.8]], [[0.6, 0.0], [0.0, 0.3]]])


def sample(n: int, seed: int = 7) -> np.ndarray:
    rng = np.random.default_rng(seed)
    labels = rng.choice(3, size=n, p=WEIGHTS)
    chol = np.linalg.cholesky(COVS)
    return MEANS[labels] + np.einsum("nij,nj->ni", chol[labels], rng.standard_normal((n, 2)))


def direct_density(x, w, mu, cov) -> np.ndarray:
    """N x K: w_k N(x | mu_k, cov_k), written out from the textbook formula."""
    d = x.shape[1]
    out = np.empty((len(x), len(w)))
    for k in range(len(w)):
        diff = x - mu[k]
        maha = np.einsum("ni,ij,nj->n", diff, np.linalg.inv(cov[k]), diff)
        out[:, k] = w[k] * np.exp(-0.5 * maha) / math.sqrt((2 * math.pi) ** d * np.linalg.det(cov[k]))
    return out


def random_mixture(k=3, d=4, seed=3) -> dict:
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((k, d, d))
    w = rng.uniform(0.5, 2.0, k)
    return dict(weights=w / w.sum(), means=rng.standard_normal((k, d)),
                covariances=a @ a.transpose(0, 2, 1) + 0.5 * np.eye(d))


def matched(fitted_means: np.ndarray) -> np.ndarray:
    """For each true mean, the index of the nearest fitted one (must be a permutation)."""
    order = np.argmin(np.linalg.norm(MEANS[:, None] - fitted_means[None], axis=-1), axis=1)
    assert sorted(order) == [0, 1, 2], f"fitted means {fitted_means} do not match {MEANS} one to one"
    return order


def test_em_recovers_well_separated_mixture():
    x = sample(6000)
    gmm = pose_prior.fit(x, components=3, iterations=200, seed=0)
    assert gmm["weights"].shape == (3,) and gmm["means"].shape == (3, 2) and gmm["covariances"].shape == (3, 2, 2)
    order = matched(gmm["means"])
    np.testing.assert_allclose(gmm["means"][order], MEANS, atol=0.08)
    np.testing.assert_allclose(gmm["weights"][order], WEIGHTS, atol=0.03)
    np.testing.assert_allclose(gmm["covariances"][order], COVS, atol=0.12)
    assert gmm["weights"].sum() == pytest.approx(1.0)
    assert gmm["converged"]


def test_em_is_deterministic_for_a_seed_and_improves_likelihood():
    x = sample(1500, seed=11)
    a = pose_prior.fit(x, components=3, seed=5)
    b = pose_prior.fit(x, components=3, seed=5)
    for key in ("weights", "means", "covariances"):
        np.testing.assert_array_equal(a[key], b[key])
    one_step = pose_prior.fit(x, components=3, seed=5, iterations=1)
    assert np.mean(pose_prior.nll(a, x)) <= np.mean(pose_prior.nll(one_step, x)) + 1e-9
    gauss = pose_prior.fit_gaussian(x)
    assert np.mean(pose_prior.nll(a, x)) < np.mean(pose_prior.nll(gauss, x)) - 0.5


def test_reg_is_added_to_the_covariance_diagonal():
    x = np.repeat(np.array([[1.0, 2.0], [5.0, 5.0]]), 10, axis=0)  # zero spread within each cluster
    gmm = pose_prior.fit(x, components=2, reg=1e-3)
    np.testing.assert_allclose(gmm["covariances"], np.broadcast_to(1e-3 * np.eye(2), (2, 2, 2)), atol=1e-12)


def test_nll_agrees_with_direct_density():
    gmm = random_mixture()
    x = np.random.default_rng(4).standard_normal((50, 4)) * 2.0
    expected = -np.log(direct_density(x, gmm["weights"], gmm["means"], gmm["covariances"]).sum(axis=1))
    np.testing.assert_allclose(pose_prior.nll(gmm, x), expected, rtol=1e-10, atol=1e-10)
    assert pose_prior.nll(gmm, x[3]) == pytest.approx(expected[3], rel=1e-10)


def test_nll_is_stable_far_from_every_component():
    gmm = random_mixture()
    far = np.full((2, 4), 1e3)
    out = pose_prior.nll(gmm, far)
    assert np.all(np.isfinite(out)) and np.all(out > 1e4)  # the direct density underflows to 0 here


def test_tensor_layout_matches_exact_component_density():
    gmm = random_mixture(k=3, d=4)
    t = pose_prior.to_tensors(gmm)
    k, d = 3, 4
    assert list(t) == ["weights", "means", "precision_cholesky", "log_norm"]
    assert t["weights"].shape == (k, 1) and t["means"].shape == (k, d)
    assert t["precision_cholesky"].shape == (k * d, d) and t["log_norm"].shape == (k, 1)
    for c in range(k):
        L = t["precision_cholesky"][c * d:(c + 1) * d]
        assert np.all(np.triu(L, 1) == 0), "L_k must be lower triangular"
        assert np.all(np.diag(L) > 0)
        np.testing.assert_allclose(L @ L.T, np.linalg.inv(gmm["covariances"][c]), rtol=1e-9, atol=1e-12)
        expected = -math.log(gmm["weights"][c]) - np.sum(np.log(np.diag(L))) + 0.5 * d * math.log(2 * math.pi)
        assert t["log_norm"][c, 0] == pytest.approx(expected, rel=1e-12)
    x = np.random.default_rng(9).standard_normal((40, d))
    exact = -np.log(direct_density(x, gmm["weights"], gmm["means"], gmm["covariances"]))
    # the formula the C++ side evaluates, written out here from the documented layout
    by_hand = np.stack([t["log_norm"][c, 0] + 0.5 * np.sum(((x - t["means"][c]) @ t["precision_cholesky"][c * d:(c + 1) * d]) ** 2, axis=1)
                        for c in range(k)], axis=1)
    np.testing.assert_allclose(by_hand, exact, rtol=1e-10)
    np.testing.assert_allclose(pose_prior.component_nll(t, x), exact, rtol=1e-10)


def test_write_read_round_trip(tmp_path):
    x = sample(800, seed=2)
    gmm = pose_prior.fit(x, components=3, seed=1)
    path = tmp_path / "prior.grmw"
    pose_prior.write(str(path), gmm, {"data": "synthetic", "note": 42})
    raw = _native.read_weight_file(str(path))
    assert raw["kind"] == "grammar-pose-prior"
    assert list(raw["tensors"]) == ["weights", "means", "precision_cholesky", "log_norm"]
    m = raw["metadata"]
    assert m["components"] == "3" and m["dim"] == "2" and m["frames"] == "800" and m["seed"] == "1"
    assert m["iterations"] == str(gmm["iterations"]) and m["data"] == "synthetic" and m["note"] == "42"
    assert "commit" in m and all(isinstance(v, str) for v in m.values())
    back = pose_prior.read(str(path))
    assert back["metadata"] == m
    np.testing.assert_allclose(back["weights"], gmm["weights"], rtol=1e-6)
    np.testing.assert_allclose(back["means"], gmm["means"], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(back["covariances"], gmm["covariances"], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(pose_prior.nll(back, x), pose_prior.nll(gmm, x), rtol=1e-4, atol=1e-4)


def test_read_refuses_other_kinds(tmp_path):
    path = tmp_path / "other.grmw"
    _native.write_weight_file(str(path), "grammar-cvae", {}, {"w": np.ones((2, 2))})
    with pytest.raises(ValueError, match="grammar-pose-prior"):
        pose_prior.read(str(path))


def test_read_refuses_inconsistent_tensors(tmp_path):
    t = pose_prior.to_tensors(random_mixture())
    bad_norm = dict(t, log_norm=t["log_norm"] + 0.5)
    upper = dict(t, precision_cholesky=t["precision_cholesky"].copy())
    upper["precision_cholesky"][0, 1] = 0.25
    for name, tensors, match in (("norm", bad_norm, "log_norm"), ("upper", upper, "lower triangular")):
        path = tmp_path / f"{name}.grmw"
        _native.write_weight_file(str(path), "grammar-pose-prior", {}, tensors)
        with pytest.raises(ValueError, match=match):
            pose_prior.read(str(path))


def test_write_refuses_contradicting_metadata(tmp_path):
    with pytest.raises(ValueError, match="dim"):
        pose_prior.write(str(tmp_path / "x.grmw"), random_mixture(), {"dim": "63"})


@pytest.mark.parametrize("bad, match", [
    (np.zeros(10), "2-D"),
    (np.zeros((4, 3, 2)), "2-D"),
    (np.array([[0.0, 1.0], [np.nan, 2.0], [3.0, 4.0], [5.0, 6.0]]), "NaN"),
    (np.array([[0.0, 1.0], [np.inf, 2.0], [3.0, 4.0], [5.0, 6.0]]), "NaN"),
    (np.zeros((2, 3)), "fewer"),
])
def test_fit_rejects_bad_input(bad, match):
    with pytest.raises(ValueError, match=match):
        pose_prior.fit(bad, components=3)


def test_fit_rejects_bad_options():
    x = sample(50)
    with pytest.raises(ValueError, match="components"):
        pose_prior.fit(x, components=0)
    with pytest.raises(ValueError, match="reg"):
        pose_prior.fit(x, components=2, reg=0.0)
    with pytest.raises(ValueError, match="dimension"):
        pose_prior.nll(random_mixture(d=4), np.zeros((3, 2)))


def test_shipped_prior_beats_single_gaussian_on_validation():
    if not DATA.exists():
        pytest.skip(f"{DATA} not present (run `grammar data build`)")
    assert SHIPPED.exists(), f"{SHIPPED} missing: run python -m grammar.pose_prior (see models/pose_prior.md)"
    from grammar import dataset
    prior = pose_prior.read(str(SHIPPED))
    meta = prior["metadata"]
    assert _native.read_weight_file(str(SHIPPED))["kind"] == "grammar-pose-prior"
    assert meta["dim"] == "63" and prior["means"].shape[1] == 63
    assert meta["components"] == str(len(prior["weights"]))
    data = dataset.read(str(DATA))
    train = pose_prior.body_rotations(data, "train")
    val = pose_prior.body_rotations(data, "val")
    train = train[pose_prior.even_subsample(len(train), 20000)]
    val = val[pose_prior.even_subsample(len(val), 5000)]
    gauss = pose_prior.fit_gaussian(train)
    gmm_val = float(np.mean(pose_prior.nll(prior, val)))
    gauss_val = float(np.mean(pose_prior.nll(gauss, val)))
    assert np.isfinite(gmm_val)
    assert gmm_val < gauss_val - 10.0, f"GMM val NLL {gmm_val:.2f} vs single Gaussian {gauss_val:.2f}"
    # the C++ side's min-over-components approximation stays within log K of the exact NLL
    approx = pose_prior.component_nll(prior["tensors"], val).min(axis=1)
    exact = pose_prior.nll(prior, val)
    assert np.all(approx >= exact - 1e-3) and np.all(approx <= exact + math.log(len(prior["weights"])) + 1e-3)

"""Behaviour of sb3_melts.dpmm.DPMM: structure recovery, monotone ELBO, moves, warm starts, persistence, bad input."""

import copy
import warnings

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from sb3_melts.dpmm import DPMM, MELTS_BNPY_PRIOR
from sb3_melts.dpmm.elbo import make_prior
from sb3_melts.dpmm.memo import MemoState
from sb3_melts.dpmm.birth import BirthSettings, try_birth
from sb3_melts.dpmm.moves import merge_moves


def blobs(n_per, centers, scale=0.5, seed=0):
    rng = np.random.default_rng(seed)
    centers = np.asarray(centers, dtype=float)
    X = np.concatenate([c + scale * rng.normal(size=(n_per, centers.shape[1])) for c in centers])
    y = np.repeat(np.arange(len(centers)), n_per)
    return X, y


CENTERS5 = [[0, 0, 0], [6, 0, 0], [0, 6, 0], [0, 0, 6], [6, 6, 6]]


def assert_monotone(trace, rel=1e-10):
    trace = np.asarray(trace)
    drops = np.diff(trace)
    assert np.all(drops >= -rel * np.abs(trace[1:])), f"ELBO decreased by {-drops.min():.3g}"


@pytest.fixture(scope="module")
def fitted5():
    X, y = blobs(200, CENTERS5, seed=1)
    return DPMM(random_state=0).fit(X), X, y


def test_recovers_k_on_well_separated_data(fitted5):
    model, X, y = fitted5
    assert model.n_components_ == 5
    assert adjusted_rand_score(y, model.predict(X)) > 0.99
    assert model.means_.shape == (5, 3) and model.covariances_.shape == (5, 3) and model.weights_.shape == (5,)
    np.testing.assert_allclose(model.weights_.sum(), 1.0)
    # the covariances are E[sigma^2] of the posterior: the clusters' scatter plus the prior's D + 2 - 2 pseudo-points
    # of the data's variance (sF = 1), over nu0 + N_k - 2; near the true 0.25, widened by the prior
    sd = model.state_dict()
    beta0, nu0 = sd["prior_beta"] * sd["scale"] ** 2, sd["prior_nu"]
    for k in range(5):
        pts = X[model.labels_ == k]
        expected = (beta0 + ((pts - pts.mean(0)) ** 2).sum(0)) / (nu0 + len(pts) - 2)
        np.testing.assert_allclose(model.covariances_[k], expected, rtol=1e-3)
    np.testing.assert_allclose(model.covariances_, 0.25, rtol=0.8)
    assert np.all(np.diff(model.counts_) <= 1e-9)  # sorted by size


def test_elbo_never_decreases_across_fit_and_moves(fitted5):
    model, X, _ = fitted5
    assert_monotone(model.elbo_trace_)
    assert model.elbo_ == model.elbo_trace_[-1]
    assert model.elbo_trace_[-1] > model.elbo_trace_[0]
    terms = model.elbo_terms()
    np.testing.assert_allclose(terms["total"], model.elbo_, rtol=1e-12)
    assert terms["entropy"] >= 0
    # a warm refit on new draws stays monotone too
    X2, _ = blobs(150, CENTERS5, seed=7)
    refit = DPMM(warm_start=True, random_state=3).fit(X)
    refit.fit(X2)
    assert_monotone(refit.elbo_trace_)


def test_single_cluster_is_not_split():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(3000, 4)) * np.array([0.3, 1.0, 2.0, 0.7]) + 1.0
    model = DPMM(random_state=0).fit(X)
    assert model.n_components_ == 1
    np.testing.assert_allclose(model.means_[0], 1.0, atol=0.1)


def _state_with_duplicates(seed=0):
    """Three true clusters; the first is represented by two identical components sharing its points 50/50."""
    X, _ = blobs(150, [[0, 0], [8, 0], [0, 8]], seed=seed)
    R = np.zeros((450, 4))
    R[:150, 0] = R[:150, 1] = 0.5
    R[150:300, 2] = 1.0
    R[300:, 3] = 1.0
    bounds = np.linspace(0, 450, 4).round().astype(int)
    return MemoState(X, bounds, R, np.arange(4), make_prior(2, 0.1), 5.0), X


def test_two_duplicate_components_merge():
    state, _ = _state_with_duplicates()
    L0 = state.L
    n = merge_moves(state, tol=0.0, max_merges=10, next_uid=10)
    assert n == 1 and state.n_components == 3
    assert state.L > L0
    np.testing.assert_allclose(np.sort(state.N), [150, 150, 150])
    # the stored statistics stay exact for the stored responsibilities
    np.testing.assert_allclose(state.N, state.R.sum(0))
    np.testing.assert_allclose(state.Sx, state.R.T @ state.X)


def test_duplicates_loaded_into_the_estimator_are_merged_by_a_refit():
    X, y = blobs(150, [[0, 0], [8, 0], [0, 8]], seed=0)
    model = DPMM(warm_start=True, random_state=0).fit(X)
    sd = model.state_dict()
    k = 0  # duplicate component 0 into two halves
    for key in ("counts", "sum_x", "sum_xx", "entropy"):
        half = sd[key][k] / 2
        sd[key] = np.concatenate([sd[key], half[None] if np.ndim(half) else [half]])
        sd[key][k] = half
    sd["uids"] = np.append(sd["uids"], 99)
    dup = DPMM().load_state_dict(sd)
    assert dup.n_components_ == 4
    dup.fit(X)
    assert dup.n_components_ == 3
    assert adjusted_rand_score(y, dup.predict(X)) > 0.99


def test_birth_splits_a_component_that_covers_two_groups():
    X, _ = blobs(200, [[0, 0], [10, 0]], seed=3)
    state = MemoState(X, np.array([0, 200, 400]), np.ones((400, 1)), np.array([0]), make_prior(2, 0.1), 5.0)
    cfg = BirthSettings(n_fresh=4, min_size=16, min_resp=0.1, kmeans_iters=3, refine_steps=3, extend_steps=2,
                        reactivate_change=0.05, max_components=100)  # fmt: skip
    L0 = state.L
    added = try_birth(state, 0, 0, cfg, np.random.default_rng(0), next_uid=1)
    assert added >= 1 and state.L > L0
    np.testing.assert_allclose(state.R.sum(1), 1.0)
    np.testing.assert_allclose(state.N, state.R.sum(0))
    np.testing.assert_allclose(state.Sxx, state.R.T @ (X * X))
    # a single Gaussian is not split: the proposal is rejected and nothing changes
    single = np.random.default_rng(4).normal(size=(400, 2))
    state1 = MemoState(single, np.array([0, 200, 400]), np.ones((400, 1)), np.array([0]), make_prior(2, 0.1), 5.0)
    L1 = state1.L
    assert try_birth(state1, 0, 0, cfg, np.random.default_rng(0), next_uid=1) == 0
    assert state1.n_components == 1 and state1.L == L1


def test_warm_start_births_a_cluster_for_a_new_group():
    X3, _ = blobs(200, CENTERS5[:3], seed=5)
    model = DPMM(warm_start=True, random_state=0).fit(X3)
    assert model.n_components_ == 3
    X4, y4 = blobs(200, [*CENTERS5[:3], [12, 12, 12]], seed=6)
    model.fit(X4)
    assert model.n_fits_ == 2
    assert model.n_components_ == 4
    assert adjusted_rand_score(y4, model.predict(X4)) > 0.99
    assert_monotone(model.elbo_trace_)
    # the data-dependent prior follows the data of each fit: E[sigma^2] = sF * var(X4) per dimension
    sd = model.state_dict()
    np.testing.assert_allclose(sd["prior_beta"] / (sd["prior_nu"] - 2) * sd["scale"] ** 2, X4.var(0))
    np.testing.assert_allclose(sd["center"], X4.mean(0))
    # bnpy's fixed prior stays the first fit's (MELTS's refits silently switched to sF = 1.0; ours do not)
    fixed = DPMM(warm_start=True, random_state=0, **MELTS_BNPY_PRIOR).fit(X3).fit(X4)
    assert fixed.n_components_ == 4
    np.testing.assert_allclose(fixed.state_dict()["prior_beta"] / (fixed.state_dict()["prior_nu"] - 2), 0.1)


def test_warm_refits_track_groups_that_vanish_and_appear():
    model = DPMM(warm_start=True, random_state=0).fit(blobs(200, CENTERS5[:4], seed=20)[0])
    assert model.n_components_ == 4
    model.fit(blobs(200, CENTERS5[:3], seed=21)[0])  # the 4th group is gone: its component empties and is deleted
    assert model.n_components_ == 3
    np.testing.assert_allclose(np.sort(model.counts_), [200, 200, 200], atol=1.0)
    model.fit(blobs(200, CENTERS5[:4], seed=22)[0])  # and it comes back by a birth
    assert model.n_components_ == 4


def test_partial_fit_follows_a_stream():
    X3, _ = blobs(150, CENTERS5[:3], seed=8)
    model = DPMM(random_state=1).partial_fit(X3)
    assert model.n_components_ == 3
    X5, y5 = blobs(150, CENTERS5, seed=9)
    model.partial_fit(X5)
    assert model.n_components_ == 5
    assert adjusted_rand_score(y5, model.predict(X5)) > 0.99


def test_predict_proba_rows_sum_to_one_and_score_samples(fitted5):
    model, X, _ = fitted5
    P = model.predict_proba(X[:50])
    assert P.shape == (50, model.n_components_)
    assert np.all(P >= 0)
    np.testing.assert_allclose(P.sum(1), 1.0)
    np.testing.assert_array_equal(model.predict(X[:50]), P.argmax(1))
    far = np.array([[1e40, -1e40, 0.0], [1e10, 3.0, 0.0]])  # far from every component: still finite, rows sum to 1
    assert np.all(np.isfinite(model.predict_proba(far))) and np.all(np.isfinite(model.score_samples(far)))
    np.testing.assert_allclose(model.predict_proba(far).sum(1), 1.0)
    s = model.score_samples(X[:50])
    # the plug-in mixture density, computed independently with scipy
    from scipy.stats import multivariate_normal

    ref = np.log(sum(w * multivariate_normal(m, np.diag(v)).pdf(X[:50])
                     for w, m, v in zip(model.weights_, model.means_, model.covariances_, strict=True)))  # fmt: skip
    np.testing.assert_allclose(s, ref, rtol=1e-8)
    assert model.score(X) == pytest.approx(np.mean(model.score_samples(X)))


def test_state_dict_round_trip_gives_identical_outputs(fitted5):
    model, X, _ = fitted5
    sd = model.state_dict()
    for key, value in sd.items():
        assert isinstance(value, (np.ndarray, int, float, bool, str)) or value is None, (key, type(value))
    restored = DPMM().load_state_dict(sd)
    np.testing.assert_array_equal(restored.predict_proba(X), model.predict_proba(X))
    np.testing.assert_array_equal(restored.score_samples(X), model.score_samples(X))
    for attr in ("weights_", "means_", "covariances_"):
        np.testing.assert_array_equal(getattr(restored, attr), getattr(model, attr))
    assert restored.n_components_ == model.n_components_ and restored.elbo_ == model.elbo_
    assert restored.get_params() == model.get_params()
    # continuing to fit gives the same result as the original model continuing, random draws included
    X2, _ = blobs(120, CENTERS5, seed=11)
    a = DPMM().load_state_dict(sd).fit(X2)
    original = copy.deepcopy(model).fit(X2)
    np.testing.assert_array_equal(a.means_, original.means_)
    np.testing.assert_array_equal(a.elbo_trace_, original.elbo_trace_)


def test_state_dict_of_the_former_format_loads_with_its_prior(fitted5):
    _, X, _ = fitted5
    old = DPMM(random_state=0, **MELTS_BNPY_PRIOR).fit(X).state_dict()
    for key in ("center", "scale", "param_prior_mean"):  # what a state dict written before the data prior lacks
        old.pop(key)
    restored = DPMM().load_state_dict(old)
    assert restored.prior_mean == "zero" and restored.ecov_mat == "eye" and restored.sF == 0.1
    np.testing.assert_array_equal(restored.predict(X), DPMM(random_state=0, **MELTS_BNPY_PRIOR).fit(X).predict(X))


def test_state_dict_saves_to_npz_without_pickle(fitted5, tmp_path):
    model, X, _ = fitted5
    for estimator in (model, DPMM(nu0=6.0, random_state=np.random.default_rng(5)).fit(X)):
        np.savez(tmp_path / "dpmm.npz", **estimator.state_dict())
        with np.load(tmp_path / "dpmm.npz", allow_pickle=False) as archive:
            restored = DPMM().load_state_dict(dict(archive))
        assert restored.get_params()["nu0"] == estimator.nu0
        np.testing.assert_array_equal(restored.predict_proba(X), estimator.predict_proba(X))
        X2, _ = blobs(60, CENTERS5, seed=4)
        np.testing.assert_array_equal(restored.fit(X2).elbo_trace_, copy.deepcopy(estimator).fit(X2).elbo_trace_)


def test_scikit_learn_clone_pipeline_and_grid_search(fitted5):
    from sklearn.base import clone
    from sklearn.exceptions import NotFittedError
    from sklearn.model_selection import GridSearchCV
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.utils.validation import check_is_fitted

    model, X, y = fitted5
    copy_ = clone(model)
    assert copy_.get_params() == model.get_params() and not hasattr(copy_, "n_components_")
    with pytest.raises(NotFittedError):
        check_is_fitted(copy_)
    check_is_fitted(model)
    labels = make_pipeline(StandardScaler(), DPMM(random_state=0)).fit_predict(X, y)
    assert adjusted_rand_score(y, labels) > 0.99
    np.testing.assert_array_equal(DPMM(random_state=0).fit_predict(X), model.predict(X))
    search = GridSearchCV(DPMM(random_state=0), {"sF": [0.1, 1.0]}, cv=2).fit(X)
    assert search.best_estimator_.n_components_ == 5


def test_reproducible_with_random_state():
    X, _ = blobs(120, CENTERS5, seed=12)
    a, b = DPMM(random_state=42).fit(X), DPMM(random_state=42).fit(X)
    np.testing.assert_array_equal(a.means_, b.means_)
    np.testing.assert_array_equal(a.elbo_trace_, b.elbo_trace_)
    gen = DPMM(random_state=np.random.default_rng(42)).fit(X)
    np.testing.assert_array_equal(gen.means_, a.means_)


def test_unfitted_model_raises():
    from sklearn.exceptions import NotFittedError

    for method in ("predict", "predict_proba", "score_samples", "score"):
        with pytest.raises(NotFittedError, match="not fitted"):
            getattr(DPMM(), method)(np.zeros((2, 2)))
    with pytest.raises(NotFittedError, match="not fitted"):
        DPMM().state_dict()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_raises(bad):
    X, _ = blobs(20, CENTERS5[:2])
    X[3, 1] = bad
    with pytest.raises(ValueError, match=r"NaN|infinity"):
        DPMM().fit(X)


def test_huge_values_raise_instead_of_overflowing():
    X, _ = blobs(20, CENTERS5[:2])
    X[0, 0] = 1e200
    with pytest.raises(ValueError, match="rescale"):
        DPMM().fit(X)


def test_wrong_shapes_raise(fitted5):
    model, _, _ = fitted5
    with pytest.raises(ValueError, match=r"(?s)Expected 2D array, got 1D array.*Reshape your data"):
        DPMM().fit(np.zeros(10))
    with pytest.raises(ValueError, match=r"0 sample\(s\)"):
        DPMM().fit(np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"0 feature\(s\)"):
        DPMM().fit(np.zeros((3, 0)))
    with pytest.raises(ValueError, match="could not convert string to float"):
        DPMM().fit([["a", "b"]])
    with pytest.raises(ValueError, match="Complex data not supported"):
        DPMM().fit(np.ones((10, 2)) + 1j)
    from scipy import sparse

    with pytest.raises(TypeError, match="dense data is required"):
        DPMM().fit(sparse.random(10, 2, density=0.5, format="csr"))
    import torch as th

    with pytest.raises(ValueError, match=r"numeric array.*requires grad"):
        DPMM().fit(th.ones(10, 2, requires_grad=True))
    assert DPMM(random_state=0).fit(th.ones(10, 2)).n_components_ == 1  # a plain CPU tensor is fine
    for method in ("predict", "predict_proba", "score_samples"):
        with pytest.raises(ValueError, match="X has 2 features, but DPMM is expecting 3 features as input"):
            getattr(model, method)(np.zeros((4, 2)))
    warm = DPMM(warm_start=True, random_state=0).fit(blobs(30, CENTERS5)[0])
    with pytest.raises(ValueError, match=r"X has 4 features, but DPMM is expecting 3 .*set warm_start=False"):
        warm.fit(np.zeros((40, 4)))
    with pytest.raises(ValueError, match=r"X has 4 features.*partial_fit cannot change it"):
        warm.partial_fit(np.zeros((40, 4)))
    # without warm starts a new dimension is a fresh fit
    cold = DPMM(random_state=0).fit(blobs(30, CENTERS5)[0])
    cold.fit(np.random.default_rng(0).normal(size=(40, 4)))
    assert cold.means_.shape[1] == 4


def test_fewer_points_than_batches_single_point_and_identical_points():
    with pytest.warns(UserWarning, match="using 3 batches"):
        few = DPMM(random_state=0).fit(np.array([[0.0, 1.0], [0.1, 1.1], [5.0, 5.0]]))
    assert few.n_components_ >= 1 and np.all(np.isfinite(few.means_))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        one = DPMM(random_state=0).fit(np.array([[2.0, -1.0]]))
    assert one.n_components_ == 1
    np.testing.assert_allclose(one.means_[0], [2.0, -1.0], rtol=1e-3)
    for arr in (one.covariances_, one.weights_, one.predict_proba(np.zeros((3, 2))), one.score_samples(np.zeros((3, 2)))):
        assert np.all(np.isfinite(arr))
    same = DPMM(random_state=0).fit(np.full((500, 3), 7.5))
    assert same.n_components_ == 1
    np.testing.assert_allclose(same.means_[0], 7.5, rtol=1e-5)
    assert np.all(np.isfinite(same.covariances_)) and np.all(same.covariances_ > 0)
    assert np.isfinite(same.elbo_) and np.all(np.isfinite(same.score_samples(np.full((2, 3), 7.5))))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"gamma0": 0.0}, "gamma0"),
        ({"gamma0": -1.0}, "gamma0"),
        ({"sF": 0.0}, "sF"),
        ({"sF": float("nan")}, "sF"),
        ({"kappa0": -1e-4}, "kappa0"),
        ({"nu0": -2.0}, "nu0"),
        ({"n_batches": 0}, "n_batches"),
        ({"n_laps": 0}, "n_laps"),
        ({"n_fresh": 1}, "n_fresh"),
        ({"max_components": 0}, "max_components"),
        ({"birth_min_size": -1.0}, "birth_min_size"),
        ({"birth_min_resp": 1.0}, "birth_min_resp"),
        ({"ecov_mat": "full"}, "ecov_mat"),
        ({"random_state": -3}, "random_state"),
        ({"warm_start": "yes"}, "warm_start"),
        ({"prior_mean": "median"}, "prior_mean"),
    ],
)
def test_invalid_hyperparameters_raise_in_fit_naming_the_parameter(kwargs, match):
    from sklearn.utils._param_validation import InvalidParameterError

    X, _ = blobs(20, CENTERS5[:2])
    model = DPMM(**kwargs)  # scikit-learn's contract: the constructor only stores its arguments
    with pytest.raises(InvalidParameterError, match=f"The '{match}' parameter of DPMM must be"):
        model.fit(X)
    assert not hasattr(model, "n_components_")  # nothing was fitted
    with pytest.raises(InvalidParameterError, match=match):
        DPMM(sF=0.5).set_params(**kwargs).partial_fit(X)


def test_unknown_parameter_names_raise():
    with pytest.raises(ValueError, match="Invalid parameter 'alpha' for estimator DPMM"):
        DPMM().set_params(alpha=1.0)
    with pytest.raises(TypeError, match="alpha"):
        DPMM(alpha=1.0)


def test_max_components_caps_births():
    X, _ = blobs(100, CENTERS5, seed=13)
    # five well separated groups: births stop exactly at the cap (a K that never grew would pass a mere <=)
    for cap in (3, 4):
        assert DPMM(max_components=cap, random_state=0).fit(X).n_components_ == cap
    assert DPMM(random_state=0).fit(X).n_components_ == 5


def test_delete_removes_an_empty_and_a_redundant_component_exactly():
    from sb3_melts.dpmm.moves import delete_moves

    X, _ = blobs(150, [[0, 0], [8, 0]], seed=14)
    R = np.zeros((300, 4))
    R[:150, 0] = 1.0
    R[150:, 1] = 0.9
    R[150:, 2] = 0.1  # a redundant copy holding 10 % of the second cluster
    # column 3 is empty
    state = MemoState(X, np.array([0, 150, 300]), R, np.arange(4), make_prior(2, 0.1), 5.0)
    L0 = state.L
    assert delete_moves(state, max_size=50.0, tol=0.0) == 2
    assert state.n_components == 2 and state.L > L0
    np.testing.assert_allclose(state.R.sum(1), 1.0)
    np.testing.assert_allclose(state.N, state.R.sum(0))
    np.testing.assert_allclose(state.Sxx, state.R.T @ (X * X))
    # a real cluster is not deleted
    assert delete_moves(state, max_size=1000.0, tol=0.0) == 0 and state.n_components == 2

"""The scikit-learn-style DPMM estimator: memoized online VB over fixed batches, with birth, merge and delete moves."""

from __future__ import annotations

import numbers
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from sb3_melts.dpmm.elbo import (
    LOG_2PI,
    NormalGammaPrior,
    Posterior,
    elbo_terms,
    expected_weights,
    global_step,
    local_step,
    make_prior,
)
from sb3_melts.dpmm.memo import MemoState
from sb3_melts.dpmm.moves import BirthSettings, delete_moves, merge_moves, sort_move, try_birth


_MAX_ABS = 1e100


def _is_real(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and bool(np.isfinite(v))


def _is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


_POSITIVE = (lambda v: _is_real(v) and v > 0, "a positive finite number")
_NON_NEGATIVE = (lambda v: _is_real(v) and v >= 0, "a non-negative finite number")
_COUNT = (lambda v: _is_int(v) and v >= 1, "an integer >= 1")
_STEPS = (lambda v: _is_int(v) and v >= 0, "an integer >= 0")
_LAP = (_is_int, "an integer (a 1-based lap number)")

# name -> (check, what a valid value is); used by the constructor, set_params, fit and load_state_dict
_PARAM_CHECKS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "gamma0": _POSITIVE,
    "sF": _POSITIVE,
    "ecov_mat": (lambda v: v in ("eye", "covdata"), "'eye' or 'covdata'"),
    "kappa0": _POSITIVE,
    "nu0": (lambda v: v is None or (_is_real(v) and v > 0), "None or a positive finite number"),
    "n_batches": _COUNT,
    "n_laps": _COUNT,
    "birth_start_lap": _LAP,
    "birth_stop_lap": _LAP,
    "merge_start_lap": _LAP,
    "n_fresh": (lambda v: _is_int(v) and v >= 2, "an integer >= 2 (a birth replaces one component by n_fresh)"),
    "birth_min_size": _NON_NEGATIVE,
    "birth_min_resp": (lambda v: _is_real(v) and 0 <= v < 1, "a number in [0, 1)"),
    "birth_kmeans_iters": _STEPS,
    "birth_refine_steps": _STEPS,
    "birth_extend_steps": _STEPS,
    "birth_reactivate_change": _NON_NEGATIVE,
    "birth_max_seed_points": _COUNT,
    "merge_tol": _NON_NEGATIVE,
    "max_merges_per_lap": _STEPS,
    "delete_max_size": _NON_NEGATIVE,
    "max_components": _COUNT,
    "warm_start": (lambda v: isinstance(v, bool), "a bool"),
    "random_state": (
        lambda v: v is None or isinstance(v, np.random.Generator) or (_is_int(v) and v >= 0),
        "None, a non-negative int or a numpy Generator",
    ),
}


def _split_uint128(value: int) -> np.ndarray:
    return np.array([int(value) >> 64, int(value) & 0xFFFFFFFFFFFFFFFF], dtype=np.uint64)


def _join_uint128(value: Any) -> int:
    if isinstance(value, numbers.Integral):  # state dicts written before the split into two uint64
        return int(value)
    high, low = (int(v) for v in np.asarray(value, dtype=np.uint64).reshape(2))
    return (high << 64) | low


class DPMM:
    """
    Dirichlet process mixture of diagonal Gaussians fitted by memoized online variational Bayes with birth, merge
    and delete moves (Hughes & Sudderth 2013, as in bnpy's ``memoVB`` with ``DPMixtureModel`` + ``DiagGauss``).

    The defaults are the values MELTS passes to bnpy (gamma0 = 5, sF = 0.1, 5 batches, 2 laps, births in lap 1 with
    4 fresh components and a minimum size of 16, merges in lap 2, one component at the start). The moves are stronger
    than bnpy's at those settings (see ``docs/dpmm.md``): birth proposals are extended to all points of their target
    before they are judged, merges are chained until none helps, empty components are deleted, and a warm refit
    (a second :meth:`fit`) always allows births.

    :param gamma0: concentration of the stick-breaking prior Beta(1, gamma0)
    :param sF: prior expected variance per dimension (bnpy's ``sF``): beta0 = sF * (nu0 - 2) so E[sigma^2] = sF
    :param ecov_mat: ``"eye"`` (E[Sigma] = sF I, MELTS) or ``"covdata"`` (sF * the data's variance per dimension,
        computed on the first fit and then kept fixed)
    :param kappa0: prior pseudo-count of the component means (prior mean m0 = 0)
    :param nu0: prior degrees of freedom; ``None`` (default) means D + 2, smaller values are raised to D + 2
    :param n_batches: number of fixed batches of the memoized pass (fewer when there are fewer points)
    :param n_laps: passes over the data per :meth:`fit`
    :param birth_start_lap: first lap (1-based) with birth moves
    :param birth_stop_lap: births happen in laps ``birth_start_lap <= lap < birth_stop_lap``
    :param merge_start_lap: merges happen at the end of every lap ``>= merge_start_lap``
    :param n_fresh: new components per birth proposal (bnpy's ``b_Kfresh``)
    :param birth_min_size: minimum mass of a birth target in a batch and of every new component
    :param birth_min_resp: minimum responsibility of the target's points that seed a proposal
    :param birth_kmeans_iters: Lloyd iterations of the proposal's k-means after k-means++ seeding
    :param birth_refine_steps: restricted local steps refining a proposal on its batch
    :param birth_extend_steps: restricted local steps on all of the target's points before the proposal is judged
    :param birth_reactivate_change: a target whose birth failed is retried once its size changed by this fraction
    :param birth_max_seed_points: at most this many of the batch's target points (drawn at random) seed and refine a
        proposal; the extension to all of the target's points follows
    :param merge_tol: an accepted merge may lower the ELBO by at most ``merge_tol * N * D`` (bnpy: 1e-6; 0 = never)
    :param max_merges_per_lap: the most merges accepted at the end of one lap
    :param delete_max_size: components lighter than this are offered a delete move at the end of every lap
    :param max_components: the most components (bnpy's ``Kmax``)
    :param warm_start: whether a second :meth:`fit` starts from the current clusters
    :param random_state: seed (int), ``np.random.Generator`` or ``None``
    """

    def __init__(
        self,
        gamma0: float = 5.0,
        sF: float = 0.1,
        ecov_mat: str = "eye",
        kappa0: float = 1e-4,
        nu0: float | None = None,
        n_batches: int = 5,
        n_laps: int = 2,
        birth_start_lap: int = 1,
        birth_stop_lap: int = 2,
        merge_start_lap: int = 2,
        n_fresh: int = 4,
        birth_min_size: float = 16.0,
        birth_min_resp: float = 0.1,
        birth_kmeans_iters: int = 10,
        birth_refine_steps: int = 3,
        birth_extend_steps: int = 2,
        birth_reactivate_change: float = 0.05,
        birth_max_seed_points: int = 2000,
        merge_tol: float = 0.0,
        max_merges_per_lap: int = 100,
        delete_max_size: float = 1000.0,
        max_components: int = 100,
        warm_start: bool = True,
        random_state: int | np.random.Generator | None = None,
    ) -> None:
        self.gamma0 = gamma0
        self.sF = sF
        self.ecov_mat = ecov_mat
        self.kappa0 = kappa0
        self.nu0 = nu0
        self.n_batches = n_batches
        self.n_laps = n_laps
        self.birth_start_lap = birth_start_lap
        self.birth_stop_lap = birth_stop_lap
        self.merge_start_lap = merge_start_lap
        self.n_fresh = n_fresh
        self.birth_min_size = birth_min_size
        self.birth_min_resp = birth_min_resp
        self.birth_kmeans_iters = birth_kmeans_iters
        self.birth_refine_steps = birth_refine_steps
        self.birth_extend_steps = birth_extend_steps
        self.birth_reactivate_change = birth_reactivate_change
        self.birth_max_seed_points = birth_max_seed_points
        self.merge_tol = merge_tol
        self.max_merges_per_lap = max_merges_per_lap
        self.delete_max_size = delete_max_size
        self.max_components = max_components
        self.warm_start = warm_start
        self.random_state = random_state
        self._check_params()
        self._rng: np.random.Generator | None = None
        self._prior: NormalGammaPrior | None = None
        self._stats: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._post: Posterior | None = None
        self._next_uid = 0
        self._uids: np.ndarray | None = None
        self._fail_size: dict[int, float] = {}
        self.n_fits_ = 0

    # ----------------------------------------------------------------------------------------------------------------
    # parameters
    # ----------------------------------------------------------------------------------------------------------------
    _PARAM_NAMES = tuple(_PARAM_CHECKS)

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """Constructor parameters (scikit-learn convention)."""
        return {name: getattr(self, name) for name in self._PARAM_NAMES}

    def set_params(self, **params: Any) -> DPMM:
        """Set constructor parameters (scikit-learn convention); they are validated."""
        for name in params:
            if name not in self._PARAM_NAMES:
                raise ValueError(f"Invalid parameter {name!r} for DPMM; valid parameters: {', '.join(self._PARAM_NAMES)}")
        old = {name: getattr(self, name) for name in params}
        for name, value in params.items():
            setattr(self, name, value)
        try:
            self._check_params()
        except ValueError:
            for name, value in old.items():  # an invalid value must not stay behind in a usable estimator
                setattr(self, name, value)
            raise
        return self

    def _check_params(self) -> None:
        for name, (is_valid, valid) in _PARAM_CHECKS.items():
            value = getattr(self, name)
            if not is_valid(value):
                raise ValueError(f"{name} must be {valid}, got {value!r}")

    def _birth_settings(self) -> BirthSettings:
        return BirthSettings(
            n_fresh=int(self.n_fresh),
            min_size=float(self.birth_min_size),
            min_resp=float(self.birth_min_resp),
            kmeans_iters=int(self.birth_kmeans_iters),
            refine_steps=int(self.birth_refine_steps),
            extend_steps=int(self.birth_extend_steps),
            reactivate_change=float(self.birth_reactivate_change),
            max_components=int(self.max_components),
            max_seed_points=int(self.birth_max_seed_points),
        )

    def _get_rng(self) -> np.random.Generator:
        if self._rng is None:
            rs = self.random_state
            self._rng = rs if isinstance(rs, np.random.Generator) else np.random.default_rng(rs)
        return self._rng

    # ----------------------------------------------------------------------------------------------------------------
    # input validation
    # ----------------------------------------------------------------------------------------------------------------
    def _validate_X(self, X: Any, fitting: bool) -> np.ndarray:
        not_numeric = "X must be a numeric array of shape (n_samples, n_features): {}"
        try:
            X = np.asarray(X)
        except (TypeError, ValueError, RuntimeError) as exc:  # RuntimeError: a torch tensor that requires grad
            raise ValueError(not_numeric.format(exc)) from None
        if np.iscomplexobj(X):
            raise ValueError("X is complex; a DPMM of real Gaussians needs real-valued data (split real and imaginary parts)")
        try:
            X = X.astype(np.float64, copy=False)
        except (TypeError, ValueError) as exc:
            raise ValueError(not_numeric.format(exc)) from None
        if X.ndim != 2:
            hint = " (use X.reshape(-1, 1) for one feature or X.reshape(1, -1) for one sample)" if X.ndim == 1 else ""
            raise ValueError(f"X must be 2-D of shape (n_samples, n_features), got shape {X.shape}{hint}")
        if X.shape[0] == 0:
            raise ValueError("X has 0 samples; at least one is needed")
        if X.shape[1] == 0:
            raise ValueError("X has 0 features; at least one is needed")
        if not np.all(np.isfinite(X)):
            bad = int(np.sum(~np.isfinite(X).all(axis=1)))
            raise ValueError(f"X contains NaN or infinity ({bad} of {X.shape[0]} rows); clean the input first")
        if np.max(np.abs(X)) > _MAX_ABS:
            # squares (the sufficient statistics) would overflow float64
            raise ValueError(f"X has values of magnitude above {_MAX_ABS:g}; rescale the data before fitting")
        if self._post is not None and (not fitting or self.warm_start) and X.shape[1] != self.n_features_in_:
            raise ValueError(
                f"X has {X.shape[1]} features, but this DPMM was fitted with {self.n_features_in_} features"
                + (" (set warm_start=False to refit from scratch on new dimensions)" if fitting else "")
            )
        return X

    def __sklearn_is_fitted__(self) -> bool:
        return self._post is not None

    def __sklearn_tags__(self) -> Any:
        # scikit-learn asks for these in Pipeline, GridSearchCV and check_is_fitted; it is loaded by then, so
        # importing it here costs nothing and keeps `import sb3_melts.dpmm` free of scikit-learn
        from sklearn.utils import Tags, TargetTags

        return Tags(
            estimator_type="clusterer", target_tags=TargetTags(required=False), non_deterministic=self.random_state is None
        )

    def _check_fitted(self) -> Posterior:
        if self._post is None:
            raise RuntimeError("This DPMM instance is not fitted yet; call fit(X) before using this method")
        return self._post

    # ----------------------------------------------------------------------------------------------------------------
    # fitting
    # ----------------------------------------------------------------------------------------------------------------
    def fit(self, X: np.ndarray, y: Any = None) -> DPMM:
        """
        Fit on X (n_samples, n_features) for ``n_laps`` memoized laps.

        From the second call on (with ``warm_start=True``), the fit starts from the current clusters: every point
        first gets responsibilities under the current posterior, whose statistics then replace the old ones (so no
        data accumulate across calls), and births are allowed in the first lap so that a new group gets its own
        cluster. The prior stays the one of the first fit.

        :param X: data, shape (n_samples, n_features)
        :param y: ignored (unsupervised); accepted for scikit-learn pipelines
        :return: self
        """
        self._check_params()
        X = self._validate_X(X, fitting=True)
        laps = [(lap, self.birth_start_lap <= lap < self.birth_stop_lap, lap >= self.merge_start_lap)
                for lap in range(1, self.n_laps + 1)]  # fmt: skip
        self._run(X, laps)
        return self

    def fit_predict(self, X: np.ndarray, y: Any = None) -> np.ndarray:
        """
        :meth:`fit` then :meth:`predict` on the same data (scikit-learn's ``ClusterMixin``).

        :param X: data, shape (n_samples, n_features)
        :param y: ignored
        :return: shape (n_samples,), cluster ids
        """
        return self.fit(X).predict(X)

    def partial_fit(self, X: np.ndarray, y: Any = None) -> DPMM:
        """
        One warm-started lap over X with births and merges both allowed (a cold start on the first call).

        Like :meth:`fit`, the model's statistics afterwards describe X only; use it to follow a stream chunk by chunk
        at one lap per chunk.

        :param X: data, shape (n_samples, n_features); on a fitted model it must have ``n_features_in_`` features
        :param y: ignored
        :return: self
        """
        self._check_params()
        if self._post is not None and np.ndim(X) == 2 and np.shape(X)[1] != self.n_features_in_:
            raise ValueError(
                f"X has {np.shape(X)[1]} features, but this DPMM was fitted with {self.n_features_in_} features; "
                "partial_fit cannot change the dimension"
            )
        X = self._validate_X(X, fitting=True)
        self._run(X, [(1, True, True)], force_warm=True)
        return self

    def _run(self, X: np.ndarray, laps: list[tuple[int, bool, bool]], force_warm: bool = False) -> None:
        rng = self._get_rng()
        n, d = X.shape
        warm = self._post is not None and (self.warm_start or force_warm) and d == self.n_features_in_
        if not warm:
            self._prior = make_prior(d, self.sF, self.kappa0, self.nu0, self.ecov_mat, X)
            self.n_features_in_ = d
            self._next_uid = 0
        assert self._prior is not None
        # Failure records (component uid -> its size when its birth failed) live for one fit: the data change between
        # fits. bnpy keeps them per batch; per component is cheaper and, with the size-change rule, as effective.
        self._fail_size = {}
        n_batches = min(int(self.n_batches), n)
        if n_batches < self.n_batches:
            warnings.warn(
                f"DPMM: only {n} points for n_batches={self.n_batches}; using {n_batches} batches", UserWarning, stacklevel=3
            )
        perm = rng.permutation(n)
        Xp = X[perm]
        bounds = np.linspace(0, n, n_batches + 1).round().astype(np.int64)
        if warm:
            assert self._post is not None and self._uids is not None
            resp, _ = local_step(Xp, self._post)
            uids = self._uids
        else:
            resp = np.ones((n, 1))
            uids = np.array([self._take_uids(1)[0]])
        state = MemoState(Xp, bounds, resp, uids, self._prior, float(self.gamma0))
        trace = [state.L]
        cfg = self._birth_settings()
        merge_tol = float(self.merge_tol) * n * d

        def record() -> None:
            trace.append(state.L)

        for _lap, births, merges in laps:
            for b in rng.permutation(n_batches):
                state.visit(int(b))
                record()
                if births:
                    if sort_move(state):
                        record()
                    self._births_on_batch(state, int(b), cfg, rng, record)
            if delete_moves(state, float(self.delete_max_size), merge_tol):
                record()
            if merges:
                n_merged = merge_moves(state, merge_tol, int(self.max_merges_per_lap), self._next_uid)
                if n_merged:
                    self._take_uids(n_merged)
                    record()
            if sort_move(state):
                record()
        self._finish(state, trace)

    def _take_uids(self, count: int) -> np.ndarray:
        out = np.arange(self._next_uid, self._next_uid + count)
        self._next_uid += count
        return out

    def _births_on_batch(
        self, state: MemoState, b: int, cfg: BirthSettings, rng: np.random.Generator, record: Callable[[], None]
    ) -> None:
        """Offer a birth to every eligible component of batch b, biggest first (bnpy's target planning)."""
        by_size = np.argsort(-state.Nb[b], kind="stable")
        eligible = [int(state.uids[j]) for j in by_size if state.Nb[b, j] >= cfg.min_size]
        for uid in eligible:
            if state.n_components >= cfg.max_components:
                break
            where = np.flatnonzero(state.uids == uid)
            if where.size == 0:
                continue
            k = int(where[0])
            size = float(state.N[k])
            failed_at = self._fail_size.get(uid)
            if failed_at is not None and abs(size - failed_at) <= cfg.reactivate_change * max(failed_at, 1e-12):
                continue
            added = try_birth(state, k, b, cfg, rng, self._next_uid)
            if added:
                self._take_uids(added)
                self._fail_size.pop(uid, None)
                record()
            else:
                self._fail_size[uid] = size

    def _finish(self, state: MemoState, trace: list[float]) -> None:
        self._stats = (state.N.copy(), state.Sx.copy(), state.Sxx.copy(), state.H.copy())
        self._uids = state.uids.copy()
        self._post = state.post
        self.elbo_ = float(state.L)
        self.elbo_trace_ = [float(v) for v in trace]
        self.n_fits_ += 1
        self._set_public_attributes()

    def _set_public_attributes(self) -> None:
        post = self._post
        assert post is not None and self._stats is not None
        self.n_components_ = int(post.n_components)
        self.weights_ = expected_weights(post.eta1, post.eta0)
        self.means_ = post.m.copy()
        self.covariances_ = post.expected_var.copy()
        self.counts_ = self._stats[0].copy()

    # ----------------------------------------------------------------------------------------------------------------
    # inference
    # ----------------------------------------------------------------------------------------------------------------
    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """
        Responsibilities r_nk proportional to exp(E[log pi_k] + E[log N(x_n | k)]) (bnpy's ``calc_local_params``).

        :param X: data, shape (n_samples, n_features)
        :return: shape (n_samples, n_components_), rows sum to 1
        """
        post = self._check_fitted()
        X = self._validate_X(X, fitting=False)
        resp, _ = local_step(X, post)
        return resp

    def predict(self, X: np.ndarray) -> np.ndarray:
        """
        Most likely cluster of every point (argmax of :meth:`predict_proba`).

        :param X: data, shape (n_samples, n_features)
        :return: shape (n_samples,), ints in [0, n_components_)
        """
        return np.argmax(self.predict_proba(X), axis=1).astype(np.int64)

    def score_samples(self, X: np.ndarray) -> np.ndarray:
        """
        Log-density of every point under the plug-in mixture sum_k weights_k N(x | means_k, diag covariances_k).

        :param X: data, shape (n_samples, n_features)
        :return: shape (n_samples,)
        """
        self._check_fitted()
        X = self._validate_X(X, fitting=False)
        var = self.covariances_
        log_det = np.sum(np.log(var), axis=1)
        prec = 1.0 / var
        quad = (X * X) @ prec.T - 2.0 * X @ (self.means_ * prec).T + np.sum(self.means_**2 * prec, axis=1)[None, :]
        log_p = np.log(self.weights_)[None, :] - 0.5 * (X.shape[1] * LOG_2PI + log_det[None, :] + quad)
        top = np.max(log_p, axis=1, keepdims=True)
        return (top + np.log(np.sum(np.exp(log_p - top), axis=1, keepdims=True)))[:, 0]

    def score(self, X: np.ndarray, y: Any = None) -> float:
        """Mean log-density per point (scikit-learn convention; ``y`` is ignored)."""
        return float(np.mean(self.score_samples(X)))

    def elbo_terms(self) -> dict[str, float]:
        """The fitted ELBO split into ``data``, ``alloc`` and ``entropy`` (and ``total`` == ``elbo_``)."""
        self._check_fitted()
        assert self._prior is not None and self._stats is not None
        return elbo_terms(self._prior, float(self.gamma0), *self._stats)

    # ----------------------------------------------------------------------------------------------------------------
    # persistence
    # ----------------------------------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """
        Everything needed to restore the fitted model, as plain numpy arrays and python scalars (no pickle needed).

        The random generator's state is included (when it is numpy's default PCG64) so that a restored model
        continues with the same draws.
        """
        post = self._check_fitted()
        assert self._prior is not None and self._stats is not None and self._uids is not None
        del post
        state: dict[str, Any] = {f"param_{k}": v for k, v in self.get_params().items() if k != "random_state"}
        # None and 128-bit ints would become object arrays in np.savez (unloadable without pickle): NaN / -1 / uint64s
        state["param_nu0"] = np.nan if self.nu0 is None else self.nu0
        rs = self.random_state
        state["param_random_state"] = int(rs) if isinstance(rs, numbers.Integral) else -1
        state.update(
            n_features_in=int(self.n_features_in_),
            prior_nu=float(self._prior.nu),
            prior_kappa=float(self._prior.kappa),
            prior_m=self._prior.m.copy(),
            prior_beta=self._prior.beta.copy(),
            counts=self._stats[0].copy(),
            sum_x=self._stats[1].copy(),
            sum_xx=self._stats[2].copy(),
            entropy=self._stats[3].copy(),
            uids=self._uids.copy(),
            next_uid=int(self._next_uid),
            elbo=float(self.elbo_),
            elbo_trace=np.asarray(self.elbo_trace_, dtype=np.float64),
            n_fits=int(self.n_fits_),
        )
        rng_state = self._get_rng().bit_generator.state
        if rng_state.get("bit_generator") == "PCG64":
            state.update(
                rng_state=_split_uint128(rng_state["state"]["state"]),
                rng_inc=_split_uint128(rng_state["state"]["inc"]),
                rng_has_uint32=int(rng_state["has_uint32"]),
                rng_uinteger=int(rng_state["uinteger"]),
            )
        return state

    def load_state_dict(self, state: dict[str, Any]) -> DPMM:
        """
        Restore a model saved by :meth:`state_dict` (hyperparameters included).

        :param state: the dict
        :return: self
        """
        # 0-d arrays come back from np.load(...) of a saved state dict
        state = {k: v.item() if isinstance(v, np.ndarray) and v.ndim == 0 else v for k, v in state.items()}
        required = ("n_features_in", "prior_nu", "prior_kappa", "prior_m", "prior_beta", "counts", "sum_x", "sum_xx",
                    "entropy", "uids")  # fmt: skip
        missing = [k for k in required if k not in state]
        if missing:
            raise ValueError(f"state dict is missing keys {missing}; it must come from DPMM.state_dict()")
        params = {k[len("param_") :]: v for k, v in state.items() if k.startswith("param_")}
        rs = params.pop("random_state", None)
        for k, v in params.items():
            if k in self._PARAM_NAMES:
                v = v.item() if isinstance(v, np.generic) else v
                if k == "nu0" and v is not None and np.isnan(v):
                    v = None
                setattr(self, k, v)
        if rs is not None and int(rs) >= 0:
            self.random_state = int(rs)
        self._check_params()
        d = int(state["n_features_in"])
        counts = np.asarray(state["counts"], dtype=np.float64)
        sx = np.asarray(state["sum_x"], dtype=np.float64).reshape(-1, d)
        sxx = np.asarray(state["sum_xx"], dtype=np.float64).reshape(-1, d)
        ent = np.asarray(state["entropy"], dtype=np.float64)
        if not (counts.shape[0] == sx.shape[0] == sxx.shape[0] == ent.shape[0] >= 1):
            raise ValueError("state dict statistics have inconsistent numbers of components")
        self._prior = NormalGammaPrior(
            nu=float(state["prior_nu"]),
            kappa=float(state["prior_kappa"]),
            m=np.asarray(state["prior_m"], dtype=np.float64).copy(),
            beta=np.asarray(state["prior_beta"], dtype=np.float64).copy(),
        )
        self.n_features_in_ = d
        self._stats = (counts.copy(), sx.copy(), sxx.copy(), ent.copy())
        self._uids = np.asarray(state["uids"], dtype=np.int64).copy()
        self._next_uid = int(state.get("next_uid", int(self._uids.max()) + 1))
        self._post = global_step(self._prior, float(self.gamma0), counts, sx, sxx)
        self.elbo_ = float(state.get("elbo", np.nan))
        self.elbo_trace_ = [float(v) for v in np.asarray(state.get("elbo_trace", []), dtype=np.float64)]
        self.n_fits_ = int(state.get("n_fits", 1))
        self._rng = np.random.default_rng(self.random_state if isinstance(self.random_state, numbers.Integral) else None)
        if "rng_state" in state:
            self._rng.bit_generator.state = {
                "bit_generator": "PCG64",
                "state": {"state": _join_uint128(state["rng_state"]), "inc": _join_uint128(state["rng_inc"])},
                "has_uint32": int(state["rng_has_uint32"]),
                "uinteger": int(state["rng_uinteger"]),
            }
        self._set_public_attributes()
        return self

    def __repr__(self) -> str:
        defaults = DPMM.__new__(DPMM)
        DPMM.__init__(defaults)
        changed = [
            f"{k}={v!r}" for k, v in self.get_params().items() if v is not getattr(defaults, k) and v != getattr(defaults, k)
        ]
        return f"DPMM({', '.join(changed)})"

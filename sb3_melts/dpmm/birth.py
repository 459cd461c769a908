"""
The birth move on a :class:`~sb3_melts.dpmm.memo.MemoState`: replace one component by up to ``n_fresh`` new ones.

The proposal is seeded on one batch, extended to every point of its target in the whole data set and judged by the
full ELBO (bnpy's strict test: accepted iff it rises), so an accepted birth never lowers the ELBO.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sb3_melts.dpmm import full_cov
from sb3_melts.dpmm.elbo import (
    LOG_2PI,
    NormalGammaPrior,
    elbo_alloc,
    expected_loglik,
    global_step,
    log_normalizer,
    normalize_log_rows,
)
from sb3_melts.dpmm.memo import MemoState

# Points whose responsibility for a birth target is below this keep it on one of the new components (the
# "remainder"): their share is exact, it just is not re-optimised, which saves a pass over all N points per proposal.
EXTEND_MIN_RESP = 1e-4


@dataclass(frozen=True)
class BirthSettings:
    """Birth-move settings (bnpy names in brackets)."""

    n_fresh: int  # new components per proposal [b_Kfresh]
    min_size: float  # min mass of a target in the batch and of every new component [b_minNumAtoms*]
    min_resp: float  # min responsibility of a target atom used to seed the proposal [b_minRespForEachTargetAtom]
    kmeans_iters: int  # Lloyd iterations after k-means++ seeding [b_NiterForBregmanKMeans]
    refine_steps: int  # restricted local/global steps on the batch [b_nRefineSteps]
    extend_steps: int  # restricted steps on all of the target's points before judging the proposal
    reactivate_change: float  # retry a failed target once its size changed by this fraction
    max_components: int  # Kmax
    max_seed_points: int = 2000  # at most this many batch atoms seed and refine a proposal


# --------------------------------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------------------------------
def _weighted_stats(r: np.ndarray, X: np.ndarray, X2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return r.sum(0), r.T @ X, r.T @ X2


def _sample_index(p: np.ndarray, rng: np.random.Generator) -> int:
    c = np.cumsum(p)
    return int(min(np.searchsorted(c, rng.random() * c[-1], side="right"), len(p) - 1))


def weighted_kmeans(Z: np.ndarray, w: np.ndarray, n_clusters: int, n_iter: int, rng: np.random.Generator) -> np.ndarray:
    """
    Weighted k-means++ seeding followed by Lloyd iterations (the cheap proposal of a birth).

    :param Z: points (already standardised by the target's scale), shape (n, D)
    :param w: weights, shape (n,)
    :param n_clusters: the number of seeds asked for (fewer when the points have fewer distinct values)
    :param n_iter: Lloyd iterations
    :param rng: random generator
    :return: hard labels in [0, J), J <= n_clusters, every label used
    """
    first = _sample_index(w, rng)
    centers = [Z[first]]
    d2 = np.sum((Z - Z[first]) ** 2, axis=1)
    for _ in range(1, n_clusters):
        pw = w * d2
        if not np.sum(pw) > 0.0:
            break  # every point coincides with a seed
        idx = _sample_index(pw, rng)
        centers.append(Z[idx])
        d2 = np.minimum(d2, np.sum((Z - Z[idx]) ** 2, axis=1))
    C = np.array(centers)
    z2 = np.sum(Z * Z, axis=1, keepdims=True)
    labels = np.zeros(len(Z), dtype=np.int64)
    for it in range(n_iter + 1):
        dist = z2 - 2.0 * Z @ C.T + np.sum(C * C, axis=1)[None, :]
        labels = np.argmin(dist, axis=1)
        mass = np.bincount(labels, weights=w, minlength=len(C))
        used = mass > 0
        if it == n_iter:
            break
        C = (np.eye(len(C))[labels] * w[:, None]).T @ Z
        C = C[used] / mass[used, None]
    _, labels = np.unique(labels, return_inverse=True)
    return labels


def _restricted_resp(
    X: np.ndarray,
    X2: np.ndarray,
    r_target: np.ndarray,
    prior: NormalGammaPrior,
    gamma0: float,
    N: np.ndarray,
    Sx: np.ndarray,
    Sxx: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Restricted local step: redistribute each point's target responsibility over the new components only."""
    post = global_step(prior, gamma0, N, Sx, Sxx)
    log_w = np.log(N + 1e-3) - np.log(np.sum(N + 1e-3))
    S, log_S = normalize_log_rows(expected_loglik(X, post, X2) + log_w[None, :])
    return r_target[:, None] * S, log_S


# --------------------------------------------------------------------------------------------------------------------
# birth
# --------------------------------------------------------------------------------------------------------------------
def try_birth(state: MemoState, k: int, b: int, cfg: BirthSettings, rng: np.random.Generator, next_uid: int) -> int:
    """
    Propose to replace component ``k`` by up to ``n_fresh`` new ones; accept iff the whole-data ELBO rises.

    The proposal is seeded by weighted k-means++ on the target's atoms in batch ``b``, refined there by restricted
    local steps, then extended to every point of the target in the whole data set by vectorised restricted steps, and
    cleaned up by merging new components while that raises the ELBO. So it is judged with exact whole-data statistics.

    :param state: the memoized state (changed in place when accepted)
    :param k: index of the target component
    :param b: batch whose atoms seed the proposal
    :param cfg: birth settings
    :param rng: random generator
    :param next_uid: first free component uid
    :return: the number of components added (0 when rejected)
    """
    n_fresh = min(cfg.n_fresh, cfg.max_components - state.n_components + 1)
    if n_fresh < 2:
        return 0
    seeded = _seed_on_batch(state, k, b, n_fresh, cfg, rng)
    if seeded is None:
        return 0
    target = _TargetAtoms(state, k)
    RA = _extend_to_target(state, target, *seeded, cfg, rng)
    if RA is None:
        return 0
    RA, stats, L_prop = _cleanup(RA, target, _ProposalScore(state, k, target))
    if not L_prop > state.L:
        return 0
    return _accept_birth(state, k, target, RA, stats, next_uid)


def _seed_on_batch(
    state: MemoState, k: int, b: int, n_fresh: int, cfg: BirthSettings, rng: np.random.Generator
) -> tuple[np.ndarray, tuple[np.ndarray, ...]] | None:
    """k-means++ seeds on the target's atoms in batch b, refined there; returns (atom weights, new components' stats)."""
    sl = state.batch(b)
    rb = state.R[sl, k]
    seed_mask = rb > cfg.min_resp
    w = rb[seed_mask]
    if w.size < 2:
        return None
    Xb, X2b = state.X[sl][seed_mask], state.X2[sl][seed_mask]
    if w.size > cfg.max_seed_points:
        # The seed only has to find the modes; its refinement on all of the target's points comes later.
        pick = rng.choice(w.size, cfg.max_seed_points, replace=False)
        w, Xb, X2b = w[pick], Xb[pick], X2b[pick]
    labels = weighted_kmeans(Xb / np.sqrt(state.post.expected_var[k]), w, n_fresh, cfg.kmeans_iters, rng)
    if labels.max() < 1:
        return None
    stats = _weighted_stats(w[:, None] * np.eye(labels.max() + 1)[labels], Xb, X2b)
    for _ in range(cfg.refine_steps):
        keep = stats[0] > 1.0
        if keep.sum() < 2:
            return None
        r = _restricted_resp(Xb, X2b, w, state.prior, state.gamma0, *(s[keep] for s in stats))[0]
        stats = _weighted_stats(r, Xb, X2b)
    return w, stats


class _TargetAtoms:
    """The target's points with responsibility above EXTEND_MIN_RESP, and what the rest of its mass holds."""

    def __init__(self, state: MemoState, k: int) -> None:
        self.rows = np.flatnonzero(state.R[:, k] > EXTEND_MIN_RESP)
        self.r = state.R[self.rows, k]
        self.X, self.X2 = state.X[self.rows], state.X2[self.rows]
        h_atoms = -np.sum(self.r * np.log(self.r))
        floor = full_cov.moment_floor(state.X.shape[1]) if state.prior.full else 0.0  # off-diagonals may be negative
        # The remainder stays, as a whole, on one new component (the largest): exact, and no pass over all N points.
        self.rem = (
            max(state.N[k] - self.r.sum(), 0.0),
            state.Sx[k] - self.r @ self.X,
            np.maximum(state.Sxx[k] - self.r @ self.X2, floor),
            max(state.H[k] - h_atoms, 0.0),
        )


def _extend_to_target(
    state: MemoState,
    target: _TargetAtoms,
    w: np.ndarray,
    stats: tuple[np.ndarray, ...],
    cfg: BirthSettings,
    rng: np.random.Generator,
) -> np.ndarray | None:
    """
    Restricted steps over the whole target: the intermediate ones on a random subset of its points (statistics scaled
    up to the whole target), the last one on all of them, so the proposal that is judged is exact.
    """
    prior, gamma0 = state.prior, state.gamma0
    r_all = target.r
    n_sub = 4 * cfg.max_seed_points
    sub = rng.choice(r_all.size, n_sub, replace=False) if r_all.size > n_sub else np.arange(r_all.size)
    XS, X2S, rS = target.X[sub], target.X2[sub], r_all[sub]
    frac = max(r_all.sum(), 1e-12) / max(w.sum(), 1e-12)
    stats = tuple(s * frac for s in stats)
    frac_sub = max(r_all.sum(), 1e-12) / max(rS.sum(), 1e-12)
    for _ in range(cfg.extend_steps - 1):
        keep = stats[0] >= cfg.min_size
        if keep.sum() < 2:
            return None
        RS = _restricted_resp(XS, X2S, rS, prior, gamma0, *(s[keep] for s in stats))[0]
        stats = tuple(s * frac_sub for s in _weighted_stats(RS, XS, X2S))
    while True:
        keep = stats[0] >= cfg.min_size
        if keep.sum() < 2:
            return None
        RA = _restricted_resp(target.X, target.X2, r_all, prior, gamma0, *(s[keep] for s in stats))[0]
        stats = _weighted_stats(RA, target.X, target.X2)
        if np.all(stats[0] >= cfg.min_size):
            return RA


class _ProposalScore:
    """
    Whole-data ELBO of "component k replaced by new components" from the new components' statistics.

    L_data and L_entropy are sums over components, so the kept rows contribute a constant; L_alloc is evaluated with
    all components sorted by size (the order the state is put in on acceptance).
    """

    def __init__(self, state: MemoState, k: int, target: _TargetAtoms) -> None:
        prior, post = state.prior, state.post
        others = np.delete(np.arange(state.n_components), k)
        self.prior, self.gamma0, self.rem = prior, state.gamma0, target.rem
        self.c0 = float(log_normalizer(np.array([prior.nu]), prior.beta[None, :], np.array([prior.kappa]))[0])
        c_o = log_normalizer(post.nu[others], post.beta[others], post.kappa[others])
        self.N_others = state.N[others]
        self.const = float(np.sum(self.c0 - c_o) - 0.5 * prior.dim * LOG_2PI * np.sum(self.N_others) + np.sum(state.H[others]))

    def with_remainder(self, stats: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        out = tuple(s.copy() for s in stats)
        j_rem = int(np.argmax(out[0]))
        for arr, extra in zip(out, self.rem, strict=True):
            arr[j_rem] += extra
        return out

    def __call__(self, stats: tuple[np.ndarray, ...]) -> float:
        Nn, Sxn, Sxxn, Hn = self.with_remainder(stats)
        post_n = global_step(self.prior, self.gamma0, Nn, Sxn, Sxxn)
        c_n = log_normalizer(post_n.nu, post_n.beta, post_n.kappa)
        data_n = float(np.sum(self.c0 - c_n) - 0.5 * self.prior.dim * LOG_2PI * np.sum(Nn))
        alloc = float(elbo_alloc(-np.sort(-np.concatenate((self.N_others, Nn))), self.gamma0))
        return self.const + data_n + float(np.sum(Hn)) + alloc


def _cleanup(RA: np.ndarray, target: _TargetAtoms, score: _ProposalScore) -> tuple[np.ndarray, tuple[np.ndarray, ...], float]:
    """Greedily merge pairs of new components while that raises the ELBO (exact merged entropy on the atoms)."""
    H = -np.sum(RA * np.log(np.maximum(RA, 1e-300)), axis=0)
    stats = (*_weighted_stats(RA, target.X, target.X2), H)
    L_prop = score(stats)
    while RA.shape[1] > 2:
        best_L, best = L_prop, None
        for i in range(RA.shape[1]):
            for j in range(i + 1, RA.shape[1]):
                st_m = tuple(np.delete(s, j, axis=0) for s in stats)
                for s_m, s in zip(st_m, stats, strict=True):
                    s_m[i] = s[i] + s[j]
                # merging never raises the entropy: with H_i + H_j kept this is an upper bound of the merged ELBO
                if not score(st_m) > best_L:
                    continue
                merged = RA[:, i] + RA[:, j]
                st_m[3][i] = -np.sum(merged * np.log(np.maximum(merged, 1e-300)))
                L_m = score(st_m)
                if L_m > best_L:
                    best_L, best = L_m, (i, j, st_m)
        if best is None:
            break
        i, j, stats = best
        L_prop = best_L
        merged = RA[:, i] + RA[:, j]
        RA = np.delete(RA, j, axis=1)
        RA[:, i] = merged
    return RA, stats, L_prop


def _accept_birth(
    state: MemoState, k: int, target: _TargetAtoms, RA: np.ndarray, stats: tuple[np.ndarray, ...], next_uid: int
) -> int:
    """
    Write an accepted proposal: the remainder component takes column k (its non-atom rows keep their
    responsibility), the others are appended, and the state is put in decreasing-size order, as it was evaluated.
    """
    j_rem = int(np.argmax(stats[0]))
    new_cols = [j for j in range(RA.shape[1]) if j != j_rem]
    n_new = len(new_cols)
    state.R[target.rows, k] = RA[:, j_rem]
    extra = np.zeros((state.R.shape[0], n_new))
    extra[target.rows] = RA[:, new_cols]
    state.R = np.ascontiguousarray(np.hstack((state.R, extra)))
    state.uids = np.concatenate((state.uids, np.arange(next_uid, next_uid + n_new)))
    B, D = state.n_batches, state.X.shape[1]
    state.Nb = np.hstack((state.Nb, np.zeros((B, n_new))))
    state.Sxb = np.concatenate((state.Sxb, np.zeros((B, n_new, D))), axis=1)
    state.Sxxb = np.concatenate((state.Sxxb, np.zeros((B, n_new, state.X2.shape[1]))), axis=1)
    state.Hb = np.hstack((state.Hb, np.zeros((B, n_new))))
    state.recompute_columns(np.concatenate(([k], np.arange(state.n_components - n_new, state.n_components))))
    state.permute(state.sorted_order())
    return n_new

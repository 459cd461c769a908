"""
Merge, delete and sort moves on a :class:`~sb3_melts.dpmm.memo.MemoState` (the birth move is in ``birth.py``).

Every move builds a complete candidate state (responsibilities of all points, hence exact whole-data statistics and
entropy), evaluates its full ELBO and is accepted only by bnpy's tests: a merge, delete or sort iff the ELBO does not
fall. The accepted state replaces the old one, so the ELBO never decreases.
"""

from __future__ import annotations

import numpy as np

from sb3_melts.dpmm.elbo import elbo_alloc, expected_log_pi, expected_loglik, normalize_log_rows, pair_merge_data_gain
from sb3_melts.dpmm.memo import MemoState

# Points whose responsibility for a deleted component is below this give it to their most responsible component.
DELETE_TAIL_RESP = 1e-8


# --------------------------------------------------------------------------------------------------------------------
# sort
# --------------------------------------------------------------------------------------------------------------------
def sort_move(state: MemoState) -> bool:
    """Reorder the components by decreasing size if that does not lower the ELBO (it raises L_alloc)."""
    order = state.sorted_order()
    if np.array_equal(order, np.arange(state.n_components)):
        return False
    L_sorted, _ = state.elbo_of(state.N[order], state.Sx[order], state.Sxx[order], state.H[order])
    if L_sorted >= state.L:
        state.permute(order)
        return True
    return False


# --------------------------------------------------------------------------------------------------------------------
# merge
# --------------------------------------------------------------------------------------------------------------------
def _merged_entropy_per_batch(state: MemoState, a: int, b: int) -> np.ndarray:
    out = np.empty(state.n_batches)
    for t in range(state.n_batches):
        sl = state.batch(t)
        r = state.R[sl, a] + state.R[sl, b]
        out[t] = -np.sum(r * np.log(np.maximum(r, 1e-300)))
    return out


def merge_moves(state: MemoState, tol: float, max_merges: int, next_uid: int) -> int:
    """
    Greedy merges, ranked by an upper bound of the ELBO gain, each accepted iff the exact ELBO does not fall.

    The bound is the exact change of L_data + L_alloc (with the merged state sorted by size) and no entropy loss
    (merging never raises the entropy); the exact merged entropy is computed from the stored responsibilities only for
    pairs whose bound passes, and cached by uid pair. After every accepted merge the ranking is redone, so chains of
    merges (three duplicates into one) happen in the same lap.

    :param state: the memoized state (changed in place)
    :param tol: an accepted merge may lower the ELBO by at most this (absolute; 0 = never)
    :param max_merges: the most merges in this call
    :param next_uid: first free component uid (a merged component gets a new uid)
    :return: the number of merges accepted
    """
    cache: dict[tuple[int, int], np.ndarray] = {}
    n_merged = 0
    while n_merged < max_merges and state.n_components >= 2:
        K = state.n_components
        N, Sx, Sxx, H = state.N, state.Sx, state.Sxx, state.H
        gain = pair_merge_data_gain(state.prior, N, Sx, Sxx)
        ia, ib = np.triu_indices(K, 1)
        Nm = np.tile(N, (len(ia), 1))
        rows = np.arange(len(ia))
        Nm[rows, ia] += N[ib]
        Nm[rows, ib] = -1.0
        Nm = -np.sort(-Nm, axis=1)[:, : K - 1]
        d_alloc = elbo_alloc(Nm, state.gamma0) - elbo_alloc(N, state.gamma0)
        bound = gain[ia, ib] + d_alloc
        cand = np.flatnonzero(bound >= -tol)
        cand = cand[np.argsort(-bound[cand], kind="stable")]
        accepted = False
        for p in cand:
            a, b = int(ia[p]), int(ib[p])
            key = (int(state.uids[a]), int(state.uids[b]))
            if key not in cache:
                cache[key] = _merged_entropy_per_batch(state, a, b)
            Hab = cache[key]
            L_prop = state.L + bound[p] + (Hab.sum() - H[a] - H[b])
            if L_prop >= state.L - tol:
                _apply_merge(state, a, b, Hab, next_uid + n_merged)
                n_merged += 1
                accepted = True
                break
        if not accepted:
            break
    return n_merged


def _apply_merge(state: MemoState, a: int, b: int, Hab: np.ndarray, uid: int) -> None:
    state.R[:, a] += state.R[:, b]
    state.Nb[:, a] += state.Nb[:, b]
    state.Sxb[:, a] += state.Sxb[:, b]
    state.Sxxb[:, a] += state.Sxxb[:, b]
    state.Hb[:, a] = Hab
    state.uids[a] = uid
    keep = np.delete(np.arange(state.n_components), b)
    state.permute(keep)
    state.permute(state.sorted_order())


# --------------------------------------------------------------------------------------------------------------------
# delete
# --------------------------------------------------------------------------------------------------------------------
def delete_moves(state: MemoState, max_size: float, tol: float) -> int:
    """
    Delete components lighter than ``max_size``, smallest first: each point's responsibility for the deleted
    component is redistributed over the others by a restricted local step (points where it is below
    ``DELETE_TAIL_RESP`` give it to their most responsible component instead, which is exact and needs no likelihood);
    accepted iff the ELBO does not fall (an empty component always goes).

    :param state: the memoized state (changed in place)
    :param max_size: components lighter than this are candidates
    :param tol: an accepted delete may lower the ELBO by at most this (absolute)
    :return: the number of components deleted
    """
    n_deleted = 0
    tried: set[int] = set()
    while state.n_components >= 2:
        small = [k for k in np.argsort(state.N, kind="stable") if state.N[k] < max_size and int(state.uids[k]) not in tried]
        if not small:
            break
        k = int(small[0])
        tried.add(int(state.uids[k]))
        others = np.delete(np.arange(state.n_components), k)
        rk = state.R[:, k]
        rows = np.flatnonzero(rk > DELETE_TAIL_RESP)
        tail = np.flatnonzero((rk > 0.0) & (rk <= DELETE_TAIL_RESP))
        R_old = state.R[rows][:, others]
        if rows.size:
            post = state.post
            sub = type(post)(
                nu=post.nu[others],
                kappa=post.kappa[others],
                m=post.m[others],
                beta=post.beta[others],
                eta1=post.eta1[others],
                eta0=post.eta0[others],
            )
            log_p = expected_loglik(state.X[rows], sub, state.X2[rows]) + expected_log_pi(sub.eta1, sub.eta0)[None, :]
            S, _ = normalize_log_rows(log_p)
            R_new = R_old + rk[rows][:, None] * S
        else:
            R_new = R_old
        dR = R_new - R_old
        dN = dR.sum(0)
        dSx = dR.T @ state.X[rows]
        dSxx = dR.T @ state.X2[rows]
        dH = -np.sum(R_new * np.log(np.maximum(R_new, 1e-300)), axis=0)
        dH += np.sum(R_old * np.log(np.maximum(R_old, 1e-300)), axis=0)
        if tail.size:
            # Screen without the tail (its mass is below DELETE_TAIL_RESP per point): hopeless deletes of big,
            # well-separated components stop here without touching the other N - |support| rows.
            N_s = state.N[others] + dN
            o_s = np.argsort(-N_s, kind="stable")
            L_s, _ = state.elbo_of(
                N_s[o_s], (state.Sx[others] + dSx)[o_s], (state.Sxx[others] + dSxx)[o_s], (state.H[others] + dH)[o_s]
            )
            if L_s < state.L - tol - max(1.0, 1e-6 * abs(state.L)):
                continue
            t_old_all = state.R[tail][:, others]
            t_col = np.argmax(t_old_all, axis=1)
            t_old = t_old_all[np.arange(tail.size), t_col]
            t_add = rk[tail]
            t_new = t_old + t_add
            dN += np.bincount(t_col, weights=t_add, minlength=others.size)
            onehot = np.zeros((tail.size, others.size))
            onehot[np.arange(tail.size), t_col] = t_add
            dSx += onehot.T @ state.X[tail]
            dSxx += onehot.T @ state.X2[tail]
            dh = -t_new * np.log(t_new) + t_old * np.log(np.maximum(t_old, 1e-300))
            dH += np.bincount(t_col, weights=dh, minlength=others.size)
        N_p = state.N[others] + dN
        order = np.argsort(-N_p, kind="stable")
        L_p, _ = state.elbo_of(
            N_p[order], (state.Sx[others] + dSx)[order], (state.Sxx[others] + dSxx)[order], (state.H[others] + dH)[order]
        )
        if L_p >= state.L - tol:
            if rows.size:
                state.R[np.ix_(rows, others)] = R_new
            if tail.size:
                state.R[tail, others[t_col]] = t_new
            state.R[:, k] = 0.0
            state.permute(others)
            state.recompute_columns(np.arange(state.n_components))
            state.permute(state.sorted_order())
            n_deleted += 1
    return n_deleted

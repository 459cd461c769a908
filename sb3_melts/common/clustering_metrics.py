"""
Scores of a clustering against ground-truth labels.

Two accuracies are used in the deep-clustering literature and they answer different questions:

* :func:`unsupervised_accuracy` matches clusters to classes one-to-one (Hungarian algorithm). It is the fair score
  when the number of clusters equals the number of classes; with more clusters than classes the points of the
  unmatched clusters count as errors, with fewer the unmatched classes do.
* :func:`many_to_one_accuracy` maps every cluster to its majority class (cluster purity). It is the score for a model
  that may split a class into several clusters, as the DPMM does (two or three sub-clusters per digit in the paper's
  Fig. 9), and the score of GMVAE-style papers; it grows with the number of clusters, so read it next to K.

:func:`clustering_scores` reports both, plus NMI and ARI, and says which accuracy is the headline one.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment
from sklearn.metrics import adjusted_rand_score, normalized_mutual_info_score


def _check_assignments(y_true: Any, y_pred: Any) -> tuple[np.ndarray, np.ndarray]:
    y_true = np.asarray(y_true)
    y_pred = np.asarray(y_pred)
    if y_true.ndim != 1 or y_pred.ndim != 1:
        raise ValueError(f"y_true and y_pred must be 1-D arrays of labels, got shapes {y_true.shape} and {y_pred.shape}")
    if y_true.shape[0] != y_pred.shape[0]:
        raise ValueError(f"y_true and y_pred must have the same length, got {y_true.shape[0]} and {y_pred.shape[0]}")
    if y_true.shape[0] == 0:
        raise ValueError("Cannot score an empty clustering: y_true and y_pred have no elements")
    for name, arr in (("y_true", y_true), ("y_pred", y_pred)):
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or infinite values; labels must be finite")
        if arr.dtype.kind == "O":
            try:
                np.unique(arr)  # labels are matched through their sorted unique values
            except TypeError:
                kinds = sorted({type(v).__name__ for v in arr.tolist()})
                raise TypeError(
                    f"{name} mixes label types that cannot be ordered ({', '.join(kinds)}); use one type"
                ) from None
    return y_true, y_pred


def contingency_matrix(y_true: Any, y_pred: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Counts of points per (cluster, class) pair.

    :param y_true: (N,) class labels (numbers or strings, one type)
    :param y_pred: (N,) cluster ids (numbers or strings, one type)
    :return: ``(counts, clusters, classes)``: counts has shape (n_clusters, n_classes); clusters and classes are the
        sorted unique values that index its rows and columns
    """
    y_true, y_pred = _check_assignments(y_true, y_pred)
    classes, true_idx = np.unique(y_true, return_inverse=True)
    clusters, pred_idx = np.unique(y_pred, return_inverse=True)
    counts = np.zeros((clusters.size, classes.size), dtype=np.int64)
    np.add.at(counts, (pred_idx, true_idx), 1)
    return counts, clusters, classes


def unsupervised_accuracy(y_true: Any, y_pred: Any) -> float:
    """
    Clustering accuracy under the best one-to-one matching of clusters to classes (Hungarian algorithm).

    :param y_true: (N,) class labels
    :param y_pred: (N,) cluster ids; their values need not be class labels
    :return: accuracy in [0, 1]
    """
    counts, _, _ = contingency_matrix(y_true, y_pred)
    rows, cols = linear_sum_assignment(counts, maximize=True)
    return float(counts[rows, cols].sum() / counts.sum())


def hungarian_mapping(y_true: Any, y_pred: Any) -> dict[Any, Any]:
    """
    The one-to-one cluster -> class mapping that :func:`unsupervised_accuracy` scores.

    :param y_true: (N,) class labels
    :param y_pred: (N,) cluster ids
    :return: dict from cluster id to class label, for the matched clusters only
    """
    counts, clusters, classes = contingency_matrix(y_true, y_pred)
    rows, cols = linear_sum_assignment(counts, maximize=True)
    return {clusters[r].item(): classes[c].item() for r, c in zip(rows, cols, strict=True)}


def many_to_one_accuracy(y_true: Any, y_pred: Any) -> float:
    """
    Clustering accuracy when every cluster is labelled with its majority class (purity).

    :param y_true: (N,) class labels
    :param y_pred: (N,) cluster ids
    :return: accuracy in [0, 1]
    """
    counts, _, _ = contingency_matrix(y_true, y_pred)
    return float(counts.max(axis=1).sum() / counts.sum())


def nmi(y_true: Any, y_pred: Any) -> float:
    """
    Normalised mutual information (arithmetic normalisation, scikit-learn's default).

    :param y_true: (N,) class labels
    :param y_pred: (N,) cluster ids
    :return: NMI in [0, 1]
    """
    y_true, y_pred = _check_assignments(y_true, y_pred)
    return float(normalized_mutual_info_score(y_true, y_pred))


def ari(y_true: Any, y_pred: Any) -> float:
    """
    Adjusted Rand index.

    :param y_true: (N,) class labels
    :param y_pred: (N,) cluster ids
    :return: ARI (1 for a perfect clustering, about 0 for a random one)
    """
    y_true, y_pred = _check_assignments(y_true, y_pred)
    return float(adjusted_rand_score(y_true, y_pred))


def clustering_scores(y_true: Any, y_pred: Any) -> dict[str, Any]:
    """
    Every score of this module for one clustering.

    :param y_true: (N,) class labels
    :param y_pred: (N,) cluster ids
    :return: dict with ``hungarian_accuracy``, ``many_to_one_accuracy``, ``nmi``, ``ari``, ``n_clusters`` (clusters
        that received at least one point), ``n_classes``, and the headline ``accuracy`` with ``accuracy_kind``:
        ``"hungarian"`` when the number of clusters equals the number of classes, ``"many-to-one"`` otherwise
    """
    y_true, y_pred = _check_assignments(y_true, y_pred)
    n_clusters = int(np.unique(y_pred).size)
    n_classes = int(np.unique(y_true).size)
    scores: dict[str, Any] = {
        "hungarian_accuracy": unsupervised_accuracy(y_true, y_pred),
        "many_to_one_accuracy": many_to_one_accuracy(y_true, y_pred),
        "nmi": nmi(y_true, y_pred),
        "ari": ari(y_true, y_pred),
        "n_clusters": n_clusters,
        "n_classes": n_classes,
    }
    kind = "hungarian" if n_clusters == n_classes else "many-to-one"
    scores["accuracy_kind"] = kind
    scores["accuracy"] = scores["hungarian_accuracy"] if kind == "hungarian" else scores["many_to_one_accuracy"]
    return scores

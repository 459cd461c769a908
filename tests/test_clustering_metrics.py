import numpy as np
import pytest

from sb3_melts.common.clustering_metrics import (
    ari,
    clustering_scores,
    contingency_matrix,
    hungarian_mapping,
    many_to_one_accuracy,
    nmi,
    unsupervised_accuracy,
)


def test_accuracy_is_invariant_to_cluster_permutation():
    y = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2])
    perm = {0: 7, 1: 3, 2: 5}  # arbitrary cluster ids
    pred = np.array([perm[v] for v in y])
    assert unsupervised_accuracy(y, pred) == 1.0
    assert many_to_one_accuracy(y, pred) == 1.0
    assert nmi(y, pred) == pytest.approx(1.0)
    assert ari(y, pred) == pytest.approx(1.0)
    assert hungarian_mapping(y, pred) == {7: 0, 3: 1, 5: 2}


def test_hungarian_accuracy_by_hand():
    # Clusters A=10, B=11: A holds 3 of class 0 and 1 of class 1, B holds 2 of class 1 and 2 of class 0.
    y = np.array([0, 0, 0, 1, 1, 1, 0, 0])
    pred = np.array([10, 10, 10, 10, 11, 11, 11, 11])
    # Best one-to-one: A->0 (3) + B->1 (2) = 5 of 8.
    assert unsupervised_accuracy(y, pred) == pytest.approx(5 / 8)
    # Majority labels: A->0 (3), B: tie 2/2 -> 2; also 5 of 8.
    assert many_to_one_accuracy(y, pred) == pytest.approx(5 / 8)


def test_many_to_one_rewards_splitting_a_class_but_hungarian_does_not():
    # Each class split into two pure sub-clusters (as the DPMM does in the paper's Fig. 9).
    y = np.repeat([0, 1, 2], 4)
    pred = np.array([0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5])
    assert many_to_one_accuracy(y, pred) == 1.0
    # One-to-one: only one sub-cluster per class can be matched -> half of the points.
    assert unsupervised_accuracy(y, pred) == pytest.approx(0.5)
    scores = clustering_scores(y, pred)
    assert scores["accuracy_kind"] == "many-to-one"
    assert scores["accuracy"] == 1.0
    assert scores["n_clusters"] == 6 and scores["n_classes"] == 3


def test_fewer_clusters_than_classes():
    y = np.array([0, 0, 1, 1, 2, 2])
    pred = np.zeros(6, dtype=int)  # one cluster for everything (the Gaussian-VAE case)
    assert unsupervised_accuracy(y, pred) == pytest.approx(2 / 6)
    assert many_to_one_accuracy(y, pred) == pytest.approx(2 / 6)
    assert nmi(y, pred) == pytest.approx(0.0)
    assert ari(y, pred) == pytest.approx(0.0)


def test_headline_is_hungarian_when_k_equals_classes():
    y = np.array([0, 0, 1, 1, 2, 2])
    pred = np.array([1, 1, 0, 2, 2, 2])
    s = clustering_scores(y, pred)
    assert s["accuracy_kind"] == "hungarian"
    assert s["accuracy"] == s["hungarian_accuracy"] == pytest.approx(5 / 6)


def test_contingency_matrix_counts():
    counts, clusters, classes = contingency_matrix(["a", "b", "b"], [5, 5, 9])
    assert clusters.tolist() == [5, 9] and classes.tolist() == ["a", "b"]
    assert counts.tolist() == [[1, 1], [0, 1]]


@pytest.mark.parametrize(
    ("y_true", "y_pred", "match"),
    [
        ([0, 1], [0], "same length"),
        ([], [], "empty"),
        ([[0, 1]], [[0, 1]], "1-D"),
        ([0.0, np.nan], [0, 1], "NaN"),
    ],
)
def test_bad_input(y_true, y_pred, match):
    for fn in (unsupervised_accuracy, many_to_one_accuracy, nmi, ari, clustering_scores):
        with pytest.raises(ValueError, match=match):
            fn(y_true, y_pred)


@pytest.mark.parametrize(
    ("y_true", "match"),
    [
        (np.array(["a", 1], dtype=object), "y_true mixes label types that cannot be ordered \\(int, str\\)"),
        ([None, None], "y_true mixes label types that cannot be ordered \\(NoneType\\)"),
    ],
)
def test_unorderable_labels_are_a_clear_type_error(y_true, match):
    for fn in (unsupervised_accuracy, many_to_one_accuracy, nmi, ari, clustering_scores):
        with pytest.raises(TypeError, match=match):
            fn(y_true, [1, 2])

"""scikit-learn's estimator contract for sb3_melts.dpmm.DPMM: every check of parametrize_with_checks."""

from sklearn.utils.estimator_checks import parametrize_with_checks

from sb3_melts.dpmm import DPMM

# MELTS's minimum cluster size (16 points) cannot split scikit-learn's 50-point, 3-blob clustering check into clusters
# of 16-17 points: the default estimator finds one cluster there (ARI 0), which is what its settings ask for. The
# same check passes with a minimum size fit for small data (the second instance).
_SMALL_DATA_REASON = "birth_min_size=16 (MELTS) leaves no room to split 50 points into 3 clusters of 16-17"


def _expected_failed(estimator):
    if estimator.birth_min_size >= 16:
        return {"check_clustering": _SMALL_DATA_REASON}
    return {}


@parametrize_with_checks(
    [DPMM(), DPMM(birth_min_size=4.0, n_laps=3, birth_stop_lap=3), DPMM(covariance_type="full", birth_min_size=4.0)],
    expected_failed_checks=_expected_failed,
)
def test_scikit_learn_estimator_checks(estimator, check):
    check(estimator)

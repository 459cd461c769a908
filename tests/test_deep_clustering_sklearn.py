"""scikit-learn's estimator contract for the deep-clustering models: every check of parametrize_with_checks."""

from sklearn.base import clone
from sklearn.utils.estimator_checks import check_clustering, parametrize_with_checks

from sb3_melts.deep_clustering import DPMMVAE, GMVAE, GaussVAE

# The checks fit on small tabular data (20-50 rows of 1-10 features, any real values), here with a few-unit VAE
# trained for 3 epochs. On such data the posteriors stay close to N(0, I) (their means carry the structure, their
# samples mostly noise), so the DPMM-VAE clusters the means, with a minimum cluster size that fits 50 points.
# The check's ARI > 0.4 on these 3 blobs after 3 epochs holds by seed for either covariance type (ARI 0.0-0.54
# diagonal, 0.0-0.57 full over random_state 0-3): the instance keeps the diagonal DPMM the check was set up with.
SMALL = {"latent_dim": 2, "channels": (4, 8), "hidden_dim": 16, "epochs": 3, "warmup_epochs": 1, "batch_size": 16,
         "device": "cpu"}  # fmt: skip
DPMM_SMALL = {"covariance_type": "diag", "birth_min_size": 4.0, "prior_mean": "data", "ecov_mat": "covdata", "sF": 0.3}
ESTIMATORS = [
    DPMMVAE(prior_fit_data="means", dpmm_kwargs=DPMM_SMALL, **SMALL),
    GaussVAE(**SMALL),  # the clustering check sets n_clusters=3
    GMVAE(n_components=3, **SMALL),
]
UNTRAINED = (
    "a GMM on the latents of a 3-epoch VAE does not find scikit-learn's 3 blobs yet (ARI < 0.4): "
    "test_scikit_learn_clustering_check_after_10_epochs runs the same check after 10 epochs"
)


def _expected_failed(estimator):
    return {"check_clustering": UNTRAINED} if isinstance(estimator, GaussVAE) else {}


@parametrize_with_checks(ESTIMATORS, expected_failed_checks=_expected_failed)
def test_scikit_learn_estimator_checks(estimator, check):
    check(estimator)


def test_scikit_learn_clustering_check_after_10_epochs():
    for readonly_memmap in (False, True):
        check_clustering("GaussVAE", clone(ESTIMATORS[1]).set_params(epochs=10), readonly_memmap=readonly_memmap)

"""Domain-gap estimators: the paper's k-NN score (Sec. 5.1) and the simulator oracle that judges them."""

from dmc.gap.knn import ESTIMATORS, KnnResult, kl_estimate, knn_gap_arrays, knn_scores, weights
from dmc.gap.io import load_scores, save_scores
from dmc.gap.oracle import auroc, oracle_gap, oracle_metrics
from dmc.gap.search import SearchConfig, knn_distances

__all__ = [
    "ESTIMATORS", "KnnResult", "SearchConfig", "auroc", "kl_estimate", "knn_distances", "knn_gap_arrays",
    "knn_scores", "load_scores", "oracle_gap", "oracle_metrics", "save_scores", "weights",
]

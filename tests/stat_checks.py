"""Chi-square helpers shared by the sampling tests."""
import numpy as np
from scipy import stats


def goodness_of_fit_p(draws, probs):
    """p-value that integer ``draws`` come from categorical ``probs`` (categories with probs > 0)."""
    probs = np.asarray(probs, np.float64)
    counts = np.bincount(np.asarray(draws).ravel(), minlength=probs.shape[0]).astype(np.float64)
    support = probs > 0
    assert counts[~support].sum() == 0, "drew a category of probability zero"
    expected = probs[support] / probs[support].sum() * counts.sum()
    return stats.chisquare(counts[support], expected).pvalue


def same_distribution_p(draws_a, draws_b, n_categories):
    """p-value that two integer samples come from the same categorical distribution (contingency chi-square)."""
    table = np.stack([np.bincount(np.asarray(d).ravel(), minlength=n_categories) for d in (draws_a, draws_b)])
    table = table[:, table.sum(axis=0) > 0]
    return stats.chi2_contingency(table).pvalue

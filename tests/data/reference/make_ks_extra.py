"""Makes ks-extra.json: more ks_2samp cases than river-detectors.json holds (larger and
unequal sizes, heavy ties, tiny samples, a p-value far in the tail), from scipy's
ks_2samp(method="auto"). Run with scipy 1.17.1 and numpy 2.4.6:
    python tests/data/reference/make_ks_extra.py
"""
import json

import numpy as np
import scipy
from scipy import stats

rng = np.random.default_rng(5)
cases = []
for n1, n2, shift, ties in [
    (500, 700, 0.1, False),
    (1000, 1000, 0.0, True),
    (2000, 1500, 0.05, False),
    (300, 450, 0.0, True),
    (30, 30, 0.0, True),
    (7, 3, 1.0, False),
    (1, 1, 0.0, False),
    (1, 5, 0.0, False),
    (100, 100, 2.0, False),
    (64, 96, 0.3, True),
]:
    a = rng.normal(size=n1)
    b = rng.normal(size=n2) + shift
    if ties:
        a, b = np.round(a, 1), np.round(b, 1)
    r = stats.ks_2samp(a, b, method="auto")
    cases.append(
        {"a": a.tolist(), "b": b.tolist(), "statistic": float(r.statistic), "pvalue": float(r.pvalue)}
    )
out = {"generator": f"scipy {scipy.__version__}, numpy {np.__version__}", "ks_2samp": cases}
with open(__file__.replace("make_ks_extra.py", "ks-extra.json"), "w") as f:
    json.dump(out, f)

"""A fit's estimates.json read back: by ``adaptid validate`` (the matrices) and by
``adaptid stream --from-fit`` (the observer it ran with)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DataError
from ..limits import read_json


def read_estimates(path) -> tuple[dict, Path]:
    """The estimates.json of a fit (its path, or its folder) as a dict, and its path."""
    est = Path(path)
    if est.is_dir():
        est = est / "estimates.json"
    doc = read_json(est, "estimates", DataError, "a readable estimates.json", missing="no such file (give the estimates.json of a fit, or its folder)")
    if not isinstance(doc, dict):
        raise DataError(f"{est}: not the estimates.json of a fit")
    return doc, est


def estimate_matrices(doc: dict, mdl, which: str, est) -> tuple[np.ndarray, np.ndarray, str]:
    """The A and B of ``which`` ("final", "average" or "estimate", the returned one) of an
    estimates.json, checked against the model's sizes; and which they are (an estimates.json
    written before the refinement existed has no returned estimate: the average)."""
    key = {"final": "", "average": "_avg", "estimate": "_est"}[which]
    if which == "estimate" and "A_hat_est" not in doc:
        which, key = "average", "_avg"
    mats = {}
    for name, shape in ((f"A_hat{key}", (mdl.n, mdl.n)), (f"B_hat{key}", (mdl.n, mdl.m))):
        raw = doc.get(name)
        if raw is None:
            raise DataError(f"{est}: no {name} matrix (is it the estimates.json of a fit?)")
        try:
            if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in np.array(raw, dtype=object).ravel()):
                raise ValueError
            M = np.array(raw, dtype=float)
        except (TypeError, ValueError):
            raise DataError(f"{est}: {name} must be a {shape[0]}x{shape[1]} matrix of numbers") from None
        if M.shape != shape:
            got = "x".join(map(str, M.shape)) or "a single number"
            raise DataError(f"{est}: {name} is {got}; the configuration needs {shape[0]}x{shape[1]}")
        if not np.all(np.isfinite(M)):
            i = np.argwhere(~np.isfinite(M))[0]
            raise DataError(f"{est}: {name}[{i[0] + 1},{i[1] + 1}] is not finite ({M[tuple(i)]})")
        mats[name] = M
    return mats[f"A_hat{key}"], mats[f"B_hat{key}"], which

"""The page of a fleet table (``adaptid fleet-report``): how the parameters spread over the
recordings, how they move against a column (a date, a tail number, the start time), and which
recordings stand out.

The parameters are the columns that have a ``<name>_se`` partner (the table of apps/fleet.py).
A recording is an outlier in a parameter when its robust z-score,
(x - median) / s over the fitted recordings, exceeds OUTLIER_Z in size (Iglewicz and
Hoaglin's rule; the median and the MAD are not moved by the outliers themselves, as a mean and
a standard deviation would be). The scale s is the larger of 1.4826 MAD (the standard
deviation of normal data) and the median standard error of the estimates: a handful of
recordings can agree more closely than their noise by chance, and a recording within its
own noise of the others is not an outlier. Recordings not fitted (status error or lost)
and fits whose verdict is not good are listed apart: the first are not in the figures, the
second are drawn hollow.
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

OUTLIER_Z = 3.5
MAX_LISTED = 200  # rows of a table on the page; the rest are counted


def parameters(rows: Sequence[dict]) -> list[str]:
    """The parameter columns of a fleet table: those with a ``_se`` partner."""
    keys = list(rows[0]) if rows else []
    return [k for k in keys if f"{k}_se" in keys]


def robust_z(x: np.ndarray, se: np.ndarray | None = None) -> np.ndarray:
    """(x - median) / max(1.4826 MAD, median of the finite ``se``) of the finite values (nan
    elsewhere); 0 when they all agree and no standard error is known."""
    x = np.asarray(x, dtype=float)
    ok = np.isfinite(x)
    z = np.full(x.shape, np.nan)
    if not ok.any():
        return z
    med = np.median(x[ok])
    scale = 1.4826 * np.median(np.abs(x[ok] - med))
    if se is not None:
        se = np.asarray(se, dtype=float)
        if np.isfinite(se).any():
            scale = max(scale, float(np.median(se[np.isfinite(se)])))
    z[ok] = (x[ok] - med) / scale if scale > 0 else 0.0
    return z


def outliers(rows: Sequence[dict], names: Sequence[str]) -> list[tuple[int, str, float, float]]:
    """(row index, parameter, value, robust z) of every |z| > OUTLIER_Z among the fitted rows."""
    fitted = [i for i, r in enumerate(rows) if r.get("status") == "ok"]
    found = []
    for name in names:
        x = np.array([_float(rows[i].get(name)) for i in fitted])
        z = robust_z(x, np.array([_float(rows[i].get(f"{name}_se")) for i in fitted]))
        for i, v, zi in zip(fitted, x, z):
            if np.isfinite(zi) and abs(zi) > OUTLIER_Z:
                found.append((i, name, float(v), float(zi)))
    return found


def _float(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _axis_values(rows: Sequence[dict], by: str) -> tuple[np.ndarray, list[str] | None]:
    """x positions for the column ``by``: its numbers, or (for words) the index of each distinct
    value in sorted order with the values as tick labels."""
    vals = [r.get(by) for r in rows]
    nums = np.array([_float(v) for v in vals])
    if np.isfinite(nums).all():
        return nums, None
    labels = sorted({str(v) for v in vals})
    where = {v: k for k, v in enumerate(labels)}
    return np.array([where[str(v)] for v in vals], dtype=float), labels


def render_fleet(rows: Sequence[dict], folder: Path, *, by: str | None = None, source: str = "", figure_format: str = "png",
                 dpi: float = 110) -> str:
    """Write fleet.html and its figures into ``folder``; return a one-line summary."""
    from .drawing import pyplot

    folder = Path(folder)
    names = parameters(rows)
    fitted = [i for i, r in enumerate(rows) if r.get("status") == "ok"]
    good = {i for i in fitted if rows[i].get("verdict") == "good"}
    found = outliers(rows, names)
    flagged = {i for i, *_ in found}
    outlying = {(i, n) for i, n, *_ in found}  # (row, parameter)
    if by is None:
        starts = [_float(rows[i].get("t_start")) for i in fitted]
        by = "t_start" if len(set(starts)) > 1 and all(np.isfinite(starts)) else None
    plt = pyplot()
    figs = []
    if fitted and names:
        k = len(names)
        cols = min(k, 4)
        nr = -(-k // cols)
        fig, axes = plt.subplots(nr, cols, figsize=(3.4 * cols, 2.6 * nr), squeeze=False)
        for ax, name in zip(axes.flat, names):
            x = np.array([_float(rows[i].get(name)) for i in fitted])
            fin = x[np.isfinite(x)]
            if fin.size:
                ax.hist(fin, bins=min(30, max(5, int(np.sqrt(fin.size)) + 1)), color="#4a7ab5", alpha=0.85)
                bad = [_float(rows[i].get(name)) for i in fitted if (i, name) in outlying]
                for b in bad:
                    ax.axvline(b, color="#b00020", lw=1.2)
                ax.axvline(np.median(fin), color="k", ls="--", lw=1)
            ax.set_title(name, fontsize=10)
            ax.set_ylabel("recordings")
        for ax in list(axes.flat)[k:]:
            ax.axis("off")
        fig.suptitle(f"estimates over {len(fitted)} fitted recordings (dashed: median; red: outliers, |robust z| > {OUTLIER_Z:g})", fontsize=10)
        fig.tight_layout()
        path = folder / f"distributions.{figure_format}"
        fig.savefig(path, dpi=dpi)
        plt.close(fig)
        figs.append(("Distributions", path.name))

        xs, labels = _axis_values([rows[i] for i in fitted], by) if by is not None else (np.arange(len(fitted), dtype=float), None)
        fig, axes = plt.subplots(nr, cols, figsize=(3.4 * cols, 2.6 * nr), squeeze=False)
        for ax, name in zip(axes.flat, names):
            y = np.array([_float(rows[i].get(name)) for i in fitted])
            se = np.array([_float(rows[i].get(f"{name}_se")) for i in fitted])
            err = np.where(np.isfinite(se), 2 * se, 0.0)
            isgood = np.array([i in good for i in fitted])
            isout = np.array([(i, name) in outlying for i in fitted])
            if isgood.any():
                ax.errorbar(xs[isgood], y[isgood], yerr=err[isgood], fmt="o", ms=3, color="#4a7ab5", ecolor="#9bb7d8", lw=0.8, label="good")
            if (~isgood).any():
                ax.errorbar(xs[~isgood], y[~isgood], yerr=err[~isgood], fmt="o", ms=3, mfc="none", color="#f0a020", ecolor="#f5c97a", lw=0.8,
                            label="verdict not good")
            if isout.any():
                ax.plot(xs[isout], y[isout], "x", color="#b00020", ms=7, label="outlier")
            ax.set_title(name, fontsize=10)
            ax.set_xlabel(by or "recording (table order)")
            if labels is not None:
                ax.set_xticks(range(len(labels)))
                ax.set_xticklabels(labels, rotation=45, ha="right", fontsize=8)
        for ax in list(axes.flat)[k:]:
            ax.axis("off")
        seen: dict[str, Any] = {}
        for ax in axes.flat:  # every kind of marker drawn, from whichever panel has it
            for h, t in zip(*ax.get_legend_handles_labels()):
                seen.setdefault(t, h)
        fig.suptitle(f"estimates ±2 standard errors against {by or 'the table order'}", fontsize=10, y=0.995)
        if seen:  # above the panels, so that it covers no data
            fig.legend(list(seen.values()), list(seen), loc="upper center", bbox_to_anchor=(0.5, 0.96), ncol=len(seen), fontsize=8, frameon=False)
        fig.tight_layout(rect=(0, 0, 1, 0.92 if nr == 1 else 0.95))
        path = folder / f"against.{figure_format}"
        fig.savefig(path, dpi=dpi)
        plt.close(fig)
        figs.append((f"Against {by or 'the table order'}", path.name))

    counts: dict[str, int] = {}
    for r in rows:
        counts[str(r.get("status"))] = counts.get(str(r.get("status")), 0) + 1
    verdicts: dict[str, int] = {}
    for i in fitted:
        verdicts[str(rows[i].get("verdict"))] = verdicts.get(str(rows[i].get("verdict")), 0) + 1
    e = html.escape
    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'>", f"<title>adaptid fleet: {e(source)}</title>", f"<style>{_CSS}</style></head><body>",
             f"<h1>adaptid fleet: {e(source)}</h1>",
             f"<p>{len(rows)} recordings: " + ", ".join(f"{v} {e(k)}" for k, v in sorted(counts.items()))
             + (" (verdicts of the fitted: " + ", ".join(f"{v} {e(k)}" for k, v in sorted(verdicts.items())) + ")" if verdicts else "") + ".</p>"]
    if names and fitted:
        parts.append("<h2>Parameters over the fleet</h2>")
        head = "<tr><th class='l'>parameter</th><th>median</th><th>1.4826 MAD</th><th>5 %</th><th>95 %</th><th>median std. error</th><th>outliers</th></tr>"
        body = []
        for name in names:
            x = np.array([_float(rows[i].get(name)) for i in fitted])
            x = x[np.isfinite(x)]
            se = np.array([_float(rows[i].get(f"{name}_se")) for i in fitted])
            se = se[np.isfinite(se)]
            if not x.size:
                continue
            n_out = sum(1 for _, n, *_ in found if n == name)
            body.append(f"<tr><td class='l'>{e(name)}</td><td>{_num(np.median(x))}</td><td>{_num(1.4826 * np.median(np.abs(x - np.median(x))))}</td>"
                        f"<td>{_num(np.percentile(x, 5))}</td><td>{_num(np.percentile(x, 95))}</td><td>{_num(np.median(se)) if se.size else '—'}</td>"
                        f"<td>{n_out}</td></tr>")
        parts.append(f"<table>{head}{''.join(body)}</table>")
    for title, name in figs:
        parts.append(f"<h2>{e(title)}</h2><img src='{e(name)}' alt='{e(title)}'>")
    parts.append(f"<h2>Outliers (|robust z| &gt; {OUTLIER_Z:g})</h2>")
    if found:
        rows_html = "".join(f"<tr><td class='l'>{e(rows[i]['file'])}{(' ' + e(rows[i]['segment'])) if rows[i].get('segment') else ''}</td>"
                            f"<td class='l'>{e(n)}</td><td>{_num(v)}</td><td>{z:+.1f}</td><td class='l'>{e(rows[i].get('verdict', ''))}</td></tr>"
                            for i, n, v, z in found[:MAX_LISTED])
        parts.append(f"<table><tr><th class='l'>recording</th><th class='l'>parameter</th><th>value</th><th>robust z</th><th class='l'>verdict</th></tr>{rows_html}</table>")
        if len(found) > MAX_LISTED:
            parts.append(f"<p>... and {len(found) - MAX_LISTED} more.</p>")
    else:
        parts.append("<p>none.</p>")
    notgood = [i for i in fitted if i not in good]
    if notgood:
        parts.append("<h2>Fits whose verdict is not good</h2><table><tr><th class='l'>recording</th><th class='l'>verdict</th><th class='l'>reasons</th></tr>")
        parts += [f"<tr><td class='l'>{e(rows[i]['file'])}</td><td class='l'>{e(rows[i].get('verdict', ''))}</td><td class='l'>{e(rows[i].get('reasons', ''))}</td></tr>"
                  for i in notgood[:MAX_LISTED]]
        parts.append("</table>")
    failed = [r for r in rows if r.get("status") != "ok"]
    if failed:
        parts.append("<h2>Recordings not fitted</h2><table><tr><th class='l'>recording</th><th class='l'>status</th><th class='l'>why</th></tr>")
        parts += [f"<tr><td class='l'>{e(r['file'])}</td><td class='l'>{e(r.get('status', ''))}</td><td class='l'>{e(r.get('error', ''))}</td></tr>"
                  for r in failed[:MAX_LISTED]]
        parts.append("</table>")
    parts.append("</body></html>")
    (folder / "fleet.html").write_text("".join(parts), encoding="utf-8")
    return (f"{len(fitted)} fitted, {len(rows) - len(fitted)} not; {len(found)} outlying "
            f"{'estimate' if len(found) == 1 else 'estimates'} in {len(flagged)} {'recording' if len(flagged) == 1 else 'recordings'}")


def _num(v) -> str:
    return "—" if v is None or not np.isfinite(v) else f"{v:#.5g}"


_CSS = ("body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}"
        "h1{font-size:1.5em}h2{font-size:1.15em;margin-top:1.8em;border-bottom:1px solid #ddd}"
        "table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}"
        "th{background:#f4f4f4}td.l,th.l{text-align:left}img{max-width:100%}")

__all__ = ["OUTLIER_Z", "outliers", "parameters", "render_fleet", "robust_z"]

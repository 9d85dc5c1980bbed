"""One self-contained HTML report of a fit: the figures inlined, no external file or script.

Sections: the record and the method; the design checks (Theorem 2.6, Eq. 12-13, the
sampling condition); the estimates (final, averaged, refined by output error when
it ran, the truth when known, the excitation index of each entry); the passes; the validation (fit %, residuals);
the segments; the figures; the configuration used.
"""

from __future__ import annotations

import html
import re
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import counted
from ..identify.result import FitResult
from .plots import FigureSet

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1000px;margin:2em auto;padding:0 1em;color:#222;overflow-wrap:anywhere}
h1{font-size:1.5em}h2{font-size:1.15em;margin-top:1.8em;border-bottom:1px solid #ddd}
.tw{max-width:100%;overflow-x:auto}table{border-collapse:collapse;margin:.5em 0;font-size:.92em}
td,th{border:1px solid #ccc;padding:.25em .5em;text-align:right;overflow-wrap:normal}td{white-space:nowrap}td.l{white-space:normal}
th{background:#f4f4f4;font-weight:600}td.l,th.l{text-align:left}.bad{color:#b00020;font-weight:600}.ok{color:#1b5e20}
pre{background:#f7f7f7;padding:.8em;overflow-x:auto;font-size:.85em}figure{margin:1em 0}img{max-width:100%;height:auto}
.warn{background:#fff4e5;padding:.5em .8em;border-left:4px solid #f0a020}
.verdict{padding:.6em 1em;margin:1em 0;border-left:6px solid}.verdict p{margin:.2em 0}.verdict ul{margin:.3em 0}
.v-good{background:#e8f5e9;border-color:#2e7d32}.v-questionable{background:#fff4e5;border-color:#f0a020}.v-failed{background:#fdecea;border-color:#b00020}
@media (max-width:760px){
 body{margin:1em auto}
 table.cards,table.cards tbody,table.cards tr,table.cards td{display:block}
 table.cards thead{display:none}table.cards tr{border:1px solid #ccc;margin:.5em 0}
 table.cards td{border:none;border-top:1px solid #eee;text-align:right;white-space:normal;display:flex;justify-content:space-between;gap:1em}
 table.cards td::before{content:attr(data-label);text-align:left;font-weight:600;color:#555}
 table.cards td:first-child{background:#f4f4f4;font-weight:600;border-top:none}table.cards td:first-child::before{content:none}
}
"""

def _e(x) -> str:
    return html.escape(str(x))


def _num(v: float) -> str:
    return "—" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:#.5g}"  # 5 significant digits, trailing zeros kept


def _table(header: list[str], rows: list[list[str]], left: int = 1) -> str:
    """An HTML table in a scrolling box; no header row when every header is empty (key-value
    tables, matrices). A table of more than 3 columns that would be wider than NARROW_PX
    becomes a card per row in a window narrower than 760 px (each cell labelled with its
    column): it fits a 700 px window without scrolling sideways. ``header`` is plain text (escaped, its math set: _math); cells are HTML."""
    th = "".join(f'<th class="l">{_math(h)}</th>' if i < left else f"<th>{_math(h)}</th>" for i, h in enumerate(header))
    cards = any(header) and len(header) > 3 and _width(header, rows) > NARROW_PX

    def cell(i: int, c: str) -> str:
        label = f' data-label="{_e(header[i])}"' if cards and header[i] else ""
        return f'<td class="l"{label}>{c}</td>' if i < left else f"<td{label}>{c}</td>"

    body = "".join("<tr>" + "".join(cell(i, c) for i, c in enumerate(r)) + "</tr>" for r in rows)
    head = f"<thead><tr>{th}</tr></thead>" if any(header) else ""
    return f'<div class="tw"><table{" class=cards" if cards else ""}>{head}<tbody>{body}</tbody></table></div>'


NARROW_PX = 640  # the text width of a 700 px window (body padding, margins)


def _width(header: list[str], rows: list[list[str]]) -> float:
    """A table's width in px, estimated from its text (7.5 px a character of the .92em font,
    17 px of padding and border a cell; a header wraps at its words)."""
    def text(c: str) -> str:
        return html.unescape(re.sub(r"<[^>]*>", "", c))

    cols = len(header)
    widest = [max([len(w) for w in str(header[i]).split()] + [0]) for i in range(cols)]
    for r in rows:
        for i, c in enumerate(r[:cols]):
            widest[i] = max(widest[i], len(text(c)))
    return sum(7.5 * w + 17 for w in widest)


_MATH = (  # the plain-text notation of messages (model/design.py) as the paper writes it
    (r"lambda_min", "λ<sub>min</sub>"), (r"sigma_bar_A", "σ̄<sub>A</sub>"), (r"sigma~\*", "σ̃*"), (r"sigma\*", "σ*"),
    (r"P~\^-1", "P̃<sup>−1</sup>"), (r"P~", "P̃"), (r"C\^T", "C<sup>T</sup>"), (r"\bA_H\b", "A<sub>H</sub>"),
    (r"\bA_true\b", "A<sub>true</sub>"), (r"\bkappa\b", "κ"), (r"\bp\^2", "p<sup>2</sup>"), (r"\|\|_2", "‖<sub>2</sub>"),
    (r"\|\|", "‖"), (r"&lt;=", "≤"), (r"&gt;=", "≥"), (r"\bQ_c\b", "Q<sub>c</sub>"), (r"sqrt\(([^()]*)\)", r"√(\1)"),
    (r"\bGamma_([AB])\b", r"Γ<sub>\1</sub>"), (r"\bgamma_([AB])\b", r"γ<sub>\1</sub>"), (r"\btheta_max\b", "θ<sub>max</sub>"),
)


def _math(text) -> str:
    """Escaped text with its math in HTML: ``lambda_min(Q) > 2 sigma~*`` as λ<sub>min</sub>(Q) > 2 σ̃*."""

    out = _e(text)
    for pattern, repl in _MATH:
        out = re.sub(pattern, repl, out)
    return out


def _config_text(fr: FitResult) -> str:
    src = Path(fr.config.source)
    try:
        return src.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return f"({fr.config.source}: not a readable file)"


def _verdict_html(v) -> str:
    """The verdict at the top of the page: green only when good."""
    words = {"good": "good: no rule found a problem", "questionable": "questionable: check the reasons before you use the model",
             "failed": "failed: the model does not explain the record"}
    items = "".join(f"<li>{_math(r.message)}" + (' <span class="bad">(failed)</span>' if r.level == "failed" else "") + "</li>" for r in v.reasons)
    return (f'<div class="verdict v-{_e(v.level)}"><p><strong>Verdict: {_e(words[v.level])}</strong></p>'
            + (f"<ul>{items}</ul>" if items else "") + "<p>The rules and their thresholds: docs/robustness.md.</p></div>")


def render(fr: FitResult, data: str, figures: FigureSet | None = None, warnings: list[str] = ()) -> str:
    """The report as one HTML string; ``figures`` holds the fit's figures (plots.FigureSet),
    inlined as images (None: a page without figures)."""
    if figures is None:
        figures = FigureSet(Path("."))  # holds none
    mdl = fr.config.model
    names = mdl.parameter_names()
    fin = mdl.theta_of(fr.A_hat, fr.B_hat)
    avg = mdl.theta_of(fr.A_hat_avg, fr.B_hat_avg)
    truth = mdl.theta_of(fr.config.truth_A, fr.config.truth_B) if fr.config.has_truth else None
    exc = fr.excitation() if fr.result.samples >= 2 else None
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>adaptid fit: {_e(data)}</title><style>{_CSS}</style></head><body>"]
    parts.append(f"<h1>adaptid fit of {_e(data)}</h1>")
    v = fr.verdict
    parts.append(_verdict_html(v))
    if not fr.complete:
        status = f'<span class="bad">incomplete: {_e(fr.stopped["message"])}</span>'
    else:  # never green unless the verdict is good
        status = '<span class="ok">complete</span>' if v.good else f"complete (verdict: {_e(v.level)})"
    parts.append(
        _table(
            ["", ""],
            [
                ["data", _e(data)],
                ["configuration", _e(fr.config.source)],
                ["method", _e(fr.method)],
                ["samples", f"{fr.samples} ({fr.samples_used} used)"],
                ["duration", f"{fr.duration:.6g} s"],
                ["model", f"n = {mdl.n}, m = {mdl.inputs}{' + bias' if mdl.bias else ''}, p = {mdl.p}, {counted(mdl.q, 'unknown')}"],
                ["status", status],
                ["adaptid", _e(__version__)],
            ],
            left=2,
        )
    )
    for w in warnings:
        parts.append(f'<p class="warn">{_math(w)}</p>')
    if fr.picked:
        parts.append("<h2>Choices made from the data</h2>" + _table(["choice", "value"], [[_math(k), _e(v)] for k, v in picked_rows(fr.picked)]))
    if fr.design is not None:
        rows = [[_math(c.name), '<span class="ok">holds</span>' if c.holds else ('<span class="bad">fails</span>' if c.required else '<span class="bad">fails (advisory)</span>'), _math(c.text())] for c in fr.design.conditions]
        parts.append("<h2>Design checks</h2>" + _table(["condition", "", "detail"], rows, left=3))
        parts.append(f"<p>σ* = {_num(fr.design.sigma_star)}</p>" if getattr(fr.design, "sigma_star", None) is not None else "")
    kind = fr.estimate_kind
    refined = kind != "average"  # a column of its own: refined, or the segments' combination
    est = mdl.theta_of(fr.A_est, fr.B_est)
    se = fr.std_errors
    extra = "refined (output error)" if kind == "refined" else f"segments ({fr.combined.which})" if kind == "segments" else ""
    header = (["entry", "final", f"average (from t = {fr.average_from:.4g} s)"] + ([extra] if refined else [])
              + (["std. error"] if se is not None else [])
              + (["true", f"error of {kind}"] if truth is not None else []) + (["excitation index"] if exc is not None else []))
    rows = []
    labels = fr.parameter_labels()
    for k, n in enumerate(names):
        r = [_e(labels[k]), _num(fin[k]), _num(avg[k])] + ([_num(est[k])] if refined else []) + ([_num(se[k])] if se is not None else [])
        if truth is not None:
            r += [_num(truth[k]), _num(est[k] - truth[k])]
        if exc is not None:
            v = exc.index[k]
            r.append(f'<span class="bad">{v:.2e}</span>' if n in exc.poorly_excited() else f"{v:.3f}")
        rows.append(r)
    parts.append("<h2>Estimates</h2>" + _table(header, rows))
    if fr.refinement is not None:
        ref = fr.refinement
        parts.append(f"<p>Output-error refinement (u {ref.hold} between samples, {counted(ref.evaluations, 'simulation')}): {_e(ref.message)}; "
                     f"the estimate returned is the {kind} one.</p>")
    parts.append(f"<h3>Â ({kind})</h3>" + _matrix(fr.A_est) + f"<h3>B̂ ({kind})</h3>" + _matrix(fr.B_est))
    if exc is not None:
        parts.append(
            "<h2>Excitation</h2>"
            + _table(
                ["", ""],
                [
                    ["window", f"{exc.window:.4g} s"],
                    ["smallest eigenvalue of a window's Gram matrix", _num(exc.alpha_min)],
                    ["largest condition number of a window", _num(exc.kappa_max)],
                    ["condition number over the record", _num(exc.kappa_record)],
                    ["poorly excited entries", _e(", ".join(exc.poorly_excited()) or "none")],
                ],
                left=2,
            )
        )
    if len(fr.passes) > 1:
        rows = [[str(p["pass"]), _num(p["change"]), _num(p.get("output_error")), "/".join(f"{v:.1f}" for v in p["fit_percent"]) if p.get("fit_percent") else "—", "returned" if p.get("selected") else ""] for p in fr.passes]
        parts.append("<h2>Passes</h2>" + _table(["pass", "change", "output error", "fit %", ""], rows))
    if fr.validation is not None:
        v = fr.validation
        labels = fr.config.output_labels(fr.recording.names, fr.recording.units)
        rows = [[_e(labels[i]), f"{v.fit_percent[i]:.2f}", _num(r.bias), _num(r.std), f"{100 * r.whiteness_outside:.0f} %", _num(r.ljung_box_p), "yes" if r.white else "no"] for i, r in enumerate(v.residuals)]
        parts.append(f"<h2>Validation on {_e(v.source)}</h2>" + _table(["output", "fit %", "residual bias", "residual std", "autocorr. outside 95 %", "Ljung-Box p", "white"], rows))
        parts.append(figures.html("validation", "validation: measured outputs and the model's simulation"))
        parts.append(figures.html("autocorrelation", "autocorrelation of the residuals with the 95 % band"))
    st = fr.states
    if st is not None:
        labels = fr.config.state_labels(fr.recording.names, fr.recording.units)
        half = st.t >= st.t[0] + 0.5 * (st.t[-1] - st.t[0])
        rows = [[_e(labels[i]), _num(float(np.median(st.sd_filtered[half, i]))), _num(float(np.median(st.sd_smoothed[half, i]))),
                 _num(float(np.sqrt(st.process_noise[i, i]))), _num(float(np.sqrt(st.measurement_noise[i, i]))) if i < st.measurement_noise.shape[0] else "—"]
                for i in range(st.x_smoothed.shape[1])]
        checks = st.checks()
        parts.append(
            "<h2>States (Kalman filter and RTS smoother)</h2>"
            f"<p>the returned model with the noise {'given' if st.noise_source == 'given' else 'found by maximum likelihood'}; "
            f"the bands {'include' if st.parameters_included else 'do not include'} the estimated entries' uncertainty. "
            f"Innovations white: {'yes' if st.white else 'no'} (Ljung-Box p = {st.whiteness:.2g}); "
            f"mean NIS {st.nis_mean:.3g} (band {st.nis_band[0]:.3g}–{st.nis_band[1]:.3g}).</p>"
            + "".join(f'<p class="warn">{_math(c)}</p>' for c in checks)
            + _table(["state", "std filtered", "std smoothed", "process noise sqrt(Q_c)", "measurement noise sqrt(R)"], rows)
            + figures.html("kalman_states", "states from the Kalman filter and the RTS smoother")
        )
    if fr.segments:
        segs = list(fr.segments) + [fr]
        rows = [[_e(s.recording.source), str(s.samples), f"{s.duration:.4g}"] for s in segs]
        parts.append("<h2>Segments</h2><p>fitted in this order, the estimates carried from one to the next; the figures show the last.</p>" + _table(["segment", "samples", "duration [s]"], rows))
    parts.append("<h2>Figures</h2>")
    for f, alt in (("parameters", "the estimated entries over time and the returned estimate"), ("bode", "frequency response of the model"),
                   ("step", "step responses of the model"), ("states", "measured states and the observer's estimate"),
                   ("diagnostics", "error signal, V and excitation")):
        parts.append(figures.html(f, alt))
    parts.append("<h2>Configuration</h2><pre>" + _e(_config_text(fr)) + "</pre>")
    parts.append("</body></html>")
    return "\n".join(p for p in parts if p)


def _matrix(M: np.ndarray) -> str:
    M = np.atleast_2d(M)
    return _table([""] * M.shape[1], [[_num(v) for v in row] for row in M], left=0)


PICKED = {  # the choices of auto.resolve, in words (estimates.json "picked" keeps the numbers)
    "prefilter.method": "prefilter", "prefilter.cutoff_hz": "prefilter cut-off (Hz)",
    "prefilter.noise_to_signal": "noise / signal of the measurements", "prefilter.signal_band_hz": "signal band (Hz)",
    "a": "observer speed a (rad/s)", "input_band_hz": "input band (Hz)", "plant_speed": "plant speed (rad/s)",
    "regressor_gain": "regressor gain", "memory_s": "memory of the estimates (s)", "gamma_A": "Gamma_A", "gamma_B": "Gamma_B", "A_H": "A_H", "Q": "Q",
    "projection.theta_max": "projection radius theta_max",
}


def picked_rows(picked: dict, prefix: str = "") -> list[tuple[str, str]]:
    """The choices made from the data as (what, value) rows: numbers to 4 significant digits,
    matrices as rows of them, nested tables flattened (prefilter.cutoff_hz)."""
    rows = []
    for key, value in picked.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            rows += picked_rows(value, path + ".")
            continue
        rows.append((PICKED.get(path, path), _value(value)))
    return rows


def _value(v) -> str:
    if isinstance(v, (bool, np.bool_)) or v is None:
        return str(v)
    if isinstance(v, (int, float, np.integer, np.floating)):
        return f"{float(v):.4g}"
    if isinstance(v, (list, tuple, np.ndarray)):
        try:
            arr = np.asarray(v, dtype=float)
        except (TypeError, ValueError):  # not numbers
            return ", ".join(map(str, v))
        return np.array2string(arr, precision=4, separator=", ", suppress_small=True).replace("\n", "")
    return str(v)


__all__ = ["render"]

"""The paper's Section IV examples, reproduced beside the paper's reported values.

Each example is a configuration in ``adaptid/examples/`` (also ``examples/``
in the source tree). Every example is run in several variants:

full-state (Sec. IV.1)
    ``noisy``       the paper's setting: sigma = 0.1 measurement noise, u2 on,
                    x^_f from a zero-phase Butterworth (NOTES §3);
    ``noise-free``  Sec. II-G: no noise, x^_f = x, u2 = 0.
partial-state (Sec. IV.2)
    ``noisy``, ``noise-free`` as above (Sec. III), and the same two with the
    known coupling A_2 x^_2 kept in the observer (NOTES §4), plus coupling
    with Gamma_A = 100, Gamma_B = 10: noise-free, and noisy with u2 off.
both
    ``noisy, default pipeline``  the same noisy record with every choice left
                    to adaptid (a configuration with only [model] and [data];
                    coupling on for p < n), refined by output error.

The paper does not state the simulated duration; the examples use 200 s.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np

from ..inputs import config as cfgmod
from ..inputs.config import Config
from .. import __version__
from ..inputs.recording import Recording, write_csv
from ..identify.result import FitResult
from ..identify.pipeline import fit
from ..outputs.files import OutputDir, estimates_dict, to_jsonable, trajectory_table, write_json
from ..observer.prefilter import PrefilterSpec
from ..simulation.truth import SimulationResult, run_simulation

EXAMPLES = {"full-state": "full_state.toml", "partial-state": "partial_state.toml"}

# Section IV, as printed in the paper.
PAPER_REPORTED = {
    "full-state": {
        "noisy": {"A": [[-1.429, 0.98761], [-4.561, -2.194]], "B": [[0.96722], [2.0292]]},
        "noise-free": {"A": [[-1.0041, 1.0005], [-4.0359, -1.9959]], "B": [[1.0009], [2.0076]]},
    },
    "partial-state": {
        # A1* and B1*; the paper does not say whether its run had noise (Sec. IV says 0.1 for both cases).
        "noisy": {"A": [[-1.0113, 1.0], [-4.0, -2.0]], "B": [[0.41629], [2.0]]},
    },
}


@dataclass(frozen=True, eq=False)
class Variant:
    name: str
    config: Config
    simulation: SimulationResult
    fit: FitResult


def example_config(name: str) -> Config:
    """The configuration of a paper example ("full-state" or "partial-state")."""
    ref = resources.files("adaptid").joinpath("examples", EXAMPLES[name])
    with resources.as_file(ref) as path:
        cfg = cfgmod.load(path)
    return replace(cfg, source=f"adaptid/examples/{EXAMPLES[name]}")


def noise_free(cfg: Config) -> Config:
    """Sec. II-G: no noise, x^_f = the measurement, u2 = 0."""
    sim = replace(cfg.simulation, measurement_noise=0.0, process_noise=0.0)
    ob = replace(cfg.observer, robust=False, noise_free=True)
    return replace(cfg, observer=ob, prefilter=PrefilterSpec(), simulation=sim)


def default_pipeline(cfg: Config) -> Config:
    """The example's model and record with every choice left to adaptid (identify/auto.py), as a
    configuration with only [model] and [data] gets, the output-error refinement included;
    for p < n with coupling = true (README)."""
    full = cfg.model.full_state
    ob = cfgmod.ObserverConfig(coupling=not full, projection=None if full else "auto")
    return replace(cfg, observer=ob, prefilter=PrefilterSpec("auto"), averaging=cfgmod.AveragingSpec(),
                   passes=cfgmod.PassesSpec(), refine=cfgmod.RefineSpec())


def variants(name: str) -> list[tuple[str, Config]]:
    base = example_config(name)
    out = [("noisy", base), ("noise-free", noise_free(base))]
    if name == "partial-state":
        coup = replace(base, observer=replace(base.observer, coupling=True))
        out += [("noisy, coupling", coup), ("noise-free, coupling", noise_free(coup))]
        fast = replace(coup, observer=replace(coup.observer, gamma_A=100.0, gamma_B=10.0))
        out.append(("noise-free, coupling, gamma x10", noise_free(fast)))
        out.append(("noisy, coupling, gamma x10, u2 off", replace(fast, observer=replace(fast.observer, robust=False))))
    out.append(("noisy, default pipeline", default_pipeline(base)))
    return out


def run_variant(name: str, cfg: Config) -> Variant:
    sim = run_simulation(cfg.simulation, cfg.truth_A, cfg.truth_B, cfg.model.p, bias=cfg.model.bias)
    rec = Recording(sim.t, sim.u, sim.y, source="simulation")
    return Variant(name, cfg, sim, fit(cfg, rec, x_true=sim.x))


def run_example(name: str, out: Path, plots: bool = True, figure_format: str = "png", dpi: float = 110) -> list[Variant]:
    """Run every variant of one example and write its results into ``out`` (the figures in
    ``figure_format`` at ``dpi``)."""
    runs = [run_variant(v, c) for v, c in variants(name)]
    paper = PAPER_REPORTED[name]
    with OutputDir(out) as tmp:
        data = {
            "adaptid_version": __version__,
            "example": name,
            "duration": runs[0].fit.duration,
            "note": "The paper states no duration; 200 s chosen. 'noisy' is the paper's setting.",
            "variants": {},
        }
        for r in runs:
            d = estimates_dict(r.fit)
            if r.name in paper:
                d["paper_reported"] = paper[r.name]
            data["variants"][r.name] = d
        write_json(tmp / "estimates.json", to_jsonable(data))
        main = runs[0]
        header, cols = trajectory_table(main.fit, x_true=main.simulation.x)
        write_csv(tmp / "trajectories.csv", header, cols)
        if plots:
            _figures(name, runs, tmp, figure_format, dpi)
    return runs


def _figures(name: str, runs: list[Variant], tmp: Path, figure_format: str = "png", dpi: float = 110) -> None:
    from ..outputs.plots import FigureSet, parameters_figure, states_figure

    figures = FigureSet(tmp, figure_format, dpi)
    fig = "fig1" if name == "full-state" else "fig2"
    for r in runs[:2]:
        suffix = "" if r.name == "noisy" else "_noise_free"
        res = r.fit.result
        states = r.fit.signal_names()[2]
        figures.save(states_figure(res.t, res.x_hat, r.simulation.x[r.fit.prefiltered.keep], states, reference_label="true",
                                   title=f"{name}, {r.name}: true states and the observer's estimate x̂"), f"{fig}_states{suffix}")
    mdl = runs[0].config.model
    truth = mdl.theta_of(runs[0].config.truth_A, runs[0].config.truth_B)
    for r in runs:
        tag = r.name.replace(", ", "_").replace(" ", "_").replace("-", "_")
        figures.save(parameters_figure(r.fit.result.t, r.fit.result.theta, r.fit.parameter_labels(), truth=truth, average_from=r.fit.average_from,
                                       estimate=mdl.theta_of(r.fit.A_est, r.fit.B_est), std_errors=r.fit.std_errors,
                                       estimate_kind=r.fit.estimate_kind, title=f"{name}, {r.name}: estimated entries"), f"parameters_{tag}")


def summary(name: str, runs: list[Variant]) -> str:
    """Text table: one row per variant (final and averaged) and the paper's values."""
    mdl = runs[0].config.model
    names = mdl.parameter_names()
    truth = mdl.theta_of(runs[0].config.truth_A, runs[0].config.truth_B)
    paper = PAPER_REPORTED[name]
    rows: list[tuple[str, np.ndarray]] = [("true", truth)]
    for r in runs:
        if r.name in paper:
            rep = paper[r.name]
            rows.append((f"paper's reported ({r.name})", mdl.theta_of(np.array(rep["A"]), np.array(rep["B"]))))
        rows.append((f"adaptid {r.name}, final", mdl.theta_of(r.fit.A_hat, r.fit.B_hat)))
        rows.append((f"adaptid {r.name}, averaged", mdl.theta_of(r.fit.A_hat_avg, r.fit.B_hat_avg)))
        if r.fit.estimate_kind == "refined":
            rows.append((f"adaptid {r.name}, refined", mdl.theta_of(r.fit.A_est, r.fit.B_est)))
    w = max(len(label) for label, _ in rows)
    sim = runs[0].config.simulation
    f0 = runs[0].fit
    trim = f0.prefiltered.t[0] - f0.recording.t[0]
    lines = [
        f"{name}: {f0.duration:g} s at {sim.rate_hz:g} Hz, u = sin t + sin 5t; noisy = the paper's setting, "
        f"sigma = {sim.measurement_noise} (prefilter edges of {trim:.2g} s trimmed at each end)"
    ]
    lines.append(f"  {'':{w}}" + "".join(f" {n:>9}" for n in names) + f" {'max|err|':>9}")
    for label, v in rows:
        err = "" if label == "true" else f" {np.abs(v - truth).max():9.2e}"
        lines.append(f"  {label:{w}}" + "".join(f" {x:9.4f}" for x in v) + err)
    return "\n".join(lines)

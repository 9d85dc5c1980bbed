"""Layer 6, what goes out: a FitResult into files a user keeps.

- files.py: the result folder (estimates.json, the trajectories), written atomically;
- plots.py: the figures of a fit and FigureSet, which saves them (png, svg, pdf);
- modelplots.py: figures of an identified model (Bode, step, compare, residual autocorrelation);
- drawing.py: what both draw with (matplotlib imported on use, long traces thinned);
- report.py: the self-contained report.html.

May import: layers 1-5, adaptid.errors.
"""

"""Layer 6, what goes out: a FitResult into files a user keeps.

- files.py: the result folder (estimates.json, trajectories.csv), written atomically;
- plots.py: the figures (matplotlib, imported on use);
- report.py: the self-contained report.html.

May import: layers 1-5, adaptid.errors.
"""

"""Layer 4, what comes in: configurations and recordings.

- config.py: the TOML configuration, table by table, into typed specs;
- readers.py: CSV, Parquet, MATLAB .mat files and tables into a Recording; segments, detrending;
- recording.py: the Recording container (t, u, y) and CSV writing.

May import: layers 1-3 (the prefilter's spec, the signal makers), adaptid.errors.
"""

"""Layer 5, identification: from a configuration and a recording to estimates.

The stages of a fit, in the order they run (pipeline.py shows them):
configure.py (the observer of a configuration) -> plan.py (checks, auto.py's
choices from the data, prefilter, design, gain) -> passes.py (the observer over
the record) -> refine.py (output-error refinement); result.py holds the
FitResult, and verdict.py judges it (FitResult.verdict). Beside them: validation.py (fit %, residuals), excitation.py (the
regressor's excitation) and baselines.py (least squares, RLS, UKF).

May import: layers 1-4, adaptid.errors.
"""

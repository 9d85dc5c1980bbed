"""Layer 3, simulation of linear models.

- lti.py: the one simulator of a model x' = A x + B u over a record (exact
  discretization, the recursion in C), used by validation, the passes, the
  refinement and the truth simulator;
- truth.py: the true plant with process and measurement noise and exact inputs;
- signals.py: the input signals (sines, multisines, steps, chirps, PRBS).

May import: layers 1-2 (the C binding's recursion), adaptid.errors.
"""

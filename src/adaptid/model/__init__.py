"""Layer 1, the paper's mathematics: what holds before any data or integration.

- structure.py: the model x' = A x + B u, C = [I_p 0], its known and unknown
  entries and the parameter vector theta (Assumption 3.1);
- design.py: P, sigma*, L and the paper's conditions (Eq. 3 / 18, Section II, III);
- gains.py: the adaptation gain K = Gamma_A, Gamma_B (and Gamma_x, NOTES §5), the regressor's Gram matrix.

May import: numpy, scipy, adaptid.errors.
"""

"""Layer 2, the per-sample engine: the adaptive observer of Eq. (2) / (17) with the adaptation
of Eq. (4) / (21), sample by sample.

- spec.py: EngineSpec (every constant a step needs), the results, and the interface
  (Core) both backends implement;
- reference.py: the NumPy reference backend (the equations, readable);
- compiled.py: the C core's backend (core/, bound by _core.c);
- observer.py: the streaming Observer facade, which picks a backend by name, and its batch run;
- prefilter.py: the recorded estimate x^_f (Assumption 2.3), offline and causal;
- batch.py: many runs over all cores.

May import: layer 1 (adaptid.model), adaptid.errors. The backends import only spec.py.
"""

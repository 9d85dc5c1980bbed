"""Layer 7, the applications: what a user runs.

- cli.py: the command line (adaptid design, simulate, fit, validate, montecarlo, stream, reproduce);
- stream.py: the observer on a stream of samples from standard input;
- montecarlo.py: noise studies over many seeds;
- reproduce.py: the paper's Section IV.

May import: everything below.
"""

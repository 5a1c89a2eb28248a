"""promplan.solvers: the math of movement primitives (no Zenoh, no robot).

Modules mirror the math: ``basis`` (phase and Gaussian basis), ``linalg``
(Cholesky-based helpers), ``gaussian`` (Gaussian conditioning), and the primitives,
reduction, policy search and constrained conditioning subpackages.
"""

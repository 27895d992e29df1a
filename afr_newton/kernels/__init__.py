"""Warp kernels of the fall-recovery task: small pure functions of world-major arrays.

The env (``afr_newton.env``) only orchestrates them. Each kernel is tested against a NumPy reference
in ``tests/test_kernels.py``. Conventions follow Newton: ``tid = wp.tid()`` first, inputs then
``# outputs``, units in brackets.
"""

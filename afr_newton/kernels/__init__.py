"""Warp kernels of the fall-recovery task: small pure functions of world-major arrays.

The env (``afr_newton.env``) only orchestrates them. Each kernel is tested against a NumPy reference
in ``tests/test_kernels.py``. Conventions follow Newton: ``tid = wp.tid()`` first, inputs then
``# outputs``, units in brackets. The reward terms and the stable-standing conditions are declared once, in
the tables of ``rewards.py`` and ``terminations.py``; what the kernels read comes in ``@wp.struct``s
(``state.py``'s StepState, RobotConsts, JointMap), so no launch takes more than 12 arguments.
"""

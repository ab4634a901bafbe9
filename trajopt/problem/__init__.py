"""What is optimised: the per-step objectives, the :class:`~trajopt.problem.problem.Problem`
and the exact evaluation of any trajectory.

Above :mod:`trajopt.motion`; below the formulations, which build programmes of a problem.
"""

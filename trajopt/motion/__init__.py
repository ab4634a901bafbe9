"""Trajectories and vehicles: piecewise-linear, Bezier and OCP trajectories, the vehicle
models and the kinematics as flown.

Above :mod:`trajopt.model`: a trajectory knows the scenario's limits, not the channel.
"""

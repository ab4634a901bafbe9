"""The world: the scenario, the network, the path-loss laws, the antennas, the relay and the
channel that turns UAV positions into every UE's rate.

The lowest layer of the package: it imports only :mod:`trajopt.errors`,
:mod:`trajopt.status` and :mod:`trajopt.util`.
"""

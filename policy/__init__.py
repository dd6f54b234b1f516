"""Grasp policies: baselines (oracle, geometric) and, later, the ZeroGrasp network.

Policies see only what a real robot sees (the observation dict of ``ZeroGraspPick-v0``);
the ``oracle`` is the one documented exception (privileged simulator state).
"""

"""Evaluation, the top layer: it runs policies found by name through the registry
(:mod:`zerograsp_env.policies`) in the env and measures them. Nothing below imports it.

One module per stage:

* :mod:`.evaluate`: the closed-loop protocol (``zerograsp-evaluate``, ``python -m zerograsp_env.evaluate``);
* :mod:`.compare`: every policy on the same scenes of library objects (``zerograsp-compare``);
* :mod:`.grasp_ap`: GraspNet-style grasp AP on dataset scenes (``zerograsp-grasp-ap``);
* :mod:`.graspability`: which objects a verified label grasp can pick (privileged);
* :mod:`.reconstruction`: reconstruction metrics of the networks on dataset scenes;
* :mod:`.benchmark`: speed figures of the cell and the policies (``zerograsp-benchmark``).
"""

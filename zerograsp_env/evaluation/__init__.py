"""Evaluation, the top layer: it runs policies found by name through the registry
(:mod:`zerograsp_env.policies`) in the env and measures them. Nothing below imports it.

One module per stage (each command builds its options from its config dataclass with
:mod:`zerograsp_env.cli`; result files are written atomically):

* :mod:`.evaluate`: the closed-loop protocol, one policy over scenes (``zerograsp-evaluate``,
  ``python -m zerograsp_env.evaluate``);
* :mod:`.objects`: which objects the scenes are built from (library splits exported and
  decomposed once into the cache, the built-in set, a mesh folder);
* :mod:`.compare`: every policy on the same scenes, reusing earlier per-policy results
  (``zerograsp-compare``);
* :mod:`.comparison_report`: the comparison's table, Markdown, plot and JSON;
* :mod:`.clutter_removal`: the VGN / GIGA clutter-removal benchmark for a set of policies, with
  GIGA's published table beside ours (``zerograsp-clutter-removal``);
* :mod:`.statistics`: bootstrap intervals over clusters (scenes, rounds), paired bootstraps and
  McNemar tests;
* :mod:`.graspability`: which objects a verified label grasp can pick (privileged;
  ``zerograsp-graspability``);
* :mod:`.grasp_truth`: the true surface between the pads of a grasp (privileged; the failure
  diagnoses of ``examples/``);
* :mod:`.grasp_ap_metric`: GraspNet-style grasp AP of ranked grasps against true models;
* :mod:`.grasp_ap`: that AP for registered policies on dataset scenes (``zerograsp-grasp-ap``);
* :mod:`.reconstruction`: reconstruction metrics of the networks on dataset scenes
  (``zerograsp-reconstruction``);
* :mod:`.benchmark`: speed figures of the cell and the policies (``zerograsp-benchmark``);
* :mod:`.hold_test`: does a grasped object stay in the simulated hand (lift, carry, shake;
  physics variants; ``zerograsp-hold-test``);
* :mod:`.label_quality`: executes labelled positives and negatives of held-out dataset scenes
  with the hand and the arm (``zerograsp-label-quality``);
* :mod:`.ranking`: does a policy's own score rank its grasps? Its top grasps per object of
  held-out dataset scenes executed with the hand: precision@1 / @10, AUC, reliability plot
  (``zerograsp-ranking``);
* :mod:`.output`: the atomic JSON / text writes of the result files.
"""

"""Grasp policies: baselines (oracle, geometric) and the ZeroGrasp network (the middle layer:
it imports :mod:`zerograsp_env` below it, never :mod:`zerograsp_env.evaluation` above it).

Policies see only what a real robot sees (the observation dict of ``ZeroGraspPick-v0``);
the ``oracle`` is the one documented exception: it receives the simulator's ground truth as an
explicit argument of ``act``. Where each stage lives:

* shared by the policies: :mod:`.perception` (normals, voxel downsampling, free-space test),
  :mod:`.memory` (the repeat penalty), :mod:`.grasp_nms`;
* :mod:`.oracle`; :mod:`.geometric` (+ :mod:`.geometric_config`, :mod:`.geometric_candidates`);
* masks from depth: :mod:`.instance_segmentation` (+ :mod:`.segmentation_config`,
  :mod:`.support_plane`, :mod:`.instance_clustering`);
* ZeroGrasp: :mod:`.observation` (network input), :mod:`.grasp_decoding`,
  :mod:`.contact_refinement`, :mod:`.zerograsp` (the policy and its variants, registered as
  entry points) with :mod:`.zerograsp_config`;
* the network :mod:`.model`, its weights :mod:`.weights`, training :mod:`.train` with
  :mod:`.metrics`, and its data :mod:`.data`.

Why this package loads Triton: the network's ocnn imports Triton (installed with torch), whose
``libtriton.so`` bundles its own LLVM. Mesa's software renderer (llvmpipe, used by EGL and
OSMesa without a GPU) loads the system's ``libLLVM`` into the process's global symbol scope
(OSMesa at ``import mujoco``, EGL at the first renderer), and from then on Triton's static
initialisers bind to that LLVM's symbols and segfault while loading (checked: triton 3.8,
torch 2.14, Mesa's libLLVM-15; closing the renderer does not help). Every policy import passes
through here, so :func:`load_triton` runs before any network code: before any renderer it is a
plain import; after one, Triton is loaded with ``RTLD_DEEPBIND`` so that it binds to its own
LLVM first. Either way a policy can be imported before or after the env renders.
"""

from __future__ import annotations

import importlib.util
import os
import sys

__all__ = ["load_triton"]


def _shared_llvm_loaded() -> bool:
    """Whether a shared ``libLLVM`` (Mesa's llvmpipe) is mapped into this process (Linux)."""
    try:
        with open("/proc/self/maps") as maps:
            return any("libLLVM" in line for line in maps)
    except OSError:
        return False


def load_triton() -> None:
    """Import Triton, if it is installed, in a way that cannot crash (see the module docstring)."""
    if "triton" in sys.modules or importlib.util.find_spec("triton") is None:
        return
    if not (_shared_llvm_loaded() and hasattr(os, "RTLD_DEEPBIND")):
        import triton  # noqa: F401
        return
    flags = sys.getdlopenflags()
    sys.setdlopenflags(flags | os.RTLD_DEEPBIND)  # Triton's own LLVM before the one already loaded
    try:
        import triton  # noqa: F401
    finally:
        sys.setdlopenflags(flags)


load_triton()

"""Object data for training and evaluation: a procedural Objaverse-LVIS-like object library
(:mod:`policy.data.shapes`, :mod:`policy.data.library`) and importers for real meshes, a folder
or a local Objaverse download (:mod:`policy.data.mesh_import`)."""

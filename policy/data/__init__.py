"""Objects and the grasp dataset: a procedural Objaverse-LVIS-like object library with a
graspability filter (:mod:`policy.data.shapes`, :mod:`policy.data.library`), importers for real
meshes (:mod:`policy.data.mesh_import`), the dataset's object set (library + benchmark folders,
:mod:`policy.data.object_sets`), executed grasp labels (:mod:`policy.data.executed_labels`,
:mod:`policy.data.object_store`), scenes and their labels (:mod:`policy.data.scenes`), the
generator (:mod:`policy.data.generate`) and the torch dataset (:mod:`policy.data.dataset`)."""

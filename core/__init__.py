"""nurbsface.core: the UI-free engine (NURBS, meshes, muscles, FACS, lips, timeline, project, export).

Never imports Qt. pyvista/VTK only inside ``nurbsface.core.render``, imported lazily.
"""

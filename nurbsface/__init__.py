"""nurbsface: muscle-based 3D facial animation with NURBS muscles, FACS and lip-sync from video.

The code lives in the design card's top-level folders (core/, app/, widgets/, resources/), installed
under this one namespace: ``nurbsface.core``, ``nurbsface.app``, ``nurbsface.widgets``,
``nurbsface.resources``.
"""

__version__ = "0.1.0"

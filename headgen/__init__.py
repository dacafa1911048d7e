"""Build-time generator of the built-in head (not imported by the application at run time).

``python -m nurbsface.headgen --out resources/`` regenerates ``resources/default_head.*``
(:mod:`.build`: the SDF skin, eyes, landmarks; :mod:`.mouth`: teeth, gums, tongue).
"""

from .build import (
    PARAMS,
    assemble,
    build_skin,
    derived_constants,
    flip_to_delaunay,
    generate,
    main,
    mirror_index,
    reassemble,
    save_head,
    signed_volume,
    skin_of,
    split_long_edges,
)
from .mouth import MOUTH_GROUPS, mouth_parts

__all__ = [
    "MOUTH_GROUPS",
    "PARAMS",
    "assemble",
    "build_skin",
    "derived_constants",
    "flip_to_delaunay",
    "generate",
    "main",
    "mirror_index",
    "mouth_parts",
    "reassemble",
    "save_head",
    "signed_volume",
    "skin_of",
    "split_long_edges",
]

"""Moved to ``mgt.fitting.refine`` (the two post-network stages, the fit to the image and the normal-map refinement,
live side by side in ``mgt.fitting``). This alias stays for one release."""

import warnings

from mgt.fitting.refine import *  # noqa: F401,F403
from mgt.fitting.refine import RefineConfig, fixed_vertices, pixel_normals, read_normal_map, refine, refine_upsamplers  # noqa: F401

warnings.warn("mgt.inference.refine moved to mgt.fitting.refine", DeprecationWarning, stacklevel=2)

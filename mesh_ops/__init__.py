"""Pure geometry on ``(V, F)`` arrays and tensors: no learning code lives here.

Modules:
    checks       input validation shared by the public entry points
    topology     edges, connected components, hashes, breadth-first orders
    weights      cotangent weights (raw and positive), vertex normals
    rotations    batched polar decomposition, SO(3) log / exp, symmetric packing
    deformation  the 9D deformation representation: ``encode`` and ``Reconstructor``
"""

from mesh_ops.deformation import Reconstructor, encode, identity_dr

__all__ = ["Reconstructor", "encode", "identity_dr"]

"""Pure geometry on ``(V, F)`` arrays and tensors: no learning code lives here.

Modules:
    checks        input validation shared by the public entry points (arrays, meshes, tensors, scalars)
    topology      edges, adjacency, connected components, hashes, breadth-first orders
    cotangent     cotangent edge weights (raw, as libigl, and the positive map)
    normals       face and vertex normals (numpy, and differentiable torch)
    alignment     rigid / similarity alignment of corresponding points (Kabsch / Umeyama)
    projection    pinhole projection (OpenCV convention), numpy and torch alike
    rotations     batched polar decomposition, SO(3) log / exp, symmetric packing
    sparse_solve  sparse Cholesky factor-once / solve-many, differentiable in torch
    sampling      mesh hierarchies (decimation, barycentric up/down-sampling operators)
    deformation   the 9D deformation representation: ``encode`` and ``Reconstructor``

(``weights`` is a compatibility alias of ``cotangent`` and ``normals``.) Nothing here imports from ``mgt``.
"""

from mesh_ops.deformation import Reconstructor, encode, identity_dr

__all__ = ["Reconstructor", "encode", "identity_dr"]

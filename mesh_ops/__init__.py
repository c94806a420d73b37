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
    cache         the on-disk cache folder (``$MGT_CACHE_DIR``)
    deformation   the 9D deformation representation: ``encode`` and ``DRDecoder`` (DR -> vertices)

Nothing here imports from ``mgt``. The package's own names (``encode``, ...) load ``deformation`` (and torch)
on first use, so that the light modules (``checks``, ``cache``, ``topology``) import without it.
"""

__all__ = ["DRDecoder", "encode", "identity_dr"]


def __getattr__(name: str):
    if name in __all__ or name == "Reconstructor":  # Reconstructor: DRDecoder's deprecated name (one release)
        from mesh_ops import deformation

        return deformation._deprecated_alias(name) or getattr(deformation, name)
    raise AttributeError(f"module 'mesh_ops' has no attribute {name!r}")

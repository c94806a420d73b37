"""Former home of the cotangent weights and vertex normals (kept so existing imports keep working).

New code imports ``mesh_ops.cotangent`` (edge weights) and ``mesh_ops.normals`` (normals).
"""

from mesh_ops.cotangent import cotangent_weights, positive_weights
from mesh_ops.normals import face_normals, vertex_face_incidence, vertex_normals

__all__ = ["cotangent_weights", "face_normals", "positive_weights", "vertex_face_incidence", "vertex_normals"]

"""CPU rendering by ray casting (trimesh + embreex): RGB, mask, camera-space normals, depth."""

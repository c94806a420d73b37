"""Training data: synthetic clothed humans (generator, garments, poses) and loaders."""

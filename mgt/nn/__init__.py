"""Neural-network modules of MGTNet (image features, projection, graph layers)."""

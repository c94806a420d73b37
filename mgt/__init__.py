"""mgt: topology-consistent clothed-human reconstruction."""

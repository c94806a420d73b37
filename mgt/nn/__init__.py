"""Neural-network layers of MGTNet: fast FeaSt graph convolution, AFEN image features, the perspective
projection layer, and the normal-map U-Net. The networks themselves are assembled in ``mgt.model``.

May import mesh_ops and torch; never ``mgt.data``, ``mgt.training`` or anything above (import-linter contract).
"""

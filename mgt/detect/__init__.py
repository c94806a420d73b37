"""Photo front end: people, 2D / 3D keypoints and person masks from a bare image, offline.

The models are MediaPipe's BlazePose (Apache-2.0) run with the LiteRT interpreter (``ai-edge-litert``); the
pre- and post-processing (anchors, non-maximum suppression, rotated regions of interest, landmark decoding,
mask warping) is ours, written from the model cards. ``models`` fetches and verifies the model files once,
``blazepose`` holds the pure array maths, ``detector`` runs them, ``formats`` converts and writes the results.

Imports: numpy, OpenCV, ``mesh_ops.cache`` and the torch-free shared helpers (``mgt.io``, ``mgt.errors``, the
keypoint layouts of ``mgt.keypoint_layouts``); no torch, no learning code, nothing of the body models, fitting,
inference, evaluation, training or the CLI (import-linter contracts in pyproject.toml,
``tests/test_detect_torch_free.py``).
"""

from mgt.detect.detector import Person, PoseDetector, detect_people

__all__ = ["Person", "PoseDetector", "detect_people"]

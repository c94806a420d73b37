"""Photo front end: people, 2D / 3D keypoints and person masks from a bare image, offline.

The models are MediaPipe's BlazePose (Apache-2.0) run with the LiteRT interpreter (``ai-edge-litert``); the
pre- and post-processing (anchors, non-maximum suppression, rotated regions of interest, landmark decoding,
mask warping) is ours, written from the model cards. ``models`` fetches and verifies the model files once,
``blazepose`` holds the pure array maths, ``detector`` runs them, ``formats`` converts and writes the results.

Imports: numpy, OpenCV, ``mgt.io``, ``mgt.errors`` and the keypoint layouts of ``mgt.fitting.keypoints``; no
learning code, nothing from inference, evaluation, training or the CLI.
"""

from mgt.detect.detector import Person, PoseDetector, detect_people

__all__ = ["Person", "PoseDetector", "detect_people"]

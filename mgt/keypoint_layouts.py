"""Keypoint layouts: joint names, skeleton edges and index maps between the detectors' joint sets and COCO-17.

A torch-free leaf of the shared helpers (with ``mgt.io``, ``mgt.errors``, ``mgt.schemas``, ``mgt.config``): it
imports nothing, so the photo front end (``mgt.detect``) reads the layouts without loading the body models.
``mgt.body.base`` (the keypoint regressors' row order) and ``mgt.fitting.keypoints`` (the keypoint file readers)
re-export these names. Formats in ``docs/keypoints.md``; "left" is the person's left.

Index maps ``A_TO_B`` give, for each joint k of layout B, the joint of layout A it is read from:
``b[k] = a[A_TO_B[k]]`` (``MEDIAPIPE33_TO_BODY25``: the mean of several landmarks, none for a joint MediaPipe
lacks).
"""

# The COCO-17 keypoints, in the row order of ``BodyModel.keypoint_regressor``: the one joint set of the fit.
COCO17_NAMES = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder", "left_elbow",
    "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle",
    "right_ankle",
)  # fmt: skip
N_KEYPOINTS = len(COCO17_NAMES)
# Index pairs of the COCO skeleton (for drawing and for the depth initialisation of the fit).
COCO17_EDGES = (
    (0, 1), (0, 2), (1, 3), (2, 4), (5, 6), (5, 7), (7, 9), (6, 8), (8, 10), (5, 11), (6, 12), (11, 12), (11, 13),
    (13, 15), (12, 14), (14, 16),
)  # fmt: skip
# The left/right swap of COCO-17 (index of the mirrored joint).
COCO17_FLIP = (0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15)

BODY25_NAMES = (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "MidHip", "RHip", "RKnee",
    "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar", "LBigToe", "LSmallToe", "LHeel", "RBigToe",
    "RSmallToe", "RHeel",
)  # fmt: skip
OPENPOSE_COCO18_NAMES = (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "RHip", "RKnee", "RAnkle",
    "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar",
)  # fmt: skip
MEDIAPIPE33_NAMES = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye", "right_eye_outer",
    "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder", "right_shoulder", "left_elbow",
    "right_elbow", "left_wrist", "right_wrist", "left_pinky", "right_pinky", "left_index", "right_index",
    "left_thumb", "right_thumb", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_heel", "right_heel", "left_foot_index", "right_foot_index",
)  # fmt: skip

# COCO-17 joint k <- source joint MAP[k].
BODY25_TO_COCO17 = (0, 16, 15, 18, 17, 5, 2, 6, 3, 7, 4, 12, 9, 13, 10, 14, 11)
OPENPOSE_COCO18_TO_COCO17 = (0, 15, 14, 17, 16, 5, 2, 6, 3, 7, 4, 11, 8, 12, 9, 13, 10)
MEDIAPIPE33_TO_COCO17 = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)
# BODY_25 joint k <- mean of these MediaPipe landmarks (empty: not in MediaPipe's layout -> confidence 0).
MEDIAPIPE33_TO_BODY25 = (
    (0,), (11, 12), (12,), (14,), (16,), (11,), (13,), (15,), (23, 24), (24,), (26,), (28,), (23,), (25,), (27,),
    (5,), (2,), (8,), (7,), (31,), (), (29,), (32,), (), (30,),
)  # fmt: skip

assert len(MEDIAPIPE33_TO_BODY25) == len(BODY25_NAMES)

__all__ = [
    "BODY25_NAMES",
    "BODY25_TO_COCO17",
    "COCO17_EDGES",
    "COCO17_FLIP",
    "COCO17_NAMES",
    "MEDIAPIPE33_NAMES",
    "MEDIAPIPE33_TO_BODY25",
    "MEDIAPIPE33_TO_COCO17",
    "N_KEYPOINTS",
    "OPENPOSE_COCO18_NAMES",
    "OPENPOSE_COCO18_TO_COCO17",
]

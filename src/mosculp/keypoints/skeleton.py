"""The BlazePose 33-joint skeleton: names, left/right pairs, drawing edges."""
from __future__ import annotations

JOINT_NAMES: tuple[str, ...] = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_pinky", "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_heel", "right_heel", "left_foot_index", "right_foot_index",
)
NUM_JOINTS = len(JOINT_NAMES)
JOINT = {n: i for i, n in enumerate(JOINT_NAMES)}


def _mirror(name: str) -> str:
    if name.startswith("left_"):
        return "right_" + name[5:]
    if name.startswith("right_"):
        return "left_" + name[6:]
    if name == "mouth_left":
        return "mouth_right"
    if name == "mouth_right":
        return "mouth_left"
    return name


#: FLIP[j] is the joint on the other side of the body (itself for the nose).
FLIP: tuple[int, ...] = tuple(JOINT[_mirror(n)] for n in JOINT_NAMES)

#: Left/right pairs (left index, right index).
LR_PAIRS: tuple[tuple[int, int], ...] = tuple((i, FLIP[i]) for i in range(NUM_JOINTS) if FLIP[i] > i)

#: Groups whose left/right labels a detector swaps together: face, arms, legs.
SWAP_GROUPS: dict[str, tuple[tuple[int, int], ...]] = {
    "face": tuple(p for p in LR_PAIRS if p[0] <= 10),
    "arms": tuple(p for p in LR_PAIRS if 11 <= p[0] <= 22),
    "legs": tuple(p for p in LR_PAIRS if p[0] >= 23),
}

EDGES: tuple[tuple[int, int], ...] = (
    (11, 12), (11, 23), (12, 24), (23, 24),
    (11, 13), (13, 15), (15, 17), (15, 19), (15, 21), (17, 19),
    (12, 14), (14, 16), (16, 18), (16, 20), (16, 22), (18, 20),
    (23, 25), (25, 27), (27, 29), (27, 31), (29, 31),
    (24, 26), (26, 28), (28, 30), (28, 32), (30, 32),
    (0, 1), (1, 2), (2, 3), (3, 7), (0, 4), (4, 5), (5, 6), (6, 8), (9, 10),
)

#: COCO-17 keypoints as BlazePose joints (for PCK against COCO labels).
COCO17_FROM_BLAZEPOSE: tuple[int, ...] = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)

"""The canonical human skeleton: the SMPL body layout (22 joints, 24 with the hands).

Every source is mapped onto these names, so the retargeters read one layout whatever the input.
Index order, names and parents follow SMPL's ``kintree_table`` (PHC / SMPLSim naming, e.g.
``ZhengyiLuo/SMPLSim smpl_sim/smpllib/smpl_joint_names.py``)::

    idx name        parent      idx name         parent
     0  Pelvis        -          12  Neck          9 Spine3
     1  L_Hip       0 Pelvis     13  L_Collar      9 Spine3
     2  R_Hip       0 Pelvis     14  R_Collar      9 Spine3
     3  Spine1      0 Pelvis     15  Head         12 Neck
     4  L_Knee      1 L_Hip      16  L_Shoulder   13 L_Collar
     5  R_Knee      2 R_Hip      17  R_Shoulder   14 R_Collar
     6  Spine2      3 Spine1     18  L_Elbow      16 L_Shoulder
     7  L_Ankle     4 L_Knee     19  R_Elbow      17 R_Shoulder
     8  R_Ankle     5 R_Knee     20  L_Wrist      18 L_Elbow
     9  Spine3      6 Spine2     21  R_Wrist      19 R_Elbow
    10  L_Foot      7 L_Ankle    22  L_Hand       20 L_Wrist   (SMPL 24 only)
    11  R_Foot      8 R_Ankle    23  R_Hand       21 R_Wrist   (SMPL 24 only)

``L_Foot`` is the toe base (SMPL's "left_foot"); "L" is the subject's left.
"""

from __future__ import annotations

SMPL_JOINTS: tuple[str, ...] = (
    "Pelvis", "L_Hip", "R_Hip", "Spine1", "L_Knee", "R_Knee", "Spine2", "L_Ankle", "R_Ankle",
    "Spine3", "L_Foot", "R_Foot", "Neck", "L_Collar", "R_Collar", "Head", "L_Shoulder",
    "R_Shoulder", "L_Elbow", "R_Elbow", "L_Wrist", "R_Wrist", "L_Hand", "R_Hand",
)
SMPL_PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17,
                                 18, 19, 20, 21)
BODY_JOINTS = SMPL_JOINTS[:22]  # the SMPL-H / SMPL-X body without the SMPL hand joints

# SMPL-H in the MuJoCo depth-first order used by PHC / InterMimic and holosoma's OMOMO clips
# (holosoma-retargeting ``config_types/data_type.py: SMPLH_DEMO_JOINTS``): 22 body + 30 finger joints.
_FINGERS = ("Index", "Middle", "Pinky", "Ring", "Thumb")
SMPLH_MUJOCO_JOINTS: tuple[str, ...] = (
    ("Pelvis", "L_Hip", "L_Knee", "L_Ankle", "L_Toe", "R_Hip", "R_Knee", "R_Ankle", "R_Toe",
     "Torso", "Spine", "Chest", "Neck", "Head", "L_Thorax", "L_Shoulder", "L_Elbow", "L_Wrist")
    + tuple(f"L_{f}{k}" for f in _FINGERS for k in (1, 2, 3))
    + ("R_Thorax", "R_Shoulder", "R_Elbow", "R_Wrist")
    + tuple(f"R_{f}{k}" for f in _FINGERS for k in (1, 2, 3))
)
# PHC's MuJoCo names -> canonical names (the body joints only; fingers are dropped).
PHC_TO_CANONICAL: dict[str, str] = {
    "Pelvis": "Pelvis", "L_Hip": "L_Hip", "R_Hip": "R_Hip", "Torso": "Spine1", "L_Knee": "L_Knee",
    "R_Knee": "R_Knee", "Spine": "Spine2", "L_Ankle": "L_Ankle", "R_Ankle": "R_Ankle",
    "Chest": "Spine3", "L_Toe": "L_Foot", "R_Toe": "R_Foot", "Neck": "Neck", "L_Thorax": "L_Collar",
    "R_Thorax": "R_Collar", "Head": "Head", "L_Shoulder": "L_Shoulder", "R_Shoulder": "R_Shoulder",
    "L_Elbow": "L_Elbow", "R_Elbow": "R_Elbow", "L_Wrist": "L_Wrist", "R_Wrist": "R_Wrist",
}


def parent_of(name: str) -> str | None:
    """Canonical parent joint name (None for the pelvis)."""
    p = SMPL_PARENTS[SMPL_JOINTS.index(name)]
    return None if p < 0 else SMPL_JOINTS[p]

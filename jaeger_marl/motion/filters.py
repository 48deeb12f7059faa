"""Curation: drop discontinuous and physically infeasible frames before and after retargeting.

In the spirit of HumanPlus / ExBody2 curation (keep what a humanoid can do, remove capture
glitches) and of JAEGER §3.1 ("remove frames with discontinuous motions resulting from unstable
IK solutions"). A frame is dropped when

human side (:class:`HumanCriteria`)
  - a joint moved faster than ``max_joint_speed`` since the previous frame (capture glitch);
  - a rigid bone (thigh, shank, upper arm, forearm) differs from its clip median length by more
    than ``bone_tolerance`` (relative): a tracking failure;
    these two are judged at the capture rate, before resampling smooths a one-frame spike below
    the threshold, and every resampled frame that a flagged capture frame reaches is dropped;
  - the pelvis is lower than ``min_pelvis_height`` leg lengths above the ground (lying,
    crawling, sitting on the floor);
  - the torso (pelvis to mid-shoulders) leans more than ``max_torso_tilt`` rad from vertical;
  - the lowest foot is more than ``max_airborne`` m above the ground (climbing, stunts);

robot side (:class:`RobotCriteria`, after the IK)
  - a joint moved faster than its actuator velocity limit (``velocity_margin`` x the robot's
    ``velocity_limit``): the IK jumped between solutions;
  - the mean keypoint error exceeds ``max_keypoint_error`` m: the IK did not reach the pose.

The ground is the 5th percentile of the lowest foot joint per frame. What survives is cut into
contiguous segments; pieces shorter than ``min_segment`` s are dropped too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..task.motion_library import piece_name
from .human import HumanMotion
from .resample import source_reach

RIGID_BONES = tuple((f"{s}_{a}", f"{s}_{b}") for s in ("L", "R")
                    for a, b in (("Hip", "Knee"), ("Knee", "Ankle"), ("Shoulder", "Elbow"),
                                 ("Elbow", "Wrist")))
FOOT_JOINTS = ("L_Ankle", "R_Ankle", "L_Foot", "R_Foot")


@dataclass(frozen=True)
class HumanCriteria:
    max_joint_speed: float = 12.0  # m/s; fast punches/kicks stay below ~10 m/s
    bone_tolerance: float = 0.15
    min_pelvis_height: float = 0.45  # leg lengths
    max_torso_tilt: float = 1.2  # rad (~70 deg)
    max_airborne: float = 0.4  # m
    min_segment: float = 1.0  # s


@dataclass(frozen=True)
class RobotCriteria:
    velocity_margin: float = 1.0
    max_keypoint_error: float = 0.15  # m
    min_segment: float = 1.0  # s


def segments(keep: np.ndarray, min_length: int) -> list[tuple[int, int]]:
    """[start, stop) runs of True in ``keep`` with at least ``min_length`` frames."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], keep.astype(np.int8), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2]) if b - a >= max(min_length, 2)]


def ground_level(motion: HumanMotion) -> float:
    """Height of the floor under the feet: 5th percentile of the lowest foot joint per frame."""
    feet = [motion.index(n) for n in FOOT_JOINTS if n in motion.joint_names]
    if not feet:
        raise ValueError(f"{motion.source}: motion {motion.name!r} has no ankle or foot joints")
    return float(np.percentile(motion.positions[:, feet, 2].min(axis=1), 5))


def glitch_mask(motion: HumanMotion, criteria: HumanCriteria = HumanCriteria()) -> dict[str, np.ndarray]:
    """The capture-glitch criteria ("discontinuous", "bone_length"), (T,) at the motion's rate."""
    p, names = motion.positions, motion.joint_names
    jump = np.zeros(motion.num_frames, dtype=bool)
    jump[1:] = np.linalg.norm(np.diff(p, axis=0), axis=-1).max(axis=1) * motion.fps > criteria.max_joint_speed
    fails = {"discontinuous": jump}
    bones = [(motion.index(a), motion.index(b)) for a, b in RIGID_BONES if a in names and b in names]
    if bones:
        lengths = np.stack([np.linalg.norm(p[:, a] - p[:, b], axis=-1) for a, b in bones], axis=1)
        fails["bone_length"] = (np.abs(lengths / np.median(lengths, axis=0) - 1) > criteria.bone_tolerance).any(axis=1)
    return fails


def reached_frames(flagged: np.ndarray, src_fps: float, num_frames: int, fps: float) -> np.ndarray:
    """(num_frames,) at ``fps``: True where a flagged source frame lies within the resampled
    frame's reach (:func:`~.resample.source_reach`)."""
    hits = np.flatnonzero(flagged)
    if hits.size == 0:
        return np.zeros(num_frames, dtype=bool)
    at = np.arange(num_frames) * (src_fps / fps)  # each frame's time, in source frames
    k = np.clip(np.searchsorted(hits, at), 1, hits.size)
    nearest = np.minimum(np.abs(at - hits[k - 1]), np.abs(hits[np.minimum(k, hits.size - 1)] - at))
    return nearest <= source_reach(src_fps, fps)


def human_frame_mask(motion: HumanMotion, criteria: HumanCriteria = HumanCriteria(),
                     source: HumanMotion | None = None) -> dict[str, np.ndarray]:
    """Per-criterion boolean arrays (T,), True where the frame fails that criterion. ``source``:
    the motion at its capture rate, where ``motion`` was resampled from it; the glitch criteria
    are then judged on it."""
    p, names = motion.positions, motion.joint_names
    if source is None or source.fps == motion.fps:
        fails = glitch_mask(motion, criteria)
    else:
        fails = {name: reached_frames(mask, source.fps, motion.num_frames, motion.fps)
                 for name, mask in glitch_mask(source, criteria).items()}
    ground = ground_level(motion)
    legs = [(f"{s}_Hip", f"{s}_Knee", f"{s}_Ankle") for s in ("L", "R")]
    if all(j in names for leg in legs for j in leg) and "Pelvis" in names:
        leg = np.median([np.linalg.norm(p[:, motion.index(h)] - p[:, motion.index(k)], axis=-1)
                         + np.linalg.norm(p[:, motion.index(k)] - p[:, motion.index(a)], axis=-1)
                         for h, k, a in legs])
        fails["pelvis_low"] = motion.joint("Pelvis")[:, 2] - ground < criteria.min_pelvis_height * leg
    if all(j in names for j in ("Pelvis", "L_Shoulder", "R_Shoulder")):
        torso = 0.5 * (motion.joint("L_Shoulder") + motion.joint("R_Shoulder")) - motion.joint("Pelvis")
        cos_tilt = torso[:, 2] / np.maximum(np.linalg.norm(torso, axis=-1), 1e-9)
        fails["torso_tilt"] = cos_tilt < np.cos(criteria.max_torso_tilt)
    feet = [motion.index(n) for n in FOOT_JOINTS if n in names]
    fails["airborne"] = p[:, feet, 2].min(axis=1) - ground > criteria.max_airborne
    return fails


def robot_frame_mask(dof_pos: np.ndarray, fps: float, velocity_limit: np.ndarray,
                     keypoint_error: np.ndarray, criteria: RobotCriteria = RobotCriteria()) -> dict[str, np.ndarray]:
    """Per-criterion boolean arrays (T,), True where a retargeted frame fails that criterion."""
    jump = np.zeros(len(dof_pos), dtype=bool)
    jump[1:] = (np.abs(np.diff(dof_pos, axis=0)) * fps > criteria.velocity_margin * velocity_limit).any(axis=1)
    return {"ik_discontinuous": jump, "ik_error": keypoint_error > criteria.max_keypoint_error}


def keep_segments(fails: dict[str, np.ndarray], fps: float, min_segment: float) -> list[tuple[int, int]]:
    """Segments of frames that pass every criterion."""
    bad = np.zeros(len(next(iter(fails.values()))), dtype=bool)
    for mask in fails.values():
        bad |= mask
    return segments(~bad, int(round(min_segment * fps)))


def clean_human_motion(motion: HumanMotion, criteria: HumanCriteria = HumanCriteria(),
                       source: HumanMotion | None = None) -> list[HumanMotion]:
    """The usable pieces of ``motion``: one clip if nothing was dropped, else ``name#k`` pieces.
    ``source``: as in :func:`human_frame_mask`."""
    pieces = keep_segments(human_frame_mask(motion, criteria, source), motion.fps, criteria.min_segment)
    if pieces == [(0, motion.num_frames)]:
        return [motion]
    return [motion.frames(a, b, piece_name(motion.name, k)) for k, (a, b) in enumerate(pieces)]

"""Robot-space reference motion: clips of joint angles and root trajectory, sampled by the task.

On-disk format (one ``.npz`` per library; all clips concatenated along time)::

    robot        str                 robot name the clips were made for ("h1", "h1_2", ...)
    joint_names  (ndof,) str         joint order of dof_pos (must equal the robot's)
    clip_names   (K,) str
    clip_lengths (K,) int            frames per clip; sum = T
    fps          (K,) float          frames per second of each clip (50 for our own clips)
    dof_pos      (T, ndof) float     joint angles, rad
    root_pos     (T, 3) float        pelvis position, world frame, m
    root_quat    (T, 4) float        pelvis orientation, (w, x, y, z)

Derived per frame at load (finite differences, not stored): root linear and angular velocity in
the world frame, root linear velocity in the heading (yaw) frame, yaw rate, roll, pitch.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..atomic import atomic_write
from ..math import quat_to_rpy
from ..npz import open_npz
from ..robots.robot import Robot

REQUIRED = ("robot", "joint_names", "clip_names", "clip_lengths", "fps", "dof_pos", "root_pos", "root_quat")
# Motion rates above this are not capture rates (mocap runs at up to a few kHz); a rate of, say,
# 1e300 would turn finite-difference velocities into inf, and a resampler's kernel into all memory.
MAX_FPS = 10_000.0
# How far (rad) a clip's joint angle may lie beyond the robot's range: other retargeters' limits
# (a URDF's, say) differ from the model's a little.
RANGE_TOLERANCE = 0.2
PIECE_MARK = "#"  # curation cuts a motion into pieces named <motion>#0, <motion>#1, ...


def piece_name(motion: str, k: int) -> str:
    """The name of piece ``k`` that curation cut from ``motion``."""
    return f"{motion}{PIECE_MARK}{k}"


def source_motion(clip: str) -> str:
    """The motion a clip was cut from (the clip's own name if it is a whole motion)."""
    return clip.split(PIECE_MARK, 1)[0]


@dataclass(frozen=True)
class Clip:
    """One clip; arrays indexed by frame."""

    name: str
    fps: float
    dof_pos: np.ndarray  # (T, ndof)
    root_pos: np.ndarray  # (T, 3)
    root_quat: np.ndarray  # (T, 4) wxyz

    def __post_init__(self):
        t = self.dof_pos.shape[0]
        for field, arr, width in (("dof_pos", self.dof_pos, None), ("root_pos", self.root_pos, 3),
                                  ("root_quat", self.root_quat, 4)):
            if arr.ndim != 2 or arr.shape[0] != t or (width and arr.shape[1] != width):
                raise ValueError(f"clip {self.name!r}: {field} has shape {arr.shape}, expected ({t}, "
                                 f"{width or 'ndof'})")
            if not np.isfinite(arr).all():
                raise ValueError(f"clip {self.name!r}: {field} contains NaN or inf")
        if t < 2:
            raise ValueError(f"clip {self.name!r}: needs at least 2 frames, has {t}")
        if not 0 < self.fps <= MAX_FPS:
            raise ValueError(f"clip {self.name!r}: fps must be positive and at most {MAX_FPS:g}, got {self.fps}")
        norms = np.linalg.norm(self.root_quat, axis=1)
        if np.abs(norms - 1.0).max() > 1e-3:
            raise ValueError(f"clip {self.name!r}: root_quat rows are not unit quaternions")

    @property
    def duration(self) -> float:
        return (self.dof_pos.shape[0] - 1) / self.fps


class MotionLibrary:
    """Clips for one robot, flattened into frame arrays for vectorised lookup over worlds."""

    def __init__(self, robot: str, joint_names: Sequence[str], clips: Sequence[Clip]):
        if not clips:
            raise ValueError("a motion library needs at least one clip")
        ndof = len(joint_names)
        for clip in clips:
            if clip.dof_pos.shape[1] != ndof:
                raise ValueError(f"clip {clip.name!r}: dof_pos has {clip.dof_pos.shape[1]} columns, "
                                 f"the robot has {ndof} joints")
        self.robot = robot
        self.joint_names = tuple(joint_names)
        self.clips = tuple(clips)
        self.names = tuple(c.name for c in clips)
        lengths = np.array([c.dof_pos.shape[0] for c in clips])
        self.start = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        self.length = lengths
        self.fps = np.array([c.fps for c in clips], dtype=np.float64)
        self.duration = (lengths - 1) / self.fps
        self.dof_pos = np.concatenate([c.dof_pos for c in clips])
        self.root_pos = np.concatenate([c.root_pos for c in clips])
        self.root_quat = np.concatenate([c.root_quat for c in clips])
        self._derive_root_motion()

    def _derive_root_motion(self) -> None:
        """Root velocities (world and heading frame), yaw rate, roll and pitch per frame.

        The yaw rate is the root's angular velocity about its own z axis, as the robot's gyro reads
        it (the reward compares the two): the yaw angle's rate differs from it once the root rolls
        or pitches."""
        rpy = quat_to_rpy(self.root_quat)
        self.roll, self.pitch, yaw = rpy[:, 0], rpy[:, 1], rpy[:, 2]
        self.lin_vel_heading = np.zeros((len(self.dof_pos), 2))
        self.yaw_rate = np.zeros(len(self.dof_pos))
        self.root_lin_vel = np.zeros((len(self.dof_pos), 3))
        self.root_ang_vel = np.zeros((len(self.dof_pos), 3))
        for start, n, fps in zip(self.start, self.length, self.fps):
            sl = slice(start, start + n)
            self.root_lin_vel[sl] = np.gradient(self.root_pos[sl], axis=0) * fps
            # q and -q are the same rotation: flip signs so consecutive quaternions agree
            q = self.root_quat[sl].copy()
            flips = np.concatenate([[1.0], np.cumprod(np.where((q[1:] * q[:-1]).sum(1) < 0, -1.0, 1.0))])
            q *= flips[:, None]
            dq = np.gradient(q, axis=0) * fps
            w, v, dw, dv = q[:, :1], q[:, 1:], dq[:, :1], dq[:, 1:]
            self.root_ang_vel[sl] = 2.0 * (w * dv - dw * v + np.cross(v, dv))  # 2 (dq q*) vector part
            self.yaw_rate[sl] = 2.0 * (w * dv - dw * v - np.cross(v, dv))[:, 2]  # 2 (q* dq): body frame
            vel = self.root_lin_vel[sl, :2]
            c, s = np.cos(yaw[sl]), np.sin(yaw[sl])
            self.lin_vel_heading[sl, 0] = c * vel[:, 0] + s * vel[:, 1]
            self.lin_vel_heading[sl, 1] = -s * vel[:, 0] + c * vel[:, 1]

    def __len__(self) -> int:
        return len(self.clips)

    # ------------------------------------------------------------------------- lookup
    def frame_index(self, clip: np.ndarray, time: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Global frame indices (i0, i1) and blend weight for each (clip, time) pair; time is clamped."""
        f = np.clip(time * self.fps[clip], 0.0, self.length[clip] - 1.0)
        i0 = np.floor(f).astype(np.int64)
        i1 = np.minimum(i0 + 1, self.length[clip] - 1)
        return self.start[clip] + i0, self.start[clip] + i1, f - i0

    def sample(self, arr: np.ndarray, clip: np.ndarray, time: np.ndarray) -> np.ndarray:
        """Linear interpolation of a per-frame array at (clip, time) for each world."""
        i0, i1, w = self.frame_index(clip, time)
        w = w.reshape(-1, *([1] * (arr.ndim - 1)))
        return arr[i0] * (1.0 - w) + arr[i1] * w

    # --------------------------------------------------------------------------- files
    def save(self, path: str | Path) -> None:
        """Write atomically (temp file + rename), so an interrupted save never leaves a broken file."""
        with atomic_write(path) as f:
            np.savez(f, robot=np.array(self.robot), joint_names=np.array(self.joint_names),
                     clip_names=np.array(self.names), clip_lengths=self.length, fps=self.fps,
                     dof_pos=self.dof_pos, root_pos=self.root_pos, root_quat=self.root_quat)

    @classmethod
    def load(cls, path: str | Path) -> "MotionLibrary":
        """Read a library file, checking every field; errors name the file and the field."""
        path = Path(path)
        numbers = ("clip_lengths", "fps", "dof_pos", "root_pos", "root_quat")
        with open_npz(path, "motion library", REQUIRED) as data:
            fields = {k: data[k] for k in numbers}
            robot, joint_names, names = data.name("robot"), data.names("joint_names"), data.names("clip_names")
        for key in numbers:
            if fields[key].dtype.kind not in "iuf":  # not complex, text or objects
                raise ValueError(f"{path}: {key} must hold real numbers, got dtype {fields[key].dtype}")
        lengths = fields["clip_lengths"].reshape(-1)
        if not (np.isfinite(lengths).all() and np.array_equal(lengths, np.round(lengths))):
            raise ValueError(f"{path}: clip_lengths must be whole numbers of frames, got {lengths}")
        if lengths.size and lengths.min() < 2:
            short = int(np.argmin(lengths))
            raise ValueError(f"{path}: clip_lengths[{short}] is {lengths[short]:g}; a clip needs at least "
                             "2 frames")
        lengths = lengths.astype(np.int64)
        fps = fields["fps"].astype(np.float64).reshape(-1)
        if fps.size not in (1, lengths.size):
            raise ValueError(f"{path}: fps has {fps.size} entries; give one, or one per clip ({lengths.size})")
        fps = np.broadcast_to(fps, lengths.shape)
        if len(names) != len(lengths):
            raise ValueError(f"{path}: clip_names has {len(names)} entries, clip_lengths {len(lengths)}")
        total = int(lengths.sum())
        for key in ("dof_pos", "root_pos", "root_quat"):
            if fields[key].ndim != 2 or fields[key].shape[0] != total:
                raise ValueError(f"{path}: {key} has shape {fields[key].shape}, expected ({total}, ...) "
                                 f"from clip_lengths")
        bounds = np.concatenate([[0], np.cumsum(lengths)])
        try:
            clips = [Clip(names[k], float(fps[k]),
                          *(fields[key][bounds[k]:bounds[k + 1]].astype(np.float64)
                            for key in ("dof_pos", "root_pos", "root_quat")))
                     for k in range(len(lengths))]
            return cls(robot, joint_names, clips)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from exc

    def check_robot(self, robot: Robot) -> None:
        """Raise if this library was made for a different robot or joint order, or holds joint
        angles its robot cannot reach (beyond ``RANGE_TOLERANCE``): tracking them would throw
        the robot against its limits in every episode."""
        if self.robot != robot.name:
            raise ValueError(f"motion library is for robot {self.robot!r}, not {robot.name!r}")
        if tuple(robot.joint_names) != self.joint_names:
            raise ValueError(f"motion library for {robot.name!r} lists the joints "
                             f"{list(self.joint_names)}, not the robot's {list(robot.joint_names)}")
        low, high = robot.joint_range.T
        beyond = np.maximum(low - self.dof_pos, self.dof_pos - high)  # [frames, joints], > 0 outside
        frame, joint = np.unravel_index(np.argmax(beyond), beyond.shape)
        if beyond[frame, joint] > RANGE_TOLERANCE:
            clip = int(np.searchsorted(self.start, frame, side="right")) - 1
            raise ValueError(f"motion library: clip {self.names[clip]!r} puts {self.joint_names[joint]} at "
                             f"{self.dof_pos[frame, joint]:.3g} rad, outside its range [{low[joint]:.3g}, "
                             f"{high[joint]:.3g}] by more than {RANGE_TOLERANCE} rad")

    def split(self, holdout_fraction: float, seed: int = 0) -> tuple["MotionLibrary", "MotionLibrary"]:
        """(train, evaluation) libraries with a seeded, disjoint split of the source motions: the
        pieces curation cut from one capture (``name#0``, ``name#1``, ...) stay on one side, so no
        capture is both trained on and evaluated on."""
        if not 0.0 <= holdout_fraction <= 1.0:  # NaN fails too; at least one motion lands on each side
            raise ValueError(f"holdout_fraction must be in [0, 1], got {holdout_fraction}")
        sources = [source_motion(name) for name in self.names]
        motions = list(dict.fromkeys(sources))
        if len(motions) < 2:
            raise ValueError(f"clips='train' or 'eval' holds out whole source motions, but this library's "
                             f"clips come from {len(motions)} ({motions}); use clips='all' "
                             f"(--set task.clips=all) or retarget more motions")
        order = np.random.default_rng(seed).permutation(len(motions))
        n_eval = min(len(motions) - 1, max(1, int(round(holdout_fraction * len(motions)))))
        held_out = {motions[i] for i in order[:n_eval]}
        pick = lambda keep: MotionLibrary(self.robot, self.joint_names,
                                          [c for c, src in zip(self.clips, sources) if (src in held_out) == keep])
        return pick(False), pick(True)


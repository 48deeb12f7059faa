"""BVH motion capture files (CMU / LAFAN1 style) mapped onto the canonical skeleton.

The reader follows the BVH layout (HIERARCHY of ROOT/JOINT/End Site with OFFSET and CHANNELS,
then MOTION with Frames, Frame Time and one line of channel values per frame). Rotation channels
are Euler angles in degrees applied in the order they are listed (intrinsic). A position channel
gives its axis of the joint's translation; the axes without one keep the OFFSET's (the root's
OFFSET is usually 0; readers differ on this case, which files with all three channels never
meet). End Sites carry no data and are skipped. Units and the up axis differ between datasets,
hence ``scale`` and ``up_axis`` (LAFAN1: centimetres, y-up; CMU from cgspeed: 0.056444 m per
unit, y-up).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from ..human import HumanMotion, canonical_motion
from ..rotations import axis_rotation

MIN_FRAME_TIME = 1e-4  # s: capture above 10 kHz is not motion capture
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.0254 / 0.45}

# CMU (cgspeed) and LAFAN1 share these names. Spine joints are left out: the two datasets name
# different vertebrae "Spine1", and the retargeters do not need them.
DEFAULT_BVH_MAPPING = {
    "Hips": "Pelvis", "Neck": "Neck", "Head": "Head",
    **{f"{side}{bvh}": f"{s}_{canon}" for side, s in (("Left", "L"), ("Right", "R"))
       for bvh, canon in (("UpLeg", "Hip"), ("Leg", "Knee"), ("Foot", "Ankle"), ("ToeBase", "Foot"),
                          ("Toe", "Foot"), ("Shoulder", "Collar"), ("Arm", "Shoulder"),
                          ("ForeArm", "Elbow"), ("Hand", "Wrist"))},
}


@dataclass
class _Joint:
    name: str
    parent: int
    offset: np.ndarray
    channels: list = field(default_factory=list)
    first_column: int = 0


class _Tokens:
    def __init__(self, text: str, path: Path):
        self.items, self.pos, self.path = text.split(), 0, path

    def next(self, what: str) -> str:
        if self.pos >= len(self.items):
            raise ValueError(f"{self.path}: unexpected end of file while reading {what}")
        self.pos += 1
        return self.items[self.pos - 1]

    def expect(self, word: str) -> None:
        got = self.next(word)
        if got.upper() != word.upper():
            raise ValueError(f"{self.path}: expected {word!r}, found {got!r}")

    def number(self, what: str) -> float:
        tok = self.next(what)
        try:
            return float(tok)
        except ValueError:
            raise ValueError(f"{self.path}: field {what}: {tok!r} is not a number") from None


def _parse_hierarchy(tok: _Tokens) -> list[_Joint]:
    tok.expect("HIERARCHY")
    joints: list[_Joint] = []
    stack: list[int] = []  # open blocks: joint index, or -1 for an End Site
    columns = 0
    kind = tok.next("ROOT")
    if kind.upper() != "ROOT":
        raise ValueError(f"{tok.path}: expected ROOT after HIERARCHY, found {kind!r}")
    pending = (kind, tok.next("joint name"))
    while True:
        if pending is not None:
            kind, name = pending
            pending = None
            tok.expect("{")
            if kind.upper() == "END":
                stack.append(-1)
            else:
                parent = next((j for j in reversed(stack) if j >= 0), -1)
                joints.append(_Joint(name, parent, np.zeros(3)))
                stack.append(len(joints) - 1)
            continue
        word = tok.next("hierarchy")
        up = word.upper()
        if up == "OFFSET":
            offset = np.array([tok.number("OFFSET") for _ in range(3)])
            if stack[-1] >= 0:
                joints[stack[-1]].offset = offset
        elif up == "CHANNELS":
            n = tok.number("CHANNELS")
            if not float(n).is_integer() or n < 0:
                raise ValueError(f"{tok.path}: CHANNELS must be a whole number of channels, got {n}")
            n = int(n)
            chans = [tok.next("channel name") for _ in range(n)]
            if stack[-1] < 0:  # an End Site: CHANNELS 0 is harmless, any channel is not
                if n:
                    raise ValueError(f"{tok.path}: an End Site has CHANNELS (it carries no data)")
                continue
            joint = joints[stack[-1]]
            joint.channels, joint.first_column = chans, columns
            columns += n
        elif up in ("JOINT", "END"):
            pending = (word, tok.next("joint name"))
        elif up == "}":
            stack.pop()
            if not stack:
                return joints
        else:
            raise ValueError(f"{tok.path}: unexpected token {word!r} in HIERARCHY")


def _channel_axis(name: str, path: Path) -> tuple[str, str]:
    low = name.lower()
    if low in ("xposition", "yposition", "zposition"):
        return "position", low[0]
    if low in ("xrotation", "yrotation", "zrotation"):
        return "rotation", low[0]
    raise ValueError(f"{path}: unknown BVH channel {name!r}")


def read_bvh(path: str | Path) -> tuple[list[str], np.ndarray, float]:
    """Joint names, global positions (T, J, 3) in file units and axes, and fps."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # Windows exporters start with a byte-order mark
    except FileNotFoundError:
        raise FileNotFoundError(f"motion file not found: {path}") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a BVH text file ({exc})") from None
    tok = _Tokens(text, path)
    joints = _parse_hierarchy(tok)
    tok.expect("MOTION")
    tok.expect("Frames:")
    frames = tok.number("Frames")
    if not float(frames).is_integer():
        raise ValueError(f"{path}: field Frames must be a whole number, got {frames}")
    frames = int(frames)
    tok.expect("Frame")
    tok.expect("Time:")
    frame_time = tok.number("Frame Time")
    if frames < 1:
        raise ValueError(f"{path}: field Frames must be at least 1, got {frames}")
    if not MIN_FRAME_TIME <= frame_time < float("inf"):  # 1e-300 s would be 1e300 fps
        raise ValueError(f"{path}: field Frame Time must be a finite number of seconds >= "
                         f"{MIN_FRAME_TIME:g}, got {frame_time}")
    ncol = sum(len(j.channels) for j in joints)
    values = tok.items[tok.pos:]
    if len(values) != frames * ncol:
        raise ValueError(f"{path}: MOTION has {len(values)} values, expected {frames} frames x {ncol} "
                         f"channels = {frames * ncol}")
    try:
        data = np.array(values, dtype=np.float64).reshape(frames, ncol)
    except ValueError:
        raise ValueError(f"{path}: MOTION contains a value that is not a number") from None
    if not np.isfinite(data).all():
        raise ValueError(f"{path}: MOTION contains NaN or inf")

    pos = np.zeros((frames, len(joints), 3))
    rot = np.zeros((frames, len(joints), 3, 3))
    for k, joint in enumerate(joints):
        local_rot = np.broadcast_to(np.eye(3), (frames, 3, 3)).copy()
        translation = np.broadcast_to(joint.offset, (frames, 3)).copy()
        for c, name in enumerate(joint.channels):
            kind, axis = _channel_axis(name, path)
            column = data[:, joint.first_column + c]
            if kind == "rotation":
                local_rot = local_rot @ axis_rotation(axis, np.deg2rad(column))
            else:  # the channel replaces its axis of the OFFSET; the other axes keep theirs
                translation[:, "xyz".index(axis)] = column
        if joint.parent < 0:
            pos[:, k], rot[:, k] = translation, local_rot
        else:
            prot = rot[:, joint.parent]
            pos[:, k] = pos[:, joint.parent] + np.einsum("tij,tj->ti", prot, translation)
            rot[:, k] = prot @ local_rot
    return [j.name for j in joints], pos, 1.0 / frame_time


def _scale_factor(scale: float | str) -> float | None:
    """Metres per file unit: a number (also as text, as a command line gives it) or a unit name."""
    if not isinstance(scale, str):
        return float(scale)
    if scale in UNITS:
        return UNITS[scale]
    try:
        return float(scale)
    except ValueError:
        return None


def load_bvh(path: str | Path, mapping: Mapping[str, str] | None = None, *,
             scale: float | str = "cm", up_axis: str = "y") -> HumanMotion:
    """A BVH file as canonical joint positions (metres, z-up).

    ``mapping`` {BVH joint: canonical joint} defaults to :data:`DEFAULT_BVH_MAPPING` restricted to
    the joints the file has. ``scale`` is metres per file unit or a key of :data:`UNITS`.
    """
    path = Path(path)
    factor = _scale_factor(scale)
    if factor is None or not 0 < factor < float("inf"):
        raise ValueError(f"{path}: scale must be a positive number or one of {list(UNITS)}, got {scale!r}")
    if up_axis not in ("y", "z"):
        raise ValueError(f"{path}: up_axis must be 'y' or 'z', got {up_axis!r}")
    names, pos, fps = read_bvh(path)
    pos = pos * factor
    if up_axis == "y":  # (x, y, z) y-up -> (z, x, y) z-up: a cyclic permutation keeps handedness
        pos = pos[..., [2, 0, 1]]
    if mapping is None:
        mapping = {k: v for k, v in DEFAULT_BVH_MAPPING.items() if k in names}
        for canonical in set(mapping.values()):
            both = [k for k, v in mapping.items() if v == canonical]
            if len(both) > 1:  # e.g. LeftToeBase and LeftToe, both read as L_Foot
                raise ValueError(f"{path}: joints {both} would all map to {canonical}; pass a mapping "
                                 "that names one of them")
    return canonical_motion(path.stem, fps, pos, names, str(path), mapping)

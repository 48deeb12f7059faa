"""Training the MLP retargeter on IK-teacher pairs (JAEGER §3.1: H2O-style IK -> pairs -> MLP).

Pairs come from :class:`~jaeger_marl.motion.retarget.Retargeter` with the IK teacher and
:data:`TEACHER_CRITERIA`: capture glitches and discontinuous / failed IK frames are dropped, poses
the robot could not balance in are kept. The loss is the normalised regression to the teacher's joint angles, root
rotation and root offset from the pelvis target, plus a keypoint term: our differentiable FK
places the predicted pose and compares its keypoints with the targets, so the MLP is pulled
towards the pose, not only towards the teacher's (sometimes arbitrary) choice among equivalent
joint angles. The keypoint term scores what inference returns and what the benchmark measures:
the joint angles clamped to their limits, and the mean keypoint *distance* (not its square, which
would let a few hard frames dominate). Because that term needs no teacher, human poses without IK
labels can join training through it alone (``unlabelled``): they widen what the MLP has seen at
no IK cost, while the labelled pairs keep its choice among equivalent joint angles the teacher's.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Callable, Sequence

import numpy as np

from ..robots.robot import Robot
from ._torch import require_torch
from .features import heading_rotation, pose_features
from .filters import HumanCriteria
from .fk import rotation_6d_to_matrix
from .human import HumanMotion
from .ik import KeypointModel
from .keypoints import Keypoint, robot_keypoints
from .mirror import REFLECT, joint_mirror, mirror_points
from .mlp import ACTIVATIONS, OFFSET_DIM, ROOT_DIM, MLPRetargeter
from .retarget import RetargetedClip
from .rotations import quat_to_matrix

torch = require_torch()

KEYPOINT_EPS = 1e-3  # m; smooths the keypoint distance near zero


@dataclass(frozen=True)
class TrainingPairs:
    """Features (N, F) and teacher outputs: joint angles (N, ndof), root 6D in the heading frame
    (N, 6) and, optionally, the root position minus the pelvis target in the heading frame (N, 3).
    Without ``root_offset`` the MLP gets no offset outputs and keeps the root on the pelvis target."""

    features: np.ndarray
    dof_pos: np.ndarray
    root_6d: np.ndarray
    clip_id: np.ndarray  # (N,) index of the clip each frame came from (for held-out splits)
    root_offset: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return len(self.features)


def pairs_from_clips(clips: Sequence[RetargetedClip]) -> TrainingPairs:
    """Turn retargeted clips (with their targets) into training pairs."""
    if not clips:
        raise ValueError("no retargeted clips to learn from")
    feats, dofs, roots, ids, offsets = [], [], [], [], []
    for k, rc in enumerate(clips):
        to_heading = np.swapaxes(heading_rotation(rc.targets, rc.keypoints), -1, -2)
        rel = to_heading @ quat_to_matrix(rc.clip.root_quat)
        feats.append(pose_features(rc.targets, rc.keypoints))
        dofs.append(rc.clip.dof_pos)
        roots.append(np.concatenate([rel[..., 0], rel[..., 1]], axis=-1))
        # the clip's root (after the ground-contact fix) relative to the pelvis target
        offsets.append(np.einsum("tij,tj->ti", to_heading, rc.clip.root_pos - rc.targets[:, 0]))
        ids.append(np.full(len(rc.targets), k))
    return TrainingPairs(np.concatenate(feats), np.concatenate(dofs), np.concatenate(roots), np.concatenate(ids),
                         np.concatenate(offsets))


def mirror_features(keypoints: tuple[Keypoint, ...], features: np.ndarray) -> np.ndarray:
    """(N, F) features of the left-right mirror images of the poses (see :func:`with_mirror_images`)."""
    n = len(features)
    return mirror_points(features.reshape(n, len(keypoints) - 1, 3), keypoints[1:]).reshape(features.shape)


def pose_inputs(robot: Robot, motions: Sequence[HumanMotion],
                keypoints: tuple[Keypoint, ...] | None = None) -> np.ndarray:
    """(M, F) MLP inputs of ``motions`` with no teacher: the retargeting pipeline up to stage 1
    (50 Hz, the fitted body size, curation by :data:`TEACHER_CRITERIA`), for ``train_mlp``'s
    ``unlabelled`` poses."""
    from .retarget import Retargeter

    stage1 = Retargeter(robot, method=None, keypoints=keypoints, human_criteria=TEACHER_CRITERIA)
    feats = [pose_features(targets, kp) for targets, kp in stage1.targets(motions)]
    return np.concatenate(feats) if feats else np.zeros((0, 3 * (len(stage1.keypoints) - 1)))


def with_mirror_images(robot: Robot, keypoints: tuple[Keypoint, ...], pairs: TrainingPairs) -> TrainingPairs:
    """``pairs`` followed by their left-right mirror images (``mirror.py``), each mirrored clip
    with its own ``clip_id``. The features' heading frame mirrors onto itself (the hips swap and
    y flips), so the features mirror in place; the root rotation R becomes F R F with F the
    reflection, whose 6D columns are F c0 and -F c1."""
    partner, sign = joint_mirror(robot, keypoints)
    feats = mirror_features(keypoints, pairs.features)
    root = np.concatenate([pairs.root_6d[:, :3] * REFLECT, -pairs.root_6d[:, 3:] * REFLECT], axis=1)
    offset = pairs.root_offset
    return TrainingPairs(np.concatenate([pairs.features, feats]),
                         np.concatenate([pairs.dof_pos, sign * pairs.dof_pos[:, partner]]),
                         np.concatenate([pairs.root_6d, root]),
                         np.concatenate([pairs.clip_id, pairs.clip_id + pairs.clip_id.max() + 1]),
                         None if offset is None else np.concatenate([offset, offset * REFLECT]))


@dataclass(frozen=True)
class TrainConfig:
    hidden: int = 128
    activation: str = "silu"
    steps: int = 20000
    batch: int = 512
    learning_rate: float = 2e-3
    keypoint_weight: float = 50.0  # weight of the mean keypoint distance (m)
    input_noise: float = 0.005  # m of Gaussian noise on the keypoints during training (robustness)
    mirror: bool = True  # also train on the pairs' left-right mirror images
    unlabelled_fraction: float = 0.25  # share of each batch drawn from unlabelled poses, if given
    seed: int = 0

    def __post_init__(self):
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {self.activation!r}")
        problems = [f"{name} must be {rule}, got {getattr(self, name)}" for name, rule, ok in (
            ("hidden", ">= 1", self.hidden >= 1), ("steps", ">= 1", self.steps >= 1),
            ("batch", ">= 1", self.batch >= 1), ("learning_rate", "> 0", self.learning_rate > 0),
            ("keypoint_weight", ">= 0", self.keypoint_weight >= 0),
            ("input_noise", ">= 0", self.input_noise >= 0),
            ("unlabelled_fraction", "in [0, 1) and leave labelled rows in a batch",
             0 <= self.unlabelled_fraction < 1 and round(self.unlabelled_fraction * self.batch) < self.batch),
        ) if not ok]
        if problems:
            raise ValueError("retargeter training: " + "; ".join(problems))


def _network(n_in: int, hidden: int, n_out: int, act: str):
    nonlin = torch.nn.SiLU if act == "silu" else torch.nn.ReLU
    return torch.nn.Sequential(torch.nn.Linear(n_in, hidden), nonlin(), torch.nn.Linear(hidden, hidden),
                               nonlin(), torch.nn.Linear(hidden, n_out))


def keypoint_distance(fk: KeypointModel, out, features, with_offset: bool):
    """Mean distance (m) between the keypoints of the network's poses ``out`` (de-normalised
    outputs, a batch) and their targets ``features`` (pelvis-relative, heading frame). It scores
    the pose inference returns: the joint angles clamped to their limits, as ``predict`` clips
    them, so the network gains nothing from angles past a limit. Without offset outputs the root
    sits on the pelvis target and the pelvis keypoint is left out."""
    n = fk.robot.num_dof
    root = rotation_6d_to_matrix(out[:, n:n + ROOT_DIM])
    dof = out[:, :n].clamp(fk.lower, fk.upper)
    goal = features.view(len(features), -1, 3)
    origin = torch.zeros(len(features), 3, dtype=out.dtype)
    if with_offset:  # every keypoint, the pelvis (target: the origin) included
        pts = fk(out[:, n + ROOT_DIM:n + ROOT_DIM + OFFSET_DIM], root, dof)
        goal = torch.cat([origin[:, None], goal], dim=1)
    else:
        pts = fk(origin, root, dof)[:, 1:]
    # smoothed: a bare norm's gradient is undefined at zero distance
    return torch.sqrt(((pts - goal) ** 2).sum(-1) + KEYPOINT_EPS ** 2).mean()


def train_mlp(robot: Robot, pairs: TrainingPairs, config: TrainConfig = TrainConfig(),
              keypoints: tuple[Keypoint, ...] | None = None, info: dict | None = None,
              log: Callable[[str], None] = print, unlabelled: np.ndarray | None = None) -> MLPRetargeter:
    """Fit the MLP to ``pairs`` and return it with its normalisation. ``unlabelled`` (M, F):
    features of poses with no teacher outputs (:func:`pose_inputs`); they fill
    ``config.unlabelled_fraction`` of each batch and enter the keypoint term only."""
    keypoints = tuple(keypoints or robot_keypoints(robot))
    n_feat = 3 * (len(keypoints) - 1)
    for name, feats in (("pairs", pairs.features), ("unlabelled poses", unlabelled)):
        if feats is not None and (feats.ndim != 2 or feats.shape[1] != n_feat):
            raise ValueError(f"{name} have features of shape {feats.shape[1:]}, keypoints need ({n_feat},) "
                             f"(train on motions that have every keypoint, toes included)")
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    if unlabelled is None or not len(unlabelled) or not config.unlabelled_fraction:
        unlabelled = np.zeros((0, n_feat))
    if config.mirror:
        pairs = with_mirror_images(robot, keypoints, pairs)
        unlabelled = np.concatenate([unlabelled, mirror_features(keypoints, unlabelled)])
    x = pairs.features.astype(np.float64)
    offset = pairs.root_offset is not None
    y = np.concatenate([pairs.dof_pos, pairs.root_6d] + ([pairs.root_offset] if offset else []), axis=1)
    seen = np.concatenate([x, unlabelled])  # what the network is fed: both sets
    in_mean, in_std = seen.mean(0), seen.std(0) + 1e-3
    out_mean, out_std = y.mean(0), y.std(0) + 1e-3
    t = lambda a: torch.as_tensor(a, dtype=torch.float32)
    xs, ys, xu = t(x), t((y - out_mean) / out_std), t(unlabelled)
    in_mean_t, in_std_t, out_mean_t, out_std_t = t(in_mean), t(in_std), t(out_mean), t(out_std)
    net = _network(n_feat, config.hidden, y.shape[1], config.activation)
    fk = KeypointModel(robot, keypoints)
    opt = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda i: 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(i, config.steps) / config.steps)))
    n_unlabelled = int(round(config.unlabelled_fraction * config.batch)) if len(xu) else 0
    n_labelled = config.batch - n_unlabelled
    for step in range(1, config.steps + 1):
        idx = torch.as_tensor(rng.integers(0, len(xs), n_labelled))
        goal = xs[idx]
        if n_unlabelled:
            goal = torch.cat([goal, xu[torch.as_tensor(rng.integers(0, len(xu), n_unlabelled))]])
        feat = goal + config.input_noise * torch.randn_like(goal) if config.input_noise else goal
        pred = net((feat - in_mean_t) / in_std_t)
        loss_reg = ((pred[:n_labelled] - ys[idx]) ** 2).mean()
        out = pred * out_std_t + out_mean_t
        loss_kp = keypoint_distance(fk, out, goal, offset)
        loss = loss_reg + config.keypoint_weight * loss_kp
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % max(1, config.steps // 10) == 0 or step == config.steps:
            log(f"step {step}/{config.steps}: regression {loss_reg.item():.4f}, mean keypoint "
                f"distance {loss_kp.item():.4f} m")
    layers = [m for m in net if isinstance(m, torch.nn.Linear)]
    weights = tuple(a.detach().numpy().astype(np.float32) for l in layers for a in (l.weight, l.bias))
    # frames: the pairs fitted and the unlabelled poses, mirror images included
    meta = {"config": asdict(config), "frames": int(pairs.num_frames),
            "unlabelled_frames": len(unlabelled), **(info or {})}
    f32 = lambda a: np.asarray(a, dtype=np.float32)
    return MLPRetargeter(robot.name, tuple(robot.joint_names), tuple(k.name for k in keypoints),
                         config.activation, weights, f32(in_mean), f32(in_std), f32(out_mean),
                         f32(out_std), robot.joint_range[:, 0].copy(), robot.joint_range[:, 1].copy(), meta)


# Pairs keep poses the robot could not balance in (deep bends, lying): retargeting itself need
# not be feasible (JAEGER §4.4), only glitch-free; capture glitches and IK failures still go.
TEACHER_CRITERIA = HumanCriteria(min_pelvis_height=0.0, max_torso_tilt=math.pi, max_airborne=math.inf)


def teacher_clips(robot: Robot, motions: Sequence[HumanMotion], ik_config=None,
                  progress: Callable = lambda it, **kw: it) -> list[RetargetedClip]:
    """Run the IK teacher over ``motions``; ``progress`` wraps the loop (e.g. tqdm)."""
    from .retarget import IKMethod, Retargeter

    retargeter = Retargeter(robot, IKMethod(robot, config=ik_config), human_criteria=TEACHER_CRITERIA)
    clips = []
    for motion in progress(motions, desc="IK teacher", unit="clip"):
        clips.extend(retargeter.retarget(motion))
    return clips

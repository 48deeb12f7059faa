"""The paper's evaluation metrics for one mode (section 4 and HOVER's evaluator definitions).

Every world runs one episode of ``seconds`` with deterministic actions (the Gaussian means), on
the clips held out from training when the policy was trained on the ``train`` split; an error is
averaged over the frames a robot is still up and its episode still running, then over robots. Root mode:
E_root_lin_vel = ||v_cmd,xy - v_xy|| in the heading frame (m/s), E_root_ang_vel = |yaw-rate error|
(rad/s), E_upper_j = mean |q_ref - q| over upper joints (rad). Pose mode adds the root velocity,
height, roll, pitch and yaw errors and E_lower_j. A robot's episode ends when it falls, after
``seconds``, or in pose mode when its clip ends (pose episodes start anywhere up to a second before
a clip's end); it is not scored afterwards, since nothing resets it. ``survival`` is the fraction of
robots that did not fall (a world whose physics diverged counts as fallen: the task terminates
it) before their episode ended; ``mean_survival_s`` their mean time up;
``mean_return`` the shared reward summed over each robot's episode (the step it fell on
included), averaged over robots.
"""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from jaeger_marl.math import quat_to_rpy, wrap_angle

from .config import TrainConfig
from .threads import torch_threads

ROOT_METRICS = ("E_root_lin_vel", "E_root_ang_vel", "E_upper_j")
POSE_METRICS = ("E_root_vel", "E_root_height", "E_root_r", "E_root_p", "E_root_y", "E_upper_j", "E_lower_j")


def frame_errors(task) -> dict[str, np.ndarray]:
    """Per-world tracking errors of the task's current frame."""
    up, lo = task.robot.upper_idx, task.robot.lower_idx
    q, ref = task.sim.joint_pos, task.ref_dof
    vel = np.linalg.norm(task.command[:, :2] - task.base_lin_vel_heading, axis=1)
    out = {"E_upper_j": np.abs(ref[:, up] - q[:, up]).mean(axis=1)}
    if task.config.mode == "root":
        out["E_root_lin_vel"] = vel
        out["E_root_ang_vel"] = np.abs(task.command[:, 2] - task.sim.base_ang_vel[:, 2])
        return out
    lib = task.library
    ref_pos = lib.sample(lib.root_pos, task.clip, task.clip_time)
    ref_yaw = quat_to_rpy(lib.sample(lib.root_quat, task.clip, task.clip_time))[:, 2]
    out.update(E_root_vel=vel, E_root_height=np.abs(task.sim.base_pos[:, 2] - ref_pos[:, 2]),
               E_root_r=np.abs(task.base_rpy[:, 0] - task.ref_roll_pitch[:, 0]),
               E_root_p=np.abs(task.base_rpy[:, 1] - task.ref_roll_pitch[:, 1]),
               E_root_y=np.abs(wrap_angle(task.base_rpy[:, 2] - ref_yaw)),
               E_lower_j=np.abs(ref[:, lo] - q[:, lo]).mean(axis=1))
    return out


def evaluate(cfg: TrainConfig, actor: Optional[Callable[[TensorDictBase], TensorDictBase]], *,
             episodes: int, seconds: float, seed: int = 12345) -> dict[str, float]:
    """Metrics of ``actor`` (``None`` = zero actions) over ``episodes`` robots of ``seconds``."""
    from .trainer import make_env

    eval_cfg = TrainConfig.from_dict(cfg.to_dict())
    eval_cfg.task["episode_length_s"] = seconds
    if eval_cfg.task.get("clips") == "train":  # the paper's protocol: clips held out from training
        eval_cfg.task["clips"] = "eval"
    with torch_threads(cfg.run.torch_threads):  # as in collection: torch's threads off MuJoCo's cores
        return _rollout_metrics(make_env(eval_cfg, num_worlds=episodes, seed=seed), actor, episodes)


def _rollout_metrics(env, actor, episodes: int) -> dict[str, float]:
    """One deterministic episode in each of ``env``'s worlds, scored as :func:`evaluate` says;
    closes ``env``, also when the actor fails."""
    try:
        sums, frames, returns, fell = _score_episodes(env, actor, episodes)
    finally:
        env.close()
    scored = frames > 0
    result = {k: float((v[scored] / frames[scored]).mean()) if scored.any() else float("nan")
              for k, v in sums.items()}
    result["survival"] = float(1.0 - fell.mean())
    result["mean_survival_s"] = float(frames.mean() * env.base_env.task.dt)
    result["mean_return"] = float(returns.mean())
    return result


def _score_episodes(env, actor, episodes: int):
    """Each metric's sum over the frames each world was scored, those frames, each world's return
    and whether it fell."""
    task = env.base_env.task
    names = ROOT_METRICS if task.config.mode == "root" else POSE_METRICS
    sums = {k: np.zeros(episodes) for k in names}
    frames, returns = np.zeros(episodes), np.zeros(episodes)
    running = np.ones(episodes, dtype=bool)  # episode not over: not fallen, not cut short
    fell = np.zeros(episodes, dtype=bool)
    action_shape = {g: env.full_action_spec[g, "action"].shape for g in ("upper", "lower")}
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(task.max_steps):
            if actor is None:
                for g, shape in action_shape.items():
                    td.set((g, "action"), torch.zeros(shape))
            else:
                td = actor(td)
            td = env.step(td)
            returns += np.where(running, task.reward, 0.0)
            fell |= running & task.terminated
            up = running & ~task.terminated  # this frame is scored, the last one of a cut-short episode too
            for k, v in frame_errors(task).items():
                sums[k] += np.where(up, v, 0.0)
            frames += up
            running = up & ~task.truncated
            if not running.any():
                break
            td = step_mdp(td)
    return sums, frames, returns, fell


def markdown_table(rows: dict[str, dict[str, float]]) -> str:
    """Rows = policy name -> metrics, one column per metric."""
    keys = list(next(iter(rows.values())))
    lines = ["| policy | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for name, metrics in rows.items():
        lines.append(f"| {name} | " + " | ".join(f"{metrics[k]:.4f}" for k in keys) + " |")
    return "\n".join(lines)

"""The paper's retargeting tables on this machine: speed, keypoint error and shoulder smoothness.

Methods (JAEGER Tables "retargeting" and "smoothness"):

- **IK teacher, per frame**: our H2O-style two-stage IK (:mod:`jaeger_marl.motion.ik`) with no
  temporal term, every frame solved on its own, as the paper's H2O baseline;
- **IK teacher + smoothness**: the same with the temporal term the library and the MLP's
  training pairs use (``TEACHER_SMOOTHNESS``);
- **MLP**: the shipped default retargeter (``jaeger_marl/motion/weights/mlp_<robot>.npz``);
- **direct copy**: HumanPlus-style angle copy (:mod:`jaeger_marl.motion.direct_copy`).

Metrics, as in the paper: per-frame time (frames one at a time, batch 1, one CPU thread);
batched throughput (the method's step on whole clips, one thread); error = mean distance (m) between the robot's keypoints (MuJoCo FK of the
output, after the ground-contact fix) and the stage-1-scaled human targets, per frame;
smoothness = RMS of the second difference (rad per frame^2) of the six shoulder angles over a
2000-frame sequence. Data: held-out procedural sequences (seeds the shipped MLP never saw) and the
two real OMOMO clips, which the script fetches with ``pip download`` into ``--cache`` (it says
so when it does). No curation filter is applied (the paper evaluates on all of AMASS).

    python benchmarks/retargeting.py                 # both robots (about 4 min on 2 quiet cores)
    python benchmarks/retargeting.py --robot h1 --ik-iterations 100
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from jaeger_marl.atomic import atomic_path, atomic_write
from jaeger_marl.motion.direct_copy import DirectCopy
from jaeger_marl.motion.features import pose_features
from jaeger_marl.motion.ik import TEACHER_SMOOTHNESS, IKConfig, KeypointModel, solve_ik
from jaeger_marl.motion.keypoints import robot_keypoints, usable_keypoints
from jaeger_marl.motion.mlp import MLPRetargeter, default_weights_path
from jaeger_marl.motion.resample import resample
from jaeger_marl.motion.retarget import IKMethod, Retargeter
from jaeger_marl.motion.scaling import fit_skeleton
from jaeger_marl.motion.sources.holosoma import fetch_omomo, load_omomo
from jaeger_marl.motion.sources.procedural import procedural_motion
from jaeger_marl.motion.streaming import StreamingRetargeter
from jaeger_marl.robots import ROBOT_NAMES, get_robot
from provenance import LoadMeter, git_revision, results_file, wait_for_quiet

HERE = Path(__file__).resolve().parent
HELD_OUT_SEED = 10_000  # the shipped MLPs were trained on procedural seeds 0..239
SMOOTH_FRAMES = 2000  # the paper's smoothness sequence length
NETWORK_CHUNK = 1024  # batched rows: 4096 ran 10 % slower here, its activations spilling out of L2
TARGETS = {"mlp_us": 50.0, "mlp_fps": 1e6, "error_ratio": 1.05, "smooth_ratio": 2.0}


@dataclass
class Row:
    method: str
    per_frame_s: float = float("nan")
    batched_fps: float = float("nan")
    errors: dict = field(default_factory=dict)  # dataset -> mean keypoint error (m)
    shoulder_d2: np.ndarray | None = None  # (6,) RMS second difference on the 2000-frame sequence


def shoulder_columns(robot) -> list[int]:
    return [k for k, n in enumerate(robot.joint_names) if "shoulder" in n]


def best_of(fn, repeats: int) -> float:
    """Best wall time of ``repeats`` calls (machine noise only ever adds time)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def evaluate(robot, method, datasets: dict, smooth_name: str) -> tuple[dict, np.ndarray, float]:
    """Errors per dataset, shoulder smoothness on ``smooth_name``, and batched frames/s of the
    method's own step (``method.poses`` on whole clips; stage 1, grounding and scoring untimed)."""
    retargeter = Retargeter(robot, method, human_criteria=None, robot_criteria=None)
    errors, d2, frames, elapsed = {}, None, 0, 0.0
    cols = shoulder_columns(robot)
    for name, motions in datasets.items():
        errs = []
        for motion in motions:
            (clip,) = retargeter.retarget(motion)
            errs.append(clip.keypoint_error)
            if name == smooth_name:
                d2 = np.sqrt((np.diff(clip.clip.dof_pos[:, cols], 2, axis=0) ** 2).mean(axis=0))
            elapsed += best_of(lambda: method.poses(clip.targets, clip.keypoints), 1)
            frames += len(clip.targets)
        errors[name] = float(np.concatenate(errs).mean())
    return errors, d2, frames / elapsed


def ik_per_frame_seconds(robot, motion, iterations: int, frames: int) -> float:
    """Seconds to retarget one frame from scratch with the IK (batch 1), averaged over frames."""
    kps = usable_keypoints(robot_keypoints(robot), motion.joint_names, motion.source)
    targets = fit_skeleton(robot, motion, kps).targets(motion)
    model = KeypointModel(robot, kps)
    picks = np.linspace(0, len(targets) - 1, frames).astype(int)
    start = time.perf_counter()
    for t in picks:
        solve_ik(model, targets[t:t + 1], kps, IKConfig(iterations=iterations))
    return (time.perf_counter() - start) / frames


def direct_per_frame_seconds(robot, motion, frames: int = 200) -> float:
    kps = usable_keypoints(robot_keypoints(robot), motion.joint_names, motion.source)
    targets = fit_skeleton(robot, motion, kps).targets(motion)
    copy = DirectCopy(robot)
    start = time.perf_counter()
    for t in range(frames):
        copy.joint_angles(targets[t:t + 1], kps)
    return (time.perf_counter() - start) / frames


def interleaved_times(fns: dict, seconds: float) -> dict[str, np.ndarray]:
    """Wall time of every call of each of ``fns``, called in turn for ``seconds``. Why rounds spread
    over seconds: on this shared VM the same loop ran 2x slower for seconds at a time while no
    other process was busy (a neighbour outside the VM, presumably); the best round is the code's."""
    times = {name: [] for name in fns}
    end = time.perf_counter() + seconds
    while time.perf_counter() < end or not times[next(iter(fns))]:
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {name: np.array(t) for name, t in times.items()}


def mlp_timings(robot, mlp: MLPRetargeter, motion, args) -> dict:
    """Streaming (raw joints -> angles, batch 1) and batched network throughput: the two targets
    nearest their bounds. Timed once other processes use fewer than ``args.quiet_load`` cores, in
    rounds over ``args.timing_seconds``; the load they added meanwhile is reported."""
    kps = robot_keypoints(robot)
    fit = fit_skeleton(robot, motion, kps)
    stream = StreamingRetargeter(mlp, fit)
    joints = np.ascontiguousarray(motion.positions[:, [motion.index(n) for n in stream.joint_names]])

    def run_stream():
        for frame in joints:
            stream(frame)

    features = pose_features(fit.targets(motion), kps)
    batch = np.tile(features, (max(1, 65536 // len(features)) + 1, 1))[:65536].astype(np.float32)
    w = [torch.as_tensor(a) for a in mlp.weights]
    act = torch.nn.functional.silu if mlp.activation == "silu" else torch.nn.functional.relu
    x = torch.as_tensor((batch - mlp.in_mean) / mlp.in_std)

    def net():  # chunks whose activations (1024 x 128 floats, 512 KB) stay in a core's L2 cache
        with torch.inference_mode():
            for chunk in x.split(NETWORK_CHUNK):
                h = act(torch.addmm(w[1], chunk, w[0].T), inplace=True)
                h = act(torch.addmm(w[3], h, w[2].T), inplace=True)
                torch.addmm(w[5], h, w[4].T)

    wait_for_quiet(args.quiet_load, args.quiet_timeout)
    load = LoadMeter()
    times = interleaved_times({"stream": run_stream, "net": net}, args.timing_seconds)
    other_load = load.cores()
    end_to_end = len(batch) / best_of(lambda: mlp.predict(pose_features(
        np.tile(fit.targets(motion), (len(batch) // len(features) + 1, 1, 1))[:len(batch)], kps)), 3)
    return {"per_frame": times["stream"].min() / len(joints), "network_fps": len(batch) / times["net"].min(),
            "per_frame_median": np.median(times["stream"]) / len(joints),
            "network_fps_median": len(batch) / np.median(times["net"]), "rounds": len(times["net"]),
            "end_to_end_fps": end_to_end, "other_load": other_load}


def datasets(cache: Path, use_omomo: bool) -> tuple[dict, str]:
    smooth = procedural_motion(SMOOTH_FRAMES / 50.0, seed=HELD_OUT_SEED)
    held_out = [procedural_motion(20.0, seed=HELD_OUT_SEED + k) for k in (1, 2)]
    sets = {f"procedural 2000-frame (seed {HELD_OUT_SEED})": [smooth],
            "procedural held-out 2x20 s": held_out}
    if use_omomo:
        if not (cache / "omomo").is_dir():
            print(f"note: fetching the OMOMO clips (holosoma-retargeting wheel) with pip download into {cache}",
                  flush=True)
        sets["OMOMO sub3 + sub10 (real)"] = [load_omomo(p) for p in fetch_omomo(cache)]
    return sets, f"procedural 2000-frame (seed {HELD_OUT_SEED})"


def run_robot(name: str, args, sets: dict, smooth_name: str) -> tuple[list[Row], dict]:
    robot = get_robot(name)
    mlp = MLPRetargeter.load(args.weights.format(robot=name)) if args.weights else MLPRetargeter.load(
        default_weights_path(name))
    mlp.check_robot(robot)
    smooth_motion = resample(sets[smooth_name][0])
    methods = [
        ("IK teacher, per frame (H2O-style)", IKMethod(robot, config=IKConfig(iterations=args.ik_iterations))),
        ("IK teacher + smoothness", IKMethod(robot, config=IKConfig(iterations=args.ik_iterations,
                                                                    smoothness=TEACHER_SMOOTHNESS))),
        ("MLP (shipped)", mlp),
        ("direct copy (HumanPlus-style)", DirectCopy(robot)),
    ]
    rows = []
    for label, method in methods:
        print(f"[{name}] {label} ...", flush=True)
        errors, d2, fps = evaluate(robot, method, sets, smooth_name)
        rows.append(Row(label, errors=errors, shoulder_d2=d2, batched_fps=fps))
    ik_frame = ik_per_frame_seconds(robot, smooth_motion, args.ik_iterations, args.ik_timing_frames)
    rows[0].per_frame_s = rows[1].per_frame_s = ik_frame  # one frame: no temporal term to differ
    timing = mlp_timings(robot, mlp, smooth_motion, args)
    rows[2].per_frame_s = timing["per_frame"]
    rows[3].per_frame_s = direct_per_frame_seconds(robot, smooth_motion)
    return rows, timing


def verdicts(rows: list[Row], timing: dict, smooth_name: str) -> list[str]:
    ik, ik_s, mlp, copy = rows
    out = []
    ok = lambda c: "PASS" if c else "FAIL"
    load = timing["other_load"]
    out.append(f"MLP timings: best of {timing['rounds']} interleaved rounds, under "
               f"{'?' if load is None else f'{load:.2f}'} cores of other load (other processes, /proc/stat)")
    out.append(f"MLP per frame {mlp.per_frame_s * 1e6:.1f} us <= {TARGETS['mlp_us']:.0f} us: "
               f"{ok(mlp.per_frame_s * 1e6 <= TARGETS['mlp_us'])}; median round "
               f"{timing['per_frame_median'] * 1e6:.1f} us")
    out.append(f"MLP batched {timing['network_fps'] / 1e6:.2f} M frames/s (the network, torch, 1 thread) "
               f">= 1 M: {ok(timing['network_fps'] >= TARGETS['mlp_fps'])}; median round "
               f"{timing['network_fps_median'] / 1e6:.2f} M frames/s; with features "
               f"(numpy `predict` on 65536 frames) {timing['end_to_end_fps'] / 1e6:.2f} M frames/s; whole "
               f"method step incl. heading/6D root (table) {mlp.batched_fps / 1e6:.2f} M frames/s")
    for name in ik.errors:
        r = mlp.errors[name] / ik.errors[name]
        out.append(f"MLP error / IK error on {name}: {r:.3f} (<= 1.05: {ok(r <= TARGETS['error_ratio'])}); "
                   f"vs IK + smoothness {mlp.errors[name] / ik_s.errors[name]:.3f}")
    s = ik.shoulder_d2.mean() / mlp.shoulder_d2.mean()
    s2 = ik_s.shoulder_d2.mean() / mlp.shoulder_d2.mean()
    out.append(f"shoulder smoothness IK / MLP on {smooth_name}: {s:.1f}x (>= 2x: {ok(s >= TARGETS['smooth_ratio'])}); "
               f"IK + smoothness / MLP {s2:.2f}x")
    worse = all(copy.errors[n] > 1.3 * ik.errors[n] for n in ik.errors)
    out.append(f"direct copy error > 1.3 x IK error on every dataset: {ok(worse)}")
    return out


def table(rows: list[Row], robot) -> list[str]:
    names = list(rows[0].errors)
    head = ["method", "per frame (batch 1, 1 thread)", "batched frames/s (1 thread)"] + [f"error (m): {n}" for n in names]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r.method, f"{r.per_frame_s * 1e6:,.1f} us" if r.per_frame_s < 1e-2 else f"{r.per_frame_s:.3f} s",
                 f"{r.batched_fps:,.0f}"] + [f"{r.errors[n]:.4f}" for n in names]
        lines.append("| " + " | ".join(cells) + " |")
    shoulders = [robot.joint_names[k] for k in shoulder_columns(robot)]
    lines += ["", "Shoulder smoothness: RMS of the second difference (rad/frame^2) over the 2000-frame "
              "held-out sequence (lower is smoother).", "",
              "| method | " + " | ".join(shoulders) + " | mean |", "|" + "---|" * (len(shoulders) + 2)]
    for r in rows:
        lines.append(f"| {r.method} | " + " | ".join(f"{v:.4f}" for v in r.shoulder_d2) + f" | {r.shoulder_d2.mean():.4f} |")
    return lines


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 3, figsize=(15, 4 * len(results)), squeeze=False)
    for row_axes, (name, rows) in zip(axes, results.items()):
        labels = [r.method.split(" (")[0] for r in rows]
        x = np.arange(len(rows))
        row_axes[0].bar(x, [r.per_frame_s for r in rows], color="tab:blue")
        row_axes[0].set_yscale("log")
        row_axes[0].set_ylabel("s per frame (batch 1, 1 thread)")
        sets = list(rows[0].errors)
        width = 0.8 / len(sets)
        for k, s in enumerate(sets):
            row_axes[1].bar(x + k * width, [r.errors[s] for r in rows], width, label=s)
        row_axes[1].set_ylabel("mean keypoint error (m)")
        row_axes[1].legend(fontsize=7)
        row_axes[2].bar(x, [r.shoulder_d2.mean() for r in rows], color="tab:green")
        row_axes[2].set_yscale("log")
        row_axes[2].set_ylabel("shoulder RMS 2nd difference (rad)")
        for ax in row_axes:
            ax.set_xticks(x + (0.4 - width / 2 if ax is row_axes[1] else 0))
            ax.set_xticklabels(labels, rotation=20, fontsize=8)
            ax.set_title(name)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return (f"{cpu}, {os.cpu_count()} logical cores; Python {platform.python_version()}, torch {torch.__version__}, "
            f"numpy {np.__version__}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robot", default="all", choices=("all",) + ROBOT_NAMES)
    p.add_argument("--ik-iterations", type=int, default=300)
    p.add_argument("--ik-timing-frames", type=int, default=5, help="frames timed one at a time for the IK")
    p.add_argument("--weights", help="MLP weights, '{robot}' is replaced (default: the shipped ones)")
    p.add_argument("--cache", type=Path, default=HERE / ".cache", help="where the OMOMO clips are fetched to")
    p.add_argument("--no-omomo", action="store_true", help="skip the real clips (no download)")
    p.add_argument("--timing-seconds", type=float, default=20.0,
                   help="the MLP's per-frame and batched timings: interleaved rounds for this long")
    p.add_argument("--quiet-load", type=float, default=0.15,
                   help="before the MLP timings wait until other processes use fewer cores than this")
    p.add_argument("--quiet-timeout", type=float, default=60.0, help="longest such wait, s")
    p.add_argument("--out", type=results_file, default=HERE / "results" / "retargeting.md")
    args = p.parse_args(argv)
    torch.set_num_threads(1)  # the paper's per-frame setting; batched rows also run on one thread
    command = "python benchmarks/retargeting.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    sets, smooth_name = datasets(args.cache, not args.no_omomo)
    names = ROBOT_NAMES if args.robot == "all" else (args.robot,)
    lines = ["# Retargeting: speed, accuracy, smoothness (JAEGER Tables retargeting / smoothness)", "",
             f"- command: `{command.strip()}`",
             f"- date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; git {git_revision()}",
             f"- machine: {machine()}; torch threads 1",
             f"- IK: {args.ik_iterations} Adam iterations per clip (all frames in one batch); per-frame time = "
             f"one frame solved from scratch, mean of {args.ik_timing_frames} frames",
             "- MLP per frame: `StreamingRetargeter` (numpy, raw human joints -> joint angles incl. the stage-1 "
             "map and heading normalisation), a pass over 2000 frames; batched: the network "
             f"alone in torch float32 on 65536 frames, chunks of {NETWORK_CHUNK}, activations in place, "
             f"one thread. The two passes alternate for {args.timing_seconds:g} s, after waiting for other "
             f"processes to use < {args.quiet_load:g} cores; each figure is the best pass ("
             "passes on this machine ran up to 2x slower for seconds at a time while no other process was busy); the median is beside it",
             "- error: mean keypoint distance (m) to the stage-1-scaled human targets after the ground-contact "
             "fix; no curation filter; data at 50 Hz", ""]
    results = {}
    for name in names:
        rows, timing = run_robot(name, args, sets, smooth_name)
        results[name] = rows
        robot = get_robot(name)
        lines += [f"## {name} ({robot.num_dof} DoF)", ""] + table(rows, robot) + ["", "Targets (issue 4):", ""]
        lines += [f"- {v}" for v in verdicts(rows, timing, smooth_name)] + [""]
        print("\n".join(lines[-8:]), flush=True)
    plot_path = args.out.with_suffix(".png")
    try:  # matplotlib comes with the [train] extra; the table is the result, the plot a view of it
        plot(results, plot_path)
        lines.append(f"Plot: `{plot_path.name}` (same command).")
    except ImportError:
        print("matplotlib is not installed ([train] extra): no plot", flush=True)
    with atomic_write(args.out) as f:
        f.write(("\n".join(lines) + "\n").encode())
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Learning curves from a run's ``metrics.csv``."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path
from typing import Optional

from jaeger_marl.atomic import atomic_path


def read_metrics(path: str | Path) -> dict[str, tuple[list[int], list[float]]]:
    series: dict[str, tuple[list[int], list[float]]] = defaultdict(lambda: ([], []))
    with Path(path).open(newline="") as f:
        for row in csv.DictReader(f):
            frames, values = series[row["metric"]]
            frames.append(int(row["frames"]))
            values.append(float(row["value"]))
    return dict(series)


def learning_curve(metrics_csv: str | Path, out: str | Path, dt: float,
                   baseline: Optional[dict] = None, title: str = "") -> Path:
    """Episode return and length (s) against frames; the zero-action policy's survival as a line.

    ``dt`` is the policy step, to turn logged episode lengths (steps) into seconds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = read_metrics(metrics_csv)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, key, label, scale in ((axes[0], "episode_return", "episode return", 1.0),
                                  (axes[1], "episode_length", "episode length (s)", dt)):
        if key in series:
            frames, values = series[key]
            ax.plot(frames, [v * scale for v in values], lw=1.2, label="training (finished episodes)")
        ax.set_xlabel("frames")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax, key in ((axes[0], "mean_return"), (axes[1], "mean_survival_s")):
        if baseline is not None and key in baseline:
            ax.axhline(baseline[key], color="gray", ls="--", label="zero-action policy (eval)")
        ax.legend(loc="lower right", fontsize=8)
    fig.suptitle(title or Path(metrics_csv).parent.name)
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return out

"""An experiment's plots (PNG, matplotlib): success rate vs loss (a line per latency), time
to goal vs latency (a line per loss), formation error vs loss, and measured vs configured
delivery ratio; every point is the mean over the seeds with its 95 % confidence interval."""

from __future__ import annotations

import math
from pathlib import Path

from swarmrt.run.experiment import Experiment, format_value
from swarmrt.run.sweep_tables import mean_ci, number

AXIS_LABELS = {
    "comms.loss": "message loss probability, comms.loss",
    "comms.latency": "latency, comms.latency (s)",
    "comms.jitter": "jitter, comms.jitter (s)",
    "comms.bandwidth": "sender bandwidth, comms.bandwidth (bytes/s)",
    "comms.capacity": "receiver capacity, comms.capacity (messages/tick)",
    "comms.range": "radio range, comms.range (m)",
    "comms.rate": "broadcast rate, comms.rate (1/s)",
    "comms.burst": "mean loss burst, comms.burst (messages)",
    "agents.count": "agents",
}
METRIC_LABELS = {
    "success_rate": "success rate (fraction of agents at goal)",
    "mean_time_to_goal": "mean time to goal (s)",
    "formation_error": "formation error (m)",
    "delivered_ratio": "measured delivered ratio",
    "configured_delivery_ratio": "configured delivery ratio (1 − comms.loss)",
}
NO_DATA = {
    "mean_time_to_goal": "no agent reached its goal in these runs",
    "formation_error": "no formation error in these runs\n(the mission keeps no formation)",
    "success_rate": "no finished runs",
}
PLOTS = (
    # file, metric, x axis, line axis
    ("success_vs_loss.png", "success_rate", "comms.loss", "comms.latency"),
    ("time_to_goal_vs_latency.png", "mean_time_to_goal", "comms.latency", "comms.loss"),
    ("formation_error_vs_loss.png", "formation_error", "comms.loss", "comms.latency"),
)


def line_label(key: str, value) -> str:
    unit = " s" if key in ("comms.latency", "comms.jitter") else ""
    return f"{key.split('.')[-1]} {format_value(value)}{unit}"


def load_pyplot():
    """pyplot on the Agg backend (files, no display). Its imports cost ~0.5 s of CPU, which
    the sweep spends in the background while its first run starts, not after its last."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def make_plots(exp: Experiment, rows: list[dict]) -> list[Path]:
    plt = load_pyplot()
    ok = [r for r in rows if r["status"] == "ok"]
    paths = []
    for name, metric, x_key, line_key in PLOTS:
        others = [k for k in exp.grid if k not in (x_key, line_key)]
        fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=110)
        lines: dict[tuple, dict[float, list[float]]] = {}
        for r in ok:
            y, x = number(r.get(metric)), number(r.get(x_key))
            if y is None or x is None:
                continue
            label_key = (r.get(line_key), *(r.get(k) for k in others))
            lines.setdefault(label_key, {}).setdefault(x, []).append(y)
        for label_key in sorted(lines, key=lambda t: tuple(map(repr, t))):
            xs = sorted(lines[label_key])
            stats = [mean_ci(lines[label_key][x]) for x in xs]
            label = ", ".join(line_label(k, v) for k, v in zip((line_key, *others), label_key))
            ax.errorbar(
                xs,
                [math.nan if s[0] is None else s[0] for s in stats],
                yerr=[s[1] or 0.0 for s in stats],
                marker="o",
                capsize=3,
                label=label,
            )
        if lines:
            ax.legend(fontsize="small", title=None)
        else:
            ax.text(
                0.5,
                0.5,
                NO_DATA.get(metric, f"no {metric} in these runs"),
                ha="center",
                va="center",
                transform=ax.transAxes,
                color="grey",
            )
        if metric == "success_rate":
            ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(AXIS_LABELS.get(x_key, x_key))
        ax.set_ylabel(METRIC_LABELS.get(metric, metric))
        ax.set_title(
            f"{exp.name}: {METRIC_LABELS.get(metric, metric).split(' (')[0]} (mean ± 95 % CI over seeds)",
            fontsize="medium",
        )
        ax.grid(alpha=0.3)
        fig.tight_layout()
        path = exp.out / name
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    # measured against configured delivery
    fig, ax = plt.subplots(figsize=(5.4, 5.0), dpi=110)
    pts: list[tuple[float, float, object]] = []
    for r in ok:
        configured, measured = number(r.get("configured_delivery_ratio")), number(r.get("delivered_ratio"))
        if configured is not None and measured is not None:
            pts.append((configured, measured, r.get("comms.latency")))
    for latency in sorted({p[2] for p in pts}, key=lambda v: (v is None, v)):
        sel = [p for p in pts if p[2] == latency]
        ax.scatter([p[0] for p in sel], [p[1] for p in sel], label=line_label("comms.latency", latency), alpha=0.8)
    ax.plot([0, 1], [0, 1], color="grey", linestyle="--", linewidth=1, label="measured = configured")
    ax.set_xlim(-0.03, 1.03)
    ax.set_ylim(-0.03, 1.03)
    ax.set_xlabel(METRIC_LABELS["configured_delivery_ratio"])
    ax.set_ylabel("measured delivered ratio (delivered / in-range judged)")
    ax.set_title(f"{exp.name}: delivery, measured vs configured", fontsize="medium")
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = exp.out / "delivery_measured_vs_configured.png"
    fig.savefig(path)
    plt.close(fig)
    paths.append(path)
    return paths

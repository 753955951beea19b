"""An experiment's tables: `results.csv` (one row per run) and `summary.csv` (per
combination of swept values, the mean and the half-width of the 95 % confidence interval,
Student t, of every numeric figure over the seeds).

A row holds the run's status, seed, every swept parameter, the run's effective `[comms]`
settings, its summary flattened (`messages.dropped.loss`, ...), and `delivered_ratio`,
`configured_delivery_ratio`, `formation_error` and `mean_time_to_goal`.
"""

from __future__ import annotations

import csv
import functools
import math
from pathlib import Path

from swarmrt.config.world import ConfigError, load_world, toml_text
from swarmrt.run.experiment import Experiment, RunPlan, finished_summary

COMMS_KEYS = ("range", "rate", "loss", "loss_model", "burst", "latency", "jitter", "bandwidth", "capacity")
SUMMARY_SKIP = {
    "per_agent",
    "command_line",
    "host",
    "swarmrt_version",
    "run_dir",
    "log",
    "run_id",
    "seed",
    "agents",
    "error",
}
T975 = (
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
)


def flatten(obj: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in obj.items():
        if prefix == "" and k in SUMMARY_SKIP:
            continue
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, name + "."))
        elif isinstance(v, (int, float, str, bool)) or v is None:
            out[name] = v
    return out


def number(v) -> float | None:
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)) and math.isfinite(v):
        return float(v)
    return None


def mean_time_to_goal(summary: dict) -> float | None:
    times = [a["time_to_goal"] for a in summary.get("per_agent", []) if a.get("time_to_goal") is not None]
    return sum(times) / len(times) if times else None


def formation_error(summary: dict) -> float | None:
    """The settled formation error (worst over the run's last fifth) if the run has one."""
    behaviour = summary.get("behaviour") or {}
    for value in (
        (behaviour.get("settled") or {}).get("formation_error"),
        behaviour.get("formation_error"),
        summary.get("formation_error"),
    ):
        if number(value) is not None:
            return number(value)
    return None


def delivered_ratio(summary: dict) -> float | None:
    msgs = summary.get("messages", {})
    if msgs.get("delivered_ratio") is not None:
        return msgs["delivered_ratio"]
    dropped = msgs.get("dropped", {})
    judged = msgs.get("nbr_delivered", 0) + sum(dropped.get(c, 0) for c in ("loss", "bandwidth", "capacity"))
    return msgs.get("nbr_delivered", 0) / judged if judged else None


@functools.lru_cache(maxsize=4096)
def run_settings(world: Path, sets: tuple[str, ...], agents, duration, seed: int) -> tuple[dict, float | None] | None:
    """(the effective settings a run's row reports, its configured delivery ratio), or None
    for a world that does not load. Cached: the tables are written after every run, and
    loading each run's world again for every row cost ~5 ms apiece (0.2 s a write at 36 runs)."""
    try:
        cfg = load_world(world, sets, agents=agents, duration=duration, seed=seed)
    except ConfigError:
        return None
    settings = {f"comms.{k}": getattr(cfg.comms, k) for k in COMMS_KEYS}
    settings.update({"mission.kind": cfg.mission.kind, "agents.count": cfg.agents.count})
    settings["world.duration"] = cfg.world.duration
    lossy = cfg.comms.loss_model in ("bernoulli", "gilbert_elliott")
    return settings, 1.0 - cfg.comms.loss if lossy else None


def result_row(exp: Experiment, plan: RunPlan, summary: dict | None, error: str | None) -> dict:
    row: dict = {"run_id": plan.run_id, "status": "ok" if summary else "failed", "seed": plan.seed}
    row.update(dict(plan.params))
    known = run_settings(exp.world, (*exp.sets, *plan.param_sets), exp.agents, exp.duration, plan.seed)
    if known is not None:
        for k, v in known[0].items():
            row.setdefault(k, v)
    row["configured_delivery_ratio"] = known[1] if known is not None else None
    if summary:
        row["delivered_ratio"] = delivered_ratio(summary)
        row["formation_error"] = formation_error(summary)
        row["mean_time_to_goal"] = mean_time_to_goal(summary)
        for k, v in flatten(summary).items():
            row.setdefault(k, v)
    else:
        row["error"] = error
    return row


def csv_value(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "inf" if v == math.inf else ("-inf" if v == -math.inf else repr(v))
    return str(v)


def write_csv(path: Path, rows: list[dict], first: list[str]) -> None:
    columns = list(first)
    for row in rows:
        columns += [k for k in row if k not in columns]
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for row in rows:
            w.writerow([csv_value(row.get(c)) for c in columns])
    tmp.replace(path)


def t975(df: int) -> float:
    if df <= len(T975):
        return T975[df - 1]
    z = 1.959964
    return z + (z**3 + z) / (4 * df)


def mean_ci(values: list[float]) -> tuple[float | None, float | None]:
    """Mean and the half-width of its 95 % confidence interval (None for fewer than 2 values)."""
    if not values:
        return None, None
    m = sum(values) / len(values)
    if len(values) < 2:
        return m, None
    var = sum((v - m) ** 2 for v in values) / (len(values) - 1)
    return m, t975(len(values) - 1) * math.sqrt(var / len(values))


def summarise(exp: Experiment, rows: list[dict]) -> list[dict]:
    keys = list(exp.grid)
    fixed = set(keys) | {
        "run_id",
        "status",
        "seed",
        "error",
        "world",
        "clock",
        "agents.count",
        "world.duration",
        "interrupted",
    }
    fixed |= {f"comms.{k}" for k in COMMS_KEYS}
    metrics: list[str] = []
    for row in rows:
        if row["status"] == "ok":
            metrics += [
                k
                for k, v in row.items()
                if k not in fixed and k not in metrics and (number(v) is not None or v is None)
            ]
    metrics = [m for m in metrics if any(number(r.get(m)) is not None for r in rows if r["status"] == "ok")]
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault(tuple(toml_text(row.get(k)) for k in keys), []).append(row)
    out = []
    for group in groups.values():
        ok = [r for r in group if r["status"] == "ok"]
        entry = {k: group[0].get(k) for k in keys}
        entry["runs"] = len(group)
        entry["ok"] = len(ok)
        for m in metrics:
            mean, ci = mean_ci([v for v in (number(r.get(m)) for r in ok) if v is not None])
            entry[f"{m}_mean"] = mean
            entry[f"{m}_ci95"] = ci
        out.append(entry)
    return out


def collect_rows(exp: Experiment, plans: list[RunPlan], failures: dict[str, str]) -> list[dict]:
    """A row per run finished or failed, in the plan's order (never the order the runs ended in)."""
    rows = []
    for plan in plans:
        summary = finished_summary(exp, plan)
        if summary is not None or plan.run_id in failures:
            rows.append(result_row(exp, plan, summary, failures.get(plan.run_id)))
    return rows


def write_tables(exp: Experiment, plans: list[RunPlan], failures: dict[str, str]) -> list[dict]:
    """Write results.csv and summary.csv for the runs finished or failed so far; their rows."""
    rows = collect_rows(exp, plans, failures)
    exp.out.mkdir(parents=True, exist_ok=True)
    write_csv(exp.out / "results.csv", rows, ["run_id", "status", "seed", *exp.grid])
    write_csv(exp.out / "summary.csv", summarise(exp, rows), [*exp.grid, "runs", "ok"])
    return rows

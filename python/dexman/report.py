"""The summary of a curation run: one row per demo, a table of them, and a progress bar."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from dexman._artifacts import atomic_write

__all__ = ["progress", "row", "summary_table", "write"]


def row(res, metrics: dict, episodes: int) -> dict:
    """A demo's report row: ``demo``, ``source``, ``stage`` reached, ``success_rate``, ``E_r``
    (rad), ``E_t`` (m), ``baseline_success_rate``, ``mask_iou``, ``episodes`` written,
    ``seconds`` (wall), ``stage_seconds`` and ``error`` (None when it got through)."""
    return {
        "demo": res.demo,
        "source": res.source,
        "stage": res.stage,
        "success_rate": metrics.get("success_rate"),
        "E_r": metrics.get("E_r"),
        "E_t": metrics.get("E_t"),
        "baseline_success_rate": metrics.get("baseline_success_rate"),
        "mask_iou": metrics.get("mask_iou"),
        "episodes": episodes,
        "seconds": res.seconds,
        "stage_seconds": res.times,
        "error": res.error,
    }


def _fmt(v, pct=False) -> str:
    if v is None:
        return "-"
    return f"{v:.0%}" if pct else f"{v:.3f}"


def summary_table(rows: list[dict]) -> str:
    """The rows as an aligned text table, one line per demo."""
    head = ["demo", "stage", "success", "E_r", "E_t", "mask IoU", "episodes", "time", "error"]
    body = [
        [
            r["demo"],
            r["stage"] or "-",
            _fmt(r["success_rate"], pct=True),
            _fmt(r["E_r"]),
            _fmt(r["E_t"]),
            _fmt(r["mask_iou"]),
            str(r["episodes"]),
            f"{r['seconds']:.0f} s",
            (r["error"] or "")[:60],
        ]
        for r in rows
    ]
    widths = [max(len(x) for x in col) for col in zip(head, *body, strict=True)]
    lines = [
        "  ".join(x.ljust(w) for x, w in zip(row, widths, strict=True)) for row in [head, *body]
    ]
    return "\n".join(lines)


def progress(total: int, initial: int):
    """A tqdm bar of demos on stderr, disabled when stderr is not a terminal."""
    from tqdm import tqdm

    return tqdm(
        total=total, initial=initial, unit="demo", file=sys.stderr, disable=not sys.stderr.isatty()
    )


def write(out: Path, videos: Path, cfg_hash: str, names: list[str], rows: list[dict],
          interrupted: bool, started: float, log=print) -> dict:  # fmt: skip
    """The run's report: ``rows`` put in the order of the demos ``names``, totals
    (``demos``, ``processed``: through every stage, ``episodes``, ``seconds`` since the
    ``started`` perf-counter time); written to ``out/report.json`` and logged as a table."""
    from dexman.stages import stage_names

    last = stage_names()[-1]
    order = {n: k for k, n in enumerate(names)}
    rows.sort(key=lambda r: order[r["demo"]])
    report = {
        "videos": str(videos),
        "dataset": str(out),
        "config_hash": cfg_hash,
        "demos": len(names),
        "processed": sum(1 for r in rows if r["error"] is None and r["stage"] == last),
        "episodes": sum(r["episodes"] for r in rows),
        "interrupted": interrupted,
        "seconds": time.perf_counter() - started,
        "rows": rows,
    }
    try:
        atomic_write(out / "report.json", lambda p: p.write_text(json.dumps(report, indent=2)))
    except OSError as exc:
        log(f"could not write {out / 'report.json'}: {exc}")
    log(summary_table(rows))
    return report

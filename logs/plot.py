"""Figures of a flight from its log (matplotlib): what the thesis's Fig. 4.9 shows (the
operator's input against the sent one, the override, over time), the position and the
clearance over time, and a top view of the flight in the world."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from logs.reader import LogError, read_log

KINDS = ("overview", "inputs", "position", "clearance")


def _series(rows: list[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    t = np.array([r["t_s"] for r in rows if r.get(key) is not None], dtype=float)
    v = np.array([r[key] for r in rows if r.get(key) is not None], dtype=float)
    return t, v


def plot(path: str | Path, out: str | Path, kind: str = "overview") -> Path:
    """Write the figure `kind` of the log at path to out (PNG); LogError when the log has no
    data for it, or matplotlib is missing."""
    if kind not in KINDS:
        raise LogError(f"unknown plot kind {kind!r}; known: {', '.join(KINDS)}")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise LogError("plots need matplotlib: pip install 'groundstation[plot]'") from None
    log = read_log(path)
    ops = log.topic("/operator")
    cmds = log.topic("/command")
    states = log.topic("/state")
    if not cmds or not states:
        raise LogError(f"{path}: no flight in the log (no commands or states recorded)")
    panels = {"overview": 3, "inputs": 1, "position": 1, "clearance": 1}[kind]
    fig, axes = plt.subplots(panels, 1, figsize=(10, 3.2 * panels), squeeze=False)
    ax_list = [a for row in axes for a in row]
    t_s = np.array([s["t_s"] for s in states])
    x = np.array([s["x"][:3] for s in states])

    def inputs(ax: Any) -> None:
        t_o = np.array([o["t_s"] for o in ops])
        u_o = np.array([o["u"] for o in ops], dtype=float)
        t_c = np.array([c["t_s"] for c in cmds])
        u_c = np.array(
            [c["u"] if c.get("u") is not None else [np.nan] * u_o.shape[1] for c in cmds],
            dtype=float,
        )
        for i in range(u_o.shape[1]):
            line = ax.plot(t_o, u_o[:, i], "--", lw=1, label=f"operator u{i}")[0]
            ax.plot(t_c, u_c[:, i], "-", lw=1.5, color=line.get_color(), label=f"sent u{i}")
        over = np.array([c.get("override") or 0.0 for c in cmds])
        ax.fill_between(t_c, 0, over * np.nanmax(np.abs(u_o)), color="0.85", label="override")
        ax.set_ylabel("input")
        ax.set_title("operator's input (dashed) and the input sent (solid)")
        ax.legend(fontsize=7, ncol=4)

    def position(ax: Any) -> None:
        for i, n in enumerate("xyz"):
            ax.plot(t_s, x[:, i], label=n)
        ax.set_ylabel("position, m")
        ax.legend(fontsize=7)

    def clearance(ax: Any) -> None:
        t, c = _series(states, "clearance_m")
        ax.plot(t, c, label="clearance")
        ax.axhline(0.0, color="r", lw=1, label="the clearance's edge")
        ax.set_ylabel("clearance, m")
        ax.set_xlabel("t, s")
        ax.legend(fontsize=7)

    if kind == "overview":
        inputs(ax_list[0])
        clearance(ax_list[1])
        top = ax_list[2]
        data = log.attachments.get("world.json")
        if data is not None:
            tris = np.asarray(json.loads(data)["triangles"], dtype=float)
            for tri in tris:
                if np.ptp(tri[:, 2]) > 1e-6:  # walls: their footprint
                    top.plot(tri[[0, 1, 2, 0], 0], tri[[0, 1, 2, 0], 1], color="0.6", lw=0.5)
        top.plot(x[:, 0], x[:, 1], color="C0", lw=1.5, label="flight")
        top.plot(x[:1, 0], x[:1, 1], "go", label="start")
        top.set_aspect("equal", adjustable="datalim")
        top.set_title("top view: the world's walls and the flight")
        top.legend(fontsize=7)
    else:
        {"inputs": inputs, "position": position, "clearance": clearance}[kind](ax_list[0])
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out

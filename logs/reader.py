"""Reading a flight's MCAP log back: its messages (a truncated file as far as it goes), a
summary of the flight, CSV tables, and `recover`, which rebuilds a truncated file (a process
killed mid-flight) into a complete one.

Every failure is a LogError whose message says what is wrong with which file (empty, not
MCAP, truncated, ...), never a traceback from the MCAP library.
"""

from __future__ import annotations

import csv
import json
import math
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer


class LogError(ValueError):
    """A log that cannot be read as asked; the message names the file and why."""


@dataclass
class LogContents:
    path: Path
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[tuple[str, int, dict[str, Any]]] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    raw: list[Message] = field(default_factory=list)
    complete: bool = False
    stopped: str | None = None  # why reading stopped before the footer
    undecodable: int = 0

    def topic(self, name: str) -> list[dict[str, Any]]:
        return [m for t, _, m in self.messages if t == name]


def read_log(path: str | Path) -> LogContents:
    """Every record up to the end of the file, or up to where a truncated file stops (then
    `complete` is False and `stopped` says why)."""
    p = Path(path)
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise LogError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if size == 0:
        raise LogError(f"{p}: the file is empty (no flight was recorded in it)")
    out = LogContents(p)
    with open(p, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    out.schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    out.channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = out.channels.get(rec.channel_id)
                    if ch is None:
                        out.undecodable += 1
                        continue
                    out.raw.append(rec)
                    try:
                        out.messages.append((ch.topic, rec.log_time, json.loads(rec.data)))
                    except ValueError:
                        out.undecodable += 1
                elif isinstance(rec, Metadata):
                    out.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Attachment):
                    out.attachments[rec.name] = bytes(rec.data)
                elif isinstance(rec, Footer):
                    out.complete = True
        except McapError as exc:
            if not out.channels and not out.messages:
                raise LogError(f"{p}: not an MCAP file ({type(exc).__name__}: {exc})") from None
            out.stopped = f"{type(exc).__name__}: {exc}"
        except (EOFError, ValueError, KeyError, OSError) as exc:
            if not out.channels and not out.messages:
                raise LogError(f"{p}: not a readable MCAP file ({exc})") from None
            out.stopped = f"{type(exc).__name__}: {exc}"
    if not out.complete and out.stopped is None:
        out.stopped = "the file ends before its footer"
    return out


def recover(src: str | Path, dst: str | Path) -> dict[str, object]:
    """Rebuild a truncated log (or copy a complete one) into dst: every schema, channel,
    message, metadata and attachment that could be read, with a summary section."""
    log = read_log(src)
    if not log.channels:
        raise LogError(f"{src}: nothing to recover (no channel was written before it ends)")
    d = Path(dst)
    with open(d, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="groundstation", library="groundstation logs.reader.recover")
        sids: dict[int, int] = {}
        for sid, s in log.schemas.items():
            sids[sid] = w.register_schema(s.name, s.encoding, s.data)
        cids: dict[int, int] = {}
        for cid, c in log.channels.items():
            cids[cid] = w.register_channel(
                c.topic, c.message_encoding, sids.get(c.schema_id, 0), dict(c.metadata)
            )
        for name, table in log.metadata.items():
            w.add_metadata(name, table)
        for name, data in log.attachments.items():
            w.add_attachment(0, 0, name, "application/json", data)
        for m in log.raw:
            w.add_message(cids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
        w.add_metadata("recovered", {"from": str(src), "stopped": log.stopped or "complete"})
        w.finish()  # type: ignore[no-untyped-call]
    last = max((t for _, t, _ in log.messages), default=0) / 1e9
    return {
        "source": str(src),
        "recovered": str(d),
        "was_complete": log.complete,
        "stopped": log.stopped,
        "messages": len(log.raw),
        "last_message_s": round(last, 3),
    }


def _override_stats(commands: list[dict[str, Any]]) -> tuple[float, float]:
    over = [c for c in commands if c.get("reason") not in ("free", "filter off")]
    share = len(over) / len(commands) if commands else 0.0
    mean = sum(float(c.get("override") or 0.0) for c in over) / len(over) if over else 0.0
    return share, mean


def info(path: str | Path) -> dict[str, object]:
    """What a person wants first from a log: how long, what is in it, which vehicle and
    world, and the safety summary."""
    log = read_log(path)
    counts = Counter(t for t, _, _ in log.messages)
    times = [t for _, t, _ in log.messages]
    states = log.topic("/state")
    clear = [s["clearance_m"] for s in states if s.get("clearance_m") is not None]
    commands = log.topic("/command")
    share, mean = _override_stats(commands)
    events = log.topic("/events")
    summary = log.topic("/summary")
    fly = log.metadata.get("config", {})
    return {
        "file": str(log.path),
        "complete": log.complete,
        "stopped": log.stopped,
        "duration_s": round((max(times) - min(times)) / 1e9, 3) if times else 0.0,
        "channels": {t: counts.get(t, 0) for t in sorted({c.topic for c in log.channels.values()})},
        "vehicle": fly.get("vehicle"),
        "world": log.metadata.get("flight", {}).get("world"),
        "collided": summary[-1].get("collided") if summary else None,
        "min_clearance_m": round(min(clear), 4) if clear else None,
        "overridden_share": round(share, 4),
        "mean_override": round(mean, 4),
        "failsafes": [e for e in events if e.get("event") == "failsafe"],
        "landing": _landing(events),
        "events": Counter(e.get("event") for e in events),
        "undecodable": log.undecodable,
    }


def _landing(events: list[dict[str, Any]]) -> dict[str, object] | None:
    """How the flight's last landing went, from its events: landed (True, False: not
    confirmed, None: the log ends while it lands), when it began and ended (the flight's
    clock, s), the reason or the error; None where the log has no landing."""
    start = next(
        (
            i
            for i in range(len(events) - 1, -1, -1)
            if events[i].get("event") in ("landing", "land")
        ),
        None,
    )
    if start is None:
        return None
    began = events[start]
    out: dict[str, object] = {
        "landed": None,
        "t_s": began.get("t_s"),
        "reason": began.get("reason") or began.get("by"),
    }
    for e in events[start + 1 :]:
        if e.get("event") == "landed":
            out.update(landed=True, end_t_s=e.get("t_s"))
        elif e.get("event") == "land_unconfirmed":
            out.update(landed=False, end_t_s=e.get("t_s"), error=e.get("error"))
    return out


def _flatten(prefix: str, v: Any, row: dict[str, Any]) -> None:
    if isinstance(v, dict):
        for k, x in v.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), x, row)
    elif isinstance(v, list) and all(not isinstance(x, dict | list) for x in v):
        for i, x in enumerate(v):
            row[f"{prefix}_{i}"] = x
    elif isinstance(v, list):
        row[prefix] = json.dumps(v)
    else:
        row[prefix] = v


def export_csv(
    path: str | Path, out_dir: str | Path, channels: list[str] | None = None
) -> list[Path]:
    """One CSV per channel (topic '/state' -> state.csv), lists spread over columns (x_0,
    x_1, ...), nested objects as dotted names; the first column is the log time in
    seconds. channels: only these topics (a name not in the log is a LogError)."""
    log = read_log(path)
    topics = sorted({c.topic for c in log.channels.values()})
    want = channels or topics
    missing = [c for c in want if c not in topics]
    if missing:
        raise LogError(f"{path}: no channel {missing[0]!r}; it has {', '.join(topics)}")
    rows: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for topic, t_ns, msg in log.messages:
        if topic in want:
            row: dict[str, Any] = {"log_time_s": round(t_ns / 1e9, 6)}
            _flatten("", msg, row)
            rows[topic].append(row)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for topic in want:
        columns: list[str] = []
        for r in rows[topic]:
            for k in r:
                if k not in columns:
                    columns.append(k)
        f = out / (topic.strip("/").replace("/", "_") + ".csv")
        with open(f, "w", newline="") as fh:
            wr = csv.DictWriter(fh, fieldnames=columns or ["log_time_s"])
            wr.writeheader()
            for r in rows[topic]:
                wr.writerow(
                    {
                        k: ("" if isinstance(v, float) and not math.isfinite(v) else v)
                        for k, v in r.items()
                    }
                )
        written.append(f)
    return written

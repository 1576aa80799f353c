"""Flight logs: a simulated flight's MCAP file read back with the mcap library itself and
with `groundstation logs`; a flight killed with SIGKILL leaves a file `logs recover` makes
whole, holding everything up to about the last second; empty and corrupt files get a clear
one-line error."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from logs.reader import LogError, info, read_log, recover
from logs.recorder import SCHEMAS, FlightRecorder, log_name
from tests.conftest import REPO
from tests.processes import popen_gs, run_gs, wait_for_event


def _gs(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return run_gs(*args, cwd=cwd, timeout=timeout)


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """One simulated flight with its log: (the .mcap file, the flight's own summary)."""
    d = tmp_path_factory.mktemp("flight")
    r = _gs(
        "fly",
        "--vehicle",
        "sim://lab",
        "--input",
        "script://wander",
        "--duration",
        "6",
        "--zenoh",
        "off",
        "--json",
        "--log",
        str(d / "logs"),
        cwd=d,
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])["summary"]
    (f,) = sorted((d / "logs").glob("*.mcap"))
    assert summary["log"] == str(f)
    return f, summary


def test_the_log_is_a_complete_mcap_file_the_mcap_library_reads(
    flight: tuple[Path, dict[str, Any]],
) -> None:
    f, s = flight
    with open(f, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.id: c.topic for c in summary.channels.values()}
        counts = {topics[cid]: n for cid, n in summary.statistics.channel_message_counts.items()}
        assert set(topics.values()) == set(SCHEMAS)
        for _schema, channel, message in reader.iter_messages(topics=["/command"]):
            body = json.loads(message.data)
            assert channel.message_encoding == "json"
            assert body["action"] in ("send", "hover", "land")
        events = [
            json.loads(m.data)["event"] for _s, _c, m in reader.iter_messages(topics=["/events"])
        ]
        *_, (_s, _c, last) = reader.iter_messages(topics=["/telemetry"])
        last_telemetry = json.loads(last.data)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    ticks = s["ticks"]
    for topic in ("/operator", "/command", "/decision", "/health"):
        assert counts[topic] == ticks  # every tick recorded
    assert counts["/summary"] == 1 and counts["/telemetry"] > ticks / 2
    # the landing after the flight's end is in the log, and the summary says how it went
    assert events[-2:] == ["landing", "landed"], events
    assert s["landing"]["landed"] is True
    # and the vehicle's own reports down to the ground (the telemetry recorded while it lands)
    assert last_telemetry["flight_state"] == "landed", last_telemetry
    assert meta["config"]["vehicle"] == "sim://lab" and meta["flight"]["world"] == "lab"
    world = json.loads(attachments["world.json"])
    assert world["name"] == "lab" and len(world["triangles"]) > 10  # self-contained
    assert s["log_dropped"] == 0


def test_logs_info_gives_the_flights_safety_summary(flight: tuple[Path, dict[str, Any]]) -> None:
    f, s = flight
    r = info(f)
    assert r["complete"] is True and r["vehicle"] == "sim://lab" and r["world"] == "lab"
    assert r["collided"] is False
    assert r["min_clearance_m"] == pytest.approx(s["min_clearance_m"], abs=1e-3)
    assert r["overridden_share"] == pytest.approx(s["overridden_share"], abs=0.01)
    # the whole flight: arming, take-off, the flight proper, landing
    assert s["flight_s"] <= r["duration_s"] <= s["flight_s"] + 15
    cli = _gs("logs", "info", str(f), "--json", cwd=f.parent)
    assert cli.returncode == 0 and json.loads(cli.stdout)["channels"]["/state"] == s["ticks"]
    text = _gs("logs", "info", str(f), cwd=f.parent)
    assert "collided: False" in text.stdout and "smallest clearance" in text.stdout
    # the landing after the flight's duration, read back from the log's events
    landing = r["landing"]
    assert landing["landed"] is True and landing["reason"] == "duration"
    assert landing["t_s"] < landing["end_t_s"] <= landing["t_s"] + s["landing"]["seconds"] + 0.1
    assert "landing: at " in text.stdout and "(duration), landed at " in text.stdout


def test_logs_export_writes_csv_tables(flight: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    f, s = flight
    r = _gs(
        "logs",
        "export",
        str(f),
        "--channel",
        "/state",
        "--channel",
        "/command",
        "-o",
        str(tmp_path / "csv"),
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "csv" / "state.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == s["ticks"]
    assert {"log_time_s", "x_0", "x_1", "x_2", "clearance_m"} <= set(rows[0])
    assert min(float(row["clearance_m"]) for row in rows) == pytest.approx(
        s["min_clearance_m"], abs=1e-3
    )
    bad = _gs("logs", "export", str(f), "--channel", "/nope", cwd=tmp_path)
    assert bad.returncode == 2 and "no channel '/nope'" in bad.stderr


def test_a_flight_killed_with_sigkill_is_recovered_to_its_last_second(tmp_path: Path) -> None:
    proc = popen_gs(
        "fly",
        "--vehicle",
        "sim://lab",
        "--input",
        "script://circle",
        "--duration",
        "60",
        "--zenoh",
        "off",
        "--json",
        "--log",
        str(tmp_path),
        cwd=tmp_path,
    )
    airborne_t = float(wait_for_event(proc, "airborne")["t_s"])
    assert airborne_t is not None
    time.sleep(3.0)
    killed_t = airborne_t + 3.0  # (the flight's clock, near enough: it started with the line)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    (f,) = tmp_path.glob("*.mcap")
    broken = read_log(f)
    assert not broken.complete and broken.stopped
    with pytest.raises(Exception):  # noqa: B017 (the library cannot read it whole)
        with open(f, "rb") as fh:
            list(make_reader(fh).iter_messages())
    out = tmp_path / "whole.mcap"
    r = _gs("logs", "recover", str(f), "-o", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["was_complete"] is False
    # everything up to about the last second before the kill (chunks are flushed each second)
    assert report["last_message_s"] >= killed_t - 1.6, report
    with open(out, "rb") as fh:
        reader = make_reader(fh)
        n = sum(1 for _ in reader.iter_messages())
        assert reader.get_summary() is not None
    assert n == report["messages"] > 100
    again = info(out)
    assert again["complete"] is True and again["channels"]["/command"] > 50  # type: ignore[index]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "the file is empty"),
        (b"this is not a flight log at all" * 10, "not an MCAP file"),
        (b"\x89MCAP0\r\n" + b"\x01" * 40, "not"),
    ],
)
def test_a_corrupt_or_empty_file_is_a_clear_error(
    tmp_path: Path, content: bytes, message: str
) -> None:
    f = tmp_path / "bad.mcap"
    f.write_bytes(content)
    with pytest.raises(LogError, match=message):
        info(f)
    for command in ("info", "recover", "export"):
        r = _gs("logs", command, str(f), cwd=tmp_path)
        assert r.returncode == 2, (command, r.stderr)
        (line,) = r.stderr.strip().splitlines()
        assert line.startswith(f"groundstation logs {command}: ") and str(f) in line
    missing = _gs("logs", "info", str(tmp_path / "none.mcap"), cwd=tmp_path)
    assert missing.returncode == 2 and "cannot read" in missing.stderr


def test_recording_never_blocks_and_counts_what_it_drops(tmp_path: Path) -> None:
    rec = FlightRecorder(tmp_path / "x.mcap", queue_max=10)
    assert rec.record("/events", 0.0, {"event": "before open"}) is False  # not open: dropped
    rec.open()
    t0 = time.perf_counter()
    results = [
        rec.record("/events", i * 1e-3, {"t_s": i * 1e-3, "event": "e"}) for i in range(5000)
    ]
    elapsed = time.perf_counter() - t0
    rec.close()
    assert rec.stats.dropped == 1 + results.count(False)
    assert rec.stats.written == results.count(True)
    assert elapsed < 5.0  # (5000 queue puts: a bound only a blocking recorder would break)
    assert rec.record("/nope", 0.0, {}) is False
    assert len(read_log(tmp_path / "x.mcap").topic("/events")) == rec.stats.written
    with pytest.raises(OSError, match="cannot write the log"):
        FlightRecorder(tmp_path / "x.mcap" / "y.mcap").open()


def test_a_logs_name_is_its_start_and_vehicle() -> None:
    assert log_name("mavlink:udpin:0.0.0.0:14550", 0.0) == (
        "19700101-000000_mavlink-udpin-0.0.0.0-14550.mcap"
    )
    assert log_name("sim://lab?model=velocity", 86400.0) == "19700102-000000_sim-lab.mcap"


def test_recover_copies_a_complete_log_whole(
    flight: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    f, _ = flight
    r = recover(f, tmp_path / "copy.mcap")
    assert r["was_complete"] is True
    assert r["messages"] == len(read_log(f).raw) == len(read_log(tmp_path / "copy.mcap").raw)


def test_replay_with_the_same_parameters_gives_the_same_decisions(
    flight: tuple[Path, dict[str, Any]],
) -> None:
    from logs.replay import replay

    f, s = flight
    same = replay(str(f))
    assert same["ticks"] == s["ticks"]  # every tick had its filter called
    assert same["identical"] == same["ticks"] and same["differing"] == 0
    longer = replay(str(f), tau_s=2.5)
    assert longer["differing"] > 0 and longer["largest_difference"] > 0.01
    assert any(k.startswith("free -> ") for k in longer["status_changes"])  # type: ignore[attr-defined]
    cli = _gs("logs", "replay", str(f), "--set", "margin_m=0.3", "--json", cwd=f.parent)
    assert cli.returncode == 0, cli.stderr
    assert json.loads(cli.stdout)["changed"] == {"margin_m": "0.3"}
    bad = _gs("logs", "replay", str(f), "--set", "tau=2", cwd=f.parent)
    assert bad.returncode == 2 and "--set tau: not a filter setting" in bad.stderr
    # a setting whose default is None (the model's own) is set back to it by "none"
    from logs.replay import filter_from_log

    flt = filter_from_log(read_log(f), changes={"fallback_budget_steps": "none"})
    assert flt.config.fallback_budget_steps is None and flt.search_budget_steps > 0
    flt = filter_from_log(read_log(f), changes={"fallback_budget_steps": "2000"})
    assert flt.search_budget_steps == 2000


@pytest.mark.parametrize("kind", ["overview", "inputs", "position", "clearance"])
def test_plots_are_pngs_with_something_drawn(
    flight: tuple[Path, dict[str, Any]], tmp_path: Path, kind: str
) -> None:
    import matplotlib.image

    f, _ = flight
    out = tmp_path / f"{kind}.png"
    r = _gs("logs", "plot", str(f), "--kind", kind, "-o", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    img = matplotlib.image.imread(out)
    assert img.shape[0] > 200 and img.shape[1] > 500
    assert float(img[..., :3].std()) > 0.05  # not blank


def test_the_3d_scene_and_frames_foxglove_draws(flight: tuple[Path, dict[str, Any]]) -> None:
    f, s = flight
    log = read_log(f)
    schemas = {c.topic: log.schemas[c.schema_id].name for c in log.channels.values()}
    assert schemas["/scene"] == "foxglove.SceneUpdate"
    assert schemas["/tf"] == "foxglove.FrameTransform"
    scenes = log.topic("/scene")
    world = json.loads(log.attachments["world.json"])
    (tri_list,) = scenes[0]["entities"][0]["triangles"]
    assert scenes[0]["entities"][0]["id"] == "world"
    assert len(tri_list["points"]) == 3 * len(world["triangles"])
    vehicle = [e for sc in scenes[1:] for e in sc["entities"]]
    assert vehicle and all(e["id"] == "vehicle" and e["frame_id"] == "world" for e in vehicle)
    with_paths = [e for e in vehicle if len(e["lines"]) == 2]
    assert with_paths, "no tick recorded its nominal and safe paths"
    e = with_paths[-1]
    assert len(e["lines"][0]["points"]) == len(e["lines"][1]["points"]) > 10
    assert len(e["spheres"]) == 3  # the vehicle and the two beacons
    assert abs(len(scenes) - 1 - s["ticks"] / 5) <= 2  # at 10 Hz
    tfs = log.topic("/tf")
    assert len(tfs) == s["ticks"]
    q = tfs[-1]["rotation"]
    assert abs(q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2 - 1.0) < 1e-6


def test_the_foxglove_layout_shows_only_topics_a_log_has() -> None:
    import re

    layout = json.loads((REPO / "logs" / "foxglove-layout.json").read_text())
    text = json.dumps(layout["configById"])
    topics = set(re.findall(r'"(/[a-z]+)[.\[]', text)) | set(
        layout["configById"]["3D!flight"]["topics"]
    )
    topics |= {layout["configById"]["RawMessages!events"]["topicPath"]}
    assert topics and topics <= set(SCHEMAS), topics - set(SCHEMAS)
    for path in re.findall(r'"value": "(/[a-z]+)\.([a-z_]+)', text):
        topic, field = path
        assert field in SCHEMAS[topic][1]["properties"], path  # type: ignore[operator]


def test_a_scenario_writes_a_log_that_replays_to_the_same_decisions(tmp_path: Path) -> None:
    """`groundstation scenario wall --seed 1 --log FILE` (noise, latency, dropouts, gusts,
    a mismatched plant): its log replayed through the same filter decides every tick as the
    flight did."""
    from logs.replay import replay

    f = tmp_path / "wall.mcap"
    r = _gs("scenario", "wall", "--seed", "1", "--log", str(f), "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    i = info(f)
    assert i["complete"] and i["collided"] == report["collided"]
    assert i["min_clearance_m"] == pytest.approx(report["min_clearance_m"], abs=1e-3)
    same = replay(str(f))
    assert same["ticks"] > 400 and same["differing"] == 0


def test_a_flight_with_the_disturbance_observer_replays_with_what_it_measured(
    tmp_path: Path,
) -> None:
    """`groundstation scenario wall --seed 1 --disturbance --log FILE`: each tick's decision
    records the disturbance the filter predicted with, and the log replays to the same
    decisions with it; replayed without it (`--no-disturbance`, the model alone) most ticks
    decide otherwise, so the record is what makes the replay exact."""
    from logs.replay import replay

    f = tmp_path / "wall-d.mcap"
    r = _gs(
        "scenario", "wall", "--seed", "1", "--disturbance", "--log", str(f), "--json", cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["disturbance"] is True
    recorded = [
        m["disturbance_m_s2"]
        for m in read_log(f).topic("/decision")
        if m.get("disturbance_m_s2") is not None
    ]
    assert len(recorded) > 400
    assert max(float(np.linalg.norm(d)) for d in recorded) > 0.01  # a disturbance, not zeros
    same = replay(str(f))
    assert same["ticks"] > 400 and same["differing"] == 0
    assert same["ticks_with_disturbance"] == len(recorded)
    from logs.replay import tick_inputs

    xs, us, hs, ds = tick_inputs(str(f))  # what the bench's recorded flight was saved with
    assert xs.shape == (same["ticks"], 12) and us.shape == (same["ticks"], 3)  # the AR.Drone
    assert hs.shape == (same["ticks"],) and bool(np.isfinite(xs).all())
    assert np.allclose(ds[~np.isnan(ds[:, 0])], recorded)
    alone = _gs("logs", "replay", str(f), "--no-disturbance", "--json", cwd=tmp_path)
    assert alone.returncode == 0, alone.stderr
    without = json.loads(alone.stdout)
    assert without["ticks_with_disturbance"] == 0
    assert without["differing"] > without["ticks"] // 4


def test_a_campaign_keeps_the_logs_of_its_collisions_and_of_its_nearest_run(
    tmp_path: Path,
) -> None:
    """`groundstation campaign --log-dir DIR`: every run that collided (here with no filter,
    every run) and the one that came nearest get a log; each holds the run the report
    describes (its seed's clearance, collided or not), and the filtered run's log replays to
    the same decisions."""
    from logs.replay import replay

    out = tmp_path / "runs"
    r = _gs(
        "campaign",
        "--vehicle",
        "velocity",
        "--filter",
        "all",
        "--runs",
        "4",
        "--seed",
        "3",
        "--jobs",
        "2",
        "--log-dir",
        str(out),
        "--json",
        "--quiet",
        cwd=tmp_path,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    reports = json.loads(r.stdout)["filters"]
    none, best = reports["none"], reports["best"]
    assert none["collisions"] == 4 and len(none["logs"]) == 4
    assert best["collisions"] == 0 and len(best["logs"]) == 1  # its nearest run only
    nearest = info(best["logs"][0])
    assert nearest["complete"] and nearest["collided"] is False
    assert str(best["worst_seed"]) in best["logs"][0]
    assert nearest["min_clearance_m"] == pytest.approx(best["worst_min_clearance_m"], abs=1e-4)
    deepest = info(none["logs"][0])  # the deepest collision first
    assert deepest["collided"] is True
    assert deepest["min_clearance_m"] == pytest.approx(none["worst_min_clearance_m"], abs=1e-4)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        Path(p).name for rep in reports.values() for p in rep["logs"]
    )
    same = replay(best["logs"][0])
    assert same["ticks"] == 500 and same["differing"] == 0


def test_fly_live_serves_the_logs_channels_to_a_foxglove_websocket_client() -> None:
    """`groundstation fly --live 0`: a client of the Foxglove WebSocket protocol (the
    `websockets` library, subprotocol foxglove.sdk.v1) sees every channel of the log
    advertised with its schema, subscribes, and receives the flight's commands and the
    world's scene as they happen, stamped with the wall clock."""
    import struct

    from websockets.sync.client import connect

    with tempfile.TemporaryDirectory() as folder:
        proc = popen_gs(
            "fly",
            "--input",
            "script://forward",
            "--duration",
            "6",
            "--live",
            "0",
            "--zenoh",
            "off",
            "--log",
            folder,
            "--json",
            cwd=Path(folder),
        )
        try:
            url = wait_for_event(proc, "live")["url"]
            assert url.startswith("ws://127.0.0.1:")
            got: dict[str, list[tuple[int, dict[str, Any]]]] = {"/command": [], "/scene": []}
            with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
                channels: dict[int, dict[str, Any]] = {}
                deadline = time.monotonic() + 10
                while set(SCHEMAS) - {c["topic"] for c in channels.values()}:
                    assert time.monotonic() < deadline, channels
                    msg = ws.recv(timeout=5)
                    if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                        for c in json.loads(msg)["channels"]:
                            channels[c["id"]] = c
                by_topic = {c["topic"]: c for c in channels.values()}
                for topic, (name, schema) in SCHEMAS.items():
                    c = by_topic[topic]
                    assert c["encoding"] == "json" and c["schemaName"] == name
                    assert json.loads(c["schema"]) == schema
                subs = [
                    {"id": i, "channelId": by_topic[t]["id"]} for i, t in enumerate(got, start=1)
                ]
                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                topic_of = {s["id"]: t for s, t in zip(subs, got, strict=True)}
                end = time.monotonic() + 20  # the take-off first, then the ticks
                while len(got["/command"]) < 100 and time.monotonic() < end:
                    msg = ws.recv(timeout=5)
                    if isinstance(msg, bytes) and msg[0] == 1:  # a message data frame
                        sub, stamp = struct.unpack_from("<IQ", msg, 1)
                        got[topic_of[sub]].append((stamp, json.loads(msg[13:])))
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode == 0, err
        summary = json.loads(out.strip().splitlines()[-1])["summary"]
        assert summary["live"] == url and summary["log"]
    commands = got["/command"]
    assert len(commands) == 100  # 2 s of the flight's 50 Hz ticks
    assert all(m["action"] in ("send", "hover") for _, m in commands)
    stamps = [s for s, _ in commands]
    assert stamps == sorted(stamps) and abs(stamps[-1] / 1e9 - time.time()) < 30
    scenes = [m for _, m in got["/scene"]]
    # the world is sent again every second for a viewer that joins late: its triangles too
    assert any(e["id"] == "world" for m in scenes for e in m["entities"]), scenes[:1]


def test_the_landing_is_read_from_the_events_however_it_ended() -> None:
    """logs info's landing: the last landing's start and outcome, from the events a flight
    records (landed, not confirmed with the driver's error, or cut off by the log's end)."""
    from logs.reader import _landing

    ok = [
        {"event": "armed", "t_s": 1.0},
        {"event": "landing", "t_s": 9.0, "reason": "duration"},
        {"event": "landed", "t_s": 13.5, "seconds": 4.5},
    ]
    assert _landing(ok) == {"landed": True, "t_s": 9.0, "reason": "duration", "end_t_s": 13.5}
    lost = [
        {"event": "land", "t_s": 4.0, "by": "operator"},
        {"event": "land_unconfirmed", "t_s": 14.0, "error": "mavlink: no LAND ack"},
    ]
    assert _landing(lost) == {
        "landed": False,
        "t_s": 4.0,
        "reason": "operator",
        "end_t_s": 14.0,
        "error": "mavlink: no LAND ack",
    }
    cut = [{"event": "landing", "t_s": 7.0, "reason": "interrupted"}]
    assert _landing(cut) == {"landed": None, "t_s": 7.0, "reason": "interrupted"}
    assert _landing([{"event": "armed", "t_s": 1.0}]) is None

"""`groundstation fly` as a user runs it: a process, checked through its JSON lines (events,
then the summary), against the simulator, the AR.Drone emulator with the NatNet emulator's
pose and SDL's virtual pad, and the MAVLink SITL vehicle over TCP and UDP; each failsafe made
to fire by cutting its input. Each flight stops by itself (--duration, or the failsafe's
landing)."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import tempfile
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from tests.processes import gs_process, popen_gs, run_gs, wait_for_event

# the flights run in a folder of their own: their logs (flight-logs/) land there
RUN_DIR = Path(tempfile.mkdtemp(prefix="gs-fly-"))


# the simulated AR.Drone with a quicker take-off and landing (1 m/s each, 0.5 and 0.4 by
# default), for the flights whose subject is neither: about 3 s less of each
QUICK_SIM = "sim://lab?takeoff_speed=1&landing_speed=1"


def _fly(*args: str, timeout: float = 120) -> tuple[int, list[dict[str, Any]], dict[str, Any]]:
    """Run `groundstation fly ARGS --json`: (exit status, events, summary)."""
    r = run_gs("fly", *args, "--json", cwd=RUN_DIR, timeout=timeout)
    lines = [json.loads(x) for x in r.stdout.strip().splitlines() if x.startswith("{")]
    assert lines and "summary" in lines[-1], (r.returncode, r.stdout[-2000:], r.stderr[-3000:])
    return r.returncode, lines[:-1], lines[-1]["summary"]


def _process(*args: str) -> Any:
    return gs_process(*args, cwd=RUN_DIR)


def _kinds(events: list[dict[str, Any]]) -> list[str]:
    return [e["event"] for e in events]


def _failsafes(events: list[dict[str, Any]]) -> list[str]:
    return [e["kind"] for e in events if e["event"] == "failsafe"]


def _accounted(s: dict[str, Any]) -> None:
    """Every tick is accounted for: sent, hovered or landed, and the ticks with the skipped
    ones are the flight's length at its rate."""
    assert sum(s["actions"].values()) == s["ticks"]
    expected = s["flight_s"] * s["rate_hz"]
    assert abs(s["ticks"] + s["skipped_ticks"] - expected) <= 3, s


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_fly_the_simulated_ardrone_with_a_script_into_the_walls() -> None:
    code, events, s = _fly(
        "--vehicle", "sim://lab", "--input", "script://wander", "--duration", "8", "--zenoh", "off"
    )
    assert code == 0
    kinds = _kinds(events)
    assert kinds[:5] == ["recording", "warmed_up", "armed", "takeoff", "airborne"]
    assert s["collided"] is False and s["true_min_clearance_m"] > 0
    assert s["overridden_share"] > 0.2  # it tried to fly into the walls
    # (the whole summary on a failure: the loop's timing tells a stall from a real failsafe)
    assert s["failsafes"] == [], s
    assert s["warmup_s"] < 60 and s["filter_ms"]["p99"] is not None
    # the twin filter was called before ticks (FlyConfig.rehearse, on by default)
    assert s["rehearsals"] > 0 and s["rehearsal_ms"]["p50"] is not None
    assert not [e for e in events if e["event"] == "rehearsal_off"]
    # the garbage collector's full collection came before take-off (FlyConfig.collect)
    assert s["collection_before_takeoff_ms"] > 0 and set(s["collections"]) == {
        "gen0",
        "gen1",
        "gen2",
    }
    # after its duration the vehicle still flew: it was landed, each step an event
    assert kinds[-2:] == ["landing", "landed"], kinds[-6:]
    assert events[-2]["reason"] == "duration" and s["landing"]["landed"] is True
    assert 0 < s["landing"]["seconds"] == events[-1]["seconds"] < 20
    _accounted(s)


@contextmanager
def _ardrone_emulator() -> Iterator[tuple[subprocess.Popen[str], str, dict[str, Any]]]:
    """The AR.Drone emulator in the lab with its NatNet (120 Hz): (process, vehicle URI,
    its ready line, which names the NatNet URI)."""
    with _process(
        "emulate",
        "ardrone",
        "--at-port",
        "0",
        "--navdata-port",
        "0",
        "--natnet",
        "0",
        "--world",
        "lab",
    ) as (emu, ready):
        yield (
            emu,
            f"ardrone://127.0.0.1?at_port={ready['at_port']}"
            f"&navdata_port={ready['navdata_port']}&local_navdata_port=0",
            ready,
        )


def test_fly_the_ardrone_emulator_with_natnet_and_a_virtual_pad() -> None:
    """The thesis's setup, emulated: the AR.Drone on its UDP ports, its pose from OptiTrack
    (the NatNet emulator inside the AR.Drone emulator), the operator an SDL virtual pad held
    at full forward stick. The emulator's own record says the drone never touched a wall."""
    with _ardrone_emulator() as (emu, vehicle, ready):
        code, events, s = _fly(
            "--vehicle",
            vehicle,
            "--pose",
            ready["natnet_uri"],
            "--input",
            "virtual://forward",
            "--duration",
            "10",
            "--zenoh",
            "off",
        )
        emu.terminate()
        out, _ = emu.communicate(timeout=30)
    emulator = json.loads(out.strip().splitlines()[-1])
    assert code == 0, s
    assert s["pose"].startswith("natnet://") and s["input"] == "virtual://forward"
    assert emulator["pcmd"] > 100  # the filtered commands reached the drone
    assert _kinds(events)[-2:] == ["landing", "landed"] and s["landing"]["landed"] is True
    assert emulator["min_flying_clearance_m"] is not None
    assert emulator["min_flying_clearance_m"] > 0.0  # it never touched the wall
    assert s["overridden_share"] > 0.2
    assert s["failsafes"] == []
    _accounted(s)


def test_ticks_on_the_mocaps_poses_keep_the_rate() -> None:
    """--tick pose with the AR.Drone emulator's NatNet at 120 Hz: nearly every tick is
    started by a pose's arrival, and the ticks still come at the control rate (50 Hz), none
    skipped, none missing; the rehearsal runs before the pose expected to start a tick."""
    with _ardrone_emulator() as (emu, vehicle, ready):
        code, events, s = _fly(
            "--vehicle",
            vehicle,
            "--pose",
            ready["natnet_uri"],
            "--input",
            "script://forward",
            "--duration",
            "6",
            "--tick",
            "pose",
            "--zenoh",
            "off",
        )
        emu.terminate()
        emu.communicate(timeout=30)
    assert code == 0 and s["tick"] == "pose" and s["failsafes"] == []
    assert s["pose_ticks"] >= 0.95 * s["ticks"], s
    # (a tick whose pose is due too soon for one has none: most have one)
    assert s["rehearsals"] > 0.5 * s["ticks"], s
    assert not [e for e in events if e["event"] == "rehearsal_off"]
    _accounted(s)


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_fly_the_mavlink_sitl_vehicle(transport: str) -> None:
    if transport == "tcp":
        port = _tcp_port()
        listen, link = f"tcp:127.0.0.1:{port}", f"mavlink:tcp:127.0.0.1:{port}"
    else:
        port = _udp_port()
        listen, link = f"udpin:127.0.0.1:{port}", f"mavlink:udpout:127.0.0.1:{port}"
    with _process("sitl", "--listen", listen, "--world", "lab", "--ready-s", "0.5") as (
        sitl,
        _ready,
    ):
        code, events, s = _fly(
            "--vehicle",
            link,
            "--input",
            "script://forward",
            "--duration",
            "8",
            "--zenoh",
            "off",
            "--world",
            "lab",
        )
        sitl.terminate()
        out, _ = sitl.communicate(timeout=30)
    vehicle = json.loads(out.strip().splitlines()[-1])
    assert code == 0, (events, s)
    assert vehicle["velocity_targets"] > 100
    # landed over MAVLink (LAND, then disarmed on the ground) before the link closed
    assert _kinds(events)[-2:] == ["landing", "landed"] and s["landing"]["landed"] is True
    assert vehicle["min_flying_clearance_m"] is not None
    assert vehicle["min_flying_clearance_m"] > 0.0
    _accounted(s)


def test_a_lost_gamepad_hovers_then_lands() -> None:
    code, events, s = _fly(
        "--vehicle",
        QUICK_SIM,
        "--input",
        "virtual://circle?unplug_at=3",
        "--duration",
        "20",
        "--zenoh",
        "off",
        "--config",
        str(_config(input_stale_s=0.2, input_land_s=1.5)),
    )
    kinds = _kinds(events)
    assert "input_lost" in kinds
    assert _failsafes(events)[:2] == ["input_lost", "input_lost_land"]
    assert kinds[-2:] == ["landing", "landed"] and s["landing"]["landed"] is True
    assert s["finished"].startswith("failsafe: stale input")
    assert s["actions"]["hover"] >= 0.9 * (1.5 - 0.2) * 50  # hovered until the land bound
    assert code == 0 and s["collided"] is False
    _accounted(s)


_CONFIGS: list[Path] = []


def _config(**fly: object) -> Path:
    text = "[fly]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in fly.items())
    f = Path(tempfile.mkstemp(suffix=".toml")[1])
    f.write_text(text)
    _CONFIGS.append(f)
    return f


@pytest.mark.parametrize("tick", ["clock", "pose"])
def test_a_stale_pose_hovers_then_lands(tick: str) -> None:
    """The pose from a UDP stream that stops (its sender killed): hover at once, land after
    the longer bound; with ticks on the poses' arrival too (the loop goes on on the clock)."""
    port = _udp_port()
    with _process("emulate", "pose", "--to", f"udp://127.0.0.1:{port}") as (sender, _):
        proc = popen_gs(
            "fly",
            "--vehicle",
            QUICK_SIM,
            "--pose",
            f"udp://127.0.0.1:{port}",
            "--input",
            "script://hover",
            "--duration",
            "30",
            "--zenoh",
            "off",
            "--tick",
            tick,
            "--json",
            "--config",
            str(_config(pose_stale_s=0.2, pose_land_s=1.0)),
            cwd=RUN_DIR,
        )
        wait_for_event(proc, "airborne")
        time.sleep(1.0)
        sender.terminate()
        out, err = proc.communicate(timeout=60)
    lines = [json.loads(x) for x in out.strip().splitlines()]
    events, s = lines[:-1], lines[-1]["summary"]
    assert _failsafes(events)[:2] == ["pose_stale", "pose_stale_land"], err
    assert s["finished"].startswith("failsafe: stale position")
    assert s["tick"] == tick
    if tick == "pose":  # the stream's poses started the ticks until it stopped
        assert 0 < s["pose_ticks"] < s["ticks"]


def test_sigterm_lands_and_exits_130() -> None:
    proc = popen_gs(
        "fly",
        "--vehicle",
        QUICK_SIM,
        "--input",
        "script://circle",
        "--duration",
        "60",
        "--zenoh",
        "off",
        "--json",
        cwd=RUN_DIR,
    )
    wait_for_event(proc, "airborne")
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130
    s = json.loads(out.strip().splitlines()[-1])["summary"]
    assert s["finished"] == "interrupted" and s["collided"] is False
    assert 0.5 < s["flight_s"] < 10
    # the log closed cleanly: complete, the summary its last word
    from logs.reader import read_log

    log = read_log(s["log"])
    assert log.complete and log.topic("/summary")[-1]["finished"] == "interrupted"
    # it landed before the log closed: the landing's events are in it, and its summary
    events = log.topic("/events")
    assert [e["event"] for e in events][-2:] == ["landing", "landed"], events[-4:]
    assert events[-2]["reason"] == "interrupted" and s["landing"]["landed"] is True


def test_avoidance_off_needs_the_held_chord_and_is_reported() -> None:
    code, events, s = _fly(
        "--vehicle",
        "sim://lab",
        "--zenoh",
        "off",
        "--duration",
        "6",
        "--input",
        "virtual://hover?buttons=leftshoulder+rightshoulder@4-5.5,y@6.5-6.7",
    )
    kinds = _kinds(events)
    off, on = kinds.index("avoidance_off"), kinds.index("avoidance_on")
    assert off < on
    # off once the chord was held 1 s (from 4 s), on at the press of y (6.5 s)
    assert (events[on]["t_s"] - events[off]["t_s"]) == pytest.approx(6.5 - (4 + 1.0), abs=0.2)
    assert s["avoidance_off_events"] == 1 and code == 0


def test_the_operator_lands_with_the_button() -> None:
    code, events, s = _fly(
        "--vehicle",
        "sim://lab",
        "--zenoh",
        "off",
        "--duration",
        "30",
        "--input",
        "virtual://hover?buttons=b@3-3.3",
    )
    assert code == 0
    assert "land" in _kinds(events) and s["finished"] == "landed by the operator"
    assert s["flight_s"] < 10


def test_a_filter_error_hovers_never_the_raw_input(monkeypatch: pytest.MonkeyPatch) -> None:
    """In-process: a filter that raises from the 50th call on. Those ticks hover (the
    policy's safe command), each counted, and the failsafe is reported once."""
    import asyncio

    from avoidance.errors import AvoidanceError
    from avoidance.filter import SafetyFilter
    from groundstation import campaign
    from groundstation.fly import FlyConfig, fly

    real = campaign.make_filter

    class Failing(SafetyFilter):
        calls = 0

        def __call__(self, x: Any, u: Any, heading_rad: float = 0.0) -> Any:
            Failing.calls += 1
            if Failing.calls > 50:
                raise AvoidanceError("injected")
            return super().__call__(x, u, heading_rad)

    def make(kind: str, model: Any, world: Any, tau_s: float | None = None) -> Any:
        f = real(kind, model, world, tau_s)
        return Failing(f.model, f.world, f.config)

    monkeypatch.setattr(campaign, "make_filter", make)
    import io

    out = io.StringIO()
    cfg = FlyConfig(
        vehicle="sim://lab",
        input="script://forward",
        duration_s=3.0,
        zenoh=None,
        json=True,
        log=str(RUN_DIR / "in-process"),
    )
    code, s = asyncio.run(fly(cfg, out))
    assert s is not None and code == 0
    events = [json.loads(x) for x in out.getvalue().splitlines()]
    assert _failsafes(events) == ["filter_error"]
    assert s["actions"]["hover"] >= s["ticks"] - 60
    assert s["collided"] is False


def test_not_ready_to_arm_says_what_it_waits_for() -> None:
    port = _udp_port()
    r = run_gs(
        "fly",
        "--vehicle",
        "sim://lab",
        "--pose",
        f"udp://127.0.0.1:{port}",
        "--input",
        "script://hover",
        "--zenoh",
        "off",
        "--config",
        str(_config(arm_timeout_s=1.0)),
        cwd=RUN_DIR,
        timeout=60,
    )
    assert r.returncode == 2
    assert "not ready to take off after 1 s: waiting for a fresh pose (udp://" in r.stderr


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[fly]\nrate = 50\n", "unknown key fly.rate"),
        ("[fly]\nrate_hz = 0\n", "rate_hz must be a number > 0"),
        ("[fly]\ntakeoff = 'now'\n", "takeoff must be auto or button"),
        ("[fly]\ntick = 'often'\n", "fly.tick must be clock or pose"),
        ("[fly]\nestimate = 'raw'\n", "fly.estimate must be commands or kinematic"),
        ("[fly]\nrehearse = 'yes'\n", "fly.rehearse must be true or false"),
        ("[fly]\ncollect = 1\n", "fly.collect must be true or false"),
        ("[fly]\nlive = 'here'\n", "fly.live: --live 'here': give [HOST:]PORT"),
        ("[flight]\n", "unknown table [flight]"),
        ("[gamepad]\nland = 'q'\n", "gamepad.land 'q' is not a button"),
        ("[vehicle]\ntop_speed = 3\n", "unknown key vehicle.top_speed"),
        ("[vehicle]\nspeed = -3\n", "vehicle.speed must be a number > 0"),
        ("[vehicle]\ndelay = -0.1\n", "vehicle.delay must be a number >= 0"),
        ("[vehicle]\nshaping = 'px4'\n", "vehicle.shaping must be one of clip, arducopter"),
    ],
)
def test_a_bad_config_names_the_file_and_the_key(tmp_path: Path, text: str, message: str) -> None:
    f = tmp_path / "flight.toml"
    f.write_text(text)
    r = run_gs("fly", "--config", str(f), cwd=RUN_DIR, timeout=60)
    assert r.returncode == 2
    assert str(f) in r.stderr and message in r.stderr


def test_the_config_file_flies_and_flags_override_it(tmp_path: Path) -> None:
    f = tmp_path / "flight.toml"
    f.write_text(
        "[fly]\nvehicle = 'sim://corridor?model=velocity'\ninput = 'script://diagonal'\n"
        "duration_s = 30\nzenoh = 'off'\nrate_hz = 40\n"
        "[vehicle]\nspeed = 1.5\nshaping = 'arducopter'\n"
    )
    code, _events, s = _fly("--config", str(f), "--duration", "3")
    assert code == 0
    assert s["vehicle"] == "sim://corridor?model=velocity&speed=1.5&shaping=arducopter"
    assert s["world"] == "corridor" and s["rate_hz"] == 40 and s["input"] == "script://diagonal"
    assert s["flight_s"] == pytest.approx(3.0, abs=0.1)  # the flag, not the file's 30
    assert s["published"] is False  # zenoh = 'off' in the file
    assert s["rehearsals"] > 0  # the default
    _accounted(s)
    f.write_text("[fly]\nrehearse = false\nzenoh = 'off'\n")
    code, _events, s = _fly("--config", str(f), "--input", "script://forward", "--duration", "2")
    assert code == 0 and s["rehearsals"] == 0 and s["rehearsal_ms"]["p50"] is None
    _accounted(s)


def test_one_slow_rehearsal_neither_ends_them_nor_stretches_the_lead() -> None:
    """A rehearsal over REHEARSAL_MAX_S (the process preempted, a collection) is counted and
    left out of the lead; only REHEARSAL_STRIKES of them in a row end the rehearsals. Before,
    one slow call under load ended them for the rest of the flight."""
    from groundstation.fly import (
        REHEARSAL_MAX_S,
        REHEARSAL_SPARE_S,
        REHEARSAL_STRIKES,
        RehearsalTimes,
    )

    r = RehearsalTimes()
    assert r.record(0.012) is None  # the first may allocate: never a strike
    for _ in range(10):
        assert r.record(0.0004) is None
    assert r.lead() == pytest.approx(0.0004 + REHEARSAL_SPARE_S)
    slow = 4 * REHEARSAL_MAX_S
    for _ in range(REHEARSAL_STRIKES - 1):
        assert r.record(slow) == "slow"
    # the slow ones are not the call's cost: the lead stays that of the fast ones
    assert r.lead() == pytest.approx(0.0004 + REHEARSAL_SPARE_S)
    assert r.record(0.0005) is None  # a fast one between: the count starts again
    for _ in range(REHEARSAL_STRIKES - 1):
        assert r.record(slow) == "slow"
    assert r.record(slow) == "off"
    assert r.slow == 2 * REHEARSAL_STRIKES - 1
    assert len(r.all_ms) == 1 + 10 + 2 * REHEARSAL_STRIKES  # every one timed for the summary
    assert max(r.all_ms) == pytest.approx(1e3 * slow)


def test_a_rehearsal_changes_nothing_the_filter_answers() -> None:
    """The rehearsal's twin (its own filter on the same model, world and configuration, called
    one tick behind) leaves the flight's filter answering exactly as alone: the world's
    query scratch they share and the kernels carry nothing from one filter to the other."""
    import numpy as np

    from avoidance import ArDroneModel, SafetyFilter, lab

    world, model = lab(), ArDroneModel()
    calls = []
    for i in range(60):  # toward the wall at x = 3 m at full forward stick, then along it
        x = np.zeros(model.n_x)
        x[:3] = [0.05 * i, -1.0 + 0.02 * i, 1.2]
        x[3], x[4] = 1.2 - 0.015 * i, 0.3
        x[6] = 0.05 * np.sin(i)  # some roll
        u = np.array([0.0, 0.25 if i % 7 else -0.1, 0.7])
        calls.append((x, u, 0.4 if i >= 30 else 0.0, [0.0, 0.1 * (i % 3), 0.0]))

    def answers(rehearse: bool) -> list[tuple[object, ...]]:
        flt = SafetyFilter(model, world)
        twin = SafetyFilter(model, world, flt.config, flt.compiled)
        out = []
        for i, (x, u, heading, d) in enumerate(calls):
            if rehearse and i > 0:
                px, pu, ph, pd = calls[i - 1]
                twin.set_disturbance(pd)
                twin(px, pu, ph)
            flt.set_disturbance(d)
            r = flt(x, u, heading)
            out.append((r.status, r.u_safe.tobytes(), r.safe_path.tobytes(), r.iterations))
        return out

    alone = answers(False)
    assert len({a[0] for a in alone}) >= 2  # constrained and infeasible answers both met
    assert answers(True) == alone


def test_the_collector_runs_between_ticks_and_gives_python_its_collector_back() -> None:
    """FlyConfig.collect: from take-off, what was alive is frozen and Python's automatic
    collection is off (an allocation inside a tick never starts one); after a tick, garbage
    past the young generation's threshold is collected there and then; after the flight,
    Python's collector is as it was, and what was frozen can be collected again."""
    import gc
    import weakref

    from groundstation.fly import TickCollector

    class Node:
        def __init__(self) -> None:
            self.me = self  # a cycle: only the collector frees it

    assert gc.isenabled() and gc.get_freeze_count() == 0
    before = Node()
    old = weakref.ref(before)
    del before
    c = TickCollector()
    c.start()
    try:
        assert old() is None and c.first_ms is not None and c.first_ms > 0  # (a full one)
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        c.after_tick()
        assert c.counts == [0, 0, 0] and not c.ms  # nothing due yet
        cycles = [Node() for _ in range(2 * gc.get_threshold()[0])]
        probe = weakref.ref(cycles[-1])
        del cycles
        assert probe() is not None  # automatic collection is off: nothing collected it
        c.after_tick()
        assert probe() is None and sum(c.counts) == 1 and len(c.ms) == 1
        assert c.unplanned_ms == []  # (its own collections are not counted as unplanned)
        gc.collect(0)  # a library's collection in flight: seen, timed
        assert len(c.unplanned_ms) == 1
    finally:
        c.stop()
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert c._watch not in gc.callbacks
    # collect off: it only watches Python's own collections
    w = TickCollector()
    w.start(collect=False)
    try:
        assert gc.isenabled() and gc.get_freeze_count() == 0 and w.first_ms is None
        gc.collect(0)
        w.after_tick()  # (runs nothing)
        assert len(w.unplanned_ms) == 1 and w.counts == [0, 0, 0]
    finally:
        w.stop()
    assert gc.isenabled() and w._watch not in gc.callbacks


def test_watch_shows_a_flight_from_another_process() -> None:
    prefix = f"gs/test{uuid.uuid4().hex[:6]}"
    watcher = popen_gs("watch", "--key", prefix, "--duration", "25", "--json", cwd=RUN_DIR)
    try:
        code, _events, _s = _fly(
            "--vehicle",
            QUICK_SIM,
            "--input",
            "script://forward",
            "--duration",
            "4",
            "--zenoh",
            prefix,
        )
        assert code == 0
    finally:
        time.sleep(0.5)
        watcher.send_signal(signal.SIGINT)
        out, err = watcher.communicate(timeout=30)
    seen = [json.loads(x) for x in out.strip().splitlines()]
    keys = {m["key"] for m in seen}
    assert f"{prefix}/tick" in keys and f"{prefix}/event" in keys, err
    assert any(m.get("event") == "airborne" for m in seen)
    ticks = [m for m in seen if m["key"].endswith("/tick")]
    assert all(m["action"] in ("send", "hover") for m in ticks)


def test_a_lost_link_is_reported_and_the_vehicle_is_not_flown_blind() -> None:
    """The SITL vehicle killed mid-flight: the link is reported lost, its pose goes stale, the
    loop hovers and then lands (unconfirmed: nobody answers), and the flight ends."""
    port = _tcp_port()
    sitl = popen_gs("sitl", "--listen", f"tcp:127.0.0.1:{port}", "--ready-s", "0.5", cwd=RUN_DIR)
    try:
        assert sitl.stdout is not None and sitl.stdout.readline()
        proc = popen_gs(
            "fly",
            "--vehicle",
            f"mavlink:tcp:127.0.0.1:{port}",
            "--input",
            "script://circle",
            "--duration",
            "40",
            "--zenoh",
            "off",
            "--json",
            "--config",
            str(_config(pose_stale_s=0.3, pose_land_s=1.0)),
            cwd=RUN_DIR,
        )
        wait_for_event(proc, "airborne")
        time.sleep(1.0)
        sitl.kill()
        out, err = proc.communicate(timeout=90)
    finally:
        if sitl.poll() is None:
            sitl.kill()
        sitl.communicate(timeout=30)
    lines = [json.loads(x) for x in out.strip().splitlines()]
    events, s = lines[:-1], lines[-1]["summary"]
    kinds = _kinds(events)
    assert "link_lost" in kinds, err
    assert _failsafes(events)[:2] == ["pose_stale", "pose_stale_land"]
    assert s["finished"].startswith("failsafe: stale position")
    assert proc.returncode == 0


def test_a_tcp_link_that_drops_is_dialled_again() -> None:
    """SITL killed and started again on the same port: the link is reported lost, then
    restored (the driver dials again each second)."""
    port = _tcp_port()
    args = ["sitl", "--listen", f"tcp:127.0.0.1:{port}", "--ready-s", "0.5"]

    def start() -> subprocess.Popen[str]:
        p = popen_gs(*args, cwd=RUN_DIR)
        assert p.stdout is not None and p.stdout.readline()
        return p

    sitl = start()
    try:
        proc = popen_gs(
            "fly",
            "--vehicle",
            f"mavlink:tcp:127.0.0.1:{port}",
            "--input",
            "script://hover",
            "--duration",
            "12",
            "--zenoh",
            "off",
            "--json",
            "--config",
            str(_config(pose_stale_s=0.5, pose_land_s=30.0)),
            cwd=RUN_DIR,
        )
        assert proc.stdout is not None
        kinds = []
        for line in proc.stdout:
            e = json.loads(line)
            kinds.append(e.get("event"))
            if e.get("event") == "airborne":
                sitl.kill()
                sitl.communicate(timeout=30)
            if e.get("event") == "link_lost":
                sitl = start()
            if e.get("event") == "link_restored" or "summary" in e:
                break
        proc.terminate()
        proc.communicate(timeout=60)
    finally:
        if sitl.poll() is None:
            sitl.kill()
        sitl.communicate(timeout=30)
    assert "link_lost" in kinds and "link_restored" in kinds, kinds


def test_the_status_display_redraws_in_place_on_a_terminal_and_shows_the_landing() -> None:
    """On a terminal (a real pseudo-terminal here) `fly` shows no event lines but a status
    of five lines redrawn in place (cursor up, line cleared): operator against sent input,
    clearance, pose and link health, loop timing; after the flight's duration, the landing,
    then the summary."""
    import os
    import pty
    import sys

    from tests.processes import ENV

    master, slave = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "groundstation", "fly", "--duration", "3", "--zenoh", "off"],
        stdin=subprocess.DEVNULL,
        stdout=slave,
        stderr=subprocess.PIPE,
        cwd=RUN_DIR,
        env=ENV,
    )
    os.close(slave)
    chunks: list[bytes] = []
    deadline = time.monotonic() + 90
    try:
        while time.monotonic() < deadline:
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: the process closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        code = proc.wait(timeout=30)
    finally:
        proc.kill()
        os.close(master)
    text = b"".join(chunks).decode("utf-8", "replace")
    assert code == 0, (text[-2000:], proc.stderr.read() if proc.stderr else "")
    assert "\x1b[5A" in text and "\r\x1b[K" in text  # five lines, redrawn in place
    assert "operator " in text and "   sent " in text and "clearance " in text
    assert "pose age " in text and "link ok" in text and "loop jitter p99" in text
    assert "LANDING (duration)   vehicle " in text  # the ticks over, the vehicle landing
    assert "  armed  " not in text  # the event lines are for pipes, not for the terminal
    assert "collided: False" in text and "landed in " in text  # the summary after it

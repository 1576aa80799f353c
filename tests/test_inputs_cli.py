"""`groundstation inputs URI` as a user runs it: the emulators are real programs on real
sockets (`groundstation emulate natnet`, `groundstation emulate pose`), the CLI prints what
it reads as JSON lines; a bad URI or an absent device is one line and exit status 2. The
gamepad is read through SDL's virtual joystick in-process (a virtual device exists only in
the process that made it)."""

from __future__ import annotations

import asyncio
import io
import json
import socket
import subprocess
import uuid
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from tests.conftest import REPO
from tests.processes import gs_process, run_gs


def _gs(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return run_gs(*args, cwd=REPO, timeout=timeout)


@contextmanager
def _emulator(*args: str) -> Iterator[dict[str, object]]:
    """Start `groundstation emulate ...`, yield its ready line, stop it with SIGTERM; its
    summary line must say which emulator it was."""
    with gs_process("emulate", *args, cwd=REPO) as (proc, ready):
        yield ready
        proc.terminate()
        out, err = proc.communicate(timeout=20)
        assert proc.returncode == 0, err
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["emulator"] in ("natnet", "pose", "ardrone")


def _lines(stdout: str) -> tuple[list[dict[str, object]], dict[str, object]]:
    objs = [json.loads(x) for x in stdout.strip().splitlines()]
    return objs[:-1], objs[-1]["status"]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_inputs_reads_the_natnet_emulator() -> None:
    with _emulator(
        "natnet",
        "--port",
        "0",
        "--multicast",
        "off",
        "--body-name",
        "Quad",
        "--body-id",
        "5",
        "--version",
        "4.1",
    ) as ready:
        uri = str(ready["uri"])
        assert "body=Quad" in uri
        r = _gs("inputs", uri, "--duration", "1.5", "--rate", "5", "--json")
    assert r.returncode == 0, r.stderr
    lines, status = _lines(r.stdout)
    assert len(lines) >= 4
    for ln in lines:
        assert ln["source"] == "natnet"
        x, y, z = ln["position_m"]  # type: ignore[misc]
        assert abs((x**2 + y**2) ** 0.5 - 1.0) < 1e-3 and abs(z - 1.0) < 1e-4  # the lab's circle
        assert ln["latency_s"] == pytest.approx(0.004, abs=1e-6)
    assert status["models"] == {"Quad": 5} and status["version"] == "4.1.0.0"


def test_the_ardrone_emulator_serves_its_pose_over_natnet() -> None:
    """`emulate ardrone --natnet 0`: the drone's true pose as a mocap body, where the drone
    stands (its start on the floor at X,Y), in ENU, level, read with the estimator on."""
    with _emulator(
        "ardrone", "--at-port", "0", "--navdata-port", "0", "--natnet", "0", "--start", "1.5,-0.5"
    ) as ready:
        uri = str(ready["natnet_uri"])
        r = _gs("inputs", uri, "--duration", "1", "--rate", "4", "--json", "--estimate")
    assert r.returncode == 0, r.stderr
    lines, status = _lines(r.stdout)
    assert lines and status["models"] == {"ardrone": 1}
    for ln in lines:
        assert ln["position_m"] == pytest.approx(ready["start_m"], abs=1e-6)
        assert ln["attitude_xyzw"] == pytest.approx([0, 0, 0, 1], abs=1e-6)
        est = ln["estimate"]
        assert est["position_m"] == pytest.approx(ready["start_m"], abs=0.01)  # type: ignore[index]
        assert max(est["velocity_m_s"]) < 0.05  # type: ignore[index]


def test_inputs_reads_udp_and_zenoh_poses_from_the_pose_emulator() -> None:
    port = _free_udp_port()
    with _emulator("pose", "--to", f"udp://127.0.0.1:{port}", "--json"):
        r = _gs(
            "inputs",
            f"udp://127.0.0.1:{port}?allow=127.0.0.1",
            "--duration",
            "1",
            "--rate",
            "4",
            "--json",
        )
    assert r.returncode == 0, r.stderr
    lines, status = _lines(r.stdout)
    assert len(lines) >= 3 and all(ln["source"] == "udp" for ln in lines)
    seqs = [ln["seq"] for ln in lines]
    assert seqs == sorted(seqs)
    assert status["senders"] == {"127.0.0.1": status["counts"]["poses"]}  # type: ignore[index]
    key = f"gs/test/{uuid.uuid4().hex[:8]}/pose"
    with _emulator("pose", "--to", f"zenoh://{key}"):
        r = _gs("inputs", f"zenoh://{key}", "--duration", "3", "--rate", "4", "--json")
    assert r.returncode == 0, r.stderr
    lines, status = _lines(r.stdout)
    assert len(lines) >= 3 and all(ln["source"] == "zenoh" for ln in lines)


def test_inputs_reads_a_script_and_the_simulators_own_pose() -> None:
    r = _gs("inputs", "script://forward", "--duration", "0.6", "--rate", "5", "--json")
    assert r.returncode == 0, r.stderr
    lines, status = _lines(r.stdout)
    assert lines and all(ln["pitch"] == 1.0 and ln["roll"] == 0.0 for ln in lines)
    assert status["script"] == "forward"
    r = _gs(
        "inputs",
        "vehicle://",
        "--vehicle",
        "sim://lab?x=1&y=2",
        "--duration",
        "0.6",
        "--rate",
        "5",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    lines, _ = _lines(r.stdout)
    assert lines and all(ln["position_m"][:2] == [1.0, 2.0] for ln in lines)  # type: ignore[index]


@pytest.mark.parametrize(
    ("uri", "message"),
    [
        ("natnet://127.0.0.1?bdy=1", "unknown parameter 'bdy'"),
        ("mocap://x", "unknown pose URI 'mocap://x': known schemes are"),
        ("udp://127.0.0.1", "no port"),
        ("script://loop", "no script 'loop'; known: circle, diagonal"),
        ("gamepad://9", "gamepad://9: no such gamepad connected (SDL sees"),
        ("vehicle://", "needs the vehicle (--vehicle URI)"),
        ("zenoh://gs/pose?connect=here", "not PROTO/ADDRESS"),
    ],
)
def test_a_bad_uri_or_absent_device_is_one_line(uri: str, message: str) -> None:
    r = _gs("inputs", uri, "--duration", "0.2")
    assert r.returncode == 2
    assert r.stdout == ""
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("groundstation inputs: ") and message in line


@pytest.mark.asyncio
async def test_inputs_reads_a_virtual_gamepad() -> None:
    from drivers.gamepad.virtual import VirtualPad
    from groundstation.inputs import run_inputs

    vp = VirtualPad("Virtual inputs pad").attach()
    out = io.StringIO()
    try:
        vp.axis("righty", -1.0)
        vp.button("a", True)
        task = asyncio.create_task(
            run_inputs("gamepad://inputs pad", duration_s=0.5, rate_hz=10, as_json=True, out=out)
        )
        assert await task == 0
    finally:
        vp.detach()
    lines, status = _lines(out.getvalue())
    assert status["name"] == "Virtual inputs pad" and status["connected"] is True
    assert lines[-1]["pitch"] == pytest.approx(1.0, abs=1e-4)
    assert "a" in lines[-1]["buttons"]  # type: ignore[operator]
    assert any("takeoff" in ln["events"] for ln in lines)  # type: ignore[operator]

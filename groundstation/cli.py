"""The `groundstation` command and its subcommands."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from collections.abc import Callable, Sequence
from typing import Any


def _bench(args: argparse.Namespace) -> int:
    from groundstation.bench import format_table, run_bench

    result = run_bench(quick=args.quick, seed=args.seed)
    if args.json:
        print(json.dumps(result))
    else:
        print(format_table(result))
    return 0


def _scenario(args: argparse.Namespace) -> int:
    from groundstation.scenarios import fly_scenario, format_report
    from groundstation.worlds import WorldFileError, load_world

    try:
        world = load_world(args.world) if args.world else None
        sr = fly_scenario(
            args.name,
            args.tau,
            args.filter,
            world,
            vehicle=args.vehicle,
            seed=args.seed,
            replay=args.replay,
            start=args.start,
            record=args.record,
            estimate=args.estimate,
            disturbance=args.disturbance,
        )
        if args.plot:
            from groundstation.plots import plot_scenario

            plot_scenario(sr, args.plot)
        if args.log:
            from groundstation.scenarios import write_log

            write_log(sr, args.log, args.name)
    except (WorldFileError, ValueError, RuntimeError, OSError) as exc:
        print(f"groundstation scenario: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(sr.report) if args.json else format_report(sr.report))
    return 0


def _tau_study(args: argparse.Namespace) -> int:
    from groundstation.taustudy import format_table, plot_study, run_study
    from groundstation.worlds import WorldFileError, load_world

    try:
        world = load_world(args.world) if args.world else None
        result, runs = run_study(args.vehicle, world)
        if args.plot:
            plot_study(runs, args.plot, walls=world is None)
    except (WorldFileError, ValueError, RuntimeError) as exc:
        print(f"groundstation tau-study: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result) if args.json else format_table(result))
    return 0


def _campaign_line(r: dict[str, object]) -> str:
    return (
        f"{r['runs']} runs in {r['world']} ({r['vehicle']}) with filter {r['filter']} "
        f"(tau {r['tau_s']} s): "
        f"{r['collisions']} collisions; worst min clearance "
        f"{r['worst_min_clearance_m']:.3f} m (seed {r['worst_seed']}), 1st percentile "
        f"{r['p1_min_clearance_m']:.3f} m; mean override {r['mean_override']:.3f}; "
        f"uncleared {100 * float(r['uncleared_tick_fraction']):.2f} % of ticks, "  # type: ignore[arg-type]
        f"hover {100 * float(r['hover_tick_fraction']):.2f} % (longest "  # type: ignore[arg-type]
        f"{r['longest_hover_s']:.2f} s); sent input: largest step "
        f"{100 * r['smoothness']['max_step_p99']:.0f} % of its range (p99), "  # type: ignore[index]
        f"{r['smoothness']['jumps_over_half']} jumps over half; {r['wall_s']:.1f} s"  # type: ignore[index]
    )


def _sweep(args: argparse.Namespace, progress: Callable[[int, int], None]) -> int:
    from groundstation.campaign import parse_sweep, run_sweep

    if args.filter == "all":
        raise ValueError("--sweep flies one filter: give --filter best, thesis, ... not all")
    axes = parse_sweep(args.sweep)
    r = run_sweep(
        args.world,
        args.runs,
        args.seed,
        axes,
        jobs=args.jobs,
        filter_kind=args.filter,
        progress=progress,
        vehicle=args.vehicle,
        tau_s=args.tau,
        on_uncleared=args.on_uncleared,
        cluster=args.cluster,
        estimate=args.estimate,
        log_dir=args.log_dir,
        loop=args.loop,
        disturbance=args.disturbance,
        shaping=args.shaping,
    )
    if args.json:
        print(json.dumps({"sweep": r}))
        return 0
    print(
        f"{'tau s':>6} {'speed':>6} {'mismatch':>8} {'gust':>5} {'delay':>5} {'lat':>5} "
        f"{'collisions':>10} "
        f"{'worst m':>8} {'p1 m':>7} {'override':>8} {'uncleared':>9}"
    )
    for c in r["cases"]:  # type: ignore[attr-defined]
        speed = f"{c['speed_m_s']:.3g}"
        print(
            f"{c['tau_s']:>6g} {speed:>6} {c['mismatch']:>8g} {c['gust_max_m_s2']:>5g} "
            f"{c['delay_s']:>5g} {c['latency_s']:>5g} "
            f"{c['collisions']:>4}/{c['runs']:<5} {c['worst_min_clearance_m']:>+8.3f} "
            f"{c['p1_min_clearance_m']:>+7.3f} {c['mean_override']:>8.3f} "
            f"{100 * c['uncleared_tick_fraction']:>8.2f}%"
        )
    logs = [path for c in r["cases"] for path in c.get("logs", [])]  # type: ignore[attr-defined]
    if logs:
        print(f"{len(logs)} logs in {args.log_dir}")
    return 0


def _campaigns(
    args: argparse.Namespace, kinds: list[str], progress: Callable[[int, int], None]
) -> list[dict[str, object]]:
    from groundstation.campaign import run_campaign

    return [
        run_campaign(
            args.world,
            args.runs,
            args.seed,
            jobs=args.jobs,
            filter_kind=kind,
            progress=progress,
            vehicle=args.vehicle,
            tau_s=args.tau,
            on_uncleared=args.on_uncleared,
            cluster=args.cluster,
            estimate=args.estimate,
            log_dir=args.log_dir,
            loop=args.loop,
            disturbance=args.disturbance,
            shaping=args.shaping,
        )
        for kind in kinds
    ]


def _campaign(args: argparse.Namespace) -> int:
    from groundstation.campaign import FILTERS
    from groundstation.worlds import WorldFileError, load_world

    def progress(done: int, total: int) -> None:
        if not args.quiet:
            width = 30
            filled = width * done // total
            print(
                f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} runs",
                end="" if done < total else "\n",
                file=sys.stderr,
                flush=True,
            )

    kinds = (
        [args.filter]
        if args.filter != "all"
        else [k for k in FILTERS if k != "stop-slide" or args.vehicle == "velocity"]
    )
    from groundstation.cluster import ClusterError, check_address, session

    try:
        load_world(args.world)  # fail early, in this process, on a bad world
        ray = (
            session(check_address(args.cluster), args.jobs)
            if args.cluster is not None
            else contextlib.nullcontext()
        )
        with ray:
            if args.sweep:
                return _sweep(args, progress)
            results = _campaigns(args, kinds, progress)
    except (WorldFileError, ValueError, ClusterError) as exc:
        print(f"groundstation campaign: {exc}", file=sys.stderr)
        return 2
    if args.json:
        if args.filter == "all":
            print(json.dumps({"filters": {r["filter"]: r for r in results}}))
        else:
            print(json.dumps(results[0]))
        return 0
    for r in results:
        print(_campaign_line(r))
        if r["collided_seeds"]:
            print("  collided seeds:", " ".join(map(str, r["collided_seeds"])))  # type: ignore[call-overload]
        for path in r.get("logs", []):  # type: ignore[attr-defined]
            print("  log:", path)
    return 0


def _emulate(args: argparse.Namespace) -> int:
    import asyncio

    from groundstation.emulate import make_ardrone, serve
    from groundstation.worlds import WorldFileError

    try:
        drone = make_ardrone(args.world, args.start, seed=args.seed)
    except (WorldFileError, ValueError) as exc:
        print(f"groundstation emulate: {exc}", file=sys.stderr)
        return 2
    return asyncio.run(serve(drone, args.host, args.at_port, args.navdata_port, args.natnet))


def _emulate_natnet(args: argparse.Namespace) -> int:
    import asyncio
    from pathlib import Path

    from drivers.natnet.emulator import read_lenprefixed
    from groundstation.emulate import serve_natnet

    multicast = None if args.multicast.lower() == "off" else args.multicast
    try:
        frames = read_lenprefixed(Path(args.replay).read_bytes()) if args.replay else []
    except (OSError, ValueError) as exc:
        print(f"groundstation emulate natnet: {args.replay}: {exc}", file=sys.stderr)
        return 2
    return asyncio.run(
        serve_natnet(
            world_spec=args.world,
            start_xy=args.start,
            host=args.host,
            command_port=args.port,
            data_port=args.data_port,
            multicast=multicast,
            version=args.version,
            rate_hz=args.rate,
            body_id=args.body_id,
            body_name=args.body_name,
            replay=args.replay,
            frames=frames,
        )
    )


def _emulate_pose(args: argparse.Namespace) -> int:
    import asyncio

    from groundstation.emulate import serve_pose

    return asyncio.run(
        serve_pose(
            to=args.to,
            world_spec=args.world,
            start_xy=args.start,
            rate_hz=args.rate,
            json_lines=args.json,
        )
    )


def _fly(args: argparse.Namespace) -> int:
    import asyncio
    import dataclasses

    from groundstation.fly import FlyConfig, FlyConfigError, fly, format_summary, load_config

    try:
        cfg = load_config(args.config) if args.config else FlyConfig()
        flags = {
            "vehicle": args.vehicle,
            "pose": args.pose,
            "input": args.input,
            "world": args.world,
            "tau_s": args.tau,
            "filter": args.filter,
            "rate_hz": args.rate,
            "tick": args.tick,
            "duration_s": args.duration,
            "takeoff": args.takeoff,
        }
        changes: dict[str, object] = {k: v for k, v in flags.items() if v is not None}
        if args.zenoh is not None:
            changes["zenoh"] = None if args.zenoh == "off" else args.zenoh
        if args.log is not None:
            changes["log"] = None if args.log == "off" else args.log
        if args.live is not None:
            changes["live"] = None if args.live == "off" else args.live
        cfg = dataclasses.replace(cfg, json=args.json, **changes)  # type: ignore[arg-type]
    except FlyConfigError as exc:
        print(f"groundstation fly: {exc}", file=sys.stderr)
        return 2
    try:
        code, summary = asyncio.run(fly(cfg))
    except KeyboardInterrupt:
        return 130
    if summary is not None:
        print(json.dumps({"summary": summary}) if args.json else format_summary(summary))
    return code


def _logs_info(args: argparse.Namespace) -> int:
    from logs.reader import LogError, info

    try:
        r: dict[str, Any] = info(args.file)
    except LogError as exc:
        print(f"groundstation logs info: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(r, default=str))
        return 0
    print(
        f"{r['file']}: {r['duration_s']} s, vehicle {r['vehicle']}, world {r['world']}"
        + ("" if r["complete"] else f" (truncated: {r['stopped']}; logs recover rebuilds it)")
    )
    print(
        f"collided: {r['collided']}   smallest clearance {r['min_clearance_m']} m   "
        f"overridden {100 * float(r['overridden_share']):.1f} % of ticks "
        f"(mean {r['mean_override']})"
    )
    print("channels: " + ", ".join(f"{t} {n}" for t, n in r["channels"].items()))
    fs = r["failsafes"]
    print(
        f"failsafes: {len(fs)}"
        + "".join(f"\n  {e['t_s']} s {e.get('kind')}: {e.get('reason')}" for e in fs)
    )
    landing = r["landing"]
    if landing is None:
        print("landing: none in the log")
    else:
        outcome = {True: "landed", False: "not confirmed", None: "the log ends while landing"}
        print(
            f"landing: at {landing['t_s']} s ({landing['reason']}), "
            f"{outcome[landing['landed']]}"
            + (f" at {landing['end_t_s']} s" if landing.get("end_t_s") is not None else "")
            + (f": {landing['error']}" if landing.get("error") else "")
        )
    return 0


def _logs_export(args: argparse.Namespace) -> int:
    from pathlib import Path

    from logs.reader import LogError, export_csv

    out = args.output or str(Path(args.file).with_suffix(""))
    try:
        files = export_csv(args.file, out, args.channel)
    except LogError as exc:
        print(f"groundstation logs export: {exc}", file=sys.stderr)
        return 2
    for f in files:
        print(f)
    return 0


def _logs_plot(args: argparse.Namespace) -> int:
    from pathlib import Path

    from logs.plot import plot
    from logs.reader import LogError

    out = args.output or str(Path(args.file).with_suffix("")) + f"-{args.kind}.png"
    try:
        print(plot(args.file, out, args.kind))
    except LogError as exc:
        print(f"groundstation logs plot: {exc}", file=sys.stderr)
        return 2
    return 0


def _logs_replay(args: argparse.Namespace) -> int:
    from logs.reader import LogError
    from logs.replay import replay

    changes = {}
    for item in args.set:
        key, eq, value = item.partition("=")
        if not eq or not key:
            print(f"groundstation logs replay: --set {item!r} is not KEY=VALUE", file=sys.stderr)
            return 2
        changes[key] = value
    try:
        r = replay(args.file, args.tau, changes, disturbance=args.disturbance)
    except LogError as exc:
        print(f"groundstation logs replay: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(r))
    else:
        print(
            f"{r['file']}: {r['ticks']} ticks replayed (tau {r['tau_s']} s, changed "
            f"{r['changed'] or 'nothing'}): {r['identical']} identical, {r['differing']} "
            f"differ, largest difference {r['largest_difference']} of an input's range"
            + (
                f"; the recorded disturbance on {r['ticks_with_disturbance']} ticks"
                if r["ticks_with_disturbance"]
                else ""
            )
        )
        for k, n in r["status_changes"].items():  # type: ignore[attr-defined]
            print(f"  {k}: {n}")
    return 0


def _logs_recover(args: argparse.Namespace) -> int:
    from pathlib import Path

    from logs.reader import LogError, recover

    out = args.output or str(Path(args.file).with_suffix(".recovered.mcap"))
    try:
        r = recover(args.file, out)
    except LogError as exc:
        print(f"groundstation logs recover: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(r))
    return 0


def _watch(args: argparse.Namespace) -> int:
    import asyncio

    from groundstation.fly import watch

    try:
        return asyncio.run(watch(args.key, args.connect, args.duration, args.json))
    except KeyboardInterrupt:
        return 130


def _inputs(args: argparse.Namespace) -> int:
    import asyncio

    from groundstation.inputs import run_inputs

    try:
        return asyncio.run(
            run_inputs(
                args.uri,
                vehicle=args.vehicle,
                duration_s=args.duration,
                rate_hz=args.rate,
                as_json=args.json,
                estimate=args.estimate,
            )
        )
    except KeyboardInterrupt:
        return 130


def _sitl(args: argparse.Namespace) -> int:
    import asyncio

    from drivers.errors import DriverError
    from drivers.mavlink.codec import load_key
    from drivers.mavlink.transport import parse_endpoint
    from drivers.mavlink.vehicle import SitlConfig
    from groundstation.emulate import make_sitl, serve_sitl
    from groundstation.worlds import WorldFileError

    try:
        parse_endpoint(args.listen)
        key = load_key(args.key) if args.key else None
        core, world = make_sitl(
            args.world,
            args.model,
            args.start,
            seed=args.seed,
            config=SitlConfig(system_id=args.sysid, ready_s=args.ready_s),
        )
    except (WorldFileError, DriverError, ValueError) as exc:
        print(f"groundstation sitl: {exc}", file=sys.stderr)
        return 2
    return asyncio.run(serve_sitl(core, world, args.listen, key, args.speedup))


def _link(args: argparse.Namespace) -> int:
    import asyncio

    from groundstation.link import run_link

    try:
        return asyncio.run(
            run_link(args.uri, takeoff=args.takeoff, hover_s=args.hover_s, as_json=args.json)
        )
    except KeyboardInterrupt:
        return 130


def _vehicle_or_sitl(args: argparse.Namespace, command: str) -> dict[str, object] | None:
    """Where to fly (the keywords of groundstation.arducopter.on_vehicle): --vehicle's URI,
    or --arducopter's binary and its parameter defaults; None after printing what is
    missing."""
    from pathlib import Path

    from groundstation.arducopter import defaults_for, find_arducopter

    where: dict[str, object] = {
        "speed_m_s": args.speed,
        "time_constant_s": args.time_constant,
        "delay_s": args.delay,
    }
    if args.vehicle is not None:
        return {**where, "uri": args.vehicle}
    binary = Path(args.arducopter) if args.arducopter else find_arducopter()
    if args.arducopter is None or binary is None:
        print(
            f"groundstation {command}: name a vehicle (--vehicle URI) or ArduCopter SITL "
            "(--arducopter [BINARY], or set ARDUCOPTER)",
            file=sys.stderr,
        )
        return None
    defaults = Path(args.defaults) if args.defaults else defaults_for(binary)
    return {**where, "binary": binary, "defaults": defaults}


def _trial(args: argparse.Namespace) -> int:
    import asyncio

    from drivers.errors import DriverError
    from groundstation.arducopter import Trial, format_report, run_trial
    from groundstation.worlds import WorldFileError, load_world

    where = _vehicle_or_sitl(args, "trial")
    if where is None:
        return 2
    try:
        world = load_world(args.world)
        trial = Trial(
            args.world,
            args.operator,
            args.tau,
            args.clearance,
            args.duration,
            args.altitude,
            args.seed,
            not (args.unfiltered or args.ac_avoid),
            args.ac_avoid,
        )
        report = asyncio.run(
            run_trial(
                trial,
                world,
                **where,  # type: ignore[arg-type]
                progress=_say("trial"),
                origin_deg=args.origin,
            )
        )
    except (WorldFileError, DriverError, ValueError, RuntimeError) as exc:
        print(f"groundstation trial: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    print(json.dumps(report) if args.json else format_report(report))
    if report["ended_early"]:
        print(
            f"groundstation trial: the failsafe ended the flight after {report['flown_s']:.1f} "
            f"of {report['duration_s']:g} s ({report['ended_early']}): not a trial flown",
            file=sys.stderr,
        )
    return 1 if report["breached"] or report["ended_early"] else 0


def _latlon(text: str) -> tuple[float, float]:
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON in degrees, got {text!r}") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise argparse.ArgumentTypeError(f"{text!r} is not a latitude and longitude")
    return lat, lon


def _say(command: str) -> Callable[[str], None]:
    """A progress line on stderr (stdout keeps the report, for --json)."""
    return lambda line: print(f"groundstation {command}: {line}", file=sys.stderr, flush=True)


def _identify(args: argparse.Namespace) -> int:
    import asyncio

    from drivers.errors import DriverError
    from estimation.identify import IdentificationError
    from groundstation.arducopter import identify_vehicle, on_vehicle

    where = _vehicle_or_sitl(args, "identify")
    if where is None:
        return 2

    async def job(uri: str) -> object:
        return (await identify_vehicle(uri))[0]

    try:
        flown, fit = asyncio.run(on_vehicle(job, **where))  # type: ignore[arg-type]
    except (IdentificationError, DriverError, ValueError, RuntimeError) as exc:
        print(f"groundstation identify: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    import dataclasses

    report = {"vehicle": flown, **dataclasses.asdict(fit)}  # type: ignore[call-overload]
    report["uri_keys"] = (
        f"time_constant={fit.time_constant_s:.3g}&accel={fit.max_accel_m_s2:.3g}"  # type: ignore[attr-defined]
        f"&delay={fit.delay_s:.3g}"  # type: ignore[attr-defined]
    )
    if args.json:
        print(json.dumps(report))
    else:
        print(
            f"{flown}: time constant {report['time_constant_s']:.3f} s, acceleration limit "
            f"{report['max_accel_m_s2']:.2f} m/s², command delay {report['delay_s']:.3f} s; "
            f"residual {report['rms_m_s']:.3f} m/s RMS ({100 * report['explained']:.2f} % "
            f"explained, {report['samples']} samples). Profile: ?{report['uri_keys']}"
        )
    return 0


def _xy(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be X,Y in metres, got {text!r}") from None
    return x, y


def _xyz(text: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be X,Y,Z in metres, got {text!r}") from None
    return x, y, z


def _port(text: str) -> int:
    value = int(text)
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port in 0-65535 (0: any free), got {text}")
    return value


def _count(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text}")
    return value


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None


def _positive(text: str) -> float:
    """A duration: a finite number of seconds > 0."""
    value = _number(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds > 0, got {text}")
    return value


def _positive_speed(text: str) -> float:
    value = _number(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def _non_negative_seconds(text: str) -> float:
    value = _number(text)
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds >= 0, got {text}")
    return value


def _factor(text: str) -> float:
    """A ratio (--speedup): a finite number > 0."""
    value = _number(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite factor > 0, got {text}")
    return value


def _system_id(text: str) -> int:
    """A MAVLink system id: 1-255 (0 is the broadcast address)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"must be a MAVLink system id in 1-255, got {text}")
    return value


def _add_vehicle(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--vehicle",
        choices=("ardrone", "velocity"),
        default="ardrone",
        help="the AR.Drone flown by attitude (default) or a vehicle flown by velocity setpoints",
    )


def _add_estimate(parser: argparse.ArgumentParser) -> None:
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--raw-pose",
        dest="estimate",
        action="store_false",
        help="feed the filter the newest pose sample itself (noisy, late) instead of the state "
        "estimator's estimate, which `fly` flies (the default)",
    )
    group.add_argument(
        "--estimate",
        dest="estimate",
        action="store_true",
        help="feed the filter the state estimator's estimate (estimation.KinematicEstimator: "
        "the pose samples fused and predicted to the tick, told each command's acceleration "
        "where the model predicts it: the AR.Drone's), as `fly` does: the default",
    )
    group.add_argument(
        "--estimate-commands",
        dest="estimate",
        action="store_const",
        const="commands",
        help="the same as --estimate (EstimatorConfig.use_commands, the default since "
        "2026-12-20; see the README)",
    )
    group.add_argument(
        "--estimate-kinematic",
        dest="estimate",
        action="store_const",
        const="kinematic",
        help="the estimate of an estimator not told the commands (the random walk follows "
        "every manoeuvre; the default until 2026-12-20), its disturbance observer's low-pass "
        "1 s",
    )
    parser.set_defaults(estimate=True)
    parser.add_argument(
        "--disturbance",
        dest="disturbance",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the AR.Drone's filter predicts with the part of the model's error that tightens "
        "its constraints, as the disturbance observer measures it from the estimate "
        "(estimation.disturbance; `fly`: disturbance = false turns it off); on by default; "
        "--no-disturbance: the model alone, the thesis (README: The model's error)",
    )


def _add_vehicle_and_tau(parser: argparse.ArgumentParser) -> None:
    """--vehicle and --tau, the same for scenario and campaign."""
    _add_vehicle(parser)
    parser.add_argument(
        "--tau",
        type=_positive,
        default=None,
        help="horizon in seconds (default 1.25, the thesis's; the velocity vehicle's best "
        "with --filter best: 1.0)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="groundstation",
        description="Ground station for manually flown drones with predictive collision avoidance.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    bench = sub.add_parser(
        "bench", help="time the safety filter and compare its solver with generic QP solvers"
    )
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.add_argument("--quick", action="store_true", help="fewer calls and flights")
    bench.add_argument("--seed", type=int, default=0, help="seed for the random cases")
    bench.set_defaults(func=_bench)

    from groundstation.campaign import FILTERS as CAMPAIGN_FILTERS
    from groundstation.scenarios import FILTERS, SCENARIOS

    scen = sub.add_parser("scenario", help="fly one of the thesis's scenarios in simulation")
    scen.add_argument("name", choices=sorted(SCENARIOS), help="which scenario")
    _add_vehicle_and_tau(scen)
    scen.add_argument(
        "--filter",
        choices=FILTERS,
        default="best",
        help="best (default), thesis (faithful), stop-slide (velocity vehicle), none",
    )
    scen.add_argument(
        "--seed",
        type=int,
        default=None,
        help="fly with a plant off by up to 30 %% and the campaign's noise, latency, dropouts "
        "and gusts, drawn from this seed (default: the exact model, no disturbances)",
    )
    _add_estimate(scen)
    scen.add_argument("--replay", default=None, help="the replay scenario's input (CSV)")
    scen.add_argument("--record", default=None, help="write the operator's input here (CSV)")
    scen.add_argument("--start", type=_xyz, default=None, help="start X,Y,Z (m)")
    scen.add_argument("--plot", default=None, help="write a figure here (.png; needs matplotlib)")
    scen.add_argument("--log", default=None, metavar="FILE", help="write the flight as an MCAP log")
    scen.add_argument(
        "--world",
        help="a shipped world's name, a .toml world file or an "
        ".obj/.stl/.ply mesh (default: the scenario's lab)",
    )
    scen.add_argument("--json", action="store_true", help="print one JSON object")
    scen.set_defaults(func=_scenario)

    tau = sub.add_parser("tau-study", help="the time-horizon study of section 4.7 (Fig. 4.7)")
    _add_vehicle(tau)
    tau.add_argument(
        "--world",
        help="a shipped world's name, a .toml world file or a mesh (default: the lab without "
        "the bump and the post)",
    )
    tau.add_argument("--plot", default=None, help="write the figure here (.png)")
    tau.add_argument("--json", action="store_true", help="print one JSON object")
    tau.set_defaults(func=_tau_study)

    camp = sub.add_parser("campaign", help="many randomized adversarial flights")
    camp.add_argument("--world", default="lab", help="a shipped world, a .toml or a mesh file")
    camp.add_argument("--runs", type=_count, default=100, help="number of flights")
    camp.add_argument("--seed", type=int, default=0, help="seed of the whole campaign")
    camp.add_argument("--jobs", type=_count, default=None, help="processes (default: cores)")
    camp.add_argument(
        "--filter",
        choices=(*CAMPAIGN_FILTERS, "all"),
        default="best",
        help="best (default), thesis (faithful), stop-slide (ArduPilot's AC_Avoid; velocity "
        "vehicle only), none, or all of them on the same seeds",
    )
    _add_vehicle_and_tau(camp)
    from avoidance.policy import UNCLEARED_CHOICES

    camp.add_argument(
        "--on-uncleared",
        choices=UNCLEARED_CHOICES,
        default="brake",
        help="what the command policy sends when the filter could not clear a path: brake "
        "(default: the least-violating input), hover, or last (the last cleared input)",
    )
    from groundstation.cluster import ENGINE_HELP

    camp.add_argument(
        "--cluster",
        default=None,
        metavar="ADDRESS",
        help=f"fly on Ray: {ENGINE_HELP} (pip install '.[cluster]'; default: local processes)",
    )
    camp.add_argument(
        "--sweep",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="fly every combination on the same seeds: tau=S,... speed=M_S,... (the top speed "
        "at full stick) mismatch=F,... (the plant's gains off by up to +-F) gust=M_S2,... (the "
        "gusts' standard deviation drawn up to that) delay=S,... (the velocity vehicle follows "
        "each command that late, and its model knows it) latency=S,... (the vehicle follows each "
        "command that much later again, unknown to the filter); repeatable",
    )
    _add_estimate(camp)
    camp.add_argument(
        "--shaping",
        choices=("clip", "arducopter"),
        default="clip",
        help="how the velocity vehicle, plant and model alike, shares out its acceleration "
        "limit: clip (default: the whole correction scaled to it) or arducopter (as "
        "ArduCopter's position controller, the default for mavlink: vehicles)",
    )
    camp.add_argument(
        "--loop",
        choices=("closed", "fly"),
        default="closed",
        help="the loop that flies each run: closed (default: groundstation.closedloop) or fly "
        "(`groundstation fly`'s own loop over sim://, in simulated time: the same flights, "
        "the same report, about 1.6 times as slow)",
    )
    camp.add_argument(
        "--log-dir",
        default=None,
        metavar="DIR",
        help="write an MCAP log of every run that collided (the deepest 20 of each case) and of "
        "the one that came nearest, into DIR (flown again in this process after the campaign)",
    )
    camp.add_argument("--json", action="store_true", help="print one JSON object")
    camp.add_argument("--quiet", action="store_true", help="no progress bar")
    camp.set_defaults(func=_campaign)

    emu = sub.add_parser("emulate", help="run a pretend vehicle or mocap on local sockets")
    emu_sub = emu.add_subparsers(dest="vehicle", required=True, metavar="VEHICLE")
    ard = emu_sub.add_parser("ardrone", help="an AR.Drone 2.0 (AT commands and navdata on UDP)")
    ard.add_argument("--host", default="127.0.0.1", help="address to listen on")
    ard.add_argument("--at-port", type=_port, default=5556, help="AT command port (0: any)")
    ard.add_argument("--navdata-port", type=_port, default=5554, help="navdata port (0: any)")
    ard.add_argument("--world", default="lab", help="a shipped world, a .toml or a mesh file")
    ard.add_argument("--start", type=_xy, default=None, help="X,Y on the floor (default: centre)")
    ard.add_argument("--seed", type=int, default=0, help="seed of the simulated vehicle")
    ard.add_argument(
        "--natnet",
        type=_port,
        default=None,
        metavar="PORT",
        help="also serve the drone's pose as OptiTrack NatNet on this command port (0: any), "
        "as the mocap room of the thesis would",
    )
    ard.set_defaults(func=_emulate)

    nat = emu_sub.add_parser(
        "natnet", help="an OptiTrack NatNet server (Motive) streaming a body's pose on UDP"
    )
    nat.add_argument("--host", default="127.0.0.1", help="address to serve on")
    nat.add_argument("--port", type=_port, default=1510, help="command port (0: any)")
    nat.add_argument("--data-port", type=_port, default=1511, help="multicast data port")
    nat.add_argument(
        "--multicast",
        default="239.255.42.99",
        help="group to stream frames to, or 'off' for unicast to each connected client",
    )
    nat.add_argument("--version", default="3.0", help="NatNet stream version, 2.5 to 4.1")
    nat.add_argument("--rate", type=_positive, default=120.0, help="frames a second")
    nat.add_argument("--body-id", type=int, default=1, help="the rigid body's id")
    nat.add_argument("--body-name", default="Drone", help="the rigid body's name")
    nat.add_argument("--world", default="lab", help="the world whose centre the body circles")
    nat.add_argument("--start", type=_xy, default=None, help="X,Y of the circle's centre")
    nat.add_argument(
        "--replay",
        default=None,
        metavar="FILE",
        help="stream captured frames instead (uint32-LE length, then the datagram, each)",
    )
    nat.set_defaults(func=_emulate_natnet)
    pose = emu_sub.add_parser(
        "pose", help="stream a body's pose in the UDP pose format to udp:// or zenoh://"
    )
    pose.add_argument("--to", required=True, help="udp://HOST:PORT or zenoh://KEY_EXPR")
    pose.add_argument("--rate", type=_positive, default=100.0, help="poses a second")
    pose.add_argument("--json", action="store_true", help="JSON lines instead of binary")
    pose.add_argument("--world", default="lab", help="the world whose centre the body circles")
    pose.add_argument("--start", type=_xy, default=None, help="X,Y of the circle's centre")
    pose.set_defaults(func=_emulate_pose)

    fl = sub.add_parser(
        "fly",
        help="the live ground station: gamepad and pose in, the command filtered, the vehicle "
        "flown (no arguments: the simulated AR.Drone in the lab)",
    )
    fl.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help="a TOML file with [fly] (every flag's key) and [gamepad] tables",
    )
    fl.add_argument(
        "--vehicle",
        default=None,
        help="sim://WORLD[?...], ardrone://HOST, mavlink:LINK (default sim://lab)",
    )
    fl.add_argument(
        "--pose",
        default=None,
        help="natnet://..., udp://..., zenoh://... (default: the vehicle's own)",
    )
    fl.add_argument(
        "--input",
        default=None,
        help="gamepad://0, script://wander, virtual://wander (default: a pad if one "
        "is plugged in, else script://wander)",
    )
    fl.add_argument("--world", default=None, help="a shipped world, a .toml or a mesh file")
    fl.add_argument("--tau", type=_positive, default=None, help="horizon, seconds")
    fl.add_argument("--filter", default=None, choices=("best", "thesis", "none"))
    fl.add_argument("--rate", type=_positive, default=None, help="control rate, Hz (50)")
    fl.add_argument(
        "--tick",
        choices=("clock", "pose"),
        default=None,
        help="clock (default): tick on a fixed schedule; pose: tick as each pose arrives "
        "near the schedule (the least added latency; a period late on the clock if none comes)",
    )
    fl.add_argument(
        "--duration",
        type=_positive,
        default=None,
        help="seconds of flight (default: 20 for a script, until landed for a pad)",
    )
    fl.add_argument(
        "--takeoff",
        default=None,
        choices=("auto", "button"),
        help="take off when ready (auto) or on the pad's take-off button",
    )
    fl.add_argument(
        "--zenoh",
        default=None,
        metavar="PREFIX",
        help="the key prefix to publish on (gs/vehicle), or 'off'",
    )
    fl.add_argument(
        "--log",
        default=None,
        metavar="DIR",
        help="the folder of the flight's MCAP log (flight-logs/), or 'off'",
    )
    fl.add_argument(
        "--live",
        nargs="?",
        const="127.0.0.1:8765",
        default=None,
        metavar="[HOST:]PORT",
        help="serve the log's channels live to Foxglove (its WebSocket protocol) on HOST:PORT "
        "(default 127.0.0.1:8765; 0: any free port), or 'off'",
    )
    fl.add_argument("--json", action="store_true", help="events and the summary as JSON lines")
    fl.set_defaults(func=_fly)

    lg = sub.add_parser("logs", help="look at a flight's MCAP log")
    lg_sub = lg.add_subparsers(dest="logs_command", required=True, metavar="COMMAND")
    li = lg_sub.add_parser("info", help="duration, channels, vehicle, world, safety summary")
    li.add_argument("file")
    li.add_argument("--json", action="store_true")
    li.set_defaults(func=_logs_info)
    le = lg_sub.add_parser("export", help="tables a spreadsheet or pandas loads")
    le.add_argument("file")
    le.add_argument("--format", choices=("csv",), default="csv")
    le.add_argument("--channel", action="append", default=None, help="a topic (repeatable)")
    le.add_argument("-o", "--output", default=None, help="folder (default: FILE without .mcap)")
    le.set_defaults(func=_logs_export)
    lp = lg_sub.add_parser("plot", help="figures of the flight (matplotlib)")
    lp.add_argument("file")
    lp.add_argument("-o", "--output", default=None, help="PNG (default: FILE-KIND.png)")
    lp.add_argument(
        "--kind", choices=("overview", "inputs", "position", "clearance"), default="overview"
    )
    lp.set_defaults(func=_logs_plot)
    lrp = lg_sub.add_parser("replay", help="the log's ticks through the filter, changed or not")
    lrp.add_argument("file")
    lrp.add_argument("--tau", type=_positive, default=None, help="another horizon, seconds")
    lrp.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="another filter setting (avoidance.FilterConfig's fields)",
    )
    lrp.add_argument(
        "--no-disturbance",
        dest="disturbance",
        action="store_false",
        help="predict with the model alone, not the disturbance the flight recorded",
    )
    lrp.add_argument("--json", action="store_true")
    lrp.set_defaults(func=_logs_replay)
    lr = lg_sub.add_parser("recover", help="rebuild a truncated log into a complete one")
    lr.add_argument("file")
    lr.add_argument("-o", "--output", default=None, help="default: FILE.recovered.mcap")
    lr.set_defaults(func=_logs_recover)

    watch = sub.add_parser("watch", help="show what a flying ground station publishes on zenoh")
    watch.add_argument("--key", default="gs/vehicle", help="the prefix it publishes on")
    watch.add_argument("--connect", default=None, help="tcp/HOST:PORT of its machine")
    watch.add_argument("--duration", type=_positive, default=None, help="seconds (default: ^C)")
    watch.add_argument("--json", action="store_true", help="JSON lines")
    watch.set_defaults(func=_watch)

    inp = sub.add_parser(
        "inputs", help="open a gamepad, a scripted operator or a pose source and print it"
    )
    inp.add_argument(
        "uri",
        help="gamepad://0, gamepad://NAME, script://wander, natnet://HOST?body=1, "
        "udp://[HOST:]PORT, zenoh://KEY, vehicle:// (with --vehicle)",
    )
    inp.add_argument("--vehicle", default=None, help="the vehicle whose pose vehicle:// reads")
    inp.add_argument("--duration", type=_positive, default=None, help="seconds (default: ^C)")
    inp.add_argument("--rate", type=_positive, default=10.0, help="lines a second")
    inp.add_argument("--json", action="store_true", help="JSON lines")
    inp.add_argument(
        "--estimate",
        action="store_true",
        help="a pose source's poses through the state estimator too: its estimate, spread "
        "and age (with --vehicle, the vehicle's velocity fused as well)",
    )
    inp.set_defaults(func=_inputs)

    sitl = sub.add_parser("sitl", help="run an ArduCopter-like MAVLink vehicle for SITL tests")
    sitl.add_argument(
        "--listen",
        default="tcp:127.0.0.1:5760",
        help="tcp:HOST:PORT (a server, as ArduPilot's SITL), udpout:HOST:PORT or udpin:HOST:PORT",
    )
    sitl.add_argument(
        "--model",
        choices=("velocity", "ardrone"),
        default="velocity",
        help="the plant: a velocity-loop copter, or the AR.Drone model",
    )
    sitl.add_argument("--world", default="lab", help="a shipped world, a .toml or a mesh file")
    sitl.add_argument("--start", type=_xy, default=None, help="X,Y on the floor (default: centre)")
    sitl.add_argument(
        "--speedup", type=_factor, default=1.0, help="simulated seconds per second of wall time"
    )
    sitl.add_argument(
        "--key", default=None, help="signing key file (64 hex digits or a passphrase)"
    )
    sitl.add_argument(
        "--sysid", type=_system_id, default=1, help="the vehicle's MAVLink system id (1-255)"
    )
    sitl.add_argument(
        "--ready-s",
        type=_non_negative_seconds,
        default=1.0,
        help="seconds until the position estimate and GPS fix are ready",
    )
    sitl.add_argument("--seed", type=int, default=0, help="seed of the simulated vehicle")
    sitl.set_defaults(func=_sitl)

    tri = sub.add_parser(
        "trial",
        help="fly a scripted operator through the filter on a vehicle or ArduCopter SITL",
        description="Take off, fly a scripted operator through the filter in a (virtual) "
        "world, land, and report how deep the vehicle went into the clearance, whether it "
        "breached, its top speed and how often it hovered. Exit status 1 on a breach.",
    )
    _vehicle_arguments(tri)
    tri.add_argument("--world", default="apex-30", help="a shipped world, a .toml or a mesh")
    tri.add_argument(
        "--operator", choices=("forward", "diagonal", "adversarial"), default="forward"
    )
    tri.add_argument("--tau", type=_positive, default=1.25, help="the filter's horizon, s")
    tri.add_argument(
        "--clearance", type=_positive_speed, default=1.0, help="radius + margin kept, m"
    )
    tri.add_argument("--duration", type=_positive, default=30.0, help="seconds of flight")
    tri.add_argument("--altitude", type=_positive_speed, default=3.0, help="take-off height, m")
    tri.add_argument("--seed", type=int, default=0, help="the adversarial operator's seed")
    avoid = tri.add_mutually_exclusive_group()
    avoid.add_argument("--unfiltered", action="store_true", help="fly without the filter")
    avoid.add_argument(
        "--ac-avoid",
        action="store_true",
        help="fly ArduPilot's own avoidance instead of the filter, to compare: the world "
        "(apex-30 or square-20) uploaded as the vehicle's fence, FENCE_MARGIN the clearance, "
        "the operator's stick as RC override in LOITER",
    )
    tri.add_argument(
        "--origin",
        type=_latlon,
        default=None,
        help="LAT,LON: the vehicle's EKF origin, where --ac-avoid's fence is put on the map "
        "(default with --arducopter: the home it starts at); a southern latitude needs the = "
        "form, --origin=-35.36,149.17",
    )
    tri.add_argument("--json", action="store_true", help="print one JSON object")
    tri.set_defaults(func=_trial)

    ident = sub.add_parser(
        "identify",
        help="fit the velocity model to a vehicle's step responses",
        description="Take off, fly a sequence of velocity steps unfiltered (in open space: "
        "the filter is off), land, and fit the velocity model's time constant, acceleration "
        "limit and command delay to what the vehicle did; prints the profile's URI keys.",
    )
    _vehicle_arguments(ident)
    ident.add_argument("--json", action="store_true", help="print one JSON object")
    ident.set_defaults(func=_identify)

    link = sub.add_parser("link", help="connect to a vehicle, report it, optionally hover")
    link.add_argument(
        "uri", help="the vehicle, e.g. ardrone://192.168.1.1 or mavlink:tcp:127.0.0.1:5760"
    )
    link.add_argument("--takeoff", action="store_true", help="take off, hover, then land")
    link.add_argument("--hover-s", type=_positive, default=5.0, help="seconds to hover")
    link.add_argument("--json", action="store_true", help="one JSON object per line")
    link.set_defaults(func=_link)
    return parser


def _vehicle_arguments(p: argparse.ArgumentParser) -> None:
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--vehicle", default=None, help="a vehicle URI (mavlink:..., sim://...?model=velocity)"
    )
    where.add_argument(
        "--arducopter",
        nargs="?",
        const="",
        default=None,
        metavar="BINARY",
        help="start ArduCopter SITL (BINARY, or $ARDUCOPTER, or arducopter on PATH) and fly it",
    )
    p.add_argument(
        "--defaults", default=None, help="ArduCopter parameter defaults (default: copter.parm)"
    )
    p.add_argument(
        "--speed", type=_positive_speed, default=None, help="full-stick speed, m/s (profile)"
    )
    p.add_argument(
        "--time-constant",
        type=_positive,
        default=None,
        metavar="S",
        help="the velocity loop's time constant the filter's model assumes, s (profile)",
    )
    p.add_argument(
        "--delay",
        type=_non_negative_seconds,
        default=None,
        metavar="S",
        help="how long after a setpoint is sent the vehicle starts to follow it, as the "
        "filter's model assumes, s (profile; 0: at once, the default for --vehicle; 0.3 "
        "for --arducopter)",
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())

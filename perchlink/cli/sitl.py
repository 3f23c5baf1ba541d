"""perchlink sitl: the simulated aircraft on MAVLink 2 over UDP, for MAVProxy, QGroundControl or
your own pymavlink autopilot."""

from __future__ import annotations

import shlex
import signal
import sys
from pathlib import Path

from ._common import add_aircraft_arg, add_foxglove_arg, foxglove_arg, number

_positive = number(positive=True)


def register(sub) -> None:
    p = sub.add_parser(
        "sitl", help="run the aircraft as a MAVLink vehicle over UDP (software in the loop)",
        description="Simulate the aircraft in real time (or lockstep) as MAVLink 2 system 1 component 1: "
                    "telemetry to a ground station, morph and servo commands back (MAV_CMD_DO_SET_ACTUATOR, "
                    "MAV_CMD_DO_SET_SERVO), parameters, signing. Servo mapping, parameters and the lockstep "
                    "protocol: docs/sitl.md. Ctrl-C or SIGTERM ends it cleanly.")
    add_aircraft_arg(p)
    p.add_argument("--scenario", default=None, metavar="NAME|FILE",
                   help="fly a scenario: its start point, environment and timed commands (maneuver, steps, "
                        "ramps, doublets) on simulation time; an actuator a ground station commands is the "
                        "ground station's from then on (default: cruise, nothing commanded)")
    p.add_argument("--start-only", action="store_true",
                   help="take only the scenario's start point and environment, not its timed commands")
    p.add_argument("--rerun", action="store_true",
                   help="stream the run live to a rerun viewer (no display: save NAME.rrd here, or to "
                        "$PERCHLINK_RERUN_SAVE, and say where)")
    p.add_argument("--out", action="append", default=None, metavar="LINK",
                   help="ground-station link, udpout:HOST:PORT or udpin:HOST:PORT; repeat for several "
                        "(default udpout:127.0.0.1:14550; with --ardupilot: none, and a link given is "
                        "perchlink's telemetry of the physics beside ArduPlane's, as MAVLink system --sysid)")
    p.add_argument("--offboard", default=None, metavar="LINK",
                   help="offboard-autopilot link (HIGHRES_IMU, HIL_ACTUATOR_CONTROLS), e.g. udpin:127.0.0.1:14540 "
                        "(default: none, or that address with --lockstep)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--speedup", type=_positive, default=1.0, metavar="K", help="run K times faster than real time")
    g.add_argument("--lockstep", action="store_true",
                   help="advance only when the offboard client sends HIL_ACTUATOR_CONTROLS (reproducible runs)")
    p.add_argument("--lock-steps", type=int, default=1, metavar="N", help="physics steps per lockstep frame")
    p.add_argument("--log", default=None, metavar="MCAP", help="record the run (truth, sensors, MAVLink) to MCAP")
    add_foxglove_arg(p)
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="require MAVLink 2 signing; FILE holds a passphrase (key = sha256, as MAVProxy's "
                        "'signing key') or 64 hex characters")
    p.add_argument("--duration", type=_positive, default=None, metavar="S", help="stop after S simulated seconds")
    p.add_argument("--rate", type=_positive, default=250.0, metavar="HZ", help="physics rate (default 250)")
    p.add_argument("--noise", action="store_true", help="typical sensor noise and bias on the telemetry")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    a = p.add_argument_group("ArduPilot (a real ArduPlane SITL flies the model through its JSON backend; "
                             "docs/sitl.md)")
    a.add_argument("--ardupilot", nargs="?", const="127.0.0.1:9002", default=None, metavar="HOST:PORT",
                   help="be the physics of ArduPilot's SITL (--model JSON:127.0.0.1): answer its servo packets on "
                        "UDP HOST:PORT (default 127.0.0.1:9002) in lockstep; roll and yaw are held")
    a.add_argument("--servo-map", default=None, metavar="FILE",
                   help="ArduPilot output channel -> actuator map ([[ardupilot.servo]] TOML; default: the aircraft "
                        "file's [ardupilot] table, else a shipped aircraft's sim/ardupilot/<name>_servos.toml "
                        "(ARES-C: V-tail on 2 and 4), else elevator 2, throttle 3, morph 9-11)")
    a.add_argument("--sysid", type=int, default=None, metavar="N",
                   help="MAVLink system id of perchlink's telemetry with --ardupilot --out (default 2; ArduPlane "
                        "is 1); it only observes: commands go to ArduPlane")
    a.add_argument("--start-free", action="store_true",
                   help="no air-start hold: the servo outputs drive the model from the first frame")
    a.add_argument("--print-commands", action="store_true",
                   help="print the two command lines that start both sides (this one and ArduPlane) and exit")
    a.add_argument("--write-parm", default=None, metavar="FILE",
                   help="write an ArduPlane parameter file for this aircraft and servo map (airspeeds and trim "
                        "throttle from perchlink's trim) and exit")
    p.set_defaults(func=run)


def _ardupilot_only_misuse(args) -> str | None:
    if args.ardupilot is None:
        for flag, v in (("--servo-map", args.servo_map), ("--start-free", args.start_free), ("--sysid", args.sysid),
                        ("--print-commands", args.print_commands), ("--write-parm", args.write_parm)):
            if v:
                return f"{flag} needs --ardupilot"
        return None
    if args.sysid is not None and not 1 <= args.sysid <= 255:
        return f"--sysid {args.sysid}: a MAVLink system id is 1..255"
    for flag, v in (("--lockstep", args.lockstep), ("--offboard", args.offboard),
                    ("--signing-key", args.signing_key), ("--noise", args.noise), ("--rerun", args.rerun),
                    ("--speedup", args.speedup != 1.0), ("--rate", args.rate != 250.0)):
        if v:
            return (f"{flag} is not used with --ardupilot (ArduPlane is the vehicle and sets the pace and the "
                    "frame rate: its --speedup and SIM_RATE_HZ)")
    return None


def run_ardupilot(args) -> int:
    from ..dynamics import load_model
    from ..sitl import ardupilot as ap

    host, port = ap.parse_host_port(args.ardupilot)
    model = load_model(args.aircraft, progress=True)
    if args.print_commands or args.write_parm:
        from ..sitl.server import initial_point

        tp, alt, _ = initial_point(model, args.scenario)
        smap = ap.resolve_servo_map(model.aircraft, args.servo_map)
        if args.write_parm:
            text = ap.format_parm(ap.arduplane_params(model, tp, alt, smap),
                                  f"ArduPlane parameters for {model.aircraft.name} on perchlink's JSON physics\n"
                                  f"written by perchlink sitl --ardupilot --write-parm ({Path(smap.source).name})")
            Path(args.write_parm).write_text(text)
            print(f"perchlink sitl: wrote {args.write_parm}")
        if args.print_commands:
            print(ardupilot_commands(args, host, port))
        return 0
    backend = ap.JsonBackend(model, scenario=args.scenario, host=host, port=port, servo_map=args.servo_map,
                             start_free=args.start_free, log=args.log, mavlink=args.out,
                             mavlink_system=args.sysid if args.sysid is not None else ap.MAVLINK_SYSTEM)
    return _run_until_signal(backend, args.duration,
                             f"perchlink sitl: waiting for ArduPilot's servo packets on udp {host}:"
                             f"{backend.address[1]} (start ArduPlane with --model JSON:127.0.0.1; "
                             "--print-commands shows how)")


def ardupilot_commands(args, host: str, port: int) -> str:
    """The two command lines (physics first, then ArduPlane) for this aircraft and map."""
    from ..sitl import ardupilot as ap
    from ..sitl.arduplane import ArduPlaneNotFound, find_arduplane

    me = ["perchlink", "sitl", "--ardupilot", f"{host}:{port}"]
    if args.aircraft:
        me += ["--aircraft", args.aircraft]
    if args.scenario:
        me += ["--scenario", args.scenario]
    if args.servo_map:
        me += ["--servo-map", args.servo_map]
    if args.start_free:
        me.append("--start-free")
    for link in args.out or []:
        me += ["--out", link]
    if args.out and args.sysid is not None:
        me += ["--sysid", str(args.sysid)]
    me += ["--log", args.log or "ardupilot_run.mcap"]
    try:
        binary = str(find_arduplane())
        plane_parm = Path(binary).with_name("plane.parm")
        plane = str(plane_parm) if plane_parm.is_file() else "ARDUPILOT/Tools/autotest/models/plane.parm"
    except ArduPlaneNotFound:
        binary, plane = "ARDUPILOT/build/sitl/bin/arduplane", "ARDUPILOT/Tools/autotest/models/plane.parm"
    parm = args.write_parm or str(ap.SHIPPED_DIR / "ares_c.parm")
    if (port - ap.DEFAULT_PORT) % 10 or port < ap.DEFAULT_PORT:
        inst = f"0   # ArduPilot sends to 9002 + 10 * instance: port {port} needs a proxy"
    else:
        inst = str((port - ap.DEFAULT_PORT) // 10)
    apc = [binary, "-w", "--model", f"JSON:{host}", "--speedup", "1", f"-I{inst.split()[0]}", "--home",
           "47.397742,8.545594,0,0", "--defaults", f"{plane},{parm}"]
    note = "" if inst.isdigit() else f"\n# {inst.split('#', 1)[1].strip()}"
    return ("# 1. the physics (perchlink), first:\n" + shlex.join(me) + "\n"
            "# 2. the autopilot (ArduPlane SITL), in another terminal; MAVLink for ground stations on tcp:127.0.0.1:"
            f"{5760 + 10 * int(inst.split()[0])} (e.g. mavproxy.py --master tcp:127.0.0.1:5760):" + note + "\n"
            + shlex.join(apc) + "\n"
            "# home heading 0: the model flies north (roll and yaw are held)")


def run(args) -> int:
    from ..errors import InputError

    misuse = _ardupilot_only_misuse(args)
    if misuse:
        raise InputError(misuse)
    foxglove_arg(args)
    if args.ardupilot is not None:
        return run_ardupilot(args)
    from ..dynamics import load_model
    from ..sitl import SitlServer, load_signing_key

    if args.lock_steps < 1:
        raise InputError(f"--lock-steps must be at least 1, got {args.lock_steps}")
    key = load_signing_key(args.signing_key) if args.signing_key else None
    model = load_model(args.aircraft, progress=True)
    server = SitlServer(model, scenario=args.scenario, gcs=args.out or ["udpout:127.0.0.1:14550"],
                        offboard=args.offboard, rate_hz=args.rate, speedup=args.speedup, lockstep=args.lockstep,
                        lock_steps=args.lock_steps, log=args.log, signing_key=key, noise=args.noise or None,
                        seed=args.seed, play=bool(args.scenario) and not args.start_only,
                        rerun=True if args.rerun else None)

    return _run_until_signal(server, args.duration)


def _run_until_signal(loop, duration, waiting: str | None = None) -> int:
    """Run a SitlServer or JsonBackend in the foreground until its end, SIGINT or SIGTERM; close it and
    print its summary."""
    def on_signal(signum, frame):
        loop.stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(loop.describe(), flush=True)
        if waiting:
            print(waiting, flush=True)
        stats = loop.run(duration)
    finally:
        loop.close()
        for s, h in old.items():
            signal.signal(s, h)
    print(f"perchlink sitl: stopped: {stats.summary()}", flush=True)
    if stats.halted:
        print(f"perchlink sitl: the physics stopped early: {stats.halted}", file=sys.stderr)
    return 0

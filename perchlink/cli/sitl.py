"""perchlink sitl: the simulated aircraft on MAVLink 2 over UDP, for MAVProxy, QGroundControl or
your own pymavlink autopilot."""

from __future__ import annotations

import signal
import sys

from ._common import add_aircraft_arg, number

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
                        "(default udpout:127.0.0.1:14550)")
    p.add_argument("--offboard", default=None, metavar="LINK",
                   help="offboard-autopilot link (HIGHRES_IMU, HIL_ACTUATOR_CONTROLS), e.g. udpin:127.0.0.1:14540 "
                        "(default: none, or that address with --lockstep)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--speedup", type=_positive, default=1.0, metavar="K", help="run K times faster than real time")
    g.add_argument("--lockstep", action="store_true",
                   help="advance only when the offboard client sends HIL_ACTUATOR_CONTROLS (reproducible runs)")
    p.add_argument("--lock-steps", type=int, default=1, metavar="N", help="physics steps per lockstep frame")
    p.add_argument("--log", default=None, metavar="MCAP", help="record the run (truth, sensors, MAVLink) to MCAP")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="require MAVLink 2 signing; FILE holds a passphrase (key = sha256, as MAVProxy's "
                        "'signing key') or 64 hex characters")
    p.add_argument("--duration", type=_positive, default=None, metavar="S", help="stop after S simulated seconds")
    p.add_argument("--rate", type=_positive, default=250.0, metavar="HZ", help="physics rate (default 250)")
    p.add_argument("--noise", action="store_true", help="typical sensor noise and bias on the telemetry")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..dynamics import load_model
    from ..errors import InputError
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

    def on_signal(signum, frame):
        server.stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(server.describe(), flush=True)
        stats = server.run(args.duration)
    finally:
        server.close()
        for s, h in old.items():
            signal.signal(s, h)
    print(f"perchlink sitl: stopped: {stats.summary()}", flush=True)
    if stats.halted:
        print(f"perchlink sitl: the physics stopped early: {stats.halted}", file=sys.stderr)
    return 0

"""``sitl-mock`` command line."""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys

from .disturbance import GUST_MODELS, wind_from
from .link import LinkError, check_loopback
from .server import Config, MockAutopilot
from .params import DEFS, ParamError, Params


def _home(text: str) -> tuple[float, float, float]:
    try:
        parts = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON,ALT_AMSL, got {text!r}") from None
    if len(parts) == 2:
        parts.append(0.0)
    if len(parts) != 3 or not (-90 <= parts[0] <= 90 and -180 <= parts[1] <= 180):
        raise argparse.ArgumentTypeError(f"expected LAT,LON,ALT_AMSL in degrees/metres, got {text!r}")
    return parts[0], parts[1], parts[2]


def _prob(text: str) -> float:
    v = float(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError("a probability in [0, 1]")
    return v


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError("must be > 0")
    return v


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name.strip(), Params().check(name.strip(), value)
    except ParamError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


#: Legacy shortcuts and the PX4 parameter each one sets.
SHORTCUTS = {
    "max_speed_mps": "MPC_XY_VEL_MAX",
    "max_accel_mps2": "MPC_ACC_HOR",
    "cruise_speed_mps": "MPC_XY_CRUISE",
    "climb_rate_mps": "MPC_Z_V_AUTO_UP",
    "descent_rate_mps": "MPC_Z_V_AUTO_DN",
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sitl-mock",
        description="Mock PX4-like quadrotor autopilot speaking MAVLink 2 (mission and parameter protocols, "
        "commands, telemetry, PX4's jerk-limited auto-mode trajectory, optional time speed-up).",
    )
    p.add_argument("--connect", default="udpin:127.0.0.1:14550",
                   help="pymavlink connection string (default %(default)s; to reach a client listening "
                   "on 14540 use udpout:127.0.0.1:14540)")
    p.add_argument("--home", type=_home, default=(22.5960, 113.9930, 0.0), metavar="LAT,LON,ALT_AMSL",
                   help="home / start position, degrees and metres AMSL (default 22.5960,113.9930,0; write --home=-33.9,151.2,5 for a negative latitude)")
    p.add_argument("--speedup", type=_positive, default=1.0, help="simulated time runs X times faster (default 1)")
    p.add_argument("--loss", type=_prob, default=0.0, help="drop each packet, both directions, with probability P")
    p.add_argument("--duplicate", type=_prob, default=0.0, help="deliver each packet twice with probability P")
    p.add_argument("--seed", type=int, default=None, help="seed for --loss/--duplicate")
    p.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="set a PX4 parameter at start (repeatable; PX4's ranges apply), e.g. MPC_XY_VEL_MAX=20")
    for flag, name in SHORTCUTS.items():
        d = DEFS[name]
        p.add_argument("--" + flag.replace("_", "-"), type=_positive, default=None,
                       help=f"sets {name} (PX4 default {d.default:g} {d.unit}; clamped to [{d.min:g}, {d.max:g}])")
    w = p.add_argument_group("disturbances (seeded by --seed; 0 when not given)")
    w.add_argument("--wind-mps", default=None, metavar="S", help="steady wind speed, m/s (sets SIH_WIND_N/E)")
    w.add_argument("--wind-dir-deg", default=None, metavar="D",
                   help="direction the wind blows FROM, degrees from north, clockwise (default 0)")
    w.add_argument("--gust-mps", default=None, metavar="S",
                   help="gust standard deviation per horizontal axis, m/s (MOCK_GUST_SPD)")
    w.add_argument("--gust-model", default=None, metavar="NAME",
                   help=f"gust model: {' or '.join(GUST_MODELS)} (MOCK_GUST_MODEL; default gauss-markov)")
    w.add_argument("--gust-tau-s", default=None, metavar="T", help="Gauss-Markov gust correlation time, s (MOCK_GUST_TAU)")
    w.add_argument("--gps-noise-m", default=None, metavar="S",
                   help="standard deviation of the position estimate error per horizontal axis, m (MOCK_GPS_NOISE)")
    p.add_argument("--physics-step-s", type=_positive, default=0.02, help="simulated time step (s)")
    p.add_argument("--mission-timeout-s", type=_positive, default=5.0,
                   help="abandon an upload after this long (wall s) without progress")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow non-loopback addresses in --connect (loopback only by default)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    g.add_argument("-q", "--quiet", action="store_true", help="warnings only")
    return p


def _number(flag: str, text: str, lo: float = 0.0) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{flag}: not a number ({text!r})") from None
    if not math.isfinite(v) or v < lo:
        raise ValueError(f"{flag}: must be a finite number >= {lo:g} (got {text})")
    return v


def _disturbance_flags(args, params: Params) -> None:
    """Set the disturbance parameters from the flags; ValueError (one line) on bad input."""
    speed = _number("--wind-mps", args.wind_mps) if args.wind_mps is not None else None
    if args.wind_dir_deg is not None:
        d = _number("--wind-dir-deg", args.wind_dir_deg, lo=-math.inf)
    else:
        d = 0.0
    if speed is not None or args.wind_dir_deg is not None:
        n, e = wind_from(speed or 0.0, d)
        try:
            params.set("SIH_WIND_N", n)
            params.set("SIH_WIND_E", e)
        except ParamError as exc:
            raise ValueError(f"--wind-mps: {exc}") from None
    if args.gust_model is not None:
        if args.gust_model not in GUST_MODELS:
            raise ValueError(f"--gust-model: unknown model {args.gust_model!r} (expected {', '.join(GUST_MODELS)})")
        params.set("MOCK_GUST_MODEL", GUST_MODELS[args.gust_model])
    for flag, name in (("gust_mps", "MOCK_GUST_SPD"), ("gust_tau_s", "MOCK_GUST_TAU"), ("gps_noise_m", "MOCK_GPS_NOISE")):
        text = getattr(args, flag)
        if text is not None:
            opt = "--" + flag.replace("_", "-")
            try:
                params.set(name, _number(opt, text))
            except ParamError as exc:
                raise ValueError(f"{opt}: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, stream=sys.stderr,
                        format="%(asctime)s.%(msecs)03d %(levelname)s %(message)s", datefmt="%H:%M:%S")
    if not args.allow_remote:
        try:
            check_loopback(args.connect)
        except ValueError as exc:
            print(f"sitl-mock: {exc}", file=sys.stderr)
            return 2
    params = Params()
    try:
        _disturbance_flags(args, params)
    except ValueError as exc:
        print(f"sitl-mock: {exc}", file=sys.stderr)
        return 2
    log = logging.getLogger("sitl_mock")
    for flag, name in SHORTCUTS.items():
        value = getattr(args, flag)
        if value is not None:
            stored = params.clamp(name, value)
            if stored != value:
                log.warning("--%s %g is outside PX4's range for %s: using %g", flag.replace("_", "-"), value, name, stored)
    for name, value in args.param:
        params.set(name, value)
    cfg = Config(
        connect=args.connect, home=args.home, speedup=args.speedup, loss=args.loss, duplicate=args.duplicate,
        seed=args.seed, params=params, physics_step_s=args.physics_step_s, mission_timeout_s=args.mission_timeout_s,
    )
    mock = MockAutopilot(cfg)

    def _stop(signum, frame):
        mock.stop()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    try:
        mock.run()
    except LinkError as exc:
        print(f"sitl-mock: {exc}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())

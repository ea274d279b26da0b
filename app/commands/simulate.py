"""wekf simulate: write a simulated wheel-IMU recording (robot or car) as a native .wekf file.

The ROSbot XL-like robot (default) carries four hub IMUs (FL, FR, RL, RR) and a chassis IMU at
120 Hz with Movella-DOT-class errors; the car is the WID Skoda Roomster (hub + off-axis IMU per wheel,
body IMU). GNSS fixes at 5 Hz with configurable noise, correlation, outages and latency; ground truth
of the vehicle origin at 120 Hz. Deterministic per --seed.

Examples:
  wekf simulate out/sim.wekf --trajectory periodic --duration 120 --seed 7
  wekf simulate out/car.wekf --platform car --trajectory weave --speed 6 --amplitude 2 --period 8
  wekf simulate out/train03.wekf --dataset train:3      (the WMINet training set's 3rd trajectory)
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from typing import Any

from .arguments import bounded_float, time_window, writable_file

log = logging.getLogger("wekf.simulate")

#: Longest simulation [s]: the recording is built in memory (about 0.1 MB per second of the car).
MAX_DURATION_S = 4 * 3600.0

TRAJECTORIES = ("periodic", "weave", "zigzag", "figure8", "circles", "straight", "stop")

# Per platform: speed [m/s], weave/zigzag amplitude [m] and period [s], circle/figure-eight radius [m].
_DEFAULTS = {
    "rosbot": {"speed": 0.8, "amplitude": 0.5, "period": 6.0, "radius": 1.0},
    "car": {"speed": 5.0, "amplitude": 1.5, "period": 8.0, "radius": 15.0},
}


def add_parser(subparsers: Any, name: str, help: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        name, help=help, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("out", type=writable_file(".wekf"), metavar="OUT", help="output recording (.wekf)")
    p.add_argument(
        "--trajectory",
        choices=TRAJECTORIES,
        default="periodic",
        help="shape (default periodic = weave, zig-zag, figure-eight in turn)",
    )
    p.add_argument("--duration", type=bounded_float(0.0, MAX_DURATION_S), default=120.0,
                   help=f"seconds, up to {MAX_DURATION_S:g} (default 120)")
    p.add_argument("--seed", type=int, default=7, help="random seed (default 7)")
    p.add_argument(
        "--platform",
        choices=("rosbot", "car"),
        default="rosbot",
        help="rosbot = ROSbot XL-like skid-steer robot (default); car = WID Skoda Roomster",
    )
    p.add_argument(
        "--dataset",
        default=None,
        metavar="SPLIT:N",
        help="write trajectory N (1-based) of the WMINet data set instead (train:1..24, test:1..2); "
        "ignores the trajectory and noise options",
    )
    t = p.add_argument_group("trajectory")
    t.add_argument(
        "--speed",
        type=float,
        default=None,
        help="forward speed [m/s] (default 0.8 robot, 5 car; robot 0.2-1.5, car up to 8)",
    )
    t.add_argument(
        "--amplitude",
        type=float,
        default=None,
        help="weave/zig-zag lateral half-width [m], circle/figure-eight radius [m]",
    )
    t.add_argument("--period", type=float, default=None, help="weave/zig-zag period [s]")
    t.add_argument("--direction", choices=("left", "right"), default="left", help="first turn (default left)")
    t.add_argument(
        "--yaw0", type=float, default=0.0, help="initial heading, ENU degrees from east (default 0)"
    )
    t.add_argument("--slip", type=float, default=0.0, help="constant longitudinal slip ratio (default 0)")
    t.add_argument("--slip-noise", type=float, default=0.0, help="rms of a smooth random slip (default 0)")
    t.add_argument(
        "--kinematics",
        choices=("skid", "ackermann"),
        default=None,
        help="wheel kinematics (default skid for the robot, ackermann for the car)",
    )
    s = p.add_argument_group("sensors")
    s.add_argument("--ideal", action="store_true", help="noiseless IMUs (no errors, exact mounting)")
    s.add_argument("--radial", action="store_true", help="robot: add an off-axis IMU per wheel (car: always)")
    s.add_argument("--imus", default=None, help="comma-separated IMU ids to simulate (default all)")
    s.add_argument(
        "--imu-samples",
        choices=("increment", "instantaneous"),
        default="increment",
        help="increment: exact strapdown increments per second (default); instantaneous: values "
        "at the sample instant",
    )
    s.add_argument("--truth-rate", type=float, default=120.0, help="ground-truth rate [Hz] (>= 100)")
    g = p.add_argument_group("GNSS")
    g.add_argument("--no-gnss", action="store_true", help="no GNSS stream")
    g.add_argument(
        "--gnss-sigma",
        type=float,
        default=None,
        help="horizontal 1-sigma per axis [m] (default 2.5, the paper-like preset)",
    )
    g.add_argument("--gnss-sigma-v", type=float, default=None, help="vertical 1-sigma [m] (default 4)")
    g.add_argument("--gnss-rate", type=float, default=5.0, help="fix rate [Hz] (default 5)")
    g.add_argument(
        "--gnss-tau", type=float, default=0.0, help="Gauss-Markov correlation time [s] (default 0 = white)"
    )
    g.add_argument("--gnss-latency", type=float, default=0.0, help="fix latency [s] (default 0)")
    g.add_argument(
        "--gnss-outage",
        type=time_window,
        action="append",
        default=[],
        metavar="START:END",
        help="no fixes in [START, END) seconds (repeatable)",
    )
    p.add_argument("--float32", action="store_true", help="store IMU samples as float32 (half the size)")
    return p


def build_config(args: argparse.Namespace) -> Any:
    """The SimConfig the arguments describe (raises ValueError with a clear message)."""
    from recordings.gnss_model import GNSS_PAPER_LIKE, GnssErrorModel
    from recordings.platforms import rosbot_xl, wid_car
    from recordings.sim_slip import SlipModel
    from recordings.simulate import SimConfig, cli_trajectory, periodic_dataset

    if args.dataset:
        split, _, num = args.dataset.partition(":")
        configs = periodic_dataset(split)
        try:
            i = int(num)
        except ValueError:
            raise ValueError(f"--dataset {args.dataset!r}: expected SPLIT:N, e.g. train:3") from None
        if not 1 <= i <= len(configs):
            raise ValueError(f"--dataset {args.dataset!r}: N must be 1..{len(configs)}")
        return configs[i - 1]

    d = _DEFAULTS[args.platform]
    speed = d["speed"] if args.speed is None else args.speed
    if args.trajectory in ("circles", "figure8"):
        amplitude = d["radius"] if args.amplitude is None else args.amplitude
    else:
        amplitude = d["amplitude"] if args.amplitude is None else args.amplitude
    period = d["period"] if args.period is None else args.period
    radius = d["radius"] if args.amplitude is None else args.amplitude
    traj = cli_trajectory(
        args.trajectory,
        duration=args.duration,
        speed=speed,
        amplitude=amplitude,
        period=period,
        radius=radius,
    )
    from dataclasses import replace

    direction = 1 if args.direction == "left" else -1
    traj = replace(
        traj,
        yaw0=math.radians(args.yaw0),
        segments=tuple(replace(s, direction=direction * s.direction) for s in traj.segments),
    )
    if args.platform == "car":
        platform, kinematics = wid_car(), args.kinematics or "ackermann"
    else:
        platform, kinematics = rosbot_xl(radial=args.radial), args.kinematics or "skid"
    gnss = None
    if not args.no_gnss:
        gnss = GnssErrorModel(
            rate_hz=args.gnss_rate,
            sigma_h=GNSS_PAPER_LIKE.sigma_h if args.gnss_sigma is None else args.gnss_sigma,
            sigma_v=GNSS_PAPER_LIKE.sigma_v if args.gnss_sigma_v is None else args.gnss_sigma_v,
            tau_s=args.gnss_tau,
            outages=tuple(sorted(args.gnss_outage)),
            latency_s=args.gnss_latency,
        )
    imu_ids = None if args.imus is None else tuple(x.strip() for x in args.imus.split(",") if x.strip())
    return SimConfig(
        platform=platform,
        trajectory=traj,
        duration=args.duration,
        seed=args.seed,
        ideal=args.ideal,
        imu_ids=imu_ids,
        gnss=gnss,
        truth_rate_hz=args.truth_rate,
        slip=SlipModel(ratio=args.slip, noise_std=args.slip_noise),
        kinematics=kinematics,
        imu_samples=args.imu_samples,
        name=f"sim-{args.platform}-{args.trajectory}-seed{args.seed}",
    )


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from recordings.io import save
    from recordings.simulate import simulate

    try:
        cfg = build_config(args)
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    t0 = time.perf_counter()
    recording = simulate(cfg)
    wall = time.perf_counter() - t0
    out = save(recording, args.out, imu_dtype="float32" if args.float32 else "float64")
    p = recording.truth.p_n
    path_m = float(np.sum(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)))
    log.info(
        "wrote %s: %s, %.1f s, IMUs %s, %d GNSS fixes, path %.1f m, %.2f MB; "
        "simulated in %.2f s (%.0f x real time)",
        out,
        recording.name,
        recording.duration,
        ",".join(recording.imus),
        0 if recording.gnss is None else len(recording.gnss),
        path_m,
        out.stat().st_size / 1e6,
        wall,
        recording.duration / max(wall, 1e-9),
    )
    return 0

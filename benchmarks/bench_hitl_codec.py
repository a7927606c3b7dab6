"""The CDR codecs of the link's hot messages: the direct ones against Cyclone DDS's generic one.

`Odometry_` (50 per link second, written by the base, read by the learner), `Clock_` (100
per link second from the stand-in) and `MarkerArray_` (the crowd's 7 markers and a DELETEALL, 4
per link second from the learner, written between a control tick and its command) pack their
bytes directly (the first two read them directly too)
(`socnav_mj.hitl.messages`); every other type goes through Cyclone's generic Python codec, which
is the reference here: the same message, the same bytes (checked before timing), the two codecs
interleaved in rounds, process CPU time, medians. At a time scale S the stand-in writes 50 S
odometry and 100 S clock messages per wall second and the learner reads them all, so the
saving per core is S x (50 x odometry + 100 x clock + 4 x markers) of each direction's difference.

    python benchmarks/bench_hitl_codec.py [--rounds 7] [--calls 2000]

Writes benchmarks/results/hitl_codec.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socnav_mj.hitl import messages as M  # noqa: E402
from socnav_mj.hitl.link import Cylinder, Odometry  # noqa: E402


def per_call_us(fn, calls: int) -> float:
    t0 = time.process_time()
    for _ in range(calls):
        fn()
    return (time.process_time() - t0) / calls * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "hitl_codec.json")
    args = ap.parse_args(argv)
    odom = M.odometry_msg(Odometry(1234.56, 1.5, -2.25, 0.3, 0.31, -0.02, 0.1), "odom", "base_link",
                          [0.01 * i for i in range(36)], [0.02 * i for i in range(36)])
    clock = M.Clock_(M.time_msg(1234.56))
    crowd = [Cylinder(0.5 * i - 1.0, 0.3 * i, 0.3) for i in range(5)]
    crowd += [Cylinder(0.0, 3.0, 0.3, 0.01), Cylinder(0.0, -3.0, 0.3, 0.5)]  # goal, robot
    markers = M.marker_array(crowd, "odom", 1234.5)
    messages = {"odometry": (odom, M.Odometry_), "clock": (clock, M.Clock_),
                "markers": (markers, M.MarkerArray_)}
    rates = {"odometry": 50, "clock": 100, "markers": 4}  # per link second
    cases = {}
    for name, (msg, cls) in messages.items():
        data = msg.serialize()
        if data != msg.__idl__.serialize(msg) or cls.deserialize(data) != msg.__idl__.deserialize(data):
            raise SystemExit(f"{name}: the direct codec disagrees with the generic one")
        cases[f"{name}_write_direct"] = lambda m=msg: m.serialize()
        cases[f"{name}_write_generic"] = lambda m=msg: m.__idl__.serialize(m)
        if name != "markers":  # nothing on the link reads markers back
            cases[f"{name}_read_direct"] = lambda c=cls, d=data: c.deserialize(d)
            cases[f"{name}_read_generic"] = lambda m=msg, d=data: m.__idl__.deserialize(d)
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.rounds):
        for name, fn in cases.items():
            times[name].append(per_call_us(fn, args.calls))
    us = {k: round(statistics.median(v), 2) for k, v in times.items()}
    pairs = [(m, d) for m in messages for d in ("write", "read") if f"{m}_{d}_direct" in us]
    speedup = {f"{m}_{d}": round(us[f"{m}_{d}_generic"] / us[f"{m}_{d}_direct"], 1) for m, d in pairs}
    saved = {f"x{s}": round(s * sum(rates[m] * (us[f"{m}_{d}_generic"] - us[f"{m}_{d}_direct"])
                                    for m, d in pairs) * 1e-6, 3) for s in (1, 10)}
    out = {"command": "python benchmarks/bench_hitl_codec.py", "machine": platform.machine(),
           "cpus": os.cpu_count(), "load_average": os.getloadavg(), "rounds": args.rounds,
           "calls": args.calls, "bytes": {m: len(msg.serialize()) for m, (msg, _) in messages.items()},
           "cpu_us_per_message_median": us, "speedup_direct_vs_generic": speedup,
           "cores_saved_both_sides_at_time_scale": saved,
           "markers_ms_off_each_control_tick": round((us["markers_write_generic"]
                                                      - us["markers_write_direct"]) / 1e3, 2)}
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

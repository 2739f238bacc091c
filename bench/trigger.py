"""Trigger timestamp accuracy: the clock model's host_time vs the line's receive time (the peer).

A simulated board on a real pty (offset and drift set) pulses at ``--rate``; its on_pulse callback
records the host time of each pulse, the reference. TriggerBoard (default settings: one PING a
second) reads the reports; each event's error is ``host_time - reference`` for the clock model and
``received - reference`` for stamping pulses on arrival, the naive peer. Training (runs/train.pid)
is paused with SIGSTOP for the run and resumed with SIGCONT.

    python bench/trigger.py --seconds 20 --rate 100 --drift-ppm 50
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import serial

from hrstereo.trigger import BoardSimulator, TriggerBoard

from _record import commit, machine, training_paused, write_json

RESULTS = Path(__file__).resolve().parent / "results"


def run(seconds, rate, offset_us, drift_ppm):
    fired = {}
    sim = BoardSimulator(rate_hz=rate, clock_offset_us=offset_us, drift_ppm=drift_ppm,
                         on_pulse=lambda s, t: fired.__setitem__(s, time.time()))
    events = []
    with sim, TriggerBoard(sim.port) as board:
        board.set_rate(rate)
        board.start()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            event = board.read_event(timeout=0.2)
            if event is not None:
                events.append(event)
        stats, clock = dict(board.stats), board.clock
    # the first seconds carry no drift estimate yet (min_span): report the settled part too
    t0 = events[0].received
    rows = {}
    for part, chosen in (("all", events), ("after 5 s", [e for e in events if e.received > t0 + 5])):
        if not chosen:  # a run shorter than 5 s has no settled part
            continue
        model = np.array([e.host_time - fired[e.seq] for e in chosen]) * 1e6
        naive = np.array([e.received - fired[e.seq] for e in chosen]) * 1e6
        for name, err in (("clock model", model), ("receive time", naive)):
            a = np.abs(err)
            rows[f"{name}, {part}"] = {"events": len(a), "median_us": float(np.median(a)),
                                       "p99_us": float(np.percentile(a, 99)),
                                       "max_us": float(a.max()), "mean_us": float(err.mean())}
    return rows, stats, {"drift_ppm_true": drift_ppm, "drift_ppm_fitted": clock.drift_ppm,
                         "min_rtt_us": clock.rtt * 1e6}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=100.0, help="pulse rate, Hz")
    ap.add_argument("--offset-us", type=int, default=3_600_000_000, help="board clock at start")
    ap.add_argument("--drift-ppm", type=float, default=50.0, help="board clock drift")
    ap.add_argument("--json", default=str(RESULTS / "trigger.json"))
    args = ap.parse_args(argv)
    load = os.getloadavg()
    with training_paused() as paused:
        rows, stats, clock = run(args.seconds, args.rate, args.offset_us, args.drift_ppm)
    print(f"\n{args.seconds:g} s at {args.rate:g} Hz, drift {args.drift_ppm:g} ppm; "
          f"training paused: {paused}")
    head = (f"{'pulse timestamp':<28}{'events':>7}{'median us':>11}{'p99 us':>9}{'max us':>9}"
            f"{'x receive':>11}")
    print(head + "\n" + "-" * len(head))
    for name, r in rows.items():
        peer = rows[name.replace("clock model", "receive time")]
        r["x_receive_time_median"] = r["median_us"] / peer["median_us"]
        print(f"{name:<28}{r['events']:>7}{r['median_us']:>11.1f}{r['p99_us']:>9.1f}"
              f"{r['max_us']:>9.1f}{r['x_receive_time_median']:>11.3f}")
    print(f"\ndrift fitted {clock['drift_ppm_fitted']:.1f} ppm (true {args.drift_ppm:g}); "
          f"min RTT {clock['min_rtt_us']:.0f} us; counters {stats}")
    write_json(args.json, {"seconds": args.seconds, "rate_hz": args.rate,
                           "offset_us": args.offset_us, "commit": commit(),
                           "training_paused": paused, "clock": clock, "stats": stats,
                           "machine": machine(load, pyserial=serial.__version__), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Sustained 1 kHz: does modrobot_controller answer every joint state within one period?

Question (issue 5, benchmark 3): with joint states arriving at 1 kHz for 60 s,
what fraction of them does the controller (another process, its own
``main()``) answer within one period (1 ms from the send of the joint state to
the arrival of its effort command here), and how are the answer latency and
the spacing of the commands distributed?

Set-up: the measuring side of ``bench/loop_latency.py`` (model, COMPLETE bus
status, the simulator's QoS), but free-running: a joint state is published at
every 1 ms slot whether or not the previous one was answered, like a driver
or the simulator with ``lockstep: false``. Each joint state's positions
differ (q0 plus 1e-7 rad per cycle on joint 1), so each gives its own effort,
and the commands are matched to the joint states after the run:

* ``controller``: a replica :class:`ControllerCore` here, armed at q0 from the
  same model message, computes the effort each joint state must get (the same
  bits: same inputs, same code); nothing else subscribes to the controller;
* ``controller + ~/state subscriber`` (``--watch-state``): the controller's
  ``~/state`` (stamped with the joint state it used, carrying the effort it
  sent) is subscribed and tells which joint state each command answered, as
  when a monitor or the demo records it; that subscriber costs the controller
  a reliable delivery per cycle;
* ``relay``: the bare relay of ``bench/loop_latency.py`` answers with the
  positions themselves (the floor; skip with ``--no-relay``).

A joint state with no matching command was dropped (best effort, depth 1: a
newer one replaced it while the receiver was busy) and counts as not answered.

The source's own timing is reported too: Python wakes up late now and then,
and a slot missed by more than a period is skipped (not published).

Load and priority (issue 10): ``--busy`` keeps one core busy for the whole
run (a bounded busy-loop subprocess at normal priority, ``bench/_load.py``);
``--rt-priority 0,50`` (the default) measures every candidate once per
priority in the same run. At N > 0 the measured processes run under
SCHED_FIFO N: the controller with ``rt_priority:=N`` (its own ``main()``:
SCHED_FIFO on all its threads, locked memory, GC paced by the loop) and
started under ``chrt -f N``, the relay under ``chrt -f N``, and this process
(the source of the joint states, playing the simulator, which runs at
``rt_priority`` 50 by default too) with all its threads at N for that run;
at 0 all of them run at normal priority (``rt_priority:=0``).

Run: ``. scripts/env.sh && python bench/sustained_1khz.py`` (4 runs of
``--seconds`` 60 s, about 5 min; ``--rt-priority 50`` alone halves it).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _load import busy_core, fifo_prefix, set_own_priority  # noqa: E402
from _timing import load_average  # noqa: E402

from loop_latency import (CONFIG_ID, EXECUTORS, STATE_TIMEOUT_MS, Probe, Q0,  # noqa: E402
                          controller_command, cpu_seconds, default_domain_id, relay_command,
                          start_child, stop_child)

#: Latency histogram bin edges, µs (the last bin is open).
LATENCY_EDGES_US = (0, 100, 200, 300, 400, 500, 600, 700, 800, 900, 1000, 1500, 2000, 5000)
#: Command spacing deviation bin edges, µs (|spacing - period|).
SPACING_EDGES_US = (0, 50, 100, 200, 300, 500, 1000, 2000)
BAR = 50


def stream(probe: Probe, seconds: float, period_s: float) -> dict:
    """Publish a joint state every ``period_s`` for ``seconds``, recording what was received.

    :return: send times, the positions (bytes) and stamp of each joint state
        sent, the commands (and states) received, and source statistics.
    """
    cycles = int(round(seconds / period_s))
    probe.commands, probe.states = [], []
    sent_ns: list[int] = []
    keys: list[bytes | int] = []
    skipped = 0
    late_us: list[float] = []
    start = time.monotonic() + 0.05
    q = np.array(Q0, dtype=np.float64)
    for k in range(cycles):
        deadline = start + k * period_s
        probe.spin_until(deadline)
        late = time.monotonic() - deadline
        if late > period_s:
            skipped += 1  # the source itself missed this slot by more than a period
            continue
        late_us.append(late * 1e6)
        q[0] = Q0[0] + 1e-7 * k
        sent, stamp = probe.publish_state(q.tolist())
        sent_ns.append(sent)
        keys.append((q.tobytes(), stamp))
    probe.spin_until(time.monotonic() + 0.5)  # the last answers
    return {"sent_ns": sent_ns, "keys": keys, "skipped": skipped, "late_us": late_us,
            "commands": probe.commands, "states": probe.states, "cycles": cycles}


def replica_efforts(probe: Probe, positions: list[bytes], rate_hz: float) -> list[bytes]:
    """The effort (bytes) the controller must send for each of ``positions``.

    A :class:`ControllerCore` with the controller's settings and the model
    rebuilt from the same message, armed at q0 as the controller was by
    :meth:`Probe.wait_ready`: holding, its effort depends on q only.
    """
    from modrobot_ros.controller import ControllerConfig, ControllerCore
    from modrobot_ros.model import RobotModel
    from modrobot_ros.nodes.conversions import model_from_msg

    core = ControllerCore(ControllerConfig(state_timeout_ms=STATE_TIMEOUT_MS, rate_hz=rate_hz))
    core.set_model(RobotModel(model_from_msg(probe.model_msg)), CONFIG_ID)
    core.set_bus_status(True, CONFIG_ID)
    names = list(probe.state.name)
    dq = np.zeros(len(names))
    core.update(0.0, 0.0, names, np.array(Q0), dq)
    return [core.update(0.0, 0.0, names, np.frombuffer(q), dq).effort.tobytes()
            for q in positions]


def match(run: dict, how: str, *, probe: Probe | None = None,
          rate_hz: float = 1000.0) -> tuple[list[float | None], list[int], int]:
    """Latency in µs of each sent joint state's answer (None: none).

    :param how: ``echo`` (the relay: the answer is the positions), ``replica``
        (the efforts of :func:`replica_efforts`) or ``state`` (through ``~/state``).
    :return: the latencies, the command arrival times (ns) and the number of
        commands that matched no joint state.
    """
    commands = run["commands"]
    positions = [q for q, _ in run["keys"]]
    if how == "state":
        # ~/state carries the joint state's stamp and the effort sent for it.
        effort_to_stamp = {effort: stamp for stamp, effort in run["states"]}
        wanted = [stamp for _, stamp in run["keys"]]
        answer_key = effort_to_stamp.get
    elif how == "replica":
        wanted = replica_efforts(probe, positions, rate_hz)
        answer_key = bytes
    else:
        wanted = positions
        answer_key = bytes
    answer_of: dict = {}
    for arrival, data in commands:
        key = answer_key(data)
        if key is not None:
            answer_of.setdefault(key, arrival)
    latencies = []
    for sent, key in zip(run["sent_ns"], wanted):
        arrival = answer_of.get(key)
        latencies.append(None if arrival is None else (arrival - sent) * 1e-3)
    unmatched = len(answer_of.keys() - set(wanted))
    return latencies, [arrival for arrival, _ in commands], unmatched


def histogram(values: list[float], edges: tuple[float, ...], total: int, *, unit: str) -> str:
    counts = np.histogram(values, bins=list(edges) + [np.inf])[0]
    lines = []
    for lo, hi, c in zip(edges, list(edges[1:]) + [np.inf], counts):
        label = f"{lo:>5g}-{hi:<5g}" if np.isfinite(hi) else f"   >= {lo:<5g}"
        bar = "#" * int(round(BAR * c / max(total, 1)))
        lines.append(f"    {label} {unit} {c:>7} {100 * c / max(total, 1):6.2f} % {bar}")
    return "\n".join(lines)


def report(name: str, run: dict, latencies: list[float | None], arrivals: list[int],
           unmatched: int, period_s: float, cpu: float) -> dict:
    period_us = period_s * 1e6
    sent = len(latencies)
    answered = [v for v in latencies if v is not None]
    within = sum(v <= period_us for v in answered)
    lost = sent - len(answered)
    fraction = within / max(sent, 1)
    print(f"\n{name}: {sent} joint states sent in {run['cycles']} slots "
          f"({run['skipped']} slots skipped by the source), child cpu {cpu * 100:.1f} % of a core")
    print(f"  answered within one period ({period_us:g} us): {within} = {fraction * 100:.3f} %; "
          f"answered later: {len(answered) - within}; never answered (dropped): {lost}; "
          f"commands matching no joint state: {unmatched}")
    if answered:
        print(f"  answer latency us: median {statistics.median(answered):.1f}  p99 "
              f"{np.percentile(answered, 99):.1f}  p99.9 {np.percentile(answered, 99.9):.1f}  "
              f"max {max(answered):.1f}")
        print("  answer latency histogram (share of joint states sent):")
        print(histogram(answered, LATENCY_EDGES_US, sent, unit="us"))
        print(f"    never answered {lost:>7} {100 * lost / max(sent, 1):6.2f} %")
    spacing = np.diff(np.asarray(arrivals, dtype=np.int64)) * 1e-3
    if spacing.size:
        dev = np.abs(spacing - period_us)
        print(f"  command spacing jitter |spacing - {period_us:g} us|: median "
              f"{np.median(dev):.1f}  p99 {np.percentile(dev, 99):.1f}  max {dev.max():.1f} us")
        print(histogram(dev.tolist(), SPACING_EDGES_US, dev.size, unit="us"))
    late = run["late_us"]
    print(f"  source: publish later than its slot by median {statistics.median(late):.1f}  "
          f"p99 {np.percentile(late, 99):.1f}  max {max(late):.1f} us")
    nan = float("nan")
    return {"within": fraction, "sent": sent, "lost": lost, "skipped": run["skipped"],
            "median": statistics.median(answered) if answered else nan,
            "p99": float(np.percentile(answered, 99)) if answered else nan,
            "max": max(answered) if answered else nan, "cpu": cpu}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="duration of each run, s")
    parser.add_argument("--rate-hz", type=float, default=1000.0, help="joint state rate, Hz")
    parser.add_argument("--executor", choices=EXECUTORS, default="main",
                        help="executor the controller spins with (main: its own main())")
    parser.add_argument("--trigger", choices=("joint_state", "timer"), default="joint_state")
    parser.add_argument("--no-relay", action="store_true", help="skip the relay run")
    parser.add_argument("--watch-state", action="store_true",
                        help="add a run with a ~/state subscriber (matching through it)")
    parser.add_argument("--rt-priority", default="0,50",
                        help="SCHED_FIFO priorities to run every candidate at, comma-separated "
                             "(0: normal scheduling)")
    parser.add_argument("--busy", action="store_true",
                        help="keep one core busy (a busy-loop subprocess) during the run")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS domain id (default: MODROBOT_BENCH_DOMAIN_ID or 180 + pid %% 20)")
    args = parser.parse_args(argv)
    priorities = [int(p) for p in args.rt_priority.split(",") if p.strip()]

    import rclpy
    from rclpy.context import Context

    domain_id = (args.domain_id if args.domain_id is not None
                 else default_domain_id("sustained_1khz"))
    period_s = 1.0 / args.rate_hz
    log_path = Path(os.environ.get("TMPDIR", "/tmp")) / f"sustained_{os.getpid()}.log"
    print(f"sustained: {args.seconds:g} s at {args.rate_hz:g} Hz, controller executor "
          f"'{args.executor}', trigger '{args.trigger}', rt priorities "
          f"{', '.join(map(str, priorities))}, {'one busy core' if args.busy else 'no extra load'}"
          f", ROS domain {domain_id}; child logs: {log_path}")
    print(f"machine: {os.cpu_count()} cores, load average "
          f"{load_average()} at the start")
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    runs = []
    for prio in priorities:
        params = {"state_timeout_ms": repr(STATE_TIMEOUT_MS), "trigger": args.trigger,
                  "rate_hz": repr(args.rate_hz), "rt_priority": str(prio)}
        controller = fifo_prefix(prio) + controller_command(args.executor, params)
        mine = [(f"controller rt {prio}", controller, "replica", prio)]
        if args.watch_state:
            mine.append((f"controller + ~/state subscriber rt {prio}", controller, "state",
                         prio))
        if not args.no_relay:
            mine.append((f"relay rt {prio}", fifo_prefix(prio) + relay_command(), "echo", prio))
        runs += mine
    fractions = {}
    # The busy loop's bound: every run plus start-up and shutdown, generously.
    busy = busy_core(len(runs) * (args.seconds + 40.0) + 60.0, args.busy)
    busy.__enter__()
    try:
        for name, command, how, prio in runs:
            warning = set_own_priority(prio)
            if warning:
                print(f"  {name}: {warning}")
            # A fresh probe per run: q0 again, and a ~/state subscriber only when asked.
            probe = Probe(ctx, watch_state=how == "state")
            proc = start_child(command, domain_id, log_path)
            try:
                probe.wait_ready(proc)
                probe.spin_until(time.monotonic() + 0.5)
                cpu0, t0 = cpu_seconds(proc.pid), time.monotonic()
                run = stream(probe, args.seconds, period_s)
                cpu = (cpu_seconds(proc.pid) - cpu0) / (time.monotonic() - t0)
            finally:
                stop_child(proc)
                set_own_priority(0)
                probe.commands = probe.states = None
            try:
                latencies, arrivals, unmatched = match(run, how, probe=probe,
                                                       rate_hz=args.rate_hz)
            finally:
                probe.destroy()
            fractions[name] = report(name, run, latencies, arrivals, unmatched, period_s, cpu)
    finally:
        set_own_priority(0)
        busy.__exit__(None, None, None)
        rclpy.try_shutdown(context=ctx)
        ctx.destroy()
    print(f"\nload average at the end: {load_average()}")
    print(f"\n{'candidate':<40} {'within 1 period':>15} {'median us':>10} {'p99 us':>10} "
          f"{'max us':>10} {'lost':>6} {'cpu %':>6}")
    for name, r in fractions.items():
        print(f"{name:<40} {r['within'] * 100:>13.3f} % {r['median']:>10.1f} {r['p99']:>10.1f} "
              f"{r['max']:>10.1f} {r['lost']:>6} {r['cpu'] * 100:>6.1f}")
    print("answered within one period: " + ", ".join(
        f"{name} {r['within'] * 100:.3f} %" for name, r in fractions.items()))


if __name__ == "__main__":
    main()

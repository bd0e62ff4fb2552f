"""Soak: does modrobot_controller's memory grow over 10 min at 1 kHz?

Question (issue 5, benchmark 4): the resident set size (RSS) of the
controller process (its own ``main()``, another process) while it answers
joint states at 1 kHz for ``--minutes`` (10 by default). Target: less than
5 MB of growth.

Set-up: the measuring side of ``bench/loop_latency.py`` (model, COMPLETE bus
status, the simulator's QoS), free-running at ``--rate-hz`` with slightly
different positions every cycle (so the effort changes), without keeping any
per-cycle record here. The controller's ``VmRSS`` is read from /proc every
``--sample-s`` seconds. Growth is reported from the first sample after
``--warmup-s`` (allocators, caches and Fast DDS history fill up at first) to
the last, with the least-squares slope over the same span and the peak.

Run: ``. scripts/env.sh && python bench/soak.py`` (10 min; ``--minutes 1`` for
a quick look).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import load_average  # noqa: E402

from loop_latency import (STATE_TIMEOUT_MS, Probe, Q0, controller_command,  # noqa: E402
                          cpu_seconds, default_domain_id, rss_bytes, start_child, stop_child)

TARGET_MB = 5.0
MB = 1024.0 * 1024.0


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="soak duration, min")
    parser.add_argument("--rate-hz", type=float, default=1000.0, help="joint state rate, Hz")
    parser.add_argument("--sample-s", type=float, default=5.0, help="RSS sampling period, s")
    parser.add_argument("--warmup-s", type=float, default=30.0,
                        help="growth is measured from the first sample after this, s")
    parser.add_argument("--domain-id", type=int, default=None,
                        help="ROS domain id (default: MODROBOT_BENCH_DOMAIN_ID or 200 + pid %% 20)")
    args = parser.parse_args(argv)

    import rclpy
    from rclpy.context import Context

    domain_id = args.domain_id if args.domain_id is not None else default_domain_id("soak")
    log_path = Path(os.environ.get("TMPDIR", "/tmp")) / f"soak_{os.getpid()}.log"
    print(f"soak: {args.minutes:g} min at {args.rate_hz:g} Hz, RSS every {args.sample_s:g} s, "
          f"growth after {args.warmup_s:g} s; ROS domain {domain_id}; child log: {log_path}")
    print(f"machine: {os.cpu_count()} cores, load average "
          f"{load_average()} at the start", flush=True)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    probe = Probe(ctx)
    period = 1.0 / args.rate_hz
    params = {"state_timeout_ms": repr(STATE_TIMEOUT_MS), "rate_hz": repr(args.rate_hz)}
    samples: list[tuple[float, int]] = []
    proc = start_child(controller_command("main", params), domain_id, log_path)
    try:
        probe.wait_ready(proc)
        received0 = probe.received
        cpu0 = cpu_seconds(proc.pid)
        start = time.monotonic()
        end = start + args.minutes * 60.0
        next_sample = start
        sent = skipped = 0
        q = np.array(Q0, dtype=np.float64)
        k = 0
        while True:
            deadline = start + k * period
            if deadline >= end:
                break
            probe.spin_until(deadline)
            now = time.monotonic()
            if now >= next_sample:
                if proc.poll() is not None:
                    raise RuntimeError(f"the controller exited with code {proc.returncode}")
                samples.append((now - start, rss_bytes(proc.pid)))
                if len(samples) % 12 == 1:
                    print(f"  {now - start:6.0f} s  RSS {samples[-1][1] / MB:7.2f} MB", flush=True)
                next_sample += args.sample_s
            if now - deadline > period:
                skipped += 1
            else:
                # 1e-6 rad per cycle on joint 1, wrapping every 1000 cycles.
                q[0] = Q0[0] + 1e-6 * (k % 1000)
                probe.publish_state(q.tolist())
                sent += 1
            k += 1
        probe.spin_until(time.monotonic() + 0.5)
        samples.append((time.monotonic() - start, rss_bytes(proc.pid)))
        cpu = (cpu_seconds(proc.pid) - cpu0) / (time.monotonic() - start)
        answered = probe.received - received0
    finally:
        stop_child(proc)
        probe.destroy()
        rclpy.try_shutdown(context=ctx)
        ctx.destroy()

    t = np.array([s[0] for s in samples])
    rss = np.array([s[1] for s in samples]) / MB
    after = t >= args.warmup_s
    if after.sum() < 2:
        raise SystemExit(f"too short: fewer than two samples after {args.warmup_s:g} s")
    growth = rss[after][-1] - rss[after][0]
    slope = np.polyfit(t[after] / 60.0, rss[after], 1)[0]
    print(f"\njoint states sent {sent} ({skipped} slots skipped by the source), commands "
          f"received {answered} ({100 * answered / max(sent, 1):.2f} %), controller cpu "
          f"{cpu * 100:.1f} % of a core")
    print(f"RSS: {rss[0]:.2f} MB at the start, {rss[after][0]:.2f} MB at {t[after][0]:.0f} s, "
          f"{rss[-1]:.2f} MB at the end ({t[-1]:.0f} s), peak {rss.max():.2f} MB")
    print(f"growth after the warm-up: {growth:+.3f} MB over {(t[-1] - t[after][0]) / 60:.1f} min, "
          f"slope {slope:+.4f} MB/min (target < {TARGET_MB:g} MB: "
          f"{'met' if growth < TARGET_MB else 'NOT met'})")
    print(f"load average at the end: {load_average()}")


if __name__ == "__main__":
    main()

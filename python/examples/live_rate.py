#!/usr/bin/env python3
"""Takes every sample of a running rig for a while and reports what it cost this Python
process: samples per second, samples missed (iceoryx2 dropped them because the reader fell
behind; found from the seq numbers), CPU per sample and peak memory.

    python3 python/examples/live_rate.py sim --seconds 20
"""

import argparse
import resource
import sys
import time

import modalrt.live


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rig", help="rig name")
    p.add_argument("--seconds", type=float, default=20.0, help="how long to read [s]")
    p.add_argument("--block", type=int, default=1000, help="samples per block")
    a = p.parse_args()
    if not 0 < a.seconds <= 86_400:
        p.error("--seconds must be in (0, 86400]")
    try:
        blocks = modalrt.live.subscribe(a.rig, block=a.block, wait_s=30)
        next(blocks)  # the rig runs
    except (modalrt.live.RigNotRunning, TimeoutError, ValueError) as e:
        sys.exit(f"live_rate: {e}")
    t0, c0, n, missed = time.monotonic(), time.process_time(), 0, 0
    for b in blocks:
        n, missed = n + len(b), missed + b.missed
        if time.monotonic() - t0 >= a.seconds:
            break
    wall, cpu = time.monotonic() - t0, time.process_time() - c0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{n} samples in {wall:.1f} s ({n / wall:.0f}/s), {missed} missed; CPU {cpu:.2f} s = "
          f"{100 * cpu / wall:.1f} % of a core, {1e6 * cpu / max(n, 1):.2f} µs per sample; "
          f"peak RSS {rss:.0f} MB")


if __name__ == "__main__":
    main()

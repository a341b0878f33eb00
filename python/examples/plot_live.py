#!/usr/bin/env python3
"""Plots a few seconds of a running rig's piezo sensors and accelerometer, read live over
iceoryx2 (``modalrt up configs/sim.toml`` in another terminal).

    python3 python/examples/plot_live.py sim --seconds 5 --out live.png
"""

import argparse
import sys

import modalrt.live


def collect(rig, seconds, fs):
    """Blocks of the rig's samples until ``seconds`` of them were seen (received or missed)."""
    blocks, want = [], int(seconds * fs)
    for b in modalrt.live.subscribe(rig, wait_s=10):
        blocks.append(b)
        if int(b.seq[-1]) - int(blocks[0].seq[0]) + 1 >= want:
            return blocks
    return blocks


def plot(blocks, fs, out):
    import matplotlib

    matplotlib.use("Agg" if out else matplotlib.get_backend())
    import matplotlib.pyplot as plt
    import numpy as np

    seq0 = int(blocks[0].seq[0])
    t = np.concatenate([(b.seq - seq0) / fs for b in blocks])
    fig, (ax_s, ax_a) = plt.subplots(2, 1, sharex=True, figsize=(9, 6))
    sensors = [c for c in blocks[0].columns if c.startswith("sensor")]
    for c in sensors:
        ax_s.plot(t, np.concatenate([b[c] for b in blocks]), lw=0.6, label=c)
    ax_a.plot(t, np.concatenate([b["acc"] for b in blocks]), lw=0.6, color="k", label="acc")
    ax_s.set_ylabel("piezo sensor [V]")
    ax_a.set_ylabel("accelerometer")
    ax_a.set_xlabel(f"time from sample {seq0} [s]")
    missed = sum(b.missed for b in blocks)
    ax_s.set_title(f"live samples, {sum(len(b) for b in blocks)} received, {missed} missed")
    ax_s.legend(loc="upper right", fontsize="small", ncol=len(sensors))
    fig.tight_layout()
    if out:
        fig.savefig(out, dpi=120)
    else:
        plt.show()


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rig", help="rig name (the rig file's name, or up --rig)")
    p.add_argument("--seconds", type=float, default=5.0, help="how much to plot [s] (default 5)")
    p.add_argument("--fs", type=float, default=10_000.0, help="the rig's sample rate [Hz]")
    p.add_argument("--out", help="write the plot to this file instead of showing it")
    a = p.parse_args()
    if not (0 < a.seconds <= 3600 and 0 < a.fs <= 1e7):
        p.error("--seconds must be in (0, 3600] and --fs in (0, 1e7]")
    try:
        blocks = collect(a.rig, a.seconds, a.fs)
    except (modalrt.live.RigNotRunning, TimeoutError) as e:
        sys.exit(f"plot_live: {e}")
    plot(blocks, a.fs, a.out)
    if a.out:
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()

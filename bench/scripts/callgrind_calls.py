#!/usr/bin/env python3
"""Per-call inclusive instruction counts from a callgrind output file.

callgrind_annotate prints totals; the polling loops of io and the loop (thousands of empty
receives between two samples) drown the per-sample work in them. This reads the call records
(`calls=N …` + the inclusive cost line after it) and prints, for every function whose name
matches one of the patterns, how often it was called and its inclusive instructions per call —
which is repeatable where seconds are not.

    callgrind_calls.py callgrind.out PATTERN [PATTERN …]
"""
import re
import sys
from collections import defaultdict


def parse(path):
    names = {}          # compressed id -> name, per kind ("fn", "cfn")
    calls = defaultdict(lambda: [0, 0])  # callee -> [calls, inclusive Ir]
    self_cost = defaultdict(int)
    fn = None
    pending = None      # (callee, n) waiting for its cost line
    cfn = None

    def name_of(token):
        m = re.match(r"\((\d+)\)(?:\s+(.*))?", token)
        if not m:
            return token
        if m.group(2):
            names[m.group(1)] = m.group(2)
        return names.get(m.group(1), token)

    with open(path, errors="replace") as f:
        for line in f:
            line = line.rstrip("\n")
            if line.startswith("fn="):
                fn = name_of(line[3:])
            elif line.startswith("cfn="):
                cfn = name_of(line[4:])
            elif line.startswith("calls="):
                pending = (cfn, int(line[6:].split()[0]))
            elif line and (line[0].isdigit() or line[0] in "+-*"):
                parts = line.split()
                cost = int(parts[1]) if len(parts) > 1 and parts[1].isdigit() else 0
                if pending:
                    callee, n = pending
                    calls[callee][0] += n
                    calls[callee][1] += cost
                    pending = None
                elif fn:
                    self_cost[fn] += cost
    return calls


def main():
    if len(sys.argv) < 3:
        print(__doc__)
        sys.exit(2)
    calls = parse(sys.argv[1])
    pats = [re.compile(p) for p in sys.argv[2:]]
    rows = [(k, v) for k, v in calls.items() if any(p.search(k) for p in pats)]
    rows.sort(key=lambda kv: -kv[1][1])
    print(f"{'calls':>12} {'Ir/call':>10}  function")
    for k, (n, ir) in rows[:60]:
        print(f"{n:>12} {ir / max(n, 1):>10.1f}  {k[:150]}")


if __name__ == "__main__":
    main()

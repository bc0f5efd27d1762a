"""Compare two folders of metric JSONs (reports/metrics of two runs), value by value.

Usage: python -m tools.compare_metrics BEFORE_DIR AFTER_DIR
Timing and memory keys (seconds, latency, ms, per_s, rss, memory, time) are skipped:
they measure the machine, not the result. Exits 1 when any other value differs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

SKIP = ("seconds", "latency", "_ms", "per_s", "peak_rss", "memory", "time")


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def compare(before: Path, after: Path) -> tuple[int, list[str]]:
    """(number of equal values, one line per differing or missing value)."""
    same, diffs = 0, []
    for f in sorted(before.glob("*.json")):
        other = after / f.name
        if not other.is_file():
            diffs.append(f"{f.name}: missing in {after}")
            continue
        x, y = _flat(json.loads(f.read_text())), _flat(json.loads(other.read_text()))
        for k in sorted(set(x) | set(y)):
            if any(s in k for s in SKIP):
                continue
            if x.get(k) == y.get(k):
                same += 1
            else:
                diffs.append(f"{f.name} {k}: {x.get(k)!r} -> {y.get(k)!r}")
    return same, diffs


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    same, diffs = compare(Path(argv[0]), Path(argv[1]))
    print("\n".join(diffs))
    print(f"{same} values equal, {len(diffs)} differ")
    return 1 if diffs else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

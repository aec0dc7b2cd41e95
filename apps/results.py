"""What ``uvms launch`` prints when a mission ends: a summary of its log.

Missions with their own figures (the pulley experiment) add them here.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import TextIO


def summarise(run_dir: Path, out: TextIO) -> dict | None:
    """Print and write (``results.json``) a per-variable summary of the run's log."""
    log = run_dir / "log.mcap"
    if not log.exists():
        out.write(f"no log in {run_dir}\n")
        return None
    from uvms_common.mcaplog import read_log
    counts: Counter = Counter()
    last: dict[str, object] = {}
    types: dict[str, str] = {}
    for rec in read_log(log):
        counts[rec.variable] += 1
        last[rec.variable] = rec.value
        types[rec.variable] = rec.type
    summary = {"log": str(log), "variables": {
        v: {"type": types[v], "messages": counts[v],
            "last": last[v] if types[v] in ("double", "string") else None}
        for v in sorted(counts)}}
    (run_dir / "results.json").write_text(json.dumps(summary, indent=2))
    out.write(f"\nresults ({sum(counts.values())} messages, {len(counts)} variables):\n")
    width = max((len(v) for v in counts), default=8)
    for v in sorted(counts):
        shown = last[v] if types[v] in ("double", "string") else f"<{types[v]}>"
        out.write(f"  {v:<{width}}  {counts[v]:>6}  last {shown}\n")
    out.write(f"log: {log}\nresults: {run_dir / 'results.json'}\n")
    return summary

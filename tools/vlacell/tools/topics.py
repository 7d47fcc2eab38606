"""``vlacell topics``: print the wire contract (key expressions, message types, schema versions, QoS, the
largest payload each topic's subscribers accept, and who publishes and subscribes each; the recorder records
every topic besides)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from vlacell.contracts.messages import encoding_of
from vlacell.contracts.topics import TOPICS, liveliness_pattern


def main(argv: Sequence[str] | None = None) -> int:
    """Print the topic table of a cell as text or JSON."""
    parser = argparse.ArgumentParser(prog="vlacell topics", description=__doc__)
    parser.add_argument("--cell", default="default", help="cell name (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    args = parser.parse_args(argv)
    rows = [
        {
            "name": t.name,
            "key": t.pattern(args.cell),
            "message": t.message.__name__,
            "encoding": encoding_of(t.message),
            "delivery": t.qos.delivery.value,
            "depth": t.qos.depth,
            "congestion": t.qos.congestion.value,
            "priority": t.qos.priority.value,
            "express": t.qos.express,
            "max_bytes": t.max_bytes,
            "publishers": ",".join(sorted(t.publishers)),
            "subscribers": ",".join(sorted(t.subscribers)) or "-",
            "description": t.description,
        }
        for t in TOPICS.values()
    ]
    if args.json:
        sys.stdout.write(json.dumps(rows, indent=2) + "\n")
        return 0
    cols = ["key", "message", "delivery", "depth", "congestion", "priority", "express", "max_bytes", "publishers",
            "subscribers"]  # fmt: skip
    widths = {c: max(len(c), *(len(str(r[c])) for r in rows)) for c in cols}
    lines = ["  ".join(c.ljust(widths[c]) for c in cols)]
    lines += ["  ".join(str(r[c]).ljust(widths[c]) for c in cols) for r in rows]
    lines.append(f"liveliness tokens: {liveliness_pattern(args.cell)}  (one per service instance)")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0

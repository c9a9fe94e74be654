"""Trial records as tests compare them."""
from __future__ import annotations

import json


def canonical_records(path) -> list[str]:
    """A trials.jsonl's records sorted, each without its wall-clock field
    (``wall_time_s``, the only one a run on other workers may change), as JSON lines."""
    out = []
    with open(path) as f:
        for line in f:
            rec = json.loads(line)
            rec.pop("wall_time_s")
            out.append(json.dumps(rec))
    return sorted(out)

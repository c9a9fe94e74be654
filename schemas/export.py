"""JSON Schema for every message, so an agent in another language can join."""
from __future__ import annotations

import json
import os

from schemas.keys import TOPICS
from schemas.messages import MODELS


def schemas() -> dict[str, dict]:
    out = {m.__name__: m.model_json_schema() for m in MODELS}
    out["topics"] = {
        "description": "qnav key expressions: qnav/<robot>/<service>/<topic>; '*' is any service",
        "topics": {path: {"model": t.model.__name__, "binary_payload": t.binary, "doc": t.doc,
                          "max_bytes": t.max_bytes}
                   for path, t in sorted(TOPICS.items())},
    }
    return out


def export(directory: str) -> list[str]:
    os.makedirs(directory, exist_ok=True)
    paths = []
    for name, schema in schemas().items():
        path = os.path.join(directory, f"{name}.json")
        with open(path, "w") as f:
            json.dump(schema, f, indent=2, sort_keys=True)
            f.write("\n")
        paths.append(path)
    return paths

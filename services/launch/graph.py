"""The service graph, from what every service declares.

Every :class:`~services.runtime.service.Service` lists its ``inputs`` (key
expressions below ``qnav/<robot>/``) and its ``outputs`` (topic names under
its own name).  :func:`service_graph` joins them through
:data:`schemas.keys.TOPICS`: an edge runs from a producer to a consumer for
each output key an input expression matches.  ``qnav graph`` prints it as
text, Graphviz DOT or Mermaid; ``--check`` (and a test) fail when an input
has no producer or an output is not a topic of the wire contract.

The runtime's own traffic (``status``, ``param``, ``param_reply``, the
lockstep ``clock/tick`` and ``done``) is left out: every node has it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from schemas import keys
from services.launch import registry
from services.runtime.service import Service, check_declarations

@dataclass
class Edge:
    producer: str
    consumer: str
    topic: str  # the key below qnav/<robot>/, e.g. vision/sightings


@dataclass
class Graph:
    nodes: dict[str, type[Service]]
    edges: list[Edge] = field(default_factory=list)
    unfed: list[tuple[str, str]] = field(default_factory=list)  # (consumer, input) with no producer
    bad: list[str] = field(default_factory=list)  # declarations that do not fit the wire contract

    def problems(self) -> list[str]:
        return self.bad + [f"{c}: input {i!r} has no producer" for c, i in self.unfed]


def world_nodes() -> dict[str, type[Service]]:
    """The simulated base and the referee: the topics a real robot driver speaks."""
    from sim.driver import BaseDriver
    from sim.referee import Referee

    return {"base": BaseDriver, "referee": Referee}


def service_graph(names: list[str] | None = None, *, world: bool = True) -> Graph:
    """The graph of ``names`` (default: every trial service) and, with ``world``, the simulated robot."""
    nodes: dict[str, type[Service]] = {}
    if world:
        nodes.update(world_nodes())
    for n in names or registry.DEFAULT_SERVICES:
        nodes[n] = registry.load(n)
    g = Graph(nodes)
    produced = [(n, f"{n}/{o}") for n, cls in nodes.items() for o in cls.outputs]
    for n, cls in nodes.items():
        g.bad += check_declarations(cls, n)
        for inp in cls.inputs:
            fed = False
            for producer, key in produced:
                if keys.keyexpr_matches(inp, key):
                    g.edges.append(Edge(producer, n, key))
                    fed = True
            if not fed:
                g.unfed.append((n, inp))
    g.edges.sort(key=lambda e: (e.producer, e.topic, e.consumer))
    return g


def _topic_doc(key: str) -> str:
    t = keys.TOPICS.get(key) or keys.TOPICS.get("*/" + key.split("/", 1)[1])
    return t.model.__name__ if t else "?"


def to_text(g: Graph) -> str:
    lines = []
    for n, cls in g.nodes.items():
        lines.append(f"{n}")
        lines.append(f"  in:  {', '.join(cls.inputs) or '-'}")
        lines.append(f"  out: {', '.join(f'{n}/{o}' for o in cls.outputs) or '-'}")
    lines.append("")
    lines.append("edges (producer -> consumer: topic [message])")
    for e in g.edges:
        lines.append(f"  {e.producer} -> {e.consumer}: {e.topic} [{_topic_doc(e.topic)}]")
    for p in g.problems():
        lines.append(f"PROBLEM: {p}")
    return "\n".join(lines) + "\n"


def _merged(g: Graph) -> dict[tuple[str, str], list[str]]:
    out: dict[tuple[str, str], list[str]] = {}
    for e in g.edges:
        out.setdefault((e.producer, e.consumer), []).append(e.topic.split("/", 1)[1])
    return out


def to_dot(g: Graph) -> str:
    lines = ["digraph qnav {", "  rankdir=LR;", "  node [shape=box, fontname=Helvetica];",
             "  edge [fontname=Helvetica, fontsize=10];"]
    world = set(world_nodes())
    for n in g.nodes:
        style = ', style=filled, fillcolor="#e8e8e8"' if n in world else ""
        lines.append(f'  "{n}" [label="{n}"{style}];')
    for (p, c), topics in _merged(g).items():
        lines.append(f'  "{p}" -> "{c}" [label="{", ".join(sorted(set(topics)))}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"


def to_mermaid(g: Graph) -> str:
    lines = ["flowchart LR"]
    for n in g.nodes:
        lines.append(f"  {n}[{n}]")
    for (p, c), topics in _merged(g).items():
        lines.append(f"  {p} -->|{', '.join(sorted(set(topics)))}| {c}")
    return "\n".join(lines) + "\n"

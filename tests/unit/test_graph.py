"""The service graph from the services' declarations (qnav graph)."""
from __future__ import annotations

import pytest

from services.launch import registry
from services.launch.graph import service_graph, to_dot, to_mermaid, to_text
from services.runtime.service import Service, check_declarations


def test_every_input_of_a_trial_has_a_producer_and_every_output_is_a_contract_topic():
    g = service_graph()
    assert g.problems() == []
    assert set(g.nodes) == {"base", "referee", *registry.DEFAULT_SERVICES}
    edges = {(e.producer, e.consumer, e.topic) for e in g.edges}
    # the data path of ARCHITECTURE.md
    for edge in [("base", "vision", "base/frame"), ("vision", "visual_memory", "vision/sightings"),
                 ("vision", "map_manager", "vision/sightings"), ("target_tracker", "communicator",
                                                                 "target_tracker/nav_bid"),
                 ("communicator", "coordinator", "communicator/bid"), ("pilot", "coordinator", "pilot/bid"),
                 ("coordinator", "pilot", "coordinator/decision"), ("pilot", "base", "pilot/cmd_vel"),
                 ("vision", "base", "vision/camera_cmd")]:
        assert edge in edges, edge


def test_a_missing_producer_and_a_bad_declaration_are_reported():
    g = service_graph([s for s in registry.DEFAULT_SERVICES if s != "communicator"])
    assert ("coordinator", "*/bid") not in g.unfed      # the Pilot still bids
    g2 = service_graph([s for s in registry.DEFAULT_SERVICES if s != "vision"])
    assert ("visual_memory", "vision/sightings") in g2.unfed
    assert any("vision/sightings" in p for p in g2.problems())

    class Bad(Service):
        name = "pilot"
        inputs = ("nowhere/at_all",)
        outputs = ("sightings", "status")

    problems = check_declarations(Bad)
    assert any("nowhere/at_all" in p for p in problems)
    assert any("'sightings'" in p for p in problems) and any("runtime's" in p for p in problems)


@pytest.mark.parametrize("render,marker", [(to_text, "edges"), (to_dot, "digraph qnav"),
                                           (to_mermaid, "flowchart LR")])
def test_the_graph_renders_as_text_dot_and_mermaid(render, marker):
    out = render(service_graph())
    assert marker in out and "coordinator" in out and "pilot" in out

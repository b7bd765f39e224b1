"""The router's access control is made from the topic table (blimp_core/bus/acl.py from topics.PUT_BY,
ANSWERED_BY): deploy/zenoh/acl.json5 is exactly what it makes, every identity it knows is one
deploy/make-certs.sh makes, and every output and answered request of every node of the shipped
deployments (built in-process: the nodes' own code) is one the node's identity may put or answer."""

from __future__ import annotations

import re

import pytest

from apps.cli.inprocess import members
from apps.cli.simrun import experiment_deployment
from blimp_core.base import config, topics
from blimp_core.bus import acl
from blimp_core.bus.harness import LocalGraph
from conftest import ROOT


def test_the_acl_file_is_the_one_the_topic_table_makes():
    assert (ROOT / "deploy" / "zenoh" / "acl.json5").read_text() == acl.acl_file(), (
        "deploy/zenoh/acl.json5 differs from the topic table: python -m blimp_core.bus.acl > deploy/zenoh/acl.json5")


def test_the_acl_knows_exactly_the_identities_make_certs_makes():
    script = (ROOT / "deploy" / "make-certs.sh").read_text()
    made = re.search(r"identities=\(([^)]*)\)", script).group(1).split()
    assert sorted(made) == sorted(acl.IDENTITIES)
    assert all(app in acl.NODES for apps in [*topics.PUT_BY.values(), *topics.ANSWERED_BY.values()] for app in apps)


def _key_of(topic_key: str) -> str:
    return topic_key if topic_key == topics.CLOCK else topic_key.split("/", 2)[2]


@pytest.mark.parametrize("name, sets", [
    ("sim", []), ("sim", ['radio_bridge.key_file="keys/v1.key"']), ("sim-prototype", []),
    ("sim-fleet", []), ("experiment", [])])
def test_every_node_puts_and_answers_only_what_its_identity_may(name, sets, tmp_path):
    if name == "experiment":
        deployment, _ = experiment_deployment(ROOT / "deploy" / "sim.toml", "altitude-steps")
    else:
        if sets:
            key = tmp_path / "keys" / "v1.key"
            key.parent.mkdir()
            key.write_text("00112233445566778899aabbccddeeff\n")
            sets = [f'radio_bridge.key_file="{key}"']
        deployment = config.load(ROOT / "deploy" / f"{name}.toml", sets)
    graph = LocalGraph(deployment, members(deployment, None), capture=False)
    seen = set()
    for node_name, node in graph.nodes.items():
        app = deployment.processes.get(node_name, {}).get("app", "plant_sim")  # the simulator's member is "sim"
        declared = node.declared()
        for out in declared["outputs"]:
            topic = _key_of(out)
            assert app in topics.PUT_BY.get(topic, ()), f"{node_name} ({app}) puts {topic}: not in topics.PUT_BY"
            seen.add(topic)
        for asked in declared["answers"]:
            topic = _key_of(asked)
            assert app in topics.ANSWERED_BY.get(topic, ()), f"{node_name} ({app}) answers {topic}: not in ANSWERED_BY"
    assert topics.RADIO_RX in seen and topics.CLOCK in seen

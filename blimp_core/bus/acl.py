"""The router's access control, made from the topic table (blimp_core/base/topics.py: PUT_BY,
ANSWERED_BY, SERVED_BY, ASKED_BY), so it cannot drift from what the nodes put: deploy/zenoh/acl.json5 is this
module's output (`python -m blimp_core.bus.acl > deploy/zenoh/acl.json5`; a test holds the two equal).

Every identity of the deployment's certificates is known to the router; default: deny. Each may
subscribe, ask for health, the launcher's status and the outputs SERVED_BY their apps, and receive
anything; each node may put its health
and hold its liveliness token; each app may put the topics PUT_BY gives it and nothing else; the
operator alone may send requests (the mission and fault commands, the launcher's kill), which only
their ANSWERED_BY apps may answer. `**/` in front of every key: a [zenoh] namespace prefixes them all.
"""

from __future__ import annotations

import json
import sys

from blimp_core.base import topics

# every identity deploy/make-certs.sh makes (a node's is its app; the router, the launcher, the CLI's
# operator, and observer: dashboards and tests, which may only read)
IDENTITIES = ("router", "launcher", "operator", "observer", "plant_sim", "mocap_bridge", "estimator", "sequencer",
              "altitude_controller", "planar_controller", "radio_bridge", "experiment", "teleop")
NODES = tuple(i for i in IDENTITIES if i not in ("router", "launcher", "operator", "observer"))


def _key(topic: str) -> str:
    return f"**/{topic}" if topic == topics.CLOCK else f"**/{topics.key('*', topic)}"


def access_control() -> dict:
    """Zenoh's access_control block for the stack's router."""
    rules = [
        {"id": "receive", "permission": "allow", "flows": ["egress"], "key_exprs": ["**"],
         "messages": ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
                      "declare_liveliness_subscriber", "liveliness_query"]},
        {"id": "read", "permission": "allow", "flows": ["ingress"], "key_exprs": ["**"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]},
        {"id": "ask-status", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": [_key(f"{topics.HEALTH}/*"), f"**/{topics.LAUNCHER}/*/*", *map(_key, topics.SERVED_BY)]},
        {"id": "be-a-node", "permission": "allow", "flows": ["ingress"],
         "messages": ["put", "declare_queryable", "reply", "liveliness_token"],
         "key_exprs": [_key(f"{topics.HEALTH}/*"), _key(f"{topics.ALIVE}/*")]},
        {"id": "be-the-launcher", "permission": "allow", "flows": ["ingress"], "messages": ["declare_queryable", "reply"],
         "key_exprs": [f"**/{topics.LAUNCHER}/**"]},
        {"id": "ask", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": [_key(t) for t in topics.ANSWERED_BY] + [f"**/{topics.launcher_key('*', '*', kill=True)}"]},
    ]
    subjects = [{"id": "known", "cert_common_names": list(IDENTITIES)}, {"id": "nodes", "cert_common_names": list(NODES)},
                {"id": "launcher", "cert_common_names": ["launcher"]},
                {"id": "askers", "cert_common_names": list(topics.ASKED_BY)}]
    policies = [{"rules": ["receive", "read", "ask-status"], "subjects": ["known"]},
                {"rules": ["be-a-node"], "subjects": ["nodes"]}, {"rules": ["be-the-launcher"], "subjects": ["launcher"]},
                {"rules": ["ask"], "subjects": ["askers"]}]
    for app in NODES:
        puts = [_key(t) for t, apps in topics.PUT_BY.items() if app in apps]
        answers = [_key(t) for table in (topics.ANSWERED_BY, topics.SERVED_BY) for t, apps in table.items() if app in apps]
        if not puts and not answers:
            continue
        subjects.append({"id": app, "cert_common_names": [app]})
        mine = []
        if puts:
            rules.append({"id": f"{app}-puts", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                          "key_exprs": puts})
            mine.append(f"{app}-puts")
        if answers:
            rules.append({"id": f"{app}-answers", "permission": "allow", "flows": ["ingress"],
                          "messages": ["declare_queryable", "reply"], "key_exprs": answers})
            mine.append(f"{app}-answers")
        policies.append({"rules": mine, "subjects": [app]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def acl_file() -> str:
    """deploy/zenoh/acl.json5 as it must be: a header, then the block (JSON, which is JSON5)."""
    head = ["// Zenoh access control of the blimp router ([router] acl), by certificate common name. Made by",
            "// `python -m blimp_core.bus.acl > deploy/zenoh/acl.json5` from blimp_core/base/topics.py (PUT_BY,",
            "// ANSWERED_BY, SERVED_BY, ASKED_BY): change who may put what there, not here (a test holds the two equal).",
            "// Every node runs in client mode, so all traffic crosses the router and this is enforced on all of it."]
    block = access_control()
    body = [f'  "enabled": {json.dumps(block["enabled"])},', f'  "default_permission": {json.dumps(block["default_permission"])},']
    for part in ("rules", "subjects", "policies"):
        body.append(f'  "{part}": [')
        body += [f"    {json.dumps(item)}," for item in block[part]]
        body.append("  ],")
    return "\n".join(head + ["{"] + body + ["}"]) + "\n"


if __name__ == "__main__":
    sys.stdout.write(acl_file())

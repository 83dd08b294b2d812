"""A Zenoh router ACL with one identity per reader and per robot, from site documents.

``rfidloc zenoh-acl SITE.yaml... --template ROUTER.json5 -o router.json5`` writes the
template router config (TLS, the user/password dictionary, the service and consumer rules)
with its role-wide input publishers replaced: reader ``R`` of site ``S`` is user
``S/reader/R`` and may put only ``rfid/v1/S/reads/R`` and announce only
``rfid/v1/S/alive/reader/R``; robot ``B`` is user ``S/robot/B`` and may put only
``rfid/v1/S/odom/B`` plus the keys of the readers it carries (one process on a robot
usually bridges both). No identity may write another's keys. Users the template grants
every input (its ``publish-inputs`` rule, e.g. the demo's emulator) keep that grant only
with ``--keep-role-publishers``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rfidloc import wire
from rfidloc.sites import Site

ROLE_RULE = "publish-inputs"
"""The template's rule letting a whole role publish every site's inputs."""
SEE_RULE = "see-input-subscribers"
"""The template's rule letting publishers learn of the service's subscription."""
SECTIONS = ("mode", "listen", "connect", "scouting", "transport")
"""The template's top-level sections copied as they are."""


def identities(sites: Sequence[Site]) -> dict[str, list[str]]:
    """``user -> key expressions it may publish`` for every reader and robot of ``sites``.

    Raises ValueError for an id a user/password dictionary cannot hold (``:``)."""
    users: dict[str, list[str]] = {}
    for site in sites:
        s = site.name
        for reader in site.readers:
            users[f"{s}/reader/{reader.id}"] = [
                wire.reads_key(s, reader.id),
                f"{wire.PREFIX}/{s}/alive/reader/{reader.id}",
            ]
        for robot in site.robots:
            users[f"{s}/robot/{robot.id}"] = [wire.odom_key(s, robot.id)] + [
                key
                for reader in site.readers
                if reader.robot == robot.id
                for key in users[f"{s}/reader/{reader.id}"]
            ]
    bad = [u for u in users if ":" in u]
    if bad:
        raise ValueError(f"ids with ':' cannot be user names: {', '.join(bad)}")
    return users


def access_control(
    template: dict[str, Any], sites: Sequence[Site], *, keep_role_publishers: bool = False
) -> dict[str, Any]:
    """The template's ``access_control`` with one publish rule, subject and policy per
    identity of :func:`identities` (the template's role-wide input publishers dropped
    unless ``keep_role_publishers``)."""
    rules, subjects, policies = (
        list(template.get(k, [])) for k in ("rules", "subjects", "policies")
    )
    if not any(r["id"] == SEE_RULE for r in rules):
        raise ValueError(f"the template has no {SEE_RULE!r} rule")
    if not keep_role_publishers:
        dropped = {s for p in policies if ROLE_RULE in p["rules"] for s in p["subjects"]}
        rules = [r for r in rules if r["id"] != ROLE_RULE]
        policies = [p for p in policies if ROLE_RULE not in p["rules"]]
        subjects = [s for s in subjects if s["id"] not in dropped]
    for i, (user, keys) in enumerate(identities(sites).items()):
        rule, subject = f"publish-own-{i}", f"source-{i}"
        rules.append({"id": rule, "messages": ["put", "liveliness_token"], "flows": ["ingress"],
                      "permission": "allow", "key_exprs": keys})  # fmt: skip
        subjects.append({"id": subject, "usernames": [user]})
        policies.append({"id": f"own-keys-{i}", "rules": [rule, SEE_RULE], "subjects": [subject]})
    return template | {"rules": rules, "subjects": subjects, "policies": policies}


def router_config(
    template_file: str | Path, sites: Sequence[Site], *, keep_role_publishers: bool = False
) -> dict[str, Any]:
    """The whole router config: the template's :data:`SECTIONS` and :func:`access_control`."""
    import zenoh

    conf = zenoh.Config.from_file(str(template_file))
    out = {k: json.loads(conf.get_json(k)) for k in SECTIONS}
    acl = json.loads(conf.get_json("access_control"))
    out["access_control"] = access_control(acl, sites, keep_role_publishers=keep_role_publishers)
    return out

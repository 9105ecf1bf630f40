"""SROS2 (DDS-Security) access control of the graph, generated from the topic table.

Each process runs in an enclave whose permissions allow exactly the topics, services and actions its roles use
(the ``publishers`` / ``subscribers`` columns of :data:`topics.TOPICS`, the rows of :data:`topics.SERVICES`; the
recorder enclave subscribes to every recorded row), plus what every rclpy node creates (``/rosout``,
``/parameter_events``, ``/clock``, its parameter and type-description services); everything else is denied.
The output is an SROS2 policy file (``policy.xsd`` 0.2.0) for ``ros2 security create_permission``
(scripts/sros2_keystore.sh); a graph in a namespace has its enclaves and names under it::

    python -m incision_planner.ros.security --workers 2 --output policy.xml [--namespace /or2] [--list-enclaves]
"""

from __future__ import annotations

import argparse
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path
from typing import NamedTuple

from . import topics

ROOT_ENCLAVE = "/incision_planner"
RECORDER = topics.RECORDER  # subscribes to every recorded row of the topic table

# What every rclpy node uses (the sros2 templates' common/node/*.xml), relative names expanded per node.
NODE_PUBLISHES = ("/rosout", "/parameter_events")
NODE_SUBSCRIBES = ("/parameter_events", "/clock")
NODE_SERVICES = ("~/describe_parameters", "~/get_parameter_types", "~/get_parameters", "~/list_parameters",
                 "~/set_parameters", "~/set_parameters_atomically", "~/get_type_description")


class NodeRoles(NamedTuple):
    """A node of an enclave's process and the roles whose topics and services it uses."""

    name: str
    roles: tuple[str, ...]


class Enclave(NamedTuple):
    """One process identity (DDS participant): its enclave path and its nodes."""

    path: str
    nodes: tuple[NodeRoles, ...]


def enclave_path(name: str, namespace: str = "/") -> str:
    """The enclave path of a process kind (``planner``, ``simulator``, ...) of the graph in ``namespace``, as the
    launch file passes it: ``/incision_planner/planner``, ``/or2/incision_planner/planner``."""
    return topics.qualified(f"{ROOT_ENCLAVE.lstrip('/')}/{name}", namespace)


def enclaves(workers: int, namespace: str = "/") -> tuple[Enclave, ...]:
    """The graph's enclaves for ``workers`` simulator processes (node names ``simulator_1`` ...) in ``namespace``.

    The planner's recorder is a process of its own (``planner_recorder``, started by the planner with the
    recorder's enclave), beside rosbag2's recorder.
    """
    if workers < 1:
        raise ValueError(f"workers: need at least 1 simulator, got {workers}")
    def single(kind: str, role: str, *names: str) -> Enclave:
        return Enclave(enclave_path(kind, namespace), tuple(NodeRoles(name, (role,)) for name in names))

    return (
        single("planner", topics.PLANNER, "planner"),
        single("simulator", topics.SIMULATOR, *(f"simulator_{k + 1}" for k in range(workers))),
        single("scorer", topics.SCORER, "scorer"),
        single("recorder", RECORDER, "planner_recorder", "rosbag2_recorder"),
        single("client", topics.CLIENT, "plan_client", "bag_replay"),
        single("viewer", topics.VIEWER, "rviz", "foxglove_bridge"),
    )


class Access(NamedTuple):
    """Names a set of roles may use: topics published / subscribed, services served / called, actions executed
    (served) / called."""

    publish: tuple[str, ...]
    subscribe: tuple[str, ...]
    reply: tuple[str, ...]
    request: tuple[str, ...]
    execute: tuple[str, ...] = ()
    call: tuple[str, ...] = ()


def access(roles: Iterable[str], namespace: str = "/") -> Access:
    """The graph's topics and services that ``roles`` use, in table order, fully qualified in ``namespace``."""
    wanted = set(roles)
    unknown = wanted - set(topics.ROLES)
    if unknown:
        raise ValueError(f"roles: unknown {sorted(unknown)} (known: {', '.join(topics.ROLES)})")
    def names(rows: Iterable[topics.Topic | topics.Service]) -> tuple[str, ...]:
        return tuple(topics.qualified(row.name, namespace) for row in rows)

    return Access(
        publish=names(t for t in topics.TOPICS if wanted & set(t.publishers)),
        subscribe=names(t for t in topics.TOPICS if (RECORDER in wanted and t.recorded) or wanted & set(t.subscribers)),
        reply=names(s for s in topics.SERVICES if not s.action and wanted & set(s.servers)),
        request=names(s for s in topics.SERVICES if not s.action and wanted & set(s.clients)),
        execute=names(s for s in topics.SERVICES if s.action and wanted & set(s.servers)),
        call=names(s for s in topics.SERVICES if s.action and wanted & set(s.clients)),
    )


def _allow(profile: ET.Element, kind: str, names: tuple[str, ...], *permissions: str) -> None:
    """A ``<topics|services|actions publish|subscribe|reply|request|execute|call="ALLOW">`` group of ``names``
    (none if empty)."""
    if names:
        group = ET.SubElement(profile, kind, dict.fromkeys(permissions, "ALLOW"))
        for name in names:
            ET.SubElement(group, kind[:-1]).text = name


def policy(workers: int, namespace: str = "/") -> ET.ElementTree:
    """The SROS2 policy document of the whole graph in ``namespace`` (one profile per node)."""
    root = ET.Element("policy", version="0.2.0")
    enclaves_element = ET.SubElement(root, "enclaves")
    for enclave in enclaves(workers, namespace):
        profiles = ET.SubElement(ET.SubElement(enclaves_element, "enclave", path=enclave.path), "profiles")
        for node in enclave.nodes:
            granted = access(node.roles, namespace)
            profile = ET.SubElement(profiles, "profile", ns=namespace, node=node.name)
            _allow(profile, "topics", NODE_PUBLISHES, "publish")
            _allow(profile, "topics", NODE_SUBSCRIBES, "subscribe")
            _allow(profile, "services", NODE_SERVICES, "reply", "request")
            _allow(profile, "topics", granted.publish, "publish")
            _allow(profile, "topics", granted.subscribe, "subscribe")
            _allow(profile, "services", granted.reply, "reply")
            _allow(profile, "services", granted.request, "request")
            _allow(profile, "actions", granted.execute, "execute")
            _allow(profile, "actions", granted.call, "call")
    tree = ET.ElementTree(root)
    ET.indent(tree)
    return tree


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=2, help="simulator processes (as the launch file's workers)")
    parser.add_argument("--output", type=Path, required=True, help="policy file to write")
    parser.add_argument("--namespace", default="/", help="the graph's namespace (as the launch file's namespace)")
    parser.add_argument("--list-enclaves", action="store_true", help="print the enclave paths, one per line")
    args = parser.parse_args(argv)
    try:
        if not args.namespace.startswith("/"):
            raise ValueError(f"--namespace: must be absolute (start with /), got {args.namespace!r}")
        args.namespace = "/" + args.namespace.strip("/")
        tree = policy(args.workers, args.namespace)
    except ValueError as error:
        parser.error(str(error))
    args.output.parent.mkdir(parents=True, exist_ok=True)
    tree.write(args.output, encoding="UTF-8", xml_declaration=True)
    if args.list_enclaves:
        print("\n".join(e.path for e in enclaves(args.workers, args.namespace)))


if __name__ == "__main__":
    main()

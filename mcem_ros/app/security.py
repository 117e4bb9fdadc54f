"""SROS2 permissions of a run: every node gets exactly the topics and services it uses.

``mcem security policy CONFIG [--workers K] [--processes] [--set ...] [--out FILE]`` writes an
SROS2 policy (sros2's policy XML format, version 0.2.0) for the nodes that `mcem run` starts
with the same arguments, in the enclaves it starts them in
(:func:`mcem_ros.app.launch.enclave_of`): with
``--processes`` one enclave per node (``/mcem_ros/<namespace>/<node>``), composed one enclave for
the `mcem run` process (``/mcem_ros/mcem_run``) holding the profiles of all its nodes (a realtime
controller in a process of its own has its own). ``ros2 security generate_artifacts -k KEYSTORE
-p POLICY`` turns it into a keystore with the enclaves and their signed permissions
(docs/security.md). Topic names are written fully qualified, node-private services as ``~/...``.
"""
from __future__ import annotations

import argparse
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcem_ros.app.launch import MONITOR, RUN_ENCLAVE, enclave_of, realtime_isolation
from mcem_ros.app.run import RunPlan

#: what every ROS 2 node publishes and serves (logging, parameter events, its parameter and
#: type description services)
BUILTIN_PUBLISH = ("/rosout", "/parameter_events")
BUILTIN_REPLY = ("~/describe_parameters", "~/get_parameter_types", "~/get_parameters",
                 "~/get_type_description", "~/list_parameters", "~/set_parameters",
                 "~/set_parameters_atomically")
#: the sets of a profile, with the element and attribute sros2 writes each as
KINDS = (("publish", "topics", "topic"), ("subscribe", "topics", "topic"),
         ("reply", "services", "service"), ("request", "services", "service"))


@dataclass
class Profile:
    """One node's endpoints: fully qualified names per kind (publish, subscribe, reply, request)."""

    namespace: str
    node: str
    enclave: str
    names: dict[str, set[str]] = field(default_factory=lambda: {k: set() for k, _, _ in KINDS})


def resolve(namespace: str, name: str) -> str:
    """A topic or service name as ROS 2 resolves it in ``namespace`` (no remapping)."""
    if name.startswith("/"):
        return name
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{name}"


def node_endpoints(plan: Any, workers: list[str]) -> dict[str, set[str]]:
    """The topics and services the node of ``plan`` (a NodePlan of `mcem run`) uses, resolved in
    its namespace; ``workers``: the run's worker namespaces. Built-in endpoints not included."""
    ns, p = plan.namespace, plan.params
    out: dict[str, set[str]] = {k: set() for k, _, _ in KINDS}

    def add(kind: str, *names: str, where: str = ns) -> None:
        out[kind].update(resolve(where, n) for n in names)

    if plan.name == "learner":
        add("publish", "stats")
        for w in p.get("workers", workers) or [""]:
            pre = f"{w.rstrip('/')}/" if w else ""
            add("publish", pre + "policy", pre + "assignments")
            add("subscribe", pre + "steps", pre + "reward", pre + "episode")
            if p.get("wait_recorded"):
                add("subscribe", pre + "recorded")  # the recorder's acknowledgments
            if p.get("live") and p.get("task") == "robba":
                add("subscribe", pre + "imu")  # the live view's tilt channel
    elif plan.name == "controller":
        add("publish", "command", "steps", "episode")
        add("subscribe", "policy", "state", "estop")
        add("request", "reset")
    elif plan.name.endswith("_sim"):
        add("publish", "state", "reward")
        if p.get("mode", "lockstep") == "lockstep":
            add("publish", "/clock")
        if plan.name == "robba_sim":
            add("publish", "imu", "joint_states")
        add("subscribe", "command")
        add("reply", "reset")
    elif plan.name == "reward":
        add("publish", "reward")
        add("subscribe", "state")
    elif plan.name == "tilt_estimator":
        add("publish", "state")
        add("subscribe", "imu", "joint_states", "episode")
    elif plan.name == "recorder":
        from mcem_ros.nodes.recorder import DEFAULT_TOPICS, LEARNER_TOPICS, parse_topic  # rclpy: not for a policy
        for w in p.get("namespaces", [""]) or [""]:
            names = [parse_topic(entry)[0] for entry in p.get("topics", list(DEFAULT_TOPICS))]
            for name in names:
                add("subscribe", name, where=ns if not w or name in LEARNER_TOPICS else w)
            if "episode" in names:  # it acknowledges the episodes it holds complete
                add("publish", "recorded", where=w or ns)
    else:
        raise ValueError(f"no permissions known for node '{plan.name}'")
    rules = dict(r.split(":=", 1) for r in getattr(plan, "remaps", []))  # a driver's own names
    return {k: {rules.get(n, n) for n in names} for k, names in out.items()}


def run_profiles(opts: RunPlan) -> list[Profile]:
    """The profile of every node `mcem run` starts with ``opts``, in its enclave."""
    profiles = []
    for plan in opts.nodes:
        own = opts.processes or realtime_isolation(plan) == "process"
        prof = Profile(plan.namespace or "/", plan.name,
                       enclave_of(plan.name, plan.namespace) if own else RUN_ENCLAVE)
        for kind, names in node_endpoints(plan, opts.workers).items():
            prof.names[kind] |= names
        profiles.append(prof)
    external = opts.driver == "external"
    if opts.processes or external:  # the `mcem run` process itself
        mon = Profile("/", MONITOR, RUN_ENCLAVE)
        if opts.processes:  # progress from `stats`, start from `policy`
            mon.names["subscribe"] |= {"/stats", resolve(opts.workers[0], "policy")}
        if external:  # it asks whether each driver serves `reset` before the run begins
            mon.names["request"] |= {n.name for n in opts.driver_needs() if n.kind == "service"}
        profiles.append(mon)
    return profiles


def policy_xml(profiles: list[Profile], command: str = "") -> str:
    """The SROS2 policy document of ``profiles`` (enclaves in order of first use)."""
    root = ET.Element("policy", version="0.2.0")
    enclaves = ET.SubElement(root, "enclaves")
    by_enclave: dict[str, ET.Element] = {}
    for prof in profiles:
        if prof.enclave not in by_enclave:
            enc = ET.SubElement(enclaves, "enclave", path=prof.enclave)
            by_enclave[prof.enclave] = ET.SubElement(enc, "profiles")
        el = ET.SubElement(by_enclave[prof.enclave], "profile", ns=prof.namespace, node=prof.node)
        for kind, group, item in KINDS:
            names = sorted(prof.names[kind])
            if names:
                sub = ET.SubElement(el, group, {kind: "ALLOW"})
                for n in names:
                    ET.SubElement(sub, item).text = n
        el.append(ET.Comment(" every ROS 2 node: logging, parameter events, parameter and type "
                             "description services "))
        sub = ET.SubElement(el, "topics", publish="ALLOW")
        for n in BUILTIN_PUBLISH:
            ET.SubElement(sub, "topic").text = n
        sub = ET.SubElement(el, "services", reply="ALLOW")
        for n in BUILTIN_REPLY:
            ET.SubElement(sub, "service").text = n
    ET.indent(root, space="  ")
    head = '<?xml version="1.0" encoding="UTF-8"?>\n'
    if command:  # (an XML comment may not hold "--")
        head += (f"<!-- written by {command.replace('--', '')}: every node of that run gets exactly "
                 f"what it uses -->\n")
    return head + ET.tostring(root, encoding="unicode") + "\n"


def read_policy(text: str) -> list[Profile]:
    """The profiles of an SROS2 policy document, names resolved as sros2 does (relative to the
    profile's namespace, ``~`` to the node's private namespace)."""
    root = ET.fromstring(text)
    if root.tag != "policy" or root.get("version") != "0.2.0":
        raise ValueError("not an SROS2 policy of version 0.2.0")
    out = []
    for enc in root.iter("enclave"):
        for el in enc.iter("profile"):
            ns, node = el.get("ns", ""), el.get("node", "")
            prof = Profile(ns, node, enc.get("path", ""))
            for kind, group, item in KINDS:
                for sub in el.findall(group):
                    if sub.get(kind) == "ALLOW":
                        for n in sub.findall(item):
                            name = (n.text or "").strip()
                            prof.names[kind].add(resolve(resolve(ns, node), name[2:]) if name.startswith("~/")
                                                 else resolve(ns, name))
            out.append(prof)
    return out


# -- the command ---------------------------------------------------------------------------------
def add_commands(sub: Any) -> None:
    """`mcem security policy` on the `mcem` command's subparsers."""
    sec = sub.add_parser("security", help="SROS2 permissions of a run",
                         description="SROS2 (DDS Security) support; see docs/security.md")
    verbs = sec.add_subparsers(dest="verb", metavar="VERB")
    verbs.required = True
    pol = verbs.add_parser("policy", help="the SROS2 policy of the nodes `mcem run` starts",
                           description="Write the SROS2 policy (XML) that gives each node of the run "
                                       "exactly the topics and services it uses, in the enclaves "
                                       "`mcem run` starts it in. Feed it to `ros2 security "
                                       "generate_artifacts -k KEYSTORE -p POLICY`.")
    pol.add_argument("config", help="config/<task>.yaml")
    pol.add_argument("--workers", default=None, metavar="K|NS,NS...",
                     help="as for mcem run: K controller+sim pairs (/w0..), or the namespaces of your "
                          "robots, e.g. /robot1,/robot2 (default: mcem_run.workers, else 1)")
    pol.add_argument("--processes", action="store_true",
                     help="one enclave per node, as `mcem run --processes` starts them")
    pol.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                     help="as for mcem run")
    pol.add_argument("--algorithm", choices=("mcem", "power", "cma"), default=None)
    pol.add_argument("--no-bag", action="store_true", help="without the recorder")
    pol.add_argument("--live", action="store_true", help="with the learner's live view")
    pol.add_argument("--out", default=None, metavar="FILE", help="write here (default: standard output)")
    pol.set_defaults(func=_policy)


def _policy(args: argparse.Namespace) -> int:
    run_args = argparse.Namespace(
        config=args.config, resume=None, bags=None, set=list(args.set), algorithm=args.algorithm,
        horizon=None, seed=None, iterations=1, workers=args.workers, processes=args.processes,
        out=None, no_bag=args.no_bag, executor="events", quiet=True, live="8765" if args.live else None)
    opts = RunPlan.from_args(run_args)
    command = " ".join(["mcem security policy", args.config]
                       + ([f"--workers {args.workers}"] if args.workers is not None else [])
                       + (["--processes"] if args.processes else [])
                       + [f"--set {s}" for s in args.set]
                       + ([f"--algorithm {args.algorithm}"] if args.algorithm else [])
                       + (["--no-bag"] if args.no_bag else []) + (["--live"] if args.live else []))
    text = policy_xml(run_profiles(opts), command)
    if args.out:
        Path(args.out).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


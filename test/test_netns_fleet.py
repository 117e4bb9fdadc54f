"""A fleet whose robots are on other machines: each worker's driver and controller in a network
namespace of its own, the learner in another, joined by a bridge (docs/robot.md, "Robots on
other machines").

The test makes every namespace itself: three "computers" (the learner's and one per worker), each
with its own loopback and one veth link, whose other end sits in a fourth namespace that holds
only the bridge. Both ends of every veth are in namespaces of the test, the addresses are
link-local (169.254.0.0/16) and there is no route but to that link, so nothing reaches the host's
interfaces. Fast DDS runs with UDP only (no shared memory, which would pass data beside the
network between processes of one host) and ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET on the test's
domain. The nodes are the real executables with the command lines and parameter file that
`mcem run --processes` uses; the run ends with the θ of the same run on one host (the batch
learner, which the composed `mcem run` equals bit for bit: test_stack.py).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Dict, Iterator, List

import pytest

from conftest import Processes, wait_for
from mcem_ros.app.launch import node_command
from mcem_ros.app.run import RunPlan, params_file
from mcem_ros.app.runfolder import checkpoint_results
from helpers import batch_thetas, run_args

#: the learner's computer and one per worker: namespace role -> link-local address
HOSTS = {"learner": "169.254.29.1", "w0": "169.254.29.2", "w1": "169.254.29.3"}
ITERATIONS, EPISODES = 2, 10


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)


class Net:
    """Network namespaces of this test: one per host and one holding the bridge; the node
    processes started in them are ended (by process group) before the namespaces go."""

    def __init__(self) -> None:
        tag = f"mcem{os.getpid() % 100000}"
        self.hub = f"{tag}-hub"
        self.ns = {role: f"{tag}-{role}" for role in HOSTS}
        self.made: List[str] = []
        self.procs = Processes()

    def up(self) -> None:
        for name in (self.hub, *self.ns.values()):
            r = _ip("netns", "add", name)
            if r.returncode != 0:
                raise OSError(r.stderr.strip() or f"ip netns add {name} failed")
            self.made.append(name)
        hub = ["-n", self.hub]
        self._run(*hub, "link", "set", "lo", "up")
        self._run(*hub, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")
        for i, (role, addr) in enumerate(HOSTS.items()):
            ns = self.ns[role]
            # both ends are made inside namespaces of the test: one in the hub, one in the host
            self._run(*hub, "link", "add", f"p{i}", "type", "veth", "peer", "name", "eth0", "netns", ns)
            self._run(*hub, "link", "set", f"p{i}", "master", "br0")
            self._run(*hub, "link", "set", f"p{i}", "up")
            self._run("-n", ns, "link", "set", "lo", "up")
            self._run("-n", ns, "addr", "add", f"{addr}/16", "dev", "eth0")
            self._run("-n", ns, "link", "set", "eth0", "up")
            # DDS discovery multicast goes out on the link (there is no default route)
            self._run("-n", ns, "route", "add", "224.0.0.0/4", "dev", "eth0")
        self._run(*hub, "link", "set", "br0", "up")

    def _run(self, *args: str) -> None:
        r = _ip(*args)
        assert r.returncode == 0, f"ip {' '.join(args)}: {r.stderr.strip()}"

    def start(self, role: str, args: List[str], log: Path, env: Dict[str, str]) -> subprocess.Popen:
        """``args`` run in the namespace of ``role`` with ``env`` added, output to ``log``."""
        with open(log, "w") as out:
            return self.procs.start(["ip", "netns", "exec", self.ns[role], *args], env=env,
                                    stdout=out, stderr=subprocess.STDOUT)

    def rx_bytes(self) -> Dict[str, int]:
        """Bytes each host sent into the bridge (what its veth end in the hub received)."""
        r = _ip("-n", self.hub, "-s", "-j", "link", "show")
        links = {link["ifname"]: link for link in json.loads(r.stdout)}
        return {role: int(links[f"p{i}"]["stats64"]["rx"]["bytes"]) for i, role in enumerate(HOSTS)}

    def down(self) -> None:
        try:
            self.procs.stop_all()
        finally:
            for name in reversed(self.made):
                _ip("netns", "del", name)  # the veths and the bridge go with them


@pytest.fixture
def net() -> Iterator[Net]:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2's `ip`")
    n = Net()
    try:
        try:
            n.up()
        except OSError as exc:
            pytest.skip(f"cannot create network namespaces: {exc}")
        yield n
    finally:
        n.down()


def _discovery_server(net: Net, log: Path) -> Dict[str, str]:
    """The wheels' Fast DDS discovery server on the learner's computer (docs/robot.md); the
    environment that makes the nodes its clients."""
    venv = Path(sys.executable).parent.parent
    libs = [str(venv / "lib"), *map(str, venv.glob("lib/python3*/site-packages/ros_fastdds.libs"))]
    server = venv / "bin" / "fast-discovery-server"
    if not server.exists():
        pytest.skip(f"no {server} in this environment")
    net.start("learner", [str(server), "42", "-l", HOSTS["learner"], "-p", "11811"], log,
              {"LD_LIBRARY_PATH": ":".join(libs)})
    return {"ROS_DISCOVERY_SERVER": f"{HOSTS['learner']}:11811"}


@pytest.mark.parametrize("discovery", ["subnet", "static", "server"])
def test_fleet_across_network_namespaces_equals_the_one_host_run(tmp_path, net, discovery):
    opts = RunPlan.from_args(run_args(tmp_path / "run", workers=2, iterations=ITERATIONS, set=[
        f"learner.episodes_per_iteration={EPISODES}", "mcem_run.evaluation={runs: 0}"]))
    opts.out.mkdir(parents=True)
    plans = opts.nodes
    assert [(p.namespace, p.name) for p in plans] == [
        ("", "learner"), ("/w0", "mdp2d_sim"), ("/w0", "controller"),
        ("/w1", "mdp2d_sim"), ("/w1", "controller")]
    pfile = params_file(plans, opts.out / "params.yaml")  # what `mcem run --processes` writes
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
    if discovery == "static":  # no multicast: this computer and the peers named by address
        env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS=";".join(HOSTS.values()))
    if discovery == "server":
        env.update(_discovery_server(net, tmp_path / "discovery_server.log"))
    procs = {}
    for p in plans:  # each worker's driver and controller on its own computer
        role = p.namespace.strip("/") or "learner"
        tag = f"{role}_{p.name}"
        procs[tag] = net.start(role, node_command(p, pfile), tmp_path / f"{tag}.log", env)
    learner = procs["learner_learner"]

    def alive() -> bool:
        gone = [t for t, pr in procs.items() if pr.poll() is not None and t != "learner_learner"]
        assert not gone, f"{gone[0]} exited: {(tmp_path / f'{gone[0]}.log').read_text()[-2000:]}"
        return True
    wait_for(lambda: alive() and learner.poll() is not None, 120, "the learner to finish")
    assert learner.returncode == 0, (tmp_path / "learner_learner.log").read_text()[-2000:]
    done, results = checkpoint_results(opts.out)
    assert done == ITERATIONS and results is not None
    # bit for bit the run on one host
    assert [r.theta.tolist() for r in results] == batch_thetas(ITERATIONS, n=EPISODES)
    # the data went over the links: each worker sent its steps (10 episodes of ~100 steps
    # between them, some 300 bytes each) through the bridge, not through shared memory
    sent = net.rx_bytes()
    assert sent["w0"] + sent["w1"] > 200_000, sent

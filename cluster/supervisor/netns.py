"""Network namespaces as test hosts: `rafting-cluster up --netns`.

Topology (a bridge in a run-owned namespace):

    root namespace                 <p>-hub namespace             <p>-n<i> namespaces
    supervisor, CLI verbs          bridge <p>b0                  one agent each
    <p>-s 198.18.X.254/24  ==veth==  <p>-hs (port of <p>b0)
                                     <p>h0 (port)  ==veth==  <p>n0 198.18.X.1/24
                                     <p>h1 (port)  ==veth==  <p>n1 198.18.X.2/24
                                     ...

Every agent lives in a namespace of its own, with one interface and one
address; the agents reach each other through the bridge, and the supervisor
(which stays in the root namespace, so every CLI verb run from an ordinary
shell keeps working) reaches them through its own veth into the same bridge.
`<p>` is `rft` plus five random hex digits, unique per run, so parallel runs
never collide; every namespace and link of the run carries it.

Addresses.  Only from 198.18.0.0/15, the block RFC 2544 reserves for
benchmarking networks (never routed on the Internet); each run takes one /24
of it (198.18.X.0/24: node i at .i+1, the supervisor at .254).  `up` refuses
to start when any address or route of the root namespace other than another
rafting run's overlaps the block, and takes a /24 no other run holds.
Nothing leaves the run: the agents' namespaces have no default route (only
the connected /24) and forward nothing, the hub has no address at all, and
forwarding is switched off on the supervisor's interface.

Faults are facts of the network, not promises of the nodes.  The
supervisor keeps who hears whom (cluster/supervisor/reach.py) and `Network.apply` puts
every port where that says, whatever it held before (a partition replaces
the one before it), then reads the ports back from the kernel:
- a group of one (`isolate N`, `partition N`): node N's bridge port is taken
  down (its interface loses carrier; its TCP connections hang, as a pulled
  cable makes them);
- larger groups (`partition A,B C,D,E`): their ports on separate bridges
  (<p>b0 keeps the largest group and the supervisor's port; the others get
  <p>b1, <p>b2, ...), so each group hears itself only -- and the supervisor
  sees only the group on <p>b0;
- `heal`: every port back on <p>b0 and up.

Life.  `up` writes the plan (prefix, subnet, addresses) to `netns.json` in
the run directory; the supervisor creates the namespaces and links before it
starts the nodes and deletes them when it stops.  A reaper process
(`python -m cluster.supervisor.netns reap`) outlives a SIGKILLed supervisor: it stops
whatever is left of the nodes (they follow their parent on their own; a
stopped one is resumed and stopped), then deletes what the run made.
`down` deletes whatever is still left.
Deleting a link removes both ends of the veth pair; deleting a namespace
removes what remains in it.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import os
import re
import secrets
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)

BLOCK = ipaddress.ip_network("198.18.0.0/15")  # RFC 2544: benchmarking, never routed
PREFIX_RE = re.compile(r"^rft[0-9a-f]{5}$")
SUPERVISOR_HOST = 254
STATE_FILE = "netns.json"
REAPER_PID_FILE = "netns-reaper.pid"


class NetnsError(Exception):
    """Namespaces cannot be made here, or the address block is taken."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise NetnsError(f"`ip {' '.join(args)}` failed: {proc.stderr.strip() or proc.returncode}")
    return proc


def unavailable() -> str | None:
    """Why network namespaces cannot be made here (None when they can)."""
    if sys.platform != "linux":
        return "network namespaces need Linux"
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    probe = f"rftprobe{os.getpid()}"
    proc = _ip("netns", "add", probe, check=False)
    if proc.returncode != 0:
        return (f"cannot create a network namespace (needs root or CAP_NET_ADMIN and CAP_SYS_ADMIN): "
                f"{proc.stderr.strip()}")
    _ip("netns", "delete", probe, check=False)
    return None


def require() -> None:
    reason = unavailable()
    if reason:
        raise NetnsError(f"--netns: {reason}")


# --- the address block ----------------------------------------------------------------


def _root_networks() -> list[tuple[ipaddress.IPv4Network, str]]:
    """Every IPv4 address and route of the root namespace, with where it is."""
    out = []
    for line in _ip("-o", "-4", "addr", "show").stdout.splitlines():
        parts = line.split()
        if "inet" in parts:
            dev = parts[1]
            out.append((ipaddress.ip_network(parts[parts.index("inet") + 1], strict=False), dev))
    for line in _ip("-4", "route", "show", "table", "all").stdout.splitlines():
        parts = line.split()
        if not parts:
            continue
        dest = parts[1] if parts[0] in ("local", "broadcast", "unicast", "blackhole", "unreachable",
                                        "prohibit", "multicast", "anycast") else parts[0]
        if dest == "default":
            continue  # a default route says nothing about who holds the block
        dev = parts[parts.index("dev") + 1] if "dev" in parts else "(no device)"
        try:
            out.append((ipaddress.ip_network(dest, strict=False), dev))
        except ValueError:
            continue
    return out


def _ours(dev: str) -> bool:
    """A rafting run's supervisor interface (another run's /24, not a stranger's)."""
    return dev.endswith("-s") and bool(PREFIX_RE.match(dev[:-2]))


def pick_subnet(rng=secrets.SystemRandom()) -> ipaddress.IPv4Network:
    """A free /24 of the block; refuses when anyone but a rafting run uses the block."""
    taken = set()
    for net, dev in _root_networks():
        if not net.overlaps(BLOCK) or net.prefixlen == 0:  # a default route holds nothing
            continue
        if not _ours(dev):
            raise NetnsError(f"the address block {BLOCK} (RFC 2544, used by --netns) is already in use on this "
                             f"host: {net} on {dev}; refusing to start")
        taken.add(ipaddress.ip_network(f"{net.network_address}/24", strict=False))
    free = [s for s in BLOCK.subnets(new_prefix=24) if s not in taken]
    if not free:
        raise NetnsError(f"every /24 of {BLOCK} is held by another rafting run")
    return rng.choice(free)


# --- the network of one run -------------------------------------------------------------


@dataclass
class Network:
    prefix: str
    subnet: ipaddress.IPv4Network
    port: int
    nodes: list[int] = field(default_factory=list)  # ids whose namespace and link exist
    groups: list[list[int]] = field(default_factory=list)  # who hears whom, as the links were last put
    bridges: int = 1
    created: bool = False

    # --- naming -------------------------------------------------------------------

    @classmethod
    def plan(cls, port: int) -> "Network":
        return cls(prefix="rft" + secrets.token_hex(3)[:5], subnet=pick_subnet(), port=port)

    @property
    def hub(self) -> str:
        return f"{self.prefix}-hub"

    def namespace(self, node: int) -> str:
        return f"{self.prefix}-n{node}"

    def port_link(self, node: int) -> str:
        return f"{self.prefix}h{node}"  # the node's port on the bridge (in the hub)

    def node_link(self, node: int) -> str:
        return f"{self.prefix}n{node}"  # the node's interface (in its namespace)

    def bridge(self, k: int = 0) -> str:
        return f"{self.prefix}b{k}"

    @property
    def root_link(self) -> str:
        return f"{self.prefix}-s"

    def host(self, node: int) -> str:
        if not 0 <= node < SUPERVISOR_HOST - 1:
            raise NetnsError(f"node {node}: a /24 holds nodes 0..{SUPERVISOR_HOST - 2} only")
        return str(self.subnet.network_address + node + 1)

    def address(self, node: int) -> tuple[str, int]:
        return self.host(node), self.port

    @property
    def supervisor_host(self) -> str:
        return str(self.subnet.network_address + SUPERVISOR_HOST)

    def exec_prefix(self, node: int) -> list[str]:
        """The command prefix that runs a program on node `node`'s "host"."""
        return ["ip", "netns", "exec", self.namespace(node)]

    # --- state file -----------------------------------------------------------------

    def save(self, run_path: Path) -> None:
        state = {"prefix": self.prefix, "subnet": str(self.subnet), "port": self.port, "nodes": self.nodes,
                 "groups": self.groups, "bridges": self.bridges, "created": self.created}
        tmp = Path(run_path) / f".{STATE_FILE}.tmp"
        tmp.write_text(json.dumps(state, indent=1))
        os.replace(tmp, Path(run_path) / STATE_FILE)

    @classmethod
    def load(cls, run_path: Path) -> "Network | None":
        try:
            state = json.loads((Path(run_path) / STATE_FILE).read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            raise NetnsError(f"{run_path / STATE_FILE}: unreadable: {exc}") from None
        if not PREFIX_RE.match(str(state.get("prefix"))):
            raise NetnsError(f"{run_path / STATE_FILE}: not a rafting network (prefix {state.get('prefix')!r})")
        return cls(prefix=state["prefix"], subnet=ipaddress.ip_network(state["subnet"]), port=state["port"],
                   nodes=list(state.get("nodes", [])), groups=state.get("groups", []),
                   bridges=state.get("bridges", 1),
                   created=state.get("created", False))

    # --- making and unmaking ------------------------------------------------------------

    def create(self, nodes) -> None:
        """The hub, its bridge, the supervisor's link, and one namespace per node."""
        for net, dev in _root_networks():  # again: the block may have been taken since `up` planned
            if net.overlaps(self.subnet) and dev != self.root_link:
                raise NetnsError(f"{self.subnet} is in use on this host ({net} on {dev}); start again")
        self.created = True  # from here on, destroy() has something to do
        _ip("netns", "add", self.hub)
        _ip("-n", self.hub, "link", "set", "lo", "up")
        self._add_bridge(0)
        _ip("link", "add", self.root_link, "type", "veth", "peer", "name", f"{self.prefix}-hs", "netns", self.hub)
        _write_sysctl(f"net/ipv4/conf/{self.root_link}/forwarding", "0")
        _ip("addr", "add", f"{self.supervisor_host}/{self.subnet.prefixlen}", "dev", self.root_link)
        _ip("link", "set", self.root_link, "up")
        _ip("-n", self.hub, "link", "set", f"{self.prefix}-hs", "master", self.bridge(0), "up")
        for node in nodes:
            self.add_node(node)

    def _add_bridge(self, k: int) -> None:
        _ip("-n", self.hub, "link", "add", self.bridge(k), "type", "bridge", "stp_state", "0", "forward_delay", "0")
        _ip("-n", self.hub, "link", "set", self.bridge(k), "up")

    def add_node(self, node: int) -> None:
        """A new "host": a namespace with one interface on the bridge, no default route."""
        if node in self.nodes:
            return
        ns, hub = self.namespace(node), self.hub
        _ip("netns", "add", ns)
        self.nodes.append(node)
        _ip("-n", ns, "link", "set", "lo", "up")
        _ip("-n", hub, "link", "add", self.port_link(node), "type", "veth", "peer", "name", self.node_link(node),
            "netns", ns)
        _ip("-n", ns, "addr", "add", f"{self.host(node)}/{self.subnet.prefixlen}", "dev", self.node_link(node))
        _ip("-n", ns, "link", "set", self.node_link(node), "up")
        _ip("-n", hub, "link", "set", self.port_link(node), "master", self.bridge(0), "up")

    def destroy(self) -> list[str]:
        """Delete every link and namespace of the run; say what could not be."""
        problems = []
        _ip("link", "delete", self.root_link, check=False)
        for ns in [self.namespace(n) for n in self.nodes] + [self.hub]:
            proc = _ip("netns", "delete", ns, check=False)
            if proc.returncode != 0 and "No such file" not in proc.stderr:
                problems.append(f"{ns}: {proc.stderr.strip()}")
        deadline = time.monotonic() + 5.0  # a namespace's links go when the kernel frees it
        while (left := leftovers(self.prefix)) and time.monotonic() < deadline:
            time.sleep(0.05)
        problems += [f"still there: {item}" for item in left]
        self.nodes, self.created = [], False
        return problems

    # --- faults ---------------------------------------------------------------------------

    def apply(self, groups: list[list[int]]) -> tuple[str, dict[int, str]]:
        """Put every link where `groups` says (each node of the run in exactly
        one group; cluster/supervisor/reach.py), whatever it held before: the largest
        group with the supervisor on <p>b0, each other group of two or more
        on a bridge of its own, a group of one cut off by its port taken down
        (a pulled cable).  Returns what was done, and the nodes whose port the
        kernel does not show where it should be afterwards, with why."""
        for group in groups:
            for node in group:
                self._known(node)
        order = sorted((sorted(g) for g in groups if g), key=lambda g: (-len(g), g))
        want: dict[int, tuple[str, bool]] = {}
        spare = 0
        for k, group in enumerate(order):
            if k > 0 and len(group) > 1:
                spare += 1
            for node in group:
                want[node] = (self.bridge(spare if k > 0 and len(group) > 1 else 0), k == 0 or len(group) > 1)
        while self.bridges <= spare:
            self._add_bridge(self.bridges)
            self.bridges += 1
        problems: dict[int, str] = {}
        for node, (bridge, up) in sorted(want.items()):
            try:
                _ip("-n", self.hub, "link", "set", self.port_link(node), "master", bridge, "up" if up else "down")
            except NetnsError as exc:
                problems[node] = str(exc)
        held = self._ports()
        for node, (bridge, up) in sorted(want.items()):
            port = self.port_link(node)
            if node not in problems and held.get(port) != (bridge, up):
                master, is_up = held.get(port, (None, False))
                problems[node] = (f"the kernel shows its port {port} {'up' if is_up else 'down'} on {master}, "
                                  f"not {'up' if up else 'down'} on {bridge}")
        self.groups = order
        if len(order) <= 1:
            return f"network: every port up on {self.bridge(0)}", problems
        cut = [f"link {self.port_link(g[0])} down, node {g[0]} ({self.host(g[0])}) cut off"
               for g in order[1:] if len(g) == 1]
        apart = [f"{','.join(map(str, g))} on {want[g[0]][0]}" for g in order if len(g) > 1 or g is order[0]]
        return "network: " + "; ".join(cut + apart), problems

    def _ports(self) -> dict[str, tuple[str | None, bool]]:
        """Each port of the hub as the kernel shows it: (its bridge, up)."""
        proc = _ip("-j", "-n", self.hub, "link", "show", check=False)
        try:
            links = json.loads(proc.stdout or "[]")
        except ValueError:
            return {}
        return {link["ifname"]: (link.get("master"), "UP" in link.get("flags", [])) for link in links}

    def _known(self, node: int) -> None:
        if node not in self.nodes:
            raise NetnsError(f"node {node} has no namespace in this run")


def leftovers(prefix: str) -> list[str]:
    """Namespaces and root-namespace links whose name carries `prefix`."""
    names = [line.split()[0] for line in _ip("netns", "list", check=False).stdout.splitlines() if line.strip()]
    left = [f"namespace {n}" for n in names if n.startswith(prefix)]
    for line in _ip("-o", "link", "show", check=False).stdout.splitlines():
        parts = line.split(":")
        if len(parts) > 1 and parts[1].strip().split("@")[0].startswith(prefix):
            left.append(f"link {parts[1].strip().split('@')[0]}")
    return left


def _write_sysctl(name: str, value: str) -> None:
    try:
        Path("/proc/sys", name).write_text(value)
    except OSError as exc:
        log.warning("cannot set %s: %s", name, exc)

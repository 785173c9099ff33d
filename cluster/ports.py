"""Loopback ports: whether one is free, and a block of free ones below the
kernel's ephemeral range (for tests and benchmarks).  Shared by the CLI, the
supervisor (cluster/supervisor/launch.py) and the test beds."""

from __future__ import annotations

import socket


class PortsExhausted(Exception):
    """No block of free ports was found."""


def port_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _ephemeral_low() -> int:
    """The bottom of the kernel's range for outgoing connections' ports."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_base_port(host: str, count: int, start: int = 10000, stop: int | None = None) -> int:
    """A base port with `count` free ports after it (for tests and benchmarks).
    Drawn below the ephemeral range, so no outgoing connection can take one
    of them between this check and the node's bind."""
    import random

    stop = stop or _ephemeral_low()
    rng = random.Random()  # seeded by the OS: parallel callers spread out
    for _ in range(200):
        base = rng.randrange(start, stop - count)
        if all(port_free(host, base + i) for i in range(count)):
            return base
    raise PortsExhausted(f"no {count} free ports found on {host}")

"""File descriptors: the one resource a stranger can exhaust without the token.

Every accepted TCP connection costs a descriptor before a single byte of the
handshake is read, and storage needs descriptors too (a segment, a snapshot's
temporary file, the directory it fsyncs).  If the network takes the last one,
storage's next open() fails with EMFILE and a healthy disk looks broken.  So
the transport accepts a connection only while the process keeps
`NetSettings.fd_reserve` descriptors free (`headroom`), and the node raises its
soft RLIMIT_NOFILE to the hard limit at start (`raise_nofile_limit`), since
the soft default (often 1024) is an accident of the shell, not a choice.

Counting open descriptors reads /proc/self/fd (Linux); elsewhere the count
is unknown and only the kernel's EMFILE tells, which the transport also
handles (it sheds connections and retries).
"""

from __future__ import annotations

import errno
import logging
import os
import sys

try:
    import resource
except ImportError:  # pragma: no cover - not on every platform
    resource = None

log = logging.getLogger(__name__)

# accept() errors that mean "out of descriptors or memory", not "bad peer".
RESOURCE_ERRNOS = frozenset({errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM})


def raise_nofile_limit() -> tuple[int, int] | None:
    """Raise the soft RLIMIT_NOFILE to the hard limit; returns (soft, hard)
    as they are afterwards, or None where there are no rlimits."""
    if resource is None:
        return None
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != hard:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
            log.info("raised the open-file limit from %d to %d", soft, hard)
            soft = hard
        except (ValueError, OSError) as e:
            log.warning("cannot raise the open-file limit from %d to %d: %s", soft, hard, e)
    return soft, hard


def nofile_limit() -> int | None:
    if resource is None:
        return None
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    return None if soft == resource.RLIM_INFINITY else soft


def open_fds() -> int | None:
    """How many descriptors this process holds (None if unknown)."""
    try:
        return len(os.listdir("/proc/self/fd")) - 1  # less the one listdir itself opened
    except OSError as e:
        if e.errno in RESOURCE_ERRNOS:
            return sys.maxsize  # not even one left to look with
        return None


def headroom(reserve: int) -> int | None:
    """Descriptors that may still be spent on connections, keeping `reserve`
    free; None when it cannot be told (the kernel's EMFILE will say)."""
    limit, used = nofile_limit(), open_fds()
    if limit is None or used is None:
        return None
    return limit - used - reserve

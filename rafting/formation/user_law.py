"""A user's control law, loaded by name ("package.module:function") on every node.

The law is called with keyword arguments only -- x (m×2 positions of the
formation's agents in rank order), goals (m×2), k, dt, laplacian (m×m, of
the formation graph) and, where the dynamics has them, v (m×2 velocities)
or theta (m headings) -- and returns the m×2 inputs, so `def law(x, goals,
k, **_)` is a complete law. It runs only on committed state.

Every node runs its own copy of the module, so a copy that differs would
make that node's swarm diverge from the others'. The law's fingerprint (a
hash of its module's source) travels in the entry that sets the formation
(init, reshape); a node whose copy hashes differently refuses that entry
and every one after it (swarm.py `LawMismatch`) and stops.

A law that raises, or returns anything but m×2 finite numbers, is a
`LawError` naming the law and the frame it was computing: the same error on
every node, since all compute from the same committed state.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np


class LawError(ValueError):
    """A user law that cannot be loaded, raised, or returned the wrong thing."""


class LawMismatch(RuntimeError):
    """This node's copy of the law is not the one the swarm runs: it must stop."""


def is_user_law(name: str) -> bool:
    return ":" in name


def check_name(name: str) -> str:
    """Why `name` is no "package.module:function" ("" if it is)."""
    module, _, function = name.partition(":")
    if not module or not function or not all(p.isidentifier() for p in (*module.split("."), function)):
        return f'a user law is named "package.module:function", got {name!r}'
    return ""


@dataclass(frozen=True)
class UserLaw:
    name: str
    function: Callable[..., Any]
    fingerprint: str

    def __call__(self, frame: int, **kwargs: Any) -> np.ndarray:
        m = kwargs["x"].shape[0]
        where = f"law {self.name} computing frame {frame}"
        try:
            out = self.function(**kwargs)
        except Exception as exc:
            raise LawError(f"{where} raised {type(exc).__name__}: {exc}") from None
        try:
            u = np.array(out, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise LawError(f"{where} returned {type(out).__name__}, not numbers: {exc}") from None
        if u.shape != (m, 2):
            raise LawError(f"{where} returned shape {u.shape}, expected ({m}, 2): one (ux, uy) per agent")
        if not np.all(np.isfinite(u)):
            raise LawError(f"{where} returned a non-finite input")
        return u


def fingerprint_of(module_name: str) -> str:
    """blake2b of the module's source file (16 hex digits); LawError if it has none."""
    try:
        spec = importlib.util.find_spec(module_name)
    except (ImportError, ValueError) as exc:
        raise LawError(f"cannot find the law's module {module_name!r}: {exc}") from None
    if spec is None or not spec.origin or not spec.has_location:
        raise LawError(f"cannot find the law's module {module_name!r} on the path (PYTHONPATH?)")
    try:
        with open(spec.origin, "rb") as f:
            source = f.read()
    except OSError as exc:
        raise LawError(f"cannot read the law's module {spec.origin}: {exc}") from None
    return hashlib.blake2b(source, digest_size=8).hexdigest()


def load(name: str) -> UserLaw:
    """The law `name` names, with its module's fingerprint; LawError if it cannot be had."""
    problem = check_name(name)
    if problem:
        raise LawError(problem)
    module_name, _, function_name = name.partition(":")
    fp = fingerprint_of(module_name)
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:
        raise LawError(f"cannot import the law's module {module_name!r}: {type(exc).__name__}: {exc}") from None
    function = getattr(module, function_name, None)
    if not callable(function):
        raise LawError(f"module {module_name!r} has no function {function_name!r} (law {name})")
    return UserLaw(name, function, fp)

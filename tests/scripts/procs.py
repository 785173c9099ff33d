"""The live (not zombie) processes whose command line holds a string: what a
script test asserts is gone once the script has stopped."""

from __future__ import annotations

from pathlib import Path


def pids_running(needle: str) -> set[int]:
    out = set()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (proc / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            continue
        if needle in cmdline and state != "Z":
            out.add(int(proc.name))
    return out

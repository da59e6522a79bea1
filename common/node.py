"""The life of one PC process (`simulator-pc run`, `system-pc run`) around its main loop.

Both PCs do the same around their own loop: ask for real-time scheduling before any link opens
(`common.realtime`), turn SIGINT/SIGTERM into a clean stop request, close the run log whatever
happens, and print the summary: one human line, then (``--json``) the JSON object as the last
line of stdout, which `system_pc.launcher` and the tests read.
"""

from __future__ import annotations

import json
import signal
import sys
from collections.abc import Callable
from typing import Any, Protocol

from common.realtime import policy_name, request_fifo


class Node(Protocol):
    def request_stop(self, *_: Any) -> None: ...

    def run(self) -> dict[str, Any]: ...


class _Closeable(Protocol):
    def close(self) -> None: ...


def request_scheduling(name: str, priority: int) -> None:
    """SCHED_FIFO at ``priority`` (0: nothing); where refused, one warning line on stderr."""
    problem = request_fifo(priority)
    if problem is not None:
        print(f"{name}: warning: {problem}", file=sys.stderr, flush=True)


def run_node(
    node: Node, runlog: _Closeable | None, *, line: Callable[[dict[str, Any]], str], json_out: bool
) -> int:
    """Run ``node`` to its end (or a signal), close ``runlog``, print the summary; returns 0."""
    signal.signal(signal.SIGTERM, node.request_stop)
    signal.signal(signal.SIGINT, node.request_stop)
    try:
        summary = node.run()
    finally:
        if runlog is not None:
            runlog.close()
    summary["scheduling"] = policy_name()
    print(line(summary))
    if json_out:
        print(json.dumps(summary), flush=True)
    return 0

"""The skill graph of eq. A-1: nodes with transition conditions, as data plus node bodies.

    n1 global perception   c1: X_O ∈ S_uncon
    n2 plan                c2: done
    n3 contact-free        c3: |X − X_E^m| ∈ E_th
    n4 contact-rich        c4: |X − X_E^g| ∈ E_th and F_z > F_z^max

The graph is generic: a node is any object with ``enter``/``step``/``condition``; edges say which
node follows which; terminal outcomes are ``success`` or one failure reason. The same structure
runs deployment, data collection and classroom training with other node bodies. Every node
entry and exit, every condition value and every abort is an :class:`Event` that subscribers (the
recorder, the dashboard) receive as it happens.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol


class Outcome(StrEnum):
    """How a run of the graph ended."""

    SUCCESS = "success"
    TIMEOUT = "timeout"
    EXCESSIVE_FORCE = "excessive_force"
    SLIP = "slip"
    OUT_OF_WORKSPACE = "out_of_workspace"
    BLOCKED = "blocked"  # a guarded move felt contact well before it was expected
    DIVERGED = "physics_diverged"  # MuJoCo found NaN/Inf in the state and reset it


@dataclass(frozen=True)
class Event:
    """One thing that happened in the graph, at simulated time ``time``."""

    time: float
    kind: str  # "enter", "exit", "condition", "abort", "end"
    node: str
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Check:
    """A condition's verdict and the values it was computed from (for logs and plots)."""

    holds: bool
    values: dict[str, Any] = field(default_factory=dict)


class Node(Protocol):
    """A node body. ``step`` does one unit of work (one policy step for motion nodes)."""

    name: str
    condition_name: str
    max_steps: int

    def enter(self, ctx: Any) -> None: ...

    def step(self, ctx: Any) -> None: ...

    def condition(self, ctx: Any) -> Check: ...


class Abort(Exception):
    """Raised by a node or a safety monitor to end the run with a failure outcome."""

    def __init__(self, outcome: Outcome, reason: str, values: dict | None = None) -> None:
        super().__init__(reason)
        self.outcome, self.reason, self.values = outcome, reason, values or {}


Monitor = Callable[[Any], None]  # raises Abort when a safety limit is crossed
Subscriber = Callable[[Event], None]


@dataclass
class RunResult:
    outcome: Outcome
    reason: str
    steps: dict[str, int]  # steps spent in each node
    events: list[Event]


class SkillGraph:
    """Nodes in order of the edges ``nodes[i] → nodes[i+1]``; the last one's condition ends
    the run with success. Monitors run after every step of every node, before its condition."""

    def __init__(self, nodes: list[Node], monitors: Sequence[Monitor] = ()) -> None:
        if len({n.name for n in nodes}) != len(nodes):
            raise ValueError("node names must be unique")
        self.nodes = list(nodes)
        self.monitors = list(monitors)
        self.subscribers: list[Subscriber] = []

    @property
    def edges(self) -> list[tuple[str, str, str]]:
        """``(from, condition, to)`` for display; the last edge leads to ``success``."""
        names = [n.name for n in self.nodes] + [str(Outcome.SUCCESS)]
        return [(n.name, n.condition_name, names[i + 1]) for i, n in enumerate(self.nodes)]

    def subscribe(self, subscriber: Subscriber) -> None:
        self.subscribers.append(subscriber)

    def _emit(self, events: list[Event], event: Event) -> None:
        events.append(event)
        for s in self.subscribers:
            s(event)

    def run(self, ctx: Any, clock: Callable[[], float]) -> RunResult:
        events: list[Event] = []
        steps = {n.name: 0 for n in self.nodes}
        for node in self.nodes:
            try:
                self._run_node(node, ctx, clock, events, steps)
            except Abort as a:
                values = {"outcome": str(a.outcome), "reason": a.reason, **a.values}
                self._emit(events, Event(clock(), "abort", node.name, values))
                self._emit(events, Event(clock(), "end", node.name, {"outcome": str(a.outcome)}))
                return RunResult(a.outcome, a.reason, steps, events)
        self._emit(events, Event(clock(), "end", self.nodes[-1].name, {"outcome": "success"}))
        return RunResult(Outcome.SUCCESS, "", steps, events)

    def _run_node(self, node: Node, ctx, clock, events: list[Event], steps: dict[str, int]) -> None:
        self._emit(events, Event(clock(), "enter", node.name))
        node.enter(ctx)
        while True:
            node.step(ctx)
            steps[node.name] += 1
            for monitor in self.monitors:  # safety first: a crossed limit beats a condition
                monitor(ctx)
            check = node.condition(ctx)
            self._emit(
                events,
                Event(
                    clock(),
                    "condition",
                    node.name,
                    {node.condition_name: check.holds, **check.values},
                ),
            )
            if check.holds:
                self._emit(events, Event(clock(), "exit", node.name, {"steps": steps[node.name]}))
                return
            if steps[node.name] >= node.max_steps:
                raise Abort(
                    Outcome.TIMEOUT, f"{node.condition_name} not reached in {node.max_steps} steps"
                )

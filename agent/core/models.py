"""The seam of the cost models: what a model gives every runtime, and the registry that finds it by name.

A cost model says what the tree plans over and what a move costs: the paper's (robots, Table 1;
agent/core/paper/model.py) and the swept transport model ((robot, object heading), moves checked
against the scans; agent/core/swept/model.py) ship with swarmpath. Every runtime, runner and observer
looks its mission's model up once (`plan_model`) and asks it, instead of asking which model it is.

A model registers itself (`register`) when its module is imported. The shipped models' modules are
imported on the first lookup, and so are the modules a plugin source names (agent/plugins.py installs
one that reads them from the environment variable SWARMPATH_MODELS, which every swarmpath process,
children included, inherits): a model from elsewhere then runs in every runtime (tests/toy_model.py).

The parts of a model in the layers above agent/core (the signer of a robot alone, the packed process's
adapter, the in-memory runner, the reference planner) are named by import path ("module:attribute"):
agent/core imports none of them, and each layer resolves its own part (`model_part`).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, Self

from agent.core.routes import Rule
from agent.core.types import Mission, NodeReport, ObjectSpec, SafetyClass, SensorReading

if TYPE_CHECKING:  # a robot of a model without report columns loads no numpy
    import numpy as np

# The shipped models by name, and the module that registers each: the one line a new shipped model adds
SHIPPED = {"paper": "agent.core.paper.model", "swept": "agent.core.swept.model"}
# What a run that carries the object plans with where neither the flag nor the scenario names a model:
# the one whose plan checks the rectangle the box covers between two robots (docs/transport.md)
CARRY_MODEL = "swept"


class UnknownModel(ValueError):
    """A model name that no registered model has."""


@dataclass(frozen=True)
class Parts:
    """A model's parts above agent/core, each as "module:attribute"."""

    lone_signer: str  # agent: the signer of a robot alone in its process (signed mode)
    packed: str  # agent: the packed process's robots (a subclass of agent/run/packed/loop.py Packed)
    lockstep: str  # deploy: the in-memory lock-step runner (a deploy/launch/memory/lockstep.py LockStep)
    truth: str  # sim_world: the reference planner, the judge and the model's part of result.json
    # deploy: what an observer reads of the robots' signed state, to hold their reports against it
    # (deploy/observe/signed/); "": it reads none, and takes reports as they come
    signed_state: str = ""


class Node(Protocol):
    """One robot's planner (the specification of its model): a pure step per round."""

    id: int
    seq: int
    refuted: int  # the offers of its last step refused because its readings refuted their class
    theta_refuted: int  # ... or their theta_d (agent/core/paper/witness.py)

    def step(self, round_no: int, reading: SensorReading, inbox: Mapping[int, Any]) -> tuple[Any, Any]:
        """(the robot's report, its message) for round round_no from its reading and inbox."""
        ...

    def set_mission(self, mission: Mission) -> None:
        """A new mission (the object measured anew): the next step works out its view with it; the
        route state (seq, feasibility distances) stays."""
        ...


# What a report batch gives of every row beside its model's own columns: id, round, class, gamma,
# theta_d (None: none) and neighbours
ReportHead = tuple[int, int, SafetyClass, float, float | None, tuple[int, ...]]


class PlanReport(Protocol):
    """A model's own report, where one cost per robot (a NodeReport) says too little: a NamedTuple of
    id, round, then its node part (cls, gamma, theta_d, three fields of its own, neighbors), then seq
    and request, which reports do not carry."""

    @property
    def id(self) -> int: ...

    @property
    def round(self) -> int: ...

    @property
    def neighbors(self) -> tuple[int, ...]: ...

    def _replace(self, *, neighbors: tuple[int, ...]) -> Self: ...

    def node_report(self) -> NodeReport:
        """Its best as one cost and next hop (what observers that draw one cost per robot read)."""
        ...

    def settled_state(self) -> tuple[object, ...]:
        """What must stay unchanged for its `changed` round to stay (NodeReport.settled_state)."""
        ...


class ReportForm(Protocol):
    """How a model's own reports travel (docs/protocol.md, "Reports"): a robot's report of its own
    version whose node part (cls .. neighbors) is the model's, and a report batch of its own version
    with more columns of fixed width a row. A model whose NodeReports say it all has none."""

    @property
    def report_type(self) -> type: ...

    @property
    def version(self) -> int:
        """Of a robot's own report (agent/protocol/reports.py; 2 is the NodeReport's)."""
        ...

    @property
    def batch_version(self) -> int:
        """Of a report batch (agent/protocol/report_batch.py; 1 is the one without more columns)."""
        ...

    @property
    def columns(self) -> tuple[tuple[str, str, int], ...]:
        """Its report batch columns: (payload key, little-endian numpy dtype, entries per row). Each is
        settled state: a row whose entries change is a change of the robot's route."""
        ...

    def node_part(self, rid: int, rnd: int, part: tuple[Any, ...]) -> PlanReport:
        """The report of a full report's node part, validated (raises agent/core/fields.py MessageError)."""
        ...

    def check_columns(self, cols: Mapping[str, np.ndarray]) -> None:
        """Raises MessageError unless a decoded batch's columns (each (rows, width)) are valid."""
        ...

    def reports(self, heads: Sequence[ReportHead], cols: Sequence[np.ndarray]) -> list[Any]:
        """The reports of a batch's rows: row k's head and its entries of `cols` (in `columns` order)."""
        ...


class PlanModel(Protocol):
    """What a cost model gives every runtime."""

    @property
    def name(self) -> str:
        """Its key in the registry and in scenarios (`cost.model`)."""
        ...

    @property
    def summary(self) -> str:
        """One line for --help."""
        ...

    @property
    def needs_scan(self) -> bool:
        """Does it plan from a range scan? (A scenario without one then gets the default scan.)"""
        ...

    def scan_resolution(self, beams: int, max_range: float, obj: ObjectSpec) -> float | None:
        """[m] how close its plans let the object come to what the scan's beams missed, for a scan of
        `beams` beams over max_range: the resolution its margin assumes, which the world checks its
        obstacles against (sim_world/resolution.py). None: its plans do not rest on the scan's points."""
        ...

    @property
    def claim_rule(self) -> bool:
        """Does signed mode check its claims (agent/core/paper/evidence.py)? A model without a claim rule
        refuses the adversary (a rogue robot): nothing would bound what a liar says."""
        ...

    @property
    def damped_next_hop(self) -> bool:
        """Does its node keep a next hop for the mission's next_hop_every rounds (reading note 11)? A
        model that takes its best route every round refuses a mission that asks for more than 1."""
        ...

    @property
    def parts(self) -> Parts: ...

    def node(self, rid: int, mission: Mission, rule: Rule | None = None) -> Node:
        """The planner of robot rid alone (the specification); `rule` None: the mission's."""
        ...

    def batch(self, ids: Iterable[int], mission: Mission, rule: Rule | None = None) -> Any:
        """The planner of many robots as columns, computing what node() computes for each."""
        ...

    def encode(self, msg: Any) -> bytes:
        """A node's message on the wire."""
        ...

    def decode(self, payload: bytes, near_round: int, near_seq: int) -> Any:
        """The message of a payload (raises agent/core/paper/wire.py WireError); round and seq unwrap near
        the receiver's."""
        ...

    def decode_batch(self, payload: bytes, lo: int, hi: int) -> Any:
        """A packed process's batch of robots lo..hi (raises agent/core/batch_frame.py BatchError): its
        round, ids, sent and refused, and its rows as columns whose message(k, round) is robot k's."""
        ...

    def best(self, report: Any) -> NodeReport:
        """One cost and next hop per robot, for observers that draw one (a report of this model)."""
        ...

    @property
    def report_form(self) -> ReportForm | None:
        """How its own reports travel; None: as NodeReports."""
        ...


_registry: dict[str, PlanModel] = {}
_forms: dict[int, ReportForm] = {}  # by the version of a robot's own report
_batch_forms: dict[int, ReportForm] = {}  # by the version of a report batch
_forms_of_type: dict[type, ReportForm] = {}
_loaded = False
_plugin_source: Callable[[], Iterable[str]] = tuple  # the modules of models from elsewhere


def set_plugin_source(source: Callable[[], Iterable[str]]) -> None:
    """Where the modules of models from outside the package are named (asked at the first lookup)."""
    global _plugin_source
    _plugin_source = source


def register(model: PlanModel) -> PlanModel:
    """Add a model under its name (called by the model's own module; a second one of a name is a bug)."""
    known = _registry.get(model.name)
    if known is not None and known is not model:
        raise ValueError(f"a cost model named {model.name!r} is registered already")
    form = model.report_form
    if form is not None:
        # versions 1 and 2 of a robot's report and 1 of a batch are the NodeReport's (agent/protocol)
        for forms, version, own in ((_forms, form.version, (1, 2)), (_batch_forms, form.batch_version, (1,))):
            if version in own or forms.get(version, form) is not form:
                raise ValueError(f"{model.name}: report version {version} is taken")
        _forms[form.version] = _batch_forms[form.batch_version] = form
        _forms_of_type[form.report_type] = form
    _registry[model.name] = model
    return model


def _load() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for module in (*SHIPPED.values(), *_plugin_source()):
        importlib.import_module(module)


def model_names() -> tuple[str, ...]:
    """The registered models' names, the shipped ones first."""
    _load()
    return (*SHIPPED, *(n for n in _registry if n not in SHIPPED))


def plan_model(name: str) -> PlanModel:
    """The model registered under name; UnknownModel if there is none."""
    model = _registry.get(name)
    if model is None:
        if name in SHIPPED:  # only its module: a robot of one model loads no other
            importlib.import_module(SHIPPED[name])
        else:
            _load()
        model = _registry.get(name)
    if model is None:
        known = ", ".join(repr(n) for n in _registry)
        raise UnknownModel(f"unknown cost model {name!r} (known: {known})")
    return model


def _form(forms: dict[int, ReportForm], version: int) -> ReportForm | None:
    form = forms.get(version)
    if form is None:
        _load()  # a report of a model this process has not looked up
        form = forms.get(version)
    return form


def report_form(version: int) -> ReportForm | None:
    """The form of robots' own reports of this version; None: no model's."""
    return _form(_forms, version)


def batch_form(version: int) -> ReportForm | None:
    """The form of report batches of this version; None: no model's."""
    return _form(_batch_forms, version)


def form_of(report: object) -> ReportForm | None:
    """The form of a model's own report; None for a NodeReport (or a type no model reports)."""
    form = _forms_of_type.get(type(report))
    if form is None and not _loaded and type(report) is not NodeReport:
        _load()  # a report made before its model was looked up: its form comes with its model's module
        form = _forms_of_type.get(type(report))
    return form


def model_of(mission: Mission) -> PlanModel:
    return plan_model(mission.cost.model)


def rogue_refusal(model: PlanModel) -> str | None:
    """Why a rogue robot (docs/security.md, the adversary) is refused in this model; None: it is not."""
    if model.claim_rule:
        return None
    return f"a rogue robot is refused in the {model.name} model: its claims carry no evidence yet (docs/security.md)"


def model_part(model: PlanModel, which: Callable[[Parts], str]) -> Any:
    """One of the model's parts above agent/core, imported: model_part(model, lambda p: p.packed)."""
    module, _, attribute = which(model.parts).partition(":")
    return getattr(importlib.import_module(module), attribute)

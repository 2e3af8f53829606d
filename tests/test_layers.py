"""The layers of docs/architecture.md, checked on the imports of every product module.

Every import counts, also one inside a function (a lazy import is still a dependency)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in ("agent", "sim_world", "deploy"):
        for f in (ROOT / pkg).rglob("*.py"):
            parts = f.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


MODULES = _modules()


def imports(module: str) -> set[str]:
    """The project modules (and top-level packages) `module` imports."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES}
    return found


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def offenders(from_prefix: str, banned: tuple[str, ...]) -> list[str]:
    return sorted(
        f"{m} imports {i}"
        for m in MODULES
        if _under(m, from_prefix)
        for i in imports(m)
        if any(_under(i, b) for b in banned)
    )


def test_the_imports_are_read():
    assert "agent.core.synchronizer" in imports("agent.run.agent")
    assert imports("deploy.cli")  # lazy imports inside functions count


@pytest.mark.parametrize(
    ("layer", "banned"),
    [
        ("agent", ("sim_world", "deploy")),
        ("sim_world", ("deploy",)),
        (
            "agent.core",
            ("agent.run.agent", "agent.zenoh.hub", "agent.zenoh.statebus", "agent.interfaces", "zenoh"),
        ),
    ],
)
def test_arrows_point_down(layer, banned):
    assert offenders(layer, banned) == []


@pytest.mark.parametrize(
    "binding",
    [
        "agent.zenoh.hub",
        "agent.zenoh.statebus",
        "agent.zenoh.transport",
        "agent.zenoh.batches",
        "agent.zenoh.world_sensors",
        "agent.zenoh.ros_sensors",
        "agent.zenoh.actuator",
        "agent.run.memnet",
    ],
)
def test_bindings_do_not_import_the_agent_runtime(binding):
    assert not any(_under(i, "agent.run.agent") for i in imports(binding))


def test_within_agent_only_the_zenoh_bindings_and_the_process_know_the_hub():
    users = {m for m in MODULES if _under(m, "agent") and "agent.zenoh.hub" in imports(m)}
    assert users <= {
        "agent.zenoh.actuator",
        "agent.zenoh.statebus",
        "agent.zenoh.transport",
        "agent.zenoh.batches",
        "agent.zenoh.world_sensors",
        "agent.zenoh.ros_sensors",
        "agent.zenoh.mission",
        "agent.run.process",
    }


def test_services_and_observers_reach_zenoh_without_the_agent_runtime():
    assert offenders("sim_world", ("agent.run.agent",)) == []
    assert offenders("deploy.observe", ("agent.run.agent",)) == []


def test_the_monitor_does_not_import_its_launcher():
    for m in MODULES:
        if _under(m, "deploy.observe"):
            assert not any(_under(i, "deploy.launch") for i in imports(m)), m


@pytest.mark.parametrize("runtime", ["agent.run.agent", "agent.run.packed.loop"])
def test_the_runtimes_know_their_network_only_through_an_interface(runtime):
    assert not any(
        _under(i, m) for i in imports(runtime) for m in ("zenoh", "agent.zenoh.hub", "agent.zenoh.statebus")
    )


# --- the rooms of the cost models (agent/core/models.py is the seam) ---------------------------------

MODELS = ("paper", "swept")


def _own_model(module: str) -> str | None:
    """The model whose room a module is in: its folder (agent/core/<model>/) or its file in a shared
    room (agent/run/packed/<model>.py, sim_world/reference/<model>.py, deploy/launch/memory/<model>.py)."""
    parts = module.split(".")
    return next((m for m in MODELS if m in parts), None)


def _model_users() -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for m in MODULES:
        own = _own_model(m)
        used = {
            model for i in imports(m) for model in MODELS if model != own and _under(i, f"agent.core.{model}")
        }
        if used:
            out[m] = used
    return out


# Modules outside the models' rooms that still reach into a model, and why. The list may only shrink:
# each is a step of the seam still to take (docs/architecture.md, "What is not behind the seam yet").
STILL_COUPLED = {
    "agent.run.liar": {"paper"},  # the adversary lies in the paper's messages and claim rule
    "agent.run.packed.held": {"paper"},  # a sample keeps the paper's checked batch for its claims
    # signed mode is the paper's claim rule (its envelopes carry proofs, its batches evidence); the
    # swept model's signing is agent/signing/swept.py
    "agent.signing.envelope": {"paper"},
    "agent.signing.verifier": {"paper"},
    "agent.signing.signers": {"paper"},
    "agent.signing.batches": {"paper"},
    "deploy.experiments.bench_core": {"paper"},  # times the paper's node
    "deploy.experiments.insider": {"paper"},  # replays lies about the paper's class and theta_d
    "deploy.experiments.quality": {"swept"},  # the swept paths against a sampling planner
}


def test_no_module_outside_a_models_room_reaches_into_it_beyond_the_known_few():
    assert _model_users() == STILL_COUPLED


# Product files outside the swept model's rooms that name it (the paper's name is the paper's, cited
# everywhere): the registry of the shipped models and the experiments that compare the models by name
NAMING_SWEPT = {
    "agent/core/models.py",
    "deploy/experiments/bench.py",
    "deploy/experiments/before_after.py",
    "deploy/experiments/quality.py",
    "deploy/experiments/resolution.py",
}


def test_only_the_registry_and_the_comparisons_name_the_swept_model():
    naming = {
        str(path.relative_to(ROOT))
        for m, path in MODULES.items()
        if _own_model(m) != "swept" and "swept" in path.read_text(encoding="utf-8").lower()
    }
    assert naming == NAMING_SWEPT


@pytest.mark.parametrize(
    "generic",
    [
        "agent.core.models",
        "agent.run.agent",
        "agent.run.process",
        "agent.run.packed.loop",
        "deploy.launch.memory.lockstep",
        "deploy.launch.run",
        "deploy.launch.swarm",
        "sim_world.result",
        "sim_world.outputs",
        "sim_world.scenario",
        "sim_world.reference.truth",
    ],
)
def test_the_runtimes_the_runners_and_the_result_find_the_model_by_its_name(generic):
    """They ask the registry (and the Truth, sim_world/reference/truth.py) and import no model."""
    assert not any(_under(i, f"agent.core.{m}") or _own_model(i) for i in imports(generic) for m in MODELS)


def test_agent_is_a_house_of_rooms():
    top = sorted(p.stem for p in (ROOT / "agent").glob("*.py") if p.stem != "__init__")
    assert len(top) <= 6, top


def test_no_product_module_is_over_500_lines():
    long = {m: n for m, p in MODULES.items() if (n := len(p.read_text(encoding="utf-8").splitlines())) > 500}
    assert long == {}

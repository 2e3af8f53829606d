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
        "agent.run.memnet",
    ],
)
def test_bindings_do_not_import_the_agent_runtime(binding):
    assert not any(_under(i, "agent.run.agent") for i in imports(binding))


def test_within_agent_only_the_zenoh_bindings_and_the_process_know_the_hub():
    users = {m for m in MODULES if _under(m, "agent") and "agent.zenoh.hub" in imports(m)}
    assert users <= {
        "agent.zenoh.statebus",
        "agent.zenoh.transport",
        "agent.zenoh.batches",
        "agent.zenoh.world_sensors",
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

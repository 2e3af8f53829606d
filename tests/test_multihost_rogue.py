"""The rogue guarantee across three network-namespace hosts over mTLS, the robots signing what they
advertise (docs/security.md, "The adversary and what the tests show").

The lab of test_multihost_swarm.py (hosts a, b, c started by `swarmpath host` from one inventory), with
one robot N (the one most robots route through) taken out of b's or c's packed processes: the inventory
gives it a computer of its own, host "d" (router = false, on c's namespace, a client of c's router), so
its process is robot-N with its own certificate and signing key. Once the swarm has converged:

1. d's `swarmpath host` is stopped (N's agent ends with it) and the liar takes its place on the same
   namespace with N's real credentials (the same command line, agent.run.liar's module, a claim of cost C);
   while it lies, no honest robot's settled cost is below its reference cost (N honest) minus the
   costliest edge out of N, the lie draws some of them, and its seq tries are refused (`seq_token`);
2. the liar stopped and `inject rogue_stop N` (the world removes N): the tree is the reference of the
   world without N.
Skipped unless root with iproute2.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from child_output import ChildOutput, starts
from netns import NetnsLab, _pids_in, unavailable_reason
from test_multihost_swarm import (
    INVENTORY,
    SWARM,
    WAIT_S,
    Lab,
    reference,
    scenario_dict,
    three_hosts,
)
from test_rogue import costliest_edge_out, rogue_of, strongest_lie

from deploy.hosts.host import HostOptions, plan_slots
from deploy.launch.rogue import liar_argv
from sim_world.reference.paper import compare
from sim_world.scenario import parse_scenario

N = 32

_reason = unavailable_reason()
pytestmark = pytest.mark.skipif(_reason is not None, reason=_reason or "")

FULL = reference()
ROGUE = rogue_of(FULL, parse_scenario(scenario_dict()))


def _ids(ids: list[int]) -> str:
    return json.dumps([str(i) for i in ids if i != ROGUE])


ROGUE_HOST = """
[[hosts]]
name = "d"
address = "{{c}}"
router = false
connect = ["c"]
robot = {rogue}
"""  # formatted twice: {{c}} by Lab


@pytest.fixture
def lab(tmp_path):
    yield from three_hosts(tmp_path, _rogue_lab)


def _rogue_lab(net: NetnsLab, root: Path) -> Lab:
    """test_multihost_swarm's lab, N taken out of b's or c's robots onto host d (in c's namespace)."""
    b, c = (f"robots = {_ids(list(ids))}" for ids in (range(16), range(16, 32)))
    text = INVENTORY.replace('robots = "0-15"', b).replace('robots = "16-31"', c)
    lab = Lab(net, root, text + ROGUE_HOST.format(rogue=ROGUE))
    lab.ns["d"] = 2
    return lab


def _run_with_stdin(lab: Lab, host: str, argv: list[str], name: str) -> ChildOutput[str]:
    """A child that keeps a stdin pipe open (agent processes end on its EOF with --stdin-eof-exit)."""
    lab.n_started += 1
    log = lab.root / "logs" / f"{lab.n_started:02d}-{name}.err"
    log.parent.mkdir(exist_ok=True)
    with log.open("w") as err:
        p = lab.net.run_in(lab.ns[host], argv, stdin=subprocess.PIPE, stderr=err, cwd=str(lab.root))
    return ChildOutput(p, name, str, log)


@pytest.mark.slow
@pytest.mark.netns
@pytest.mark.zenoh
def test_three_hosts_over_mtls_a_rogue_with_real_credentials_is_bounded_and_healed(lab, record_property):
    t0 = time.monotonic()
    n = ROGUE
    claim, slack = strongest_lie(FULL, n), costliest_edge_out(FULL, n)
    assert lab.inv.host("d").robots == (n,)
    for host in ("a", "b", "c"):
        lab.start_host(host)
    for h in list(lab.hosts.values()):
        h.wait_for(starts("ready host"), 90)
    lab.start_host("d").wait_for(starts("ready host"), 90)  # a client of c's router: once that is up
    line = lab.hosts["a"].wait_for(starts("result "), WAIT_S)
    assert json.loads(line.partition(" ")[2])["converged"], line
    assert compare(json.loads((lab.root / "a" / "result.json").read_text()), FULL) == []
    converged_s = time.monotonic() - t0

    # --- the liar, with N's own certificate and signing key, in place of N's agent -------------------
    (slot,) = plan_slots(lab.inv, "d", HostOptions(out=lab.root / "d"))  # as d's `host` started it
    agent = slot.argv
    assert slot.proc.identity.cn == f"robot-{n}"
    assert agent[agent.index("--sign-key") + 1].endswith(f"robot-{n}.sign")
    tls = json.loads((lab.root / "d" / "cfg" / "agents-0.json5").read_text())["transport"]["link"]["tls"]
    assert tls["enable_mtls"] and tls["connect_certificate"].endswith(f"robot-{n}.crt")
    t_lie = time.monotonic()
    assert lab.net.stop(lab.hosts.pop("d").p) == 0  # N's agent ends with its host: its token goes
    liar = _run_with_stdin(lab, "d", liar_argv(agent, claim), f"liar-{n}")
    liar.wait_for(starts("ready"), 60)
    lied = lab.observe(N, "lied")
    lie_s = time.monotonic() - t_lie
    assert liar.p.poll() is None, "the liar is still lying"
    drawn = 0
    for r in lied["robots"]:
        i, cost = r["id"], r["cost"]
        if i == n or cost is None:
            continue
        floor = FULL.robots[i].cost
        assert floor is not None and cost >= floor - slack - 1e-9 * max(1.0, floor), (i, cost, floor)
        drawn += r["next_hop"] == n
    assert drawn, "the lie is within the bound, so it is admitted and draws its neighbours"
    assert liar.log is not None
    said = liar.log.read_text()  # its seq tries were made (agent/run/liar.py), each put twice
    assert f"liar: robot {n} made seq in round " in said, said
    assert lied["totals"]["bad_reasons"].get("seq_token", 0) > 0, lied["totals"]

    # --- the liar leaves, the world removes N: the reference without N ----------------------------
    t_left = time.monotonic()
    lab.net.stop(liar.p)
    cfg = str(lab.root / "a" / "cfg" / "monitor.json5")
    stop = [sys.executable, "-m", "deploy.cli", "inject", "--swarm", SWARM, "--cfg", cfg,
            "--connect", f"tls/{lab.net.address(0)}:7447", "rogue_stop", str(n)]  # fmt: skip
    inj = lab.run("a", stop, "rogue-stop")
    assert inj.p.wait(timeout=60) == 0, inj.log.read_text() if inj.log else ""
    left = lab.observe(N - 1, "left")
    left_s = time.monotonic() - t_left
    assert n not in {r["id"] for r in left["robots"]}
    assert compare(left, reference(without=[n])) == []

    for host, h in lab.hosts.items():
        assert lab.net.stop(h.p) == 0, f"host {host} did not exit cleanly on SIGTERM"
        assert _pids_in(lab.net.hosts[lab.ns[host]]) == [], f"processes left in host {host}'s namespace"
    for name, value in {"converged_s": converged_s, "lie_s": lie_s, "left_s": left_s}.items():
        record_property(name, round(value, 2))
    print(f"3 hosts, {N} robots, mTLS, robot {n} a liar claiming {claim:.3f} (bound -{slack:.3f}): "
          f"converged {converged_s:.1f} s; lie settled in {lie_s:.1f} s; without {n} in {left_s:.1f} s")  # fmt: skip

"""`swarmpath sweep`: CSV columns and values against an independent computation, determinism, bad input."""

from __future__ import annotations

import csv
import itertools
import json
import math

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from agent.core.types import CostParams, SafetyClass
from deploy.cli import main
from deploy.experiments.jobs import TransportUnavailable, plan_once
from deploy.experiments.sweep import ALPHA_COLUMNS, DEGREE_COLUMNS, DEGREE_SUMMARY_COLUMNS
from sim_world.continuous import continuous_shortest_path
from sim_world.random_networks import random_network, range_for_degree
from sim_world.reference.paper import paper_carry, plan
from sim_world.reference.swept import swept_reference_carry
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.world import World


def rect(x0, y0, x1, y1):
    return [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]


def held_out() -> dict:
    """Not a shipped world: a block with a 0.6 m SM slot through it, and a wide way round below."""
    data = {
        "name": "held_out",
        "bounds": [0, 0, 9, 6],
        "obstacles": [
            rect(3.5, 2.0, 5.5, 3.7),
            rect(3.5, 4.3, 5.5, 6.0),
            [[1.5, 0.8], [2.3, 1.0], [1.8, 1.6]],
        ],
        "object": {"length": 0.8, "width": 0.4},
        "comm_range": 1.25,
        "robots": {"count": 150, "seed": 7, "min_separation": 0.25},
        "goal": 0,
        "start": 0,
        "cost": {"alpha": 1.0, "force": 1.0, "torque": 0.3},
    }
    scn = parse_scenario(data)
    xy = np.array([p[:2] for p in scn.robots])
    slot = [(3.5 + 0.25 * k, 4.0, 0.0) for k in range(9)]  # sample the slot, as the shipped worlds do
    data["robots"] = [list(p) for p in scn.robots] + [list(p) for p in slot]
    data["start"] = int(np.argmin(np.hypot(xy[:, 0] - 0.8, xy[:, 1] - 4.0)))
    data["goal"] = int(np.argmin(np.hypot(xy[:, 0] - 8.2, xy[:, 1] - 4.0)))
    return data


@pytest.fixture(scope="module")
def held_out_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("scn") / "held_out.json"
    path.write_text(json.dumps(held_out()))
    return path


def read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def independent(data: dict, alpha: float, path: list[int], tau: float | None = None) -> dict:
    """The reference's optimum and, for `path`, psi, gamma, length and SM count, computed from scratch.

    The centralized reference gives classes, gamma and edge costs; scipy's Dijkstra the shortest
    Euclidean path over the non-U robots. Equal-cost routes are a tie the distributed planner may break
    differently (theta_d travels as float32), so `path` is the run's own and is checked for optimality.
    """
    data = {**data, "cost": {**data["cost"], "alpha": alpha}}
    if tau is not None:
        data["cost"]["torque"] = tau
    scn = parse_scenario(data)
    world = World(scn)
    ref = plan(world, scn.obj, scn.cost, scn.goal)
    xy = {i: p[:2] for i, p in enumerate(scn.robots)}
    ref_path = [scn.start]
    while ref_path[-1] != scn.goal:
        ref_path.append(ref.robots[ref_path[-1]].next_hop)
        assert ref_path[-1] is not None and len(ref_path) <= len(xy)
    assert path[0] == scn.start and path[-1] == scn.goal
    planned = sum(math.dist(xy[a], xy[b]) for a, b in itertools.pairwise(path))
    ok = {i for i, r in ref.robots.items() if r.cls is not SafetyClass.U}
    edges = [(u, v, math.dist(xy[u], xy[v])) for u in ok for v in ref.robots[u].neighbors if v in ok]
    u, v, w = map(np.array, zip(*edges))
    graph = coo_matrix((w, (u, v)), shape=(len(xy), len(xy))).tocsr()
    shortest = dijkstra(graph, indices=scn.start)[scn.goal]
    cont = continuous_shortest_path(scn, xy[scn.start], xy[scn.goal])
    return {
        "optimum": ref.robots[scn.start].cost,
        "cost_of_path": sum(ref.edge_costs[(a, b)] for a, b in itertools.pairwise(path)),
        "same_path": path == ref_path,
        "psi": shortest / planned,
        "path_gamma": sum(ref.robots[i].gamma for i in path) / len(path),
        "path_gamma_min": min(ref.robots[i].gamma for i in path),
        "path_length": planned,
        "sm_robots": sum(1 for i in path if ref.robots[i].cls is SafetyClass.SM),
        "path_robots": len(path),
        "psi_continuous": cont.length / planned,
    }


def test_alpha_sweep_matches_the_reference_on_a_held_out_world(held_out_file, tmp_path, capsys):
    values = [0.0, 1.0, 2.5, 6.0]
    code = main(["sweep", "alpha", str(held_out_file), "--values", "6,0,2.5,1", "--out", str(tmp_path),
                 "--jobs", "1", "--quiet"])  # fmt: skip
    assert code == 0
    assert "alpha.csv" in capsys.readouterr().out
    with open(tmp_path / "alpha.csv", newline="") as f:
        assert tuple(next(csv.reader(f))) == ALPHA_COLUMNS
    rows = read(tmp_path / "alpha.csv")
    assert [float(r["alpha"]) for r in rows] == values
    runs = json.loads((tmp_path / "alpha_paths.json").read_text())["scenarios"][0]["runs"]
    data = held_out()
    same = 0
    for row, run in zip(rows, runs, strict=True):
        assert run["alpha"] == float(row["alpha"])
        want = independent(data, float(row["alpha"]), run["path"])
        # the run's path is optimal: its cost is the reference's optimum (float32 theta_d on the wire)
        assert float(row["path_cost"]) == pytest.approx(want["optimum"], rel=1e-6)
        assert want["cost_of_path"] == pytest.approx(want["optimum"], rel=1e-6)
        for key in ("psi", "path_gamma", "path_gamma_min", "path_length", "psi_continuous"):
            assert float(row[key]) == pytest.approx(want[key], rel=1e-9), (row["alpha"], key)
        for key in ("sm_robots", "path_robots"):
            assert int(row[key]) == want[key], (row["alpha"], key)
        assert row["seed"] == "-1" and row["connected"] == "1" and row["converged"] == "1"
        assert float(row["tau"]) == 0.3  # the scenario's own
        world = World(parse_scenario({**data, "cost": {**data["cost"], "alpha": float(row["alpha"])}}))
        assert float(row["min_clearance"]) == pytest.approx(paper_carry(world, run["path"])["min_clearance"])
        same += want["same_path"]
    assert same >= len(rows) - 1  # only alpha = 0 has equal-cost routes through the SM slot here
    # the world does what it was built for: the slot at low alpha, the way round at high alpha
    assert int(rows[0]["sm_robots"]) > 0 and int(rows[-1]["sm_robots"]) == 0
    assert float(rows[-1]["path_gamma"]) > float(rows[1]["path_gamma"])
    for name in ("alpha.png", "alpha_paths.png", "alpha_paths.json", "sweep.json"):
        assert (tmp_path / name).stat().st_size > 0


def test_alpha_sweep_over_tau_matches_the_reference(held_out_file, tmp_path):
    code = main(["sweep", "alpha", str(held_out_file), "--values", "0,2.5", "--tau", "2,0", "--out",
                 str(tmp_path), "--jobs", "1", "--quiet"])  # fmt: skip
    assert code == 0
    rows = read(tmp_path / "alpha.csv")
    assert [(float(r["tau"]), float(r["alpha"])) for r in rows] == [
        (0.0, 0.0),
        (0.0, 2.5),
        (2.0, 0.0),
        (2.0, 2.5),
    ]
    entries = json.loads((tmp_path / "alpha_paths.json").read_text())["scenarios"]
    assert [e["tau"] for e in entries] == [0.0, 2.0]
    runs = [run for e in entries for run in e["runs"]]
    data = held_out()
    for row, run in zip(rows, runs, strict=True):
        want = independent(data, float(row["alpha"]), run["path"], tau=float(row["tau"]))
        assert float(row["path_cost"]) == pytest.approx(want["optimum"], rel=1e-6)
        assert float(row["psi"]) == pytest.approx(want["psi"], rel=1e-9)
    # the rotation term matters: at alpha 0 and tau 2 the SM moves stop being free
    assert float(rows[2]["path_cost"]) > float(rows[0]["path_cost"])
    assert json.loads((tmp_path / "sweep.json").read_text())["taus"] == [0.0, 2.0]
    assert (tmp_path / "alpha.png").stat().st_size > 0 and (tmp_path / "alpha_paths.png").stat().st_size > 0


@pytest.mark.slow
def test_sweeps_are_deterministic_for_a_seed_whatever_the_jobs(held_out_file, tmp_path):
    base = ["--seed", "3", "--quiet"]
    alpha = ["sweep", "alpha", str(held_out_file), "--values", "0.5,3", "--seeds", "2", *base]
    degree = ["sweep", "degree", str(held_out_file), "--degrees", "4,9", "--networks", "2", *base]
    assert main([*alpha, "--out", str(tmp_path / "a1"), "--jobs", "1"]) == 0
    assert main([*alpha, "--out", str(tmp_path / "a2"), "--jobs", "2"]) == 0
    assert main([*degree, "--out", str(tmp_path / "d1"), "--jobs", "1"]) == 0
    assert main([*degree, "--out", str(tmp_path / "d2"), "--jobs", "2"]) == 0
    a1 = (tmp_path / "a1" / "alpha.csv").read_bytes()
    assert a1 == (tmp_path / "a2" / "alpha.csv").read_bytes()
    for name in ("degree.csv", "degree_summary.csv"):
        assert (tmp_path / "d1" / name).read_bytes() == (tmp_path / "d2" / name).read_bytes()
    rows = read(tmp_path / "a1" / "alpha.csv")
    assert [(r["seed"], r["alpha"]) for r in rows] == [("0", "0.5"), ("0", "3.0"), ("1", "0.5"), ("1", "3.0")]
    assert len({r["path_length"] for r in rows}) > 1  # the two seeds are different networks
    # a different base seed gives different networks
    assert main([*alpha[:-3], "--seed", "4", "--quiet", "--out", str(tmp_path / "a3"), "--jobs", "1"]) == 0
    assert (tmp_path / "a3" / "alpha.csv").read_bytes() != a1

    with open(tmp_path / "d1" / "degree.csv", newline="") as f:
        assert tuple(next(csv.reader(f))) == DEGREE_COLUMNS
    with open(tmp_path / "d1" / "degree_summary.csv", newline="") as f:
        assert tuple(next(csv.reader(f))) == DEGREE_SUMMARY_COLUMNS
    nets = read(tmp_path / "d1" / "degree.csv")
    assert len(nets) == 4
    for r in nets:
        if r["connected"] == "0":
            assert float(r["psi"]) == 0.0 and float(r["psi_continuous"]) == 0.0
    for s in read(tmp_path / "d1" / "degree_summary.csv"):
        group = [r for r in nets if r["target_degree"] == s["target_degree"]]
        assert float(s["psi_mean"]) == pytest.approx(np.mean([float(r["psi"]) for r in group]))
        assert float(s["disconnected_fraction"]) == pytest.approx(
            np.mean([r["connected"] == "0" for r in group])
        )


def test_random_networks_keep_start_and_goal_and_hit_the_degree():
    scn = parse_scenario(held_out())
    net = random_network(scn, 120, seed=11)
    assert len(net.robots) == 120 and (net.start, net.goal) == (0, 1)
    assert net.robots[0] == scn.robots[scn.start] and net.robots[1] == scn.robots[scn.goal]
    assert random_network(scn, 120, seed=11) == net
    r = range_for_degree(net, 9.0)
    nbs = World(net.__class__(**{**net.__dict__, "comm_range": r})).neighbors()
    assert sum(len(v) for v in nbs.values()) / len(nbs) == pytest.approx(9.0, abs=2 / len(nbs))


def test_disconnected_plan_has_psi_zero():
    data = held_out()
    data["comm_range"] = 0.3  # nobody talks to anybody much
    result, _ = plan_once(parse_scenario(data))
    assert result["path"] == [] and result["psi"] == 0.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["alpha", "fig9_arena", "--values", "0,abc"], "expected a number for alpha"),
        (["alpha", "fig9_arena", "--values", "1,-2"], "alpha must be >= 0"),
        (["alpha", "fig9_arena", "--values", "1,,2"], "comma-separated alpha values"),
        (["alpha", "fig9_arena", "--values", "nan"], "finite"),
        (["alpha", "fig9_arena", "--seeds", "0"], "positive integer"),
        (["alpha", "fig9_arena", "--tau", "1,-1"], "tau must be >= 0"),
        (["alpha", "fig9_arena", "--tau", ""], "comma-separated tau values"),
        (["alpha", "fig9_arena", "--jobs", "two"], "positive integer"),
        (["degree", "fig9_arena", "--degrees", "20:3"], "LO <= HI"),
        (["degree", "fig9_arena", "--degrees", "a:5"], "expected a number for LO"),
        (["degree", "fig9_arena", "--degrees", "0:5"], "must be > 0"),
        (["degree", "fig9_arena", "--degrees", "3:9:0"], "STEP must be > 0"),
        (["degree", "fig9_arena", "--networks", "0"], "positive integer"),
        (["degree", "fig9_arena", "--vary", "size"], "invalid choice"),
        (["degree", "fig9_arena", "--alpha", "-1"], "alpha must be >= 0"),
    ],
)
def test_bad_arguments_exit_2_with_a_message(args, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["sweep", *args, "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_missing_out_and_unknown_scenario_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["sweep", "alpha", "fig9_arena"])
    assert exc.value.code == 2 and "--out" in capsys.readouterr().err
    assert main(["sweep", "alpha", "no_such_world", "--out", str(tmp_path)]) == 2
    assert "no such file and no shipped scenario" in capsys.readouterr().err
    assert not (tmp_path / "degree.csv").exists()


@pytest.mark.slow
@pytest.mark.zenoh
def test_a_zenoh_plan_equals_the_memory_plan():
    scn = load_scenario("fig11a_rotation_penalty")
    over_zenoh, _ = plan_once(scn, "zenoh")
    in_memory, _ = plan_once(scn, "memory")
    assert over_zenoh["transport"] == "zenoh"
    assert over_zenoh["path"] == in_memory["path"]
    assert over_zenoh["psi"] == pytest.approx(in_memory["psi"])
    assert [r["cost"] for r in over_zenoh["robots"]] == pytest.approx(
        [r["cost"] for r in in_memory["robots"]]
    )


def test_the_transport_is_checked_before_any_plan(tmp_path):
    scn = parse_scenario({**held_out(), "cost": {"alpha": 1.0}})
    with pytest.raises(TransportUnavailable, match="unknown transport"):
        plan_once(scn, "carrier-pigeon")
    assert CostParams().alpha == 1.0  # untouched defaults: the sweep replaces alpha per plan only


@pytest.mark.slow
def test_fig8_before_and_after_the_door_closes(tmp_path):
    from shapely.geometry import LineString, Polygon

    from deploy.experiments.before_after import draw_before_after, panels
    from sim_world.carry import clearances, obstacles
    from sim_world.reference.swept import swept_reference_carry

    scn = load_scenario("fig8_doors")
    upper = Polygon(next(d.polygon for d in scn.doors if d.name == "upper"))
    drawn = panels(scn, "paper") + panels(scn, "swept")
    for k, panel in enumerate(drawn):
        after = k % 2 == 1
        assert {d.name: d.closed for d in panel.scenario.doors} == {"upper": after, "lower": False}
        line = LineString([panel.robots[i][:2] for i in panel.path])
        assert panel.path[0] == scn.start and panel.path[-1] == scn.goal
        assert line.intersects(upper) is not after  # through the upper door, then round by the lower one
        clear = clearances(panel.poses, scn.obj, obstacles(panel.scenario, {}), scn.bounds)
        if k >= 2:  # the swept swarm's box never touches anything, and its path is its reference's
            assert clear.min() > 0.0
            _, states, _ = swept_reference_carry(World(panel.scenario.with_model("swept")))
            assert [rid for rid, _ in states] == panel.path
    assert draw_before_after(drawn, tmp_path / "fig8.png").stat().st_size > 0


@pytest.mark.slow
def test_a_sweep_plans_the_swept_model_when_asked(tmp_path):
    code = main(["sweep", "alpha", "fig9b_wall_openings", "--values", "0,8", "--model", "swept", "--out",
                 str(tmp_path), "--jobs", "1", "--quiet"])  # fmt: skip
    assert code == 0
    assert json.loads((tmp_path / "sweep.json").read_text())["model"] == "swept"
    runs = json.loads((tmp_path / "alpha_paths.json").read_text())["scenarios"][0]["runs"]
    scn = load_scenario("fig9b_wall_openings")
    for row, run in zip(read(tmp_path / "alpha.csv"), runs, strict=True):
        data = scn.to_json()
        data["cost"]["model"] = "swept"
        data["cost"]["alpha"] = float(row["alpha"])
        _, states, _ = swept_reference_carry(World(parse_scenario(data)))
        assert row["converged"] == "1" and run["path"] == [rid for rid, _ in states]
        assert float(row["min_clearance"]) > 0.0  # the swept model's box never touches anything
    assert [int(r["sm_robots"]) for r in read(tmp_path / "alpha.csv")][-1] == 0  # the safe way at alpha 8

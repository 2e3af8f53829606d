"""Per-run credentials of a local Zenoh run, and `--run DIR`: joining that run by hand with them.

`swarmpath run` (run_swarm) makes them before the router starts, so that no other process on the
machine can join the run's router, and the robots sign what they advertise:

    <out>/run.json               {"endpoint": "tls/127.0.0.1:<port>", "swarm": ..., "insecure": false,
                                  "creds": "creds"}; with --insecure the tcp endpoint, "creds": null
    <out>/creds/        (0700)   the run's own CA, ca.crt (its key is deleted once every certificate is
                                 issued: nobody can add an identity to a running swarm)
      <cn>.crt, <cn>.key (0600)  router, world, monitor, operator (inject, the view), and each agent
                                 process: robot-<id> alone, agents-<k> packed, robots that the scenario's
                                 add events bring included
      <cn>.json5                 that identity's Zenoh config: it dials the router with the identity's
                                 certificate
      router.yaml                the router's: it listens on the run's tls endpoint with mTLS and the
                                 access control (deploy/hosts/security.py); JSON, which is YAML too
                                 (ROUTER_CFG says why)
      <cn>.sign (0600), roster.json   the agent processes' signing keys and the public roster
                                 (agent/signing/material.py)

A by-hand command given `--run DIR` (inject, monitor, agents, world, the view) reads DIR/run.json and
connects with the identity it stands for: the operator for inject and the view, the monitor, the world,
the agent process that hosts the robots asked for.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from agent.protocol.keys import DEFAULT_SWARM, Keys
from agent.zenoh.config import config_dict, make_config
from deploy.hosts import security
from sim_world.modes import write_private

OPERATOR = "operator"  # the identity of inject and the view
ROUTER, WORLD, MONITOR = "router", "world", "monitor"
RUN_FILE = "run.json"
CREDS_DIR = "creds"
ROSTER_FILE = "roster.json"  # agent/signing/material.py writes it under this name
HOST = "127.0.0.1"
HOST_NAMES = ("localhost",)  # the router's certificate names both: a client may dial either
# The router's config holds key expressions per robot (a packed robot's actuator and gone keys, megabytes
# at 100,000 robots): Zenoh reads a `.json5` file with its JSON5 parser, several times slower on that
# than its YAML parser on the same JSON text (docs/performance.md), and JSON is YAML.
ROUTER_CFG = "router.yaml"


class RunError(ValueError):
    """A run directory that cannot be used; the message is one line for the user."""


def agent_cn(k: int, ids: Sequence[int]) -> str:
    """The identity of a launcher's k-th agent process (the inventory's rule, on one host)."""
    return f"robot-{ids[0]}" if len(ids) == 1 else f"agents-{k}"


@dataclass(frozen=True)
class Identity:
    """One certificate holder of a run (what the access control needs: deploy/hosts/security.Subject)."""

    cn: str
    role: str  # a role of security.ROLE_GRANTS
    robots: tuple[int, ...] = ()
    packed: bool = (
        False  # its robots stepped as one batch: their own keys only between its gaps (security.ALONE)
    )


@dataclass(frozen=True)
class RunCredentials:
    """A run's credentials directory and who is in it."""

    dir: Path
    swarm: str
    agents: tuple[Identity, ...]

    def cfg(self, cn: str) -> Path:
        return self.dir / (ROUTER_CFG if cn == ROUTER else f"{cn}.json5")

    @property
    def roster(self) -> Path:
        return self.dir / ROSTER_FILE

    def sign_key(self, cn: str) -> Path:
        return self.dir / f"{cn}.sign"

    def client_argv(self, cn: str) -> list[str]:
        """The connection flags of a child with identity cn (its config names the endpoint)."""
        return ["--cfg", str(self.cfg(cn))]

    def agent_argv(self, cn: str) -> list[str]:
        """An agent process's connection flags: its config, and the signing material of signed mode."""
        return [*self.client_argv(cn), "--roster", str(self.roster), "--sign-key", str(self.sign_key(cn))]

    def identities(self) -> list[Identity]:
        fixed = [Identity(WORLD, "world"), Identity(MONITOR, "monitor"), Identity(OPERATOR, "operator")]
        return [*fixed, *self.agents]

    def write_configs(self, endpoint: str) -> None:
        """Every identity's Zenoh config for a router at endpoint (again when the port changes)."""
        keys = Keys(self.swarm)
        acl = security.access_control(self.identities(), keys)
        limits = security.key_rate_limits((a.robots for a in self.agents), keys)
        tls = security.router_tls(self.dir, ROUTER)
        router = config_dict("router", listen=[endpoint], tls=tls, access_control=acl, downsampling=limits)
        write_private(self.cfg(ROUTER), json.dumps(router) + "\n")  # one line: the C encoder, not indent's
        for ident in self.identities():
            tls = security.client_tls(self.dir, ident.cn)
            _write_json(self.cfg(ident.cn), config_dict("client", connect=[endpoint], tls=tls))


def forget_run(out_dir: Path) -> None:
    """Remove an earlier run's run.json and credentials from out_dir: nobody joins a run that is over,
    and none of its identities joins the next one."""
    (Path(out_dir) / RUN_FILE).unlink(missing_ok=True)
    shutil.rmtree(Path(out_dir) / CREDS_DIR, ignore_errors=True)


def make_credentials(
    out_dir: Path, swarm: str, agents: Sequence[tuple[str, Sequence[int]]], *, batched: bool = False
) -> RunCredentials:
    """A fresh out_dir/creds for a run of swarm whose agent processes are agents [(cn, ids), ...];
    `batched`: a process of several robots steps them as one batch (not --session-per-agent)."""
    from agent.signing.material import write_signing_material
    from deploy.hosts.certs import CertSpec, issue

    forget_run(out_dir)
    creds = Path(out_dir) / CREDS_DIR
    creds.mkdir(mode=0o700, parents=True)
    run = RunCredentials(
        creds,
        swarm,
        tuple(Identity(cn, "agents", tuple(ids), batched and len(ids) > 1) for cn, ids in agents),
    )
    names = CertSpec(ROUTER, server=True, dns_names=HOST_NAMES, ip_addresses=(HOST,))
    clients = [CertSpec(i.cn, dns_names=HOST_NAMES, ip_addresses=(HOST,)) for i in run.identities()]
    issue([names, *clients], creds, ca_cn=f"swarmpath run CA ({swarm})")
    security.key_path(creds, security.CA_NAME).unlink()
    write_signing_material(creds, [(cn, list(ids)) for cn, ids in agents], swarm)
    return run


def _write_json(path: Path, data: dict[str, Any]) -> None:
    write_private(path, json.dumps(data, indent=1) + "\n")


def write_rate_limits(out_dir: Path, swarm: str, groups: Sequence[Sequence[int]]) -> Path:
    """out_dir/router-limits.json5: the rate limits of an insecure run's router (a run with credentials
    has them in its router's config): the `--cfg` it is started with."""
    path = Path(out_dir) / "router-limits.json5"
    _write_json(path, {"downsampling": security.key_rate_limits(groups, Keys(swarm))})
    return path


def write_run_file(out_dir: Path, endpoint: str, swarm: str, *, insecure: bool) -> Path:
    """out_dir/run.json: where the run's router is and how to join it (`--run`)."""
    path = Path(out_dir) / RUN_FILE
    data = {
        "endpoint": endpoint,
        "swarm": swarm,
        "insecure": insecure,
        "creds": None if insecure else CREDS_DIR,
    }
    _write_json(path, data)
    return path


@dataclass(frozen=True)
class RunInfo:
    """What run.json says, its credentials directory resolved."""

    endpoint: str
    swarm: str
    creds: Path | None  # None: an --insecure run, nothing to show

    def cfg(self, cn: str) -> Path:
        assert self.creds is not None
        path = self.creds / f"{cn}.json5"
        if not path.is_file():
            raise RunError(f"{self.creds}: no credentials for {cn!r}")
        return path


def read_run(run_dir: Path) -> RunInfo:
    """run_dir/run.json, or RunError saying in one line why it cannot be used."""
    path = Path(run_dir) / RUN_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else "not JSON"
        raise RunError(
            f"--run {run_dir}: cannot read {path} ({why}); is it the --out of a `swarmpath run`?"
        ) from None
    try:
        endpoint, swarm, insecure = data["endpoint"], data["swarm"], data["insecure"]
        creds = data["creds"]
        if not (isinstance(endpoint, str) and isinstance(swarm, str) and isinstance(insecure, bool)):
            raise TypeError
        if not insecure and not isinstance(creds, str):
            raise TypeError
        Keys(swarm)
    except (KeyError, TypeError, ValueError):
        raise RunError(
            f"--run {run_dir}: {path} is not a run file (endpoint, swarm, insecure, creds)"
        ) from None
    creds_dir = None if insecure else Path(run_dir) / creds
    if creds_dir is not None and not os.access(creds_dir, os.R_OK | os.X_OK):
        raise RunError(f"--run {run_dir}: cannot read its credentials in {creds_dir}")
    return RunInfo(endpoint, swarm, creds_dir)


def run_client_config(run_dir: Path, cn: str) -> zenoh.Config:
    """The Zenoh config of a client joining the run in run_dir as identity cn (RunError if it cannot)."""
    run = read_run(run_dir)
    if run.creds is None:
        return make_config("client", connect=[run.endpoint])
    return make_config("client", cfg_file=str(run.cfg(cn)))


def add_run_arg(parser: argparse.ArgumentParser, cn: str | None = OPERATOR) -> None:
    """--run DIR: join the run whose --out is DIR, as identity cn (None: the command chooses, as
    `swarmpath agents` does by the robots it starts). deploy/cli.py applies it (apply_run)."""
    parser.add_argument(
        "--run",
        type=Path,
        default=None,
        metavar="DIR",
        help="join the local run whose --out is DIR, with its credentials (instead of --connect/--cfg)",
    )
    parser.set_defaults(run_as=cn)


def apply_run(args: argparse.Namespace) -> None:
    """Turn --run DIR into the connection flags of identity args.run_as: --connect, --cfg, --swarm."""
    run = run_of(args)
    args.connect = [run.endpoint]
    if run.creds is not None:
        args.cfg = str(run.cfg(args.run_as))
        if getattr(args, "roster", False) is None:  # a command that reads the roster (the monitor)
            args.roster = run.creds / ROSTER_FILE


def run_of(args: argparse.Namespace) -> RunInfo:
    """The run of --run DIR, checked against the other connection flags; sets args.swarm to its swarm."""
    if args.connect or getattr(args, "cfg", None):
        raise RunError("--run DIR gives the connection: leave out --connect and --cfg")
    run = read_run(args.run)
    if args.swarm not in (DEFAULT_SWARM, run.swarm):
        raise RunError(f"--swarm {args.swarm}: the run in {args.run} is swarm {run.swarm!r}")
    args.swarm = run.swarm
    return run


def hosting(run: RunInfo, ids: Sequence[int]) -> list[tuple[list[int], list[str]]]:
    """`swarmpath agents --run`: the run's agent processes that host robots ids, as (their ids, their
    connection flags); RunError if ids ask for part of a packed process (its identity is all of it)."""
    from agent.run.process import id_spec
    from agent.signing.material import Roster

    assert run.creds is not None
    try:
        roster = Roster.load(run.creds / ROSTER_FILE)
    except (OSError, ValueError) as exc:
        raise RunError(f"{run.creds / ROSTER_FILE}: cannot read the roster ({exc})") from None
    creds = RunCredentials(run.creds, run.swarm, ())
    want, out = set(ids), []
    for cn in roster.signers:
        hosted = list(roster.ids_of(cn))
        if not want & set(hosted):
            continue
        if not set(hosted) <= want:
            left = id_spec(sorted(set(hosted) - want))
            raise RunError(
                f"robots {id_spec(hosted)} share process {cn}: start them together (missing {left})"
            )
        out.append((hosted, creds.agent_argv(cn)))
    missing = want - {i for hosted, _ in out for i in hosted}
    if missing:
        raise RunError(
            f"the run in {run.creds.parent} has no credentials for robots {id_spec(sorted(missing))}"
        )
    return out

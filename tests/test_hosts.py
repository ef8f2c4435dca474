"""Workers across hosts: network namespaces as hosts, a router, placement by host.

Real processes in real namespaces (root and iproute2, which `.ci/run` installs); the
namespaces and everything in them are removed at the end, also when a test fails.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
from pathlib import Path

import pytest
from conftest import CLI
from zendyn.actors.data.transport import free_port
from zendyn.deploy.lab.labrun import lab_hosts, run_across
from zendyn.deploy.lab.netns import Lab, sweep
from zendyn.schema import ZendynError, build_schema, load_robot

needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="network namespaces need root")


def _lab_namespaces(tag: str) -> list[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True)
    return [line for line in out.stdout.splitlines() if line.startswith(tag)]


@needs_root
def test_a_run_over_three_namespace_hosts_equals_pinocchio(tmp_path: Path) -> None:
    """Router, driver and three worker hosts, each its own namespace; level III pinned to
    host h2 by a host placement file; results equal Pinocchio; cross-host latency kept."""
    rules = tmp_path / "hosts.toml"
    rules.write_text('"level:III" = "h2"\n')
    layout = {"h1": 1, "h2": 1, "h3": 1}
    with Lab(lab_hosts(layout)) as lab:
        tag = lab.tag
        assert len(_lab_namespaces(tag)) == 6  # the hub and five hosts
        s = run_across(lab, "mh1", layout, [
            "--robot", "ur5", "--ticks", "600", "--batch", "4", "--window", "4",
            "--placement", f"host:{rules}",
        ])  # fmt: skip
    assert _lab_namespaces(tag) == []  # removed, with everything that ran in them
    assert s["completed"] == 600 and s["malformed_payloads"] == 0
    assert s["max_abs_diff_pinocchio"] <= 1e-9 and s["max_abs_diff_reference"] <= 1e-11
    by_host = {w["host"]: w for w in s["workers"]}
    assert sorted(by_host) == ["h1", "h2", "h3"]
    schema = build_schema(load_robot("ur5"))
    level3 = sum(1 for n in schema.nodes if n.paper_level == "III")
    assert by_host["h2"]["actors"] >= level3 > 0
    assert 0 < s["latency_ms"]["p50"] <= s["latency_ms"]["p99"]
    print(f"cross-host latency ms: {s['latency_ms']}")  # kept in the test log


@needs_root
def test_the_lab_is_removed_when_the_body_fails() -> None:
    with pytest.raises(RuntimeError, match="boom"), Lab(["a", "b"]) as lab:
        tag = lab.tag
        lab.popen("a", ["sleep", "60"])
        raise RuntimeError("boom")
    assert _lab_namespaces(tag) == []
    assert sweep() == []


def _probe(lab: Lab, src: str, dst: str) -> int:
    """errno of a TCP connect from host `src` to port 9 of host `dst` (111: refused, that is,
    reached a host with nothing listening there)."""
    code = (
        "import socket; s = socket.socket(); s.settimeout(2);"
        f" print(s.connect_ex(('{lab.address(dst)}', 9)))"
    )
    proc = lab.popen(src, ["python3", "-c", code], stdout=subprocess.PIPE, text=True)
    out, _ = proc.communicate(timeout=20)
    return int(out)


@needs_root
def test_hosts_of_a_lab_reach_each_other_until_the_link_is_cut() -> None:
    with Lab(["a", "b"]) as lab:
        assert _probe(lab, "a", "b") == errno.ECONNREFUSED
        lab.set_link("b", up=False)
        assert _probe(lab, "a", "b") != errno.ECONNREFUSED
        lab.set_link("b", up=True)
        assert _probe(lab, "a", "b") == errno.ECONNREFUSED
        route = subprocess.run(
            ["ip", "netns", "exec", lab.namespace("a"), "ip", "route"],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        assert "default" not in route.stdout  # no way out of the lab


def test_lab_refuses_bad_host_lists() -> None:
    if os.geteuid() != 0:
        pytest.skip("root only")
    with pytest.raises(ZendynError, match="distinct names"):
        Lab(["a", "a"])


def test_two_runs_on_one_router_do_not_interfere(tmp_path: Path) -> None:
    """Two drivers with their own workers, all peers of one router on loopback."""
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(
        [*CLI, "router", "--listen", router_ep], stdout=subprocess.PIPE, text=True
    )
    try:
        assert router.stdout is not None and router.stdout.readline().startswith("zendyn router")
        runs = []
        for run, robot, seed in (("ra", "ur5", "1"), ("rb", "panda", "2")):
            cmd = [*CLI, "run", "--run", run, "--robot", robot, "--seed", seed, "--ticks", "400",
                   "--trajectory", "random", "--workers", "2", "--connect", router_ep,
                   "--json", str(tmp_path / f"{run}.json"), "--quiet"]  # fmt: skip
            runs.append(subprocess.Popen(cmd))
        assert [p.wait(timeout=240) for p in runs] == [0, 0]
    finally:
        router.terminate()
        router.wait(timeout=10)
    for run, dof in (("ra", 6), ("rb", 7)):
        s = json.loads((tmp_path / f"{run}.json").read_text())
        assert s["run"] == run and s["dof"] == dof and s["completed"] == 400
        assert s["max_abs_diff_pinocchio"] <= 1e-9 and s["malformed_payloads"] == 0
        assert s["duplicates_suppressed"] == 0


@needs_root
def test_workers_behind_two_routers_serve_one_run() -> None:
    """Routers r1 and r2 (r2 connects to r1); a worker host behind each, the driver behind
    r2, every session a client of its router: the run crosses both routers."""
    with Lab(["r1", "r2", "h1", "h2", "driver"]) as lab:
        r1, r2 = (f"tcp/{lab.address(r)}:7447" for r in ("r1", "r2"))
        routers = [
            lab.popen("r1", [*CLI, "router", "--listen", r1], stdout=subprocess.PIPE, text=True),
            lab.popen("r2", [*CLI, "router", "--listen", r2, "--connect", r1],
                      stdout=subprocess.PIPE, text=True),
        ]  # fmt: skip
        for proc in routers:
            assert proc.stdout is not None and proc.stdout.readline().startswith("zendyn router")
        for host, router in (("h1", r1), ("h2", r2)):
            lab.popen(host, [*CLI, "worker", "--run", "rr", "--id", f"{host}-w0", "--host", host,
                             "--mode", "client", "--connect", router])  # fmt: skip
        out = subprocess.run(
            ["ip", "netns", "exec", lab.namespace("driver"), *CLI, "run", "--run", "rr",
             "--workers", "0", "--expect-workers", "2", "--mode", "client", "--connect", r2,
             "--robot", "panda", "--ticks", "300", "--json", "-"],
            capture_output=True, text=True, timeout=240, check=True,
        )  # fmt: skip
    s = json.loads(out.stdout)
    assert s["completed"] == 300 and s["max_abs_diff_pinocchio"] <= 1e-9
    assert sorted(w["host"] for w in s["workers"]) == ["h1", "h2"]

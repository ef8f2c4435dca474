"""`zendyn scenario`: run or check scripted scenario files."""

from __future__ import annotations

import argparse
from pathlib import Path

from zendyn.actors.cli.words import examples
from zendyn.actors.data.keys import key_chunk
from zendyn.actors.data.output import emit
from zendyn.deploy.lab.scenario import Scenario, ScenarioError, load_scenario
from zendyn.deploy.lab.scenario_run import run_inside, run_scenario
from zendyn.deploy.lab.verdict import table


def _save_path(save: Path | None, name: str, many: bool) -> Path | None:
    if save is None or not many:
        return save
    return save.with_name(f"{save.stem}-{key_chunk(name)}{save.suffix}")


def _load_all(files: list[Path]) -> list[Scenario]:
    scenarios, problems = [], []
    for path in files:
        try:
            scenarios.append(load_scenario(path))
        except ScenarioError as exc:
            problems.append(str(exc))
    if problems:
        raise ScenarioError("\n".join(problems) if len(problems) > 1 else problems[0])
    return scenarios


def _run_command(args: argparse.Namespace) -> int:
    scenarios = _load_all(args.files)
    if args.inside:
        outcomes = [run_inside(scenarios[0], args.inside, args.rerun_save)]
    else:
        outcomes = []
        for s in scenarios:
            save = _save_path(args.rerun_save, s.name, len(scenarios) > 1)
            outcomes.append(run_scenario(s, save, args.dashboard))
            if args.json != "-" and not args.inside:
                print(table(s.name, outcomes[-1]["expectations"]), flush=True)
    result = {"scenarios": outcomes}
    emit(result, args.json, None)
    return 0 if all(o["passed"] for o in outcomes) else 1


def _check_command(args: argparse.Namespace) -> int:
    for s in _load_all(args.files):
        ticks = (
            "ticks from its file" if s.trajectory.kind == "file" else f"{s.trajectory.ticks} ticks"
        )
        print(f"{s.path}: valid ({s.name}: {len(s.faults)} faults, {ticks})")
    return 0


def register(commands: argparse._SubParsersAction) -> None:
    """Add `scenario run` and `scenario check` to the CLI."""
    run_examples = (
        "zendyn scenario run tests/scenarios/ur5-kill-one-worker.toml",
        "zendyn scenario run tests/scenarios/ur5-baseline.toml --json - --rerun-save run.rrd",
    )
    check_examples = (
        "zendyn scenario check tests/scenarios/*.toml",
        "zendyn scenario check tests/scenarios/ur5-baseline.toml tests/scenarios/z1-min-jerk.toml",
    )
    p = commands.add_parser(
        "scenario", help="run or check scenario files (TOML)",
        **examples(*run_examples, check_examples[0]),
    )  # fmt: skip
    sub = p.add_subparsers(dest="scenario_command", required=True, metavar="ACTION")
    r = sub.add_parser(
        "run", help="run scenarios and check their expectations", **examples(*run_examples)
    )
    r.add_argument("files", nargs="+", type=Path, metavar="FILE")
    r.add_argument("--json", help="write the outcomes as JSON to FILE, or - for stdout")
    r.add_argument("--dashboard", action="store_true", help="serve each run's live dashboard")
    r.add_argument("--rerun-save", type=Path, metavar="FILE.rrd", help="record each run")
    r.add_argument("--inside", type=Path, help=argparse.SUPPRESS)  # the lab's driver side
    r.set_defaults(func=_run_command)
    c = sub.add_parser("check", help="validate scenario files only", **examples(*check_examples))
    c.add_argument("files", nargs="+", type=Path, metavar="FILE")
    c.set_defaults(func=_check_command)

"""Every command line the docs show still parses and runs as printed.

The commands come from README.md, deploy/README.md and docs/*.md: each line of a fenced
`bash` block and each inline `zendyn ...` span. A synopsis (`[--opt X]`, `FILE`, `…`) must
name a subcommand and options that exist; a bare `zendyn COMMAND` mention, a command that
exists; every other command runs, with fewer ticks (`--ticks` at most 200, one short bench
measurement), and must exit 0. A block with a `zendyn router` line is a lab: its commands
run on network-namespace hosts (the router, each worker's `--host`, a driver), as printed
(unless the block is marked not run).
A command is skipped only where the doc marks it, next to it, with
`<!-- not run by the docs tests: REASON -->`. The `--help` examples of every subcommand
must parse too. `pip install` in front of a command is the environment's (it is what runs
these tests) and is left out.
"""

from __future__ import annotations

import argparse
import glob
import os
import re
import shlex
import signal
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest
from conftest import CLI
from zendyn.actors.cli import build_parser
from zendyn.actors.data.transport import free_port
from zendyn.deploy.lab.netns import Lab

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", ROOT / "deploy" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SKIP = r"<!--\s*not run by the docs tests:\s*(?P<skip>(?:(?!-->).)+?)\s*-->"
FENCE = re.compile(rf"(?:{SKIP}\s*\n)?[ \t]*```bash\n(?P<body>.*?)\n[ \t]*```", re.S)
INLINE = re.compile(rf"`(?P<cmd>zendyn [^`]+)`(?:[\s,.;:)]*{SKIP})?", re.S)
PLACEHOLDER = re.compile(r"(^|\s)[A-Z][A-Z0-9_]*(\.\w+)?…?(\s|$|\|)|[\[\]|…]|\.\.\.")
MAX_TICKS = 200
TIMEOUT_S = 240


@dataclass(frozen=True)
class Shown:
    """A command as a doc shows it: where, the text, and the block it belongs to."""

    doc: str
    line: int
    text: str
    block: int | None  # the fenced block's index in its doc, or None for an inline span
    skip: str | None

    @property
    def id(self) -> str:
        return f"{self.doc}:{self.line}"


def _commands_of_block(body: str) -> list[tuple[int, str]]:
    """(line offset, command) of a bash block: continuations joined, comments dropped."""
    out: list[tuple[int, str]] = []
    pending, start = "", 0
    for i, raw in enumerate(body.splitlines()):
        line = raw.strip()
        if not pending:
            start = i
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        text = (pending + line).split(" #", 1)[0].strip()
        pending = ""
        if text and not text.startswith("#"):
            out.append((start, text))
    return out


def shown() -> list[Shown]:
    """Every command of the docs, in order."""
    found: list[Shown] = []
    for path in DOCS:
        doc = str(path.relative_to(ROOT))
        text = path.read_text()
        for n, m in enumerate(FENCE.finditer(text)):
            first = text.count("\n", 0, m.start("body")) + 1
            for offset, cmd in _commands_of_block(m.group("body")):
                found.append(Shown(doc, first + offset, cmd, n, m.group("skip")))
        prose = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)
        for m in INLINE.finditer(prose):
            cmd = " ".join(m.group("cmd").split())
            line = prose.count("\n", 0, m.start()) + 1
            found.append(Shown(doc, line, cmd, None, m.group("skip")))
    return found


def _zendyn_part(cmd: str) -> list[str]:
    """The zendyn words of a command (`pip install ... &&` in front left out)."""
    parts = [p.strip() for p in cmd.split("&&")]
    parts = [p for p in parts if not p.startswith("pip install")]
    assert len(parts) == 1 and parts[0].startswith("zendyn "), (
        f"{cmd!r}: the docs tests run zendyn commands only; mark others as not run"
    )
    return shlex.split(parts[0])


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {o for a in parser._actions for o in a.option_strings}


def _check_synopsis(text: str) -> None:
    """A synopsis names an existing subcommand (path) and only its options."""
    words = text.replace("[", " ").replace("]", " ").replace("|", " ").split()[1:]
    parser = build_parser()
    while (subs := _subparsers(parser)) and words and not words[0].startswith("-"):
        assert words[0] in subs, f"{text!r}: no subcommand {words[0]!r}"
        parser, words = subs[words[0]], words[1:]
    known = _options(parser)
    for word in words:
        option = word.split("=", 1)[0].rstrip("…")
        if option.startswith("--"):
            assert option in known, f"{text!r}: `{option}` is not an option of it"


def _synopsis(text: str) -> bool:
    return bool(PLACEHOLDER.search(text.split(" ", 1)[1]))


SHOWN = shown()
RUNNABLE = [
    s for s in SHOWN if (not _synopsis(s.text) and len(s.text.split()) > 2) or "&&" in s.text
]
LAB_BLOCKS = sorted(
    {
        (s.doc, s.block)
        for s in RUNNABLE
        if s.block is not None and " router " in f"{s.text} " and s.skip is None
    }
)
ALONE = [s for s in RUNNABLE if (s.doc, s.block) not in LAB_BLOCKS]
by_text: dict[str, Shown] = {}
for s in ALONE:
    by_text.setdefault(s.text, s)  # the same command shown twice runs once
ALONE = list(by_text.values())


def test_the_docs_show_commands_and_marks_give_reasons() -> None:
    assert len(SHOWN) > 40 and LAB_BLOCKS, "the extraction found the docs' commands"
    assert all(s.skip is None or len(s.skip) > 10 for s in SHOWN)


def test_every_synopsis_and_mention_names_real_commands_and_options() -> None:
    for s in SHOWN:
        if s in RUNNABLE:
            continue
        try:
            _check_synopsis(s.text)
        except AssertionError as exc:
            raise AssertionError(f"{s.id}: {exc}") from None


def test_every_help_example_parses() -> None:
    parser = build_parser()
    examples = []
    pending = [parser]
    while pending:
        p = pending.pop()
        subs = _subparsers(p)
        pending += subs.values()
        if (p is not parser and not subs) or p.epilog:
            assert p.epilog and p.epilog.startswith("examples:"), f"{p.prog}: no examples"
            lines = [ln.strip() for ln in p.epilog.splitlines()[1:] if ln.strip()]
            assert 2 <= len(lines) <= 3, f"{p.prog}: {len(lines)} examples"
            examples += lines
    for line in examples:
        try:
            build_parser().parse_args(shlex.split(line)[1:])
        except SystemExit:
            raise AssertionError(f"--help example {line!r} does not parse") from None


def _small(words: list[str]) -> list[str]:
    """The same command with fewer ticks: `--ticks` at most MAX_TICKS, one short bench
    measurement per placement (and one pair for telemetry's cost), a free port for a dashboard's viewer."""
    args = list(words[1:])

    def setting(option: str, value: str, replace: bool = True) -> None:
        if option in args:
            i = args.index(option) + 1
            if replace:
                args[i] = value
        else:
            args.extend([option, value])

    if args[0] == "run" and "--serve" not in args:
        given = int(args[args.index("--ticks") + 1]) if "--ticks" in args else MAX_TICKS
        setting("--ticks", str(min(given, MAX_TICKS)))
        if "--dashboard" in args:
            setting("--port", str(free_port()), replace=False)
    if args[0] == "bench":
        batches = args[args.index("--batches") + 1] if "--batches" in args else "1"
        setting("--batches", batches.split(",")[0])
        setting("--seconds", "0.2")
        setting("--telemetry-pairs", "1")
        setting("--repeats", "1")
    return [*CLI, *args]


def _expanded(words: list[str], cwd: Path) -> list[str]:
    """The shell's glob expansion of the words, in `cwd`."""
    out = []
    for word in words:
        matches = sorted(glob.glob(word, root_dir=cwd)) if glob.has_magic(word) else []
        out += matches or [word]
    return out


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A folder that has the repository's tests, deploy and docs (paths in the docs are
    relative to the clone) and takes the files the commands write."""
    for name in ("tests", "deploy", "docs"):
        (tmp_path / name).symlink_to(ROOT / name)
    for var in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(var, str(tmp_path / var.lower()))
    return tmp_path


def _until_line(proc: subprocess.Popen[str], prefix: str) -> str:
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith(prefix):
            return line
    msg = f"exited ({proc.wait()}) before printing {prefix!r}"
    raise AssertionError(msg)


@pytest.mark.parametrize("s", ALONE, ids=[s.id for s in ALONE])
def test_a_documented_command_runs(s: Shown, workdir: Path) -> None:
    if s.skip:
        pytest.skip(s.skip)
    words = _zendyn_part(s.text)
    try:
        build_parser().parse_args(words[1:])
    except SystemExit as exc:
        if exc.code != 0:  # --help exits 0
            raise AssertionError(f"{s.id}: {s.text!r} does not parse") from None
    cmd = _expanded(_small(words), workdir)
    if words[1] == "router" or "--serve" in words:  # up until told to stop
        proc = subprocess.Popen(cmd, cwd=workdir, stdout=subprocess.PIPE, text=True)
        try:
            _until_line(proc, "zendyn router" if words[1] == "router" else "serving run")
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=30) == 0, f"{s.id}: {s.text!r} did not stop cleanly"
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        return
    assert words[1] not in ("worker", "dashboard"), (
        f"{s.id}: {s.text!r} needs a run: show it in a lab block or mark it as not run"
    )
    done = subprocess.run(
        cmd, cwd=workdir, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
        stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert done.returncode == 0, f"{s.id}: {' '.join(cmd)}\n{done.stderr[-3000:]}"


def _host_of(words: list[str]) -> str:
    if words[1] == "router":
        return "router"
    if words[1] == "worker":
        return words[words.index("--host") + 1]
    assert words[1] == "run", f"{' '.join(words)}: a lab block holds router, worker and run"
    return "driver"


@pytest.mark.skipif(os.geteuid() != 0, reason="network-namespace hosts need root")
@pytest.mark.parametrize("block", LAB_BLOCKS, ids=[f"{d}:block{b}" for d, b in LAB_BLOCKS])
def test_a_documented_lab_runs_on_namespace_hosts(block: tuple[str, int], workdir: Path) -> None:
    """The router, the workers and the driver of one block, each on its host, exactly as
    printed (the driver's ticks capped)."""
    lines = [s for s in RUNNABLE if (s.doc, s.block) == block]
    assert not any(s.skip for s in lines)
    commands = [(_host_of(w), w) for w in (_zendyn_part(s.text) for s in lines)]
    workers = [h for h, w in commands if w[1] == "worker"]
    with Lab(["router", *workers, "driver"]) as lab:
        order = {"router": 0, "worker": 1, "run": 2}
        driver = None
        for host, words in sorted(commands, key=lambda c: order[c[1][1]]):
            cmd = _small(words)
            if words[1] == "router":
                assert any(lab.address("router") in w for w in words), (
                    f"the doc's router is at {lab.address('router')}, as the lab's"
                )
                router = lab.popen(host, cmd, stdout=subprocess.PIPE, text=True, cwd=workdir)
                _until_line(router, "zendyn router")
            elif words[1] == "worker":
                lab.popen(host, cmd, stdin=subprocess.DEVNULL, cwd=workdir)
            else:
                driver = lab.popen(host, cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True, cwd=workdir)  # fmt: skip
        assert driver is not None, "a lab block ends with the run"
        out, err = driver.communicate(timeout=TIMEOUT_S)
        assert driver.returncode == 0, err[-3000:]
        assert f"{MAX_TICKS}/{MAX_TICKS} ticks on {len(workers)} workers" in out, out

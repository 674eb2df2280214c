"""Every shell command the README and docs/ quote must be one the code accepts (issue 14, item 7).

Commands are read from fenced ```sh / ```bash blocks and from inline code spans that begin with
`mmqn`, `.venv/bin/mmqn`, `make` or `ros2`. Each `mmqn <command> ...` is parsed by that command's
own argparse parser (mmqn_cli.main's COMMANDS and the module's add_arguments), without running it:
an unknown command or flag, or arguments the parser refuses, fail naming the doc and the line.
`-p NAME:=VALUE` after `--ros-args` must name a node parameter. `make X` needs a Makefile target X
(and make takes no flags here). A doc that quotes `ros2 ...` must say where ros2 comes from.
A curated set of the cheap documented commands also runs, with small sizes, and must exit 0.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from controller.ros.parameters import SPECS
from mmqn_cli.main import COMMANDS

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]

# Placeholders the docs use for a value, and what stands in for them when a command is parsed.
# A token equal to a key is replaced; `<key>` inside a token too (runs/<name>).
PLACEHOLDERS = {
    "RUN": "runs/m5", "name": "m5", "F": "rooms", "S": "10000", "R": "0.5", "N": "3", "M": "0.3",
    "START": "20", "END": "60", "NAME": "controller", "DIR": "ckpt", "X,Y,YAW": "4.6,9.12,0",
    "SENSOR:KIND:START-END": "depth:dropout:30-40",
}
SEPARATORS = {"&&", "||", "|", ";"}
ROS_BUILTIN_PARAMETERS = {"use_sim_time"}
# Where a doc says the ros2 command comes from: ROS's own install (/opt/ros/<distro>, the apt
# packages) or the ros2cli package.
ROS2_SOURCE = re.compile(r"/opt/ros/|ros2cli|ros-\w+-ros-base|`ros2` (?:command|CLI) comes from")
# Docs that quote ros2 without saying where it comes from yet, each with the reason. A doc that
# no longer needs its entry fails the test, so the list cannot outlive its reasons.
ROS2_ALLOWANCE: dict[str, str] = {}


@dataclass(frozen=True)
class DocCommand:
    doc: str      # relative to the repository
    line: int
    text: str     # as quoted, whitespace collapsed
    argv: tuple[str, ...]

    def where(self) -> str:
        return f"{self.doc}:{self.line}: `{self.text}`"


def _substitute(token: str) -> str:
    if token in PLACEHOLDERS:
        return PLACEHOLDERS[token]
    return re.sub(r"<([^<>]+)>", lambda m: PLACEHOLDERS.get(m.group(1), m.group(1)), token)


def split_commands(text: str) -> list[list[str]]:
    """One shell line into its commands (split at && || | ;), comments dropped, brackets of
    optional parts ([--learning ...]) and `...` removed, placeholders substituted."""
    try:
        tokens = shlex.split(text, comments=True)
    except ValueError:   # an unbalanced quote in prose: nothing to check
        return []
    commands: list[list[str]] = [[]]
    for token in tokens:
        if token in SEPARATORS:
            commands.append([])
            continue
        token = token.strip("[]")
        if token and token not in ("...", "…"):
            commands[-1].append(_substitute(token))
    return [c for c in commands if c]


def _fenced(lines: list[str]) -> tuple[list[tuple[int, str]], set[int]]:
    """(line number, logical shell line) of the ```sh / ```bash blocks (backslash continuations
    joined), and the numbers of every line inside any fenced block."""
    shell, fenced, open_kind, pending = [], set(), None, None
    for number, line in enumerate(lines, 1):
        fence = re.match(r"\s*```\s*(\w*)", line)
        if fence:
            fenced.add(number)
            open_kind = None if open_kind is not None else fence.group(1) or "text"
            continue
        if open_kind is None:
            continue
        fenced.add(number)
        if open_kind not in ("sh", "bash"):
            continue
        start, text = pending if pending else (number, "")
        text += " " + line.strip()
        if text.endswith("\\"):
            pending = (start, text[:-1])
        else:
            pending = None
            shell.append((start, text))
    return shell, fenced


INLINE = re.compile(r"(?<!`)`([^`]+)`(?!`)")
COMMAND_START = re.compile(r"(?:\.venv/bin/)?mmqn\s|make\s|ros2\s")
MESSAGE = re.compile(r"(?:\.venv/bin/)?mmqn [\w-]+:")    # what a command prints (`mmqn run: interrupted`)


def doc_commands(path: Path) -> list[DocCommand]:
    doc = path.relative_to(REPO).as_posix()
    lines = path.read_text().splitlines()
    shell, fenced = _fenced(lines)
    found = [DocCommand(doc, number, " ".join(argv), tuple(argv)) for number, text in shell
             for argv in split_commands(text)]
    prose = "\n".join("" if n in fenced else line for n, line in enumerate(lines, 1))
    for match in INLINE.finditer(prose):
        text = " ".join(match.group(1).split())
        if COMMAND_START.match(text + " ") and not MESSAGE.match(text):
            number = prose.count("\n", 0, match.start()) + 1
            found += [DocCommand(doc, number, text, tuple(argv)) for argv in split_commands(text)]
    return found


ALL = [c for path in DOCS for c in doc_commands(path)]


def _program(argv: tuple[str, ...]) -> str:
    return Path(argv[0]).name if argv[0].endswith("/mmqn") else argv[0]


MMQN = [c for c in ALL if _program(c.argv) == "mmqn"]
MAKE = [c for c in ALL if c.argv[0] == "make"]
ROS2 = [c for c in ALL if c.argv[0] == "ros2"]


class _Refused(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """A command's parser that raises instead of printing usage and exiting."""

    def error(self, message: str):
        raise _Refused(message)


def command_parser(name: str) -> _Parser:
    parser = _Parser(prog=f"mmqn {name}", allow_abbrev=False)
    importlib.import_module(COMMANDS[name][0]).add_arguments(parser)
    return parser


def mmqn_problems(command: DocCommand) -> list[str]:
    """What is wrong with one documented `mmqn ...` command: [] when its parser accepts it."""
    args = list(command.argv[1:])
    if not args or args[0] in ("-h", "--help"):
        return []
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        return [f"{command.where()}: no command {name!r} (mmqn has {', '.join(COMMANDS)})"]
    parser = command_parser(name)
    ours, ros = (rest[:rest.index("--ros-args")], rest[rest.index("--ros-args") + 1:]) if "--ros-args" in rest \
        else (rest, [])
    problems = [f"{command.where()}: mmqn {name} has no flag {token.split('=')[0]}" for token in ours
                if token.startswith("-") and not re.fullmatch(r"-\d[\d.]*", token)
                and token.split("=")[0] not in parser._option_string_actions]
    for flag, value in zip(ros, ros[1:], strict=False):
        parameter = value.split(":=")[0]
        if flag == "-p" and parameter not in SPECS and parameter not in ROS_BUILTIN_PARAMETERS:
            problems.append(f"{command.where()}: the node has no parameter {parameter!r}")
    # a bare `mmqn export` names the command in prose; with arguments it is a command line
    if rest and not problems and "--help" not in ours and "-h" not in ours:
        try:
            parser.parse_args(rest)
        except _Refused as err:
            problems.append(f"{command.where()}: mmqn {name} refuses it: {err}")
    return problems


def makefile_targets() -> set[str]:
    text = (REPO / "Makefile").read_text()
    return {t for m in re.finditer(r"^([A-Za-z0-9_.%-][^:=\s]*)\s*:(?!=)", text, re.M) for t in m.group(1).split()}


def make_problems(command: DocCommand, targets: set[str]) -> list[str]:
    problems = []
    for token in command.argv[1:]:
        if token.startswith("-"):
            problems.append(f"{command.where()}: make has no option {token} here (the flags belong to "
                            "a command: `.venv/bin/mmqn ...`)")
        elif "=" not in token and token not in targets:
            problems.append(f"{command.where()}: the Makefile has no target {token!r}")
    return problems


# -- the parsers ---------------------------------------------------------------------------------


def test_the_docs_quote_commands_of_every_kind():
    """The extraction itself: if it found nothing, every check below would pass on nothing."""
    texts = {c.text for c in ALL}
    assert len(MMQN) > 40 and len(MAKE) > 20
    assert {"mmqn eval models/mmqn.onnx", "make demo", "mmqn run --ros-args --params-file params/controller.yaml"} \
        <= texts
    # a fenced line joined across its backslashes, and a command after `&&`
    assert any(c.doc == "docs/jetson.md" and c.argv[:3] == ("mmqn", "run", "--ros-args") and len(c.argv) == 7
               for c in MMQN)


def test_every_documented_mmqn_command_parses():
    problems = [p for c in MMQN for p in mmqn_problems(c)]
    assert not problems, "\n".join(problems)


def _quoted(line: int, text: str) -> DocCommand:
    return DocCommand("X.md", line, text, tuple(split_commands(text)[0]))


def test_the_check_names_an_unknown_flag_and_a_refused_value():
    bad = [_quoted(3, "mmqn train --total-stepz 5"), _quoted(4, "mmqn bench --only nothing"), _quoted(5, "mmqn fly"),
           _quoted(6, "mmqn run --ros-args -p no_such:=1")]
    found = [mmqn_problems(c) for c in bad]
    assert all(len(p) == 1 for p in found), found
    assert "X.md:3:" in found[0][0] and "has no flag --total-stepz" in found[0][0]
    assert "refuses it" in found[1][0] and "invalid choice" in found[1][0]
    assert "no command 'fly'" in found[2][0]
    assert "no parameter 'no_such'" in found[3][0]


def test_every_documented_make_command_is_a_target():
    targets = makefile_targets()
    assert {"demo", "test", "lint", "bench", "venv", "check-jetson"} <= targets
    problems = [p for c in MAKE for p in make_problems(c, targets)]
    assert not problems, "\n".join(problems)
    assert len(make_problems(_quoted(1, "make bench --only controller"), targets)) == 2


def test_a_doc_that_quotes_ros2_says_where_it_comes_from():
    docs = sorted({c.doc for c in ROS2})
    assert "docs/jetson.md" in docs
    missing = [d for d in docs if not ROS2_SOURCE.search((REPO / d).read_text())]
    unexplained = [f"{d} quotes `ros2 ...` but does not say where ros2 comes from" for d in missing
                   if d not in ROS2_ALLOWANCE]
    stale = [f"{d} no longer needs its ROS2_ALLOWANCE entry: remove it" for d in ROS2_ALLOWANCE if d not in missing]
    assert not unexplained + stale, "\n".join(unexplained + stale)


# Inline `--flag` spans that are not an mmqn flag, and whose they are.
OTHER_FLAGS = {"--platform": "pip download (make check-jetson)", "--no-deps": "pip install",
               "--name-with-dashes": "the pattern of mmqn run's flags", "--params-file": "a ROS argument",
               "--log-level": "a ROS argument"}


def test_every_flag_quoted_alone_is_a_flag_of_some_command():
    """`--steps` in prose, without its command: it must at least be a flag some mmqn command has,
    so a renamed flag cannot live on in a sentence."""
    flags = {f for name in COMMANDS for f in command_parser(name)._option_string_actions}
    problems = []
    for path in DOCS:
        lines = path.read_text().splitlines()
        prose = "\n".join("" if n in _fenced(lines)[1] else line for n, line in enumerate(lines, 1))
        for match in INLINE.finditer(prose):
            text = " ".join(match.group(1).split())
            for flag in text.split()[0].split("/") if text.startswith("--") else ():
                if flag.split("=")[0] not in flags | set(OTHER_FLAGS):
                    problems.append(f"{path.relative_to(REPO)}:{prose.count(chr(10), 0, match.start()) + 1}: "
                                    f"`{text}`: no mmqn command has {flag}")
    assert not problems, "\n".join(problems)


def _anchor(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_links_between_the_docs_resolve():
    assert _anchor("The `mmqn` command: flags") == "the-mmqn-command-flags"
    problems = []
    for path in DOCS:
        text = path.read_text()
        for match in re.finditer(r"\]\(([^)\s]+)\)", text):
            target = match.group(1)
            if re.match(r"[a-z]+://", target):
                continue
            file_part, _, anchor = target.partition("#")
            linked = (path.parent / file_part).resolve() if file_part else path
            where = f"{path.relative_to(REPO)}:{text.count(chr(10), 0, match.start()) + 1}: ({target})"
            if not linked.exists():
                problems.append(f"{where}: no file {file_part}")
            elif anchor and linked.suffix == ".md":
                headings = {_anchor(h) for h in re.findall(r"^#+\s+(.*)$", linked.read_text(), re.M)}
                if anchor not in headings:
                    problems.append(f"{where}: no heading #{anchor} in {linked.name}")
    assert not problems, "\n".join(problems)


# -- the cheap ones, run --------------------------------------------------------------------------

# (the command as a doc quotes it, what is added to keep it small and out of the repository)
RUN_CHEAP = [
    ("mmqn map --family rooms --seed 7", ("--out", "{tmp}")),
    ("mmqn eval models/mmqn.onnx", ("--episodes", "1", "--steps", "20", "--families", "rooms")),
    ("mmqn --help", ()),
    ("mmqn train --help", ()),
    ("mmqn run --help", ()),
]


def _run_mmqn(args: list[str]) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "mmqn_cli.main", *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize(("quoted", "extra"), RUN_CHEAP, ids=[q for q, _ in RUN_CHEAP])
def test_cheap_documented_commands_run(quoted: str, extra: tuple[str, ...], tmp_path: Path):
    assert quoted in {c.text for c in MMQN}, f"`{quoted}` is no longer quoted in the docs: update RUN_CHEAP"
    done = _run_mmqn([*shlex.split(quoted)[1:], *(a.format(tmp=tmp_path) for a in extra)])
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr and "build time" not in done.stderr, done.stderr


def test_every_command_has_help():
    for name in COMMANDS:
        done = _run_mmqn([name, "--help"])
        assert done.returncode == 0 and done.stdout.startswith(f"usage: mmqn {name}"), (name, done.stderr)

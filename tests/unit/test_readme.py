"""The README is code: its commands parse with the real CLI, and CI runs its test command."""

import re
import shlex
from pathlib import Path

import pytest

from groundstation.apps.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text()


def quickstart():
    block = re.search(r"## Quickstart.*?```sh\n(.*?)```", README, re.S).group(1)
    return [ln for ln in block.splitlines() if ln.strip()]


def test_the_quickstart_is_two_commands_and_ci_runs_the_second_exactly():
    install_and_fly, install_and_test = quickstart()
    assert "gs fly --uavs 4 --fail-at 15" in install_and_fly
    assert install_and_test in (ROOT / ".ci" / "run").read_text()


def gs_commands():
    cmds = []
    for block in re.findall(r"```(?:sh)?\n(.*?)```", README, re.S):
        for line in block.splitlines():
            m = re.search(r"(?:^|&& |\.venv/bin/)gs ((?:sim|fly|mock|bench|replay)\b(?!:).*)$", line.strip())
            if m:
                cmds.append(m.group(1))
    cmds += re.findall(r"`gs ((?:sim|fly|mock|bench|replay) [^`|\[]*)`", README)
    return sorted(set(c.strip() for c in cmds if "..." not in c))


@pytest.mark.parametrize("command", gs_commands())
def test_every_gs_command_in_the_readme_parses(command):
    words = [w for w in shlex.split(command, comments=True) if w != "\\"]
    words = [w.replace("DIR", "/tmp/x").replace("LOG", "log.mcap") for w in words]
    args = build_parser().parse_args(words)
    assert callable(args.func)

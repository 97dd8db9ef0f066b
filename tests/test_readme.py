"""Every `rendezvous` command the README shows runs as written (shortened).

The commands are read from the README itself (fenced and indented shell blocks,
and inline code spans that are whole commands), in order, and run in a temporary
folder, so ``figures runs/x`` finds the run that ``run ... --out runs/x`` wrote.
Runs are shortened (``--set duration_s=2``; two episodes; sweeps stop after two
runs), nothing else is changed. Before issue 12 the showcase line
``run paper --set gains.k_v=2 --set 'robots[0].x_m=-10' ...`` failed Assumption 1,
and the figures and video lines after it with it.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from rendezvous.cli import main

README = Path(__file__).resolve().parents[1] / "README.md"
POSITIONAL = ("run", "figures", "video", "compare-backends", "sweep")  # a prose fragment
# such as `rendezvous run --reference` names an option, not a command to run
PLACEHOLDER = re.compile(r"[A-Z]{2,}|\[|\||\.\.\.")  # SCENARIO, DIR, [--opt], a|b, ...


def readme_commands(text: str) -> list[str]:
    """The README's `rendezvous` commands, in order, comments stripped."""
    out = []
    fenced = re.compile(r"```[a-z]*\n(.*?)```", re.S)
    pos = 0
    for m in fenced.finditer(text + "```\n```"):
        prose, block = text[pos:m.start()], m.group(1)
        pos = m.end()
        for line in prose.splitlines():  # indented blocks
            if line.startswith("    rendezvous "):
                out.append(line.strip())
        for span in re.findall(r"`([^`]+)`", prose):
            span = " ".join(span.split())
            words = span.split()
            if (span.startswith("rendezvous ") and len(words) >= 3
                    and not (words[1] in POSITIONAL and words[2].startswith("-"))):
                out.append(span)
        for line in block.splitlines():
            if line.strip().startswith("rendezvous "):
                out.append(line.strip())
    cmds = []
    for c in out:
        c = re.sub(r"\s+#.*$", "", c).strip()
        if not PLACEHOLDER.search(c.replace("'robots[0]", "'robots(0)")):
            cmds.append(c)
    return cmds


def shortened(command: str) -> list[str]:
    argv = shlex.split(command)[1:]
    sub = argv[0]
    if sub in ("run", "compare-backends") or (sub == "video" and not argv[1].startswith("runs/")):
        argv += ["--set", "duration_s=2"]
    if sub == "compare":
        i = argv.index("--episodes")
        argv[i + 1] = "2"
        argv += ["--time-limit", "2"]
    if sub == "sweep":
        argv += ["--set", "duration_s=1", "--max-runs", "2"]
    if sub == "report":  # of a sweep shortened as above
        argv += ["--set", "duration_s=1"]
    if sub in ("run", "compare-backends", "compare", "sweep", "video", "report"):
        argv.append("--quiet")
    return argv


def test_the_readme_lists_the_commands_it_should():
    cmds = readme_commands(README.read_text())
    assert "rendezvous run paper --set gains.k_v=2 --set 'robots[0].x_m=-12.5' --seed 3 " \
           "--out runs/x" in cmds
    assert sum(c.startswith("rendezvous sweep") for c in cmds) >= 3
    assert len(cmds) >= 15
    quick = README.read_text().split("## Commands")[0]  # how the command is reached
    assert "`.venv/bin/rendezvous`" in quick and "source .venv/bin/activate" in quick


@pytest.mark.slow
def test_every_readme_command_runs_as_written(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for command in readme_commands(README.read_text()):
        argv = shortened(command)
        rc = main(argv)
        err = capsys.readouterr().err
        assert rc == 0, f"{command}\n-> rendezvous {' '.join(argv)}: exit {rc}\n{err}"
    assert (tmp_path / "runs" / "x" / "figures" / "trajectories.png").is_file()
    assert (tmp_path / "x.mp4").stat().st_size > 0 and (tmp_path / "paper.mp4").is_file()

"""Every command the README shows runs as written (shortened).

The commands are read from the README itself (fenced and indented shell blocks,
and inline code spans that are whole commands), in order, and run in a temporary
folder, so ``figures runs/x`` finds the run that ``run ... --out runs/x`` wrote.
Runs are shortened (``--set duration_s=2``; two episodes; sweeps stop after two
runs), nothing else is changed. A command line in a README block that these tests
would not run (a placeholder such as ``HEAD:6379``, a command other than
``rendezvous``, ``make demo`` and ``make test``) fails
``test_no_readme_command_goes_unrun``: put such examples in the docs.
"""

from __future__ import annotations

import re
import shlex
import sys
from pathlib import Path

import pytest

from rendezvous.cli import main

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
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


def readme_block_lines(text: str) -> list[str]:
    """Every command line of the README's fenced and indented shell blocks, comments
    stripped (what a reader would paste into a shell)."""
    lines = []
    for m in re.finditer(r"```(sh|bash|shell|console)?\n(.*?)```", text, re.S):
        if m.group(1) is None and not m.group(2).lstrip().startswith(("rendezvous ", "make ")):
            continue  # a plain block that is not shell (none today)
        lines += [ln for ln in m.group(2).splitlines() if ln.strip()]
    lines += [ln for ln in text.splitlines() if ln.startswith("    ") and ln.strip()
              and not ln.lstrip().startswith(("-", "|", "*"))]
    return [re.sub(r"\s+#.*$", "", ln).strip() for ln in lines]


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
    assert len(cmds) >= 12
    quick = README.read_text().split("## Commands")[0]  # how the command is reached
    assert "`.venv/bin/rendezvous`" in quick and "source .venv/bin/activate" in quick


MAKE_TARGETS = {"make demo": "scripts/demo.py", "make test": "-m pytest"}
"""The make targets the README shows, and what their Makefile recipe must run
(``make test`` is this suite; ``make demo`` is run below, shortened)."""


def test_no_readme_command_goes_unrun():
    text = README.read_text()
    run = set(readme_commands(text))
    lines = readme_block_lines(text)
    assert "make demo" in lines and "make test" in lines
    unrun = [ln for ln in lines if ln not in run and ln not in MAKE_TARGETS]
    assert not unrun, f"README commands no test runs: {unrun}"
    makefile = (ROOT / "Makefile").read_text()
    for target, recipe in MAKE_TARGETS.items():
        body = re.search(rf"^{target.split()[1]}:.*\n((?:\t.*\n)+)", makefile, re.M)
        assert body and recipe in body.group(1), (target, recipe)


def test_the_guard_catches_an_unrunnable_command():
    text = "```sh\nrendezvous sweep slip_vs_torque --engine ray --address HEAD:6379\n```\n"
    lines = readme_block_lines(text)
    assert lines and lines[0] not in readme_commands(text)


@pytest.mark.slow
def test_make_demo_runs(tmp_path):
    """`make demo`'s recipe (scripts/demo.py), on a 2 s version of its scenario."""
    import subprocess

    (tmp_path / "short.toml").write_text('include = ["paper"]\nname = "short"\nduration_s = 2.0\n')
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "demo.py"), "--out",
                          str(tmp_path / "demo"), "--scenario", str(tmp_path / "short.toml")],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path,
                         env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "demo" / "metrics.json").is_file()
    assert any((tmp_path / "demo").rglob("*.mp4"))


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

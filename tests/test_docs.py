"""Every ``python`` block of README.md and docs/*.md runs as written, and the TensorBoard page's rl-zoo3 YAML trains.

Blocks of one file run in order, each in a fresh interpreter, in one temporary folder (so a block may
use a file an earlier block wrote, as a reader following the page would), with tqdm and rich blocked
(the base install has neither). Training budgets are shrunk: every ``learn(<number>`` and every
``"n_timesteps": <number>`` becomes ``SB3_PARAMACT_DOC_BUDGET`` steps (default 300), the one setting
of these tests; set it higher to run the blocks closer to as written.
"""

from __future__ import annotations

import importlib
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from tests.blocking import run_without

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BUDGET = int(os.environ.get("SB3_PARAMACT_DOC_BUDGET", "300"))
NOT_IN_BASE_INSTALL = ["tqdm", "rich"]

_FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)


def blocks(page: Path, language: str) -> list[tuple[int, str]]:
    """The ``language`` blocks of ``page``, with the line each starts on."""
    text = page.read_text(encoding="utf-8")
    return [
        (text.count("\n", 0, match.start()) + 1, match.group(2))
        for match in _FENCE.finditer(text)
        if match.group(1) == language
    ]


def shrink_budgets(code: str, budget: int = BUDGET) -> str:
    """``code`` with every ``learn(N`` and ``"n_timesteps": N`` literal set to ``budget``."""
    code = re.sub(r"\.learn\(\s*[\d_]+", f".learn({budget}", code)
    return re.sub(r"([\"']n_timesteps[\"']\s*:\s*)[\d_.e]+", rf"\g<1>{budget}", code)


def test_the_budget_rewrite_reaches_every_form_the_pages_use() -> None:
    code = 'm.learn(50_000)\nm.learn(20_000, callback=c)\noverrides={"n_timesteps": 100_000}'
    assert shrink_budgets(code, 7) == 'm.learn(7)\nm.learn(7, callback=c)\noverrides={"n_timesteps": 7}'


def _quick_report_scores(folder: Path) -> None:
    """``results/quick/scores.npz`` and ``scores.json``, from a committed report of the quick preset."""
    import json

    from sb3_paramact.experiments.compare.scores import write_scores

    summaries = json.loads((ROOT / "results" / "quick-stacked" / "summary.json").read_text(encoding="utf-8"))
    (folder / "results" / "quick").mkdir(parents=True)
    write_scores(folder / "results" / "quick", summaries)


#: The files a page's blocks read that the reader has made by then (compare.md: a report's scores).
READ_FILES = {"compare.md": _quick_report_scores}


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES, ids=[page.name for page in PAGES])
def test_every_python_block_runs_as_written(page: Path, tmp_path: Path) -> None:
    found = blocks(page, "python")
    if not found:
        pytest.skip(f"{page.name} has no python block")
    if page.name in READ_FILES:
        READ_FILES[page.name](tmp_path)
    for line, code in found:
        result = run_without(NOT_IN_BASE_INSTALL, shrink_budgets(code), cwd=tmp_path, timeout=600)
        assert result.returncode == 0, f"{page.name}, the block at line {line}:\n{code}\n{result.stderr[-3000:]}"


def test_the_tensorboard_page_s_yaml_trains_with_rl_zoo3(tmp_path: Path) -> None:
    pytest.importorskip("rl_zoo3")
    (yaml_block,) = [code for _, code in blocks(ROOT / "docs" / "tensorboard.md", "yaml")]
    (tmp_path / "my.yml").write_text(yaml_block, encoding="utf-8")
    command = [sys.executable, "-m", "rl_zoo3.train", "--algo", "ddpg", "--env", "Pendulum-v1"]
    command += ["--conf-file", "my.yml", "--gym-packages", "sb3_paramact", "-n", str(BUDGET), "-f", "logs"]
    command += ["--eval-freq", "-1", "-tb", "tb"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg", "PYTHONWARNINGS": "ignore"}
    result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=600, env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    assert list((tmp_path / "logs" / "ddpg").glob("Pendulum-v1_*/Pendulum-v1.zip"))
    assert list((tmp_path / "tb").rglob("events.out.tfevents.*"))


def _command_lines(page: Path) -> list[list[str]]:
    """The ``sb3-paramact <command> ...`` lines of the shell blocks of ``page``, split as the shell would."""
    lines = []
    for _, code in [*blocks(page, "bash"), *blocks(page, "")]:
        for line in code.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if words[:1] == ["sb3-paramact"] and len(words) > 1 and words[1] in PARSERS:
                lines.append(words[1:])
    return lines


PARSERS = {
    "compare": "sb3_paramact.experiments.compare.command:build_parser",
    "adapt": "sb3_paramact.experiments.adapt.command:build_parser",
    "export": "sb3_paramact.export.command:build_parser",
    "hyperparams": "sb3_paramact.zoo.hyperparams_command:_parser",
    "tuned": "sb3_paramact.zoo.tuned_command:_parser",
}


def test_every_documented_command_line_parses() -> None:
    checked = 0
    for page in PAGES:
        for command, *argv in _command_lines(page):
            module, name = PARSERS[command].split(":")
            parser = getattr(importlib.import_module(module), name)()
            try:
                parser.parse_args(argv)
            except SystemExit:
                pytest.fail(f"{page.name}: sb3-paramact {command} {shlex.join(argv)} does not parse")
            checked += 1
    assert checked >= 10

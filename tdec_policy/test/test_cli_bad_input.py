"""Bad input on the command line, for every `tdec` subcommand and every kind of argument: one line, exit 2.

Unknown names, wrong types, out-of-range numbers, malformed JSON, missing and unreadable files: each
must be refused before any work starts, in one line on stderr naming what is wrong (as argparse's own
usage errors, which tdec also prints in one line), never a traceback, never a run written anyway.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tdec_policy.cli import main

ROOT = Path(__file__).resolve().parents[2]
PUBLISHED_B = str(ROOT / "results" / "published" / "B_navigation")
PUBLISHED_A = str(ROOT / "results" / "published" / "A_treasure_hunt")
MISSING = "/nonexistent/tdec/path"

# (subcommand arguments, a phrase the one line must hold); {tmp} is the test's scratch folder.
CASES: list[tuple[list[str], str]] = [
    # train
    (["train", "--scenario", "nowhere", "--out", "{tmp}/r"], "unknown scenario 'nowhere'"),
    (["train", "--env-kwargs", '{"nonsense": 3}', "--out", "{tmp}/r"], "does not take nonsense"),
    (["train", "--env-kwargs", "{not json", "--out", "{tmp}/r"], "env_kwargs"),
    (["train", "--episodes", "-5", "--out", "{tmp}/r"], "--episodes"),
    (["train", "--episodes", "0", "--out", "{tmp}/r"], "--episodes"),
    (["train", "--episodes", "many", "--out", "{tmp}/r"], "--episodes"),
    (["train", "--seeds", "a-b", "--out", "{tmp}/r"], "--seeds"),
    (["train", "--seed", "-1", "--out", "{tmp}/r"], "--seed"),
    (["train", "--num-agents", "-2", "--out", "{tmp}/r"], "--num-agents"),
    (["train", "--stop-after", "0", "--out", "{tmp}/r"], "--stop-after"),
    (["train", "--algo", "nonsense", "--out", "{tmp}/r"], "nonsense"),
    (["train", "--set", "no_such_field=1", "--out", "{tmp}/r"], "no_such_field"),
    (["train", "--set", "lr_actor=fast", "--out", "{tmp}/r"], "lr_actor"),
    (["train", "--env", "no_such_module:make", "--out", "{tmp}/r"], "no_such_module"),
    (["train", "--scenario", "obstacles", "--env-kwargs", '{"map": "/nonexistent/map.yaml"}', "--out", "{tmp}/r"],
     "/nonexistent/map.yaml"),
    (["train"], "--out"),
    # eval
    (["eval", MISSING], MISSING),
    (["eval", PUBLISHED_B, "--episodes", "0"], "--episodes"),
    (["eval", PUBLISHED_B, "--episodes", "ten"], "--episodes"),
    (["eval", PUBLISHED_B, "--env-kwargs", '{"nonsense": 3}'], "does not take nonsense"),
    (["eval", PUBLISHED_B, "--env-kwargs", "[1, 2]"], "--env-kwargs"),
    (["eval", "{tmp}/not_a_checkpoint.pt"], "not_a_checkpoint.pt"),
    (["eval", PUBLISHED_B, "--env-kwargs", '{"num_agents": 5, "half_extent": 1.291}'], "this model drives 3 robots"),
    # models
    (["models", "--root", MISSING], MISSING),
    # plot
    (["plot", MISSING, "--out", "{tmp}/c.png"], MISSING),
    (["plot", PUBLISHED_B, PUBLISHED_A, "--labels", "one", "--out", "{tmp}/c.png"], "--labels"),
    # render
    (["render", MISSING, "--out", "{tmp}/e.gif"], MISSING),
    (["render", PUBLISHED_B, "--out", "{tmp}/e.gif", "--fps", "0"], "--fps"),
    (["render", PUBLISHED_B, "--out", "{tmp}/e.gif", "--seed", "-3"], "--seed"),
    # export
    (["export", MISSING, "--onnx", "{tmp}/p.onnx"], MISSING),
    (["export", PUBLISHED_B, "--onnx", "{tmp}/p.onnx", "--check", "-1"], "--check"),
    (["export", PUBLISHED_A, "--onnx", "{tmp}/p.onnx", "--check", "0"], "actor"),
    # bench
    (["bench", "--only", "nonsense"], "nonsense"),
    # graph
    (["graph", "--agents", "0", "--out", "{tmp}/g"], "--agents"),
    (["graph", "--episodes", "0", "--out", "{tmp}/g"], "--episodes"),
    (["graph", "--episode-length", "-1", "--out", "{tmp}/g"], "--episode-length"),
    (["graph", "--fleets", "0", "--out", "{tmp}/g"], "--fleets"),
    (["graph", "--algo", "qmix", "--out", "{tmp}/g"], "--algo"),
    (["graph", "--scenario", "nowhere", "--out", "{tmp}/g"], "--scenario"),
    (["graph", "--set", "no_such_field=1", "--out", "{tmp}/g"], "no_such_field"),
    # reproduce
    (["reproduce", "--sim", "D", "--algos", "maq", "--out", "{tmp}/s"], "--sim"),
    (["reproduce", "--sim", "A", "--algos", "nonsense", "--out", "{tmp}/s"], "nonsense"),
    (["reproduce", "--sim", "A", "--algos", "maq", "--runs", "0", "--out", "{tmp}/s"], "--runs"),
    (["reproduce", "--sim", "A", "--algos", "maq", "--budget", "0", "--out", "{tmp}/s"], "--budget"),
    (["reproduce", "--sim", "A", "--algos", "maq", "--budget", "half", "--out", "{tmp}/s"], "--budget"),
    (["reproduce", "--sim", "A", "--algos", "maq", "--test-trials", "-1", "--out", "{tmp}/s"], "--test-trials"),
    (["reproduce", "--sim", "A", "--algos", "maq", "--workers", "-1", "--out", "{tmp}/s"], "--workers"),
    (["reproduce", "--sim", "A", "--algos", "maq", "--set", "no_such_field=1", "--out", "{tmp}/s"], "no_such_field"),
    # reference
    (["reference", "--scenario", "nowhere"], "--scenario"),
    (["reference", "--policy", "magic"], "--policy"),
    (["reference", "--episodes", "0"], "--episodes"),
    (["reference", "--num-agents", "-1"], "--num-agents"),
    (["reference", "--env-kwargs", '{"nonsense": 3}'], "does not take nonsense"),
    (["reference", "--scenario", "obstacles", "--env-kwargs", '{"map": "/nonexistent/map.yaml"}'],
     "/nonexistent/map.yaml"),
    # no subcommand, an unknown one, an unknown option
    ([], "command"),
    (["nonsense"], "nonsense"),
    (["eval", PUBLISHED_B, "--no-such-option"], "--no-such-option"),
]


def _run(argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    (tmp_path / "not_a_checkpoint.pt").write_text("not a checkpoint")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else 1
    return code, capsys.readouterr().err


@pytest.mark.parametrize(("argv", "phrase"), CASES, ids=[" ".join(a)[:60] or "no-command" for a, _ in CASES])
def test_bad_input_is_one_line_and_exit_2(argv: list[str], phrase: str, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _run(argv, tmp_path, capsys)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, f"exit {code}: {err[-2000:]}"
    assert len(lines) == 1, f"{len(lines)} lines:\n{err[-2000:]}"
    assert "Traceback" not in err
    assert phrase in lines[0], lines[0]
    assert not (tmp_path / "r").exists() and not (tmp_path / "s").exists() and not (tmp_path / "g").exists(), \
        "refused input must not leave a run behind"


def test_the_console_script_refuses_bad_input_the_same_way(tmp_path: Path) -> None:
    """The `tdec` executable (as users run it), not only main(): one line on stderr, exit 2."""
    done = subprocess.run([sys.executable, "-m", "tdec_policy.cli", "eval", PUBLISHED_B, "--episodes", "0"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr[-2000:]

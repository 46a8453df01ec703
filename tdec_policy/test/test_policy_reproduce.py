"""`tdec reproduce` without Ray: outputs, the paper's table, dry run, the journaled commit, resume."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from tdec_policy.cli import main
from tdec_policy.core import reproduce
from tdec_policy.core.algos import ALGORITHMS
from tdec_policy.core.checkpoint import is_better
from tdec_policy.core.evaluate import evaluate_checkpoint
from tdec_policy.core.seeds import SELECT_SEED_BASE

TINY = ["--sim", "A", "--algos", "maq_tdec", "--runs", "2", "--budget", "0.004", "--test-trials", "10",
        "--select-trials", "10", "--workers", "0"]


@pytest.fixture(autouse=True)
def _calibration_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.getbasetemp() / "cache"))


def results_without_cost(out: Path) -> dict:
    res = json.loads((out / "results.json").read_text())
    res.pop("cost"), res.pop("train_cpu_hours")  # CPU time differs between runs of the same work
    return res


def test_paper_reference_table_names_known_algorithms() -> None:
    assert reproduce.PAPER_SUCCESS_A == {"maq_tdec": 98.4, "maq": 96.4, "vdn_tdec": 99.4, "vdn": 99.2,
                                         "qmix_tdec": 99.9, "qmix": 99.0, "distillation": 90.1}
    for sim, claims in reproduce.PAPER_CLAIMS.items():
        ranked = [a for tier in reproduce.PAPER_RANKING.get(sim, [[]]) for a in tier]
        assert set(ranked) <= set(ALGORITHMS) and len(ranked) == len(set(ranked))
        for better, worse in claims:
            assert better in ALGORITHMS and worse in ALGORITHMS and better != worse


def test_bootstrap_interval_brackets_the_mean_and_is_deterministic() -> None:
    ci = reproduce.bootstrap_ci([1.0, 2.0, 3.0, 4.0])
    assert ci["mean"] == 2.5 and ci["ci95"][0] < 2.5 < ci["ci95"][1] and ci["n"] == 4
    assert reproduce.bootstrap_ci([1.0, 2.0, 3.0, 4.0]) == ci
    assert reproduce.bootstrap_ci([0.5]) == {"mean": 0.5, "ci95": [0.5, 0.5], "n": 1}
    assert reproduce.bootstrap_ci([None, 1.0]) is None


def test_commit_is_all_or_nothing(tmp_path: Path) -> None:
    reproduce.commit(tmp_path, {"a.txt": b"1", "b.txt": b"1"})
    incoming = tmp_path / reproduce.INCOMING
    incoming.mkdir()
    (incoming / "a.txt").write_bytes(b"2")  # a driver that died while staging: discarded
    reproduce.finish_commit(tmp_path)
    assert (tmp_path / "a.txt").read_bytes() == b"1" and not incoming.exists()
    incoming.mkdir()
    (incoming / "b.txt").write_bytes(b"2")  # staged and marked complete, died while moving: completed
    (incoming / "COMPLETE").touch()
    reproduce.finish_commit(tmp_path)
    assert (tmp_path / "b.txt").read_bytes() == b"2" and not incoming.exists()


def test_dry_run_prints_runs_steps_and_cpu_hours_and_trains_nothing(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reproduce", *TINY, "--out", str(tmp_path / "sweep"), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "budget 0.004 of the paper's 25,000 episodes = 100 episodes per run" in text
    assert "= 2; finished 0" in text and "slices of 50 episodes" in text
    # 2 runs x 100 episodes x 20 steps, 2 evaluations x 10 trials x 20 steps each, 10 selection trials x 20
    # steps each, 10 test trials x 20 steps
    assert "total: 5,400 environment steps, estimated" in text and "CPU-hours" in text
    assert not (tmp_path / "sweep" / "maq_tdec").exists()


def test_a_calibration_is_cached_for_its_code_and_measured_again_when_the_code_changes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    measured: list[str] = []
    monkeypatch.setattr(reproduce.cost, "calibrate",
                        lambda t, a, **kw: measured.append(reproduce.cost.code_digest()) or {"act_s": 1.0})
    sweep = reproduce.Sweep("A", ["maq_tdec"], 1, 0.004, tmp_path / "sweep")
    for _ in range(2):
        reproduce.calibration(sweep, "maq_tdec")
    assert len(measured) == 1, "the same code on the same machine: calibrated once, then cached"
    monkeypatch.setattr(reproduce.cost, "code_digest", lambda: "other code")
    reproduce.calibration(sweep, "maq_tdec")
    assert measured[-1] == "other code" and len(measured) == 2, "changed code: calibrated again"


@pytest.mark.cross_cpu
def test_serial_sweep_writes_the_protocol_outputs_and_resumes_an_interrupted_sweep_exactly(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    ref = tmp_path / "ref"
    assert main(["reproduce", *TINY, "--out", str(ref)]) == 0
    printed = capsys.readouterr().out
    assert "cost: estimated" in printed and "speed-up over the same tasks one after another" in printed
    res = json.loads((ref / "results.json").read_text())
    assert res["budget"] == 0.004 and res["episodes"] == 100
    algo = res["algorithms"]["maq_tdec"]
    assert [r["seed"] for r in algo["runs"]] == [1, 2] and algo["paper_success"] == 98.4
    assert algo["final_return"]["n"] == 2 and algo["best_model"]["trials"] == 10
    assert algo["best_model"]["current"], "the test is of the model the runs pick"
    best_file = ref / algo["best_model"]["file"]
    seed = algo["best_model"]["seed"]
    summary = json.loads((ref / "maq_tdec" / f"seed_{seed}" / "summary.json").read_text())
    assert summary["best"] == json.loads((best_file.parent / "best.json").read_text())
    # The picked model is the run whose best model scores best on the selection seeds (not the test's)
    picked = next(r for r in algo["runs"] if r["seed"] == seed)["selection"]
    assert all(r["selection"]["trials"] == 10 and not is_better(r["selection"], picked) for r in algo["runs"])
    assert evaluate_checkpoint(best_file, 10, SELECT_SEED_BASE)["mean_return"] == picked["mean_return"]
    assert summary["final"]["episode"] == 100 and summary["slices"] == 2 and summary["budget"] == 0.004
    assert evaluate_checkpoint(best_file, 10)["mean_return"] == algo["best_model"]["mean_return"]
    # The test's trial record: one row per test trial on tdec eval's seeds, whose mean is the published test
    record = reproduce.read_trials(ref / "maq_tdec" / reproduce.TEST_TRIALS_CSV)
    assert [t["seed"] for t in record] == [20_000_000 + j for j in range(10)]
    assert sum(t["return"] for t in record) / 10 == pytest.approx(algo["best_model"]["mean_return"], rel=1e-12)
    assert sum(t["success"] for t in record) / 10 == algo["best_model"]["success_rate"]
    markdown = (ref / "results.md").read_text()
    assert "budget 0.004" in markdown and "| maq_tdec |" in markdown and "98.4" in markdown
    assert (ref / "curves.png").stat().st_size > 0

    # Runs are trained one after another (a run's next slice goes first). The driver killed after staging
    # and marking its second commit (run 1's last slice), then started again and killed while staging its
    # second commit of that invocation (run 2's last slice), then started a third time.
    again = tmp_path / "again"
    real_finish, real_commit = reproduce.finish_commit, reproduce.commit
    calls = {"finish": 0, "commit": 0}

    def dies_on_second_commit(run_dir: Path) -> None:
        if (run_dir / reproduce.INCOMING / "COMPLETE").is_file():
            calls["finish"] += 1
            if calls["finish"] == 2:
                raise KeyboardInterrupt
        real_finish(run_dir)

    def dies_while_staging_the_second(run_dir: Path, files: dict[str, bytes]) -> None:
        calls["commit"] += 1
        if calls["commit"] == 1:
            return real_commit(run_dir, files)
        (run_dir / reproduce.INCOMING).mkdir(exist_ok=True)
        (run_dir / reproduce.INCOMING / "eval.csv").write_bytes(files["eval.csv"])
        raise KeyboardInterrupt

    monkeypatch.setattr(reproduce.folder, "finish_commit", dies_on_second_commit)
    with pytest.raises(KeyboardInterrupt):
        main(["reproduce", *TINY, "--out", str(again)])
    monkeypatch.setattr(reproduce.folder, "finish_commit", real_finish)
    run1, run2 = again / "maq_tdec" / "seed_1", again / "maq_tdec" / "seed_2"
    assert (run1 / reproduce.INCOMING / "COMPLETE").is_file() and not (run1 / "summary.json").exists()
    assert not run2.exists()  # run 1 went to its end before run 2 began
    monkeypatch.setattr(reproduce.driver, "commit", dies_while_staging_the_second)
    with pytest.raises(KeyboardInterrupt):
        main(["reproduce", *TINY, "--out", str(again)])
    monkeypatch.setattr(reproduce.driver, "commit", real_commit)
    assert (run1 / "summary.json").is_file()  # its last slice was committed: finished without another task
    assert len(json.loads((run2 / "slices.json").read_text())) == 1  # continues from its first slice
    first_summary = (run1 / "summary.json").read_text()
    assert main(["reproduce", *TINY, "--out", str(again)]) == 0
    assert results_without_cost(again) == results_without_cost(ref)
    for run in (Path("maq_tdec") / "seed_1", Path("maq_tdec") / "seed_2"):
        assert reproduce.eval_rows(again / run) == reproduce.eval_rows(ref / run)
        assert reproduce.eval_rows(again / run, "train.csv") == reproduce.eval_rows(ref / run, "train.csv")
    assert (run1 / "summary.json").read_text() == first_summary  # a finished run is kept as it is

    # A second invocation adds another algorithm to the same folder: the report covers both, with the claim
    assert main(["reproduce", *TINY[:3], "maq", *TINY[4:], "--out", str(ref)]) == 0
    both = json.loads((ref / "results.json").read_text())
    assert list(both["algorithms"]) == ["maq", "maq_tdec"] and both["algorithms"]["maq_tdec"] == algo
    claim = next(c for c in both["claims"] if (c["better"], c["worse"]) == ("maq_tdec", "maq"))
    assert claim["n"] == [2, 2] and claim["verdict"].startswith("undecided")
    assert "| maq_tdec > maq |" in (ref / "results.md").read_text()
    # An algorithm in the folder whose pick is not tested (runs moved in from another folder) does not stop
    # the invocation of another one: its figures stay empty until its own invocation tests the pick
    (ref / "maq_tdec" / "test.json").unlink()
    capsys.readouterr()
    assert main(["reproduce", *TINY[:3], "maq", *TINY[4:], "--out", str(ref)]) == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["maq_tdec"] is None and last["maq"] == both["algorithms"]["maq"]["best_model"]["success_rate"]
    assert json.loads((ref / "results.json").read_text())["algorithms"]["maq_tdec"]["best_model"] is None

    # --select-trials 0: the paper's literal pick, the best 10-trial evaluation (lowest seed on ties); the
    # same folder re-tests only the model that rule picks
    literal = tmp_path / "literal"
    shutil.copytree(ref, literal)
    assert main(["reproduce", *TINY[:-4], "--select-trials", "0", "--workers", "0", "--out", str(literal)]) == 0
    test = json.loads((literal / "maq_tdec" / "test.json").read_text())
    runs = algo["runs"]
    by_eval = next(r for r in runs if not any(is_better(o["best"], r["best"]) for o in runs))["seed"]
    assert test["select_trials"] == 0 and test["seed"] == by_eval
    assert json.loads((literal / "results.json").read_text())["algorithms"]["maq_tdec"]["best_model"]["current"]

    assert main(["reproduce", *TINY[:-2], "--budget", "0.008", "--workers", "0", "--out", str(again)]) == 2
    assert "holds another sweep" in capsys.readouterr().err  # one line, exit 2 (UserError)


def test_claim_verdicts_follow_the_rank_test_over_runs() -> None:
    clear = reproduce.compare([10.0, 11.0, 12.0, 13.0, 14.0], [1.0, 2.0, 3.0, 4.0, 5.0])
    assert clear["verdict"] == "holds" and clear["mann_whitney_p"] < 0.05 and clear["difference"] == 9.0
    reversed_ = reproduce.compare([1.0, 2.0, 3.0, 4.0, 5.0], [10.0, 11.0, 12.0, 13.0, 14.0])
    assert reversed_["verdict"].startswith("does not hold")
    mixed = reproduce.compare([1.0, 5.0, 3.0, 12.0, 4.0], [2.0, 4.0, 6.0, 3.0, 5.0])
    assert mixed["verdict"] == "undecided at this budget" and mixed["mann_whitney_p"] >= 0.05
    assert reproduce.compare([1.0, 1.0], [1.0, 1.0])["verdict"] == "undecided at this budget"
    assert reproduce.compare([1.0], [0.0, 2.0])["verdict"].startswith("undecided (fewer")


def _fake_run(sweep: reproduce.Sweep, algo: str, seed: int, curve: list[float]) -> None:
    run = sweep.run_dir(algo, seed)
    run.mkdir(parents=True)
    rows = ["episode,env_steps,wall_time,mean_return,std_return,success_rate"]
    rows += [f"{100 * (k + 1)},0,0,{v},0,0" for k, v in enumerate(curve)]
    (run / "eval.csv").write_text("\n".join(rows) + "\n")
    (run / "summary.json").write_text(json.dumps({"algo": algo, "seed": seed, "episodes": 100 * len(curve)}))


def test_stall_verdict_compares_the_late_window_with_the_thousand_episodes_before(tmp_path: Path) -> None:
    sweep = reproduce.Sweep("C", ["madpg"], 5, 0.1, tmp_path)
    for seed in range(1, 6):  # 3,500 episodes: flat to 2,000, then rising by 10 per evaluation
        _fake_run(sweep, "madpg", seed, [-50.0 - seed] * 20 + [-50.0 - seed + 10 * k for k in range(1, 16)])
    rising = reproduce.stall(sweep, "madpg", 2000)
    assert rising["verdict"].startswith("does not hold") and rising["wilcoxon_p"] < 0.05
    assert rising["change"]["mean"] > 100
    flat = reproduce.Sweep("C", ["madpg"], 5, 0.1, tmp_path / "flat")
    for seed in range(1, 6):
        _fake_run(flat, "madpg", seed, [-50.0] * 20 + [-50.0 - (seed % 2)] * 15)
    assert reproduce.stall(flat, "madpg", 2000)["verdict"] == "holds"


def test_the_pick_is_the_best_selection_score_and_with_select_trials_0_the_best_evaluation(tmp_path: Path) -> None:
    sweep = reproduce.Sweep("A", ["maq_tdec"], 2, 1.0, tmp_path, select_trials=100)
    # seed 1's 10-trial evaluation is the better one; seed 2 is significantly better over the selection trials
    evals = {1: {"episode": 50, "success_rate": 1.0, "mean_return": 130.0},
             2: {"episode": 90, "success_rate": 1.0, "mean_return": 120.0}}
    worse = {"episode": 100, "success_rate": 0.5, "mean_return": 10.0, "task_returns": [5.0, 5.0]}
    selected = {1: 0.80, 2: 0.99}

    def write(seed: int, final: dict, scored: list[tuple[str, dict, float]], seed_base: int = SELECT_SEED_BASE):
        run_dir = sweep.run_dir("maq_tdec", seed)
        run_dir.mkdir(parents=True, exist_ok=True)
        reproduce.write_json(run_dir / "summary.json", {"seed": seed, "best": evals[seed], "final": final})
        reproduce.write_json(run_dir / "selection.json", {"trials": 100, "seed_base": seed_base, "candidates": [
            {"file": f, "record": r, "result": {"success_rate": x, "mean_return": 100.0}} for f, r, x in scored]})

    for seed in (1, 2):
        write(seed, worse, [("best.pt", evals[seed], selected[seed])])
    assert reproduce.best_run(sweep, "maq_tdec") == (2, evals[2], "best.pt")
    sweep.select_trials = 0
    assert reproduce.best_run(sweep, "maq_tdec") == (1, evals[1], "best.pt")
    # A selection over other trials, on other seeds, or of other candidates is stale: scored again
    sweep.select_trials = 1000
    assert reproduce.current_selection(sweep, "maq_tdec", 2) is None
    sweep.select_trials = 100
    assert reproduce.current_selection(sweep, "maq_tdec", 2) is not None
    write(2, worse, [("best.pt", evals[2], selected[2])], seed_base=0)
    assert reproduce.current_selection(sweep, "maq_tdec", 2) is None
    # Seed 1's final evaluation ties its best one (best.pt is the earlier): its final model is a candidate too
    tied = {**evals[1], "episode": 100, "task_returns": [65.0, 65.0]}
    write(1, tied, [("best.pt", evals[1], selected[1])])
    assert [f for f, _ in reproduce.candidates(sweep, "maq_tdec", 1)] == ["best.pt", "checkpoint.pt"]
    assert reproduce.current_selection(sweep, "maq_tdec", 1) is None
    write(2, worse, [("best.pt", evals[2], selected[2])])
    write(1, tied, [("best.pt", evals[1], selected[1]), ("checkpoint.pt", {k: tied[k] for k in evals[1]}, 1.0)])
    assert reproduce.best_run(sweep, "maq_tdec") == (1, {k: tied[k] for k in evals[1]}, "checkpoint.pt")


def test_select_final_scores_every_final_model_and_a_test_records_the_rule_it_was_picked_by(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 23: a 10/10 evaluation early in a run kept a better final model out of the selection. With
    --select-final the final model is a candidate whenever it is another model than best.pt; the test.json
    of a pick says which rule picked it, so a pick by the other rule is stale."""
    sweep = reproduce.Sweep("B", ["mappo_tdec"], 1, 1.0, tmp_path, select_trials=100)
    best = {"episode": 500, "success_rate": 1.0, "mean_return": -60.0}
    final = {"episode": 2000, "success_rate": 0.9, "mean_return": -70.0}  # worse over 10 trials: no tie
    run_dir = sweep.run_dir("mappo_tdec", 1)
    run_dir.mkdir(parents=True)
    reproduce.write_json(run_dir / "summary.json", {"seed": 1, "best": best, "final": final})
    assert [f for f, _ in reproduce.candidates(sweep, "mappo_tdec", 1)] == ["best.pt"]
    sweep.select_final = True
    assert reproduce.candidates(sweep, "mappo_tdec", 1) == [("best.pt", best), ("checkpoint.pt", final)]
    reproduce.write_json(run_dir / "summary.json", {"seed": 1, "best": best, "final": best})  # final is best.pt
    assert [f for f, _ in reproduce.candidates(sweep, "mappo_tdec", 1)] == ["best.pt"]
    reproduce.write_json(run_dir / "summary.json", {"seed": 1, "best": best, "final": final})
    # The final model wins over the selection trials: it is the pick, and the test by the old rule is stale
    reproduce.write_json(run_dir / "selection.json", {"trials": 100, "seed_base": SELECT_SEED_BASE, "candidates": [
        {"file": "best.pt", "record": best, "result": {"success_rate": 0.90, "mean_return": -75.0}},
        {"file": "checkpoint.pt", "record": final, "result": {"success_rate": 0.97, "mean_return": -65.0}}]})
    assert reproduce.best_run(sweep, "mappo_tdec") == (1, final, "checkpoint.pt")
    states = {("mappo_tdec", 1): reproduce.RunState("mappo_tdec", 1, [], True)}
    test = {"seed": 1, "best": final, "file": "checkpoint.pt", "trials": sweep.test_trials, "select_trials": 100}
    reproduce.write_json(tmp_path / "mappo_tdec" / "test.json", test)
    assert reproduce.test_needed(sweep, "mappo_tdec", states), "picked without --select-final: tested again"
    reproduce.write_json(tmp_path / "mappo_tdec" / "test.json", {**test, "select_final": True})
    assert not reproduce.test_needed(sweep, "mappo_tdec", states)
    assert reproduce.test_is_current(sweep, "mappo_tdec", [1], {**test, "select_final": True})
    assert not reproduce.test_is_current(sweep, "mappo_tdec", [1], test), "by the old rule best.pt is the pick"
    # Nothing scores a final model without selection trials: refused in one line
    assert main(["reproduce", "--sim", "B", "--algos", "mappo_tdec", "--runs", "1", "--budget", "0.001",
                 "--select-trials", "0", "--select-final", "--workers", "0", "--out", str(tmp_path / "x"),
                 "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--select-final" in err


def test_success_decides_a_pick_only_where_the_selection_trials_tell_the_rates_apart() -> None:
    def scored(success: float | None, mean_return: float) -> dict:
        return {"result": {"success_rate": success, "mean_return": mean_return}}

    # C, issue 26: 1 success in 1,000 trials is no evidence against 0; the far better return is picked
    lucky, better = scored(0.001, -363.2), scored(0.0, -315.2)
    assert reproduce.selection_pick([lucky, better], 1000) is better
    # 5 % against 0 % over 1,000 trials is significant (Fisher's exact test): success decides over return
    succeeds = scored(0.05, -400.0)
    assert reproduce.selection_pick([lucky, better, succeeds], 1000) is succeeds
    # The same rates over 20 trials (1 success against 0) are not told apart: the return decides again
    assert reproduce.selection_pick([scored(0.05, -400.0), scored(0.0, -315.2)], 20)["result"]["mean_return"] == -315.2
    # Ties keep the earliest candidate (best.pt before checkpoint.pt, the lower seed first); no success rate: return
    first, second = scored(0.5, 10.0), scored(0.5, 10.0)
    assert reproduce.selection_pick([first, second], 1000) is first
    assert reproduce.selection_pick([scored(None, -2.0), top := scored(None, -1.0)], 1000) is top


def test_a_sweep_folder_of_another_simulation_exits_2_in_one_line_before_any_work(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sweep"
    out.mkdir()
    reproduce.write_json(out / "sweep.json", reproduce.Sweep("A", ["maq_tdec"], 2, 0.004, out).identity())
    assert main(["reproduce", "--sim", "B", "--algos", "madpg_tdec", "--runs", "1", "--budget", "0.001",
                 "--workers", "0", "--out", str(out), "--dry-run"]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"tdec reproduce: {out} holds another sweep ({{'sim': 'A'")
    assert "Choose another --out." in err and captured.out == "", "refused before estimating anything"

"""The report, the reproduction records, and benchmarks/reproduce.sh's resume logic, on fake run directories."""

import json
import os
import sys

import jax
import numpy as np
import pytest

from jaxform import env, episodes, protocols, provenance, train
from tiny import four_scored_episodes

CONFIGS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "configs")
P = env.EnvParams()


def test_report_on_a_fake_run_directory(tmp_path):
    from jaxform import report, train

    root = tmp_path / "repro"
    row = four_scored_episodes()
    assert row["success"] == 0.5 and row["collision"] == 0.25 and row["timeout"] == 0.25
    assert (row["collision_wall"], row["collision_obstacle"], row["collision_robot"]) == (0.0, 0.25, 0.25)
    assert (row["collision_active"], row["collision_passive"]) == (0.25, 0.0)  # the one collision was a moving robot's
    assert row["time_s"] == pytest.approx(20.0) and row["formation_error_m"] == pytest.approx(0.55)
    assert row["final_formation_error_m"] == pytest.approx(0.4)
    for agent, filt in (("ours_stage1", "paper"), ("dmpc", "off")):
        d = root / agent / "eval"
        d.mkdir(parents=True)
        (d / f"goal_{filt}.json").write_text(json.dumps({"protocol": "goal", "filter": filt, "seed": 0, "rows": [row],
                                                         "agent": agent, "wall_s": 3.0}))
    no_goal = dict(row, time_s=float("nan"), time_std_s=float("nan"))  # as evaluate writes a case with no success
    for filt, r in (("certified", row), ("paper", no_goal)):  # our other tables show each filter, certified first
        (root / "ours_stage1" / "eval" / f"configs_{filt}.json").write_text(json.dumps(
            {"protocol": "configs", "filter": filt, "seed": 0, "rows": [r], "agent": "ours_stage1", "wall_s": 1.0}))
    with open(root / "ours_stage1" / "metrics_seed0.csv", "w") as f:
        f.write(",".join(train.COLUMNS) + "\n" + ",".join(["1"] * len(train.COLUMNS)) + "\n")
    page = tmp_path / "docs" / "reproduction.md"
    page.parent.mkdir()
    page.write_text("# old generated part\nstale\n" + report.HAND_WRITTEN + "\nhand-written\n")
    out = report.report(str(root), str(page))
    text = open(out).read()
    ours = next(line for line in text.splitlines() if line.startswith("| **Ours**"))
    assert "50.0% (99.5%)" in ours and "25.0% (0%)" in ours and "not run" in ours
    dmpc = next(line for line in text.splitlines() if line.startswith("| **DMPC**"))
    assert "50.0% (13.9%)" in dmpc
    assert "| **MASAC** | not run (58%)" in text
    assert ours.endswith("| 0.40 / - | 1 it, 0 min |") and dmpc.endswith("| 0.40 / - | - |") and "budget" not in text
    assert "formation shaping" not in text  # an optional row appears only once its agent is trained
    d = root / "ours_fp_stage1" / "eval"
    d.mkdir(parents=True)
    (d / "goal_certified.json").write_text(json.dumps({"protocol": "goal", "filter": "certified", "seed": 0,
                                                       "rows": [row], "agent": "ours_fp_stage1", "wall_s": 3.0}))
    text2 = open(report.report(str(root), str(tmp_path / "docs2" / "reproduction.md"))).read()
    fp = [line for line in text2.splitlines() if line.startswith("| **Ours, formation shaping")]
    assert len(fp) == 2 and "50.0% (99.5%)" in fp[1] and "50.0%" not in fp[0]  # the certified row has it
    # the hand-written part is kept as it was, once, and the old generated part is replaced
    assert text.count("hand-written") == 1 and "stale" not in text and "hand-written" not in text2
    assert "4 evaluation files under" in text  # goal_paper, goal_off (dmpc), configs_certified, configs_paper
    # A second trained seed's evaluation (`--agent-seed 1`) turns the row into the mean ± sd over seeds,
    # by hand: success (0.5 + 0.7) / 2 = 60.0%, sd 10.0; collisions 25% in both.
    for protocol, filt in (("goal", "paper"), ("configs", "certified")):
        (root / "ours_stage1" / "eval" / f"{protocol}_{filt}_seed1.json").write_text(json.dumps(
            {"protocol": protocol, "filter": filt, "seed": 0,
             "rows": [dict(row, success=0.7, timeout=0.05, final_formation_error_m=0.6)],
             "agent": "ours_stage1", "agent_seed": 1, "wall_s": 3.0}))
    text3 = open(report.report(str(root), str(tmp_path / "docs3" / "reproduction.md"))).read()
    ours3 = next(line for line in text3.splitlines() if line.startswith("| **Ours**"))
    assert ours3.startswith("| **Ours** (2 seeds) | 60.0 ± 10.0% (99.5%) | 25.0 ± 0.0% (0%) | 15.0 ± 10.0% (0.5%) |")
    assert "not run" in ours3 and "mean ± sd over the trained seeds" in text3 and "| 0.50 / - |" in ours3
    configs3 = text3.split("## Table configs")[1].split("## Table config_obst")[0]
    assert "2 seeds, mean ± sd over seeds" in configs3  # mean final formation (0.4 + 0.6) / 2
    assert "| no obstacles | 60.0 ± 10.0% | 25.0% | 0.0% | 15.0% | 20.0 | 0.55 | 0.50 |" in configs3
    assert "mean ± sd over the trained seeds" not in text
    configs = text.split("## Table configs")[1].split("## Table config_obst")[0]
    assert configs.index("`configs_certified.json`") < configs.index("`configs_paper.json`")
    assert configs.count("| no obstacles | 50.0% | 25.0% | 0.0% | 25.0% |") == 2  # the collision was not at rest
    assert "| 25.0% | 20.0 | 0.55 | 0.40 |" in configs and "| 25.0% | - | 0.55 | 0.40 |" in configs and "nan" not in configs
    assert "## Table gener" in text and text.split("## Table gener")[1].split("##")[0].count("not run") == 1
    assert (tmp_path / "docs" / "figures" / "repro_curves_stage1.png").exists()
    assert "The curves in numbers" in text  # its one log row: 1 collision in 1 episode
    assert "| ours_stage1 | 0.00 | 1.00 ± 0.00 | 1.00 ± 0.00 | 100.0 |" in text
    assert "training curves, stage2: _not run_" in text
    (root / "ours_stage2").mkdir()  # a trained copy without its metrics (pretrained/)
    text4 = open(report.report(str(root), str(tmp_path / "docs4" / "reproduction.md"))).read()
    assert "training curves, stage2: _no training log_" in text4
    assert report.main(["--root", str(tmp_path / "missing")]) == 2


def test_curve_table_by_hand(tmp_path):
    """Fig. filter in numbers, on two fake runs logged at different intervals: the shortest run's steps
    pick the rows, each run is read at its last row by then, collisions per 100 episodes per interval."""
    from jaxform import report, train

    def write(run, seed, its, steps_per_it, err):
        run.mkdir(exist_ok=True)
        with open(run / f"metrics_seed{seed}.csv", "w") as f:
            f.write(",".join(train.COLUMNS) + "\n")
            for it in its:
                row = dict.fromkeys(train.COLUMNS, 0.0)
                row.update(iteration=it, env_steps=steps_per_it * it, episodes=10, goals_per_episode=0.5,
                           formation_error=err(it), collisions=it - 1)
                f.write(",".join(str(row[c]) for c in train.COLUMNS) + "\n")

    a, b = tmp_path / "a_stage1", tmp_path / "b_stage1"
    write(a, 0, range(1, 9), 100_000, lambda it: it)  # 8 rows, 0.1 M steps apart
    write(a, 1, range(1, 9), 100_000, lambda it: it + 2)
    write(b, 0, range(1, 17), 50_000, lambda it: 0.1 * it)  # 16 rows over the same 0.8 M steps
    lines = report.curve_table([str(a), str(b)], window=1)
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    # fractions 1/8 .. 1 of a's 8 rows: its rows 1, 2, 4, 6, 8
    assert [r[1] for r in rows] == ["0.10", "0.20", "0.40", "0.60", "0.80"] * 2
    assert [r[0] for r in rows] == ["a_stage1"] * 5 + ["b_stage1"] * 5
    # a at its 4th row (0.4 M steps): error 4 and 6 -> 5.00 ± 1.00; collisions in rows 3-4: (2 + 3) * 2 seeds
    # over 40 episodes -> 25.0 per 100
    assert rows[2][2:] == ["5.00 ± 1.00", "0.50 ± 0.00", "25.0"]
    # b at 0.4 M steps is at its 8th row: error 0.8; its rows 5-8 since 0.2 M: (4 + 5 + 6 + 7) / 40 -> 55.0
    assert rows[7][2:] == ["0.80 ± 0.00", "0.50 ± 0.00", "55.0"]
    assert rows[0][2:] == ["2.00 ± 1.00", "0.50 ± 0.00", "0.0"]  # a's first row: no collision yet


def test_reproduce_script_skips_finished_runs_and_resumes_interrupted_ones(tmp_path):
    """benchmarks/reproduce.sh's `stage`: a run with its final evaluation is skipped, one with checkpoints
    only is resumed from them (without the --set arguments, which --resume refuses), a new one is trained."""
    import subprocess

    script = open(os.path.join(CONFIGS, "..", "benchmarks", "reproduce.sh")).read()
    stage = script[script.index("stage() {"):script.index("\n}\n", script.index("stage() {")) + 3]
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "python").write_text('#!/bin/sh\necho "python $*" >> "$ROOT/calls"\n')
    (fake / "python").chmod(0o755)
    root = tmp_path / "root"
    (root / "done" / "checkpoints").mkdir(parents=True)
    (root / "done" / "eval").mkdir()
    (root / "done" / "eval" / "goal_paper.json").write_text("{}")
    (root / "cut" / "checkpoints").mkdir(parents=True)
    body = stage + "for r in done cut new; do stage $r --config c.yaml --set train.name=$r; done\n"
    subprocess.run(["bash", "-c", body], check=True, env={**os.environ, "ROOT": str(root), "PATH": f"{fake}:{os.environ['PATH']}"})
    assert (root / "calls").read_text().splitlines() == [
        f"python -m jaxform.train --resume {root}/cut", "python -m jaxform.train --config c.yaml --set train.name=new"]



def test_reproduce_script_gives_the_baselines_the_papers_two_stages_and_ours_three():
    """Stage 3 is part of our method: every agent named ours* goes through it, the baselines stop after
    the paper's two stages, and each agent is evaluated at the stage it ends at."""
    import re
    import subprocess

    script = open(os.path.join(CONFIGS, "..", "benchmarks", "reproduce.sh")).read()
    train_fn = script[script.index("train() {"):script.index("\n}\n", script.index("train() {")) + 3]
    agents = re.search(r"AGENTS=\((.*?)\)  #", script, re.S).group(1)
    names = re.findall(r'"(\w+) ', agents)
    body = ('ROOT=r; SEEDS=1; I1=1; I2=2; I3=3; W3=9; SMOKE_SET=()\nstage() { echo "$1"; }\n' + train_fn
            + f"AGENTS=({agents})\n" + 'for spec in "${AGENTS[@]}"; do train $spec; done\n')
    runs = subprocess.run(["bash", "-c", body], check=True, capture_output=True, text=True).stdout.split()
    assert set(names) == {"ours", "ours_nofilter", "masac", "masac_filter", "maddpg", "maddpg_filter", "ours_fp"}
    for name in names:
        last = 3 if name.startswith("ours") else 2
        assert [r for r in runs if r.rsplit("_stage", 1)[0] == name] == [f"{name}_stage{k}" for k in range(1, last + 1)]
        evaluated = set(re.findall(rf'ROOT/{name}_stage(\d)" --protocol', script))
        assert evaluated <= {str(last)}, (name, evaluated)


def test_reproduction_json_records_by_hand(tmp_path):
    """records.write: one record per (agent, filter, protocol, case) of each agent's final run, means and
    population sds over the seeds evaluated, the S-path's success as its goals, training time over both
    stages, NaN as null; and `python -m jaxform.report` writes it beside the page."""
    from jaxform import records, report

    root = tmp_path / "root"
    row = four_scored_episodes()  # success 0.5, collision 0.25, formation 0.55, final 0.4, time 20 s
    for stage, wall in (("stage1", 100.0), ("stage2", 50.0)):
        d = root / f"ours_{stage}"
        (d / "eval").mkdir(parents=True)
        cols = {c: "1" for c in train.COLUMNS}
        cols.update(wall_s=str(wall), env_steps="64", iteration="1")
        (d / "metrics_seed0.csv").write_text(",".join(cols) + "\n" + ",".join(cols.values()) + "\n")
    ev = root / "ours_stage2" / "eval"
    (ev / "goal_paper.json").write_text(json.dumps({"rows": [row]}))
    (ev / "goal_paper_seed1.json").write_text(json.dumps({"rows": [dict(row, success=0.7, formation_error_m=0.35,
                                                                       final_formation_error_m=0.2, time_s=30.0)]}))
    path_row = dict(row, case="S-path", goals_reached=0.9, time_s=float("nan"), collisions_per_test=0.0, target_timeouts=0)
    (ev / "spath_certified.json").write_text(json.dumps({"rows": [path_row]}))
    (root / "ours_stage1" / "eval" / "goal_off.json").write_text(json.dumps({"rows": [dict(row, success=0.0)]}))
    recs = json.load(open(records.write(str(root), str(tmp_path / "r.json"))))["records"]
    assert [(r["agent"], r["filter"], r["protocol"], r["case"]) for r in recs] == [
        ("ours", "paper", "goal", "no obstacles"), ("ours", "certified", "spath", "S-path")]  # stage 2 only
    goal, spath = recs
    # by hand: success (0.5 + 0.7) / 2 = 0.6, sd 0.1; formation (0.55 + 0.35) / 2 = 0.45, sd 0.1;
    # final (0.4 + 0.2) / 2 = 0.3; time (20 + 30) / 2 = 25; training 100 + 50 s
    assert goal["seeds"] == 2 and goal["success"] == pytest.approx(0.6) and goal["success_sd"] == pytest.approx(0.1)
    assert goal["formation_error_m"] == pytest.approx(0.45) and goal["formation_error_sd_m"] == pytest.approx(0.1)
    assert goal["final_formation_error_m"] == pytest.approx(0.3) and goal["time_s"] == pytest.approx(25.0)
    assert goal["collision"] == pytest.approx(0.25) and goal["train_wall_s"] == pytest.approx(150.0)
    assert spath["success"] == pytest.approx(0.9) and spath["success_sd"] == 0.0 and spath["time_s"] is None
    out = tmp_path / "page.md"
    assert report.main(["--root", str(root), "--out", str(out), "--json", str(tmp_path / "r2.json")]) == 0
    doc = json.load(open(tmp_path / "r2.json"))
    assert doc["records"] == recs and doc["command"].startswith("python -m jaxform.report --root ")
    # the machine and jax version beside the figures, as every benchmarks/results file has them
    assert doc["machine"]["jax"] == jax.__version__ and doc["machine"]["cores"] == os.cpu_count()
    assert doc["date"][:2] == "20" and page_machine_line(out) == provenance.machine_line(doc["machine"])


def page_machine_line(page) -> str:
    """The machine the page names in its first paragraph: `on MACHINE. Every cell`."""
    text = open(page).read()
    return text[text.index("` on ") + 5:text.index(". Every cell")]


def test_command_names_the_module_or_script(monkeypatch):
    """A result file's command is what a user types: `python -m jaxform.X ARGS` for a module of the
    package, `python SCRIPT ARGS` for a script, the arguments main() was given where given."""
    import jaxform

    pkg = os.path.dirname(jaxform.__file__)
    monkeypatch.setattr(sys, "argv", [os.path.join(pkg, "seeds.py"), "sims", "runs/x"])
    assert provenance.command() == "python -m jaxform.seeds sims runs/x"
    monkeypatch.setattr(sys, "argv", ["benchmarks/filter.py", "--batches", "1"])
    assert provenance.command() == "python benchmarks/filter.py --batches 1"
    assert provenance.command(["--root", "r"], module="jaxform.report") == "python -m jaxform.report --root r"


def test_rows_by_case_refuses_seeds_with_other_cases():
    """records.rows_by_case (used by the JSON records and `jaxform.seeds cases`): each case's rows over
    the seeds, in order; seeds whose evaluations have other or fewer cases are an error, not a mean."""
    from jaxform import records

    a = {"rows": [{"case": "x", "success": 0.1}, {"case": "y", "success": 0.2}]}
    b = {"rows": [{"case": "x", "success": 0.3}, {"case": "y", "success": 0.4}]}
    assert [(c, [r["success"] for r in rows]) for c, rows in records.rows_by_case([a, b])] == [("x", [0.1, 0.3]), ("y", [0.2, 0.4])]
    for bad in ({"rows": [{"case": "y"}, {"case": "x"}]}, {"rows": [{"case": "x"}]}):
        with pytest.raises(ValueError, match="different cases"):
            records.rows_by_case([a, bad])


def test_read_eval_takes_the_largest_reduced_count_but_never_another_step_limit(tmp_path):
    from jaxform import records

    ev = tmp_path / "run" / "eval"
    ev.mkdir(parents=True)
    for name, n in [("goal_certified_episodes20", 20), ("goal_certified_episodes300", 300),
                    ("goal_certified_episodes900_steps100", 900), ("goal_certified_seed1_episodes999", 999)]:
        (ev / f"{name}.json").write_text(json.dumps({"rows": [{"episodes": n}]}))
    assert records.read_eval(str(tmp_path / "run"), "goal", "certified")["rows"][0]["episodes"] == 300
    (ev / "goal_certified.json").write_text(json.dumps({"rows": [{"episodes": 1000}]}))
    assert records.read_eval(str(tmp_path / "run"), "goal", "certified")["rows"][0]["episodes"] == 1000
    assert records.read_eval(str(tmp_path / "run"), "spath", "certified") is None


def test_final_run_is_the_last_stage_and_training_time_sums_every_stage(tmp_path):
    """records.agent_dir: stage 3 where it exists, else stage 2, else stage 1; train_wall_s and the report's
    budget cell over every stage that ran (100 + 50 + 20 s, by hand)."""
    from jaxform import records, report

    assert records.agent_dir(str(tmp_path), "ours") is None
    for stage, wall, it in (("stage1", 100.0, 30000), ("stage2", 50.0, 30000), ("stage3", 20.0, 6000)):
        d = tmp_path / f"ours_{stage}"
        d.mkdir()
        cols = {c: "1" for c in train.COLUMNS}
        cols.update(wall_s=str(wall), env_steps="64", iteration=str(it))
        (d / "metrics_seed0.csv").write_text(",".join(cols) + "\n" + ",".join(cols.values()) + "\n")
        assert records.agent_dir(str(tmp_path), "ours") == str(d)
    assert records.train_wall_s(str(tmp_path), "ours") == pytest.approx(170.0)
    assert report.budget(str(tmp_path), "ours") == "30k + 30k + 6k it, 3 min"
    # a trained copy without its metrics (pretrained/) is not "not run"; an agent with no directory is
    (tmp_path / "masac_stage2").mkdir()
    assert report.budget(str(tmp_path), "masac") == "no training log"
    assert records.train_wall_s(str(tmp_path), "masac") is None
    assert report.budget(str(tmp_path), "maddpg") == "not run"
    (tmp_path / "ours_stage1" / "metrics_seed0.csv").unlink()  # stage 1 from a copy without its log
    assert report.budget(str(tmp_path), "ours") == "? + 30k + 6k it, 1 min + ?"
    assert records.train_wall_s(str(tmp_path), "ours") is None  # not the 70 s of the stages with a log


def test_spath_formation_error_by_start_configuration_by_hand():
    """An S-path row splits the formation error by start configuration: test i starts from configuration
    (i % 15) % 5, so with episode i's error = i, configuration k's mean is (k + (k + 5) + (k + 10)) / 3 = k + 5;
    the env puts test 1 (three_corners) at the arena's corners, and the markdown names each."""
    import jax

    from jaxform import results
    from jaxform.env.scenarios import CONFIGS

    case = protocols.cases("spath", P)[0]
    n = 15
    rec = {"outcome": np.ones(n, int), "length": np.full(n, 600), "goals": np.full(n, 6), "target_timeouts": np.zeros(n, int),
           "stuck": np.zeros(n, bool), "hit": np.zeros(n, int), "passive": np.zeros(n, bool),
           "formation_error": np.arange(n, dtype=float), "final_formation_error": np.zeros(n), "interventions": np.zeros(n),
           "min_clearance": np.ones(n), "return": np.zeros(n)}
    row = episodes.summarise(protocols.Case(case.label, case.params, n, case.steps, True), rec)
    assert row["formation_error_by_start_m"] == {name: pytest.approx(k + 5.0) for k, name in enumerate(CONFIGS)}
    assert CONFIGS[1] == "three_corners"
    _, s = env.reset(jax.random.PRNGKey(0), episodes.episode_params(case.params, True, 1))
    np.testing.assert_allclose(np.abs(np.asarray(s.pose[:, :2])), P.goal_half, atol=0.21)
    text = results.markdown({"protocol": "spath", "rows": [dict(row, time_std_s=0.0)]})
    assert "three_corners 6.00" in text and "face_to_face 9.00" in text


def test_the_filter_line_names_the_solver_only_where_every_file_recorded_the_same():
    from jaxform.report import rows_table

    row = four_scored_episodes()
    fs = {"mode": "certified", "solver": "gated", "horizon": 20, "iterations": 6, "newton": 3, "evade": True}
    ev = lambda path, **kw: {"path": path, "filter": "certified", "rows": [row], **kw}  # noqa: E731
    line = rows_table([ev("goal_certified.json", filter_settings=fs)])[0]
    assert line.startswith("Filter at execution: `certified` (solver gated, K = 6, newton 3, evasion on); ")
    fast = dict(fs, solver="fast", iterations=10, mode="paper")
    assert "(solver fast, K = 10);" in rows_table([ev("goal_paper.json", filter_settings=fast)])[0]
    for two in ([ev("a.json", filter_settings=fs), ev("b.json", filter_settings=fast)], [ev("a.json", filter_settings=fs), ev("b.json")],
                [ev("a.json")]):  # different settings, or a file from before they were recorded: no claim
        assert rows_table(two)[0].startswith("Filter at execution: `certified`; ")

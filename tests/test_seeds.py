"""`python -m jaxform.seeds`: the summaries over trained seeds (training, sims, cases, rate), on fake run
directories whose numbers are set by hand."""

import json

import pytest

from jaxform import config, train
from tiny import four_scored_episodes


def test_seeds_sims_on_a_fake_run_directory(tmp_path, capsys):
    """python -m jaxform.seeds sims: the sims cells of each run and seed, "not run" where an evaluation is
    missing, the mean ± sd over seeds, and the records written with the machine and the command."""
    from jaxform import seeds, train

    row = four_scored_episodes()
    run = tmp_path / "ft_stage2"
    (run / "eval").mkdir(parents=True)
    (run / "config.yaml").write_text("env:\n  w_formation_progress: 1000.0\n")
    (run / "eval" / "goal_paper.json").write_text(json.dumps({"rows": [row]}))
    with open(run / "metrics_seed0.csv", "w") as f:
        f.write(",".join(train.COLUMNS) + "\n" + ",".join(["2000"] * len(train.COLUMNS)) + "\n")
    path = seeds.main(["sims", str(run), "--name", str(tmp_path / "summary")])
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith(f"{run}, seed 0: "))
    assert line.startswith(f"{run}, seed 0: 50.0% | 25.0% | 25.0% | not run")
    doc = json.load(open(path))
    assert doc["records"][0]["shaping"]["w_formation_progress"] == 1000.0
    assert doc["records"][0]["training"]["iteration"] == 2000
    assert doc["records"][0]["rows"]["goal"]["success"] == 0.5 and doc["records"][0]["rows"]["spath"] is None
    assert doc["machine"]["jax"] and doc["command"].startswith("python")
    with pytest.raises(SystemExit, match="no config.yaml"):
        seeds.main(["sims", str(tmp_path / "missing")])
    # A controller's directory (ROOT/dmpc) has evaluations but no training: its cells, no budget or shaping.
    (tmp_path / "dmpc" / "eval").mkdir(parents=True)
    (tmp_path / "dmpc" / "eval" / "goal_off.json").write_text(json.dumps({"rows": [row]}))
    doc = json.load(open(seeds.main(["sims", str(tmp_path / "dmpc"), "--filter", "off", "--name", str(tmp_path / "d")])))
    assert doc["records"][0]["rows"]["goal"]["success"] == 0.5 and doc["records"][0]["training"] is None
    assert doc["records"][0]["shaping"] is None
    with pytest.raises(SystemExit, match="no config.yaml"):
        seeds.main(["training", str(tmp_path / "dmpc")])
    # Two trained seeds: a row each and their mean ± population sd, by hand: success (0.5 + 0.7) / 2 = 0.6,
    # sd 0.1; the S-path is "not run" since no seed has it.
    (run / "eval" / "goal_paper_seed1.json").write_text(json.dumps({"rows": [dict(row, success=0.7, timeout=0.05,
                                                                                   final_formation_error_m=0.6)]}))
    path = seeds.main(["sims", str(run), "--name", str(tmp_path / "seeds"), "--agent-seeds", "0,1"])
    out = capsys.readouterr().out.splitlines()
    assert [x.split(":")[0] for x in out if x.startswith(f"{run}")] == [f"{run}, seed 0", f"{run}, seed 1"]
    sp = json.load(open(path))["spread"][0]
    assert sp["agent_seeds"] == [0, 1] and sp["mean_sd"]["goal"]["success"] == pytest.approx([0.6, 0.1])
    assert sp["mean_sd"]["goal"]["final_formation_error_m"] == pytest.approx([0.5, 0.1])  # (0.4 + 0.6) / 2
    assert sp["mean_sd"]["spath"] is None
    with pytest.raises(SystemExit, match="agent-seeds"):
        seeds.main(["sims", str(run), "--agent-seeds", "0,x"])
    # --set reads the evaluation run with that override (the file name jaxform.evaluate gives it), not the plain one.
    (run / "eval" / "goal_paper_seed1_filter.solver=exact.json").write_text(json.dumps({"rows": [dict(row, success=0.9)]}))
    doc = json.load(open(seeds.main(["sims", str(run), "--name", str(tmp_path / "exact"), "--agent-seeds", "1",
                                     "--set", "filter.solver=exact"])))
    assert doc["records"][0]["rows"]["goal"]["success"] == 0.9 and doc["records"][0]["overrides"] == ["filter.solver=exact"]
    assert doc["records"][0]["rows"]["goal_obstacles"] is None
    # --eval-seed reads the evaluation of other trials (`jaxform.evaluate --seed 1`: _evalseed1), not seed 0's.
    (run / "eval" / "goal_paper_seed1_evalseed1.json").write_text(json.dumps({"rows": [dict(row, success=0.8)]}))
    doc = json.load(open(seeds.main(["sims", str(run), "--name", str(tmp_path / "es"), "--agent-seeds", "1",
                                     "--eval-seed", "1"])))
    assert doc["records"][0]["rows"]["goal"]["success"] == 0.8


def test_seeds_cases_by_hand(tmp_path, capsys):
    """python -m jaxform.seeds cases: each case's mean ± population sd over the seeds' evaluation files (with
    an override's file name), and a clear error for a seed that was not evaluated."""
    from jaxform import seeds

    run = tmp_path / "r"
    (run / "eval").mkdir(parents=True)
    for tag, succ, form in (("", (0.5, 0.9), 0.3), ("_seed1", (0.7, 0.5), 0.5)):
        rows = [{"case": c, "success": x, "collision": 0.1, "timeout": 0.9 - x, "final_formation_error_m": form}
                for c, x in zip(("3 dynamic", "4 dynamic"), succ)]
        (run / "eval" / f"more_obstacles_certified{tag}_filter.solver=exact.json").write_text(json.dumps({"rows": rows}))
    (run / "config.yaml").write_text("env: {}\n")
    args = ["cases", str(run), "--protocol", "more_obstacles", "--set", "filter.solver=exact", "--name", str(tmp_path / "cs")]
    rec = json.load(open(seeds.main(args + ["--agent-seeds", "0,1"])))["records"][0]
    # (0.5 + 0.7) / 2 = 0.6, sd 0.1; (0.9 + 0.5) / 2 = 0.7, sd 0.2
    assert rec["cases"]["3 dynamic"]["success_mean_sd"] == pytest.approx([0.6, 0.1])
    assert rec["cases"]["4 dynamic"]["success_mean_sd"] == pytest.approx([0.7, 0.2])
    assert rec["cases"]["4 dynamic"]["timeout"] == pytest.approx([0.0, 0.4])
    assert rec["cases"]["3 dynamic"]["final_formation_error_m_mean_sd"] == pytest.approx([0.4, 0.1])
    out = capsys.readouterr().out
    assert "| 3 dynamic | success 60.0 ± 10.0%" in out and "| final formation 0.40 ± 0.10 m" in out
    with pytest.raises(SystemExit, match=r"seed\(s\) \[2\]"):
        seeds.main(args + ["--agent-seeds", "0,2"])
    # S-paths: each start configuration's mean over the seeds, (0.2 + 0.4) / 2 = 0.3, sd 0.1
    for tag, x in (("", 0.2), ("_seed1", 0.4)):
        (run / "eval" / f"spath_certified{tag}.json").write_text(json.dumps({"rows": [
            {"case": "S-path", "success": 1.0, "collision": 0.0, "timeout": 0.0, "formation_error_m": x,
             "formation_error_by_start_m": {"in_formation": x, "three_corners": 2 * x}}]}))
    sp = json.load(open(seeds.main(["cases", str(run), "--protocol", "spath", "--agent-seeds", "0,1", "--name",
                                    str(tmp_path / "sp")])))["records"][0]["cases"]["S-path"]
    assert sp["formation_error_m_mean_sd"] == pytest.approx([0.3, 0.1])
    assert sp["formation_error_by_start_m_mean_sd"] == {"in_formation": pytest.approx([0.3, 0.1]),
                                                        "three_corners": pytest.approx([0.6, 0.2])}
    # several protocols: a record each, in the order given; an unknown one is named before anything is read
    for tag, x in (("", 0.9), ("_seed1", 0.8)):
        (run / "eval" / f"goal_certified{tag}.json").write_text(json.dumps({"rows": [
            {"case": "no obstacles", "success": x, "collision": 0.0, "timeout": 1 - x}]}))
    both = json.load(open(seeds.main(["cases", str(run), "--protocol", "goal,spath", "--agent-seeds", "0,1", "--name",
                                      str(tmp_path / "both")])))["records"]
    assert [r["protocol"] for r in both] == ["goal", "spath"] and both[1]["cases"]["S-path"] == sp
    assert both[0]["cases"]["no obstacles"]["success_mean_sd"] == pytest.approx([0.85, 0.05])
    with pytest.raises(SystemExit, match="--protocol: 'gaol' is not one of"):
        seeds.main(["cases", str(run), "--protocol", "goal,gaol"])
    # `all`: every seed the run trained (its config's train.seeds), here 2, then 3 with one not evaluated
    (run / "config.yaml").write_text("env: {}\ntrain:\n  seeds: 2\n")
    rec_all = json.load(open(seeds.main(args + ["--agent-seeds", "all"])))["records"][0]
    assert rec_all["agent_seeds"] == [0, 1] and rec_all["cases"] == rec["cases"]
    (run / "config.yaml").write_text("env: {}\ntrain:\n  seeds: 3\n")
    with pytest.raises(SystemExit, match=r"seed\(s\) \[2\]"):
        seeds.main(args + ["--agent-seeds", "all"])


def test_seeds_training_on_fake_metrics(tmp_path):
    """python -m jaxform.seeds training: each seed's collisions in all, per half and in the first row, its
    tail formation error and the episodes until the smoothed error is below 1.0 m, computed by hand."""
    from jaxform import seeds

    run = tmp_path / "fake_stage1"
    run.mkdir()
    fe = [3.0, 2.0, 1.5, 0.8, 0.4]
    for s, collisions in enumerate([(5, 3, 2, 1, 0), (9, 1, 0, 2, 0)]):
        rows = [",".join(train.COLUMNS)]
        rows += [",".join(str(v) for v in (1000 * (i + 1), 64000 * (i + 1), 10, -5, 1, fe[i], c, 0, 0, 1, 1, 0.2, i, 0))
                 for i, c in enumerate(collisions)]
        (run / f"metrics_seed{s}.csv").write_text("\n".join(rows) + "\n")
    (run / "config.yaml").write_text("env: {}\n")
    path = seeds.main(["training", str(run), "--name", str(tmp_path / "summary")])
    rec = json.load(open(path))["records"][0]
    # Five rows: the first half is rows 0-1, the second rows 2-4.
    assert [(x["collisions"], x["collisions_first_half"], x["collisions_second_half"], x["collisions_first_row"])
            for x in rec["seeds"]] == [(11, 8, 3, 5), (12, 10, 2, 9)]
    assert rec["mean_sd"]["collisions_first_half"] == pytest.approx([9.0, 1.0])
    # The tail is the last row (10% of 5 rows, at least one); the 5-row moving average "same" of fe is
    # 2.17, 1.83, 1.54, 1.18, 0.90: first below 1.0 m at the fifth row, after 5 x 10 episodes.
    assert rec["seeds"][0]["formation_error_last10"] == pytest.approx(0.4)
    assert rec["seeds"][0]["episodes_to_1m"] == 50 and rec["seeds"][0]["episodes_to_0.5m"] is None
    # --rows 2: only the first two rows, halves of one row each.
    rec = json.load(open(seeds.main(["training", str(run), "--rows", "2", "--name", str(tmp_path / "s2")])))["records"][0]
    assert [(x["collisions_first_half"], x["collisions_second_half"]) for x in rec["seeds"]] == [(5, 3), (9, 1)]
    with pytest.raises(SystemExit, match="not a training run"):
        seeds.main(["training", str(tmp_path / "missing")])


def test_seeds_rate_on_fake_metrics(tmp_path):
    """python -m jaxform.seeds rate: iterations/s between the first and the last logged row (the first holds
    the compile), times envs x seeds for env-steps/s, by hand."""
    import yaml

    from jaxform import seeds
    run = tmp_path / "r"
    run.mkdir()
    sections = config.load_dict({"train": {"seeds": 3, "envs": 64, "iterations": 10000, "segment": 1000}})
    (run / "config.yaml").write_text(yaml.safe_dump(config.to_dict(sections)))
    rows = [",".join(train.COLUMNS)] + [",".join(str(v) for v in (it, 64 * it, 10, 0, 1, 1, 0, 0, 0, 1, 1, 0.2, wall, 0))
                                        for it, wall in ((1000, 100.0), (2000, 150.0), (3000, 200.0))]
    (run / "metrics_seed0.csv").write_text("\n".join(rows) + "\n")
    rec = json.load(open(seeds.main(["rate", str(run), "--name", str(tmp_path / "tr")])))["records"][0]
    assert rec["iterations_per_s"] == pytest.approx(20.0)  # 2000 iterations in 100 s
    assert rec["env_steps_per_s"] == pytest.approx(20.0 * 64 * 3) and rec["first_row_s"] == 100.0
    # Rows of one segment share its end time: the clock starts at the first segment's last row.
    seg = [",".join(train.COLUMNS)] + [",".join(str(v) for v in (it, 64 * it, 10, 0, 1, 1, 0, 0, 0, 1, 1, 0.2, wall, 0))
                                       for it, wall in ((1000, 100.0), (2000, 100.0), (3000, 150.0), (4000, 150.0))]
    (run / "metrics_seed0.csv").write_text("\n".join(seg) + "\n")
    rec = json.load(open(seeds.main(["rate", str(run), "--name", str(tmp_path / "tr")])))["records"][0]
    assert rec["iterations_per_s"] == pytest.approx(40.0)  # 2000 iterations (2000 -> 4000) in 50 s
    (run / "metrics_seed0.csv").write_text("\n".join(seg[:3]) + "\n")
    with pytest.raises(SystemExit, match="two segments"):
        seeds.main(["rate", str(run), "--name", str(tmp_path / "tr")])
    (run / "metrics_seed0.csv").write_text("\n".join(rows[:2]) + "\n")
    with pytest.raises(SystemExit, match="two logged rows"):
        seeds.main(["rate", str(run), "--name", str(tmp_path / "tr")])

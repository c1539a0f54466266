"""Every bad input to the CLIs ends in one line, `error: ...`, a non-zero exit, no traceback, and
nothing written; Ctrl-C in training says where to resume from, and --resume goes on from there."""

import os
import signal
import subprocess
import sys
import time

import pytest

from jaxform import evaluate, export, report, train

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _cases(tmp):
    bad_yaml = tmp / "bad.yaml"
    bad_yaml.write_text("train: [1, 2\n")
    not_a_map = tmp / "list.yaml"
    not_a_map.write_text("- 1\n")
    return [
        (train.main, ["--set", "train.envz=3"], "train.envz: unknown key"),
        (train.main, ["--set", "train.envs=abc"], "train.envs: expected an integer, got 'abc'"),
        (train.main, ["--set", "agent.batch_size=-4"], "agent.batch_size: must be at least 1"),
        (train.main, ["--set", "trainenvs"], "trainenvs: an override must look like section.key=value"),
        (train.main, ["--config", str(tmp / "missing.yaml")], "missing.yaml"),
        (train.main, ["--config", str(bad_yaml)], "bad.yaml"),
        (train.main, ["--config", str(not_a_map)], "list.yaml"),
        (train.main, ["--resume", str(tmp / "nope")], "no such run directory"),
        (train.main, ["--set", "train.mesh=3x3"], "train.mesh: 3x3 needs 9 devices, this run has 1"),
        (train.main, ["--bogus"], "unrecognized arguments: --bogus"),
        (evaluate.main, [str(tmp / "nope")], "no such run directory"),
        (evaluate.main, ["heuristic", "--protocol", "bogus"], "argument --protocol: invalid choice: 'bogus'"),
        (evaluate.main, ["heuristic", "--steps", "0"], "--steps: must be at least 1, got 0"),
        (evaluate.main, ["heuristic", "--render", "-1"], "--render: must be at least 0, got -1"),
        (evaluate.main, ["heuristic", "--episodes", "x"], "argument --episodes: invalid int value: 'x'"),
        (report.main, ["--root", str(tmp / "nope")], "--root: no directory"),
        (export.main, [str(tmp / "nope"), "--out", str(tmp / "o")], "no such run directory"),
    ]


def test_every_bad_input_is_one_error_line(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may appear here
    for main, argv, expected in _cases(tmp_path):
        before = sorted(os.listdir(tmp_path))
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse's exit, through config.ArgumentParser.error
            rc = e.code
        out, err = capsys.readouterr()
        lines = err.strip().splitlines()
        assert rc == 2, (argv, rc, err)
        assert len(lines) == 1 and lines[0].startswith("error: ") and expected in lines[0], (argv, err)
        assert "Traceback" not in out + err and sorted(os.listdir(tmp_path)) == before, argv


@pytest.mark.slow
def test_ctrl_c_says_where_to_resume_and_resume_goes_on(tmp_path):
    args = [sys.executable, "-m", "jaxform.train", "--set", f"train.out={tmp_path}", "--set", "train.name=r",
            "--set", "train.envs=4", "--set", "train.iterations=4000", "--set", "train.segment=20",
            "--set", "train.warmup=16", "--set", "agent.batch_size=8", "--set", "train.eval_episodes=4"]
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ck = tmp_path / "r" / "checkpoints"
    t0 = time.time()
    while not (ck.exists() and any(x.isdigit() for x in os.listdir(ck))) and time.time() - t0 < 240:
        time.sleep(0.2)  # a checkpoint written: Ctrl-C now lands in a segment or in the next write
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    it = last.split("the last checkpoint is iteration ")[1].split(" ")[0]
    assert int(it) > 0 and last.endswith(f"resume with: python -m jaxform.train --resume {tmp_path / 'r'}")
    # --resume goes on from that checkpoint (stopped again at once: its first line is what is checked)
    proc = subprocess.Popen([sys.executable, "-m", "jaxform.train", "--resume", str(tmp_path / "r")], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = proc.stdout.readline()
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=120)
    assert first.strip() == f"resuming {tmp_path / 'r'} from iteration {it} of 4000"


def test_every_shipped_config_passes_the_checks_and_stage_3_continues_stage_2():
    """Each configs/*.yaml loads through the checks the CLIs run (a config the recipe names cannot fail at
    its start); stage 3 starts from stage 2's agents at its final entropy target with the formation's
    weight raised, every other reward term the same, at a lower learning rate."""
    import glob

    from jaxform import config as cfg_mod

    paths = sorted(glob.glob(os.path.join(ROOT, "configs", "*.yaml")))
    assert len(paths) >= 3
    loaded = {os.path.basename(p): cfg_mod.load(p, []) for p in paths}
    two, three = loaded["paper_stage2.yaml"], loaded["stage3_formation.yaml"]
    assert three["env"].w_formation_progress > two["env"].w_formation_progress
    assert three["env"].replace(w_formation_progress=0.0) == two["env"].replace(w_formation_progress=0.0)
    assert three["agent"].target_entropy == two["agent"].target_entropy_end
    assert three["agent"].target_entropy_iterations == 0 and three["train"].init_from.endswith("paper_stage2")
    assert three["agent"].lr < two["agent"].lr  # a fine-tuning: at stage 2's rate a seed drifts (docs/reproduction.md)

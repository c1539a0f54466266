"""Training over a device mesh and over several processes (jaxform/parallel.py).

The several-device runs need their own processes: the number of CPU devices is fixed when JAX starts
(XLA_FLAGS=--xla_force_host_platform_device_count=2), and jax.distributed is started once per process.
"""

import csv
import os
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

from jaxform import config, parallel, train

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tiny import TINY  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
def _sets(**more):
    """tiny.TINY as --set overrides (warm-up 16: updates start within the 20-iteration segments), then `more`."""
    flat = {f"{sec}.{k}": v for sec, kv in TINY.items() for k, v in kv.items()}
    flat = {k: str(v).replace(" ", "") for k, v in {**flat, "train.warmup": 16, **more}.items()}
    return [f"{k}={v}" for k, v in flat.items()]


def _env(devices: int = 1) -> dict:
    e = dict(os.environ, PYTHONPATH=ROOT)
    flags = e.get("XLA_FLAGS", "")  # the suite's quick compile settings (conftest) travel along
    e["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={devices}".strip()
    # the suite's persistent compilation cache (conftest): a resumed run loads its programs from it
    e["JAX_COMPILATION_CACHE_DIR"] = str(jax.config.jax_compilation_cache_dir or "")
    e["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"
    return e


def _metrics(path) -> list[dict]:
    with open(path) as f:
        return [{k: float(v) for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


def _assert_same_metrics(a, b):
    assert [r["iteration"] for r in a] == [r["iteration"] for r in b]
    for ra, rb in zip(a, b):
        for k in ra:
            np.testing.assert_allclose(rb[k], ra[k], rtol=1e-4, atol=1e-5, err_msg=f"{k} at {ra['iteration']}")


def test_mesh_shape_is_checked_against_the_config():
    assert parallel.mesh_shape("auto", 1, 16, 128, 1) == (1, 1)
    assert parallel.mesh_shape("auto", 1, 16, 128, 4) == (1, 4)
    assert parallel.mesh_shape("auto", 2, 16, 128, 4) == (2, 2)  # seeds first, as far as they divide
    assert parallel.mesh_shape("auto", 3, 16, 128, 2) == (1, 2)
    assert parallel.mesh_shape("1x1", 1, 16, 128, 8) == (1, 1)  # a subset of one process's devices
    for args, key, reason in [
        (("1x2", 1, 15, 128, 2), "train.envs", "15 must be divisible by the 2 devices"),
        (("auto", 1, 6, 128, 4), "train.envs", "6 must be divisible by the 4 devices"),
        (("1x2", 1, 16, 9, 2), "agent.batch_size", "9 must be divisible"),
        (("2x1", 3, 16, 128, 2), "train.seeds", "3 must be divisible"),
        (("1x4", 1, 16, 128, 2), "train.mesh", "1x4 needs 4 devices, this run has 2"),
        (("1x1", 1, 16, 128, 2, 2), "train.mesh", "1x1 needs 1 devices, this run has 2 over 2 processes"),
    ]:
        with pytest.raises(config.ConfigError, match=f"{key}: {reason}"):
            parallel.mesh_shape(*args)
    with pytest.raises(config.ConfigError, match="train.mesh: must be auto or SEEDSxENVS"):
        config.load_dict({"train": {"mesh": "2by2"}})


def test_cli_rejects_a_mesh_larger_than_the_machine_before_compiling(tmp_path, capsys):
    assert train.main(["--set", "train.mesh=1x2", "--set", f"train.out={tmp_path}"]) == 2
    assert capsys.readouterr().err.strip() == "error: train.mesh: 1x2 needs 2 devices, this run has 1"
    assert not os.listdir(tmp_path)  # nothing written


TWO_DEVICES = """
import sys
from jaxform import config, train
sets = sys.argv[2:]
for mesh in ("1x2", "2x1"):  # the environments and minibatches split, then the seeds
    s = config.load_dict(config.yaml_load(open(sys.argv[1])), sets + [f"train.mesh={mesh}"])
    ts = train.train(s, f"{s['train'].out}/{mesh}", progress=False)
    assert ts.obs.sharding.mesh.devices.shape == tuple(map(int, mesh.split("x")))
"""


def test_two_devices_train_as_one(tmp_path):
    """Same seed, same metrics: 2 forced host devices (envs and minibatch split, or seeds split) against
    1. Only the order of the gradient's sums differs (an all-reduce over the two halves of each
    minibatch), hence the float tolerance."""
    sets = _sets(**{"train.seeds": 2, "train.iterations": 40, "train.segment": 20, "train.out": str(tmp_path)})
    smoke = os.path.join(ROOT, "configs", "smoke.yaml")
    subprocess.run([sys.executable, "-c", TWO_DEVICES, smoke, *sets], env=_env(2), check=True, timeout=280)
    one = config.load(smoke, sets)
    train.train(one, str(tmp_path / "one"), progress=False)
    for mesh in ("1x2", "2x1"):
        for seed in (0, 1):
            _assert_same_metrics(_metrics(tmp_path / "one" / f"metrics_seed{seed}.csv"),
                                 _metrics(tmp_path / mesh / f"metrics_seed{seed}.csv"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _two_processes(args: list[str], timeout: int = 240) -> list[str]:
    port = _free_port()
    procs = [subprocess.Popen([sys.executable, "-m", "jaxform.train", *args, "--coordinator", f"127.0.0.1:{port}",
                               "--num-processes", "2", "--process-id", str(i)], env=_env(1), cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for i in range(2)]
    outs = [p.communicate(timeout=timeout)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    return outs


def test_two_processes_train_checkpoint_and_resume(tmp_path):
    """Two localhost processes (one CPU device each, jax.distributed): one run directory, one metrics
    file, one checkpoint per segment written by both; resumed from it with the same process count."""
    run = tmp_path / "mp"
    sets = _sets(**{"train.iterations": 20, "train.segment": 20, "train.out": str(tmp_path), "train.name": "mp"})
    outs = _two_processes(["--set=" + s for s in sets])
    assert "results:" in outs[0] and "results:" not in outs[1]  # process 0 reports
    assert sorted(os.listdir(run / "checkpoints")) == ["20"]
    assert [r["iteration"] for r in _metrics(run / "metrics_seed0.csv")][-1] == 20
    # extend the finished run and resume it from its checkpoint
    cfg = (run / "config.yaml").read_text()
    (run / "config.yaml").write_text(cfg.replace("iterations: 20\n", "iterations: 40\n"))
    outs = _two_processes(["--resume", str(run)])
    assert f"resuming {run} from iteration 20 of 40" in outs[0]
    rows = _metrics(run / "metrics_seed0.csv")
    assert [r["iteration"] for r in rows] == [4.0 * i for i in range(1, 11)]  # one header, no repeats
    assert sorted(os.listdir(run / "checkpoints")) == ["20", "40"]
    assert os.path.exists(run / "eval" / "goal_paper_episodes4.json")

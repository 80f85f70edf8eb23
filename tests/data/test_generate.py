import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from cdmp.data.dataset import ExpertDataset
from cdmp.data.generate import GenerateConfig, generate, shard_path
from cdmp.robots import path_valid

pytestmark = pytest.mark.ompl


def _arrays(d):
    ds = ExpertDataset(d)
    return {k: ds.column(k) for k in ("start", "goal", "trajectory", "boxes", "problem_index")}


def test_generation_is_deterministic_and_valid(tmp_path):
    cfg = GenerateConfig(num=60, seed=7, shard_size=20)
    generate(cfg, tmp_path / "a", workers=2)
    generate(cfg, tmp_path / "b", workers=1)
    a, b = _arrays(tmp_path / "a"), _arrays(tmp_path / "b")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    ds = ExpertDataset(tmp_path / "a")
    assert len(ds) == 60
    assert a["trajectory"].shape == (60, 65, 2)
    np.testing.assert_array_equal(a["problem_index"], np.arange(60))
    robot = ds.domain.robot()
    for i in range(0, 60, 7):
        p = ds.problem(i)
        assert path_valid(robot.bind(p.obstacles), ds[i]["trajectory"])
    assert ds.manifest["complete"] and ds.manifest["cdmp_version"]


def test_other_config_in_same_folder_is_refused(tmp_path):
    from cdmp.io import InputError

    generate(GenerateConfig(num=10, seed=1, shard_size=10), tmp_path, workers=1)
    with pytest.raises(InputError, match=r"\(seed: 1 here, 2 now\)"):
        generate(GenerateConfig(num=10, seed=2, shard_size=10), tmp_path, workers=1)


def test_a_refused_folder_names_the_expert_setting_that_differs(tmp_path):
    """An older manifest lacks an expert option added since (its default then): the
    refusal names it, and the fingerprint of the older setting is unchanged."""
    import json
    from dataclasses import replace

    from cdmp.io import InputError

    cfg = GenerateConfig(num=10, seed=1, shard_size=10)
    generate(cfg, tmp_path, workers=1)
    man = json.loads((tmp_path / "manifest.json").read_text())
    del man["config"]["expert"]["certify_last"]  # as a manifest made before the option
    (tmp_path / "manifest.json").write_text(json.dumps(man))
    other = replace(cfg, expert=replace(cfg.expert, certify_last=True))
    assert other.fingerprint() != cfg.fingerprint()
    with pytest.raises(InputError, match="expert.certify_last: False here, True now"):
        generate(other, tmp_path, workers=1)
    generate(cfg, tmp_path, workers=1)  # the same setting as before: accepted


def test_kill_and_resume_loses_and_duplicates_nothing(tmp_path):
    out = tmp_path / "ds"
    cmd = [
        sys.executable,
        "-m",
        "cdmp.cli",
        "generate",
        "--num",
        "400",
        "--shard-size",
        "40",
        "--seed",
        "3",
        "--workers",
        "1",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.time() + 120
    while time.time() < deadline and len(list(out.glob("shard-*.h5"))) < 2:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    kept = sorted(out.glob("shard-*.h5"))
    assert 2 <= len(kept) < 10, "the run should have been killed part-way"
    before = {p.name: p.stat().st_mtime_ns for p in kept}
    subprocess.run(
        cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=300
    )
    shards = sorted(out.glob("shard-*.h5"))
    assert len(shards) == 10
    for p in kept:  # finished shards were kept, not redone
        assert p.stat().st_mtime_ns == before[p.name]
    assert not list(out.glob(".*tmp"))
    ds = ExpertDataset(out)
    idx = ds.column("problem_index")
    np.testing.assert_array_equal(np.sort(idx), np.arange(400))
    # and the resumed dataset equals one made in a single run
    ref = tmp_path / "ref"
    generate(GenerateConfig(num=400, seed=3, shard_size=40), ref, workers=2)
    np.testing.assert_array_equal(ExpertDataset(ref).column("trajectory"), ds.column("trajectory"))


def test_missing_shard_is_refused_then_remade(tmp_path):
    from cdmp.io import InputError

    generate(GenerateConfig(num=20, seed=1, shard_size=10), tmp_path, workers=1)
    shard_path(Path(tmp_path), 1).unlink()
    with pytest.raises(InputError, match="missing"):
        ExpertDataset(tmp_path)
    generate(GenerateConfig(num=20, seed=1, shard_size=10), tmp_path, workers=1)  # heals
    assert ExpertDataset(tmp_path).manifest["complete"]
    with h5py.File(shard_path(Path(tmp_path), 0), "r") as f:
        assert f.attrs["shard"] == 0


def test_the_expert_budget_is_work_not_time():
    """With an iteration budget the clock does not decide: a budget of a microsecond gives
    the plan ten seconds give; with the clock's budget the same squeeze loses the plan."""
    from dataclasses import replace

    from cdmp.experts.ompl_planner import OMPLExpert, seed_ompl
    from cdmp.scenes import make_domain

    d = make_domain("nav2d")
    p = next(p for p in (d.sample(3, i, None) for i in range(20)) if len(p.obstacles) > 8)
    cfg = d.expert_config()
    assert cfg.iterations is not None
    seed_ompl(5)
    plans = []
    for t in (10.0, 1e-6):
        ex = OMPLExpert(d.robot(), replace(cfg, time_limit=t))
        plans.append(ex.plan(p.obstacles, p.start, p.goal)[0])
    assert plans[0] is not None and plans[1] is not None
    clock = OMPLExpert(d.robot(), replace(cfg, time_limit=1e-6, iterations=None))
    assert clock.plan(p.obstacles, p.start, p.goal)[0] is None  # the squeeze does bite


def test_a_shard_is_the_same_under_load(tmp_path):
    """The same config and seed give the same shard bytes whether the machine is idle or
    busy (two processes spinning on its cores): what makes a retried cluster task safe."""
    import subprocess
    import sys

    cfg = GenerateConfig(domain="nav2d", num=60, seed=4, shard_size=30)
    generate(cfg, tmp_path / "quiet", workers=1)
    hogs = [
        subprocess.Popen(
            [sys.executable, "-c", "import time\nt=time.time()\nwhile time.time()-t<60: pass"]
        )
        for _ in range(2)
    ]
    try:
        generate(cfg, tmp_path / "busy", workers=1)
    finally:
        for h in hogs:
            h.kill()
    for k in range(2):
        name = f"shard-{k:05d}.h5"
        assert (tmp_path / "quiet" / name).read_bytes() == (tmp_path / "busy" / name).read_bytes()


def test_ray_tasks_make_the_same_bytes(tmp_path):
    """`cdmp generate --ray`: shards as Ray tasks on a local cluster of 2 CPUs, the same
    bytes as a local run (skipped without the cluster extra)."""
    ray = pytest.importorskip("ray")
    cfg = GenerateConfig(domain="nav2d", num=40, seed=6, shard_size=20)
    generate(cfg, tmp_path / "local", workers=1)
    try:
        man = generate(cfg, tmp_path / "ray", workers=2, ray="local")
    finally:
        ray.shutdown()
    assert man["complete"]
    for k in range(2):
        name = f"shard-{k:05d}.h5"
        assert (tmp_path / "local" / name).read_bytes() == (tmp_path / "ray" / name).read_bytes()


def test_sigterm_stops_the_workers_and_keeps_the_finished_shards(tmp_path):
    """A scheduler's SIGTERM ends `cdmp generate` as an interrupt does: its worker pool is
    stopped (no shard appears after it has gone) and a rerun finishes the dataset."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "cdmp", "generate", "--num", "2000", "--seed", "2",
           "--shard-size", "250", "--workers", "2", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not list(out.glob("shard-*.h5")) and time.time() - t0 < 60:
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 143 and "terminated" in err
    left = sorted(out.glob("shard-*.h5"))
    assert 0 < len(left) < 8
    time.sleep(4)  # a shard takes about 1 s a worker here: an orphaned one would finish one
    assert sorted(out.glob("shard-*.h5")) == left
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "(complete)" in again.stdout

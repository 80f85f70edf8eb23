"""Expert datasets: sharded, resumable, each shard a pure function of (config, seed, index).

Layout of ``DIR``::

    manifest.json         format, cdmp version, generator + expert config, seed, shard list
    shard-00000.h5        start (N, D), goal (N, D), trajectory (N, H, D), ids (N,),
    shard-00001.h5        problem_index (N,), and the domain's packed obstacle arrays
    ...

A shard is written to a temporary name and renamed when complete, so a killed run leaves only
whole shards; rerunning the same command keeps them and makes the rest. Shards run in fresh
worker processes (forkserver), each seeding OMPL from (seed, shard), so a shard's content does
not depend on which process made it or in which order.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cdmp import __version__
from cdmp.experts.ompl_planner import ExpertConfig, OMPLExpert, seed_ompl
from cdmp.io import InputError, atomic_path, write_json
from cdmp.scenes import make_domain

DATASET_FORMAT = "cdmp.dataset/v1"


_LATER_EXPERT_DEFAULTS = {
    "spline": False, "range": None, "iterations": None, "certify_last": False
}  # fmt: skip


@dataclass(frozen=True)
class GenerateConfig:
    """What ``cdmp generate`` makes. Shard ``k`` holds problems ``k*shard_size ...``."""

    domain: str = "nav2d"
    num: int = 1000
    seed: int = 0
    shard_size: int = 500
    expert: ExpertConfig | None = None  # None: the domain's own (``domain.expert_config()``)
    max_redraws: int = 50  # per problem index, when the expert fails

    def __post_init__(self):
        if self.expert is None:
            object.__setattr__(self, "expert", make_domain(self.domain).expert_config())
        if self.num <= 0:
            raise ValueError("num must be > 0")
        if self.shard_size <= 0:
            raise ValueError("shard_size must be > 0")

    @property
    def n_shards(self) -> int:
        return (self.num + self.shard_size - 1) // self.shard_size

    def shard_range(self, k: int) -> tuple[int, int]:
        return k * self.shard_size, min(self.num, (k + 1) * self.shard_size)

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> GenerateConfig:
        d = dict(d)
        d["expert"] = ExpertConfig(**d["expert"])
        return GenerateConfig(**d)

    def fingerprint(self) -> str:
        """Identifies what the shards contain (``num`` excluded: a dataset can be extended)."""
        d = self.to_dict()
        d.pop("num")
        # expert options added later leave the fingerprints of older datasets as they were
        for k, v in _LATER_EXPERT_DEFAULTS.items():
            if d["expert"].get(k, v) == v:
                d["expert"].pop(k, None)
        d["domain_config"] = make_domain(self.domain).config_dict()
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def ompl_seed(seed: int, k: int) -> int:
    """OMPL's process-wide seed for shard ``k`` (each shard runs in a fresh process)."""
    return int(np.random.SeedSequence([int(seed), int(k), 0x0E]).generate_state(1)[0]) & 0x7FFFFFFF


def shard_path(out: Path, k: int) -> Path:
    return out / f"shard-{k:05d}.h5"


def make_shard(cfg: GenerateConfig, k: int) -> dict[str, np.ndarray]:
    """Shard ``k`` as arrays: a pure function of ``cfg`` and ``k``.

    Problem ``i`` is drawn from ``rng(seed, i)``; when the expert cannot solve it (an enclosed
    start, say), the next problem is drawn from the same stream, up to ``max_redraws`` times.
    """
    from cdmp.scenes.nav2d import problem_rng

    domain = make_domain(cfg.domain)
    seed_ompl(ompl_seed(cfg.seed, k))
    robot = domain.robot()
    expert = OMPLExpert(robot, cfg.expert)
    lo, hi = cfg.shard_range(k)
    problems, trajs, index = [], [], []
    for i in range(lo, hi):
        rng = problem_rng(cfg.seed, i)
        for _ in range(cfg.max_redraws):
            p = domain.sample(cfg.seed, i, rng=rng)
            traj, _info = expert.plan(p.obstacles, p.start, p.goal)
            if traj is not None:
                problems.append(p)
                trajs.append(traj)
                index.append(i)
                break
        else:
            raise RuntimeError(f"problem {i}: expert failed {cfg.max_redraws} times in a row")
    arrays = domain.pack(problems)
    arrays.update(
        {
            "start": np.stack([p.start for p in problems]),
            "goal": np.stack([p.goal for p in problems]),
            "trajectory": np.stack(trajs),
            "problem_index": np.asarray(index, dtype=np.int64),
        }
    )
    return arrays


def write_shard(path: Path, arrays: dict[str, np.ndarray], attrs: dict) -> None:
    import h5py

    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        for key, a in arrays.items():
            f.create_dataset(key, data=a, compression="gzip", compression_opts=4, shuffle=True)
        for key, v in attrs.items():
            f.attrs[key] = v


def _shard_attrs(cfg: GenerateConfig, k: int) -> dict:
    return {"fingerprint": cfg.fingerprint(), "shard": k, "seed": cfg.seed,
            "cdmp_version": __version__}  # fmt: skip


def _worker(args) -> tuple[int, int]:
    cfg_dict, k, out = args
    cfg = GenerateConfig.from_dict(cfg_dict)
    arrays = make_shard(cfg, k)
    write_shard(
        shard_path(Path(out), k),
        arrays,
        _shard_attrs(cfg, k),
    )
    return k, len(arrays["start"])


def _shard_ok(path: Path, fingerprint: str, expected: int) -> bool:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return f.attrs.get("fingerprint") == fingerprint and len(f["start"]) == expected
    except (OSError, KeyError):
        return False


def _manifest(cfg: GenerateConfig, done: list[int]) -> dict:
    domain = make_domain(cfg.domain)
    return {
        "format": DATASET_FORMAT,
        "cdmp_version": __version__,
        "config": cfg.to_dict(),
        "domain_config": domain.config_dict(),
        "fingerprint": cfg.fingerprint(),
        "robot": domain.problem_set([]).robot,
        "robot_params": domain.problem_set([]).robot_params,
        # the collision model the expert's plans are valid under (None: disk2d)
        "robot_model": getattr(domain.robot(), "model_id", None),
        "seeds": {
            "seed": cfg.seed,
            "problem_rng": "SeedSequence([seed, index])",
            "ompl_rng": "SeedSequence([seed, shard, 14]) per shard process",
        },
        "n_shards": cfg.n_shards,
        "shards": [
            {"file": shard_path(Path("."), k).name, "range": list(cfg.shard_range(k))}
            for k in sorted(done)
        ],
        "complete": len(done) == cfg.n_shards,
    }


def _differences(old: dict | None, cfg: GenerateConfig) -> str:
    """The settings in which a manifest's ``config`` and ``cfg`` differ, e.g.
    ``"expert.certify_last: False here, True now"`` ('' when none can be named)."""
    if not isinstance(old, dict):
        return ""
    new = cfg.to_dict()
    out = []
    for key in sorted(set(old) | set(new)):
        if key == "num":
            continue
        a, b = old.get(key), new.get(key)
        if key == "expert" and isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                va, vb = a.get(k, _LATER_EXPERT_DEFAULTS.get(k)), b.get(k)
                if va != vb:
                    out.append(f"expert.{k}: {va} here, {vb} now")
        elif a != b:
            out.append(f"{key}: {a} here, {b} now")
    return "; ".join(out)


def _ray_shard(cfg_dict: dict, k: int) -> tuple[int, dict]:
    """A Ray task: shard ``k``'s arrays, made where the task runs (returned to the driver,
    which writes them: no shared file system needed)."""
    return k, make_shard(GenerateConfig.from_dict(cfg_dict), k)


def _run_on_ray(cfg: GenerateConfig, todo: list[int], out: Path, address: str, workers,
                on_done) -> None:  # fmt: skip
    """Shards as Ray tasks, on the cluster at ``address`` or (``"local"``) a local one with
    ``workers`` CPUs; each task in a fresh worker process (OMPL's seed is the shard's own).
    Each finished shard is written at once, so an interrupted run keeps it."""
    from cdmp.cluster import connect_ray

    ray = connect_ray(address, workers)
    task = ray.remote(num_cpus=1, max_calls=1)(_ray_shard)
    pending = [task.remote(cfg.to_dict(), k) for k in todo]
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        k, arrays = ray.get(ready[0])
        write_shard(shard_path(out, k), arrays, _shard_attrs(cfg, k))
        on_done(k, len(arrays["start"]))


def generate(
    cfg: GenerateConfig,
    out: str | os.PathLike,
    workers: int | None = None,
    progress=None,
    overwrite: bool = False,
    ray: str | None = None,
) -> dict:
    """Make (or finish) the dataset ``cfg`` in ``out``; returns the manifest.

    ``progress(n)`` is called with the number of trajectories of each finished shard.
    ``ray``: run the shards as Ray tasks (a cluster's address, or ``"local"``).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    man_path = out / "manifest.json"
    if man_path.exists() and not overwrite:
        try:
            old = json.loads(man_path.read_text())
        except json.JSONDecodeError:
            old = None
        if old is None or old.get("fingerprint") != cfg.fingerprint():
            differs = _differences(old.get("config") if old else None, cfg)
            raise InputError(
                man_path,
                "this folder holds a dataset made with another configuration"
                + (f" ({differs})" if differs else "")
                + "; choose another --out or pass --overwrite",
                field="fingerprint",
            )
        from cdmp.robots import check_model

        robot = make_domain(cfg.domain).robot()
        if getattr(robot, "model_id", None):  # finishing it must not mix two robot models
            check_model(old.get("robot_model"), robot, man_path, "dataset")
    fp = cfg.fingerprint()
    done = [
        k
        for k in range(cfg.n_shards)
        if shard_path(out, k).exists()
        and _shard_ok(shard_path(out, k), fp, len(range(*cfg.shard_range(k))))
    ]
    write_json(man_path, _manifest(cfg, done))
    todo = [k for k in range(cfg.n_shards) if k not in done]
    if progress:
        progress(sum(len(range(*cfg.shard_range(k))) for k in done))
    workers = workers or os.cpu_count() or 1
    jobs = [(cfg.to_dict(), k, str(out)) for k in todo]
    if jobs and ray is not None:

        def on_done(k: int, n: int) -> None:
            done.append(k)
            write_json(man_path, _manifest(cfg, done))
            if progress:
                progress(n)

        _run_on_ray(cfg, todo, out, ray, workers, on_done)
    elif jobs:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["cdmp.data.generate"])
        # maxtasksperchild=1: a fresh process per shard, so OMPL's seed is the shard's own
        with ctx.Pool(min(workers, len(jobs)), maxtasksperchild=1) as pool:
            for k, n in pool.imap_unordered(_worker, jobs):
                done.append(k)
                write_json(man_path, _manifest(cfg, done))
                if progress:
                    progress(n)
    return _manifest(cfg, done)

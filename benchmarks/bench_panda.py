"""Panda figures for the README and the issue notes (one process; numba on one thread):

* batched state validity, microseconds per configuration, 20 random primitives (the numba
  kernel against the numpy reference in the same run, as a ratio);
* the sphere model against pybullet's meshes on random configurations in random scenes;
* inverse kinematics: the numba kernel against the numpy reference on the same targets;
* problems per second for each scene family (IK and validity included);
* expert plans per second on pre-sampled problems: RRT-Connect + shortcut + smoothing,
  resampled to 49 states, and an optimising planner with a fixed budget;
* the learned planners' point-cloud check: the numba grid kernel against a KD-tree query per
  sphere per sampled state (the first implementation) on the same motions, as a ratio, and
  against the true obstacles both ways.

    python benchmarks/bench_panda.py [--configs 10000] [--problems 40]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def validity(n: int, rng) -> None:
    from cdmp.robots import make_robot
    from cdmp.robots.panda.bullet import random_primitives

    robot = make_robot("panda")
    times, ref_times, valid = [], [], []
    for _ in range(5):
        checker = robot.bind(random_primitives(rng, 20))
        q = rng.uniform(robot.lower, robot.upper, (n, 7))
        checker.states_valid(q[:8])
        t = time.perf_counter()
        v = checker.states_valid(q)
        times.append((time.perf_counter() - t) / n)
        t = time.perf_counter()
        ref = robot.model.states_valid_np(checker.scene, q[: n // 10])
        ref_times.append((time.perf_counter() - t) / (n // 10))
        assert (ref == v[: n // 10]).all()
        valid.append(v.mean())
    fast, slow = np.median(times), np.median(ref_times)
    print(
        f"state validity (20 primitives, 51 spheres, {len(robot.model.pairs)} self pairs): "
        f"{fast * 1e6:.2f} us/config numba, {slow * 1e6:.1f} us/config numpy reference "
        f"(x{slow / fast:.0f}); {np.mean(valid):.0%} of random configurations valid"
    )
    checker = robot.bind(random_primitives(rng, 20))
    qa = rng.uniform(robot.lower, robot.upper, (4000, 7))
    qa = qa[checker.states_valid(qa)][:2000]
    qb = np.clip(qa + rng.uniform(-0.2, 0.2, qa.shape), robot.lower, robot.upper)
    res = robot.resolution
    out = {}
    for name, c in (("sampled", checker.for_search()), ("certified", checker)):
        c.motions_valid(qa[:4], qb[:4])
        t = time.perf_counter()
        ok = c.motions_valid(qa, qb)
        out[name] = ((time.perf_counter() - t) / len(qa), ok)
    (ts, oks), (tc, okc) = out["sampled"], out["certified"]
    print(
        f"motion validity (valid starts, |dq| <= 0.2 rad): sampled every {res} rad "
        f"{ts * 1e6:.1f} us/motion ({oks.mean():.1%} free), certified {tc * 1e6:.1f} "
        f"us/motion ({okc.mean():.1%} free; x{tc / ts:.1f} the sampled check's time)"
    )


def moveit_validity(n: int, rng) -> None:
    """MoveIt's Panda (exact meshes behind covering spheres) beside the legacy sphere model,
    on the same configurations and scenes, as a ratio."""
    from cdmp.robots.panda.bullet import random_primitives
    from cdmp.robots.panda.robot import Panda

    models = {
        "legacy spheres": Panda(description="legacy"),
        "moveit spheres alone": Panda(description="moveit", exact=False),
        "moveit (spheres + exact)": Panda(description="moveit"),
    }
    times = {k: [] for k in models}
    for _ in range(5):
        obs = random_primitives(rng, 20)
        q = rng.uniform(models["legacy spheres"].lower, models["legacy spheres"].upper, (n, 7))
        for name, robot in models.items():
            c = robot.bind(obs)
            c.states_valid(q[:8])
            t = time.perf_counter()
            c.states_valid(q)
            times[name].append((time.perf_counter() - t) / n)
    base = np.median(times["legacy spheres"])
    for name, ts in times.items():
        print(f"state validity, {name}: {np.median(ts) * 1e6:.2f} us/config "
              f"(x{np.median(ts) / base:.1f} the legacy spheres)")  # fmt: skip
    c = models["moveit (spheres + exact)"].bind(obs)
    qa = q[c.states_valid(q)][:200]
    qb = np.clip(qa + rng.uniform(-0.2, 0.2, qa.shape), c.model.lower, c.model.upper)
    got = {}
    for name, chk in (("sampled", c.for_search()), ("certified", c)):
        chk.motions_valid(qa[:2], qb[:2])
        t = time.perf_counter()
        ok = chk.motions_valid(qa, qb)
        got[name] = ((time.perf_counter() - t) / max(len(qa), 1), ok.mean())
    (ts, fs), (tc, fc) = got["sampled"], got["certified"]
    print(f"motion validity, moveit (valid starts, |dq| <= 0.2 rad): sampled {ts * 1e6:.0f} "
          f"us/motion ({fs:.1%} free), certified {tc * 1e6:.0f} us/motion ({fc:.1%} free; "
          f"x{tc / ts:.1f})")  # fmt: skip


def spheres_vs_meshes(n: int, seed: int) -> None:
    from cdmp.robots.panda.agreement import compare

    t = time.perf_counter()
    c = compare(n, max(1, n // 200), seed)
    m = c["configs"]
    print(
        f"spheres vs pybullet meshes on {m} configurations in {max(1, n // 200)} random scenes "
        f"({time.perf_counter() - t:.0f} s):\n"
        f"  scene: meshes collide in {c['env_hits']}; spheres call {c['env_missed']} of them free "
        f"(missed), and {c['env_extra']} of the {m - c['env_hits']} free ones colliding "
        f"({c['env_extra'] / max(1, m - c['env_hits']):.1%})\n"
        f"  self:  meshes collide in {c['self_hits']}; missed {c['self_missed']}, "
        f"extra {c['self_extra']} of {m - c['self_hits']} "
        f"({c['self_extra'] / max(1, m - c['self_hits']):.1%})"
    )


def inverse_kinematics(n: int, seed: int) -> None:
    import functools

    from cdmp.robots.panda.ik import grasp_pose, solve
    from cdmp.robots.panda.kinematics import LOWER, NEUTRAL, UPPER

    rng = np.random.default_rng(seed)
    # half reachable-near-neutral targets, half from uniform configurations
    qs = np.r_[
        NEUTRAL + rng.normal(0, 0.4, (n // 2, 7)), rng.uniform(LOWER, UPPER, (n - n // 2, 7))
    ]
    targets = grasp_pose(np.clip(qs, LOWER, UPPER))
    solve(targets[0], np.random.default_rng(0), seeds=32)  # compile / load the kernel
    out = {}
    for name, fn in (("kernel", solve), ("reference", functools.partial(solve, reference=True))):
        t = time.perf_counter()
        found = sum(len(fn(tg, np.random.default_rng(i), seeds=32)) for i, tg in enumerate(targets))
        out[name] = (time.perf_counter() - t) / n
        print(f"IK {name}: {1e3 * out[name]:.2f} ms per target (32 seeds), {found} solutions")
    print(f"IK kernel speed-up: x{out['reference'] / out['kernel']:.1f}")


def problems_and_experts(n: int, seed: int) -> None:
    from cdmp.experts.ompl_planner import ExpertConfig, OMPLExpert, seed_ompl
    from cdmp.scenes import make_domain

    seed_ompl(seed)
    probs = []
    for fam in ("tabletop", "cubby", "merged-cubby", "dresser", "mixed"):
        d = make_domain(f"panda-{fam}")
        t = time.perf_counter()
        got = [d.sample(seed, i) for i in range(max(2, n // 5))]
        dt = time.perf_counter() - t
        probs += got
        print(f"panda-{fam}: {len(got) / dt:.1f} problems/s (scene + IK start/goal)")
    d = make_domain("panda-mixed")
    robot = d.robot()
    for name, cfg in (
        ("rrt-connect + shortcut + smoothing, 49 states", d.expert_config()),
        (
            "bit-star 1 s + shortcut + smoothing, 49 states",
            ExpertConfig("bit-star", 1.0, n_states=49),
        ),
    ):
        expert = OMPLExpert(robot, cfg)
        todo = probs if cfg.planner == "rrt-connect" else probs[:10]
        t = time.perf_counter()
        res = [expert.plan(p.obstacles, p.start, p.goal) for p in todo]
        dt = time.perf_counter() - t
        ok = [r for r, _ in res if r is not None]
        lengths = [np.linalg.norm(np.diff(r, axis=0), axis=1).sum() for r in ok]
        print(
            f"expert {name}: {len(todo) / dt:.1f} plans/s on one core, {len(ok)}/{len(todo)} "
            f"solved, median C-space length {np.median(lengths):.2f} rad"
        )


def cloud_check(n_motions: int, seed: int) -> None:
    from scipy.spatial import cKDTree

    from cdmp.learned.observe import CloudChecker, observe_cloud
    from cdmp.robots.panda.robot import Panda
    from cdmp.scenes import make_domain

    g = np.random.default_rng(seed)
    panda = Panda()
    m = panda.model
    t_kernel = t_tree = t_cert = 0.0
    agree = total = 0
    for i in range(10):
        p = make_domain("panda-mixed").sample(seed, i)
        full = CloudChecker(observe_cloud(p, g, 1024, 512), panda, 0.01)
        check = full.for_search()  # motions sampled at the robot's resolution
        qa = p.start + g.normal(0, 0.3, (n_motions // 10, 7))
        qb = qa + g.normal(0, 0.1, qa.shape)
        t = time.perf_counter()
        fast = check.motions_valid(qa, qb)
        t_kernel += time.perf_counter() - t
        t = time.perf_counter()
        full._certified(qa, qb)
        t_cert += time.perf_counter() - t
        t = time.perf_counter()
        tree = cKDTree(check.points)  # the first implementation: per state, per sphere
        slow = []
        for a, b in zip(qa, qb):
            k = max(2, int(np.ceil(np.abs(b - a).max() / panda.resolution)) + 1)
            q = np.linspace(a, b, k)
            d, _ = tree.query(m.centres_np(q).reshape(-1, 3))
            clear = (d.reshape(k, -1) > m.s_local[:, 3] + 0.01).all(axis=1)
            slow.append(bool(clear.all() and check.alone.states_valid(q).all()))
        t_tree += time.perf_counter() - t
        agree += int((fast == np.array(slow)).sum())
        total += len(qa)
    print(f"cloud check, {total} motions (|dq| ~ 0.1 rad a joint, 1,024 points), sampled: grid "
          f"kernel {t_kernel / total * 1e6:.0f} us/motion, KD-tree {t_tree / total * 1e6:.0f} "
          f"us/motion ({t_tree / t_kernel:.1f}x), the same answer on {agree} of {total}; "
          f"certified (advancement, points only) {t_cert / total * 1e6:.0f} us/motion")  # fmt: skip


def cloud_agreement(n_scenes: int, per_scene: int, seed: int) -> None:
    """The cloud check against the true obstacles, both ways, on states and short motions
    near the problems' starts: on the network's own cloud (1,024 + 512 points, margin 0.01,
    motions sampled), on the check's own grid with one margin of 0.015 for every sphere and
    motions sampled (the check before the grid's cover), and as the planners check (the
    bundled checkpoint's ``check_spacing``, each sphere its cover's margin plus
    ``check_margin``, motions certified)."""
    from cdmp.cascade.model import read_configs
    from cdmp.learned.observe import CloudChecker, check_cover, check_points, observe_cloud
    from cdmp.planning import bundled_checkpoint
    from cdmp.robots.panda.robot import Panda
    from cdmp.scenes import make_domain

    _, sp = read_configs(bundled_checkpoint("panda"))
    g = np.random.default_rng(seed)
    panda = Panda()
    ways = {"network's cloud, 1024 points, margin 0.010, sampled": (0, 0.01, False),
            f"grid {sp.check_spacing}, one margin 0.015, sampled": (sp.check_spacing, 0.015, False),
            f"grid {sp.check_spacing}, its cover + {sp.check_margin:.3f}, certified":
                (sp.check_spacing, sp.check_margin, True)}  # fmt: skip
    c = {(w, k): np.zeros(4, dtype=np.int64) for w in ways for k in ("states", "motions")}
    for i in range(n_scenes):
        p = make_domain("panda-mixed").sample(seed, i)
        obs = observe_cloud(p, g, 1024, 512)
        truth = panda.bind(p.obstacles)
        q = p.start + g.normal(0, 0.5, (per_scene, 7))
        qb = q + g.normal(0, 0.05, q.shape)
        want = {"states": truth.states_valid(q), "motions": truth.motions_valid(q, qb)}
        for w, (n, margin, covered) in ways.items():
            check = CloudChecker(check_points(obs, p, n), panda, margin,
                                 cover=check_cover(p, n) if covered else None)  # fmt: skip
            check = check if covered else check.for_search()
            got = {"states": check.states_valid(q), "motions": check.motions_valid(q, qb)}
            for k in want:
                ok, say = want[k], got[k]
                c[w, k] += [(~ok).sum(), (~ok & say).sum(), ok.sum(), (ok & ~say).sum()]
    for (w, k), (nc, missed, nf, extra) in c.items():
        print(f"cloud check vs truth ({w}), {k}: colliding {nc}, called free {missed} "
              f"({missed / max(nc, 1):.2%}); free {nf}, called colliding {extra} "
              f"({extra / max(nf, 1):.1%})")  # fmt: skip


def cloud_agreement_at_ends(n_problems: int, per_problem: int, seed: int) -> None:
    """The bundled checkpoint's cloud check near the problems' starts and goals (which may lie
    nearer a surface than the margin), with and without its relief there: ends refused, and
    states and short motions within about 0.04 rad of an end against the true obstacles."""
    from cdmp.cascade.model import read_configs
    from cdmp.learned.observe import CloudChecker, check_cover, check_points
    from cdmp.planning import bundled_checkpoint
    from cdmp.robots.panda.robot import Panda
    from cdmp.scenes import make_domain

    _, sp = read_configs(bundled_checkpoint("panda"))
    g = np.random.default_rng(seed)
    panda = Panda()
    c = {k: np.zeros(7, dtype=np.int64) for k in ("with relief", "without")}
    for i in range(n_problems):
        p = make_domain("panda-mixed").sample(seed, i)
        truth = panda.bind(p.obstacles)
        ends = np.stack([p.start, p.goal])
        q = ends[g.integers(0, 2, per_problem)] + g.normal(0, 0.04, (per_problem, 7))
        qb = q + g.normal(0, 0.03, q.shape)
        ok, okm = truth.states_valid(q), truth.motions_valid(q, qb)
        pts = check_points(None, p, sp.check_spacing)
        for k in c:
            check = CloudChecker(pts, panda, sp.check_margin, ends if k == "with relief" else None,
                                 check_cover(p, sp.check_spacing))  # fmt: skip
            say, saym = check.states_valid(q), check.motions_valid(q, qb)
            c[k] += [(~check.states_valid(ends)).sum(), (~ok).sum(), (~ok & say).sum(), ok.sum(),
                     (ok & ~say).sum(), (~okm & saym).sum(), (okm & ~saym).sum()]  # fmt: skip
    for k, (refused, nc, missed, nf, extra, mm, me) in c.items():
        print(f"cloud check near the ends ({k}): ends refused {refused} of {2 * n_problems}; "
              f"colliding states {nc}, called free {missed}; free {nf}, called colliding "
              f"{extra} ({extra / max(nf, 1):.1%}); motions: {mm} colliding called free, "
              f"{me} free called colliding")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--configs", type=int, default=10000)
    ap.add_argument("--problems", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    cloud_check(2000, a.seed + 4)
    cloud_agreement(50, 500, a.seed + 6)  # seed + 5 tuned the check: not reported
    cloud_agreement_at_ends(60, 400, a.seed + 7)
    moveit_validity(max(200, a.configs // 10), rng)
    validity(100_000, rng)
    spheres_vs_meshes(a.configs, a.seed + 1)
    inverse_kinematics(a.problems, a.seed + 3)
    problems_and_experts(a.problems, a.seed + 2)


if __name__ == "__main__":
    main()

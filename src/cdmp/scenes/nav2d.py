"""``nav2d``: a disk among rotated boxes and circles in ``[-1, 1]^2``.

Layouts (``Nav2DConfig.layout``; each a registered domain ``nav2d-<layout>``, each problem a
pure function of its seed and index): ``clutter`` (the project's 2D benchmark: boxes and
circles anywhere), ``walls`` (long walls across the workspace, each with one or two gaps),
``rooms`` (a grid of rooms joined by doors, a little furniture), ``narrow`` (a barrier of
blocks with gaps barely wider than the disk), ``dense`` (many small obstacles),
``corridors`` (a maze: dead ends, winding routes) and ``mixed`` (one of those per problem;
``Nav2DConfig.mixture`` names which, by default the first five, e.g. all but one for a
leave-one-layout-out split: the domains ``nav2d-mixed-no-<layout>``; ``nav2d-world`` is all
six, ``nav2d-world-no-<layout>`` all six but one)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdmp.geometry.shapes2d import Scene2D, segments_free_nb
from cdmp.robots.disk2d import Disk2D
from cdmp.types import Box2D, Circle, Problem, ProblemSet


@dataclass(frozen=True)
class Nav2DConfig:
    """Ranges of the ``nav2d`` generator (defaults: the project's 2D benchmark)."""

    radius: float = 0.03
    min_obstacles: int = 4
    max_obstacles: int = 16
    min_size: float = 0.08  # box side / circle diameter
    max_size: float = 0.5
    circle_fraction: float = 0.5
    min_start_goal_distance: float = 1.0
    blocked_fraction: float = 0.9  # share of problems that must have the straight line blocked
    endpoint_clearance: float = 0.01  # free space around start and goal, beyond the radius
    max_tries: int = 2000
    layout: str = "clutter"  # see the module's docstring (LAYOUTS)
    # the layouts "mixed" draws from, uniformly; (): DEFAULT_MIXTURE (the first five)
    mixture: tuple[str, ...] = ()

    def __post_init__(self):
        if self.layout not in LAYOUTS:
            raise ValueError(f"unknown layout {self.layout!r} ({', '.join(LAYOUTS)})")
        object.__setattr__(self, "mixture", tuple(self.mixture))  # a list from a manifest
        bad = [m for m in self.mixture if m not in MIXABLE]
        if bad:
            raise ValueError(f"unknown layout {bad[0]!r} in the mixture ({', '.join(MIXABLE)})")
        if not 0 < self.min_obstacles <= self.max_obstacles:
            raise ValueError("need 0 < min_obstacles <= max_obstacles")
        if not 0 < self.min_size <= self.max_size:
            raise ValueError("need 0 < min_size <= max_size")
        if not 0 <= self.blocked_fraction <= 1:
            raise ValueError("blocked_fraction must be in [0, 1]")

    @property
    def bounds(self) -> np.ndarray:
        return np.array([[-1.0, -1.0], [1.0, 1.0]])


def _obstacles(cfg: Nav2DConfig, rng: np.random.Generator):
    n = int(rng.integers(cfg.min_obstacles, cfg.max_obstacles + 1))
    obs = []
    for _ in range(n):
        center = tuple(rng.uniform(-0.9, 0.9, size=2).tolist())
        if rng.random() < cfg.circle_fraction:
            obs.append(Circle(center, float(rng.uniform(cfg.min_size, cfg.max_size) / 2)))
        else:
            size = tuple(rng.uniform(cfg.min_size, cfg.max_size, size=2).tolist())
            obs.append(Box2D(center, size, float(rng.uniform(0, np.pi))))
    return obs


def _wall(x0: float, y0: float, x1: float, y1: float) -> Box2D:
    """An axis-aligned box from its corners."""
    return Box2D(((x0 + x1) / 2, (y0 + y1) / 2), (abs(x1 - x0), abs(y1 - y0)), 0.0)


def _transpose(obs: list) -> list:
    """The same layout mirrored across the diagonal (walls across x become walls across y)."""
    out = []
    for o in obs:
        c = (o.center[1], o.center[0])
        out.append(Box2D(c, (o.size[1], o.size[0]), 0.0) if isinstance(o, Box2D)
                   else Circle(c, o.radius))  # fmt: skip
    return out


def _line_with_gaps(x: float, thick: float, gaps: list[tuple[float, float]]) -> list[Box2D]:
    """Wall pieces at ``x`` across y in [-1, 1], leaving the ``(lo, hi)`` gaps open."""
    pieces, y = [], -1.0
    for lo, hi in sorted(gaps):
        if lo - y > 1e-6:
            pieces.append(_wall(x - thick / 2, y, x + thick / 2, lo))
        y = hi
    if 1.0 - y > 1e-6:
        pieces.append(_wall(x - thick / 2, y, x + thick / 2, 1.0))
    return pieces


def _walls(rng: np.random.Generator) -> list:
    """2-4 walls across the workspace, 1-2 gaps each (0.12-0.3 wide), a few pillars."""
    n = int(rng.integers(2, 5))
    xs = np.linspace(-1, 1, n + 2)[1:-1] + rng.uniform(-0.08, 0.08, n)
    obs = []
    for x in xs:
        gaps = []
        for _ in range(int(rng.integers(1, 3))):
            w = rng.uniform(0.12, 0.3)
            c = rng.uniform(-0.85, 0.85)
            gaps.append((c - w / 2, c + w / 2))
        obs += _line_with_gaps(float(x), float(rng.uniform(0.03, 0.07)), gaps)
    for _ in range(int(rng.integers(0, 4))):
        obs.append(
            Circle(tuple(rng.uniform(-0.9, 0.9, 2).tolist()), float(rng.uniform(0.03, 0.08)))
        )
    return _transpose(obs) if rng.random() < 0.5 else obs


def _rooms(rng: np.random.Generator) -> list:
    """A grid of 2-3 x 2-3 rooms: walls on the grid lines, one door (0.12-0.25) per wall
    between two rooms, and up to 4 pieces of furniture."""
    nx, ny = int(rng.integers(2, 4)), int(rng.integers(2, 4))
    xs, ys = np.linspace(-1, 1, nx + 1), np.linspace(-1, 1, ny + 1)
    thick = float(rng.uniform(0.03, 0.06))
    obs = []

    def wall(at: float, edges: np.ndarray) -> list[Box2D]:
        # a wall across the grid line at ``at``, one door in each room's stretch of it
        doors = []
        for e0, e1 in zip(edges[:-1], edges[1:]):
            w = rng.uniform(0.12, 0.25)
            c = rng.uniform(e0 + w / 2 + thick, e1 - w / 2 - thick)
            doors.append((c - w / 2, c + w / 2))
        return _line_with_gaps(float(at), thick, doors)

    for x in xs[1:-1]:  # vertical walls
        obs += wall(x, ys)
    for y in ys[1:-1]:  # horizontal walls, built as vertical ones and mirrored
        obs += _transpose(wall(y, xs))
    for _ in range(int(rng.integers(0, 5))):
        c = tuple(rng.uniform(-0.9, 0.9, 2).tolist())
        if rng.random() < 0.5:
            obs.append(Circle(c, float(rng.uniform(0.03, 0.09))))
        else:
            obs.append(Box2D(c, tuple(rng.uniform(0.06, 0.18, 2).tolist()),
                             float(rng.uniform(0, np.pi))))  # fmt: skip
    return obs


def _narrow(rng: np.random.Generator) -> list:
    """A barrier across the workspace made of 2-4 blocks, the gaps between them 0.09-0.14
    wide (the disk is 0.06 across), and a few obstacles on either side."""
    n = int(rng.integers(2, 5))
    x = float(rng.uniform(-0.3, 0.3))
    thick = float(rng.uniform(0.1, 0.3))
    cuts = np.sort(rng.uniform(-0.8, 0.8, n - 1))
    gaps = [(c - w / 2, c + w / 2) for c, w in zip(cuts, rng.uniform(0.09, 0.14, n - 1))]
    obs = _line_with_gaps(x, thick, gaps)
    for _ in range(int(rng.integers(2, 7))):
        c = tuple(rng.uniform(-0.9, 0.9, 2).tolist())
        if abs(c[0] - x) < thick / 2 + 0.15:
            continue  # keep the gaps' mouths open
        obs.append(Circle(c, float(rng.uniform(0.04, 0.15))))
    return _transpose(obs) if rng.random() < 0.5 else obs


def _dense(rng: np.random.Generator) -> list:
    """20-30 small boxes and circles (0.04-0.14 across) anywhere."""
    obs = []
    for _ in range(int(rng.integers(20, 31))):
        c = tuple(rng.uniform(-0.95, 0.95, 2).tolist())
        if rng.random() < 0.5:
            obs.append(Circle(c, float(rng.uniform(0.04, 0.14) / 2)))
        else:
            obs.append(Box2D(c, tuple(rng.uniform(0.04, 0.14, 2).tolist()),
                             float(rng.uniform(0, np.pi))))  # fmt: skip
    return obs


def _corridors(rng: np.random.Generator) -> list:
    """A maze of corridors: a grid of 3-5 x 3-5 cells (0.4-0.67 wide), each pair of
    neighbours joined where a random spanning tree joins them (every cell reached, most of
    them by one way: dead ends and winding routes), a few more joined to make loops while the
    boxes stay within :data:`MAX_OBSTACLES`. Each grid line is a wall (0.03-0.06 thick) with
    a gap where it joins two cells: a doorway (0.14-0.3) in three joins of four, the whole
    side in the fourth. Then 0-2 pillars, within the same bound."""
    nx, ny = (int(v) for v in rng.integers(3, 6, size=2))
    xs, ys = np.linspace(-1, 1, nx + 1), np.linspace(-1, 1, ny + 1)
    thick = float(rng.uniform(0.03, 0.06))
    # each side between two cells: (line, k): line < nx - 1 is x = xs[line + 1], the side
    # between cells (line, k) and (line + 1, k); else y = ys[line - nx + 2], between
    # (k, j) and (k, j + 1) for j = line - nx + 1
    lines = (nx - 1) + (ny - 1)
    sides = [(i, j) for i in range(nx - 1) for j in range(ny)]
    sides += [(nx - 1 + j, i) for j in range(ny - 1) for i in range(nx)]

    def cells(line: int, k: int) -> tuple[int, int]:
        if line < nx - 1:
            return line * ny + k, (line + 1) * ny + k
        j = line - (nx - 1)
        return k * ny + j, k * ny + j + 1

    parent = list(range(nx * ny))

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    joined = np.zeros(len(sides), bool)
    for s in rng.permutation(len(sides)):  # Kruskal's spanning tree on a random order
        a, b = cells(*sides[s])
        if root(a) != root(b):
            parent[root(a)] = root(b)
            joined[s] = True
    # loops: each gap adds at most one box to its line's
    for s in np.nonzero(~joined & (rng.random(len(sides)) < 0.1))[0]:
        if lines + int(joined.sum()) < MAX_OBSTACLES:
            joined[s] = True
    gaps: list[list[tuple[float, float]]] = [[] for _ in range(lines)]
    for s, (line, k) in enumerate(sides):
        edges = ys if line < nx - 1 else xs
        lo, hi = edges[k] + thick / 2, edges[k + 1] - thick / 2
        door = rng.random() < 0.75  # drawn for every side alike, joined or not
        w = float(rng.uniform(0.14, 0.3))
        c = float(rng.uniform(lo + w / 2, hi - w / 2))
        if joined[s]:
            gaps[line].append((c - w / 2, c + w / 2) if door else (lo, hi))
    obs = []
    for line in range(lines):
        if line < nx - 1:
            obs += _line_with_gaps(float(xs[line + 1]), thick, gaps[line])
        else:  # a line across y, made as one across x and mirrored
            obs += _transpose(_line_with_gaps(float(ys[line - nx + 2]), thick, gaps[line]))
    for _ in range(min(int(rng.integers(0, 3)), MAX_OBSTACLES - len(obs))):
        obs.append(
            Circle(tuple(rng.uniform(-0.9, 0.9, 2).tolist()), float(rng.uniform(0.03, 0.07)))
        )
    return obs


GENERATORS = {
    "walls": _walls, "rooms": _rooms, "narrow": _narrow, "dense": _dense,
    "corridors": _corridors,
}  # fmt: skip
# what "mixed" draws from when its config names no mixture (corridors came later and is in a
# mixture only when named: the problems and datasets of "mixed" stay as they were)
DEFAULT_MIXTURE = ("clutter", "walls", "rooms", "narrow", "dense")
MIXABLE = (*DEFAULT_MIXTURE, "corridors")
LAYOUTS = (*MIXABLE, "mixed")
# the most any layout makes (rooms: up to 12 wall pieces + 4; dense: 30; corridors: 32)
MAX_OBSTACLES = 32


def _layout_obstacles(cfg: Nav2DConfig, rng: np.random.Generator) -> tuple[list, str]:
    """One scene's obstacles and the layout it was drawn from."""
    layout = cfg.layout
    if layout == "mixed":
        layout = str(rng.choice(list(cfg.mixture or DEFAULT_MIXTURE)))
    if layout == "clutter":
        return _obstacles(cfg, rng), layout
    return GENERATORS[layout](rng), layout


def sample_problem(cfg: Nav2DConfig, rng: np.random.Generator, pid: str, solvable=None) -> Problem:
    """One problem from ``rng``; ``solvable(problem) -> bool`` (e.g. an expert) may veto it.

    Whether this problem must have its straight line blocked is drawn first, so the share of
    blocked problems is ``blocked_fraction`` whatever the vetoes.
    """
    robot = Disk2D(cfg.radius, cfg.bounds)
    want_blocked = rng.random() < cfg.blocked_fraction
    for _ in range(cfg.max_tries):
        obs, layout = _layout_obstacles(cfg, rng)
        scene = Scene2D.from_obstacles(obs)
        checker = robot.bind(scene).with_margin(cfg.endpoint_clearance)
        cand = rng.uniform(-1 + cfg.radius, 1 - cfg.radius, size=(64, 2))
        free = cand[checker.states_valid(cand)]
        if len(free) < 2:
            continue
        start = free[0]
        far = free[np.linalg.norm(free - start, axis=1) >= cfg.min_start_goal_distance]
        if not len(far):
            continue
        if want_blocked:
            line_free = segments_free_nb(
                np.repeat(start[None], len(far), 0),
                far,
                scene.boxes,
                scene.circles,
                cfg.radius,
                robot.lower,
                robot.upper,
            )
            far = far[~line_free]
            if not len(far):
                continue
        tags = ["nav2d"] if layout == "clutter" else ["nav2d", layout]
        problem = Problem(pid, obs, start.copy(), far[0].copy(), tags=tags)
        if solvable is None or solvable(problem):
            return problem
    raise RuntimeError(f"nav2d: no problem found in {cfg.max_tries} tries; loosen the config")


def problem_rng(seed: int, index: int) -> np.random.Generator:
    """Problem ``index`` of seed ``seed`` is a pure function of the two (shards run anywhere)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


def make_problem_set(
    num: int,
    seed: int,
    cfg: Nav2DConfig | None = None,
    solvable=None,
    start_index: int = 0,
    progress=None,
) -> ProblemSet:
    cfg = cfg or Nav2DConfig()
    probs = []
    for i in range(start_index, start_index + num):
        probs.append(sample_problem(cfg, problem_rng(seed, i), f"nav2d-{seed}-{i:06d}", solvable))
        if progress is not None:
            progress(1)
    return ProblemSet("disk2d", {"radius": cfg.radius}, probs, cfg.bounds)

"""A picture of the Panda with its collision spheres: the MoveIt description's meshes (grey
points on their surfaces) and each sphere set, at one configuration.

    python benchmarks/panda_spheres_picture.py --out docs/panda-spheres.png
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    from cdmp.evaluation.figures import pyplot, save_figure
    from cdmp.robots.meshes import read_mesh
    from cdmp.robots.panda.kinematics import NEUTRAL
    from cdmp.robots.panda.robot import Panda
    from cdmp.robots.panda.spheres import surface_grid
    from cdmp.robots.urdf import fk

    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="docs/panda-spheres.png")
    a = ap.parse_args()
    q = NEUTRAL.copy()
    models = {
        "fitted spheres (51, cover the meshes)": Panda(description="moveit", exact=False),
        "VAMP's spherized URDF (59)": Panda(description="moveit", spheres="urdf", exact=False),
    }
    d = next(iter(models.values())).model.description
    frames = fk(d, q[None])[0]
    surf = []
    for li, geoms in enumerate(d.geometry):
        for g in geoms:
            v, f = read_mesh(g.filename)
            p = surface_grid(v @ g.origin[:3, :3].T + g.origin[:3, 3], f, 0.01)
            surf.append(p @ frames[li, :3, :3].T + frames[li, :3, 3])
    surf = np.concatenate(surf)
    plt = pyplot()
    fig = plt.figure(figsize=(9, 4.6))
    u, v = np.mgrid[0 : 2 * np.pi : 14j, 0 : np.pi : 8j]
    ball = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], -1)
    for k, (title, robot) in enumerate(models.items()):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        ax.scatter(*surf[::3].T, s=0.3, c="0.35", alpha=0.5)
        w = robot.model.centres_np(q[None])[0]
        for c, r in zip(w, robot.model.s_local[:, 3]):
            x = c + r * ball
            ax.plot_surface(x[..., 0], x[..., 1], x[..., 2], color="tab:orange", alpha=0.18,
                            linewidth=0)  # fmt: skip
        ax.set_title(title, fontsize=9)
        ax.set_box_aspect((1, 1, 1.4))
        ax.set_xlim(-0.3, 0.5)
        ax.set_ylim(-0.4, 0.4)
        ax.set_zlim(0, 1.1)
        ax.view_init(elev=12, azim=-70)
        ax.tick_params(labelsize=5)
    fig.suptitle(
        "MoveIt's Panda description (meshes: grey) at the neutral configuration", fontsize=9
    )
    fig.tight_layout()
    save_figure(fig, a.out)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()

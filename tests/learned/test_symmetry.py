"""The frame's eight symmetries: images and states turned alike, and the training batches
they make (every expert plan still free in its turned image; the loss's plans turned back)."""

import numpy as np
import pytest
import torch

from cdmp.geometry import Scene2D, render_occupancy
from cdmp.learned import symmetry

BOUNDS = np.array([[-1.0, -1.0], [1.0, 1.0]])


def _turned(scene: Scene2D, m: np.ndarray) -> Scene2D:
    """The scene's obstacles under ``m`` (boxes: centre and axis turned, the same extents)."""
    b = scene.boxes.copy()
    b[:, :2] = b[:, :2] @ m.T
    b[:, 4:6] = b[:, 4:6] @ m.T
    c = scene.circles.copy()
    c[:, :2] = c[:, :2] @ m.T
    return Scene2D(b, c)


def test_the_eight_elements_are_a_group_of_distinct_orthogonal_maps():
    m = symmetry.D4
    assert np.allclose(m[0], np.eye(2))
    flat = {tuple(np.rint(x).astype(int).ravel()) for x in m}
    assert len(flat) == 8
    for a in m:
        assert np.allclose(a @ a.T, np.eye(2))
        for b in m:
            assert tuple(np.rint(a @ b).astype(int).ravel()) in flat


@pytest.mark.parametrize("size", [16, 64])
def test_a_turned_image_is_the_image_of_the_turned_scene(size):
    """Each element's pixel permutation against drawing the turned obstacles anew (boxes at
    any angle and circles, off-centre)."""
    from tests.conftest import random_scene

    rng = np.random.default_rng(7)
    for _ in range(3):
        scene = Scene2D.from_obstacles(random_scene(rng, 6))
        img = torch.from_numpy(render_occupancy(scene, BOUNDS, size))
        imgs = img[None].expand(8, -1, -1)
        got = symmetry.apply_images(imgs, torch.arange(8))
        for g, m in enumerate(symmetry.D4):
            want = render_occupancy(_turned(scene, m), BOUNDS, size)
            assert np.abs(got[g].numpy() - want).max() < 1e-4, g
        assert not torch.equal(got[1], got[0])  # a quarter turn moves something


def test_states_turned_and_back():
    x = torch.randn(8, 5, 2, dtype=torch.float64)
    g = torch.arange(8)
    y = symmetry.apply_states(x, g)
    assert torch.allclose(y[0], x[0])
    assert torch.allclose(symmetry.undo_states(y, g), x)
    want = torch.einsum("bij,bhj->bhi", torch.as_tensor(symmetry.D4), x)
    assert torch.allclose(y, want)


def test_only_a_square_image_frame_is_turned():
    symmetry.check_frame([-1, -1], [1, 1], "image")
    symmetry.check_frame([-5, 0], [5, 10], "image")  # square, not centred: normalised it is
    with pytest.raises(ValueError, match="square"):
        symmetry.check_frame([-2, -1], [2, 1], "image")
    with pytest.raises(ValueError, match="2D"):
        symmetry.check_frame([-1] * 7, [1] * 7, "points")


@pytest.fixture(scope="module")
def nav2d_data(tmp_path_factory):
    from cdmp.cascade.train import CascadeTrainConfig, cascade_config_for
    from cdmp.data.dataset import ExpertDataset
    from cdmp.data.generate import GenerateConfig, generate
    from cdmp.learned.data import TrainingData

    d = tmp_path_factory.mktemp("nav2d-sym")
    generate(GenerateConfig(num=48, seed=5, shard_size=48), d, workers=1)
    ds = ExpertDataset(d)
    cfg = cascade_config_for(ds, CascadeTrainConfig())
    return TrainingData(ds, cfg), cfg


def _occupancy_at(images: torch.Tensor, x: torch.Tensor, per: int) -> torch.Tensor:
    """The image value under each state ``x (B, H, 2)`` (normalised), images ``(P, S, S)``."""
    s = images.shape[-1]
    col = ((x[..., 0] + 1) * s / 2).floor().clamp(0, s - 1).long()
    row = ((1 - x[..., 1]) * s / 2).floor().clamp(0, s - 1).long()
    img = images.repeat_interleave(per, 0)
    return img[torch.arange(len(x))[:, None], row, col]


@pytest.mark.parametrize("level", [2, 1])
def test_turned_batches_keep_every_expert_plan_free_in_its_turned_image(nav2d_data, level):
    """Every state of every batch's plan lies on free pixels of the turned image; the same
    states left unturned land on obstacles in some rows (so the check can fail); and the
    loss's plans turned back are the plain batch's."""
    from cdmp.cascade.objectives import LossConfig, LowerObjective, TopObjective
    from cdmp.models.denoiser import Denoiser

    data, cfg = nav2d_data
    lc = LossConfig(augment="d4", collision_t_frac=1.0)
    make = (lambda lc: TopObjective(cfg, data, lc)) if level == 2 else (
        lambda lc: LowerObjective(cfg, data, 1, lc))  # fmt: skip
    obj, plain = make(lc), make(LossConfig(collision_t_frac=1.0))
    batch = obj.batch(np.random.default_rng(3), 64)
    base = plain.batch(np.random.default_rng(3), 64)
    per = lc.per_obs
    g = batch["g"]
    assert len(set(g.tolist())) > 1 and torch.equal(g[::per].repeat_interleave(per), g)
    assert _occupancy_at(batch["obs"], batch["x0"], per).max() < 0.5
    if level == 1:  # the references are noisy by design: turned back, the plain batch's
        assert torch.allclose(symmetry.undo_states(batch["ref"], g), base["ref"], atol=1e-6)
    wrong = _occupancy_at(batch["obs"], base["x0"], per)
    assert (wrong > 0.5).any()
    assert torch.allclose(symmetry.undo_states(batch["x0"], g), base["x0"], atol=1e-6)
    q = symmetry.undo_states(batch["q"].reshape(-1, 2, 2), g).reshape(-1, 4)
    assert torch.allclose(q, base["q"], atol=1e-6)
    model = Denoiser(cfg.denoiser_config(level))
    loss, parts = obj.loss(model, batch, torch.Generator().manual_seed(0))
    assert torch.isfinite(loss) and np.isfinite(parts["collision"])


def test_the_panda_is_not_turned(panda_tiny_data, tmp_path):
    from cdmp.cascade.objectives import LossConfig
    from cdmp.cascade.train import CascadeTrainConfig, train_cascade
    from cdmp.io import InputError

    with pytest.raises(InputError, match="--augment"):
        train_cascade(panda_tiny_data, tmp_path, CascadeTrainConfig(
            loss=LossConfig(augment="d4")), progress=False)  # fmt: skip
